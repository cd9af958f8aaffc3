"""Runs a validated trajectory on an arm and a finger, segment by segment, failing closed.

``Executor.run`` takes a compiled ``ExecutionPlan`` (or compiles a trajectory) and sends exactly
it. Before anything moves it reads the controller's STATUS and refuses (``NotReady``) unless the
drives are powered, no e-stop is engaged, the mode is AUTO and there is no error; only then does
it release the controller's brake latch (the explicit reset a stop or a lost heartbeat requires)
and read STATUS again. It checks that the arm is at the plan's home and the finger at its home
counts (the hand's initialisation, HI, is an operator's action of its own, once per power-up),
reads the finger's OT/CT and sets HSG, then runs the plan's steps (approach, segments, retract),
starting both devices' moves of a step together and waiting for both. Each arm line is supervised
by the driver: heartbeat before the send, the path within the rig's position tolerance while it
runs, the goal within it when it ends. Any error, timeout or an operator ``abort()`` stops both
devices, sends no further motion, and raises ``ExecutionAborted``. Every device call and its
result are recorded as events next to the transports' byte records.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

from hardware.adept.simple_message import CobraPose
from hardware.calibration import RigCalibration
from hardware.devices import ArmDevice, FingerDevice
from hardware.adept.driver import readiness_problems
from hardware.errors import DeviceLimitError, ExecutionAborted, NotAtHome, NotReady, SynchronyLost
from hardware.facts import DeviceFacts
from hardware.plan import BarrettMove, ExecutionPlan, Phase, PlannedSegment, RetractPlan, compile_plan
from hardware.recorder import Recorder
from hardware.trajectory import Trajectory

log = logging.getLogger(__name__)

EXECUTOR = "executor"
_T = TypeVar("_T")


@dataclass(frozen=True)
class Progress:
    """Reported after every step: ``phase`` is the step's, ``segment_index`` the trajectory
    segment it completed (None for approach and retract), ``segments_completed`` how many have."""

    phase: Phase
    segment_index: int | None
    segments_completed: int
    segment_count: int
    flange_pose: CobraPose
    finger_counts: int
    finger_strain: int


@dataclass(frozen=True)
class ExecutionReport:
    """``trajectory_sha256`` is None for a retract."""

    trajectory_sha256: str | None
    segments_completed: int
    final_pose: CobraPose
    final_counts: int


@dataclass(frozen=True)
class ExecutorSettings:
    """A device's reply is awaited for its planned duration times ``(1 + reply_fraction)`` plus
    ``reply_margin_s``. ``time_scale`` > 1 only with emulators or the simulated backend that run
    that much faster (the server refuses it on the real backend)."""

    time_scale: float = 1.0
    reply_fraction: float = 0.25
    reply_margin_s: float = 2.0
    stop_join_timeout_s: float = 5.0


def _mm(pose: CobraPose) -> str:
    return "({:.1f}, {:.1f}, {:.1f}) mm".format(*pose.as_tuple()[:3])


class Executor:
    def __init__(
        self,
        arm: ArmDevice,
        finger: FingerDevice,
        calibration: RigCalibration,
        facts: DeviceFacts,
        recorder: Recorder,
        settings: ExecutorSettings = ExecutorSettings(),
        on_progress: Callable[[Progress], None] | None = None,
    ) -> None:
        self.arm = arm
        self.finger = finger
        self.calibration = calibration
        self.facts = facts
        self.recorder = recorder
        self.settings = settings
        self.on_progress = on_progress
        self._abort = threading.Event()
        self._segment_index: int | None = None

    def abort(self) -> None:
        """Operator stop, from any thread: stop both devices now; ``run`` raises ``ExecutionAborted``."""
        self.recorder.event(EXECUTOR, "operator abort")
        self._abort.set()
        self._stop_all()

    def _stop_all(self) -> None:
        for name, device in (("arm", self.arm), ("finger", self.finger)):
            try:
                device.stop()
                self.recorder.event(EXECUTOR, f"{name} stopped")
            except Exception as exc:  # noqa: BLE001 - one device failing to stop must not skip the other
                log.error("stopping the %s failed: %s", name, exc)
                self.recorder.event(EXECUTOR, f"{name} stop failed: {exc!r}")

    def _call(self, name: str, function: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        self.recorder.event(EXECUTOR, f"call {name}{args}{kwargs or ''}")
        result = function(*args, **kwargs)
        self.recorder.event(EXECUTOR, f"done {name} -> {result!r}")
        return result

    def _timeout(self, duration_s: float) -> float:
        return duration_s * (1.0 + self.settings.reply_fraction) / self.settings.time_scale + self.settings.reply_margin_s

    def run(self, work: ExecutionPlan | RetractPlan | Trajectory) -> ExecutionReport:
        """Send exactly the plan: a trajectory's (a trajectory is compiled first, for this
        calibration) or a retract's (``compile_retract``, from where the devices stopped)."""
        plan = compile_plan(work, self.calibration, self.facts) if isinstance(work, Trajectory) else work
        trajectory_sha256 = plan.trajectory_sha256 if isinstance(plan, ExecutionPlan) else None
        segment_count = sum(step.phase == "segment" for step in plan.steps)
        what = f"of trajectory {trajectory_sha256}" if trajectory_sha256 else "(retract)"
        self.recorder.event(
            EXECUTOR,
            f"plan {plan.sha256} {what}: {len(plan.steps)} step(s), {segment_count} segment(s); calibration {plan.calibration_sha256}",
        )
        completed = 0

        def send_plan() -> ExecutionReport:
            nonlocal completed
            self._check_abort()
            self._check_ready()
            self._check_start(plan)
            self._prepare_finger(plan)
            for step in plan.steps:
                self._segment_index = step.index
                self._check_abort()
                self._run_step(step)
                completed += step.phase == "segment"
                self._report(step, completed, segment_count)
            pose = self._call("arm.pose", self.arm.pose)
            counts = self._call("finger.position_counts", self.finger.position_counts)
            return ExecutionReport(trajectory_sha256, completed, pose, counts)

        return self._fail_closed(send_plan)

    def initialize_hand(self) -> int:
        """The hand's initialisation, once per power-up and only on an operator's explicit request:
        the strain stop (HSG) is set first, ``HI`` runs the finger to its stops, then it moves to its
        home counts. Returns the counts reached. Fails closed like ``run``."""
        limits = self.calibration.limits
        home_counts = self.calibration.home.finger_counts
        self.recorder.event(EXECUTOR, f"hand initialisation (HI), then to home {home_counts} counts")

        def initialize() -> int:
            self._check_abort()
            self._call("finger.initialize", self.finger.initialize, limits.hsg, self._timeout(self.facts.barrett.read_timeout_s))
            self._check_abort()
            self._prepare_finger(None)
            velocity = self.facts.barrett.velocity_min
            self._call("finger.set_velocity", self.finger.set_velocity, velocity, velocity)
            duration_s = abs(home_counts - limits.barrett_open_counts) / (velocity / self.facts.barrett.control_period_s)
            return self._call(
                "finger.move_to", self.finger.move_to, home_counts, self._timeout(duration_s), limits.position_tolerance_counts
            )

        return self._fail_closed(initialize)

    def _fail_closed(self, body: Callable[[], _T]) -> _T:
        """Run ``body``; on any error stop both devices and raise ``ExecutionAborted``."""
        self._segment_index = None
        try:
            result = body()
        except ExecutionAborted:
            raise
        except Exception as exc:  # noqa: BLE001 - fail closed on anything
            self.recorder.event(EXECUTOR, f"abort: {exc!r}")
            log.error("execution aborted: %s", exc)
            self._stop_all()
            raise ExecutionAborted(self._segment_index, exc) from exc
        self.recorder.event(EXECUTOR, "completed")
        return result

    def _check_abort(self) -> None:
        if self._abort.is_set():
            self._stop_all()
            raise ExecutionAborted(self._segment_index, "operator stop")

    def _check_ready(self) -> None:
        """STATUS must allow motion but for the brake latch; then reset the latch and check again."""
        status = self._call("arm.status", self.arm.status)
        problems = readiness_problems(status, brake_latched_ok=True)
        if problems:
            raise NotReady("adept", problems)
        self._call("arm.reset_brake", self.arm.reset_brake)
        self._call("arm.require_ready", self.arm.require_ready)

    def _check_start(self, plan: ExecutionPlan | RetractPlan) -> None:
        """Refuse (nothing moved) unless the arm and the finger are where the plan's first moves
        start (home, for a trajectory's plan; where they stopped, for a retract)."""
        limits = self.calibration.limits
        arm_start = next((s.cobra.start for s in plan.steps if s.cobra), plan.home_pose)
        finger_start = next((s.barrett.start_counts for s in plan.steps if s.barrett), self.calibration.home.finger_counts)
        pose = self._call("arm.pose", self.arm.pose)
        off_mm = math.dist(pose.as_tuple()[:3], arm_start.as_tuple()[:3])
        if off_mm > limits.position_tolerance_m * 1000.0:
            raise NotAtHome(
                f"the arm is at {_mm(pose)}, {off_mm:.1f} mm from where the plan starts {_mm(arm_start)}; "
                "bring it there (teach pendant) before executing"
            )
        counts = self._call("finger.position_counts", self.finger.position_counts)
        if abs(counts - finger_start) > limits.position_tolerance_counts:
            raise NotAtHome(
                f"the finger is at {counts} counts, not at the plan's start {finger_start} counts; "
                "if the hand was power-cycled, initialise it (HI) first"
            )

    def _prepare_finger(self, plan: ExecutionPlan | RetractPlan | None) -> None:
        """Read OT/CT (the driver refuses targets beyond them); check the plan's targets and set HSG."""
        limits = self._call("finger.read_limits", self.finger.read_limits)
        if plan is None:
            return
        margin = self.calibration.limits.barrett_margin_counts
        low, high = sorted((limits.open_counts, limits.close_counts))
        targets = [s.barrett.counts for s in plan.steps if s.barrett]
        outside = [t for t in targets if not low + margin <= t <= high - margin]
        if outside:
            raise DeviceLimitError("barrett", f"targets {outside} outside the hand's [OT, CT] = [{low}, {high}] minus margin {margin}")
        self._call("finger.set_strain_limit", self.finger.set_strain_limit, plan.hsg)

    def _run_step(self, segment: PlannedSegment) -> None:
        calls: dict[str, Callable[[], Any]] = {}
        tolerance = self.calibration.limits.position_tolerance_counts
        if segment.cobra is not None:
            move = segment.cobra
            tolerance_mm = self.calibration.limits.position_tolerance_m * 1000.0
            calls["arm"] = lambda: self._call(
                "arm.move_line",
                self.arm.move_line,
                move.target,
                move.speed_mm_s,
                move.accel_pct,
                self._timeout(move.duration_s),
                tolerance_mm=tolerance_mm,
            )
        if segment.barrett is not None:
            step = segment.barrett

            def finger_move() -> Any:
                self._call("finger.set_velocity", self.finger.set_velocity, step.velocity, step.velocity)
                if step.stages == 1:
                    return self._call("finger.move_to", self.finger.move_to, step.counts, self._timeout(step.duration_s), tolerance)
                return self._staged_finger_move(step, tolerance)

            calls["finger"] = finger_move
        self._parallel(segment.index, calls)

    def _staged_finger_move(self, move: BarrettMove, tolerance_counts: int) -> int:
        """Each stage started on its schedule (``BarrettMove``); a stage that cannot start within
        the synchrony tolerance of its time has lost F1/F2 synchrony: ``SynchronyLost``."""
        period_s = move.stage_period_s / self.settings.time_scale
        late_allowed_s = self.calibration.limits.sync_tolerance_for(move.duration_s) / self.settings.time_scale
        stage_s = abs(move.counts - move.start_counts) / move.stages * self.facts.barrett.control_period_s / move.velocity
        began = time.monotonic()
        reached = move.start_counts
        for k, target in enumerate(move.stage_targets()):
            if self._abort.wait(max(0.0, began + k * period_s - time.monotonic())):
                raise ExecutionAborted(self._segment_index, "operator stop")
            late_s = time.monotonic() - (began + k * period_s)
            if late_s > late_allowed_s:
                raise SynchronyLost(
                    "barrett",
                    f"stage {k + 1} of {move.stages} started {late_s:.3f} s late (allowed {late_allowed_s:.3f} s): F1/F2 synchrony lost",
                )
            reached = self._call("finger.move_to", self.finger.move_to, target, self._timeout(stage_s), tolerance_counts)
        return reached

    def _parallel(self, segment_index: int | None, calls: dict[str, Callable[[], Any]]) -> None:
        if not calls:
            return
        errors: list[BaseException] = []
        finished = threading.Event()
        lock = threading.Lock()
        remaining = [len(calls)]

        def run(function: Callable[[], Any]) -> None:
            try:
                function()
            except BaseException as exc:  # noqa: BLE001 - handed to the coordinating thread
                with lock:
                    errors.append(exc)
                finished.set()
            finally:
                with lock:
                    remaining[0] -= 1
                    if remaining[0] == 0:
                        finished.set()

        threads = [threading.Thread(target=run, args=(f,), name=f"executor-{n}", daemon=True) for n, f in calls.items()]
        for thread in threads:
            thread.start()
        while not finished.wait(0.01):
            if self._abort.is_set():
                break
        if errors or self._abort.is_set():
            self._stop_all()
            deadline = time.monotonic() + self.settings.stop_join_timeout_s
            for thread in threads:
                thread.join(timeout=max(0.0, deadline - time.monotonic()))
            cause: BaseException | str = errors[0] if errors else "operator stop"
            self.recorder.event(EXECUTOR, f"abort in segment {segment_index}: {cause!r}")
            raise ExecutionAborted(segment_index, cause)
        for thread in threads:
            thread.join()

    def _report(self, step: PlannedSegment, segments_completed: int, segment_count: int) -> None:
        if self.on_progress is None:
            return
        progress = Progress(
            step.phase,
            step.index,
            segments_completed,
            segment_count,
            self._call("arm.pose", self.arm.pose),
            self._call("finger.position_counts", self.finger.position_counts),
            self._call("finger.strain", self.finger.strain),
        )
        self.on_progress(progress)
