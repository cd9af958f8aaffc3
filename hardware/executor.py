"""Runs a validated trajectory on an arm and a finger, segment by segment, failing closed.

``Executor.run`` takes a compiled ``ExecutionPlan`` (or compiles a trajectory) and sends exactly
it: it checks that the arm is at the plan's home, initialises the hand (HI) and checks the
finger is at its home counts, reads the finger's OT/CT and sets HSG, then runs the plan's steps
(approach, segments, retract), starting both devices' moves of a step together and waiting for
both. Any error, timeout or an operator ``abort()`` stops both devices, sends no further motion,
and raises ``ExecutionAborted``. Every device call and its result are recorded as events next to
the transports' byte records.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hardware.adept.simple_message import CobraPose
from hardware.calibration import RigCalibration
from hardware.devices import ArmDevice, FingerDevice
from hardware.errors import DeviceLimitError, ExecutionAborted, NotAtHome, TrajectoryValidationError
from hardware.facts import DeviceFacts
from hardware.plan import ExecutionPlan, Phase, PlannedSegment, compile_plan
from hardware.recorder import Recorder
from hardware.trajectory import Trajectory

log = logging.getLogger(__name__)

EXECUTOR = "executor"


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


def _mm(pose: CobraPose) -> str:
    return "({:.1f}, {:.1f}, {:.1f}) mm".format(*pose.as_tuple()[:3])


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

    def run(self, work: ExecutionPlan | Trajectory) -> ExecutionReport:
        """Send exactly the plan (a trajectory is compiled first, for this calibration)."""
        plan = work if isinstance(work, ExecutionPlan) else compile_plan(work, self.calibration, self.facts)
        self.recorder.event(EXECUTOR, f"plan {plan.sha256} of trajectory {plan.trajectory_sha256}: "
                                      f"{len(plan.steps)} step(s), {len(plan.segments)} segment(s); calibration {plan.calibration_sha256}")
        segment_index: int | None = None
        completed = 0
        try:
            self._check_abort(segment_index)
            self._check_home(plan)
            self._prepare_finger(plan)
            for step in plan.steps:
                segment_index = step.index
                self._check_abort(segment_index)
                self._run_step(step)
                completed += step.phase == "segment"
                self._report(step, completed, plan)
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
        return ExecutionReport(plan.trajectory_sha256, completed, pose, counts)

    def _check_abort(self, segment_index: int | None) -> None:
        if self._abort.is_set():
            self._stop_all()
            raise ExecutionAborted(segment_index, "operator stop")

    def _check_home(self, plan: ExecutionPlan) -> None:
        """The plan starts at home: refuse (nothing moved) unless the arm is there; then HI."""
        limits = self.calibration.limits
        pose = self._call("arm.pose", self.arm.pose)
        off_mm = math.dist(pose.as_tuple()[:3], plan.home_pose.as_tuple()[:3])
        if off_mm > limits.position_tolerance_m * 1000.0:
            raise NotAtHome(f"the arm is at {_mm(pose)}, {off_mm:.1f} mm from the plan's home {_mm(plan.home_pose)}; "
                            "bring it home (teach pendant) before executing")
        if plan.initialize_hand:
            self._call("finger.initialize", self.finger.initialize)
        counts = self._call("finger.position_counts", self.finger.position_counts)
        if abs(counts - plan.initialized_counts) > limits.position_tolerance_counts:
            raise NotAtHome(f"the finger is at {counts} counts after HI, not at its open stop {plan.initialized_counts} counts")

    def _prepare_finger(self, plan: ExecutionPlan) -> None:
        limits = self._call("finger.read_limits", self.finger.read_limits)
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

    def _report(self, step: PlannedSegment, segments_completed: int, plan: ExecutionPlan) -> None:
        if self.on_progress is None:
            return
        progress = Progress(
            step.phase, step.index, segments_completed, len(plan.segments), self._call("arm.pose", self.arm.pose),
            self._call("finger.position_counts", self.finger.position_counts),
            self._call("finger.strain", self.finger.strain),
        )
        self.on_progress(progress)
