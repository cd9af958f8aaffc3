"""Emulated Cobra 600 V+ server on 127.0.0.1, speaking the protocol of ``softgrasp.v2``.

MOTION and SYSTEM listen on their own ports (0 = any free port) and take one client each, as the
V+ program does (``/CLIENTS 1``), and accept the next client after a disconnect. With
``listen=False`` there are no ports: clients come in-process, each ``connect(connection)`` handing
the emulator one end of a socket pair as its next client (the simulated rig). Frames are
checked strictly (LENGTH, body size). ``CART_LINE`` is refused with result 1 when any point of
the line leaves the workspace of ``unconfirmed.toml`` (the same check as the host's
validation), otherwise the flange is interpolated along a trapezoidal profile (divided by
``time_scale``) and the reply is sent when the motion ends.

The brake latch follows the agreed protocol: STOP_TRAJECTORY, the watchdog (no SYSTEM message
for ``watchdog_timeout_s`` once one has come) and the loss of the SYSTEM client each brake a
move in flight (result 2) and latch the brake. While it is latched every CART_LINE is answered
result 5 and nothing moves, whatever reconnects; only BRAKE_RESET clears it, and only when
motion is possible (drives powered, no e-stop, AUTO, no error). A tripped watchdog re-arms with
the next SYSTEM message.

Everything received is kept in ``received`` (time, connection, client number, frame).
"""

from __future__ import annotations

import logging
import math
import queue
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

from hardware.adept.kinematics import (
    Elbow,
    UnreachableError,
    line_duration_s,
    line_progress_mm,
    solve_ik,
)
from hardware.adept.simple_message import (
    HEADER_BYTES,
    MAX_LENGTH,
    STOP_TRAJECTORY_SEQ,
    CartLineReply,
    CartLineRequest,
    CobraPose,
    Codec,
    CommType,
    Frame,
    MsgType,
    ReplyCode,
    RobotStatus,
)
from hardware.facts import AdeptFacts, CobraLimits

log = logging.getLogger(__name__)

_TICK_S = 0.005
_GARBAGE = b"\xde\xad\xbe\xef" * 4
RESULT_DONE, RESULT_UNREACHABLE, RESULT_STOPPED, RESULT_ESTOP, RESULT_MALFORMED, RESULT_LATCHED = 0, 1, 2, 3, 4, 5
MODE_MANUAL, MODE_AUTO = 1, 2
LOOPBACK = "127.0.0.1"


class AdeptFault(Enum):
    """Faults ``AdeptEmulator.inject`` can trigger; see ``inject`` for when each strikes."""

    DROP = "drop"
    STALL = "stall"
    GARBAGE = "garbage"
    ERROR = "error"
    ESTOP = "estop"
    SYSTEM_STALL = "system_stall"
    SYSTEM_DROP = "system_drop"
    DEVIATE = "deviate"
    SHORT = "short"


_AT_ONCE = (AdeptFault.SYSTEM_STALL, AdeptFault.SYSTEM_DROP)


@dataclass(frozen=True)
class ReceivedFrame:
    time_monotonic_s: float
    connection: str
    frame: Frame
    client: int = 0  # 1 for the connection's first client, 2 after one reconnect, ...


@dataclass(frozen=True)
class _Fault:
    move_index: int
    fault: AdeptFault
    result: int
    mm: float
    duration_s: float


class _Connection:
    """One of the server's two connections: a TCP listener on ``port``, or (``port`` None) a queue of
    in-process clients."""

    def __init__(self, name: str, port: int | None) -> None:
        self.name = name
        self.listener: socket.socket | None = None
        self.port: int | None = None
        if port is not None:
            self.listener = socket.create_server((LOOPBACK, port))
            self.listener.settimeout(_TICK_S * 10)
            self.port = self.listener.getsockname()[1]
        self.waiting: queue.Queue[socket.socket] = queue.Queue()
        self.client: socket.socket | None = None
        self.clients_accepted = 0

    def next_client(self) -> socket.socket | None:
        """The next client, or None if none came within a few ticks."""
        if self.listener is None:
            try:
                return self.waiting.get(timeout=_TICK_S * 10)
            except queue.Empty:
                return None
        try:
            client, _ = self.listener.accept()
        except (socket.timeout, OSError):
            return None
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return client

    def close(self) -> None:
        if self.listener is not None:
            self.listener.close()
        while not self.waiting.empty():
            self.waiting.get_nowait().close()


def _lerp(start: CobraPose, end: CobraPose, f: float) -> CobraPose:
    return CobraPose(*(a + (b - a) * f for a, b in zip(start.as_tuple(), end.as_tuple(), strict=True)))


def _side_of(start: CobraPose, target: CobraPose) -> tuple[float, float]:
    """Unit horizontal direction perpendicular to the line (x if the line is vertical)."""
    dx, dy = target.x_mm - start.x_mm, target.y_mm - start.y_mm
    norm = math.hypot(dx, dy)
    return (1.0, 0.0) if norm == 0 else (-dy / norm, dx / norm)


class AdeptEmulator:
    """The V+ server of ``softgrasp.v2``. ``mode`` (1 MANUAL, 2 AUTO), ``drives_powered``,
    ``e_stopped`` and ``error_code`` may be set by tests; STATUS reports them. ``time_scale``: motions
    run this many times faster than real time. ``listen=False``: no ports, clients by ``connect``."""

    def __init__(
        self,
        facts: AdeptFacts,
        limits: CobraLimits,
        *,
        motion_port: int = 0,
        system_port: int = 0,
        time_scale: float = 1.0,
        elbow: Elbow = "righty",
        home: CobraPose | None = None,
        listen: bool = True,
    ) -> None:
        if time_scale <= 0:
            raise ValueError("time_scale must be positive")
        self.facts = facts
        self.limits = limits
        self.codec = Codec.for_facts(facts)
        self.time_scale = time_scale
        self.elbow: Elbow = elbow
        self.pose = home or CobraPose(400.0, 0.0, 300.0, 0.0, facts.tool_pitch_deg, 0.0)
        self.received: list[ReceivedFrame] = []
        self.drives_powered = True
        self.e_stopped = False
        self.error_code = 0
        self.mode = MODE_AUTO
        self.in_motion = False
        self.watchdog_brakes = 0
        self.brake_latches: list[tuple[float, str]] = []  # (monotonic time, cause) of each latching
        self._lock = threading.Lock()
        self._brake = threading.Event()
        self._running = threading.Event()
        self._stalled = False
        self._system_stall_until = 0.0
        self._faults: list[_Fault] = []
        self._moves_received = 0
        self._last_system_s: float | None = None
        self._motion = _Connection("motion", motion_port if listen else None)
        self._system = _Connection("system", system_port if listen else None)
        self._threads: list[threading.Thread] = []

    @property
    def motion_port(self) -> int | None:
        """The MOTION port (None with ``listen=False``)."""
        return self._motion.port

    @property
    def system_port(self) -> int | None:
        """The SYSTEM port (None with ``listen=False``)."""
        return self._system.port

    def connect(self, connection: str) -> socket.socket:
        """A client of ``connection`` ("motion" or "system") in this process: the caller's end of a
        socket pair whose other end the emulator takes as that connection's next client."""
        target = {"motion": self._motion, "system": self._system}[connection]
        if target.listener is not None:
            raise ValueError("this emulator listens on TCP ports; connect to them instead")
        ours, theirs = socket.socketpair()
        target.waiting.put(theirs)
        return ours

    # --- what the emulator received and did ---------------------------------------------------
    @property
    def brake_latched(self) -> bool:
        return self._brake.is_set()

    @property
    def system_stalled(self) -> bool:
        """True while a SYSTEM_STALL is in force."""
        return self._system_stalled()

    @property
    def system_clients_accepted(self) -> int:
        return self._system.clients_accepted

    @property
    def motion_clients_accepted(self) -> int:
        return self._motion.clients_accepted

    def frames_received(self, connection: str, msg_type: int | None = None, *, after_s: float = 0.0) -> list[ReceivedFrame]:
        """Frames received on ``connection`` ("motion" or "system"), optionally of one type, since ``after_s``."""
        return [
            r
            for r in list(self.received)
            if r.connection == connection and r.time_monotonic_s >= after_s and (msg_type is None or r.frame.msg_type == msg_type)
        ]

    def moves_received(self, *, after_s: float = 0.0) -> list[CartLineRequest]:
        """Every well-formed CART_LINE request received on MOTION, in order."""
        return [
            self.codec.parse_cart_line_request(r.frame.body)
            for r in self.frames_received("motion", self.facts.cart_line_msg_type, after_s=after_s)
            if len(r.frame.body) == 40
        ]

    def stops_received(self, *, after_s: float = 0.0) -> list[ReceivedFrame]:
        return [
            r
            for r in self.frames_received("system", MsgType.JOINT_TRAJ_PT, after_s=after_s)
            if len(r.frame.body) == 52 and self.codec.parse_joint_traj_pt_seq(r.frame.body) == STOP_TRAJECTORY_SEQ
        ]

    # --- lifecycle ----------------------------------------------------------------------------
    def start(self) -> tuple[int | None, int | None]:
        self._running.set()
        for target, name in ((self._serve_motion, "motion"), (self._serve_system, "system"), (self._watchdog, "watchdog")):
            thread = threading.Thread(target=target, name=f"adept-emulator-{name}", daemon=True)
            thread.start()
            self._threads.append(thread)
        where = f"on {LOOPBACK}: motion {self.motion_port}, system {self.system_port}" if self._motion.listener else "in-process"
        log.info("adept emulator %s (time scale %g)", where, self.time_scale)
        return self.motion_port, self.system_port

    def close(self) -> None:
        self._running.clear()
        self._brake.set()
        for connection in (self._motion, self._system):
            self._drop_client(connection)
            connection.close()
        for thread in self._threads:
            thread.join(timeout=2.0)

    def __enter__(self) -> AdeptEmulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def wait(self) -> None:
        while any(t.is_alive() for t in self._threads):
            time.sleep(0.5)

    # --- faults -------------------------------------------------------------------------------
    def inject(
        self,
        fault: AdeptFault,
        *,
        after_moves: int = 0,
        result: int = RESULT_UNREACHABLE,
        mm: float = 0.0,
        duration_s: float = 0.0,
        at_once: bool = False,
    ) -> None:
        """Trigger ``fault`` on the CART_LINE request that follows ``after_moves`` more requests.

        DROP (both clients) and ESTOP strike halfway through that motion; STALL (everything,
        for good), GARBAGE and ERROR (reply with ``result``) at its reply. SYSTEM_STALL (SYSTEM
        neither reads nor answers for ``duration_s`` real seconds, then recovers) strikes when the
        request arrives; SYSTEM_DROP (only the SYSTEM client is dropped) halfway through the
        motion; with ``at_once=True`` either strikes now instead. DEVIATE: from halfway on the arm
        drifts sideways off the line, reaching ``mm`` at the end of the motion. SHORT: the motion
        ends ``mm`` short of its target along the line and is answered SUCCESS.
        """
        if at_once:
            if fault not in _AT_ONCE:
                raise ValueError(f"{fault.name} strikes during a move; only {[f.name for f in _AT_ONCE]} can strike at once")
            self._strike_system(fault, duration_s)
            return
        with self._lock:
            self._faults.append(_Fault(self._moves_received + after_moves, fault, result, mm, duration_s))

    def _fault_for_move(self, index: int) -> _Fault | None:
        with self._lock:
            for entry in self._faults:
                if entry.move_index == index:
                    self._faults.remove(entry)
                    return entry
        return None

    def _strike_system(self, fault: AdeptFault, duration_s: float) -> None:
        if fault is AdeptFault.SYSTEM_STALL:
            log.warning("adept emulator: fault SYSTEM stall for %.2f s", duration_s)
            self._system_stall_until = time.monotonic() + duration_s
        else:
            log.warning("adept emulator: fault SYSTEM client drop")
            self._drop_client(self._system)

    def _system_stalled(self) -> bool:
        return time.monotonic() < self._system_stall_until

    def _drop_client(self, connection: _Connection) -> None:
        client, connection.client = connection.client, None
        if client is not None:
            try:
                client.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            client.close()

    # --- socket plumbing ----------------------------------------------------------------------
    def _accept(self, connection: _Connection) -> socket.socket | None:
        client = connection.next_client()
        if client is None:
            return None
        client.settimeout(_TICK_S * 10)
        connection.client = client
        connection.clients_accepted += 1
        log.info("adept emulator: %s client %d connected", connection.name, connection.clients_accepted)
        return client

    def _recv_exact(self, connection: _Connection, client: socket.socket, size: int) -> bytes | None:
        data = bytearray()
        while len(data) < size:
            if not self._running.is_set():
                return None
            if connection is self._system and self._system_stalled():
                time.sleep(_TICK_S)
                continue
            try:
                chunk = client.recv(size - len(data))
            except socket.timeout:
                continue
            except OSError:
                return None
            if not chunk:
                return None
            data += chunk
        return bytes(data)

    def _read_frame(self, connection: _Connection, client: socket.socket) -> Frame | None:
        head = self._recv_exact(connection, client, 4)
        if head is None:
            return None
        length = int.from_bytes(head, self.facts.byte_order, signed=True)
        if not HEADER_BYTES <= length <= MAX_LENGTH:
            log.error("adept emulator: %s frame LENGTH %d invalid, closing", connection.name, length)
            return None
        rest = self._recv_exact(connection, client, length)
        if rest is None:
            return None
        fields = [int.from_bytes(rest[i : i + 4], self.facts.byte_order, signed=True) for i in (0, 4, 8)]
        frame = Frame(fields[0], fields[1], fields[2], rest[HEADER_BYTES:])
        self.received.append(ReceivedFrame(time.monotonic(), connection.name, frame, connection.clients_accepted))
        log.info(
            "adept emulator received on %s: type %d comm %d, %d body bytes",
            connection.name,
            frame.msg_type,
            frame.comm_type,
            len(frame.body),
        )
        return frame

    def _send(self, client: socket.socket, data: bytes) -> None:
        if self._stalled:
            return
        try:
            client.sendall(data)
        except OSError:
            pass

    def _reply(self, client: socket.socket, msg_type: int, code: ReplyCode, body: bytes = b"") -> None:
        self._send(client, self.codec.encode(Frame(msg_type, CommType.SERVICE_REPLY, code, body)))

    def _serve(self, connection: _Connection, handle: Callable[[socket.socket, Frame], None]) -> None:
        while self._running.is_set():
            client = self._accept(connection)
            if client is None:
                continue
            while self._running.is_set():
                frame = self._read_frame(connection, client)
                if frame is None:
                    break
                if self._stalled:
                    continue
                handle(client, frame)
            self._drop_client(connection)
            if connection is self._system and self._running.is_set():
                self._disarm_watchdog()
                self._latch("SYSTEM client lost")

    # --- brake latch --------------------------------------------------------------------------
    def _latch(self, cause: str) -> None:
        log.info("adept emulator: brake latched: %s", cause)
        with self._lock:
            self.brake_latches.append((time.monotonic(), cause))
        self._brake.set()

    def _motion_blockers(self) -> list[str]:
        """Why motion is impossible apart from the brake latch (empty: it is possible)."""
        blockers = []
        if not self.drives_powered:
            blockers.append("drives off")
        if self.e_stopped:
            blockers.append("e-stop")
        if self.mode != MODE_AUTO:
            blockers.append(f"mode {self.mode}")
        if self.error_code != 0:
            blockers.append(f"error {self.error_code}")
        return blockers

    def _brake_reset(self) -> bool:
        blockers = self._motion_blockers()
        if blockers:
            log.warning("adept emulator: BRAKE_RESET refused (%s); latch kept", ", ".join(blockers))
            return False
        log.info("adept emulator: BRAKE_RESET, brake released")
        self._brake.clear()
        return True

    # --- system connection --------------------------------------------------------------------
    def _serve_system(self) -> None:
        self._serve(self._system, self._on_system)

    def status(self) -> RobotStatus:
        possible = not self._motion_blockers() and not self.brake_latched
        return RobotStatus(
            drives_powered=int(self.drives_powered),
            e_stopped=int(self.e_stopped),
            error_code=self.error_code,
            in_error=int(self.error_code != 0),
            in_motion=int(self.in_motion),
            mode=self.mode,
            motion_possible=int(possible),
        )

    def _on_system(self, client: socket.socket, frame: Frame) -> None:
        with self._lock:
            self._last_system_s = time.monotonic()
        if frame.comm_type != CommType.SERVICE_REQUEST:
            return
        if frame.msg_type == MsgType.PING and not frame.body:
            self._reply(client, MsgType.PING, ReplyCode.SUCCESS)
        elif frame.msg_type == MsgType.STATUS and not frame.body:
            self._reply(client, MsgType.STATUS, ReplyCode.SUCCESS, self.codec.status_body(self.status()))
        elif frame.msg_type == self.facts.cart_pose_msg_type and not frame.body:
            self._reply(client, frame.msg_type, ReplyCode.SUCCESS, self.codec.pose_body(self.pose))
        elif frame.msg_type == self.facts.brake_reset_msg_type and not frame.body:
            self._reply(client, frame.msg_type, ReplyCode.SUCCESS if self._brake_reset() else ReplyCode.FAILURE)
        elif frame.msg_type == MsgType.JOINT_TRAJ_PT and len(frame.body) == 52:
            seq = self.codec.parse_joint_traj_pt_seq(frame.body)
            if seq == STOP_TRAJECTORY_SEQ:
                self._latch("STOP_TRAJECTORY")
                self._reply(client, MsgType.JOINT_TRAJ_PT, ReplyCode.SUCCESS, frame.body)
            else:
                self._reply(client, MsgType.JOINT_TRAJ_PT, ReplyCode.FAILURE, frame.body)
        else:
            self._reply(client, frame.msg_type, ReplyCode.FAILURE)

    def _disarm_watchdog(self) -> None:
        with self._lock:
            self._last_system_s = None

    def _watchdog(self) -> None:
        """Armed by any SYSTEM message; trips once per silence, and the next message re-arms it."""
        while self._running.is_set():
            time.sleep(_TICK_S * 4)
            with self._lock:
                last = self._last_system_s
                tripped = last is not None and time.monotonic() - last > self.facts.watchdog_timeout_s
                if tripped:
                    self._last_system_s = None
                    self.watchdog_brakes += 1
            if tripped:
                self._latch(f"watchdog: no SYSTEM message for {self.facts.watchdog_timeout_s:.2f} s")

    # --- motion connection --------------------------------------------------------------------
    def _serve_motion(self) -> None:
        self._serve(self._motion, self._on_motion)

    def _check_line(self, start: CobraPose, target: CobraPose) -> str | None:
        distance = math.dist(start.as_tuple()[:3], target.as_tuple()[:3])
        steps = max(1, math.ceil(distance))
        for i in range(steps + 1):
            point = _lerp(start, target, i / steps)
            try:
                solve_ik(point.x_mm, point.y_mm, point.z_mm, point.yaw_deg, self.limits, self.elbow)
            except UnreachableError as exc:
                return str(exc)
        return None

    def _refusal(self, request: CartLineRequest) -> int | None:
        """The result of a CART_LINE refused before it moves, or None when it may move."""
        if self.brake_latched:
            log.warning("adept emulator: CART_LINE %d refused: brake latched", request.seq)
            return RESULT_LATCHED
        blockers = self._motion_blockers()
        if blockers:
            # The agreed protocol has no result for MANUAL or a controller error: 3 is the nearest.
            log.warning("adept emulator: CART_LINE %d refused: %s", request.seq, ", ".join(blockers))
            return RESULT_ESTOP
        reason = self._check_line(self.pose, request.pose)
        if reason is not None or request.speed_mm_s <= 0 or not 0 < request.accel_pct <= 100:
            log.warning("adept emulator: refusing CART_LINE %d: %s", request.seq, reason or "bad speed/accel")
            return RESULT_UNREACHABLE if reason else RESULT_MALFORMED
        return None

    def _on_motion(self, client: socket.socket, frame: Frame) -> None:
        if frame.msg_type == MsgType.PING and frame.comm_type == CommType.SERVICE_REQUEST:
            self._reply(client, MsgType.PING, ReplyCode.SUCCESS)
            return
        if frame.msg_type != self.facts.cart_line_msg_type or len(frame.body) != 40:
            self._reply(client, frame.msg_type, ReplyCode.FAILURE)
            return
        request = self.codec.parse_cart_line_request(frame.body)
        index = self._moves_received
        self._moves_received += 1
        fault = self._fault_for_move(index)
        kind = fault.fault if fault is not None else None

        def answer(result: int) -> None:
            if kind is AdeptFault.GARBAGE:
                self._send(client, _GARBAGE)
                return
            code = ReplyCode.SUCCESS if result == RESULT_DONE else ReplyCode.FAILURE
            body = self.codec.cart_line_reply_body(CartLineReply(request.seq, result, self.pose))
            self._reply(client, frame.msg_type, code, body)

        if kind is AdeptFault.SYSTEM_STALL:
            assert fault is not None
            self._strike_system(kind, fault.duration_s)
        if kind is AdeptFault.STALL:
            log.warning("adept emulator: fault stall")
            self._stalled = True
            return
        if kind is AdeptFault.ERROR:
            assert fault is not None
            log.warning("adept emulator: fault error reply %d", fault.result)
            answer(fault.result)
            return
        refused = self._refusal(request)
        answer(refused if refused is not None else self._move(request, fault))

    def _move(self, request: CartLineRequest, fault: _Fault | None) -> int:
        start, target = self.pose, request.pose
        kind = fault.fault if fault is not None else None
        mm = fault.mm if fault is not None else 0.0
        distance = math.dist(start.as_tuple()[:3], target.as_tuple()[:3])
        if kind is AdeptFault.SHORT and distance > 0:
            log.warning("adept emulator: fault short, stopping %.2f mm before the target", mm)
            target = _lerp(start, target, max(0.0, 1.0 - mm / distance))
            distance = math.dist(start.as_tuple()[:3], target.as_tuple()[:3])
        side = _side_of(start, target)
        accel = self.facts.accel_100pct_mm_s2 * request.accel_pct / 100.0
        duration = line_duration_s(distance, request.speed_mm_s, accel) / self.time_scale
        struck = False
        self.in_motion = True
        began = time.monotonic()
        try:
            while True:
                elapsed = time.monotonic() - began
                done = elapsed >= duration
                travelled = line_progress_mm(min(elapsed, duration) * self.time_scale, distance, request.speed_mm_s, accel)
                on_line = _lerp(start, target, travelled / distance if distance > 0 else 1.0)
                drift = mm * max(0.0, min(1.0, 2.0 * elapsed / duration - 1.0)) if kind is AdeptFault.DEVIATE and duration > 0 else 0.0
                self.pose = CobraPose(on_line.x_mm + side[0] * drift, on_line.y_mm + side[1] * drift, *on_line.as_tuple()[2:])
                if not struck and kind is not None and elapsed >= duration / 2:
                    struck = True
                    outcome = self._strike_mid_move(kind)
                    if outcome is not None:
                        return outcome
                if self._brake.is_set() or not self._running.is_set():
                    return RESULT_STOPPED
                if done:
                    return RESULT_DONE
                time.sleep(_TICK_S)
        finally:
            self.in_motion = False

    def _strike_mid_move(self, kind: AdeptFault) -> int | None:
        """A fault that strikes halfway through a move; returns the move's result if it ends it."""
        if kind is AdeptFault.ESTOP:
            log.warning("adept emulator: fault e-stop")
            self.e_stopped = True
            self.drives_powered = False
            return RESULT_ESTOP
        if kind is AdeptFault.DROP:
            log.warning("adept emulator: fault link drop")
            self._drop_client(self._system)
            self._drop_client(self._motion)
            return RESULT_STOPPED
        if kind is AdeptFault.SYSTEM_DROP:
            self._strike_system(kind, 0.0)
        return None
