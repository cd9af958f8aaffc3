"""The frictional analysis of a 2D scenario: event-driven squeeze, then Algorithm 1 against the adversary."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from app.results import (
    EventCounts,
    ForceAlongTranslation,
    FrictionalEvent,
    FrictionalFrame,
    FrictionalPhase,
    FrictionalResult,
    PlacedFinger,
    PlanarBody,
    PlanarContact,
    PlanarMesh,
)
from app.scenario import Scenario, ScenarioError
from solver.contact.engine import Body, ContactInvariantError, NonConvergenceError
from solver.contact.planar import advance, initial_state
from solver.contact.planar_frames import nodes_inside_tip
from solver.contact.planar_state import Advance, ContactProblem, ContactState
from solver.grasp import ADVERSARY, outward_normal, resist_adversary, touching_center
from solver.mesh import Mesh2D
from solver.reduced import ContactReduction
from solver.squeeze import pure_squeeze, stable_squeeze
from solver.tips import CircularTip, largest_touching_radius

FINGER_NAMES = ("F1", "F2", "A")
Progress = Callable[[str, float], None]


def _phase_progress(progress: Progress | None, phase: str) -> Callable[[float], None] | None:
    return None if progress is None else (lambda fraction: progress(phase, fraction))


def squeeze_velocities(scenario: Scenario, red: ContactReduction, i: int, j: int) -> tuple[np.ndarray, float]:
    """(2, 2) velocities of F1, F2 per unit parameter and the parameter length of the pre-grasp."""
    squeeze = scenario.squeeze
    if squeeze.kind == "given":
        translations = np.array([squeeze.F1, squeeze.F2], dtype=float)
        length = float(np.linalg.norm(translations))
        return translations / length, length
    direction = (stable_squeeze if squeeze.kind == "stable" else pure_squeeze)(red, i, j).direction
    return direction.reshape(2, 2), float(squeeze.depth)


def check_tip_fits(problem: ContactProblem, positions: np.ndarray, finger: int, node: int, center: np.ndarray) -> None:
    """Refuse (ScenarioError naming `fingers.<name>`) a tip centred at `center` to touch `node` that
    overlaps the object, whose nodes are at `positions` (n, 2): see `solver.contact.planar.initial_state`
    for why an overlap is refused rather than resolved."""
    model = problem.bodies[finger]
    inside, depths = nodes_inside_tip(problem, positions, center, model.shape, np.array([node]))
    if len(inside) == 0:
        return
    others = positions[np.setdiff1d(problem.boundary, [node])]
    fits = largest_touching_radius(positions[node], outward_normal(positions, problem.boundary, node), others)
    listed = ", ".join(str(int(q)) for q in inside)
    raise ScenarioError(
        f"fingers.{model.name}: its tip (tip_radius {model.shape.radius:.6g} m) touching node {node} overlaps the "
        f"object: boundary nodes {listed} are inside it (up to {1e3 * depths.max():.3g} mm deep); a round tip "
        f"touching node {node} along the boundary normal fits up to radius {fits:.6g} m — place it elsewhere or make it smaller"
    )


def add_adversary(state: ContactState, mesh: Mesh2D, node: int, radius: float) -> ContactState:
    """The state with A's tip touching `node` of the deformed object from outside (a new sticking contact)."""
    if node in state.nodes.tolist():
        raise ScenarioError(f"fingers.A: node {node} is already in contact with a grasping finger")
    deformed = mesh.nodes + state.displacements
    center = touching_center(deformed, mesh.boundary, node, radius)
    return replace(
        state,
        centers=np.vstack([state.centers, center]),
        nodes=np.append(state.nodes, node),
        body=np.append(state.body, ADVERSARY),
        sliding=np.append(state.sliding, False),
        slip_sign=np.append(state.slip_sign, 0.0),
        relative=np.vstack([state.relative, deformed[node] - center]),
        forces=np.vstack([state.forces, np.zeros(2)]),
    )


@dataclass(frozen=True, eq=False)
class FrictionalRun:
    """The engine's record of a frictional scenario: the fingers, the problems of the phases, each
    phase's run (squeeze, resistance) in order, and Algorithm 1's status and reason."""

    models: tuple[Body, ...]
    problems: dict[str, ContactProblem]
    phases: tuple[tuple[str, Advance], ...]
    status: str
    reason: str


def solve_frictional(
    scenario: Scenario, mesh: Mesh2D, red: ContactReduction, nodes: dict[str, int], progress: Progress | None = None
) -> FrictionalResult:
    """Pre-grasp squeeze then Algorithm 1. progress(phase, fraction) is called as the work goes on."""
    return frictional_result(scenario, mesh, nodes, run_frictional(scenario, mesh, red, nodes, progress))


def run_frictional(
    scenario: Scenario, mesh: Mesh2D, red: ContactReduction, nodes: dict[str, int], progress: Progress | None = None
) -> FrictionalRun:
    """The engine runs of `solve_frictional`. Every frame satisfies the engine's invariants
    (`solver.contact.planar.check_invariants`); a tip that overlaps the object where it is placed is refused
    with a ScenarioError naming `fingers.<name>`, and a broken invariant or a stalled engine with one
    starting `solver:`."""
    fingers = scenario.fingers
    models = tuple(
        Body(name, CircularTip(getattr(fingers, name).tip_radius), getattr(fingers, name).mu)
        for name in FINGER_NAMES
        if getattr(fingers, name) is not None
    )
    grasping = ContactProblem(red, mesh.boundary, models[:2])
    problems = {"squeeze": grasping}
    centers = np.array(
        [touching_center(mesh.nodes, mesh.boundary, nodes[name], models[k].shape.radius) for k, name in enumerate(("F1", "F2"))]
    )
    for k, name in enumerate(("F1", "F2")):
        check_tip_fits(grasping, mesh.nodes, k, nodes[name], centers[k])
    engine = dict(step_fraction=scenario.solver.step_fraction, max_events=scenario.solver.max_events)
    phases: list[tuple[str, Advance]] = []
    status, reason = "completed", "squeeze completed"
    try:
        state = initial_state(grasping, centers, [[nodes["F1"]], [nodes["F2"]]])
        if scenario.squeeze is not None:
            velocities, length = squeeze_velocities(scenario, red, nodes["F1"], nodes["F2"])
            squeeze = advance(grasping, state, length, velocities, progress=_phase_progress(progress, "squeeze"), **engine)
            phases.append(("squeeze", squeeze))
            state = squeeze.state
            if squeeze.stopped is not None:
                status, reason = "failed", f"squeeze stopped: {squeeze.stopped}"
        if scenario.adversary is not None and status != "failed":
            problem = ContactProblem(red, mesh.boundary, models)
            problems["resistance"] = problem
            start = add_adversary(replace(state, parameter=0.0), mesh, nodes["A"], models[ADVERSARY].shape.radius)
            check_tip_fits(problem, mesh.nodes + start.displacements, ADVERSARY, nodes["A"], start.centers[ADVERSARY])
            adversary = scenario.adversary
            run = resist_adversary(
                problem,
                start,
                np.array(adversary.translation),
                adversary.kind,
                None if adversary.f2_direction is None else np.array(adversary.f2_direction),
                progress=_phase_progress(progress, "resistance"),
                **engine,
            )
            phases.append(("resistance", run.advance))
            status, reason = run.status, run.reason
    except (NonConvergenceError, ContactInvariantError) as error:
        raise ScenarioError(f"solver: {error}") from None
    return FrictionalRun(models, problems, tuple(phases), status, reason)


def frictional_result(scenario: Scenario, mesh: Mesh2D, nodes: dict[str, int], run: FrictionalRun) -> FrictionalResult:
    """The result of a frictional run on `mesh` from the first-contact `nodes` (docs/reference/scenario-format.md)."""
    models = run.models
    events: list[FrictionalEvent] = []
    frames: list[FrictionalFrame] = []
    for phase, phase_run in run.phases:
        offset = len(events)
        events += [FrictionalEvent(type=e.type, body=e.body, node=e.node, parameter=e.parameter, phase=phase) for e in phase_run.events]
        frames += [
            frictional_frame(frame, models, phase, [offset + k for k in indices], work)
            for frame, indices, work in zip(phase_run.frames, phase_run.frame_events, phase_run.frame_work)
        ]
    phases = {phase: phase_summary(phase_run, models) for phase, phase_run in run.phases}
    totals = phases["resistance"] if "resistance" in phases else phases[run.phases[0][0]]
    return FrictionalResult(
        analysis="frictional",
        name=scenario.name,
        status=run.status,
        reason=run.reason,
        mesh=PlanarMesh(nodes=mesh.nodes.tolist(), triangles=mesh.triangles.tolist(), boundary=mesh.boundary.tolist()),
        material=scenario.material,
        fingers={m.name: PlacedFinger(node=nodes[m.name], tip_radius=m.shape.radius, mu=m.mu) for m in models},
        events=events,
        frames=frames,
        trajectories={m.name: [f.bodies[m.name].position for f in frames if m.name in f.bodies] for m in models},
        phases=phases,
        work=totals.work,
        counts=totals.counts,
        force_along_translation=totals.force_along_translation,
    )


def phase_summary(run: Advance, models: tuple[Body, ...]) -> FrictionalPhase:
    """A phase's parameter range, event counts and, per finger, its work, translation and the force along it
    at the phase's start and end (a finger that does not move has no force along its translation)."""
    first, last = run.frames[0], run.frames[-1]
    counts = Counter(e.type for e in run.events)
    translations, along = {}, {}
    for k, model in enumerate(models[: len(first.centers)]):
        translation = last.centers[k] - first.centers[k]
        translations[model.name] = translation.tolist()
        distance = np.linalg.norm(translation)
        if distance > 0:
            unit = translation / distance
            along[model.name] = ForceAlongTranslation(start=float(first.body_force(k) @ unit), end=float(last.body_force(k) @ unit))
    return FrictionalPhase(
        parameter_range=(first.parameter, last.parameter),
        counts=EventCounts(**{kind: counts.get(kind, 0) for kind in "ABCD"}),
        work={m.name: float(run.work[k]) for k, m in enumerate(models[: len(run.work)])},
        translations=translations,
        force_along_translation=along,
    )


def frictional_frame(
    state: ContactState, models: tuple[Body, ...], phase: str, event_indices: list[int], work: np.ndarray
) -> FrictionalFrame:
    """One frame: each tip present (centre, contacts with their mode and force, total force), the (n, 2)
    displacements and each finger's accumulated `work` (f,) J."""
    bodies = {}
    for k in range(len(state.centers)):
        mine = np.flatnonzero(state.body == k)
        bodies[models[k].name] = PlanarBody(
            position=state.centers[k].tolist(),
            contacts=[
                PlanarContact(node=int(state.nodes[t]), mode="slide" if state.sliding[t] else "stick", force=state.forces[t].tolist())
                for t in mine
            ],
            force=state.body_force(k).tolist(),
        )
    return FrictionalFrame(
        phase=phase,
        parameter=state.parameter,
        events=event_indices,
        bodies=bodies,
        displacements=state.displacements.tolist(),
        work={m.name: float(work[k]) for k, m in enumerate(models[: len(work)])},
    )
