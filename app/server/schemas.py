"""API boundary models: separate input (``*Create``/``*Update``, strict, finite, bounded) and output
(``*Public``) models, so clients can never set server-owned fields (state, approver, hashes).

Inputs are strict: a number field takes a JSON number (an integer is fine for a float) and refuses
``true`` or ``"0.01"``; a boolean takes ``true``/``false`` only. What the published schema says is
what is accepted."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    WithJsonSchema,
    model_validator,
)
from pydantic_core import PydanticCustomError

from app.server.states import ExecutionState, RunState
from hardware.trajectory import MIN_ACCEL_M_S2, MIN_SPEED_M_S

Role = Literal["viewer", "planner", "operator", "admin"]
Username = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")]
Password = Annotated[str, Field(min_length=12, max_length=256)]
Sha256 = Annotated[str, Field(min_length=64, max_length=64, pattern=r"^[0-9a-f]{64}$")]
ScenarioName = Annotated[str, Field(min_length=1, max_length=128, pattern=r"^[A-Za-z0-9][A-Za-z0-9 _.()-]*$")]
RowId = Annotated[int, Field(ge=1, le=2**53)]
# At least 1 %: below it a step's duration is no longer a finite number of seconds a device could wait.
MIN_SPEED_SCALE = 0.01
SpeedScale = Annotated[
    float, Field(ge=MIN_SPEED_SCALE, le=1.0, description="fraction of full speed, 0.01 <= s <= 1 (e.g. 0.1 for a first run)")
]


# A scenario document: validated by the scenario models (strictly, in routes/scenarios.py). A result
# document: served as stored (routes/runs.py), written by the result models (app.results). The
# OpenAPI builder (main.py) publishes the models' JSON Schema as the components named here and points
# every schema carrying this marker at its component.
SCENARIO_DOCUMENT_SCHEMA = "ScenarioDocument"
RESULT_DOCUMENT_SCHEMA = "ResultDocument"
SCHEMA_MARKER = "x-softgrasp-component"
ScenarioDocument = Annotated[dict[str, Any], WithJsonSchema({"type": "object", SCHEMA_MARKER: SCENARIO_DOCUMENT_SCHEMA})]
ResultDocument = Annotated[dict[str, Any], WithJsonSchema({"type": "object", SCHEMA_MARKER: RESULT_DOCUMENT_SCHEMA})]


def integral_floats_as_ints(value: Any) -> Any:
    """``2.0`` → ``2`` throughout a parsed JSON value: JSON has one number type and JSON Schema counts
    ``2.0`` as an integer, so an integer field must take it; a float field takes the int either way."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(value, dict):
        return {key: integral_floats_as_ints(item) for key, item in value.items()}
    if isinstance(value, list):
        return [integral_floats_as_ints(item) for item in value]
    return value


def _true_only(value: Any) -> Any:
    """``Literal[True]`` also matches ``1`` (``1 == True``): refuse anything but the JSON ``true``."""
    if value is not True:
        raise PydanticCustomError("literal_error", "Input should be true")
    return value


class Input(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True, strict=True)

    @model_validator(mode="before")
    @classmethod
    def _json_numbers(cls, data: Any) -> Any:
        return integral_floats_as_ints(data)


class Output(BaseModel):
    model_config = ConfigDict(from_attributes=True)


class LoginRequest(Input):
    username: Annotated[str, Field(min_length=1, max_length=64)]
    password: Annotated[str, Field(min_length=1, max_length=256)]


class PasswordChange(Input):
    current_password: Annotated[str, Field(min_length=1, max_length=256)]
    new_password: Password


class UserCreate(Input):
    username: Username
    password: Password
    role: Role


class UserUpdate(Input):
    role: Role | None = None
    disabled: bool | None = None


class UserPublic(Output):
    id: int
    username: str
    role: Role
    disabled: bool
    must_change_password: bool
    created_at: datetime


class TokenPublic(BaseModel):
    access_token: str
    token_type: Literal["bearer"] = "bearer"
    expires_at: datetime
    user: UserPublic


class ScenarioCreate(Input):
    name: ScenarioName
    document: ScenarioDocument = Field(description="a scenario document (schema 1, see docs/reference/scenario-format.md)")


class ScenarioUpdate(Input):
    version: Annotated[int, Field(ge=1, le=2**53, description="the version being replaced (optimistic locking)")]
    name: ScenarioName | None = None
    document: ScenarioDocument | None = None


class ScenarioSummary(Output):
    id: int
    name: str
    version: int
    created_at: datetime
    updated_at: datetime


class ScenarioPublic(ScenarioSummary):
    document: ScenarioDocument


class ScenarioList(BaseModel):
    data: list[ScenarioSummary]
    count: int


class MeshPublic(Output):
    id: int
    scenario_id: int
    file_type: Literal["stl", "obj"]
    size_bytes: int
    sha256: str
    vertex_count: int
    face_count: int
    bounds_m: list[list[float]]
    created_at: datetime


class RunCreate(Input):
    scenario_id: RowId


class RunPublic(Output):
    id: int
    scenario_id: int | None
    scenario_name: str
    state: RunState
    phase: str | None
    progress_fraction: float
    error: str | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None


class RunList(BaseModel):
    data: list[RunPublic]
    count: int


FRAME_PAGE_MAX = 1000


class ResultFrameSummary(BaseModel):
    """A frame of a run's result, as the frame list gives it: its index k, phase, parameter (the phase's:
    m of travel, or the rest phase's load factor) and the indices of its contact events in the result's `events`."""

    index: int = Field(ge=0)
    phase: str
    parameter: float
    events: list[int]


class ResultFrameList(BaseModel):
    """A page of a run's result frames (`offset`, at most `limit`) and `count`, the frames in all."""

    data: list[ResultFrameSummary]
    count: int = Field(ge=0)


class ResultContact(BaseModel):
    """A contact node of frame k: the body touching it (F1, F2, A or the table), stick or slide, and the force on the object there (N)."""

    body: str
    node: int = Field(ge=0)
    mode: Literal["stick", "slide"]
    force: list[float] = Field(description="(2,) in 2D, (3,) in 3D, N")


class ResultFrameFields(BaseModel):
    """Frame k of a run's result, whole: `displacements` (nodes, d) m, one row per mesh node in the mesh's
    node order (the numbers of the result store, exactly), and its contacts."""

    index: int = Field(ge=0)
    phase: str
    parameter: float
    events: list[int]
    displacements: list[list[float]]
    contacts: list[ResultContact]


class TrajectoryCreate(Input):
    mode: Literal["per_interval", "straightened"] = "per_interval"
    speed_m_s: Annotated[float, Field(ge=MIN_SPEED_M_S, le=1.0)] = 0.01
    accel_m_s2: Annotated[float, Field(ge=MIN_ACCEL_M_S2, le=10.0)] = 0.5


class ViolationPublic(BaseModel):
    finger: str
    point_index: int
    segment_index: int | None
    limit: str
    detail: str


class FingerMotion(BaseModel):
    device: str
    travel_mm: float
    max_speed_mm_s: float
    start_scene_m: list[float]
    end_scene_m: list[float]


class ArmMovePublic(BaseModel):
    """A straight flange line of the Cobra, in its base frame."""

    from_mm: list[float]
    to_mm: list[float]
    distance_mm: float
    speed_mm_s: float
    accel_pct: float
    duration_s: float


class FingerMovePublic(BaseModel):
    """A Barrett finger move in encoder counts, with the mechanism travel it makes."""

    from_counts: int
    to_counts: int
    travel_mm: float
    velocity_counts_per_period: int
    duration_s: float
    stages: int = Field(
        default=1,
        description="slower than the finger's slowest velocity: sent as this many equal moves, each started on schedule (1: one move)",
    )


class PlanStepPublic(BaseModel):
    phase: Literal["approach", "segment", "release", "return"]
    part: str = Field(description="the step within its phase: finger to start, rise, translate, descend, open to home; empty for a segment")
    segment_index: int | None
    arm: ArmMovePublic | None
    finger: FingerMovePublic | None
    duration_s: float


class PlanPublic(BaseModel):
    """Everything that will move, in device units; ``sha256`` is what an approval binds to."""

    sha256: str
    calibration_sha256: str
    trajectory_sha256: str
    rig: str
    speed_scale: float = Field(description="every speed of the plan is this fraction of the trajectory's (part of the hash)")
    home_mm: list[float]
    hsg: int
    steps: list[PlanStepPublic]
    arm_travel_mm: float
    finger_travel_mm: float
    duration_s: float


class ValidationReport(BaseModel):
    valid: bool
    rig: str
    violations: list[ViolationPublic]
    segment_count: int
    duration_s: float | None = Field(description="estimated motion time after the approach, None when invalid")
    fingers: dict[str, FingerMotion]


class TrajectoryPublic(BaseModel):
    id: int
    run_id: int
    mode: str
    speed_m_s: float
    accel_m_s2: float
    sha256: str
    rig: str
    valid: bool
    report: ValidationReport
    created_at: datetime


class ApprovalCreate(Input):
    trajectory_id: RowId
    trajectory_sha256: Sha256
    plan_sha256: Sha256 = Field(description="the hash of the device plan the operator reviewed (GET /trajectories/{id}/plan)")
    speed_scale: SpeedScale = Field(default=1.0, description="the speed scale of the reviewed plan (its hash covers it)")
    confirm: Annotated[Literal[True], BeforeValidator(_true_only)] = Field(description="the second step of the two-step confirmation")


class ApprovalPublic(BaseModel):
    id: int
    trajectory_id: int
    trajectory_sha256: str
    plan_sha256: str | None
    calibration_sha256: str | None
    speed_scale: float
    approved_by: str
    created_at: datetime
    expires_at: datetime
    revoked_at: datetime | None
    revoked_by: str | None
    used_by_execution: int | None
    active: bool


class ExecutionCreate(Input):
    approval_id: RowId
    trajectory_sha256: Sha256


class ExecutionPublic(Output):
    id: int
    approval_id: int
    trajectory_id: int
    trajectory_sha256: str
    rig: str
    backend: str
    state: ExecutionState
    segment_count: int
    segments_completed: int
    phase: str | None = Field(description="the last step completed: approach, segment, or a step of the retract")
    plan_sha256: str | None
    calibration_sha256: str | None
    speed_scale: float
    detail: str | None
    started_at: datetime
    finished_at: datetime | None


class ExecutionList(BaseModel):
    data: list[ExecutionPublic]
    count: int


class StopPublic(BaseModel):
    stop_id: int = Field(description="the stop that now latches the rig")
    stopped_execution_ids: list[int]
    devices_stopped: bool
    latch_durable: bool = Field(description="the latch was written to disk before this answer")


class StopLanePublic(BaseModel):
    url: str | None = Field(description="POST here to stop: STOP's own listener, not queued behind the console's requests")


class StopStatePublic(BaseModel):
    """The stop latch: while ``engaged``, every new execution is refused (409) until cleared."""

    engaged: bool
    stop_id: int | None
    stopped_at: datetime | None
    stopped_from: str | None
    cleared_at: datetime | None
    cleared_by: str | None
    clear_reason: str | None


class StopClear(Input):
    reason: str = Field(min_length=3, max_length=500, description="why it is safe to move again (audited)")


class AuditPublic(Output):
    id: int
    at: datetime
    actor_name: str | None
    action: str
    target_type: str | None
    target_id: int | None
    outcome: str
    detail: dict[str, Any]
    client: str | None


class AuditList(BaseModel):
    data: list[AuditPublic]
    count: int


class RigStatusPublic(BaseModel):
    """The controller's STATUS (ROS-I RobotStatus): 1 true, 0 false, -1 unknown; mode 1 MANUAL, 2 AUTO."""

    drives_powered: int
    e_stopped: int
    error_code: int
    in_error: int
    in_motion: int
    mode: int
    motion_possible: int


class RigReadingPublic(BaseModel):
    """What the rig reported to read-only requests: status, flange pose, finger counts and OT/CT."""

    status: RigStatusPublic | None
    pose_mm: list[float]
    yaw_deg: float
    pitch_deg: float
    roll_deg: float
    finger_counts: int
    finger_open_counts: int
    finger_close_counts: int
    problems: list[str] = Field(description="what stands between the rig and an execution from home")
    lines: list[str] = Field(description="the reading in operator words")


class FramePublic(BaseModel):
    device: str
    index: int
    meaning: str
    hex: str


class DryRunPublic(BaseModel):
    """The exact command frames the plan would send from the rig's state as read (nothing moved)."""

    plan_sha256: str
    speed_scale: float
    reading: RigReadingPublic
    plan_problems: list[str] = Field(description="what the plan needs of the rig as read (the approach from the actual pose, OT/CT)")
    frames: list[FramePublic]
    failure: str | None = Field(description="where the emulated execution stopped early, if it did")


class RetractPublic(BaseModel):
    """Release the finger and bring the arm home from where the devices are now; ``sha256`` is what POST confirms."""

    sha256: str
    rig: str
    speed_scale: float
    reading: RigReadingPublic
    home_mm: list[float]
    home_finger_counts: int
    steps: list[PlanStepPublic]
    arm_travel_mm: float
    finger_travel_mm: float
    duration_s: float


class RetractRequest(Input):
    plan_sha256: Sha256 = Field(description="the hash of the retract plan reviewed (GET /rig/retract)")
    speed_scale: SpeedScale = 1.0
    confirm: Annotated[Literal[True], BeforeValidator(_true_only)] = Field(description="the arm and the finger will move")


class HandInitializeRequest(Input):
    confirm_fingers_move: Annotated[Literal[True], BeforeValidator(_true_only)] = Field(
        description="HI runs the finger to its mechanical stops, then to its home counts: keep the fingers clear"
    )


class HandStatePublic(BaseModel):
    initialized: bool = Field(description="HI ran since the hand's power-up (executions need it)")
    initialized_at: datetime | None
    initialized_by: str | None
    cleared_at: datetime | None
    cleared_reason: str | None
    durable: bool = Field(description="kept on disk (real backend) or in memory (simulated)")


class ProcedurePublic(BaseModel):
    """A rig procedure (hand initialisation, retract) run under the execution manager: STOP aborts it."""

    id: int
    kind: Literal["hand.initialize", "retract"]
    state: Literal["running", "succeeded", "aborted", "failed"]
    detail: str | None
    plan_sha256: str | None
    started_by: str
    started_at: datetime
    finished_at: datetime | None


class RigPublic(BaseModel):
    name: str
    backend: str
    purpose: str
    identity: str
    hand: HandStatePublic
    stop_engaged: bool
    busy: str | None = Field(description="what holds the rig now (an execution or a procedure), None when idle")
    last_procedure: ProcedurePublic | None


class ServerInfo(BaseModel):
    version: str
    rig: str
    backend: str
    viewer_url: str | None
    database: str


class ViewerLink(BaseModel):
    viewer_url: str


class ErrorPublic(BaseModel):
    detail: str
