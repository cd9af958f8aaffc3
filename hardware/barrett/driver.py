"""Barrett Hand BH8-262 in supervisory mode over a serial transport.

One command is in flight at a time: the driver writes ``<cmd>\\r``, reads back the ``len(cmd)``
echoed bytes, then reads up to the ``=> `` prompt. The text between is the reply; ``ERR n``
raises ``BarrettHandError``. Motion commands (``HI``, ``M``) block until the motion ends.

``stop()`` may be called from any thread: while a move is in flight it writes ``<m>T\\r`` at once
and the thread that owns the move consumes the stop's echo and prompt after the move's own.
"""

from __future__ import annotations

import logging
import re
import threading
from dataclasses import dataclass

from hardware.errors import BarrettHandError, DeviceLimitError, LinkError, MotionStopped, ProtocolError
from hardware.facts import BarrettFacts
from hardware.transport import Transport

log = logging.getLogger(__name__)

DEVICE = "barrett"
_ERR = re.compile(r"^ERR (\d+)$")
_PRINTABLE = re.compile(r"^[\x20-\x7e\n\r]*$")


@dataclass(frozen=True)
class FingerLimits:
    """Open and close targets of one motor, in encoder counts, as read from the hand."""

    open_counts: int
    close_counts: int


class BarrettHand:
    """Driver for one motor of a BH8-262 (``motor`` is the prefix: ``"1"``, ``"2"``, ``"3"`` or ``"S"``)."""

    def __init__(self, transport: Transport, facts: BarrettFacts, motor: str = "1") -> None:
        if motor not in ("1", "2", "3", "S", "4"):
            raise ValueError(f"motor prefix must be 1, 2, 3, 4 or S, not {motor!r}")
        self.transport = transport
        self.facts = facts
        self.motor = motor
        self._command_lock = threading.Lock()
        self._pending_lock = threading.Lock()
        self._pending_stops = 0
        self._stop_requested = threading.Event()
        self.limits: FingerLimits | None = None

    # --- exchange -----------------------------------------------------------------------------
    def command(self, text: str, timeout_s: float | None = None) -> str:
        """Send one supervisory command; return its reply text (prompt and line ends stripped)."""
        with self._command_lock:
            self._consume_pending_stops()
            reply = self._exchange(text, timeout_s)
            self._consume_pending_stops()
            return reply

    def _timeout(self, text: str, timeout_s: float | None) -> float:
        if timeout_s is not None:
            return timeout_s
        return self.facts.read_timeout_s + self.facts.per_char_timeout_s * len(text)

    def _exchange(self, text: str, timeout_s: float | None, *, stop: bool = False) -> str:
        timeout = self._timeout(text, timeout_s)
        self.transport.write(text.encode("ascii") + b"\r", stop=stop)
        echo = self.transport.read(len(text), timeout)
        if echo != text.encode("ascii"):
            raise ProtocolError(DEVICE, f"echo of {text!r} came back as {echo!r}")
        raw = self.transport.read_until(self.facts.prompt.encode("ascii"), timeout)
        body = raw[: -len(self.facts.prompt)].decode("latin-1")
        if not _PRINTABLE.match(body):
            raise ProtocolError(DEVICE, f"reply to {text!r} holds non-printable bytes: {raw!r}")
        if not body.startswith(self.facts.line_end) or not body.endswith(self.facts.line_end):
            raise ProtocolError(DEVICE, f"reply to {text!r} is not framed by LF CR: {raw!r}")
        reply = body.strip()
        if match := _ERR.match(reply):
            raise BarrettHandError(text, int(match.group(1)), self.facts.error_bits)
        if "ERR" in reply:
            raise ProtocolError(DEVICE, f"reply to {text!r} holds a malformed error: {reply!r}")
        return reply

    def _consume_pending_stops(self) -> None:
        while True:
            with self._pending_lock:
                if self._pending_stops == 0:
                    return
                self._pending_stops -= 1
            self._exchange_reply_only(f"{self.motor}T")

    def _exchange_reply_only(self, text: str) -> None:
        timeout = self.facts.stop_reply_timeout_s
        echo = self.transport.read(len(text), timeout)
        if echo != text.encode("ascii"):
            raise ProtocolError(DEVICE, f"echo of the stop {text!r} came back as {echo!r}")
        raw = self.transport.read_until(self.facts.prompt.encode("ascii"), timeout)
        reply = raw[: -len(self.facts.prompt)].decode("latin-1").strip()
        if match := _ERR.match(reply):
            raise BarrettHandError(text, int(match.group(1)), self.facts.error_bits)

    # --- commands -----------------------------------------------------------------------------
    def reset(self) -> None:
        """Wake the prompt with a bare CR, then ``RESET``; the banner must come back."""
        with self._command_lock:
            self.transport.discard_input()
            self.transport.write(b"\r")
            self.transport.read_until(self.facts.prompt.encode("ascii"), self.facts.read_timeout_s)
            self.transport.write(b"RESET\r")
            raw = self.transport.read_until(self.facts.prompt.encode("ascii"), self.facts.read_timeout_s)
        if self.facts.reset_banner.encode("ascii") + b"\n" not in raw:
            raise ProtocolError(DEVICE, f"RESET did not return the firmware banner: {raw!r}")

    def initialize(self, timeout_s: float | None = None) -> None:
        """``<m>HI``: the finger moves to its stops. Only after the operator confirmed."""
        self.command(f"{self.motor}HI", timeout_s)

    def set_property(self, name: str, value: int) -> None:
        self.command(f"{self.motor}FSET {name} {int(value)}")

    def get_property(self, name: str) -> int:
        reply = self.command(f"{self.motor}FGET {name}")
        try:
            (value,) = (int(v) for v in reply.split())
        except ValueError as exc:
            raise ProtocolError(DEVICE, f"FGET {name} answered {reply!r}, not one integer") from exc
        return value

    def read_limits(self) -> FingerLimits:
        """Read OT and CT; later ``move_to`` calls refuse targets outside them."""
        self.limits = FingerLimits(self.get_property("OT"), self.get_property("CT"))
        return self.limits

    def set_velocity(self, close_velocity: int, open_velocity: int) -> None:
        for name, value in (("MCV", close_velocity), ("MOV", open_velocity)):
            if not self.facts.velocity_min <= value <= self.facts.velocity_max:
                raise DeviceLimitError(
                    DEVICE, f"{name} {value} outside [{self.facts.velocity_min}, {self.facts.velocity_max}]"
                )
            self.set_property(name, value)

    def set_strain_limit(self, hsg: int) -> None:
        if not 0 <= hsg < self.facts.hsg_disable_min:
            raise DeviceLimitError(DEVICE, f"HSG {hsg} would disable the strain stop (must be < {self.facts.hsg_disable_min})")
        self.set_property("HSG", hsg)

    def move_to(self, counts: int, timeout_s: float | None = None, tolerance_counts: int = 0) -> int:
        """Absolute ``<m>M counts``; blocks until the finger stops; returns the position reached.

        Raises ``MotionStopped`` if ``stop()`` was called or the finger ended farther than
        ``tolerance_counts`` from the target (for instance when the strain limit tripped).
        """
        if self.limits is None:
            raise DeviceLimitError(DEVICE, "move refused: OT/CT not read (call read_limits first)")
        low, high = sorted((self.limits.open_counts, self.limits.close_counts))
        if not low <= counts <= high:
            raise DeviceLimitError(DEVICE, f"target {counts} counts outside [OT, CT] = [{low}, {high}]")
        self._stop_requested.clear()
        self.command(f"{self.motor}M {int(counts)}", timeout_s)
        position = self.get_property("P")
        if self._stop_requested.is_set():
            raise MotionStopped(DEVICE, f"move to {counts} stopped at {position} counts")
        if abs(position - counts) > tolerance_counts:
            raise MotionStopped(
                DEVICE, f"move to {counts} ended at {position} counts (strain limit or obstruction)"
            )
        return position

    def position_counts(self) -> int:
        return self.get_property("P")

    def strain(self) -> int:
        return self.get_property("SG")

    def stop(self) -> None:
        """``<m>T``: terminate motion now, also while a move is in flight on another thread."""
        self._stop_requested.set()
        if self._command_lock.acquire(blocking=False):
            try:
                self._consume_pending_stops()
                self._exchange(f"{self.motor}T", self.facts.stop_reply_timeout_s, stop=True)
            finally:
                self._command_lock.release()
            return
        with self._pending_lock:
            self._pending_stops += 1
        log.info("barrett: stop sent while a command is in flight")
        self.transport.write(f"{self.motor}T\r".encode("ascii"), stop=True)

    def close(self) -> None:
        """Make the finger safe (stop) and close the link; never raises for a dead link."""
        try:
            if not self.transport.closed:
                self.stop()
        except (LinkError, ProtocolError, BarrettHandError) as exc:
            log.warning("barrett: stop on close failed: %s", exc)
        finally:
            self.transport.close()

    def __enter__(self) -> BarrettHand:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
