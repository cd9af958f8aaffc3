"""Adept Cobra 600 over TCP: simple_message to the V+ server in ``softgrasp.v2``.

Two connections: MOTION carries ``CART_LINE`` requests, each answered only after the motion
ended; SYSTEM carries the PING heartbeat, STATUS requests and STOP_TRAJECTORY (seq -4). Because a
move blocks MOTION, ``stop()`` goes over SYSTEM and works while a move is in flight; the V+
watchdog task brakes the arm if SYSTEM falls silent for ``watchdog_timeout_s``.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time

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
from hardware.errors import (
    AdeptFailure,
    DeviceError,
    EmergencyStop,
    LinkError,
    LinkTimeout,
    MotionStopped,
    ProtocolError,
)
from hardware.facts import AdeptFacts
from hardware.transport import Transport

log = logging.getLogger(__name__)

DEVICE = "adept"
RESULT_DONE = 0
RESULT_STOPPED = 2
RESULT_ESTOP = 3
_POLL_S = 0.02


class AdeptCobra:
    """Driver for the Cobra's V+ simple_message server.

    ``heartbeat=True`` starts a thread that pings SYSTEM every ``facts.heartbeat_period_s``; a
    failed ping marks the link dead, and a move waiting for its reply then raises ``LinkError``.
    """

    def __init__(self, motion: Transport, system: Transport, facts: AdeptFacts, *, heartbeat: bool = True) -> None:
        self.motion = motion
        self.system = system
        self.facts = facts
        self.codec = Codec(facts.byte_order, facts.cart_line_msg_type, facts.cart_pose_msg_type)
        self._seq = itertools.count()
        self._system_lock = threading.Lock()
        self._motion_lock = threading.Lock()
        self._heartbeat_error: DeviceError | None = None
        self._closing = threading.Event()
        self._heartbeat_thread: threading.Thread | None = None
        if heartbeat:
            self._heartbeat_thread = threading.Thread(target=self._heartbeat, name="adept-heartbeat", daemon=True)
            self._heartbeat_thread.start()

    # --- system connection --------------------------------------------------------------------
    def _system_call(self, frame: Frame, what: str, timeout_s: float | None = None, *, stop: bool = False) -> Frame:
        with self._system_lock:
            self.system.write(self.codec.encode(frame), stop=stop)
            reply = self.codec.read_frame(self.system, timeout_s or self.facts.reply_timeout_s)
        self._check_reply(reply, frame.msg_type, what)
        return reply

    def _check_reply(self, reply: Frame, msg_type: int, what: str) -> None:
        if reply.msg_type != msg_type or reply.comm_type != CommType.SERVICE_REPLY:
            raise ProtocolError(
                DEVICE, f"{what}: reply has msg_type {reply.msg_type}, comm_type {reply.comm_type}; "
                f"expected {msg_type} SERVICE_REPLY"
            )
        if reply.reply_code not in (ReplyCode.SUCCESS, ReplyCode.FAILURE):
            raise ProtocolError(DEVICE, f"{what}: reply code {reply.reply_code} is neither SUCCESS nor FAILURE")

    def ping(self) -> None:
        reply = self._system_call(self.codec.ping_request(), "PING")
        if reply.reply_code != ReplyCode.SUCCESS:
            raise AdeptFailure("PING", -1, "controller refused the ping")

    def status(self) -> RobotStatus:
        reply = self._system_call(self.codec.status_request(), "STATUS")
        return self.codec.parse_status(reply.body)

    def pose(self) -> CobraPose:
        """The flange pose now (V+ ``HERE``), over SYSTEM so it also works during a move."""
        reply = self._system_call(self.codec.cart_pose_request(), "CART_POSE")
        if reply.reply_code != ReplyCode.SUCCESS:
            raise AdeptFailure("CART_POSE", -1, "controller refused the pose query")
        return self.codec.parse_pose(reply.body)

    def stop(self) -> None:
        """STOP_TRAJECTORY (seq -4) over SYSTEM: the V+ watchdog task brakes the arm at once."""
        reply = self._system_call(self.codec.stop_request(), "STOP_TRAJECTORY", stop=True)
        if reply.reply_code != ReplyCode.SUCCESS:
            raise AdeptFailure("STOP_TRAJECTORY", -1, "controller refused the stop")

    def _heartbeat(self) -> None:
        while not self._closing.wait(self.facts.heartbeat_period_s):
            try:
                self.ping()
            except DeviceError as exc:
                if self._closing.is_set():
                    return
                log.error("adept heartbeat failed: %s", exc)
                self._heartbeat_error = exc
                return

    @property
    def heartbeat_error(self) -> DeviceError | None:
        return self._heartbeat_error

    # --- motion connection --------------------------------------------------------------------
    def move_line(self, pose: CobraPose, speed_mm_s: float, accel_pct: float, timeout_s: float) -> CobraPose:
        """Straight-line move of the flange; blocks until the V+ server reports the motion ended.

        ``timeout_s`` bounds the wait for the reply (planned duration plus a margin): a silent
        controller raises ``LinkTimeout``. Returns the pose reached.
        """
        with self._motion_lock:
            request = CartLineRequest(next(self._seq), pose, speed_mm_s, accel_pct)
            self.motion.write(self.codec.encode(self.codec.cart_line_request(request)))
            deadline = time.monotonic() + timeout_s
            while not self.motion.wait_for_data(_POLL_S):
                if self._heartbeat_error is not None:
                    raise LinkError(DEVICE, f"heartbeat lost during move {request.seq}: {self._heartbeat_error}")
                if time.monotonic() > deadline:
                    raise LinkTimeout(DEVICE, f"CART_LINE {request.seq} not answered within {timeout_s:.2f} s")
            frame = self.codec.read_frame(self.motion, self.facts.reply_timeout_s)
        self._check_reply(frame, self.facts.cart_line_msg_type, f"CART_LINE {request.seq}")
        reply = self.codec.parse_cart_line_reply(frame.body)
        if reply.seq != request.seq:
            raise ProtocolError(DEVICE, f"CART_LINE reply for seq {reply.seq}, expected {request.seq}")
        return self._outcome(request, frame.reply_code, reply)

    def _outcome(self, request: CartLineRequest, reply_code: int, reply: CartLineReply) -> CobraPose:
        what = f"CART_LINE {request.seq}"
        if reply_code == ReplyCode.SUCCESS and reply.result == RESULT_DONE:
            return reply.reached
        if reply_code == ReplyCode.SUCCESS:
            raise ProtocolError(DEVICE, f"{what}: SUCCESS with result {reply.result}")
        meaning = self.facts.cart_line_results.get(reply.result, "no meaning on record")
        if reply.result == RESULT_STOPPED:
            raise MotionStopped(DEVICE, f"{what} stopped at {reply.reached}: {meaning}")
        if reply.result == RESULT_ESTOP:
            raise EmergencyStop(DEVICE, f"{what} at {reply.reached}: {meaning}")
        raise AdeptFailure(what, reply.result, meaning)

    # --- lifecycle ----------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the arm (best effort), end the heartbeat, close both connections."""
        self._closing.set()
        try:
            if not self.system.closed:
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
