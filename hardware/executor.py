"""Runs a validated trajectory on an arm and a finger, segment by segment, failing closed.

``Executor.run`` compiles (validates) the trajectory before touching a device, reads the
finger's OT/CT and sets HSG, approaches the start along validated lines, then starts both
fingers' moves of each segment together and waits for both. Any error, timeout or an operator
``abort()`` stops both devices, sends no further motion, and raises ``ExecutionAborted``.
Every device call and its result are recorded as events next to the transports' byte records.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hardware.adept.kinematics import line_duration_s
from hardware.adept.simple_message import CobraPose
from hardware.calibration import RigCalibration
from hardware.devices import ArmDevice, FingerDevice
from hardware.errors import DeviceLimitError, ExecutionAborted, TrajectoryValidationError
from hardware.facts import DeviceFacts
from hardware.plan import ExecutionPlan, PlannedSegment, check_cobra_line, compile_plan
from hardware.recorder import Recorder
from hardware.trajectory import Trajectory

log = logging.getLogger(__name__)

EXECUTOR = "executor"


@dataclass(frozen=True)
class Progress:
    """Reported after the approach (``segment_index`` None) and after every segment."""

    segment_index: int | None
    segment_count: int
    flange_pose: CobraPose
    finger_counts: int
    finger_strain: int


@dataclass(frozen=True)
class ExecutionReport:
    trajectory_sha256: str
    segments_completed: int
    final_pose: CobraPose
    final_counts: int


@dataclass(frozen=True)
class ExecutorSettings:
    """``time_scale`` > 1 only with emulators or the simulated backend that run that much faster."""

    time_scale: float = 1.0
    reply_margin_s: float = 2.0
    stop_join_timeout_s: float = 5.0


class Executor:
    def __init__(
        self, arm: ArmDevice, finger: FingerDevice, calibration: RigCalibration, facts: DeviceFacts,
        recorder: Recorder, settings: ExecutorSettings = ExecutorSettings(),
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
        return duration_s / self.settings.time_scale + self.settings.reply_margin_s

    def run(self, trajectory: Trajectory) -> ExecutionReport:
        plan = compile_plan(trajectory, self.calibration, self.facts)
        self.recorder.event(EXECUTOR, f"plan {plan.trajectory_sha256} with {len(plan.segments)} segment(s)")
        segment_index: int | None = None
        try:
            self._check_abort(segment_index)
            self._prepare_finger(plan)
            self._approach(plan)
            self._report(None, plan)
            for segment in plan.segments:
                segment_index = segment.index
                self._check_abort(segment_index)
                self._run_segment(segment)
                self._report(segment_index, plan)
            pose = self._call("arm.pose", self.arm.pose)
            counts = self._call("finger.position_counts", self.finger.position_counts)
        except ExecutionAborted:
            raise
        except TrajectoryValidationError as exc:
            self._stop_all()
            raise ExecutionAborted(segment_index, exc) from exc
        except Exception as exc:  # noqa: BLE001 - fail closed on anything
            self.recorder.event(EXECUTOR, f"abort: {exc!r}")
            log.error("execution aborted: %s", exc)
            self._stop_all()
            raise ExecutionAborted(segment_index, exc) from exc
        self.recorder.event(EXECUTOR, "completed")
        return ExecutionReport(plan.trajectory_sha256, len(plan.segments), pose, counts)

    def _check_abort(self, segment_index: int | None) -> None:
        if self._abort.is_set():
            self._stop_all()
            raise ExecutionAborted(segment_index, "operator stop")

    def _prepare_finger(self, plan: ExecutionPlan) -> None:
        limits = self._call("finger.read_limits", self.finger.read_limits)
        margin = self.calibration.limits.barrett_margin_counts
        low, high = sorted((limits.open_counts, limits.close_counts))
        targets = [plan.start_counts] + [s.barrett.counts for s in plan.segments if s.barrett]
        outside = [t for t in targets if not low + margin <= t <= high - margin]
        if outside:
            raise DeviceLimitError("barrett", f"targets {outside} outside the hand's [OT, CT] = [{low}, {high}] minus margin {margin}")
        self._call("finger.set_strain_limit", self.finger.set_strain_limit, plan.hsg)

    def _approach(self, plan: ExecutionPlan) -> None:
        """Move both fingers to the start: validated lines at the approach speed."""
        limits = self.calibration.limits
        pose = self._call("arm.pose", self.arm.pose)
        counts = self._call("finger.position_counts", self.finger.position_counts)
        speed_mm_s = limits.approach_speed_m_s * 1000.0
        distance_mm = math.dist(pose.as_tuple()[:3], plan.start_pose.as_tuple()[:3])
        calls: dict[str, Callable[[], Any]] = {}
        if distance_mm > limits.position_tolerance_m * 1000.0:
            violations = check_cobra_line(pose, plan.start_pose, speed_mm_s, self.calibration, self.facts, 0, None)
            if violations:
                raise TrajectoryValidationError(violations)
            accel_mm_s2 = self.facts.adept.accel_100pct_mm_s2 * plan.accel_pct / 100.0
            arm_timeout_s = self._timeout(line_duration_s(distance_mm, speed_mm_s, accel_mm_s2))
            calls["arm"] = lambda: self._call(
                "arm.move_line", self.arm.move_line, plan.start_pose, speed_mm_s, plan.accel_pct, arm_timeout_s
            )
        if abs(counts - plan.start_counts) > limits.position_tolerance_counts:
            velocity = self.facts.barrett.velocity_min
            finger_timeout_s = self._timeout(abs(counts - plan.start_counts) / (velocity / self.facts.barrett.control_period_s))

            def finger_move() -> Any:
                self._call("finger.set_velocity", self.finger.set_velocity, velocity, velocity)
                return self._call(
                    "finger.move_to", self.finger.move_to, plan.start_counts, finger_timeout_s, limits.position_tolerance_counts
                )

            calls["finger"] = finger_move
        self._parallel(None, calls)

    def _run_segment(self, segment: PlannedSegment) -> None:
        calls: dict[str, Callable[[], Any]] = {}
        tolerance = self.calibration.limits.position_tolerance_counts
        if segment.cobra is not None:
            move = segment.cobra
            calls["arm"] = lambda: self._call("arm.move_line", self.arm.move_line, move.target, move.speed_mm_s, move.accel_pct, self._timeout(move.duration_s))
        if segment.barrett is not None:
            step = segment.barrett

            def finger_move() -> Any:
                self._call("finger.set_velocity", self.finger.set_velocity, step.velocity, step.velocity)
                return self._call("finger.move_to", self.finger.move_to, step.counts, self._timeout(step.duration_s), tolerance)

            calls["finger"] = finger_move
        self._parallel(segment.index, calls)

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

    def _report(self, segment_index: int | None, plan: ExecutionPlan) -> None:
        if self.on_progress is None:
            return
        progress = Progress(
            segment_index, len(plan.segments), self._call("arm.pose", self.arm.pose),
            self._call("finger.position_counts", self.finger.position_counts),
            self._call("finger.strain", self.finger.strain),
        )
        self.on_progress(progress)
