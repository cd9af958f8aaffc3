"""Simulated devices (the default backend): same interfaces as the drivers, no I/O.

They move in real time divided by ``time_scale``, refuse what the real devices refuse (the
Cobra's workspace from ``unconfirmed.toml``, a latched brake, the finger's [OT, CT], the velocity
range, a move before ``HI``), honour ``stop()`` from another thread during a move, and record
every command and reply as the bytes the drivers exchange with the real devices (simple_message
frames on ``adept.motion`` / ``adept.system``, the hand's command lines, echoes and prompts on
``barrett``), so a simulated run leaves the same log, in the same format, as a real one. Like the
transports, they send every command but a stop through the ``MotionGate``, if given.

What a real rig keeps between executions (where the arm is, whether the hand was initialised
since power-up, the controller's brake latch) lives in a ``SimulatedRigState`` that outlives the
devices opened for one execution.
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from dataclasses import dataclass

from hardware.adept.driver import cart_line_outcome, check_goal, readiness_problems
from hardware.adept.kinematics import Elbow, UnreachableError, line_duration_s, line_progress_mm, solve_ik
from hardware.adept.simple_message import (
    CartLineReply,
    CartLineRequest,
    Codec,
    CobraPose,
    CommType,
    Frame,
    ReplyCode,
    RobotStatus,
)
from hardware.barrett.driver import FingerLimits
from hardware.errors import (
    BarrettHandError,
    DeviceLimitError,
    HeartbeatLost,
    LinkError,
    LinkTimeout,
    MotionStopped,
    NotReady,
)
from hardware.facts import AdeptFacts, BarrettFacts, CobraLimits
from hardware.gate import MotionGate
from hardware.recorder import Recorder

_TICK_S = 0.005
RESULT_DONE, RESULT_UNREACHABLE, RESULT_STOPPED, RESULT_LATCHED = 0, 1, 2, 5
_ERR_NOT_INITIALIZED = 4


@dataclass
class SimulatedRigState:
    """The simulated rig between executions: arm pose, finger counts, hand initialised since
    power-up, the controller's brake latch (set by a stop, cleared only by ``reset_brake``)."""

    pose: CobraPose
    finger_counts: float = 0.0
    hand_initialized: bool = False
    brake_latched: bool = False


class SimulatedCobra:
    def __init__(
        self, facts: AdeptFacts, limits: CobraLimits, recorder: Recorder, state: SimulatedRigState, *,
        time_scale: float = 1.0, elbow: Elbow = "righty", gate: MotionGate | None = None,
    ) -> None:
        self.facts = facts
        self.limits = limits
        self.recorder = recorder
        self.state = state
        self.gate = gate or MotionGate()
        self.time_scale = time_scale
        self.elbow: Elbow = elbow
        self.codec = Codec.for_facts(facts)
        self._seq = itertools.count()
        self._brake = threading.Event()
        self._in_motion = False
        self._closed = False

    # --- the exchange a driver would have -----------------------------------------------------
    def _exchange(self, connection: str, request: Frame, reply: Frame, *, stop: bool = False, read_only: bool = False) -> None:
        if self._closed:
            raise LinkError(f"adept.{connection}", "simulated device is closed")
        data = self.codec.encode(request)
        if stop or read_only:
            self.recorder.record(f"adept.{connection}", "tx", data)
        else:
            with self.gate.command(f"adept.{connection}"):
                self.recorder.record(f"adept.{connection}", "tx", data)
        self.recorder.record(f"adept.{connection}", "rx", self.codec.encode(reply))

    def _reply(self, request: Frame, code: ReplyCode, body: bytes = b"") -> Frame:
        return Frame(request.msg_type, CommType.SERVICE_REPLY, code, body)

    # --- system connection --------------------------------------------------------------------
    def ping(self) -> None:
        request = self.codec.ping_request()
        self._exchange("system", request, self._reply(request, ReplyCode.SUCCESS), read_only=True)

    def status(self) -> RobotStatus:
        latched = self.state.brake_latched
        status = RobotStatus(drives_powered=1, e_stopped=0, error_code=0, in_error=0,
                             in_motion=1 if self._in_motion else 0, mode=2, motion_possible=0 if latched else 1)
        request = self.codec.status_request()
        self._exchange("system", request, self._reply(request, ReplyCode.SUCCESS, self.codec.status_body(status)), read_only=True)
        return status

    def require_ready(self) -> RobotStatus:
        status = self.status()
        problems = readiness_problems(status)
        if problems:
            raise NotReady("adept", problems)
        return status

    def reset_brake(self) -> None:
        request = self.codec.brake_reset_request()
        self._exchange("system", request, self._reply(request, ReplyCode.SUCCESS))
        self.state.brake_latched = False

    def pose(self) -> CobraPose:
        request = self.codec.cart_pose_request()
        pose = self.state.pose
        self._exchange("system", request, self._reply(request, ReplyCode.SUCCESS, self.codec.pose_body(pose)), read_only=True)
        return pose

    def stop(self) -> None:
        request = self.codec.stop_request()
        self._brake.set()
        self.state.brake_latched = True
        self._exchange("system", request, self._reply(request, ReplyCode.SUCCESS, request.body), stop=True)

    # --- motion connection --------------------------------------------------------------------
    def move_line(
        self, pose: CobraPose, speed_mm_s: float, accel_pct: float, timeout_s: float, *, tolerance_mm: float | None = None,
    ) -> CobraPose:
        if self._closed:
            raise LinkError("adept.motion", "simulated device is closed")
        request = CartLineRequest(next(self._seq), pose, speed_mm_s, accel_pct)
        frame = self.codec.cart_line_request(request)
        with self.gate.command("adept.motion"):
            self.recorder.record("adept.motion", "tx", self.codec.encode(frame))
        result = self._run_line(pose, speed_mm_s, accel_pct, timeout_s)
        reply = CartLineReply(request.seq, result, self.state.pose)
        code = ReplyCode.SUCCESS if result == RESULT_DONE else ReplyCode.FAILURE
        self.recorder.record("adept.motion", "rx", self.codec.encode(self._reply(frame, code, self.codec.cart_line_reply_body(reply))))
        reached = cart_line_outcome(request, code, reply, self.facts)
        check_goal(request, reached, tolerance_mm)
        return reached

    def _run_line(self, target: CobraPose, speed_mm_s: float, accel_pct: float, timeout_s: float) -> int:
        if self.state.brake_latched:
            return RESULT_LATCHED
        start = self.state.pose
        distance = math.dist(start.as_tuple()[:3], target.as_tuple()[:3])
        for i in range(max(1, math.ceil(distance)) + 1):
            f = i / max(1, math.ceil(distance))
            try:
                solve_ik(*(a + (b - a) * f for a, b in zip(start.as_tuple()[:4], target.as_tuple()[:4], strict=True)),
                         self.limits, self.elbow)
            except UnreachableError:
                return RESULT_UNREACHABLE
        accel = self.facts.accel_100pct_mm_s2 * accel_pct / 100.0
        duration = line_duration_s(distance, speed_mm_s, accel) / self.time_scale
        if duration > timeout_s:
            raise LinkTimeout("adept.motion", f"simulated move needs {duration:.2f} s > timeout {timeout_s:.2f} s")
        self._brake.clear()
        self._in_motion = True
        began = time.monotonic()
        try:
            while True:
                elapsed = min(time.monotonic() - began, duration)
                travelled = line_progress_mm(elapsed * self.time_scale, distance, speed_mm_s, accel)
                f = travelled / distance if distance > 0 else 1.0
                self.state.pose = CobraPose(*(a + (b - a) * f for a, b in zip(start.as_tuple(), target.as_tuple(), strict=True)))
                if self._brake.is_set():
                    return RESULT_STOPPED
                if elapsed >= duration:
                    return RESULT_DONE
                time.sleep(_TICK_S)
        finally:
            self._in_motion = False

    @property
    def heartbeat_error(self) -> HeartbeatLost | None:
        return None

    def close(self) -> None:
        if not self._closed:
            self.stop()
            self._closed = True


class SimulatedBarrettFinger:
    def __init__(
        self, facts: BarrettFacts, recorder: Recorder, state: SimulatedRigState, *, motor: str = "2",
        time_scale: float = 1.0, contact_counts: int | None = None, strain_per_count: float = 0.05,
        gate: MotionGate | None = None,
    ) -> None:
        self.facts = facts
        self.recorder = recorder
        self.state = state
        self.gate = gate or MotionGate()
        self.motor = motor
        self.time_scale = time_scale
        self.contact_counts = contact_counts
        self.strain_per_count = strain_per_count
        self.limits: FingerLimits | None = None
        self._close_velocity = 100
        self._open_velocity = 100
        self._hsg = 256
        self._brake = threading.Event()
        self._closed = False

    def _command(self, text: str, reply: str = "", *, ungated: bool = False) -> None:
        """Record the exchange as the driver has it: ``text CR`` out; the echo, then the reply and
        prompt in. ``ungated``: a stop or a query, which the gate never holds back."""
        self._send(text, ungated=ungated)
        self._answer(text, reply)

    def _query(self, name: str, value: int) -> int:
        """``FGET name``: read-only, so the gate does not hold it back (as it does not a stop)."""
        self._command(f"{self.motor}FGET {name}", str(value), ungated=True)
        return value

    def _send(self, text: str, *, ungated: bool = False) -> None:
        if self._closed:
            raise LinkError("barrett", "simulated device is closed")
        data = f"{text}\r".encode("ascii")
        if ungated:
            self.recorder.record("barrett", "tx", data)
        else:
            with self.gate.command("barrett"):
                self.recorder.record("barrett", "tx", data)

    def _answer(self, text: str, reply: str = "") -> None:
        line_end, prompt = self.facts.line_end, self.facts.prompt
        self.recorder.record("barrett", "rx", text.encode("ascii"))
        self.recorder.record("barrett", "rx", f"{line_end}{reply + line_end if reply else ''}{prompt}".encode("latin-1"))

    def _refuse_unless_initialized(self, text: str) -> None:
        if not self.state.hand_initialized:
            self._command(text, f"ERR {_ERR_NOT_INITIALIZED}")
            raise BarrettHandError(text, _ERR_NOT_INITIALIZED, self.facts.error_bits)

    def wake(self) -> None:
        if self._closed:
            raise LinkError("barrett", "simulated device is closed")
        self.recorder.record("barrett", "tx", b"\r")  # wakes the prompt, moves nothing: not gated
        self.recorder.record("barrett", "rx", f"{self.facts.line_end}{self.facts.prompt}".encode("latin-1"))

    def initialize(self, hsg: int, timeout_s: float | None = None) -> None:
        """``FSET HSG`` then ``HI``: the finger runs to its stops and ends open (0 counts)."""
        self.set_strain_limit(hsg)
        self._command(f"{self.motor}HI")
        self.state.finger_counts = 0.0
        self.state.hand_initialized = True

    def read_limits(self) -> FingerLimits:
        self.limits = FingerLimits(self._query("OT", 0), self._query("CT", self.facts.finger_counts_max))
        return self.limits

    def set_velocity(self, close_velocity: int, open_velocity: int) -> None:
        for name, value in (("MCV", close_velocity), ("MOV", open_velocity)):
            if not self.facts.velocity_min <= value <= self.facts.velocity_max:
                raise DeviceLimitError("barrett", f"{name} {value} outside [{self.facts.velocity_min}, {self.facts.velocity_max}]")
            self._command(f"{self.motor}FSET {name} {value}")
        self._close_velocity, self._open_velocity = close_velocity, open_velocity

    def set_strain_limit(self, hsg: int) -> None:
        if not 0 <= hsg < self.facts.hsg_disable_min:
            raise DeviceLimitError("barrett", f"HSG {hsg} would disable the strain stop")
        self._command(f"{self.motor}FSET HSG {hsg}")
        self._hsg = hsg

    def strain(self) -> int:
        value = 0
        if self.contact_counts is not None and self.state.finger_counts > self.contact_counts:
            value = min(255, round((self.state.finger_counts - self.contact_counts) * self.strain_per_count))
        return self._query("SG", value)

    def position_counts(self) -> int:
        return self._query("P", round(self.state.finger_counts))

    def move_to(self, counts: int, timeout_s: float | None = None, tolerance_counts: int = 0) -> int:
        if self.limits is None:
            raise DeviceLimitError("barrett", "move refused: OT/CT not read (call read_limits first)")
        if not self.limits.open_counts <= counts <= self.limits.close_counts:
            raise DeviceLimitError("barrett", f"target {counts} counts outside [OT, CT]")
        text = f"{self.motor}M {counts}"
        self._refuse_unless_initialized(text)
        self._send(text)
        start = self.state.finger_counts
        target = float(counts)
        if self.contact_counts is not None and target > start:
            trip = self.contact_counts + self._hsg / self.strain_per_count
            target = min(target, max(start, trip))
        velocity = self._close_velocity if target >= start else self._open_velocity
        duration = abs(target - start) / (velocity / self.facts.control_period_s) / self.time_scale
        if timeout_s is not None and duration > timeout_s:
            raise LinkTimeout("barrett", f"simulated move needs {duration:.2f} s > timeout {timeout_s:.2f} s")
        self._brake.clear()
        began = time.monotonic()
        while True:
            elapsed = min(time.monotonic() - began, duration)
            self.state.finger_counts = start + (target - start) * (elapsed / duration if duration > 0 else 1.0)
            if self._brake.is_set() or elapsed >= duration:
                break
            time.sleep(_TICK_S)
        self._answer(text)
        position = self.position_counts()
        if self._brake.is_set():
            raise MotionStopped("barrett", f"move to {counts} stopped at {position} counts")
        if abs(position - counts) > tolerance_counts:
            raise MotionStopped("barrett", f"move to {counts} ended at {position} counts (strain limit or obstruction)")
        return position

    def stop(self) -> None:
        self._brake.set()
        self._command(f"{self.motor}T", ungated=True)

    def close(self) -> None:
        if not self._closed:
            self.stop()
            self._closed = True
