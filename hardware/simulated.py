"""Simulated devices (the default backend): same interfaces as the drivers, no I/O.

They move in real time divided by ``time_scale``, refuse what the real devices refuse (the
Cobra's workspace from ``unconfirmed.toml``, the finger's [OT, CT], the velocity range), honour
``stop()`` from another thread during a move, and record every command and reply as text in the
recorder, so a dry run leaves the same command list as a real run. Like the transports, they
send every command but a stop through the ``MotionGate``, if given.
"""

from __future__ import annotations

import math
import threading
import time

from hardware.adept.kinematics import Elbow, UnreachableError, line_duration_s, line_progress_mm, solve_ik
from hardware.adept.simple_message import CobraPose
from hardware.barrett.driver import FingerLimits
from hardware.errors import AdeptFailure, DeviceLimitError, LinkError, LinkTimeout, MotionStopped
from hardware.facts import AdeptFacts, BarrettFacts, CobraLimits
from hardware.gate import MotionGate
from hardware.recorder import Recorder

_TICK_S = 0.005


class SimulatedCobra:
    def __init__(
        self, facts: AdeptFacts, limits: CobraLimits, recorder: Recorder, *, time_scale: float = 1.0,
        elbow: Elbow = "righty", home: CobraPose | None = None, device: str = "adept", gate: MotionGate | None = None,
    ) -> None:
        self.facts = facts
        self.limits = limits
        self.recorder = recorder
        self.gate = gate or MotionGate()
        self.time_scale = time_scale
        self.elbow: Elbow = elbow
        self.device = device
        self._pose = home or CobraPose(400.0, 0.0, 300.0, 0.0, facts.tool_pitch_deg, 0.0)
        self._brake = threading.Event()
        self._closed = False

    def _check_open(self) -> None:
        if self._closed:
            raise LinkError(self.device, "simulated device is closed")

    def pose(self) -> CobraPose:
        self._check_open()
        return self._pose

    def move_line(self, pose: CobraPose, speed_mm_s: float, accel_pct: float, timeout_s: float) -> CobraPose:
        self._check_open()
        with self.gate.command(self.device):
            self.recorder.record(self.device, "tx", f"CART_LINE {pose.as_tuple()} {speed_mm_s:.3f} mm/s ACCEL {accel_pct:.1f}".encode())
        start = self._pose
        distance = math.dist(start.as_tuple()[:3], pose.as_tuple()[:3])
        steps = max(1, math.ceil(distance))
        for i in range(steps + 1):
            f = i / steps
            try:
                solve_ik(*(a + (b - a) * f for a, b in zip(start.as_tuple()[:4], pose.as_tuple()[:4], strict=True)), self.limits, self.elbow)
            except UnreachableError as exc:
                self.recorder.record(self.device, "rx", f"FAILURE 1 {exc}".encode())
                raise AdeptFailure("CART_LINE", 1, str(exc)) from exc
        accel = self.facts.accel_100pct_mm_s2 * accel_pct / 100.0
        duration = line_duration_s(distance, speed_mm_s, accel) / self.time_scale
        if duration > timeout_s:
            raise LinkTimeout(self.device, f"simulated move needs {duration:.2f} s > timeout {timeout_s:.2f} s")
        self._brake.clear()
        began = time.monotonic()
        while True:
            elapsed = min(time.monotonic() - began, duration)
            travelled = line_progress_mm(elapsed * self.time_scale, distance, speed_mm_s, accel)
            f = travelled / distance if distance > 0 else 1.0
            self._pose = CobraPose(*(a + (b - a) * f for a, b in zip(start.as_tuple(), pose.as_tuple(), strict=True)))
            if self._brake.is_set():
                self.recorder.record(self.device, "rx", f"FAILURE 2 stopped at {self._pose.as_tuple()}".encode())
                raise MotionStopped(self.device, f"simulated move stopped at {self._pose}")
            if elapsed >= duration:
                self.recorder.record(self.device, "rx", f"SUCCESS {self._pose.as_tuple()}".encode())
                return self._pose
            time.sleep(_TICK_S)

    def stop(self) -> None:
        self.recorder.record(self.device, "tx", b"STOP_TRAJECTORY")
        self._brake.set()

    def close(self) -> None:
        if not self._closed:
            self.stop()
            self._closed = True


class SimulatedBarrettFinger:
    def __init__(
        self, facts: BarrettFacts, recorder: Recorder, *, motor: str = "2", time_scale: float = 1.0,
        contact_counts: int | None = None, strain_per_count: float = 0.05, device: str = "barrett",
        gate: MotionGate | None = None,
    ) -> None:
        self.facts = facts
        self.recorder = recorder
        self.gate = gate or MotionGate()
        self.motor = motor
        self.time_scale = time_scale
        self.contact_counts = contact_counts
        self.strain_per_count = strain_per_count
        self.device = device
        self.limits: FingerLimits | None = None
        self._counts = 0.0
        self._close_velocity = 100
        self._open_velocity = 100
        self._hsg = 256
        self._brake = threading.Event()
        self._closed = False

    def _command(self, text: str, reply: str = "") -> None:
        if self._closed:
            raise LinkError(self.device, "simulated device is closed")
        with self.gate.command(self.device):
            self.recorder.record(self.device, "tx", f"{text}\r".encode())
        self.recorder.record(self.device, "rx", f"{text}\n\r{reply + chr(10) + chr(13) if reply else ''}=> ".encode())

    def initialize(self, timeout_s: float | None = None) -> None:
        """``HI``: the finger runs to its stops and ends open (0 counts)."""
        self._command(f"{self.motor}HI")
        self._counts = 0.0

    def read_limits(self) -> FingerLimits:
        self._command(f"{self.motor}FGET OT", "0")
        self._command(f"{self.motor}FGET CT", str(self.facts.finger_counts_max))
        self.limits = FingerLimits(0, self.facts.finger_counts_max)
        return self.limits

    def set_velocity(self, close_velocity: int, open_velocity: int) -> None:
        for name, value in (("MCV", close_velocity), ("MOV", open_velocity)):
            if not self.facts.velocity_min <= value <= self.facts.velocity_max:
                raise DeviceLimitError(self.device, f"{name} {value} outside [{self.facts.velocity_min}, {self.facts.velocity_max}]")
            self._command(f"{self.motor}FSET {name} {value}")
        self._close_velocity, self._open_velocity = close_velocity, open_velocity

    def set_strain_limit(self, hsg: int) -> None:
        if not 0 <= hsg < self.facts.hsg_disable_min:
            raise DeviceLimitError(self.device, f"HSG {hsg} would disable the strain stop")
        self._command(f"{self.motor}FSET HSG {hsg}")
        self._hsg = hsg

    def strain(self) -> int:
        value = 0
        if self.contact_counts is not None and self._counts > self.contact_counts:
            value = min(255, round((self._counts - self.contact_counts) * self.strain_per_count))
        self._command(f"{self.motor}FGET SG", str(value))
        return value

    def position_counts(self) -> int:
        self._command(f"{self.motor}FGET P", str(round(self._counts)))
        return round(self._counts)

    def move_to(self, counts: int, timeout_s: float | None = None, tolerance_counts: int = 0) -> int:
        if self.limits is None:
            raise DeviceLimitError(self.device, "move refused: OT/CT not read (call read_limits first)")
        if not self.limits.open_counts <= counts <= self.limits.close_counts:
            raise DeviceLimitError(self.device, f"target {counts} counts outside [OT, CT]")
        start = self._counts
        target = float(counts)
        if self.contact_counts is not None and target > start:
            trip = self.contact_counts + self._hsg / self.strain_per_count
            target = min(target, max(start, trip))
        velocity = self._close_velocity if target >= start else self._open_velocity
        duration = abs(target - start) / (velocity / self.facts.control_period_s) / self.time_scale
        if timeout_s is not None and duration > timeout_s:
            raise LinkTimeout(self.device, f"simulated move needs {duration:.2f} s > timeout {timeout_s:.2f} s")
        self._command(f"{self.motor}M {counts}")
        self._brake.clear()
        began = time.monotonic()
        while True:
            elapsed = min(time.monotonic() - began, duration)
            self._counts = start + (target - start) * (elapsed / duration if duration > 0 else 1.0)
            if self._brake.is_set():
                raise MotionStopped(self.device, f"simulated move to {counts} stopped at {round(self._counts)} counts")
            if elapsed >= duration:
                break
            time.sleep(_TICK_S)
        position = self.position_counts()
        if abs(position - counts) > tolerance_counts:
            raise MotionStopped(self.device, f"move to {counts} ended at {position} counts (strain limit or obstruction)")
        return position

    def stop(self) -> None:
        self.recorder.record(self.device, "tx", f"{self.motor}T\r".encode())
        self._brake.set()

    def close(self) -> None:
        if not self._closed:
            self.stop()
            self._closed = True
