"""Emulated Cobra 600 V+ server on 127.0.0.1, speaking the protocol of ``softgrasp.v2``.

MOTION and SYSTEM listen on their own ports (0 = any free port) and take one client each, as the
V+ program does (``/CLIENTS 1``). Frames are checked strictly (LENGTH, body size). ``CART_LINE``
is refused with result 1 when any point of the line leaves the workspace of ``unconfirmed.toml``
(the same check as the host's validation), otherwise the flange is interpolated along a
trapezoidal profile (divided by ``time_scale``) and the reply is sent when the motion ends.
STOP_TRAJECTORY brakes a move in flight; so does the watchdog when SYSTEM falls silent. The
brake stays engaged until a new MOTION client connects: a CART_LINE that arrives after a stop
(even one the host wrote just before it, on the other connection) is answered "stopped" and
does not move.
"""

from __future__ import annotations

import logging
import math
import socket
import threading
import time
from dataclasses import dataclass
from enum import Enum

from hardware.adept.kinematics import Elbow, UnreachableError, line_duration_s, line_progress_mm, solve_ik
from hardware.adept.simple_message import (
    HEADER_BYTES,
    MAX_LENGTH,
    STOP_TRAJECTORY_SEQ,
    CartLineReply,
    Codec,
    CobraPose,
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
RESULT_DONE, RESULT_UNREACHABLE, RESULT_STOPPED, RESULT_ESTOP, RESULT_MALFORMED = 0, 1, 2, 3, 4
LOOPBACK = "127.0.0.1"


class AdeptFault(Enum):
    DROP = "drop"
    STALL = "stall"
    GARBAGE = "garbage"
    ERROR = "error"
    ESTOP = "estop"


@dataclass(frozen=True)
class ReceivedFrame:
    time_monotonic_s: float
    connection: str
    frame: Frame


class _Connection:
    def __init__(self, name: str, port: int) -> None:
        self.name = name
        self.listener = socket.create_server((LOOPBACK, port))
        self.listener.settimeout(_TICK_S * 10)
        self.port = self.listener.getsockname()[1]
        self.client: socket.socket | None = None


class AdeptEmulator:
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
    ) -> None:
        if time_scale <= 0:
            raise ValueError("time_scale must be positive")
        self.facts = facts
        self.limits = limits
        self.codec = Codec(facts.byte_order, facts.cart_line_msg_type, facts.cart_pose_msg_type)
        self.time_scale = time_scale
        self.elbow: Elbow = elbow
        self.pose = home or CobraPose(400.0, 0.0, 300.0, 0.0, facts.tool_pitch_deg, 0.0)
        self.received: list[ReceivedFrame] = []
        self.e_stopped = False
        self.in_motion = False
        self.watchdog_brakes = 0
        self._lock = threading.Lock()
        self._brake = threading.Event()
        self._running = threading.Event()
        self._stalled = False
        self._faults: list[tuple[int, AdeptFault, int]] = []
        self._moves_received = 0
        self._last_system_s: float | None = None
        self._motion = _Connection("motion", motion_port)
        self._system = _Connection("system", system_port)
        self._threads: list[threading.Thread] = []

    @property
    def motion_port(self) -> int:
        return self._motion.port

    @property
    def system_port(self) -> int:
        return self._system.port

    # --- lifecycle ----------------------------------------------------------------------------
    def start(self) -> tuple[int, int]:
        self._running.set()
        for target, name in ((self._serve_motion, "motion"), (self._serve_system, "system"), (self._watchdog, "watchdog")):
            thread = threading.Thread(target=target, name=f"adept-emulator-{name}", daemon=True)
            thread.start()
            self._threads.append(thread)
        log.info("adept emulator on %s: motion %d, system %d (time scale %g)", LOOPBACK, self.motion_port, self.system_port, self.time_scale)
        return self.motion_port, self.system_port

    def close(self) -> None:
        self._running.clear()
        self._brake.set()
        for connection in (self._motion, self._system):
            self._drop_client(connection)
            connection.listener.close()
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
    def inject(self, fault: AdeptFault, *, after_moves: int = 0, result: int = RESULT_UNREACHABLE) -> None:
        """Trigger ``fault`` on the CART_LINE request that follows ``after_moves`` more requests.

        DROP and ESTOP strike halfway through that motion; STALL, GARBAGE and ERROR at its reply.
        """
        with self._lock:
            self._faults.append((self._moves_received + after_moves, fault, result))

    def _fault_for_move(self, index: int) -> tuple[AdeptFault, int] | None:
        with self._lock:
            for entry in self._faults:
                if entry[0] == index:
                    self._faults.remove(entry)
                    return entry[1], entry[2]
        return None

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
        try:
            client, _ = connection.listener.accept()
        except (socket.timeout, OSError):
            return None
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client.settimeout(_TICK_S * 10)
        connection.client = client
        log.info("adept emulator: %s client connected", connection.name)
        return client

    def _recv_exact(self, client: socket.socket, size: int) -> bytes | None:
        data = bytearray()
        while len(data) < size:
            if not self._running.is_set():
                return None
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
        head = self._recv_exact(client, 4)
        if head is None:
            return None
        length = int.from_bytes(head, self.facts.byte_order, signed=True)
        if not HEADER_BYTES <= length <= MAX_LENGTH:
            log.error("adept emulator: %s frame LENGTH %d invalid, closing", connection.name, length)
            return None
        rest = self._recv_exact(client, length)
        if rest is None:
            return None
        fields = [int.from_bytes(rest[i : i + 4], self.facts.byte_order, signed=True) for i in (0, 4, 8)]
        frame = Frame(fields[0], fields[1], fields[2], rest[HEADER_BYTES:])
        self.received.append(ReceivedFrame(time.monotonic(), connection.name, frame))
        log.info("adept emulator received on %s: type %d comm %d, %d body bytes", connection.name, frame.msg_type, frame.comm_type, len(frame.body))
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

    def _serve(self, connection: _Connection, handle: object) -> None:
        while self._running.is_set():
            client = self._accept(connection)
            if client is None:
                continue
            if connection is self._motion:
                self._brake.clear()
            while self._running.is_set():
                frame = self._read_frame(connection, client)
                if frame is None:
                    break
                if self._stalled:
                    continue
                handle(client, frame)  # type: ignore[operator]
            self._drop_client(connection)
            if connection is self._system:
                self._brake.set()

    # --- system connection --------------------------------------------------------------------
    def _serve_system(self) -> None:
        self._serve(self._system, self._on_system)

    def status(self) -> RobotStatus:
        return RobotStatus(
            drives_powered=0 if self.e_stopped else 1,
            e_stopped=1 if self.e_stopped else 0,
            error_code=0,
            in_error=1 if self.e_stopped else 0,
            in_motion=1 if self.in_motion else 0,
            mode=2,
            motion_possible=0 if self.e_stopped else 1,
        )

    def _on_system(self, client: socket.socket, frame: Frame) -> None:
        self._last_system_s = time.monotonic()
        if frame.comm_type != CommType.SERVICE_REQUEST:
            return
        if frame.msg_type == MsgType.PING and not frame.body:
            self._reply(client, MsgType.PING, ReplyCode.SUCCESS)
        elif frame.msg_type == MsgType.STATUS and not frame.body:
            self._reply(client, MsgType.STATUS, ReplyCode.SUCCESS, self.codec.status_body(self.status()))
        elif frame.msg_type == self.facts.cart_pose_msg_type and not frame.body:
            self._reply(client, frame.msg_type, ReplyCode.SUCCESS, self.codec.pose_body(self.pose))
        elif frame.msg_type == MsgType.JOINT_TRAJ_PT and len(frame.body) == 52:
            seq = self.codec.parse_joint_traj_pt_seq(frame.body)
            if seq == STOP_TRAJECTORY_SEQ:
                log.info("adept emulator: STOP_TRAJECTORY, braking")
                self._brake.set()
                self._reply(client, MsgType.JOINT_TRAJ_PT, ReplyCode.SUCCESS, frame.body)
            else:
                self._reply(client, MsgType.JOINT_TRAJ_PT, ReplyCode.FAILURE, frame.body)
        else:
            self._reply(client, frame.msg_type, ReplyCode.FAILURE)

    def _watchdog(self) -> None:
        fired = False
        while self._running.is_set():
            time.sleep(_TICK_S * 4)
            last = self._last_system_s
            silent = last is not None and time.monotonic() - last > self.facts.watchdog_timeout_s
            if silent and not fired:
                log.warning("adept emulator: watchdog, no heartbeat for %.2f s, braking", self.facts.watchdog_timeout_s)
                self.watchdog_brakes += 1
                self._brake.set()
            fired = silent

    # --- motion connection --------------------------------------------------------------------
    def _serve_motion(self) -> None:
        self._serve(self._motion, self._on_motion)

    def _check_line(self, start: CobraPose, target: CobraPose) -> str | None:
        distance = math.dist(start.as_tuple()[:3], target.as_tuple()[:3])
        steps = max(1, math.ceil(distance))
        for i in range(steps + 1):
            f = i / steps
            try:
                solve_ik(
                    start.x_mm + (target.x_mm - start.x_mm) * f,
                    start.y_mm + (target.y_mm - start.y_mm) * f,
                    start.z_mm + (target.z_mm - start.z_mm) * f,
                    start.yaw_deg + (target.yaw_deg - start.yaw_deg) * f,
                    self.limits, self.elbow,
                )
            except UnreachableError as exc:
                return str(exc)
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

        def answer(result: int) -> None:
            code = ReplyCode.SUCCESS if result == RESULT_DONE else ReplyCode.FAILURE
            body = self.codec.cart_line_reply_body(CartLineReply(request.seq, result, self.pose))
            if fault is not None and fault[0] is AdeptFault.GARBAGE:
                self._send(client, _GARBAGE)
                return
            self._reply(client, frame.msg_type, code, body)

        if fault is not None and fault[0] is AdeptFault.STALL:
            log.warning("adept emulator: fault stall")
            self._stalled = True
            return
        if fault is not None and fault[0] is AdeptFault.ERROR:
            log.warning("adept emulator: fault error reply %d", fault[1])
            answer(fault[1])
            return
        if self.e_stopped:
            answer(RESULT_ESTOP)
            return
        reason = self._check_line(self.pose, request.pose)
        if reason is not None or request.speed_mm_s <= 0 or not 0 < request.accel_pct <= 100:
            log.warning("adept emulator: refusing CART_LINE %d: %s", request.seq, reason or "bad speed/accel")
            answer(RESULT_UNREACHABLE if reason else RESULT_MALFORMED)
            return
        answer(self._move(request.pose, request.speed_mm_s, request.accel_pct, fault))

    def _move(self, target: CobraPose, speed_mm_s: float, accel_pct: float, fault: tuple[AdeptFault, int] | None) -> int:
        start = self.pose
        distance = math.dist(start.as_tuple()[:3], target.as_tuple()[:3])
        accel = self.facts.accel_100pct_mm_s2 * accel_pct / 100.0
        duration = line_duration_s(distance, speed_mm_s, accel) / self.time_scale
        if self._brake.is_set():
            return RESULT_STOPPED
        self.in_motion = True
        began = time.monotonic()
        try:
            while True:
                elapsed = time.monotonic() - began
                done = elapsed >= duration
                travelled = line_progress_mm(min(elapsed, duration) * self.time_scale, distance, speed_mm_s, accel)
                f = travelled / distance if distance > 0 else 1.0
                self.pose = CobraPose(*(a + (b - a) * f for a, b in zip(start.as_tuple(), target.as_tuple(), strict=True)))
                if fault is not None and elapsed >= duration / 2:
                    if fault[0] is AdeptFault.ESTOP:
                        log.warning("adept emulator: fault e-stop")
                        self.e_stopped = True
                        return RESULT_ESTOP
                    if fault[0] is AdeptFault.DROP:
                        log.warning("adept emulator: fault link drop")
                        self._drop_client(self._system)
                        self._drop_client(self._motion)
                        return RESULT_STOPPED
                if self._brake.is_set() or not self._running.is_set():
                    return RESULT_STOPPED
                if done:
                    return RESULT_DONE
                time.sleep(_TICK_S)
        finally:
            self.in_motion = False
