"""The interfaces the executor drives; the drivers implement them (on real links, on the emulators, and on the simulated rig)."""

from __future__ import annotations

from typing import Protocol

from hardware.adept.simple_message import CobraPose, RobotStatus


class ArmDevice(Protocol):
    """The Cobra carrying F1 (``AdeptCobra``)."""

    def move_line(
        self,
        pose: CobraPose,
        speed_mm_s: float,
        accel_pct: float,
        timeout_s: float,
        *,
        tolerance_mm: float | None = None,
    ) -> CobraPose: ...

    def pose(self) -> CobraPose: ...

    def status(self) -> RobotStatus: ...

    def require_ready(self) -> RobotStatus: ...

    def reset_brake(self) -> None: ...

    def stop(self) -> None: ...

    def close(self) -> None: ...


class FingerDevice(Protocol):
    """The Barrett finger pushing F2 (``BarrettHand``)."""

    def wake(self) -> None: ...

    def initialize(self, hsg: int, timeout_s: float | None = None) -> None: ...

    def read_limits(self) -> object: ...

    def set_velocity(self, close_velocity: int, open_velocity: int) -> None: ...

    def set_strain_limit(self, hsg: int) -> None: ...

    def move_to(self, counts: int, timeout_s: float | None = None, tolerance_counts: int = 0) -> int: ...

    def position_counts(self) -> int: ...

    def strain(self) -> int: ...

    def stop(self) -> None: ...

    def close(self) -> None: ...
