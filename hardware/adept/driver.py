"""Adept Cobra 600 over TCP: simple_message to the V+ server in ``softgrasp.v2``.

Two connections: MOTION carries ``CART_LINE`` requests, each answered only after the motion
ended; SYSTEM carries the PING heartbeat, STATUS, CART_POSE, STOP_TRAJECTORY (seq -4) and
BRAKE_RESET. Because a move blocks MOTION, ``stop()`` goes over SYSTEM and works while a move is
in flight.

Supervision: the controller brakes and latches its brake when SYSTEM falls silent for
``watchdog_timeout_s``, when the SYSTEM client is lost, and on a stop; only BRAKE_RESET releases
it. The driver mirrors this: any failure on SYSTEM marks the link lost until ``reset_brake()``,
and ``move_line`` writes nothing unless the link is sound and its last SYSTEM reply recent enough
that the controller cannot have braked since.
"""

from __future__ import annotations

import itertools
import logging
import math
import threading
import time
from collections.abc import Callable

from hardware.adept.simple_message import (
    CartLineReply,
    CartLineRequest,
    CobraPose,
    Codec,
    CommType,
    Frame,
    ReplyCode,
    RobotStatus,
)
from hardware.errors import (
    AdeptFailure,
    DeviceError,
    EmergencyStop,
    GoalMissed,
    HeartbeatLost,
    LinkError,
    LinkTimeout,
    MotionStopped,
    NotReady,
    PathDeviation,
    ProtocolError,
)
from hardware.facts import AdeptFacts
from hardware.transport import Transport

log = logging.getLogger(__name__)

DEVICE = "adept"
RESULT_DONE = 0
RESULT_STOPPED = 2
RESULT_ESTOP = 3
MODE_MANUAL, MODE_AUTO = 1, 2
_POLL_S = 0.02


def readiness_problems(status: RobotStatus, *, brake_latched_ok: bool = False) -> list[str]:
    """Each condition of ``status`` that forbids motion, in operator words (empty: ready).

    STATUS has no brake field: ``motion_possible == 0`` with nothing else wrong means the brake is
    latched. Unknown (-1) values count as not ready.
    """
    problems = []
    if status.drives_powered != 1:
        problems.append("drives not powered" if status.drives_powered == 0 else "drive power unknown")
    if status.e_stopped != 0:
        problems.append("e-stop engaged" if status.e_stopped == 1 else "e-stop state unknown")
    if status.mode != MODE_AUTO:
        problems.append({MODE_MANUAL: "mode MANUAL, not AUTO", -1: "mode unknown"}.get(status.mode, f"mode {status.mode}, not AUTO"))
    if status.in_error == 1 or status.error_code not in (0, -1):
        problems.append(f"controller error code {status.error_code}")
    elif status.in_error != 0:
        problems.append("controller error state unknown")
    if status.in_motion != 0:
        problems.append("arm already in motion" if status.in_motion == 1 else "motion state unknown")
    if status.motion_possible == -1:
        problems.append("motion possible unknown")
    elif status.motion_possible == 0 and not problems and not brake_latched_ok:
        problems.append("brake latched (BRAKE_RESET needed)")
    return problems


def distance_to_segment_mm(point: CobraPose, start: CobraPose, end: CobraPose) -> float:
    """Distance in mm from ``point`` to the straight segment [start, end] (positions only)."""
    p, a, b = point.as_tuple()[:3], start.as_tuple()[:3], end.as_tuple()[:3]
    ab = [bi - ai for ai, bi in zip(a, b, strict=True)]
    length2 = sum(c * c for c in ab)
    t = 0.0 if length2 == 0 else max(0.0, min(1.0, sum((pi - ai) * c for pi, ai, c in zip(p, a, ab, strict=True)) / length2))
    return math.dist(p, [ai + t * c for ai, c in zip(a, ab, strict=True)])


def cart_line_outcome(
    request: CartLineRequest,
    reply_code: int,
    reply: CartLineReply,
    facts: AdeptFacts,
    *,
    link_lost: object = None,
) -> CobraPose:
    """The pose a CART_LINE reached, or its typed error (``link_lost``: why SYSTEM was lost, if it was)."""
    what = f"CART_LINE {request.seq}"
    if reply_code == ReplyCode.SUCCESS and reply.result == RESULT_DONE:
        return reply.reached
    if reply_code == ReplyCode.SUCCESS:
        raise ProtocolError(DEVICE, f"{what}: SUCCESS with result {reply.result}")
    meaning = facts.cart_line_results.get(reply.result, "no meaning on record")
    if reply.result == RESULT_STOPPED and link_lost is not None:
        raise HeartbeatLost(DEVICE, f"{what} braked at {reply.reached}: SYSTEM link lost ({link_lost})")
    if reply.result == RESULT_STOPPED:
        raise MotionStopped(DEVICE, f"{what} stopped at {reply.reached}: {meaning}")
    if reply.result == RESULT_ESTOP:
        raise EmergencyStop(DEVICE, f"{what} at {reply.reached}: {meaning}")
    raise AdeptFailure(what, reply.result, meaning)


def check_goal(request: CartLineRequest, reached: CobraPose, tolerance_mm: float | None) -> None:
    """``GoalMissed`` when the reached pose is farther than ``tolerance_mm`` from the request's."""
    if tolerance_mm is None:
        return
    miss = math.dist(reached.as_tuple()[:3], request.pose.as_tuple()[:3])
    if miss > tolerance_mm:
        raise GoalMissed(
            DEVICE, f"CART_LINE {request.seq} reached {reached}, {miss:.2f} mm from its goal (tolerance {tolerance_mm:.2f} mm)"
        )


class AdeptCobra:
    """Driver for the Cobra's V+ simple_message server.

    ``heartbeat=True`` starts a thread that pings SYSTEM every ``facts.heartbeat_period_s``. A
    failed ping (or any failed SYSTEM call) marks the link lost until ``reset_brake()`` and closes
    SYSTEM; the thread then reconnects every ``facts.reconnect_period_s`` through
    ``reconnect_system`` (if given) and resumes pinging. With ``heartbeat=False`` the caller keeps
    SYSTEM alive itself.
    """

    def __init__(
        self,
        motion: Transport,
        system: Transport,
        facts: AdeptFacts,
        *,
        heartbeat: bool = True,
        reconnect_system: Callable[[], Transport] | None = None,
    ) -> None:
        self.motion = motion
        self.system = system
        self.facts = facts
        self.codec = Codec.for_facts(facts)
        self._reconnect_system = reconnect_system
        self._seq = itertools.count()
        self._system_lock = threading.Lock()
        self._motion_lock = threading.Lock()
        self._reconnect_lock = threading.Lock()
        self._link_lost: DeviceError | None = None
        self._last_system_reply_s: float | None = None
        self._abandoned_seq: int | None = None
        self._closing = threading.Event()
        self._heartbeat_thread: threading.Thread | None = None
        if heartbeat:
            self._heartbeat_thread = threading.Thread(target=self._heartbeat, name="adept-heartbeat", daemon=True)
            self._heartbeat_thread.start()

    # --- system connection --------------------------------------------------------------------
    def _system_call(
        self,
        frame: Frame,
        what: str,
        timeout_s: float | None = None,
        *,
        stop: bool = False,
        read_only: bool = False,
    ) -> Frame:
        with self._system_lock:
            if self.system.closed:
                raise LinkError(DEVICE, f"{what}: SYSTEM link is down ({self._link_lost})")
            try:
                self.system.write(self.codec.encode(frame), stop=stop, read_only=read_only)
                reply = self.codec.read_frame(self.system, timeout_s or self.facts.reply_timeout_s)
                self._check_reply(reply, frame.msg_type, what)
            except (LinkError, ProtocolError) as exc:
                # A late reply would be read as the answer to the next request: drop the link.
                self._lose_system(exc)
                raise
            self._last_system_reply_s = time.monotonic()
        return reply

    def _lose_system(self, cause: DeviceError) -> None:
        """Called under the SYSTEM lock: the controller brakes when it loses us, and so do we."""
        if self._link_lost is None:
            log.error("adept: SYSTEM link lost (%s); motion refused until reset_brake()", cause)
            self._link_lost = cause
        self.system.close()

    def _check_reply(self, reply: Frame, msg_type: int, what: str) -> None:
        if reply.msg_type != msg_type or reply.comm_type != CommType.SERVICE_REPLY:
            raise ProtocolError(
                DEVICE, f"{what}: reply has msg_type {reply.msg_type}, comm_type {reply.comm_type}; expected {msg_type} SERVICE_REPLY"
            )
        if reply.reply_code not in (ReplyCode.SUCCESS, ReplyCode.FAILURE):
            raise ProtocolError(DEVICE, f"{what}: reply code {reply.reply_code} is neither SUCCESS nor FAILURE")

    def ping(self) -> None:
        reply = self._system_call(self.codec.ping_request(), "PING", read_only=True)
        if reply.reply_code != ReplyCode.SUCCESS:
            raise AdeptFailure("PING", -1, "controller refused the ping")

    def status(self) -> RobotStatus:
        reply = self._system_call(self.codec.status_request(), "STATUS", read_only=True)
        return self.codec.parse_status(reply.body)

    def require_ready(self, *, brake_latched_ok: bool = False) -> RobotStatus:
        """Read STATUS; ``NotReady`` naming every failed condition unless the arm may move."""
        status = self.status()
        problems = readiness_problems(status, brake_latched_ok=brake_latched_ok)
        if problems:
            raise NotReady(DEVICE, problems)
        return status

    def pose(self) -> CobraPose:
        """The flange pose now (V+ ``HERE``), over SYSTEM so it also works during a move."""
        reply = self._system_call(self.codec.cart_pose_request(), "CART_POSE", read_only=True)
        if reply.reply_code != ReplyCode.SUCCESS:
            raise AdeptFailure("CART_POSE", -1, "controller refused the pose query")
        return self.codec.parse_pose(reply.body)

    def stop(self) -> None:
        """STOP_TRAJECTORY (seq -4) over SYSTEM: the controller brakes at once and latches its brake.

        Over a lost SYSTEM link, or one that fails under it, it tries one immediate reconnect."""
        can_reconnect = self._reconnect_system is not None
        if self.system.closed and can_reconnect:
            can_reconnect = False
            self._reconnect()
        try:
            reply = self._system_call(self.codec.stop_request(), "STOP_TRAJECTORY", stop=True)
        except LinkError:
            if not can_reconnect or not self._reconnect():
                raise
            reply = self._system_call(self.codec.stop_request(), "STOP_TRAJECTORY", stop=True)
        if reply.reply_code != ReplyCode.SUCCESS:
            raise AdeptFailure("STOP_TRAJECTORY", -1, "controller refused the stop")

    def reset_brake(self) -> None:
        """BRAKE_RESET over SYSTEM: release the controller's latched brake and clear the driver's
        lost-link state. The controller refuses (``AdeptFailure``, latch kept) unless drives are
        powered, no e-stop, AUTO and no error."""
        reply = self._system_call(self.codec.brake_reset_request(), "BRAKE_RESET")
        if reply.reply_code != ReplyCode.SUCCESS:
            raise AdeptFailure("BRAKE_RESET", -1, "controller kept the brake latched (drives off, e-stop, MANUAL or an error)")
        if self._link_lost is not None:
            log.info("adept: brake reset; the SYSTEM link loss (%s) is cleared", self._link_lost)
        self._link_lost = None

    def _reconnect(self) -> bool:
        """One attempt to replace a closed SYSTEM transport; True if SYSTEM is open afterwards."""
        assert self._reconnect_system is not None
        with self._reconnect_lock:
            if not self.system.closed:
                return True  # another thread reconnected meanwhile
            try:
                fresh = self._reconnect_system()
            except DeviceError as exc:
                log.warning("adept: SYSTEM reconnect failed: %s", exc)
                return False
            with self._system_lock:
                self.system = fresh
        log.info("adept: SYSTEM reconnected")
        return True

    def _heartbeat(self) -> None:
        while not self._closing.is_set():
            if self.system.closed:
                if self._closing.wait(self.facts.reconnect_period_s):
                    return
                if self._reconnect_system is not None:
                    self._reconnect()
                continue
            try:
                self.ping()
            except DeviceError as exc:
                if self._closing.is_set():
                    return
                log.error("adept heartbeat failed: %s", exc)
                with self._system_lock:
                    self._lose_system(exc)
            self._closing.wait(self.facts.heartbeat_period_s)

    @property
    def heartbeat_error(self) -> DeviceError | None:
        """The SYSTEM failure that made the link lost, until ``reset_brake()``; None when sound."""
        return self._link_lost

    def _require_link(self, what: str) -> None:
        """Refuse (``HeartbeatLost``) unless the controller can still be un-braked."""
        if self._link_lost is not None:
            raise HeartbeatLost(DEVICE, f"{what} refused: SYSTEM link lost ({self._link_lost}); reset_brake() first")
        last = self._last_system_reply_s
        fresh_for_s = self.facts.watchdog_timeout_s - self.facts.heartbeat_period_s
        age = math.inf if last is None else time.monotonic() - last
        if age > fresh_for_s:
            raise HeartbeatLost(
                DEVICE, f"{what} refused: last SYSTEM reply {age:.2f} s ago, the watchdog may have braked (fresh for {fresh_for_s:.2f} s)"
            )

    # --- motion connection --------------------------------------------------------------------
    def move_line(
        self,
        pose: CobraPose,
        speed_mm_s: float,
        accel_pct: float,
        timeout_s: float,
        *,
        tolerance_mm: float | None = None,
    ) -> CobraPose:
        """Straight-line move of the flange; blocks until the V+ server reports the motion ended.

        Nothing is written unless the SYSTEM link is sound (``HeartbeatLost``). ``timeout_s``
        bounds the wait for the reply (planned duration plus a margin): a silent controller
        raises ``LinkTimeout``. With ``tolerance_mm`` the pose is polled while moving: leaving the
        segment [start, pose] by more stops the arm (``PathDeviation``), and a reached pose farther
        from ``pose`` raises ``GoalMissed``. Returns the pose reached.
        """
        with self._motion_lock:
            what = "CART_LINE"
            self._require_link(what)
            self._drain_abandoned()
            start = self.pose() if tolerance_mm is not None else None
            request = CartLineRequest(next(self._seq), pose, speed_mm_s, accel_pct)
            what = f"CART_LINE {request.seq}"
            self._require_link(what)
            self.motion.write(self.codec.encode(self.codec.cart_line_request(request)))
            self._abandoned_seq = request.seq
            self._await_reply(request, timeout_s, start, tolerance_mm)
            frame = self._read_cart_line_reply(request.seq)
        reply = self.codec.parse_cart_line_reply(frame.body)
        reached = cart_line_outcome(request, frame.reply_code, reply, self.facts, link_lost=self._link_lost)
        check_goal(request, reached, tolerance_mm)
        return reached

    def _await_reply(self, request: CartLineRequest, timeout_s: float, start: CobraPose | None, tolerance_mm: float | None) -> None:
        """Return once the reply is readable; watch the heartbeat and, with a tolerance, the path."""
        what = f"CART_LINE {request.seq}"
        deadline = time.monotonic() + timeout_s
        next_poll = time.monotonic() + self.facts.pose_poll_period_s
        while not self.motion.wait_for_data(_POLL_S):
            if self._link_lost is not None:
                raise HeartbeatLost(DEVICE, f"heartbeat lost during {what}: {self._link_lost}; the controller has braked")
            if time.monotonic() > deadline:
                raise LinkTimeout(DEVICE, f"{what} not answered within {timeout_s:.2f} s")
            if start is not None and tolerance_mm is not None and time.monotonic() >= next_poll:
                next_poll += self.facts.pose_poll_period_s
                self._check_path(request, start, tolerance_mm)

    def _check_path(self, request: CartLineRequest, start: CobraPose, tolerance_mm: float) -> None:
        try:
            now = self.pose()
        except LinkError as exc:
            raise HeartbeatLost(DEVICE, f"pose poll during CART_LINE {request.seq} failed: {exc}; the controller has braked") from exc
        deviation = distance_to_segment_mm(now, start, request.pose)
        if deviation <= tolerance_mm:
            return
        log.error("adept: CART_LINE %d left its line by %.2f mm at %s; stopping", request.seq, deviation, now)
        try:
            self.stop()
        except DeviceError as exc:
            log.error("adept: stop after the path deviation of CART_LINE %d failed: %s", request.seq, exc)
        try:
            self.motion.wait_for_data(self.facts.reply_timeout_s)
            self._read_cart_line_reply(request.seq)
        except DeviceError as exc:
            log.warning("adept: no reply to the deviated CART_LINE %d after the stop: %s", request.seq, exc)
        raise PathDeviation(
            DEVICE,
            f"CART_LINE {request.seq} left its line from {start} to {request.pose} by {deviation:.2f} mm "
            f"(tolerance {tolerance_mm:.2f} mm) at {now}; stopped",
        )

    def _read_cart_line_reply(self, seq: int) -> Frame:
        frame = self.codec.read_frame(self.motion, self.facts.reply_timeout_s)
        self._check_reply(frame, self.facts.cart_line_msg_type, f"CART_LINE {seq}")
        self._abandoned_seq = None
        reply_seq = self.codec.parse_cart_line_reply(frame.body).seq
        if reply_seq != seq:
            raise ProtocolError(DEVICE, f"CART_LINE reply for seq {reply_seq}, expected {seq}")
        return frame

    def _drain_abandoned(self) -> None:
        """Read the late reply of a move abandoned on a timeout or heartbeat loss, so the next
        reply read is the next move's; nothing is sent until it came."""
        seq = self._abandoned_seq
        if seq is None:
            return
        log.info("adept: waiting for the reply of abandoned CART_LINE %d", seq)
        self.motion.wait_for_data(self.facts.reply_timeout_s)
        frame = self._read_cart_line_reply(seq)
        log.info("adept: abandoned CART_LINE %d ended with result %d", seq, self.codec.parse_cart_line_reply(frame.body).result)

    # --- lifecycle ----------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the arm (best effort), end the heartbeat, close both connections."""
        self._closing.set()
        try:
            self.stop()
        except DeviceError as exc:
            log.warning("adept: stop on close failed: %s", exc)
        finally:
            if self._heartbeat_thread is not None:
                self._heartbeat_thread.join(timeout=2.0)
            self.motion.close()
            self.system.close()

    def __enter__(self) -> AdeptCobra:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
