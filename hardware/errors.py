"""Typed errors of the hardware layer.

Every failure that can stop an execution has its own type, so the executor and the console can
tell a refused plan (``TrajectoryValidationError``: nothing was sent) from a device that failed
while moving (``DeviceError`` and its subclasses: both devices are stopped).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass


class HardwareError(Exception):
    """Base class of every error raised by ``hardware``."""


class ConfigurationError(HardwareError):
    """A calibration, limits or facts file is missing a field or holds an impossible value."""


@dataclass(frozen=True)
class Violation:
    """One limit violated by one point of a trajectory.

    ``finger`` is ``"F1"`` or ``"F2"``; ``point_index`` indexes the trajectory points (0 = start);
    ``segment_index`` is the segment that contains the violation, or ``None`` for a start point.
    """

    finger: str
    point_index: int
    segment_index: int | None
    limit: str
    detail: str

    def describe(self) -> str:
        where = f"{self.finger} point {self.point_index}"
        if self.segment_index is not None:
            where += f" (segment {self.segment_index})"
        return f"{where}: limit '{self.limit}' violated: {self.detail}"


class TrajectoryValidationError(HardwareError):
    """A trajectory fails validation; nothing has been sent to any device."""

    def __init__(self, violations: Sequence[Violation]) -> None:
        self.violations = tuple(violations)
        lines = [v.describe() for v in self.violations]
        super().__init__(f"trajectory refused, {len(lines)} violation(s):\n  " + "\n  ".join(lines))


class NotAtHome(HardwareError):
    """The devices are not where the plan starts (its home); nothing has moved."""


class TrajectoryFormatError(HardwareError):
    """Fingertip paths that make no trajectory (wrong shape, NaN, a frame with one driven finger), or a bad speed or mode."""


class DeviceError(HardwareError):
    """A device failed, refused a command or could not be reached."""

    def __init__(self, device: str, message: str) -> None:
        self.device = device
        super().__init__(f"{device}: {message}")


class LinkError(DeviceError):
    """The byte link to a device is closed or broken."""


class LinkTimeout(LinkError):
    """A device did not answer within the allotted time."""


class ProtocolError(DeviceError):
    """A device answered with bytes that do not parse as its protocol (garbage, bad length)."""


class DeviceLimitError(DeviceError):
    """The driver's last check next to the wire refused a command outside the device's limits."""


class MotionStopped(DeviceError):
    """A motion ended early because ``stop()`` was called or the device braked."""


class StopEngaged(DeviceError):
    """A command was refused before any byte was written: the rig's stop latch is engaged."""


class HeartbeatLost(LinkError):
    """The heartbeat to the controller failed: the controller has braked and stays braked until
    the host resets the brake; the driver refuses motion until then."""


class NotReady(DeviceError):
    """A device's status forbids motion (drives off, e-stop, manual mode, error, brake latched,
    hand not initialised); nothing was moved. ``reasons`` names each failed condition."""

    def __init__(self, device: str, reasons: Sequence[str]) -> None:
        self.reasons = tuple(reasons)
        super().__init__(device, "not ready for motion: " + "; ".join(self.reasons))


class PathDeviation(DeviceError):
    """The arm left its straight line by more than the path tolerance while moving; it was stopped."""


class SynchronyLost(DeviceError):
    """A device fell behind the other by more than the synchrony tolerance; both were stopped."""


class GoalMissed(DeviceError):
    """A move ended farther from its goal than the goal tolerance."""


class EmergencyStop(DeviceError):
    """The device reports an emergency stop."""


class BarrettHandError(DeviceError):
    """The Barrett Hand answered ``ERR n``; ``code`` is the positive bit-flag sum ``n``."""

    def __init__(self, command: str, code: int, meanings: Mapping[int, str]) -> None:
        self.command = command
        self.code = code
        self.flags = tuple(bit for bit in sorted(meanings) if code & bit)
        unknown = code & ~sum(self.flags)
        parts = [f"{bit} {meanings[bit]}" for bit in self.flags]
        if unknown:
            parts.append(f"{unknown} (no meaning on record)")
        self.meaning = "; ".join(parts)
        super().__init__("barrett", f"command {command!r} answered ERR {code}: {self.meaning}")


class AdeptFailure(DeviceError):
    """The Cobra's V+ server answered FAILURE; ``result`` is the vendor result code."""

    def __init__(self, request: str, result: int, meaning: str) -> None:
        self.request = request
        self.result = result
        self.meaning = meaning
        super().__init__("adept", f"{request} answered FAILURE, result {result}: {meaning}")


class ExecutionAborted(HardwareError):
    """An execution was aborted; both devices were sent stop. ``cause`` holds the reason."""

    def __init__(self, segment_index: int | None, cause: BaseException | str) -> None:
        self.segment_index = segment_index
        self.cause = cause
        where = "before the first segment" if segment_index is None else f"in segment {segment_index}"
        super().__init__(f"execution aborted {where}: {cause}")
