"""BH8-262 supervisory-mode emulator on a pseudo-terminal.

The emulator owns the pty master; a driver opens the slave path through pyserial as it would the
real port. With ``loopback=True`` there is no pty: each ``attach()`` hands a driver in this process
one end of a socket pair, whose other end replaces the emulator's (a serial port opened again; the
simulated rig), and the emulator waits for the next one when the driver closes its end.

It echoes every byte, answers on CR with ``\\n\\r<out>\\n\\r=> ``, keeps per-motor state (P,
OT, CT, DP, DS, MCV, MOV, HSG, SG, S), blocks motion commands for as long as the motion takes at
MCV/MOV (divided by ``time_scale``), stops a close at the strain limit when a contact position is
configured, and honours ``<m>T`` typed during a move. Faults can be injected at once
or after a number of commands: link drop, stall, garbage bytes, an ``ERR n`` reply.

Motors start as after power-up: not initialised (moves answer ``ERR 4``) until ``HI`` completes,
unless ``initialized=True``. ``HI`` runs each motor to its open stop. It ignores HSG: manual
section 5.5 lists the movement commands that a strain-gauge reading terminates (M, HOME, IO, IC,
O, C, TO, TC) and HI is not among them; an HI cut short by ``<m>T`` leaves the motor
uninitialised. Whether the real hand echoes bytes typed during a motion at once or only after it
is unconfirmed: ``echo_during_motion`` selects the variant (default: after the motion).
Every command line is kept in ``received`` with the time it was typed, lines typed during a
motion included; ``motions`` records each motion's start, end and positions.
"""

from __future__ import annotations

import logging
import os
import queue
import re
import select
import socket
import threading
import time
import tty
from dataclasses import dataclass, field
from enum import Enum

from hardware.facts import BarrettFacts

log = logging.getLogger(__name__)

_LINE = re.compile(r"^([1-4GS]*)([A-Z?]+)(?:\s+(.*))?$")
_READ_ONLY = {"P", "S", "SG", "BD", "BP"}
_WRITABLE = {"MCV", "MOV", "HSG", "MSG", "OT", "CT", "DP", "DS"}
_FINGER_MOTORS = ("1", "2", "3")
_ERR_NOT_INITIALIZED = 4
_ERR_UNKNOWN_COMMAND = 32
_ERR_UNKNOWN_PROPERTY = 64
_ERR_INVALID_VALUE = 128
_ERR_READ_ONLY = 256
_ERR_TOO_MANY_ARGUMENTS = 1024
_ERR_BAD_PREFIX = 4096
_GARBAGE = b"\x00\xfe#\x13\xff"
_TICK_S = 0.005
_IDLE_WAIT_S = 0.05


def motor_key(prefix: str) -> str:
    """The emulator's key (``motors``) of a driver's motor prefix: the spread answers to ``S`` and ``4``."""
    return "4" if prefix == "S" else prefix


class BarrettFault(Enum):
    DROP = "drop"
    STALL = "stall"
    GARBAGE = "garbage"
    ERROR = "error"


@dataclass
class _Motor:
    counts_max: int
    P: int = 0
    OT: int = 0
    CT: int = 0
    DP: int = 0
    DS: int = 2000
    MCV: int = 100
    MOV: int = 100
    HSG: int = 256
    S: int = 0
    initialized: bool = False

    def __post_init__(self) -> None:
        self.CT = self.counts_max


@dataclass
class _Motion:
    command: str
    start_counts: dict[str, int]
    target_counts: dict[str, int]
    start_s: float
    duration_s: float
    initialize: bool
    deferred_lines: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class MotionRecord:
    """One motion as the emulated hand ran it (``time.monotonic()`` seconds, encoder counts)."""

    command: str
    start_s: float
    end_s: float
    start_counts: dict[str, int]
    end_counts: dict[str, int]
    stopped: bool


class _Reply(Exception):
    """Raised inside a command handler to answer ``ERR code``."""

    def __init__(self, code: int) -> None:
        self.code = code


class BarrettEmulator:
    """Emulated BH8-262 on a pty: ``start()`` returns the slave path to open with pyserial (``""`` with
    ``loopback=True``: ``attach()`` instead). ``time_scale``: motions run this many times faster than
    real time; ``hi_duration_s``: how long HI takes in real time."""

    def __init__(
        self,
        facts: BarrettFacts,
        *,
        time_scale: float = 1.0,
        contact_counts: int | None = None,
        strain_per_count: float = 0.05,
        hi_duration_s: float = 1.0,
        initialized: bool = False,
        echo_during_motion: bool = False,
        loopback: bool = False,
    ) -> None:
        if time_scale <= 0:
            raise ValueError("time_scale must be positive")
        self.facts = facts
        self.time_scale = time_scale
        self.contact_counts = contact_counts
        self.strain_per_count = strain_per_count
        self.hi_duration_s = hi_duration_s
        self.echo_during_motion = echo_during_motion
        self.motors = {m: _Motor(facts.finger_counts_max) for m in _FINGER_MOTORS}
        self.motors["4"] = _Motor(facts.spread_counts_max)
        for motor in self.motors.values():
            motor.initialized = initialized
        self.received: list[tuple[float, str]] = []
        self.motions: list[MotionRecord] = []
        self.hi_count = {key: 0 for key in self.motors}
        self._lock = threading.Lock()
        self._faults: list[tuple[int, BarrettFault, int]] = []
        self._stalled = False
        self._garbage_next = False
        self._error_next: int | None = None
        self._line = bytearray()
        self._motion: _Motion | None = None
        self._master: int | None = None
        self._slave: int | None = None
        self.loopback = loopback
        self._peer: socket.socket | None = None  # loopback: the emulator's end of the attached pair
        self._attaching: queue.Queue[socket.socket] = queue.Queue()
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        self.slave_path = ""

    # --- lifecycle ----------------------------------------------------------------------------
    def start(self) -> str:
        if not self.loopback:
            self._master, self._slave = os.openpty()
            tty.setraw(self._slave)
            self.slave_path = os.ttyname(self._slave)
        self._running.set()
        self._thread = threading.Thread(target=self._serve, name="barrett-emulator", daemon=True)
        self._thread.start()
        log.info("barrett emulator on %s (time scale %g)", self.slave_path or "in-process", self.time_scale)
        return self.slave_path

    def attach(self) -> socket.socket:
        """The driver's end of a fresh in-process link (``loopback=True`` only); it replaces the last one."""
        if not self.loopback:
            raise ValueError("this emulator serves a pty; open its slave_path instead")
        ours, theirs = socket.socketpair()
        self._attaching.put(theirs)
        return ours

    def _take_attachment(self, wait_s: float = 0.0) -> None:
        """On the serving thread: switch to the newest attached link, waiting at most ``wait_s`` for one."""
        try:
            peer = self._attaching.get(timeout=wait_s) if wait_s > 0 else self._attaching.get_nowait()
        except queue.Empty:
            return
        while True:
            self._detach()
            self._peer, self._master = peer, peer.fileno()
            try:
                peer = self._attaching.get_nowait()
            except queue.Empty:
                return

    def _detach(self) -> None:
        """Loopback: drop the current link (its driver closed it, or a new one replaces it)."""
        if self._peer is not None:
            self._peer.close()
        self._peer, self._master = None, None
        self._line.clear()

    def close(self) -> None:
        self._running.clear()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self.loopback:
            self._detach()
            while not self._attaching.empty():
                self._attaching.get_nowait().close()
            return
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None

    def __enter__(self) -> BarrettEmulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def wait(self) -> None:
        """Block until the emulator stops (used by the command line)."""
        if self._thread is not None:
            while self._thread.is_alive():
                self._thread.join(timeout=0.5)

    @property
    def moving(self) -> bool:
        return self._motion is not None

    def received_after(self, t_s: float) -> list[str]:
        """Command lines typed after ``t_s`` (``time.monotonic()``), in order."""
        return [text for at, text in list(self.received) if at > t_s]

    # --- faults -------------------------------------------------------------------------------
    def inject(self, fault: BarrettFault, *, after_commands: int = 0, code: int = 16) -> None:
        """Trigger ``fault`` once ``after_commands`` more command lines have been received."""
        with self._lock:
            self._faults.append((len(self.received) + after_commands, fault, code))

    def _arm_due_faults(self) -> None:
        with self._lock:
            due = [f for f in self._faults if f[0] <= len(self.received)]
            self._faults = [f for f in self._faults if f[0] > len(self.received)]
        for _, fault, code in due:
            log.warning("barrett emulator: fault %s", fault.value)
            if fault is BarrettFault.DROP:
                self._drop()
            elif fault is BarrettFault.STALL:
                self._stalled = True
            elif fault is BarrettFault.GARBAGE:
                self._garbage_next = True
            else:
                self._error_next = code

    def _drop(self) -> None:
        self._running.clear()
        if self.loopback:
            self._detach()
            return
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None

    # --- serving ------------------------------------------------------------------------------
    def _send(self, data: bytes) -> None:
        if self._master is None or self._stalled:
            return
        try:
            os.write(self._master, data)
        except OSError:
            if self.loopback:
                self._detach()  # the driver is gone; the next one attaches afresh
            else:
                self._running.clear()

    def _serve(self) -> None:
        while self._running.is_set():
            if self.loopback:
                self._take_attachment()
            if self._motion is not None and self._motion_elapsed():
                self._finish_motion()
                continue
            master = self._master
            if master is None:
                if not self.loopback:
                    return
                # No driver attached: wait for one, but a motion in progress still ends on time.
                self._take_attachment(_TICK_S if self._motion is not None else _IDLE_WAIT_S)
                continue
            try:
                ready, _, _ = select.select([master], [], [], _TICK_S)
                data = os.read(master, 4096) if ready else b""
            except OSError:
                if not self.loopback:
                    return
                self._detach()
                continue
            if ready and not data and self.loopback:  # the driver closed its end
                self._detach()
                continue
            for byte in data:
                self._on_byte(byte)

    def _on_byte(self, byte: int) -> None:
        if byte == 0x0D:
            line = self._line.decode("latin-1")
            self._line.clear()
            if self._motion is not None:
                self._line_during_motion(line)
            else:
                self._on_line(line)
            return
        self._line.append(byte)
        if (self._motion is None or self.echo_during_motion) and not self._stalled:
            self._send(bytes([byte]))

    def _line_during_motion(self, line: str) -> None:
        motion = self._motion
        assert motion is not None
        self._record(line)
        motion.deferred_lines.append(line)
        match = _LINE.match(line.strip())
        if self.facts.stop_during_move and match and match.group(2) == "T":
            self._finish_motion(stopped=True)

    def _record(self, line: str) -> None:
        if text := line.strip():
            self.received.append((time.monotonic(), text))
            log.info("barrett emulator received %r", text)

    def _on_line(self, line: str, *, recorded: bool = False) -> None:
        if self._stalled:
            return
        text = line.strip()
        if not recorded:
            self._record(line)
        self._arm_due_faults()
        if self._stalled or not self._running.is_set():
            return
        try:
            if self._error_next is not None and text:
                code, self._error_next = self._error_next, None
                raise _Reply(code)
            output = self._execute(text)
        except _Reply as reply:
            output = f"ERR {reply.code}"
        if self._motion is not None:
            return
        self._reply(output)

    def _reply(self, output: str | None) -> None:
        garbage = _GARBAGE if self._garbage_next else b""
        self._garbage_next = False
        body = garbage + (f"\n\r{output}" if output else "").encode("latin-1")
        self._send(body + b"\n\r=> ")

    # --- commands -----------------------------------------------------------------------------
    def _motors_for(self, prefix: str) -> list[str]:
        if not prefix:
            return ["1", "2", "3", "4"]
        chosen: list[str] = []
        for char in prefix:
            names = {"G": list(_FINGER_MOTORS), "S": ["4"], "4": ["4"]}.get(char, [char])
            chosen += [n for n in names if n not in chosen]
        return chosen

    def _execute(self, text: str) -> str | None:
        if not text:
            return None
        match = _LINE.match(text)
        if match is None:
            raise _Reply(_ERR_UNKNOWN_COMMAND)
        prefix, name, args = match.group(1), match.group(2), (match.group(3) or "").split()
        if len(set(prefix)) != len(prefix):
            raise _Reply(_ERR_BAD_PREFIX)
        motors = self._motors_for(prefix)
        if name == "RESET":
            for key, motor in list(self.motors.items()):
                self.motors[key] = _Motor(motor.counts_max)
            return f"{self.facts.reset_banner}\nVersion 4.4.3 (softgrasp emulator)"
        if name in ("VERS", "?"):
            return f"{self.facts.reset_banner}\nVersion 4.4.3 (softgrasp emulator)"
        if name == "FSET":
            return self._fset(motors, args)
        if name == "FGET":
            return self._fget(motors, args)
        if name == "HI":
            for key in motors:
                self.hi_count[key] += 1
            self._start_motion(text, motors, {m: 0 for m in motors}, self.hi_duration_s, initialize=True)
            return None
        if name == "T":
            return None
        if name in ("M", "C", "O", "IC", "IO"):
            return self._move(text, name, motors, args)
        raise _Reply(_ERR_UNKNOWN_COMMAND)

    def _fset(self, motors: list[str], args: list[str]) -> None:
        if len(args) != 2:
            raise _Reply(_ERR_TOO_MANY_ARGUMENTS if len(args) > 2 else _ERR_INVALID_VALUE)
        prop = "HSG" if args[0] == "MSG" else args[0]
        if prop in _READ_ONLY:
            raise _Reply(_ERR_READ_ONLY)
        if prop not in _WRITABLE:
            raise _Reply(_ERR_UNKNOWN_PROPERTY)
        try:
            value = int(args[1])
        except ValueError:
            raise _Reply(_ERR_INVALID_VALUE) from None
        for key in motors:
            motor = self.motors[key]
            valid = {
                "MCV": self.facts.velocity_min <= value <= self.facts.velocity_max,
                "MOV": self.facts.velocity_min <= value <= self.facts.velocity_max,
                "HSG": 0 <= value <= 256,
            }.get(prop, 0 <= value <= motor.counts_max)
            if not valid:
                raise _Reply(_ERR_INVALID_VALUE)
        for key in motors:
            setattr(self.motors[key], prop, value)
        return None

    def _strain(self, motor: _Motor) -> int:
        if self.contact_counts is None or motor.P <= self.contact_counts:
            return 0
        return min(255, round((motor.P - self.contact_counts) * self.strain_per_count))

    def _fget(self, motors: list[str], args: list[str]) -> str:
        if len(args) != 1:
            raise _Reply(_ERR_TOO_MANY_ARGUMENTS if args else _ERR_INVALID_VALUE)
        prop = "HSG" if args[0] == "MSG" else args[0]
        values = []
        for key in motors:
            motor = self.motors[key]
            if prop == "SG":
                values.append(self._strain(motor))
            elif prop in _WRITABLE or prop in ("P", "S"):
                values.append(getattr(motor, prop))
            else:
                raise _Reply(_ERR_UNKNOWN_PROPERTY)
        return " ".join(str(v) for v in values)

    def _move(self, text: str, name: str, motors: list[str], args: list[str]) -> None:
        if len(args) > 1:
            raise _Reply(_ERR_TOO_MANY_ARGUMENTS)
        if not all(self.motors[m].initialized for m in motors):
            raise _Reply(_ERR_NOT_INITIALIZED)
        try:
            value = int(args[0]) if args else None
        except ValueError:
            raise _Reply(_ERR_INVALID_VALUE) from None
        targets: dict[str, int] = {}
        for key in motors:
            motor = self.motors[key]
            low, high = sorted((motor.OT, motor.CT))
            target = {
                "M": motor.DP if value is None else value,
                "C": motor.CT,
                "O": motor.OT,
                "IC": motor.P + (motor.DS if value is None else value),
                "IO": motor.P - (motor.DS if value is None else value),
            }[name]
            if name == "M" and not low <= target <= high:
                raise _Reply(_ERR_INVALID_VALUE)
            targets[key] = min(max(target, low), high)
        durations = []
        for key, target in targets.items():
            motor = self.motors[key]
            velocity = motor.MCV if target >= motor.P else motor.MOV
            counts_per_s = velocity / self.facts.control_period_s
            durations.append(abs(target - motor.P) / counts_per_s)
        self._start_motion(text, motors, targets, max(durations, default=0.0))
        return None

    # --- motion -------------------------------------------------------------------------------
    def _start_motion(
        self,
        command: str,
        motors: list[str],
        targets: dict[str, int],
        duration_s: float,
        initialize: bool = False,
    ) -> None:
        for key in motors:
            motor = self.motors[key]
            motor.S = 0
            strain_stops = not initialize and motor.HSG < self.facts.hsg_disable_min
            if self.contact_counts is not None and strain_stops and targets[key] > motor.P:
                trip = self.contact_counts + int(motor.HSG / self.strain_per_count)
                if trip < targets[key]:
                    full = targets[key] - motor.P
                    targets[key] = max(motor.P, trip)
                    duration_s = duration_s * (targets[key] - motor.P) / full if full else 0.0
        self._motion = _Motion(
            command=command,
            start_counts={k: self.motors[k].P for k in motors},
            target_counts=targets,
            start_s=time.monotonic(),
            duration_s=duration_s / self.time_scale,
            initialize=initialize,
        )

    def _motion_elapsed(self) -> bool:
        motion = self._motion
        return motion is not None and time.monotonic() - motion.start_s >= motion.duration_s

    def _finish_motion(self, stopped: bool = False) -> None:
        motion = self._motion
        assert motion is not None
        fraction = 1.0
        if stopped and motion.duration_s > 0:
            fraction = min(1.0, (time.monotonic() - motion.start_s) / motion.duration_s)
        for key, target in motion.target_counts.items():
            start = motion.start_counts[key]
            self.motors[key].P = round(start + (target - start) * fraction)
            if motion.initialize and not stopped:
                self.motors[key].initialized = True
        self.motions.append(
            MotionRecord(
                motion.command,
                motion.start_s,
                time.monotonic(),
                dict(motion.start_counts),
                {key: self.motors[key].P for key in motion.target_counts},
                stopped,
            )
        )
        self._motion = None
        self._reply(None)
        for index, line in enumerate(motion.deferred_lines):
            if not self.echo_during_motion:
                self._send(line.encode("latin-1"))
            self._on_line(line, recorded=True)
            if self._motion is not None:
                self._motion.deferred_lines.extend(motion.deferred_lines[index + 1 :])
                return
