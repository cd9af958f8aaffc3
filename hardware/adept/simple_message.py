"""ROS-Industrial ``simple_message`` framing plus this project's ``CART_LINE`` vendor message.

A frame is ``int32 LENGTH, int32 MSG_TYPE, int32 COMM_TYPE, int32 REPLY_CODE, body``; LENGTH
counts the header fields after itself and the body. One byte order (``facts.byte_order``) is used
for every field; the V+ program converts to and from it.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

from hardware.errors import ProtocolError
from hardware.facts import AdeptFacts
from hardware.transport import Transport

HEADER_BYTES = 12
MAX_LENGTH = 1024  # the V+ server opens its socket with /BUFFER_SIZE 1024
STOP_TRAJECTORY_SEQ = -4
JOINT_COUNT = 10


class MsgType(IntEnum):
    PING = 1
    JOINT_TRAJ_PT = 11
    STATUS = 13


class CommType(IntEnum):
    TOPIC = 1
    SERVICE_REQUEST = 2
    SERVICE_REPLY = 3


class ReplyCode(IntEnum):
    INVALID = 0
    SUCCESS = 1
    FAILURE = 2


@dataclass(frozen=True)
class Frame:
    msg_type: int
    comm_type: int
    reply_code: int
    body: bytes = b""


@dataclass(frozen=True)
class CobraPose:
    """A flange pose in the Cobra's base frame: millimetres and V+ Euler ZYZ degrees."""

    x_mm: float
    y_mm: float
    z_mm: float
    yaw_deg: float
    pitch_deg: float
    roll_deg: float

    def as_tuple(self) -> tuple[float, float, float, float, float, float]:
        return (self.x_mm, self.y_mm, self.z_mm, self.yaw_deg, self.pitch_deg, self.roll_deg)


@dataclass(frozen=True)
class CartLineRequest:
    """Straight-line move to ``pose`` at ``speed_mm_s`` (V+ ``SPEED s MMPS``, ``ACCEL a``, ``MOVES``)."""

    seq: int
    pose: CobraPose
    speed_mm_s: float
    accel_pct: float
    flags: int = 0


@dataclass(frozen=True)
class CartLineReply:
    """Sent only after the motion ended (V+ ``BREAK``): result code and the pose reached (``HERE``)."""

    seq: int
    result: int
    reached: CobraPose


@dataclass(frozen=True)
class RobotStatus:
    """simple_message STATUS; tristates are 1 (true), 0 (false), -1 (unknown)."""

    drives_powered: int
    e_stopped: int
    error_code: int
    in_error: int
    in_motion: int
    mode: int
    motion_possible: int


class Codec:
    """Packs and parses frames and bodies in one byte order."""

    def __init__(self, byte_order: str, cart_line_msg_type: int, cart_pose_msg_type: int, brake_reset_msg_type: int) -> None:
        if byte_order not in ("little", "big"):
            raise ValueError(f"byte order must be 'little' or 'big', not {byte_order!r}")
        self.prefix = "<" if byte_order == "little" else ">"
        self.cart_line_msg_type = cart_line_msg_type
        self.cart_pose_msg_type = cart_pose_msg_type
        self.brake_reset_msg_type = brake_reset_msg_type

    @classmethod
    def for_facts(cls, facts: AdeptFacts) -> Codec:
        """The codec of the facts file: its byte order and vendor message types."""
        return cls(facts.byte_order, facts.cart_line_msg_type, facts.cart_pose_msg_type, facts.brake_reset_msg_type)

    def _pack(self, fmt: str, *values: float | int) -> bytes:
        return struct.pack(self.prefix + fmt, *values)

    def _unpack(self, fmt: str, data: bytes, what: str) -> tuple:
        size = struct.calcsize(self.prefix + fmt)
        if len(data) != size:
            raise ProtocolError("adept", f"{what} body is {len(data)} bytes, expected {size}")
        return struct.unpack(self.prefix + fmt, data)

    # --- frames -------------------------------------------------------------------------------
    def encode(self, frame: Frame) -> bytes:
        header = self._pack("iiii", HEADER_BYTES + len(frame.body), frame.msg_type, frame.comm_type, frame.reply_code)
        return header + frame.body

    def read_frame(self, transport: Transport, timeout_s: float) -> Frame:
        (length,) = struct.unpack(self.prefix + "i", transport.read(4, timeout_s))
        if not HEADER_BYTES <= length <= MAX_LENGTH:
            raise ProtocolError(transport.device, f"frame LENGTH {length} outside [{HEADER_BYTES}, {MAX_LENGTH}]")
        rest = transport.read(length, timeout_s)
        msg_type, comm_type, reply_code = struct.unpack(self.prefix + "iii", rest[:HEADER_BYTES])
        return Frame(msg_type, comm_type, reply_code, rest[HEADER_BYTES:])

    # --- bodies -------------------------------------------------------------------------------
    def ping_request(self) -> Frame:
        return Frame(MsgType.PING, CommType.SERVICE_REQUEST, ReplyCode.INVALID)

    def status_request(self) -> Frame:
        return Frame(MsgType.STATUS, CommType.SERVICE_REQUEST, ReplyCode.INVALID)

    def joint_traj_pt_body(
        self, seq: int, joints: tuple[float, ...] = (0.0,) * JOINT_COUNT, velocity: float = 0.0, duration_s: float = 0.0
    ) -> bytes:
        return self._pack("i10fff", seq, *joints, velocity, duration_s)

    def stop_request(self) -> Frame:
        return Frame(MsgType.JOINT_TRAJ_PT, CommType.SERVICE_REQUEST, ReplyCode.INVALID, self.joint_traj_pt_body(STOP_TRAJECTORY_SEQ))

    def parse_joint_traj_pt_seq(self, body: bytes) -> int:
        return int(self._unpack("i10fff", body, "JOINT_TRAJ_PT")[0])

    def status_body(self, status: RobotStatus) -> bytes:
        return self._pack(
            "7i",
            status.drives_powered,
            status.e_stopped,
            status.error_code,
            status.in_error,
            status.in_motion,
            status.mode,
            status.motion_possible,
        )

    def parse_status(self, body: bytes) -> RobotStatus:
        return RobotStatus(*self._unpack("7i", body, "STATUS"))

    def cart_line_request(self, request: CartLineRequest) -> Frame:
        body = self._pack("i6fffi", request.seq, *request.pose.as_tuple(), request.speed_mm_s, request.accel_pct, request.flags)
        return Frame(self.cart_line_msg_type, CommType.SERVICE_REQUEST, ReplyCode.INVALID, body)

    def parse_cart_line_request(self, body: bytes) -> CartLineRequest:
        seq, x, y, z, yaw, pitch, roll, speed, accel, flags = self._unpack("i6fffi", body, "CART_LINE request")
        return CartLineRequest(seq, CobraPose(x, y, z, yaw, pitch, roll), speed, accel, flags)

    def cart_line_reply_body(self, reply: CartLineReply) -> bytes:
        return self._pack("ii6f", reply.seq, reply.result, *reply.reached.as_tuple())

    def parse_cart_line_reply(self, body: bytes) -> CartLineReply:
        seq, result, *pose = self._unpack("ii6f", body, "CART_LINE reply")
        return CartLineReply(seq, result, CobraPose(*pose))

    def cart_pose_request(self) -> Frame:
        return Frame(self.cart_pose_msg_type, CommType.SERVICE_REQUEST, ReplyCode.INVALID)

    def brake_reset_request(self) -> Frame:
        """BRAKE_RESET (empty body, on SYSTEM): releases the brake latched by a stop, the watchdog or
        a lost SYSTEM client; the controller answers FAILURE (latch kept) unless motion is possible."""
        return Frame(self.brake_reset_msg_type, CommType.SERVICE_REQUEST, ReplyCode.INVALID)

    def pose_body(self, pose: CobraPose) -> bytes:
        return self._pack("6f", *pose.as_tuple())

    def parse_pose(self, body: bytes) -> CobraPose:
        return CobraPose(*self._unpack("6f", body, "CART_POSE reply"))
