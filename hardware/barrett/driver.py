"""Barrett Hand BH8-262 in supervisory mode over a serial transport.

One command is in flight at a time: the driver writes ``<cmd>\\r``, reads back the ``len(cmd)``
echoed bytes, then reads up to the ``=> `` prompt. The text between is the reply; ``ERR n``
raises ``BarrettHandError``. Motion commands (``HI``, ``M``) block until the motion ends.

``stop()`` may be called from any thread: while a command is in flight it writes ``<m>T\\r`` at
once, and the thread that owns the command reads the stop's echo and prompt. Whether the hand
echoes bytes typed during a motion at once (the echo lands before the move's reply) or only after
the motion ends is unconfirmed, so the stop's echo is accepted anywhere after the command's own
echo: inside the move's reply it is cut out before the reply is checked. A stop written before
a command's echo was read precedes that command on the wire and is read first.

Power-up: ``wake()`` brings up the prompt and changes nothing on the hand. ``initialize(hsg)``
(``HI``) moves the finger to its stops and belongs once per power-up, after an operator's explicit
confirmation; ``reset()`` (``RESET``) de-initialises the motors and is an operator's request too.
"""

from __future__ import annotations

import logging
import re
import threading
from dataclasses import dataclass

from hardware.errors import (
    BarrettHandError,
    DeviceError,
    DeviceLimitError,
    LinkError,
    MotionStopped,
    ProtocolError,
    StopEngaged,
)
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


class FingerStopped(MotionStopped):
    """A move ended short of its target: ``stop()`` was called, or the strain limit or an obstacle
    ended it. ``position_counts`` is where the finger ended (``FGET P`` after the move), or ``None``
    when it could not be read (the stop latch refused the query)."""

    def __init__(self, target_counts: int, position_counts: int | None, requested: bool) -> None:
        self.target_counts = target_counts
        self.position_counts = position_counts
        self.requested = requested
        where = "at an unknown position" if position_counts is None else f"at {position_counts} counts"
        why = "stopped" if requested else "ended"
        cause = "" if requested else " (strain limit or obstruction)"
        super().__init__(DEVICE, f"move to {target_counts} {why} {where}{cause}")


class BarrettHand:
    """Driver for one motor of a BH8-262 (``motor`` is the prefix: ``"1"``, ``"2"``, ``"3"`` or ``"S"``)."""

    def __init__(self, transport: Transport, facts: BarrettFacts, motor: str = "1") -> None:
        if motor not in ("1", "2", "3", "S", "4"):
            raise ValueError(f"motor prefix must be 1, 2, 3, 4 or S, not {motor!r}")
        self.transport = transport
        self.facts = facts
        self.motor = motor
        self._command_lock = threading.Lock()
        # Orders command writes against in-flight stop writes and guards the two counters below.
        self._write_lock = threading.Lock()
        self._stops_unread = 0  # stops written while a command was in flight, prompt not yet read
        self._stop_echoes_read = 0  # of those, stops whose echo was already cut out of a reply
        self._stop_requested = threading.Event()
        self.limits: FingerLimits | None = None

    @property
    def _stop_text(self) -> str:
        return f"{self.motor}T"

    # --- exchange -----------------------------------------------------------------------------
    def command(self, text: str, timeout_s: float | None = None) -> str:
        """Send one supervisory command; return its reply text (prompt and line ends stripped)."""
        return self._command(text, timeout_s)

    def _command(self, text: str, timeout_s: float | None, *, refuse_if_stopped: bool = False, read_only: bool = False) -> str:
        with self._command_lock:
            self._consume_stops()
            try:
                reply = self._exchange(text, timeout_s, refuse_if_stopped=refuse_if_stopped, read_only=read_only)
            except (LinkError, ProtocolError):
                raise  # the stream is out of step: wake() brings it back
            except DeviceError:
                self._consume_stops()  # an ERR reply or a refused write leaves the stream in step
                raise
            self._consume_stops()
            return reply

    def _timeout(self, text: str, timeout_s: float | None) -> float:
        if timeout_s is not None:
            return timeout_s
        return self.facts.read_timeout_s + self.facts.per_char_timeout_s * len(text)

    def _exchange(self, text: str, timeout_s: float | None, *, refuse_if_stopped: bool = False, read_only: bool = False) -> str:
        timeout = self._timeout(text, timeout_s)
        with self._write_lock:
            if refuse_if_stopped and self._stop_requested.is_set():
                raise MotionStopped(DEVICE, f"{text!r} not sent: stop() was called")
            self.transport.write(text.encode("ascii") + b"\r", read_only=read_only)
            # Stops counted so far went out before this command: their output precedes its echo.
            preceding, self._stops_unread, self._stop_echoes_read = self._stops_unread, 0, 0
        for _ in range(preceding):
            self._read_stop_output(echo_read=False)
        echo = self.transport.read(len(text), timeout)
        if echo != text.encode("ascii"):
            raise ProtocolError(DEVICE, f"echo of {text!r} came back as {echo!r}")
        raw = self._cut_stop_echoes(self.transport.read_until(self.facts.prompt.encode("ascii"), timeout))
        return self._parse_reply(text, raw)

    def _cut_stop_echoes(self, raw: bytes) -> bytes:
        """Remove the echoes of in-flight stops that landed inside a reply (the hand echoed at once)."""
        stop = self._stop_text.encode("ascii")
        with self._write_lock:
            count = min(raw.count(stop), self._stops_unread - self._stop_echoes_read)
            self._stop_echoes_read += count
        if count:
            log.info("barrett: the stop's echo came inside the reply %r", raw)
        return raw.replace(stop, b"", count)

    def _parse_reply(self, text: str, raw: bytes) -> str:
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

    def _consume_stops(self) -> None:
        """Read the echo (unless already cut out of a reply) and prompt of every in-flight stop."""
        while True:
            with self._write_lock:
                if self._stops_unread == 0:
                    return
                self._stops_unread -= 1
                echo_read = self._stop_echoes_read > 0
                self._stop_echoes_read -= int(echo_read)
            self._read_stop_output(echo_read)

    def _read_stop_output(self, echo_read: bool) -> None:
        text = self._stop_text
        timeout = self.facts.stop_reply_timeout_s
        if not echo_read:
            echo = self.transport.read(len(text), timeout)
            if echo != text.encode("ascii"):
                raise ProtocolError(DEVICE, f"echo of the stop {text!r} came back as {echo!r}")
        self._parse_reply(text, self.transport.read_until(self.facts.prompt.encode("ascii"), timeout))

    # --- commands -----------------------------------------------------------------------------
    def wake(self) -> None:
        """Bring up the prompt with a bare CR, without resetting or moving anything on the hand."""
        with self._command_lock:
            self._resynchronise()
            self._consume_stops()

    def _resynchronise(self) -> None:
        with self._write_lock:
            self._stops_unread = self._stop_echoes_read = 0
            if dropped := self.transport.discard_input():
                log.info("barrett: dropped %r before waking the prompt", dropped)
            self.transport.write(b"\r", read_only=True)
        self.transport.read_until(self.facts.prompt.encode("ascii"), self.facts.read_timeout_s)

    def reset(self) -> None:
        """``RESET`` after waking the prompt: de-initialises the motors (HI is needed again).

        Only on an operator's explicit request; the banner must come back."""
        with self._command_lock:
            self._resynchronise()
            self.transport.write(b"RESET\r")
            raw = self.transport.read_until(self.facts.prompt.encode("ascii"), self.facts.read_timeout_s)
        if self.facts.reset_banner.encode("ascii") + b"\n" not in raw:
            raise ProtocolError(DEVICE, f"RESET did not return the firmware banner: {raw!r}")

    def initialize(self, hsg: int, timeout_s: float | None = None) -> None:
        """``<m>FSET HSG hsg`` then ``<m>HI``: the finger moves to its stops and its counter is zeroed.

        HI moves the finger over its whole range, so call it only after an operator explicitly
        confirmed that the workspace is clear, and once per power-up (``wake()`` keeps it). The
        strain stop is set first so that it already guards HI; an ``hsg`` that would disable it is
        refused before any byte is sent. Raises ``MotionStopped`` if ``stop()`` cut HI short (the
        motor may then be uninitialised: HI again)."""
        self._check_strain_limit(hsg)
        self.set_property("HSG", hsg)
        self._stop_requested.clear()
        self._command(f"{self.motor}HI", timeout_s, refuse_if_stopped=True)
        if self._stop_requested.is_set():
            raise MotionStopped(DEVICE, "HI stopped before it completed; the motor may be uninitialised")

    def set_property(self, name: str, value: int) -> None:
        self.command(f"{self.motor}FSET {name} {int(value)}")

    def get_property(self, name: str) -> int:
        reply = self._command(f"{self.motor}FGET {name}", None, read_only=True)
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
                raise DeviceLimitError(DEVICE, f"{name} {value} outside [{self.facts.velocity_min}, {self.facts.velocity_max}]")
            self.set_property(name, value)

    def set_strain_limit(self, hsg: int) -> None:
        self._check_strain_limit(hsg)
        self.set_property("HSG", hsg)

    def _check_strain_limit(self, hsg: int) -> None:
        if not 0 <= hsg < self.facts.hsg_disable_min:
            raise DeviceLimitError(DEVICE, f"HSG {hsg} would disable the strain stop (must be < {self.facts.hsg_disable_min})")

    def move_to(self, counts: int, timeout_s: float | None = None, tolerance_counts: int = 0) -> int:
        """Absolute ``<m>M counts``; blocks until the finger stops; returns the position reached.

        Raises ``FingerStopped`` (a ``MotionStopped``) with the position reached if ``stop()`` was
        called (also before the move was written: then nothing is sent) or the finger ended
        farther than ``tolerance_counts`` from the target (for instance when the strain limit tripped).
        """
        if self.limits is None:
            raise DeviceLimitError(DEVICE, "move refused: OT/CT not read (call read_limits first)")
        low, high = sorted((self.limits.open_counts, self.limits.close_counts))
        if not low <= counts <= high:
            raise DeviceLimitError(DEVICE, f"target {counts} counts outside [OT, CT] = [{low}, {high}]")
        self._stop_requested.clear()
        try:
            self._command(f"{self.motor}M {int(counts)}", timeout_s, refuse_if_stopped=True)
        except MotionStopped:
            raise FingerStopped(counts, self._position_after_stop(), requested=True) from None
        except BarrettHandError as exc:
            # A move cut short by T may be answered ERR 16 (could not reach position).
            if not self._stop_requested.is_set():
                raise
            log.info("barrett: stopped move answered %s", exc)
        if self._stop_requested.is_set():
            raise FingerStopped(counts, self._position_after_stop(), requested=True)
        position = self.get_property("P")
        if abs(position - counts) > tolerance_counts:
            raise FingerStopped(counts, position, requested=False)
        return position

    def _position_after_stop(self) -> int | None:
        try:
            return self.get_property("P")
        except StopEngaged as exc:
            log.info("barrett: position after the stop not read: %s", exc)
            return None

    def position_counts(self) -> int:
        return self.get_property("P")

    def strain(self) -> int:
        return self.get_property("SG")

    def stop(self) -> None:
        """``<m>T``: terminate motion now, also while a move is in flight on another thread.

        Never held back by the motion gate (``stop=True``). While a command is in flight the stop is
        written at once and its echo and prompt are read by the thread that owns the command."""
        self._stop_requested.set()
        if self._command_lock.acquire(blocking=False):
            try:
                self._consume_stops()
                self._stop_exchange()
            finally:
                self._command_lock.release()
            return
        with self._write_lock:
            self._stops_unread += 1
            try:
                self.transport.write(f"{self._stop_text}\r".encode("ascii"), stop=True)
            except LinkError:
                self._stops_unread -= 1
                raise
        log.info("barrett: stop sent while a command is in flight")

    def _stop_exchange(self) -> None:
        text = self._stop_text
        timeout = self.facts.stop_reply_timeout_s
        with self._write_lock:
            self.transport.write(f"{text}\r".encode("ascii"), stop=True)
        echo = self.transport.read(len(text), timeout)
        if echo != text.encode("ascii"):
            raise ProtocolError(DEVICE, f"echo of {text!r} came back as {echo!r}")
        self._parse_reply(text, self.transport.read_until(self.facts.prompt.encode("ascii"), timeout))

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
