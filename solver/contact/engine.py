"""The event engines' shared skeleton: bodies, events, errors, the phase, the advance loop, ties and roots.

Both engines (planar, `solver.contact.planar`, thesis §4.3; solid, `solver.contact.solid`, §5.4)
are an *interval model* driven by `run_events`: between two event times the contact configuration
is fixed and the model locates the next event exactly; at an event time it makes the transitions
and settles the zero-length cascade. The loop (frames, the stop and progress callbacks, the event
budget, ending cleanly) is written once, here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Generic, Literal, Protocol, Sequence, TypeVar

import numpy as np

from solver.contact.tolerances import TOLERANCES

if TYPE_CHECKING:
    from solver.tips import TipShape
    from solver.tips3d import ContactShape


EventType = Literal["A", "B", "C", "D"]


EventLabel = tuple[EventType, int, int]
"""An event to make: (type, node id, body index)."""

EventRoot = tuple[float, EventType, int, int]
"""A located event function root: (ρ, type, node id, body index)."""


EVENT_ORDER = {"A": 0, "B": 1, "C": 2, "D": 3}


class AdvanceStopped(Exception):
    """Raised by a velocity callback to end `advance` cleanly; its message becomes `stopped`."""


class NonConvergenceError(RuntimeError):
    """The event engine could not make progress; names the node and event involved."""

    def __init__(self, message: str, node: int | None = None, event: str | None = None) -> None:
        super().__init__(message)
        self.node = node
        self.event = event


class ContactInvariantError(ValueError):
    """A contact state that breaks one of the engine's invariants (see `check_invariants`).

    invariant: "penetration", "tension", "cone", "off_cone", "slip_direction" or "equilibrium";
    violations: body name → node ids that break it (an empty tuple for the whole-body
    equilibrium, under the body name ""); body, nodes: the first entry; parameter: ρ of the state.
    """

    def __init__(self, message: str, invariant: str, violations: dict[str, tuple[int, ...]], parameter: float) -> None:
        super().__init__(message)
        self.invariant = invariant
        self.violations = dict(violations)
        self.body, self.nodes = next(iter(self.violations.items()), ("", ()))
        self.parameter = parameter


BodyShape = TypeVar("BodyShape", bound="TipShape | ContactShape | None", covariant=True)


@dataclass(frozen=True)
class Body(Generic[BodyShape]):
    """A rigid contact body (a fingertip, a finger's platen, the table): its shape and Coulomb coefficient μ.

    shape: the surface contact nodes stick to or slide on, in the body's frame: a planar
    `solver.tips.TipShape` or a solid `solver.tips3d.ContactShape`; None (planar engine only) makes
    a bonded support whose nodes never slide and never release (glue). The planar engine's bodies
    are `Body[TipShape | None]`, the solid's `Body[ContactShape]`.
    mu: ≥ 0, 0 frictionless; np.inf (planar engine only): never slides.
    """

    name: str
    shape: BodyShape
    mu: float = 0.0

    def __post_init__(self) -> None:
        if not (self.mu >= 0.0):  # also refuses NaN
            raise ValueError(f"mu of body {self.name} must be >= 0, got {self.mu}")

    @property
    def bonded(self) -> bool:
        return self.shape is None


@dataclass(frozen=True)
class ContactEvent:
    type: EventType
    body: str
    node: int
    parameter: float


def check_event_count(events: Sequence[ContactEvent], max_events: int) -> None:
    """The progress guarantee of both engines: more than `max_events` events raise NonConvergenceError."""
    if len(events) > max_events:
        last = events[-1]
        raise NonConvergenceError(
            f"more than {max_events} events (last: {last.type} at node {last.node}, parameter {last.parameter:.12g})",
            node=last.node,
            event=last.type,
        )


def _earliest(roots: Sequence[EventRoot], tie: float) -> tuple[list[EventLabel], float] | tuple[None, None]:
    """The events within `tie` of the earliest root, in the order (type, body, node), and that root's ρ; (None, None) without roots."""
    if not roots:
        return None, None
    first = min(root[0] for root in roots)
    together = sorted(
        {(kind, node, body) for rho, kind, node, body in roots if rho <= first + tie},
        key=lambda item: (EVENT_ORDER[item[0]], item[2], item[1]),
    )
    return together, first


def _root(function: Callable[[float], float], a: float, b: float, tolerance: float) -> float:
    """Brent's root in [a, b] of an event function positive at a and ≤ 0 at b (as sampled).

    Re-solving at b from another guess can move a value sampled at the round-off level to the
    other side of zero; the crossing is then at b itself.
    """
    if function(b) > 0:
        return b
    from scipy.optimize import brentq  # scipy.optimize: 0.15-0.4 s of imports, paid only by a run that needs a root

    return brentq(function, a, b, xtol=tolerance, rtol=4 * np.finfo(float).eps)


@dataclass(frozen=True)
class Phase:
    """One engine call: ρ from `start` over `length`, and the widths it works with.

    step: the sampling width of sliding intervals (step_fraction·length); tie: events closer than
    this are one event time (tie_fraction·length); located: events are located to this width
    (`EngineTolerances.located`·length).
    """

    start: float
    length: float
    step: float
    tie: float
    located: float

    @property
    def end(self) -> float:
        return self.start + self.length

    def done(self, parameter: float) -> bool:
        """True when `parameter` is at the phase's end (within `located`), or the phase is empty."""
        return self.length == 0 or parameter >= self.end - self.located

    def fraction(self, parameter: float) -> float:
        return (parameter - self.start) / self.length


def make_phase(start: float, length: float, step_fraction: float, tie_fraction: float) -> Phase:
    """The phase of an engine call, its arguments checked (ValueError naming the one that is wrong)."""
    if not (np.isfinite(length) and length >= 0):
        raise ValueError(f"length must be finite and >= 0, got {length}")
    if not 0 < step_fraction <= 1:
        raise ValueError(f"step_fraction must be in (0, 1], got {step_fraction}")
    if not (np.isfinite(tie_fraction) and tie_fraction >= 0):
        raise ValueError(f"tie_fraction must be finite and >= 0, got {tie_fraction}")
    scale = max(length, TOLERANCES.scale_floor)
    return Phase(start, length, step_fraction * length, tie_fraction * scale, TOLERANCES.located * scale)


S = TypeVar("S")


@dataclass(frozen=True, eq=False)
class Step(Generic[S]):
    """What an interval model returns for one event time: the settled state there and the events
    made (the located ones, then the cascade); `end`: no event before the phase's end (`state` is there)."""

    state: S
    events: tuple[ContactEvent, ...]
    end: bool = False


class RunEnded(Exception, Generic[S]):
    """Raised by an interval model to end the run cleanly: `reason` becomes `stopped`, `state` (of the
    model's state type) the final state and `events` (made on the way to it) are kept."""

    def __init__(self, reason: str, state: S, events: Sequence[ContactEvent] = ()) -> None:
        super().__init__(reason)
        self.reason = reason
        self.state = state
        self.events = tuple(events)


class IntervalModel(Protocol[S]):
    """An engine's intervals: how a run starts, steps from event time to event time, and records frames."""

    def parameter(self, state: S) -> float:
        """ρ of a state."""
        ...

    def begin(self, state: S) -> Step[S]:
        """Check the start and settle its zero-length transitions."""
        ...

    def step(self, state: S) -> Step[S]:
        """Locate the next event in the phase (or its end), make it and settle the cascade."""
        ...

    def frame(self, state: S) -> None:
        """Called for every frame before it is recorded (the model checks or annotates it)."""
        ...

    def finish(self, frames: Sequence[S]) -> None:
        """Called once with the recorded frames at the end of the run."""
        ...


@dataclass(frozen=True, eq=False)
class EventRun(Generic[S]):
    """The outcome of `run_events`: the final state, the events, the frames (the start, the state after
    each event time, the end; frame_events[k]: indices into `events` of frame k) and why it stopped early."""

    state: S
    events: tuple[ContactEvent, ...]
    frames: tuple[S, ...]
    frame_events: tuple[tuple[int, ...], ...]
    stopped: str | None


def run_events(
    model: IntervalModel[S],
    state: S,
    phase: Phase,
    *,
    stop: Callable[[S], str | None] | None = None,
    max_events: int = 5000,
    progress: Callable[[float], None] | None = None,
) -> EventRun[S]:
    """The advance loop shared by the engines: from event time to event time until the phase's end.

    stop: called after every event time; a returned string ends the run with that reason.
    progress: called with the fraction of the phase done after every interval (it may raise to
    cancel). An `AdvanceStopped` (from a velocity callback) or a model's `RunEnded` ends the run
    cleanly; its last state is recorded as the final frame.
    """
    events: list[ContactEvent] = []
    frames = [state]
    frame_events: list[tuple[int, ...]] = [()]
    framed = 0  # events up to this index belong to recorded frames
    stopped: str | None = None

    def record(current: S) -> None:
        nonlocal framed
        model.frame(current)
        frames.append(current)
        frame_events.append(tuple(range(framed, len(events))))
        framed = len(events)

    try:
        started = model.begin(state)
        state = started.state
        events.extend(started.events)
        if started.events:
            record(state)
            if stop is not None:  # the starting cascade may already end the run
                stopped = stop(state)
        while stopped is None and not phase.done(model.parameter(state)):
            step = model.step(state)
            state = step.state
            if progress is not None:
                progress(phase.fraction(model.parameter(state)))
            if step.end:
                break
            events.extend(step.events)
            record(state)
            check_event_count(events, max_events)
            if stop is not None:
                stopped = stop(state)
    except AdvanceStopped as reason:
        stopped = str(reason)
    except RunEnded as ended:
        # An except clause takes no type argument (ended is a RunEnded[Any]): the model raises it with its own state.
        state, stopped = ended.state, ended.reason
        events.extend(ended.events)
    if frames[-1] is not state or framed < len(events):
        record(state)
    model.finish(frames)
    return EventRun(state, tuple(events), tuple(frames), tuple(frame_events), stopped)
