"""A recorded device log as frames: loading, comparing, and replaying it into the emulators.

A log is the ``Recorder``'s JSONL (one ``ExchangeRecord.to_json`` per line). Its ``tx`` and ``rx``
byte records are cut into frames per device: simple_message frames (by LENGTH) on
``adept.motion`` and ``adept.system``, and on ``barrett`` one command line per write and one
reply per prompt (the echo, the answer and ``=> ``). *Command frames* leave out what depends on
timing: PING heartbeats, STATUS reads and CART_POSE polls (their count and their answers depend on
when they were sent). Two runs of the same plan give the same command frames byte for byte.

``replay`` writes a log's command frames into fresh emulators, in recorded order and each after
the previous one's reply (as the drivers do), and compares the emulators' answers with the
recorded ones.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import struct
import threading
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Self

from hardware.adept.emulator import AdeptEmulator
from hardware.adept.simple_message import (
    HEADER_BYTES,
    STOP_TRAJECTORY_SEQ,
    CobraPose,
    Codec,
    CommType,
    MsgType,
    ReplyCode,
)
from hardware.barrett.emulator import BarrettEmulator, motor_key
from hardware.calibration import RigCalibration
from hardware.errors import ConfigurationError, DeviceError
from hardware.facts import DeviceFacts, load_facts
from hardware.recorder import ExchangeRecord, Recorder
from hardware.transport import SerialTransport, TcpTransport, Transport

log = logging.getLogger(__name__)

ADEPT_DEVICES = ("adept.motion", "adept.system")
BARRETT = "barrett"
FRAME_DIRECTIONS = ("tx", "rx")
REPLAY_TIME_SCALE = 200.0
REPLAY_REPLY_TIMEOUT_S = 10.0


@dataclass(frozen=True)
class DeviceFrame:
    """One frame of one device in one direction; ``index`` counts that stream's command frames."""

    device: str
    direction: str
    index: int
    data: bytes
    time_monotonic_s: float


@dataclass(frozen=True)
class FrameDifference:
    """Frame ``index`` of ``device``'s ``direction`` stream differs; ``None`` where one side has no such frame."""

    device: str
    direction: str
    index: int
    expected: bytes | None
    actual: bytes | None

    def describe(self, facts: DeviceFacts | None = None) -> str:
        facts = facts or load_facts()

        def side(data: bytes | None) -> str:
            return "(none)" if data is None else f"{describe_frame(self.device, self.direction, data, facts)} [{data.hex()}]"

        return f"{self.device} {self.direction} frame {self.index}: expected {side(self.expected)}, got {side(self.actual)}"


@dataclass(frozen=True)
class ReplayReport:
    """The emulators' answers (``replayed``) to a log's command frames, compared with the log's.

    ``arm_received`` (connection, frame) and ``finger_received`` (command lines) are what the
    emulators themselves received. ``error`` is set when the replay could not go on (an emulator
    did not answer); the frames after it were not sent."""

    recorded: tuple[ExchangeRecord, ...]
    replayed: tuple[ExchangeRecord, ...]
    differences: tuple[FrameDifference, ...]
    frames_sent: int
    arm_received: tuple[tuple[str, bytes], ...] = ()
    finger_received: tuple[str, ...] = ()
    error: str | None = None

    @property
    def identical(self) -> bool:
        return not self.differences and self.error is None


# --- the log ------------------------------------------------------------------------------------
def load_log(path: Path) -> tuple[ExchangeRecord, ...]:
    """The records of a Recorder JSONL file, in file order; a malformed line raises ``ConfigurationError``."""
    records = []
    for number, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        try:
            entry = json.loads(line)
            records.append(
                ExchangeRecord(
                    float(entry["time_unix_s"]),
                    float(entry["time_monotonic_s"]),
                    str(entry["device"]),
                    entry["direction"],
                    bytes.fromhex(entry["hex"]),
                )
            )
        except (ValueError, KeyError, TypeError) as exc:
            raise ConfigurationError(f"log {path} line {number} is not a device record: {exc}") from exc
    return tuple(records)


# --- frames -------------------------------------------------------------------------------------
def _adept_frames(chunks: Sequence[ExchangeRecord], byte_order: str) -> list[tuple[bytes, float]]:
    """Cut a simple_message byte stream into frames by LENGTH (a frame is timed by the record that
    completes it); a trailing partial frame is kept as is."""
    stream = b"".join(r.data for r in chunks)
    ends = list(itertools.accumulate(len(r.data) for r in chunks))
    cut: list[tuple[bytes, float]] = []
    offset, record = 0, 0
    while offset < len(stream):
        length = int.from_bytes(stream[offset : offset + 4], byte_order, signed=True) if len(stream) - offset >= 4 else 0
        end = min(offset + 4 + length, len(stream)) if length >= HEADER_BYTES else len(stream)
        while ends[record] < end:
            record += 1
        cut.append((stream[offset:end], chunks[record].time_monotonic_s))
        offset = end
    return cut


def _barrett_frames(chunks: Sequence[ExchangeRecord], terminator: bytes) -> list[tuple[bytes, float]]:
    """Cut the hand's byte stream after every ``terminator`` (CR for commands, the prompt for replies)."""
    cut: list[tuple[bytes, float]] = []
    pending, began = b"", 0.0
    for record in chunks:
        if not pending:
            began = record.time_monotonic_s
        pending += record.data
        while (index := pending.find(terminator)) >= 0:
            end = index + len(terminator)
            cut.append((pending[:end], began))
            pending = pending[end:]
    if pending:
        cut.append((pending, began))
    return cut


def frames(records: Sequence[ExchangeRecord], facts: DeviceFacts) -> tuple[DeviceFrame, ...]:
    """Every tx and rx frame of every device, numbered per (device, direction), in time order."""
    found: list[DeviceFrame] = []
    devices = sorted({r.device for r in records if r.direction in FRAME_DIRECTIONS})
    for device in devices:
        for direction in FRAME_DIRECTIONS:
            chunks = [r for r in records if r.device == device and r.direction == direction]
            if device == BARRETT:
                cut = _barrett_frames(chunks, b"\r" if direction == "tx" else facts.barrett.prompt.encode("ascii"))
            else:
                cut = _adept_frames(chunks, facts.adept.byte_order)
            found += [DeviceFrame(device, direction, i, data, t) for i, (data, t) in enumerate(cut)]
    return tuple(sorted(found, key=lambda f: f.time_monotonic_s))


def timing_only(frame: DeviceFrame, facts: DeviceFacts) -> bool:
    """PING, STATUS and CART_POSE exchanges: how many there are, and what they answer, depends on timing."""
    if frame.device not in ADEPT_DEVICES or len(frame.data) < 8:
        return False
    msg_type = int.from_bytes(frame.data[4:8], facts.adept.byte_order, signed=True)
    return msg_type in (MsgType.PING, MsgType.STATUS, facts.adept.cart_pose_msg_type)


def command_frames(records: Sequence[ExchangeRecord], facts: DeviceFacts) -> tuple[DeviceFrame, ...]:
    """The frames that do not depend on timing, renumbered per (device, direction), in time order."""
    counters: dict[tuple[str, str], int] = {}
    kept = []
    for frame in frames(records, facts):
        if timing_only(frame, facts):
            continue
        key = (frame.device, frame.direction)
        index = counters.get(key, 0)
        counters[key] = index + 1
        kept.append(DeviceFrame(frame.device, frame.direction, index, frame.data, frame.time_monotonic_s))
    return tuple(kept)


def compare_command_frames(
    a: Sequence[ExchangeRecord],
    b: Sequence[ExchangeRecord],
    *,
    facts: DeviceFacts | None = None,
    directions: Sequence[str] = FRAME_DIRECTIONS,
) -> list[FrameDifference]:
    """Every difference between the command frames of ``a`` (expected) and ``b``, stream by stream,
    in time order of ``a`` (the first is the first to look at)."""
    facts = facts or load_facts()
    streams: dict[tuple[str, str], tuple[list[DeviceFrame], list[DeviceFrame]]] = {}
    for side, records in enumerate((a, b)):
        for frame in command_frames(records, facts):
            if frame.direction in directions:
                streams.setdefault((frame.device, frame.direction), ([], []))[side].append(frame)
    differences: list[tuple[float, FrameDifference]] = []
    for (device, direction), (expected, actual) in streams.items():
        for index in range(max(len(expected), len(actual))):
            x = expected[index] if index < len(expected) else None
            y = actual[index] if index < len(actual) else None
            if x is None or y is None or x.data != y.data:
                when = x.time_monotonic_s if x is not None else math.inf
                difference = FrameDifference(device, direction, index, None if x is None else x.data, None if y is None else y.data)
                differences.append((when, difference))
    return [d for _, d in sorted(differences, key=lambda pair: (pair[0], pair[1].device, pair[1].index))]


# --- meaning ------------------------------------------------------------------------------------
def _xyz(values: Sequence[float]) -> str:
    return "({:.3f}, {:.3f}, {:.3f}) mm".format(*values[:3])


def _reply_code_name(code: int) -> str:
    try:
        return ReplyCode(code).name
    except ValueError:
        return f"reply code {code}"


def describe_frame(device: str, direction: str, data: bytes, facts: DeviceFacts) -> str:
    """What a frame means, in one line (``CART_LINE seq 3 -> (404.000, 0.000, 200.000) mm at 10.000 mm/s``)."""
    if device == BARRETT:
        return repr(data.decode("latin-1"))
    adept = facts.adept
    codec = Codec.for_facts(adept)
    if len(data) < 4 + HEADER_BYTES:
        return f"partial frame of {len(data)} bytes"
    prefix = "<" if adept.byte_order == "little" else ">"
    _, msg_type, comm_type, reply_code = struct.unpack(prefix + "4i", data[:16])
    body = data[16:]
    reply = comm_type == CommType.SERVICE_REPLY
    code = _reply_code_name(reply_code)
    try:
        if msg_type == adept.cart_line_msg_type and not reply:
            r = codec.parse_cart_line_request(body)
            return (
                f"CART_LINE seq {r.seq} -> {_xyz(r.pose.as_tuple())} at {r.speed_mm_s:.3f} mm/s, "
                f"yaw {r.pose.yaw_deg:.3f} deg, accel {r.accel_pct:.1f} %"
            )
        if msg_type == adept.cart_line_msg_type:
            r2 = codec.parse_cart_line_reply(body)
            meaning = adept.cart_line_results.get(r2.result, "no meaning on record")
            return f"CART_LINE reply seq {r2.seq}: {code}, result {r2.result} ({meaning}), at {_xyz(r2.reached.as_tuple())}"
        if msg_type == MsgType.JOINT_TRAJ_PT:
            seq = codec.parse_joint_traj_pt_seq(body)
            name = "STOP_TRAJECTORY" if seq == STOP_TRAJECTORY_SEQ else f"JOINT_TRAJ_PT seq {seq}"
            return f"{name} reply: {code}" if reply else name
        if msg_type == adept.cart_pose_msg_type:
            return f"CART_POSE reply: {code}, {_xyz(codec.parse_pose(body).as_tuple())}" if reply and body else "CART_POSE"
        if msg_type == MsgType.STATUS:
            return f"STATUS reply: {code}, {codec.parse_status(body)}" if reply and body else "STATUS"
        if msg_type == MsgType.PING:
            return f"PING reply: {code}" if reply else "PING"
        if msg_type == adept.brake_reset_msg_type:
            return f"BRAKE_RESET reply: {code}" if reply else "BRAKE_RESET"
    except DeviceError as exc:
        return f"msg_type {msg_type}, malformed body: {exc}"
    return f"msg_type {msg_type}, comm {comm_type}, reply {reply_code}, {len(body)} body bytes"


def render_frames(chosen: Sequence[DeviceFrame], facts: DeviceFacts) -> list[str]:
    """One line per frame: device, direction, meaning, hex."""
    return [
        f"{f.device:<12} {f.direction} {f.index:>3}  {describe_frame(f.device, f.direction, f.data, facts)}  [{f.data.hex()}]"
        for f in chosen
    ]


# --- emulators ----------------------------------------------------------------------------------
@contextmanager
def fresh_emulators(
    calibration: RigCalibration,
    facts: DeviceFacts,
    *,
    arm_pose: CobraPose,
    finger_counts: int,
    time_scale: float = REPLAY_TIME_SCALE,
) -> Iterator[tuple[AdeptEmulator, BarrettEmulator]]:
    """Both emulators on loopback, the arm at ``arm_pose`` and the finger initialised at ``finger_counts``."""
    with ExitStack() as stack:
        adept = stack.enter_context(
            AdeptEmulator(facts.adept, facts.cobra, time_scale=time_scale, elbow=calibration.cobra.elbow, home=arm_pose)
        )
        barrett = BarrettEmulator(facts.barrett, time_scale=time_scale, initialized=True)
        barrett.motors[motor_key(calibration.barrett.motor)].P = int(finger_counts)
        stack.enter_context(barrett)
        yield adept, barrett


def initial_state(records: Sequence[ExchangeRecord], calibration: RigCalibration, facts: DeviceFacts) -> tuple[CobraPose, int]:
    """Where the log's devices started: the first CART_POSE answer and the first ``FGET P`` answer
    (before any motion); the calibration's home where the log holds none."""
    adept = facts.adept
    codec = Codec.for_facts(adept)
    pose, counts = calibration.home.arm_pose(facts), calibration.home.finger_counts
    all_frames = frames(records, facts)
    for frame in all_frames:
        if (
            frame.device == "adept.system"
            and frame.direction == "rx"
            and len(frame.data) == 16 + 24
            and int.from_bytes(frame.data[4:8], adept.byte_order, signed=True) == adept.cart_pose_msg_type
        ):
            pose = codec.parse_pose(frame.data[16:])
            break
    query = f"{calibration.barrett.motor}FGET P".encode("ascii")
    for frame in all_frames:
        if frame.device != BARRETT or frame.direction != "rx":
            continue
        if frame.data.startswith(query):
            answer = frame.data[len(query) : -len(facts.barrett.prompt)].strip()
            if answer.lstrip(b"-").isdigit():
                counts = int(answer)
            break
        if frame.data.startswith(tuple(f"{calibration.barrett.motor}{c}".encode("ascii") for c in ("M", "HI", "C", "O"))):
            break  # the finger moved before it was read: where it started is unknown
    return pose, counts


# --- replay -------------------------------------------------------------------------------------
class _Replayer:
    """Writes frames to the emulators through transports that record, each waiting for its reply;
    a heartbeat keeps the controller's watchdog quiet, as the driver's does."""

    def __init__(self, transports: dict[str, Transport], facts: DeviceFacts, reply_timeout_s: float) -> None:
        self.transports = transports
        self.facts = facts
        self.reply_timeout_s = reply_timeout_s
        self.codec = Codec.for_facts(facts.adept)
        self._locks = {device: threading.Lock() for device in transports}
        self._closing = threading.Event()
        self._heartbeat = threading.Thread(target=self._ping, name="replay-heartbeat", daemon=True)

    def __enter__(self) -> Self:
        self._heartbeat.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._closing.set()
        self._heartbeat.join(timeout=2.0)

    def _ping(self) -> None:
        ping = self.codec.encode(self.codec.ping_request())
        while not self._closing.wait(self.facts.adept.heartbeat_period_s):
            try:
                self.exchange("adept.system", ping, self.facts.adept.reply_timeout_s)
            except DeviceError as exc:
                log.warning("replay heartbeat failed: %s", exc)
                return

    def exchange(self, device: str, data: bytes, timeout_s: float | None = None) -> None:
        transport = self.transports[device]
        timeout = timeout_s or self.reply_timeout_s
        with self._locks[device]:
            transport.write(data)
            if device == BARRETT:
                transport.read_until(self.facts.barrett.prompt.encode("ascii"), timeout)
            else:
                length = int.from_bytes(transport.read(4, timeout), self.facts.adept.byte_order, signed=True)
                transport.read(length, timeout)


def replay(
    records: Sequence[ExchangeRecord],
    calibration: RigCalibration,
    facts: DeviceFacts,
    *,
    time_scale: float = REPLAY_TIME_SCALE,
    reply_timeout_s: float = REPLAY_REPLY_TIMEOUT_S,
) -> ReplayReport:
    """Feed the log's tx command frames into fresh emulators (started where the log's devices
    were) and compare their answers with the log's rx command frames, byte for byte."""
    pose, counts = initial_state(records, calibration, facts)
    to_send = [f for f in command_frames(records, facts) if f.direction == "tx"]
    recorder = Recorder()
    sent, error = 0, None
    with fresh_emulators(calibration, facts, arm_pose=pose, finger_counts=counts, time_scale=time_scale) as (adept, barrett):
        with ExitStack() as stack:
            connect = facts.adept.connect_timeout_s
            transports: dict[str, Transport] = {
                "adept.motion": stack.enter_context(
                    TcpTransport("127.0.0.1", adept.motion_port, connect_timeout_s=connect, device="adept.motion", recorder=recorder)
                ),
                "adept.system": stack.enter_context(
                    TcpTransport("127.0.0.1", adept.system_port, connect_timeout_s=connect, device="adept.system", recorder=recorder)
                ),
                BARRETT: stack.enter_context(
                    SerialTransport(
                        barrett.slave_path,
                        baud=facts.barrett.baud,
                        bytesize=facts.barrett.bytesize,
                        parity=facts.barrett.parity,
                        stopbits=facts.barrett.stopbits,
                        device=BARRETT,
                        recorder=recorder,
                    )
                ),
            }
            with _Replayer(transports, facts, reply_timeout_s) as replayer:
                for frame in to_send:
                    if frame.device not in transports:
                        continue
                    try:
                        replayer.exchange(frame.device, frame.data)
                    except DeviceError as exc:
                        error = f"{frame.device} tx frame {frame.index} ({describe_frame(frame.device, 'tx', frame.data, facts)}): {exc}"
                        log.error("replay stopped: %s", error)
                        break
                    sent += 1
        codec = Codec.for_facts(facts.adept)
        arm_received = tuple((r.connection, codec.encode(r.frame)) for r in adept.received)
        finger_received = tuple(text for _, text in barrett.received)
    replayed = recorder.records()
    differences = compare_command_frames(records, replayed, facts=facts)
    return ReplayReport(tuple(records), replayed, tuple(differences), sent, arm_received, finger_received, error)
