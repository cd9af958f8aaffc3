"""What the viewer draws, independent of the solver's dimension and of viser.

A `SceneModel` is built once per scenario preview or result by an adapter (`planar.py` for 2D, `solid.py`
for 3D pickups, from results read by `app.lazy_result`). World frame: metres, +z up.

A model's `steps` are what the timeline, the panels and the camera need of every frame (label, phase,
parameter, tip poses, events); its `frames` are the whole frames (fields and contacts too), which for a
result are `LazyFrames`: built from the result when one is shown, so that a large result is never read
whole (one frame's fields and contacts per frame change).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol, overload

import numpy as np

from app.viewer.fields import FieldSource


@dataclass(frozen=True, eq=False)
class ObjectGeometry:
    """The object's drawn surface and how solver nodes map onto it.

    Attributes:
        rest_vertices_m: (V, 3) float32 surface vertices of the undeformed object.
        faces: (F, 3) int32 surface triangles, wound outwards.
        vertex_node: (V,) solver node behind each surface vertex (a node may own several vertices).
        marker_nodes_m: (n_nodes, 3) float32 where a node's markers, arrows and picks sit when undeformed
            (the top face of a 2D sheet, the node itself in 3D).
        outward: (n_nodes, 3) float32 unit vectors along which markers and arrows stand off the object so that
            it does not hide them (+z above a 2D sheet's top face, the outward surface normal in 3D; zero inside).
        pickable_nodes: node ids a finger may be placed on (the boundary loop in 2D, surface nodes in 3D).
        edge_nodes: (M, 2) node pairs drawn as lines: the sheet's top-face boundary in 2D, feature edges in 3D.
        size_m: a characteristic size (bounding-box diagonal), for marker and arrow sizes.
    """

    rest_vertices_m: np.ndarray
    faces: np.ndarray
    vertex_node: np.ndarray
    marker_nodes_m: np.ndarray
    outward: np.ndarray
    pickable_nodes: np.ndarray
    edge_nodes: np.ndarray
    size_m: float

    def displacement_3d(self, displacements_m: np.ndarray) -> np.ndarray:
        """(n_nodes, 3) displacement: a 2D field (n_nodes, 2) gets a zero z column."""
        if displacements_m.shape[1] == 3:
            return displacements_m
        return np.pad(displacements_m, ((0, 0), (0, 3 - displacements_m.shape[1])))

    def surface_vertices_m(self, displacements_m: np.ndarray) -> np.ndarray:
        """(V, 3) float32 deformed surface for node displacements (n_nodes, 2 or 3)."""
        return (self.rest_vertices_m + self.displacement_3d(displacements_m)[self.vertex_node]).astype(np.float32)

    def edge_segments_m(self, displacements_m: np.ndarray) -> np.ndarray:
        """(M, 2, 3) float32 edge lines of the object deformed by displacements_m (n_nodes, 2 or 3)."""
        ends = self.marker_nodes_m + self.displacement_3d(displacements_m)
        return ends[self.edge_nodes].astype(np.float32)

    def marker_positions_m(self, nodes: np.ndarray, displacements_m: np.ndarray) -> np.ndarray:
        """(k, 3) float32 deformed positions of `nodes` (on the object: picking, placements)."""
        nodes = np.asarray(nodes, dtype=np.int64)
        return (self.marker_nodes_m[nodes] + self.displacement_3d(displacements_m)[nodes]).astype(np.float32)

    def node_spacing_m(self) -> float:
        """Median length of the drawn surface's triangle edges, undeformed."""
        corners = self.rest_vertices_m[self.faces]
        return float(np.median(np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2)))

    def standoff_m(self) -> float:
        """How far markers and arrow heads stand off the object along `outward`: 1% of its size."""
        return 0.01 * self.size_m


@dataclass(frozen=True, eq=False)
class TipShape:
    """A fingertip surface in its own frame: contact side towards local +x (2D) or -z (3D)."""

    vertices_m: np.ndarray
    faces: np.ndarray
    radius_m: float


@dataclass(frozen=True, eq=False)
class FingerPose:
    """A fingertip's pose in the world: `position_m` (3,) of its centre, `wxyz` (4,) its rotation (R_world_tip)."""

    position_m: np.ndarray
    wxyz: np.ndarray


@dataclass(frozen=True, eq=False)
class FrameStep:
    """What the timeline knows of a frame without reading its fields and contacts: its slider label, phase,
    parameter (m of finger travel), the pose of each fingertip present and the indices of its events."""

    label: str
    phase: str
    parameter: float
    fingers: dict[str, FingerPose]
    events: tuple[int, ...] = ()


@dataclass(frozen=True, eq=False)
class FrameView:
    """One frame of the timeline, whole.

    Attributes:
        label: slider label, e.g. "12 · stick → slip (C) · F2 node 431".
        phase: "squeeze", "resistance", "preview", ...
        parameter: the phase's parameter (m of finger travel) at this frame.
        displacements_m: (n_nodes, 2 or 3) node displacements.
        fingers: pose of each fingertip present in this frame.
        contact_nodes: (N,) node ids in contact.
        contact_finger: (N,) name of the finger (or "table") touching each.
        contact_sliding: (N,) bool, True where the contact slides.
        contact_forces_n: (N, 3) force on the object at each contact, newtons.
        events: indices into SceneModel.events that happen at this frame.
    """

    label: str
    phase: str
    parameter: float
    displacements_m: np.ndarray
    fingers: dict[str, FingerPose]
    contact_nodes: np.ndarray
    contact_finger: tuple[str, ...]
    contact_sliding: np.ndarray
    contact_forces_n: np.ndarray
    events: tuple[int, ...] = ()

    @property
    def step(self) -> FrameStep:
        return FrameStep(self.label, self.phase, self.parameter, self.fingers, self.events)

    @classmethod
    def unsolved(cls, nodes: np.ndarray, fingers: dict[str, FingerPose], placements: dict[str, int]) -> FrameView:
        """The preview frame of a scenario not yet solved: undeformed, each finger touching its node, no force."""
        return cls(
            label="0 · scenario (not solved)",
            phase="preview",
            parameter=0.0,
            displacements_m=np.zeros_like(nodes),
            fingers=fingers,
            contact_nodes=np.array(list(placements.values()), dtype=np.int64),
            contact_finger=tuple(placements),
            contact_sliding=np.zeros(len(placements), dtype=bool),
            contact_forces_n=np.zeros((len(placements), 3)),
        )


EVENT_NAMES = {"A": "new contact", "B": "release", "C": "stick → slip", "D": "slip → stick"}
"""The thesis' event letters (§4.3, §5.4.2), spelled out: A a free node touches a body, B a contact lets go,
C a sticking contact starts to slide, D a sliding contact sticks."""
SUCCESS_STATUSES = frozenset({"completed", "resisted", "lifted"})
"""Statuses of a run that did what was asked; every other status is a failure or a refusal, shown as a warning."""


def body_label(body: str) -> str:
    """How a body is named on screen: the adversary finger as "adversary A", so it is never read as event A."""
    return "adversary A" if body == "A" else body


def event_caption(kind: str, body: str, node: int) -> str:
    """ "stick → slip (C) · F2 node 431": the event spelled out, its letter as the key, the body and the node."""
    return f"{EVENT_NAMES.get(kind, kind)} ({kind}) · {body_label(body)} node {node}"


@dataclass(frozen=True)
class EventView:
    """A contact event: `kind` A|B|C|D, the finger, the node, its phase and parameter, and the frame showing it."""

    kind: str
    finger: str
    node: int
    phase: str
    parameter: float
    frame: int


class ResultEvent(Protocol):
    """What the timeline reads of a result's contact event (`app.results.FrictionalEvent`, `PickupEvent`)."""

    @property
    def type(self) -> str: ...
    @property
    def body(self) -> str: ...
    @property
    def node(self) -> int: ...
    @property
    def phase(self) -> str: ...
    @property
    def parameter(self) -> float: ...


def timeline(events: Sequence[ResultEvent], frames: Sequence[tuple[str, Sequence[int]]]) -> tuple[list[str], tuple[EventView, ...]]:
    """The slider label of each frame, given as (phase, indices of its events), and the events, each shown
    at the first frame listing it. Labels: "12 · stick → slip (C) · F2 node 431" (the frame's first event, "(+k)" for
    more), else the phase, with "start" or "end" at its first or last frame ("0 · squeeze start")."""
    labels, frame_of_event = [], {}
    for k, (phase, indices) in enumerate(frames):
        for index in indices:
            frame_of_event.setdefault(index, k)
        if indices:
            first = events[indices[0]]
            more = f" (+{len(indices) - 1})" if len(indices) > 1 else ""
            labels.append(f"{k} · {event_caption(first.type, first.body, first.node)}{more}")
            continue
        previous = frames[k - 1][0] if k > 0 else None
        following = frames[k + 1][0] if k + 1 < len(frames) else None
        position = "start" if previous != phase else "end" if following != phase else ""
        labels.append(f"{k} · {phase} {position}".rstrip())
    views = tuple(
        EventView(kind=e.type, finger=e.body, node=e.node, phase=e.phase, parameter=e.parameter, frame=frame_of_event.get(i, 0))
        for i, e in enumerate(events)
    )
    return labels, views


@dataclass(frozen=True, eq=False)
class PlotSeries:
    """Per-frame curves: `x` (k,) the parameter accumulated over phases (m); per finger the force along its
    phase's translation (N) and the work it has done so far (J)."""

    x: np.ndarray
    force_along_translation_n: dict[str, np.ndarray]
    work_j: dict[str, np.ndarray]


class LazyFrames(Sequence[FrameView]):
    """`count` frames, frame k built by `build(k)` when it is asked for; the last one built is kept (a frame
    change shows it and a click then picks on it). Iterating builds every frame: read `SceneModel.steps`."""

    def __init__(self, count: int, build: Callable[[int], FrameView]) -> None:
        self._count = count
        self._build = build
        self._kept: tuple[int, FrameView] | None = None

    def __len__(self) -> int:
        return self._count

    @overload
    def __getitem__(self, index: int) -> FrameView: ...
    @overload
    def __getitem__(self, index: slice) -> Sequence[FrameView]: ...
    def __getitem__(self, index: int | slice) -> FrameView | Sequence[FrameView]:
        if isinstance(index, slice):
            return [self[k] for k in range(*index.indices(self._count))]
        k = index + self._count if index < 0 else index
        if not 0 <= k < self._count:
            raise IndexError(f"frame {index}: the timeline has {self._count} frames")
        if self._kept is None or self._kept[0] != k:
            self._kept = (k, self._build(k))
        return self._kept[1]


def largest_force_n(frames: Sequence[FrameView]) -> float:
    """The largest |force| at any contact of any of `frames`, N."""
    return max((float(np.linalg.norm(f.contact_forces_n, axis=1).max(initial=0.0)) for f in frames), default=0.0)


@dataclass(frozen=True, eq=False)
class SceneModel:
    """Everything a timeline shows: geometry, tips, frames, events, trajectories, plots and the status line.

    `steps` and `largest_force_n` (N) are derived from `frames` when not given, which reads every frame: an
    adapter of a result passes them with `LazyFrames`. `force_scale_m_per_n` draws the largest force of all
    frames at a fifth of the object's size. A solid's `node_mass_fractions` (n,) (lumped from its
    tetrahedra, summing to 1) give its centre of mass; `center_of_mass_m` (k, 3), its path over the frames
    (from the result's frames; None for a result written before they recorded it). `field_source` is what
    colouring by a field needs of the object (`fields.FieldSource`).
    """

    geometry: ObjectGeometry
    tips: dict[str, TipShape]
    frames: Sequence[FrameView]
    events: tuple[EventView, ...]
    trajectories_m: dict[str, np.ndarray]
    plots: PlotSeries | None
    status: str
    reason: str
    table_height_m: float | None = None
    steps: tuple[FrameStep, ...] = ()
    largest_force_n: float | None = None
    node_mass_fractions: np.ndarray | None = None
    center_of_mass_m: np.ndarray | None = None
    field_source: FieldSource | None = None
    force_scale_m_per_n: float = field(init=False)

    def __post_init__(self) -> None:
        if not self.steps:
            object.__setattr__(self, "steps", tuple(frame.step for frame in self.frames))
        if self.largest_force_n is None:
            object.__setattr__(self, "largest_force_n", largest_force_n(self.frames))
        largest = self.largest_force_n
        object.__setattr__(self, "force_scale_m_per_n", 0.2 * self.geometry.size_m / largest if largest > 0 else 0.0)

    def next_event_frame(self, frame: int, step: int) -> int:
        """The nearest frame after (step +1) or before (step -1) `frame` that shows an event or starts or
        ends a phase; `frame` itself at either end."""
        marks = sorted({e.frame for e in self.events} | self.phase_boundaries())
        if step > 0:
            return next((k for k in marks if k > frame), frame)
        return next((k for k in reversed(marks) if k < frame), frame)

    def phase_boundaries(self) -> set[int]:
        """Frames where a phase starts or ends."""
        bounds = {0, len(self.steps) - 1}
        for k in range(1, len(self.steps)):
            if self.steps[k].phase != self.steps[k - 1].phase:
                bounds |= {k - 1, k}
        return bounds
