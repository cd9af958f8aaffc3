"""A result read frame by frame: its typed document at once, each frame's contacts and fields on demand.

The summary of a large result is large itself: at 20,092 nodes and 1,200 frames of 600 contacts it is a
71 MB document, and parsing all of it through the result models takes 4.9 s (docs/benchmarks/viewer.md).
`open_result(path)` reads a version-2 summary without building its frames' contacts: the document's top
level and its frames are split into their JSON texts (msgspec, which skips a value without building it),
everything but the frames is validated through the result models, and each frame's *head* (phase,
parameter, events, each body's position and total force, and in 2D the work) through `FrictionalHead` or
`PickupHead`; the consistency rules of `app.results` are then checked on the heads. `frame(k)` validates
frame k's whole text through `FrictionalFrame` or `PickupFrame` when it is asked for (2-4 ms for 600
contacts) and `fields(k)` reads its fields from the store (`app.store`, one HDF5 chunk). A version-1
document, a fixed-contacts result or a typed result held in memory (`LazyResult.of`) is parsed whole
and served through the same methods.

A document that is refused is refused as `app.results.parse_result` refuses it: with its message,
naming the field (an invalid frame's message when `frame(k)` reads it); a store that is missing or not
the summary's raises `app.store.StoreError` naming the file, as `app.store.open_store` does.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Annotated, Any, Literal, Protocol

import msgspec
import numpy as np
from pydantic import TypeAdapter, ValidationError

from app.results import (
    FixedContactsResult,
    FrictionalFrame,
    FrictionalResult,
    PickupFrame,
    PickupResult,
    Result,
    ResultError,
    check_fields_placement,
    check_frames,
    check_trajectories,
    fingertip_paths,
    parse_result,
)
from app.store import DISPLACEMENTS, FrameFields, open_store_file

if TYPE_CHECKING:
    from hardware.trajectory import FingertipPaths

Index = Annotated[int, msgspec.Meta(ge=0)]


class BodyHead2D(msgspec.Struct, frozen=True, gc=False):
    position: tuple[float, float]
    force: tuple[float, float]


class BodyHead3D(msgspec.Struct, frozen=True, gc=False):
    position: tuple[float, float, float]
    force: tuple[float, float, float]


class FrictionalHead(msgspec.Struct, frozen=True, gc=False, rename={"bodies": "fingers"}):
    """A 2D frame without its contacts: what the timeline, the plots and the trajectories read."""

    phase: Literal["squeeze", "resistance"]
    parameter: float
    events: tuple[Index, ...]
    bodies: dict[Literal["F1", "F2", "A"], BodyHead2D]
    work: dict[Literal["F1", "F2", "A"], float]
    displacements: msgspec.Raw | None = None  # refused in a summary (app.results.check_fields_placement)


class PickupHead(msgspec.Struct, frozen=True, gc=False):
    """A 3D pickup frame without its contacts."""

    phase: Literal["rest", "squeeze", "lift", "carry"]
    parameter: float
    load_factor: float
    events: tuple[Index, ...]
    bodies: dict[Literal["F1", "F2", "table"], BodyHead3D]
    displacements: msgspec.Raw | None = None
    center_of_mass: tuple[float, float, float] | None = None


class BodyLike(Protocol):
    @property
    def position(self) -> tuple[float, ...]: ...
    @property
    def force(self) -> tuple[float, ...]: ...


class FrameHead(Protocol):
    """What every frame offers without its contacts: a head above, or a whole typed frame."""

    @property
    def phase(self) -> str: ...
    @property
    def parameter(self) -> float: ...
    @property
    def events(self) -> Sequence[int]: ...
    @property
    def bodies(self) -> Mapping[str, BodyLike]: ...


Frame = FrictionalFrame | PickupFrame


class _ContactForce(msgspec.Struct, gc=False):
    force: tuple[float, ...]


class _BodyForces(msgspec.Struct, gc=False):
    contacts: list[_ContactForce]


class _FrictionalForces(msgspec.Struct, gc=False, rename={"bodies": "fingers"}):
    bodies: dict[str, _BodyForces]


class _PickupForces(msgspec.Struct, gc=False):
    bodies: dict[str, _BodyForces]


@dataclass(frozen=True)
class _Analysis:
    """What reading a lazily read analysis needs: its frame model, head, forces-only frame and trajectory names."""

    frame: type[FrictionalFrame] | type[PickupFrame]
    head: type[FrictionalHead] | type[PickupHead]
    forces: type[_FrictionalForces] | type[_PickupForces]
    driven: Callable[[FrictionalResult | PickupResult], tuple[str, ...]]
    bodies: Callable[[FrictionalResult | PickupResult], set[str]]
    motion: Literal["planar", "pickup"]
    dimension: int


ANALYSES = {
    "frictional": _Analysis(
        FrictionalFrame, FrictionalHead, _FrictionalForces, lambda head: tuple(head.fingers), lambda head: set(head.fingers), "planar", 2
    ),
    "pickup": _Analysis(
        PickupFrame, PickupHead, _PickupForces, lambda head: ("F1", "F2"), lambda head: {*head.fingers, "table"}, "pickup", 3
    ),
}


@dataclass(eq=False)
class LazyResult:
    """A result frame by frame. `head` is the typed document without its frames and trajectories (its
    `frames` and `trajectories` are empty: they are `heads`, `frame(k)` and `trajectories`); `heads` the
    frames without their contacts (`FrictionalHead`, `PickupHead`, or the typed frames themselves when
    the result was parsed whole); `document` where it was read from (None: held in memory). Close it, or
    use it as a context manager."""

    head: Result
    heads: Sequence[FrameHead]
    trajectories: Mapping[str, Sequence[tuple[float, ...]]]
    document: Path | None
    _frame: Callable[[int], Frame]
    _fields: Callable[[int], FrameFields]
    _largest_force: Callable[[], float]
    _close: Callable[[], None] = lambda: None
    _largest: float | None = field(default=None, init=False)
    _closed: bool = field(default=False, init=False)

    @classmethod
    def of(cls, result: Result, document: Path | None = None) -> LazyResult:
        """A typed result held whole (fields inline, or a summary parsed whole with no store to read)."""
        if isinstance(result, FixedContactsResult):
            return cls(result, (), {}, document, _no_frame, _no_frame, lambda: 0.0)
        frames = result.frames

        def fields(k: int) -> FrameFields:
            displacements = frames[checked(k, len(frames), document)].displacements
            if displacements is None:
                raise ResultError(f"frame {k}: the document keeps its fields in a store; open it with open_result")
            return FrameFields(np.asarray(displacements, dtype=np.float64))

        head = result.model_copy(update={"frames": [], "trajectories": {}})
        return cls(
            head,
            frames,
            result.trajectories,
            document,
            lambda k: frames[checked(k, len(frames), document)],
            fields,
            lambda: largest_contact_force(frames, ANALYSES[result.analysis].dimension),
        )

    @property
    def n_frames(self) -> int:
        return len(self.heads)

    def frame(self, k: int) -> Frame:
        """Frame `k` typed, its contacts included (IndexError unless 0 ≤ k < n_frames; ResultError naming the
        field if invalid; ValueError once closed)."""
        self._check_open()
        return self._frame(k)

    def fields(self, k: int) -> FrameFields:
        """Frame `k`'s fields (IndexError unless 0 ≤ k < n_frames; ValueError once closed)."""
        self._check_open()
        return self._fields(k)

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"{self.document or 'the result'}: the result is closed")

    def largest_contact_force(self) -> float:
        """The largest |force| of any contact of any frame, N (reads every frame's contacts once, then remembered)."""
        if self._largest is None:
            self._largest = self._largest_force()
        return self._largest

    def fingertip_paths(self) -> FingertipPaths:
        """The driven fingers' paths through the frames, as the typed result's `fingertip_paths()` gives them."""
        if isinstance(self.head, FixedContactsResult):
            return self.head.fingertip_paths()
        return fingertip_paths(self.heads, ANALYSES[self.head.analysis].motion)  # type: ignore[arg-type]

    def close(self) -> None:
        self._closed = True
        self._close()

    def __enter__(self) -> LazyResult:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None, traceback: TracebackType | None) -> None:
        self.close()


def _no_frame(k: int) -> Any:
    raise IndexError(f"frame {k}: a fixed-contacts result has no frames")


def checked(k: int, n_frames: int, document: Path | None) -> int:
    if not 0 <= k < n_frames:
        raise IndexError(f"frame {k}: {document or 'the result'} has {n_frames} frames")
    return k


def largest_contact_force(frames: Sequence[Frame], dimension: int) -> float:
    """The largest |force| at any contact of `frames` (forces of `dimension` components), N; 0 without contacts."""
    forces = [contact.force for frame in frames for body in frame.bodies.values() for contact in body.contacts]
    return float(np.linalg.norm(np.asarray(forces, dtype=float).reshape(-1, dimension), axis=1).max(initial=0.0))


def open_result(path: Path, *, verify: bool = True) -> LazyResult:
    """The result document at `path`, either form, read frame by frame (see the module docstring); with
    `verify` (the default) a summary's store is checked against its SHA-256, which reads it once."""
    try:
        text = path.read_bytes()
    except OSError as error:
        raise ResultError(f"{path}: {error.strerror or error}") from None
    try:
        parts = msgspec.json.decode(text, type=dict[str, msgspec.Raw])
        schema = msgspec.json.decode(parts["schema"]) if "schema" in parts else None
        analysis = msgspec.json.decode(parts["analysis"]) if "analysis" in parts else None
    except (msgspec.DecodeError, msgspec.ValidationError):
        parts, schema, analysis = {}, None, None
    if schema != 2 or analysis not in ANALYSES or "frames" not in parts or "trajectories" not in parts:
        return LazyResult.of(whole(path, text), path)
    return read_summary(path, text, parts, ANALYSES[analysis], verify)


def whole(path: Path, text: bytes) -> Result:
    try:
        return parse_result(text)
    except ResultError as error:
        raise ResultError(f"{path}: {error}") from None


def read_summary(path: Path, text: bytes, parts: dict[str, msgspec.Raw], analysis: _Analysis, verify: bool) -> LazyResult:
    """A version-2 summary read lazily: its frames' texts kept, their heads and everything else validated."""
    frames_text, trajectories_text = parts.pop("frames"), parts.pop("trajectories")
    try:
        texts = msgspec.json.decode(frames_text, type=list[msgspec.Raw])
        names = msgspec.json.decode(trajectories_text, type=dict[str, msgspec.Raw])
        heads = msgspec.json.decode(frames_text, type=list[analysis.head])
    except (msgspec.DecodeError, msgspec.ValidationError) as error:
        whole(path, text)  # the models' message, naming the field, when they refuse it too
        raise ResultError(f"{path}: {located(error)}") from None
    head = whole(path, msgspec.json.encode({**parts, "frames": [], "trajectories": {name: [] for name in names}}))
    assert isinstance(head, (FrictionalResult, PickupResult)) and head.store is not None
    try:
        trajectories = TypeAdapter(type(head).model_fields["trajectories"].annotation).validate_json(bytes(trajectories_text))
    except ValidationError as error:
        raise ResultError(f"{path}: {described(error, 'trajectories')}") from None
    try:
        check_fields_placement(head.schema_, head.store, heads)  # type: ignore[arg-type]
        check_frames(heads, len(head.events), len(head.mesh.nodes), set(head.phases), analysis.bodies(head))  # type: ignore[arg-type]
        check_trajectories(trajectories, heads, analysis.driven(head))  # type: ignore[arg-type]
    except ValueError as error:
        raise ResultError(f"{path}: {error}") from None
    shape = (len(heads), len(head.mesh.nodes), analysis.dimension)
    _, file = open_store_file(path, head.store, shape, verify=verify)
    displacements = file[DISPLACEMENTS]

    def frame(k: int) -> Frame:
        try:
            return analysis.frame.model_validate_json(bytes(texts[checked(k, len(texts), path)]))
        except ValidationError as error:
            raise ResultError(f"{path}: {described(error, f'frames.{k}')}") from None

    def fields(k: int) -> FrameFields:
        return FrameFields(displacements[checked(k, len(texts), path)])

    def largest_force() -> float:
        frames = msgspec.json.decode(frames_text, type=list[analysis.forces])
        components = (x for f in frames for body in f.bodies.values() for contact in body.contacts for x in contact.force)
        forces = np.fromiter(components, dtype=float).reshape(-1, analysis.dimension)
        return float(np.linalg.norm(forces, axis=1).max(initial=0.0))

    return LazyResult(head, heads, trajectories, path, frame, fields, largest_force, file.close)


def described(error: ValidationError, where: str) -> str:
    """A part of a document validated alone, each problem named from the document's top (`frames.3.fingers.F1.position: ...`)."""
    return "; ".join(
        f"{'.'.join([where, *(str(part) for part in problem['loc'])])}: {problem['msg'].removeprefix('Value error, ')}"
        for problem in error.errors()
    )


MSGSPEC_LOCATION = re.compile(r"^(?P<message>.*) - at `\$(?P<path>[^`]*)`$")


def located(error: msgspec.MsgspecError) -> str:
    """A msgspec error as the models word theirs, the field first: `frames.3.events: Expected int, got str`."""
    match = MSGSPEC_LOCATION.match(str(error))
    if match is None:
        return f"frames: {error}"
    path = re.sub(r"\[(\d+|\.\.\.)\]", r".\1", match["path"]).lstrip(".")
    return f"frames.{path}: {match['message'].replace('`', '')}"
