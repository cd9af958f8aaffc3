"""Result documents (JSON): what a solve returns, typed.

One model per analysis, told apart by `analysis` in the `Result` union: `FrictionalResult` (2D
event-driven squeeze and Algorithm 1, `app.frictional`), `PickupResult` (3D, Algorithm 2,
`app.pickup`) and `FixedContactsResult` (2D fixed point contacts, `app.solve`). The producers build
them; the CLI, the viewer, the console and the hardware read them; `model_dump(mode="json")` is the
JSON document (docs/reference/scenario-format.md; its JSON Schema is `result_json_schema`). Units:
metres, newtons, joules, square metres, seconds; positions in the solver's frame.

A document comes in two forms, told apart by `"schema"`. Version 1 (`INLINE_SCHEMA_VERSION`) holds every
frame's fields (`displacements`) inline: the form a solve returns and `softgrasp solve` prints. Version 2 (`RESULT_SCHEMA_VERSION`, what `softgrasp solve -o` writes) is a summary: the same
document without the frames' fields, which are in the HDF5 file its `store` names (`app.store`,
docs/reference/result-files.md): what `softgrasp solve -o` writes, the console stores and serves and the
viewer reads frame by frame (`app.lazy_result`). Both are read.

The attributes speak the code's vocabulary where the JSON keeps its historical keys: a 2D event's
`body` and a 2D frame's `bodies` are `"finger"` and `"fingers"` in JSON (3D: `"body"`, `"bodies"`).

Reading is strict as for scenarios: unknown keys, missing fields and non-finite numbers are refused, and
so is a document whose parts disagree (an event index past the events, a frame phase without its summary,
displacements not one per node, a trajectory that is not the tip's frame positions, fields inline in a
summary or missing from an inline document). `parse_result` raises `ResultError` naming the field.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Annotated, Any, Literal, Union

from pydantic import ConfigDict, Field, TypeAdapter, ValidationError, model_validator

from app.scenario import Material, Point2, Point3, SolidMaterial, Strict
from hardware.errors import TrajectoryFormatError
from solver.contact.engine import EventType
from solver.pickup import LiftCriterion, Status as PickupStatus
from solver.resistance import ResistanceKind

if TYPE_CHECKING:
    from hardware.trajectory import FingertipPaths

Triangle = tuple[int, int, int]
Tetrahedron = tuple[int, int, int, int]
FingerName = Literal["F1", "F2", "A"]
DrivenFinger = Literal["F1", "F2"]
BodyName = Literal["F1", "F2", "table"]
ContactMode = Literal["stick", "slide"]
FrictionalPhaseName = Literal["squeeze", "resistance"]
PickupPhaseName = Literal["rest", "squeeze", "lift", "carry"]
NodeId = Annotated[int, Field(ge=0)]
EventIndex = Annotated[int, Field(ge=0)]
Count = Annotated[int, Field(ge=0)]

INLINE_SCHEMA_VERSION = 1
"""The self-contained document: every frame's fields inline (a solve's result, the console's, `softgrasp solve`'s output)."""
RESULT_SCHEMA_VERSION = 2
"""The document `softgrasp solve -o` writes: a summary whose frames' fields are in the store file it names (`app.store`)."""
SchemaVersion = Literal[1, 2]


class ResultError(ValueError):
    """A result document that cannot be used; the message names the offending field."""


def _absent_when_none(value: Any) -> bool:
    return value is None


class Record(Strict):
    """Frozen, unknown keys refused, finite numbers only; an attribute may be spelled otherwise in JSON (its alias)."""

    model_config = ConfigDict(validate_by_name=True, validate_by_alias=True, serialize_by_alias=True)


class EventCounts(Record):
    """Contact events of a phase by type (A: contact made, B: lost, C: stick to slip, D: slip to stick)."""

    A: Count
    B: Count
    C: Count
    D: Count


class ForceAlongTranslation(Record):
    """The total force a finger exerts on the object projected on its straightened translation, N (Table 4.1)."""

    start: float
    end: float


class StoreReference(Record):
    """The store file of a version-2 document (`app.store`): its name in the document's folder, its size
    (bytes) and SHA-256 (hex), and the `id` written in it. A store that does not match is refused."""

    file: str = Field(pattern=r"^[^/\\]*[^/\\.][^/\\]*$")  # a file name beside the document: no folders, not . or ..
    size: Count
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    id: str = Field(pattern=r"^[0-9a-f]{32}$")


class PlacedFinger(Record):
    """A fingertip as placed: its first-contact node, tip radius (m) and friction coefficient μ."""

    node: NodeId
    tip_radius: float = Field(gt=0.0)
    mu: float = Field(ge=0.0)


# --------------------------------------------------------------------------- frictional (2D)


class PlanarMesh(Record):
    """The 2D mesh: `nodes` (n, 2) m, `triangles` (t, 3) node ids, `boundary` the boundary loop's node ids."""

    nodes: list[Point2]
    triangles: list[Triangle]
    boundary: list[NodeId]


class FrictionalEvent(Record):
    """A contact event of `body` (JSON `"finger"`) at `node`, at `parameter` of `phase`."""

    type: EventType
    body: FingerName = Field(alias="finger")
    node: NodeId
    parameter: float
    phase: FrictionalPhaseName


class PlanarContact(Record):
    """A contact node of a finger: sticking or sliding, and the force (2,) on the object there, N."""

    node: NodeId
    mode: ContactMode
    force: Point2


class PlanarBody(Record):
    """A fingertip in a frame: its centre (2,) m, its contacts and their total force (2,) N."""

    position: Point2
    contacts: list[PlanarContact]
    force: Point2


class FrictionalFrame(Record):
    """The configuration at one parameter value: the start of a phase, one per event time (simultaneous
    and cascading events share a frame) or its end.

    `events` index the result's events; `bodies` (JSON `"fingers"`) are the tips present; `displacements`
    (n, 2) m, one per node (inline in a version-1 document, None in a summary: they are in its store);
    `work` is each finger's work accumulated over the phase, J (eq. 4.12).
    """

    phase: FrictionalPhaseName
    parameter: float
    events: list[EventIndex]
    bodies: dict[FingerName, PlanarBody] = Field(alias="fingers")
    displacements: list[Point2] | None = Field(None, exclude_if=_absent_when_none)
    work: dict[FingerName, float]


class FrictionalPhase(Record):
    """A phase's summary: its parameter range (squeeze: the norm of (δ1, δ2), m; resistance: A's travel, m),
    event counts, each finger's work (J), translation (2,) m and force along it (start and end)."""

    parameter_range: tuple[float, float]
    counts: EventCounts
    work: dict[FingerName, float]
    translations: dict[FingerName, Point2]
    force_along_translation: dict[FingerName, ForceAlongTranslation]


class FrictionalResult(Record):
    """The frictional analysis of a 2D scenario: the event-driven squeeze (§4.3), then Algorithm 1 against
    the adversary A. `trajectories` holds each finger's tip centre at every frame it is in; `work`,
    `counts` and `force_along_translation` repeat the resistance phase's (the squeeze's without one)."""

    schema_: SchemaVersion = Field(INLINE_SCHEMA_VERSION, alias="schema")
    analysis: Literal["frictional"]
    name: str
    status: Literal["completed", "resisted", "failed"]
    reason: str
    mesh: PlanarMesh
    material: Material
    fingers: dict[FingerName, PlacedFinger]
    events: list[FrictionalEvent]
    frames: list[FrictionalFrame]
    trajectories: dict[FingerName, list[Point2]]
    phases: dict[FrictionalPhaseName, FrictionalPhase] = Field(min_length=1)
    work: dict[FingerName, float]
    counts: EventCounts
    force_along_translation: dict[FingerName, ForceAlongTranslation]
    store: StoreReference | None = Field(None, exclude_if=_absent_when_none)

    @model_validator(mode="after")
    def _consistent(self) -> FrictionalResult:
        check_fields_placement(self.schema_, self.store, self.frames)
        check_frames(self.frames, len(self.events), len(self.mesh.nodes), set(self.phases), set(self.fingers))
        check_trajectories(self.trajectories, self.frames, tuple(self.fingers))
        return self

    def fingertip_paths(self) -> FingertipPaths:
        """F1's and F2's tip centres at every frame: the fingers turn at every event (Algorithm 1)."""
        return fingertip_paths(self.frames, "planar")


# --------------------------------------------------------------------------- pickup (3D)


class SolidMeshCounts(Record):
    nodes: Count
    surface_nodes: Count
    tets: Count
    faces: Count


class SolidMesh(Record):
    """The tetrahedral mesh turned onto the table: `nodes` (n, 3) m, `tets` (t, 4) and `surface` (f, 3) node ids."""

    nodes: list[Point3]
    tets: list[Tetrahedron]
    surface: list[Triangle]
    counts: SolidMeshCounts


class Table(Record):
    """The plane 𝒫 the object rests on: its height z (m), the surface triangle the object stood on, μ_P."""

    height: float
    triangle: Triangle
    mu: float = Field(ge=0.0)


class ForceClosure(Record):
    """The force-closure test of the first contacts: the flag, the rank of the primitive wrenches and the
    LP margin t* (> 0 iff it holds; dimensionless)."""

    force_closure: bool
    rank: Count
    margin: float


class LiftTest(Record):
    """One lift test (§5.4.3) at squeeze depth `parameter` (m): |C| finger `contacts`, |P| `sliding`, their
    tributary areas (m²), the `criterion` and its sliding `ratio`, whether it passed and why."""

    parameter: float
    contacts: Count
    sliding: Count
    contact_area: float = Field(ge=0.0)
    sliding_area: float = Field(ge=0.0)
    criterion: LiftCriterion
    ratio: float
    passed: bool
    reason: str


class PickupEvent(Record):
    """A contact event of `body` (F1, F2 or the table) at `node`, at `parameter` of `phase`."""

    type: EventType
    body: BodyName
    node: NodeId
    parameter: float
    phase: PickupPhaseName


class SolidContact(Record):
    """A contact node of a body: sticking or sliding, and the force (3,) on the object there, N."""

    node: NodeId
    mode: ContactMode
    force: Point3


class SolidBody(Record):
    """A fingertip (its centre) or the table (origin) in a frame: position (3,) m, contacts, total force
    (3,) N, and the surface triangles with all three vertices in contact."""

    position: Point3
    contacts: list[SolidContact]
    force: Point3
    contact_triangles: Count


class PickupFrame(Record):
    """The configuration at one parameter value (rest: the load factor; squeeze: ρ, m; lift and carry: the
    height, m): `events` index the result's events, `bodies` are those present (no fingertips at rest),
    `displacements` (n, 3) m, one per node (inline in a version-1 document, None in a summary: they are in
    its store), `center_of_mass` (3,) m of the deformed object (None in results written before it was recorded)."""

    phase: PickupPhaseName
    parameter: float
    load_factor: float
    events: list[EventIndex]
    bodies: dict[BodyName, SolidBody]
    displacements: list[Point3] | None = Field(None, exclude_if=_absent_when_none)
    center_of_mass: Point3 | None = Field(None, exclude_if=_absent_when_none)


class PickupPhase(Record):
    """A phase's parameter range, event counts and why it stopped (None: it ran to its end)."""

    parameter_range: tuple[float, float]
    counts: EventCounts
    stopped: str | None


class ContactSize(Record):
    """How large a contact region is: its nodes and its surface triangles with all three vertices in contact."""

    contact_nodes: Count
    contact_triangles: Count


class PickupSummary(Record):
    """Contact sizes at rest and, per squeeze depth (`"rho=0.013"` and the last), of each body."""

    rest: ContactSize | None = Field(None, exclude_if=_absent_when_none)
    squeeze: dict[str, dict[BodyName, ContactSize]] | None = Field(None, exclude_if=_absent_when_none)


class PickupResult(Record):
    """The pickup of a 3D scenario (thesis Chapter 5, Algorithm 2): rest on the table, squeeze with lift
    tests, lift. `rotation` (3, 3) is R of turned = c + R(original − c); `lift_depth` is ρ (m) where a lift
    test passed, `release_height` (m) where the object left the table (None: not reached);
    `trajectories` holds F1's and F2's tip centres at every frame they are in; `timings_s` per step, s."""

    schema_: SchemaVersion = Field(INLINE_SCHEMA_VERSION, alias="schema")
    analysis: Literal["pickup"]
    name: str
    status: PickupStatus
    reason: str
    mesh: SolidMesh
    rotation: tuple[Point3, Point3, Point3]
    table: Table
    material: SolidMaterial
    fingers: dict[DrivenFinger, PlacedFinger]
    force_closure: ForceClosure
    eta: float
    lift_criterion: LiftCriterion
    lift_tests: list[LiftTest]
    lift_depth: float | None
    release_height: float | None
    events: list[PickupEvent]
    frames: list[PickupFrame]
    trajectories: dict[DrivenFinger, list[Point3]]
    phases: dict[PickupPhaseName, PickupPhase] = Field(min_length=1)
    summary: PickupSummary
    timings_s: dict[str, float]
    store: StoreReference | None = Field(None, exclude_if=_absent_when_none)

    @model_validator(mode="after")
    def _consistent(self) -> PickupResult:
        check_fields_placement(self.schema_, self.store, self.frames)
        check_frames(self.frames, len(self.events), len(self.mesh.nodes), set(self.phases), {*self.fingers, "table"})
        check_trajectories(self.trajectories, self.frames, ("F1", "F2"))
        return self

    def fingertip_paths(self) -> FingertipPaths:
        """F1's and F2's tip centres at the frames after the rest phase: straight within each motion phase."""
        return fingertip_paths(self.frames, "pickup")


# --------------------------------------------------------------------------- fixed point contacts (2D)


class PlanarMeshCounts(Record):
    nodes: Count
    triangles: Count
    boundary_nodes: Count


class FixedContact(Record):
    """A finger's contact node and its position (2,) m."""

    node: NodeId
    position: Point2


class UnitSqueeze(Record):
    """A unit squeeze of F1–F2 (§3.4): `direction` (δ_i, δ_j) (4,), `energy_per_rho2` U/ρ² (J/m², 3.16/3.17)
    and the contact forces per unit ρ (2,) N/m."""

    direction: tuple[float, float, float, float]
    energy_per_rho2: float
    contact_forces_per_rho: dict[DrivenFinger, Point2]


class FixedResistance(Record):
    """The optimal resistance to A's translation `a` (m, §4.1): F1's and F2's translations `d1`, `d2` (m), the
    work W_F and per finger (J, eq. 4.2), the contact forces on F1, F2, A (N)."""

    kind: ResistanceKind
    d1: Point2
    d2: Point2
    a: Point2
    work: float
    work_per_finger: dict[DrivenFinger, float]
    forces: dict[FingerName, Point2]


class FixedContactsResult(Record):
    """Fixed point contacts glued to the fingers (thesis §3.3–4.1): both unit squeezes of F1–F2 and, with an
    adversary, the optimal resistance (`status` "resisted", with `resistance`) or "not_resistible";
    "completed" without an adversary."""

    schema_: SchemaVersion = Field(INLINE_SCHEMA_VERSION, alias="schema")
    analysis: Literal["fixed_contacts"]
    name: str
    mesh: PlanarMeshCounts
    contacts: dict[FingerName, FixedContact]
    squeeze: dict[ResistanceKind, UnitSqueeze]
    status: Literal["completed", "resisted", "not_resistible"]
    resistance: FixedResistance | None = Field(None, exclude_if=_absent_when_none)

    @model_validator(mode="after")
    def _consistent(self) -> FixedContactsResult:
        if (self.status == "resisted") != (self.resistance is not None):
            raise ValueError(f"resistance: a '{self.status}' result {'needs' if self.status == 'resisted' else 'has no'} resistance")
        return self

    def fingertip_paths(self) -> FingertipPaths:
        """Fixed point contacts do not move the fingers along a path: `TrajectoryFormatError`."""
        raise TrajectoryFormatError("a fixed_contacts result has no trajectories: its point contacts do not move along a path")


Result = Annotated[Union[FrictionalResult, PickupResult, FixedContactsResult], Field(discriminator="analysis")]
RESULT_ADAPTER: TypeAdapter[Result] = TypeAdapter(Result)
ANALYSES = ("frictional", "pickup", "fixed_contacts")


# --------------------------------------------------------------------------- consistency


def check_frames(frames: Sequence[FrictionalFrame | PickupFrame], n_events: int, n_nodes: int, phases: set[str], bodies: set[str]) -> None:
    """Refuse (ValueError naming `frames.<k>...`) a frame whose event indices are not among the `n_events`,
    whose phase has no summary in `phases`, whose displacements are not one per node or whose bodies are
    not among `bodies`."""
    for k, frame in enumerate(frames):
        outside = [index for index in frame.events if index >= n_events]
        if outside:
            raise ValueError(f"frames.{k}.events: event {outside[0]} is not among the {n_events} events")
        if frame.phase not in phases:
            raise ValueError(f"frames.{k}.phase: '{frame.phase}' has no summary in phases")
        if frame.displacements is not None and len(frame.displacements) != n_nodes:
            raise ValueError(f"frames.{k}.displacements: {len(frame.displacements)} rows for {n_nodes} mesh nodes")
        unknown = sorted(set(frame.bodies) - bodies)
        if unknown:
            raise ValueError(f"frames.{k}: body {unknown[0]} is not one of {sorted(bodies)}")


def check_fields_placement(schema: int, store: StoreReference | None, frames: Sequence[FrictionalFrame | PickupFrame]) -> None:
    """Refuse (ValueError naming the field) a version-1 document with a store or a frame without its
    displacements, and a version-2 summary without a store or with a frame's displacements inline."""
    if schema == INLINE_SCHEMA_VERSION:
        if store is not None:
            raise ValueError("store: a version-1 document holds its fields inline; a store file needs schema 2")
        missing = next((k for k, frame in enumerate(frames) if frame.displacements is None), None)
        if missing is not None:
            raise ValueError(f"frames.{missing}.displacements: Field required (a version-1 document holds every frame's fields inline)")
        return
    if store is None:
        raise ValueError("store: Field required (a version-2 document keeps its frames' fields in the store file it names)")
    inline = next((k for k, frame in enumerate(frames) if frame.displacements is not None), None)
    if inline is not None:
        raise ValueError(f"frames.{inline}.displacements: a version-2 document keeps them in its store, not inline")


def check_trajectories(
    trajectories: Mapping[str, Sequence[tuple[float, ...]]], frames: Sequence[FrictionalFrame | PickupFrame], names: Sequence[str]
) -> None:
    """Refuse (ValueError naming `trajectories.<name>`) trajectories other than each of `names`' tip centres
    at the frames it is in, in order."""
    if set(trajectories) != set(names):
        raise ValueError(f"trajectories: has {sorted(trajectories)}, not {sorted(names)}")
    for name in names:
        positions = [frame.bodies[name].position for frame in frames if name in frame.bodies]  # type: ignore[index]
        points = trajectories[name]
        if len(points) != len(positions):
            raise ValueError(f"trajectories.{name}: {len(points)} points for the {len(positions)} frames {name} is in")
        for k, (point, position) in enumerate(zip(points, positions)):
            if tuple(point) != tuple(position):
                raise ValueError(f"trajectories.{name}.{k}: {list(point)} is not {name}'s position {list(position)} at that frame")


def fingertip_paths(frames: Sequence[FrictionalFrame | PickupFrame], motion: Literal["planar", "pickup"]) -> FingertipPaths:
    """The driven fingers' paths through the result's `frames`: see `hardware.trajectory.FingertipPaths.from_frames`."""
    from hardware.trajectory import FingertipPaths  # the hardware's, not a solve's

    return FingertipPaths.from_frames(
        [(frame.phase, frame.parameter, {name: body.position for name, body in frame.bodies.items()}) for frame in frames],
        motion,
    )


# --------------------------------------------------------------------------- reading and the schema


def parse_result(document: Mapping[str, Any] | str | bytes) -> Result:
    """Validate a result document given as a dict or JSON text; raise ResultError naming the field."""
    try:
        if isinstance(document, (str, bytes)):
            return RESULT_ADAPTER.validate_json(document)
        return RESULT_ADAPTER.validate_python(document)
    except ValidationError as error:
        raise ResultError(describe_result_error(error)) from None


def describe_result_error(error: ValidationError) -> str:
    """One line per problem, the field first: `frames.3.fingers.F1.position: Field required`."""
    lines = []
    for problem in error.errors():
        location = list(problem["loc"])
        if location and location[0] in ANALYSES:  # the union's tag
            location = location[1:]
        if problem["type"] in ("union_tag_invalid", "union_tag_not_found"):
            location = ["analysis"]
        path = ".".join(str(part) for part in location if not str(part).startswith(("function-", "tagged-")))
        message = problem["msg"].removeprefix("Value error, ")
        if path or problem["type"] != "value_error":
            message = f"{path or 'result'}: {message}"
        lines.append(message)  # a consistency rule's message names its field itself
    return "; ".join(lines)


def result_json_schema(ref_template: str = "#/$defs/{model}") -> tuple[dict, dict[str, dict]]:
    """The JSON Schema of a result document (one of the three analyses, told apart by `analysis`):
    `(schema, definitions)`, the schema referring to the definitions through `ref_template`. It describes
    the structure; the consistency rules of the module docstring are the models' to check."""
    schema = RESULT_ADAPTER.json_schema(ref_template=ref_template)
    return schema, schema.pop("$defs")
