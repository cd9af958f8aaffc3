"""Event-driven quasi-static frictional contact under displacement control (thesis §4.3).

Rigid bodies translate with given velocities per unit parameter ρ. Each contact node either
sticks (moves with its body) or slides (stays on the tip surface at an unknown coordinate λ,
its force on the Coulomb cone boundary opposite to its slip). Between events the contact sets and
modes are fixed; the next event is located exactly:

- **A** a free boundary node reaches a fingertip (new contact, sticking at first);
- **B** a contact node's normal force reaches zero (contact breaks);
- **C** a sticking node's force reaches the friction-cone boundary (stick → slip);
- **D** a sliding node's slip rate dλ/dρ reaches zero (slip → stick).

While every contact node sticks the contact displacements, forces and field are affine in ρ, so B
and C have linear roots and A a closed-form quadratic root. With sliding nodes the slip equations
f·(t̂ + sμn̂) = 0 are solved by Newton in λ (continuation in ρ, seeded from the previous sample),
event functions are bracketed on samples of width `step_fraction`·length and refined by Brent.
Events closer than `tie_fraction`·length are processed together in a fixed order (type, body,
node); transitions that are inconsistent as soon as they are made (a new contact that would pull,
a stuck node whose force leaves the cone at once, a slip that would reverse) cascade at the same ρ.

Invariants, enforced (`check_invariants`, tolerances `PLANAR_INVARIANTS`): every frame is checked
before it is recorded — normal forces compressive, sticking forces inside their cones, sliding ones
on them and opposing a slip that goes the recorded way, no free boundary node inside a tip, the
contact forces in equilibrium (the 2D free body: Σf = 0 and Σ x×f = 0) — and a violation raises
`ContactInvariantError` instead of producing a result. The initial contact set is made by the same
rules as later events: `initial_state` refuses tips that overlap the undeformed object, and the
start of `advance` settles the zero-length transitions (a touching node that the motion presses
joins, a node that would pull leaves, a stuck node whose force would leave the cone slips).
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]  # threadpoolctl has no type information

from solver.arrays import FloatArray
from solver.contact.engine import AdvanceStopped, ContactEvent, ContactInvariantError, Phase, RunEnded, Step, make_phase, run_events
from solver.contact.planar_frames import _check_frame, _node_list, nodes_inside_tip
from solver.contact.planar_interval import FrameRates, _apply, _make_interval, _next_event, _settle, _slip_rates, _state_at
from solver.contact.planar_state import Advance, ContactProblem, ContactState, Velocities
from solver.contact.tolerances import TOLERANCES


def initial_state(problem: ContactProblem, centers: FloatArray, contacts: Sequence[Sequence[int]]) -> ContactState:
    """Undeformed object touching body k at the nodes contacts[k], all sticking, no force.

    A tip that overlaps the undeformed object (a boundary node other than its contacts inside it,
    e.g. a round tip at the apex of a concave notch narrower than the tip) is refused with a
    `ContactInvariantError` naming the body and the nodes. It is not resolved into a contact set:
    a rigid tip cannot reach that position from outside without touching those nodes first, and
    with friction the state it would then reach depends on the path of approach, which the
    placement does not give. Place the tip elsewhere or make it smaller. The nodes that do touch
    (within the engine's tolerance) join or leave by the event rules at the start of `advance`.
    """
    centers = np.asarray(centers, dtype=float)
    if centers.shape != (len(problem.bodies), 2):
        raise ValueError(f"centers must have shape ({len(problem.bodies)}, 2), got {centers.shape}")
    nodes = np.concatenate([np.asarray(c, dtype=np.int64) for c in contacts])
    body = np.concatenate([np.full(len(c), k) for k, c in enumerate(contacts)]).astype(np.int64)
    for k, tip_body in enumerate(problem.bodies):
        if tip_body.shape is None:  # bonded
            continue
        inside, depths = nodes_inside_tip(problem, problem.rest, centers[k], tip_body.shape, nodes[body == k])
        if len(inside):
            raise ContactInvariantError(
                f"the tip of {tip_body.name} overlaps the undeformed object: boundary nodes "
                f"{_node_list(inside)} are inside it (up to {1e3 * depths.max():.3g} mm deep)",
                "penetration",
                {tip_body.name: tuple(inside.tolist())},
                0.0,
            )
    return ContactState(
        parameter=0.0,
        centers=centers,
        nodes=nodes,
        body=body,
        sliding=np.zeros(len(nodes), bool),
        slip_sign=np.zeros(len(nodes)),
        relative=problem.rest[nodes] - centers[body],
        forces=np.zeros((len(nodes), 2)),
        displacements=np.zeros_like(problem.rest),
    )


def advance(
    problem: ContactProblem,
    state: ContactState,
    length: float,
    velocities: Velocities,
    *,
    step_fraction: float = 0.02,
    tie_fraction: float = TOLERANCES.tie,
    stop: Callable[[ContactState], str | None] | None = None,
    max_events: int = 5000,
    progress: Callable[[float], None] | None = None,
) -> Advance:
    """Translate the bodies by velocities·ρ for ρ over [state.parameter, state.parameter + length].

    velocities: (f, 2) metres per unit ρ, or a callable giving them from the state at the start of
    each interval (Algorithm 1 recomputes the resisting bodies' directions after every event).
    stop: called after every event; a returned string ends the run with that reason.
    progress: called with the fraction of `length` done after every interval (it may raise to cancel).
    Returns the final state, the events, the frames and the work (4.12) done by each body, J.
    """
    # Many small dense matrices: threaded BLAS only adds synchronisation (10× slower on a
    # loaded 2-core machine), so the engine runs with one BLAS thread.
    phase = make_phase(state.parameter, length, step_fraction, tie_fraction)
    model = _PlanarModel(problem, velocities, phase)
    with threadpool_limits(limits=1, user_api="blas"):
        run = run_events(model, state, phase, stop=stop, max_events=max_events, progress=progress)
    return Advance(run.state, run.events, run.frames, run.frame_events, tuple(model.frame_work), model.work, run.stopped)


class _PlanarModel:
    """The planar engine as an interval model of `run_events`; it keeps the work done per body (4.12)
    and the slip rates of the last settled state (for its frame check)."""

    def __init__(self, problem: ContactProblem, velocities: Velocities, phase: Phase) -> None:
        self.problem = problem
        self.velocity_of = velocities if callable(velocities) else (lambda _state, v=np.asarray(velocities, float): v)
        self.phase = phase
        self.work = np.zeros(len(problem.bodies))
        self.frame_work = [self.work.copy()]
        self.rates: FrameRates | None = None  # of the last state, when known

    def parameter(self, state: ContactState) -> float:
        return state.parameter

    def begin(self, state: ContactState) -> Step[ContactState]:
        _check_frame(self.problem, state, None)  # the start: no tension, no tip overlapping the object, balanced
        state, cascade, self.rates = _settle(self.problem, state, self.velocity_of, self.phase.length)
        return Step(state, tuple(cascade))

    def step(self, state: ContactState) -> Step[ContactState]:
        if len(state.nodes) < 2:
            raise RunEnded("contact lost", state)
        phase, problem = self.phase, self.problem
        self.rates = None
        interval = _make_interval(problem, state, self.velocity_of(state), phase.length)
        hit, final, interval_work = _next_event(interval, phase.end, phase.step, phase.tie, phase.located)
        self.work += interval_work
        state = _state_at(interval, final)
        if hit is None:
            self.rates = _slip_rates(interval, final)
            return Step(state, (), end=True)
        located = tuple(ContactEvent(kind, problem.bodies[body].name, node, final.rho) for kind, node, body in hit)
        state = _apply(problem, interval, state, final, hit)
        try:
            state, cascade, self.rates = _settle(problem, state, self.velocity_of, phase.length)
        except AdvanceStopped as reason:  # from the velocities of the new configuration
            raise RunEnded(str(reason), state, located) from None
        return Step(state, located + tuple(cascade))

    def frame(self, state: ContactState) -> None:
        """Check the frame's invariants (ContactInvariantError if broken) and note the work done up to it."""
        _check_frame(self.problem, state, self.rates)
        self.frame_work.append(self.work.copy())

    def finish(self, frames: Sequence[ContactState]) -> None:
        pass
