"""The V+ program ``hardware/adept/softgrasp.v2`` run from its own text (tests/hardware/vplus.py),
checked byte for byte against the agreed protocol. Expected frames are packed here with ``struct``
from the protocol text, not with ``hardware.adept.simple_message``, so that the controller side is
not tested only against the host's codec."""

from __future__ import annotations

import select
import socket
import struct
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.hardware.vplus import Interpreter, SimRobot, VPlusError, load

PROGRAM = Path(__file__).resolve().parents[2] / "hardware" / "adept" / "softgrasp.v2"
MOTION, SYSTEM = 11000, 11001
PING, STOP_MSG, STATUS, CART_LINE, CART_POSE, BRAKE_RESET = 1, 11, 13, 1201, 1202, 1203
REQUEST, REPLY = 2, 3
SUCCESS, FAILURE = 1, 2
START: tuple[float, ...] = (300.0, 0.0, 300.0, 0.0, 180.0, 0.0)


def frame(msg_type: int, comm: int, code: int, body: bytes = b"") -> bytes:
    return struct.pack("<4i", 12 + len(body), msg_type, comm, code) + body


def request(msg_type: int, body: bytes = b"") -> bytes:
    return frame(msg_type, REQUEST, 0, body)


def cart_line(seq: int, pose: tuple[float, ...], speed_mm_s: float, accel_pct: float = 50.0) -> bytes:
    return request(CART_LINE, struct.pack("<i6f2fi", seq, *pose, speed_mm_s, accel_pct, 0))


def cart_line_reply(seq: int, result: int, pose: tuple[float, ...]) -> bytes:
    return frame(CART_LINE, REPLY, SUCCESS if result == 0 else FAILURE, struct.pack("<2i6f", seq, result, *pose))


STOP_BODY = struct.pack("<i10f2f", -4, *([0.0] * 12))


def status_reply(*values: int) -> bytes:
    return frame(STATUS, REPLY, SUCCESS, struct.pack("<7i", *values))


def f32(values: tuple[float, ...]) -> tuple[float, ...]:
    return struct.unpack(f"<{len(values)}f", struct.pack(f"<{len(values)}f", *values))


def connect(port: int) -> socket.socket:
    deadline = time.monotonic() + 2.0
    while True:
        try:
            sock = socket.create_connection(("127.0.0.1", port), timeout=2.0)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            return sock
        except ConnectionRefusedError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.01)


def read_frame(sock: socket.socket, timeout_s: float = 1.0) -> bytes:
    """One whole frame as the controller sent it (LENGTH included)."""
    head = read_exact(sock, 4, timeout_s)
    (length,) = struct.unpack("<i", head)
    return head + read_exact(sock, length, timeout_s)


def read_exact(sock: socket.socket, size: int, timeout_s: float) -> bytes:
    data = b""
    deadline = time.monotonic() + timeout_s
    while len(data) < size:
        left = deadline - time.monotonic()
        if left <= 0 or not select.select([sock], [], [], left)[0]:
            raise TimeoutError(f"{len(data)} of {size} bytes after {timeout_s} s: {data!r}")
        chunk = sock.recv(size - len(data))
        if not chunk:
            raise ConnectionError(f"closed after {data!r}")
        data += chunk
    return data


def silent(sock: socket.socket, seconds: float) -> bool:
    return not select.select([sock], [], [], seconds)[0]


def call(sock: socket.socket, data: bytes) -> bytes:
    sock.sendall(data)
    return read_frame(sock)


def start(text: str, robot: SimRobot) -> Interpreter:
    interp = Interpreter(text, robot)
    interp.start()
    interp.port(MOTION)
    interp.port(SYSTEM)
    return interp


@pytest.fixture
def robot() -> SimRobot:
    return SimRobot(pose=START)


@pytest.fixture
def controller(robot: SimRobot) -> Iterator[Interpreter]:
    interp = start(PROGRAM.read_text(), robot)
    yield interp
    interp.stop()
    assert interp.errors == []


@pytest.fixture
def system(controller: Interpreter) -> Iterator[socket.socket]:
    with connect(controller.port(SYSTEM)) as sock:
        yield sock


@pytest.fixture
def motion(controller: Interpreter) -> Iterator[socket.socket]:
    with connect(controller.port(MOTION)) as sock:
        yield sock


def test_ping_status_and_pose_exact_bytes(system: socket.socket, robot: SimRobot) -> None:
    assert call(system, request(PING)) == frame(PING, REPLY, SUCCESS)
    assert call(system, request(STATUS)) == status_reply(1, 0, 0, 0, 0, 2, 1)
    assert call(system, request(CART_POSE)) == frame(CART_POSE, REPLY, SUCCESS, struct.pack("<6f", *START))


def test_frames_back_to_back_in_one_write_lose_no_byte(system: socket.socket, motion: socket.socket) -> None:
    system.sendall(request(PING) + request(STATUS) + request(CART_POSE) + request(PING))
    replies = [read_frame(system) for _ in range(4)]
    assert replies == [
        frame(PING, REPLY, SUCCESS),
        status_reply(1, 0, 0, 0, 0, 2, 1),
        frame(CART_POSE, REPLY, SUCCESS, struct.pack("<6f", *START)),
        frame(PING, REPLY, SUCCESS),
    ]
    motion.sendall(request(PING) + request(PING))
    assert [read_frame(motion), read_frame(motion)] == [frame(PING, REPLY, SUCCESS)] * 2


@pytest.mark.parametrize(
    ("state", "expected"),
    [
        ({"power": False}, (0, 0, 0, 0, 0, -1, 0)),
        ({"estop": True}, (0, 1, 0, 0, 0, -1, 0)),
        ({"manual": True}, (1, 0, 0, 0, 0, 1, 0)),
        ({"error_code": -1021}, (1, 0, -1021, 1, 0, -1, 0)),
    ],
    ids=["drives-off", "e-stop", "manual", "fatal-error"],
)
def test_status_reports_the_controller_state(system: socket.socket, robot: SimRobot, state: dict, expected: tuple) -> None:
    robot.set(**state)
    assert call(system, request(STATUS)) == status_reply(*expected)


def test_cart_line_answers_after_the_motion_with_the_reached_pose(system: socket.socket, motion: socket.socket, robot: SimRobot) -> None:
    target = (330.0, 0.0, 300.0, 0.0, 180.0, 0.0)
    motion.sendall(cart_line(7, target, 150.0))  # 30 mm: 0.2 s
    assert silent(motion, 0.08)
    assert call(system, request(STATUS)) == status_reply(1, 0, 0, 0, 1, 2, 1)
    assert 300.0 < robot.here()[0] < 330.0
    assert read_frame(motion) == cart_line_reply(7, 0, target)
    assert robot.here() == target
    assert call(system, request(STATUS)) == status_reply(1, 0, 0, 0, 0, 2, 1)


def test_refusals_unreachable_malformed_and_drives_off(motion: socket.socket, robot: SimRobot) -> None:
    assert call(motion, cart_line(1, (700.0, 0.0, 300.0, 0.0, 180.0, 0.0), 100.0)) == cart_line_reply(1, 1, START)
    assert call(motion, cart_line(2, (310.0, 0.0, 300.0, 0.0, 180.0, 0.0), 0.0)) == cart_line_reply(2, 4, START)
    assert call(motion, request(CART_LINE, b"\0" * 8)) == frame(CART_LINE, REPLY, FAILURE)
    robot.set(power=False)
    assert call(motion, cart_line(3, (310.0, 0.0, 300.0, 0.0, 180.0, 0.0), 100.0)) == cart_line_reply(3, 3, START)
    assert robot.moves == []


def test_stop_brakes_mid_move_latches_until_brake_reset(system: socket.socket, motion: socket.socket, robot: SimRobot) -> None:
    target = (360.0, 0.0, 300.0, 0.0, 180.0, 0.0)
    motion.sendall(cart_line(1, target, 200.0))  # 60 mm: 0.3 s
    time.sleep(0.1)
    assert call(system, request(STOP_MSG, STOP_BODY)) == frame(STOP_MSG, REPLY, SUCCESS, STOP_BODY)
    stopped = robot.here()
    assert 300.0 < stopped[0] < 345.0
    assert read_frame(motion) == cart_line_reply(1, 2, f32(stopped))
    time.sleep(0.05)
    assert robot.here() == stopped

    assert call(motion, cart_line(2, target, 200.0)) == cart_line_reply(2, 5, f32(stopped))
    assert robot.moves == [target] and robot.here() == stopped
    assert call(system, request(STATUS)) == status_reply(1, 0, 0, 0, 0, 2, 0)

    assert call(system, request(BRAKE_RESET)) == frame(BRAKE_RESET, REPLY, SUCCESS)
    assert call(system, request(STATUS)) == status_reply(1, 0, 0, 0, 0, 2, 1)
    assert call(motion, cart_line(3, target, 400.0)) == cart_line_reply(3, 0, target)


def test_brake_reset_is_refused_while_motion_is_impossible(system: socket.socket, motion: socket.socket, robot: SimRobot) -> None:
    call(system, request(STOP_MSG, STOP_BODY))
    robot.set(estop=True)
    assert call(system, request(BRAKE_RESET)) == frame(BRAKE_RESET, REPLY, FAILURE)
    robot.set(estop=False, power=True)
    assert call(motion, cart_line(1, (310.0, 0.0, 300.0, 0.0, 180.0, 0.0), 100.0)) == cart_line_reply(1, 5, START)
    assert call(system, request(BRAKE_RESET)) == frame(BRAKE_RESET, REPLY, SUCCESS)


def test_watchdog_latches_and_rearms_with_the_next_message(system: socket.socket, motion: socket.socket, robot: SimRobot) -> None:
    target = (310.0, 0.0, 300.0, 0.0, 180.0, 0.0)
    assert call(system, request(PING)) == frame(PING, REPLY, SUCCESS)
    time.sleep(0.65)
    assert call(motion, cart_line(1, target, 100.0)) == cart_line_reply(1, 5, START)
    assert robot.moves == [] and robot.here() == START
    assert call(system, request(STATUS)) == status_reply(1, 0, 0, 0, 0, 2, 0)
    assert call(system, request(BRAKE_RESET)) == frame(BRAKE_RESET, REPLY, SUCCESS)
    assert call(motion, cart_line(2, target, 200.0)) == cart_line_reply(2, 0, target)
    time.sleep(0.65)  # re-armed by the STATUS and BRAKE_RESET above: trips again
    assert call(system, request(STATUS)) == status_reply(1, 0, 0, 0, 0, 2, 0)


def test_watchdog_brakes_a_move_in_flight(system: socket.socket, motion: socket.socket, robot: SimRobot) -> None:
    target = (600.0, 0.0, 300.0, 0.0, 180.0, 0.0)
    call(system, request(PING))
    motion.sendall(cart_line(1, target, 250.0))  # 300 mm: 1.2 s, braked at about 0.5 s
    reply = read_frame(motion, timeout_s=1.0)
    reached = robot.here()
    assert 350.0 < reached[0] < 500.0
    assert reply == cart_line_reply(1, 2, f32(reached))


def test_motion_client_reconnects_and_is_served(controller: Interpreter, robot: SimRobot) -> None:
    with connect(controller.port(MOTION)) as first:
        assert call(first, cart_line(1, (310.0, 0.0, 300.0, 0.0, 180.0, 0.0), 200.0))[20:24] == struct.pack("<i", 0)
    controller.wait_opened(MOTION, times=2)
    with connect(controller.port(MOTION)) as second:
        target = (320.0, 0.0, 300.0, 0.0, 180.0, 0.0)
        assert call(second, cart_line(2, target, 200.0)) == cart_line_reply(2, 0, target)


def test_losing_the_system_client_latches_and_a_new_one_is_served(controller: Interpreter, motion: socket.socket, robot: SimRobot) -> None:
    with connect(controller.port(SYSTEM)) as first:
        assert call(first, request(PING)) == frame(PING, REPLY, SUCCESS)
    controller.wait_opened(SYSTEM, times=2)
    target = (310.0, 0.0, 300.0, 0.0, 180.0, 0.0)
    assert call(motion, cart_line(1, target, 100.0)) == cart_line_reply(1, 5, START)
    with connect(controller.port(SYSTEM)) as second:
        assert call(second, request(PING)) == frame(PING, REPLY, SUCCESS)
        assert call(second, request(BRAKE_RESET)) == frame(BRAKE_RESET, REPLY, SUCCESS)
        assert call(motion, cart_line(2, target, 200.0)) == cart_line_reply(2, 0, target)


def test_a_bad_length_drops_the_client_and_the_next_is_served(controller: Interpreter) -> None:
    with connect(controller.port(MOTION)) as bad:
        bad.sendall(struct.pack("<i", 8) + b"\0" * 8)
        with pytest.raises(ConnectionError):
            read_frame(bad)
    controller.wait_opened(MOTION, times=2)
    with connect(controller.port(MOTION)) as good:
        assert call(good, request(PING)) == frame(PING, REPLY, SUCCESS)


def test_the_old_system_read_loses_the_first_length_byte(robot: SimRobot) -> None:
    """The read of the previous program (``IF GETC(lun, 1) >= 0`` then a fresh frame read) put
    back: the byte it tested is gone, the frame is misread and PING gets no answer."""
    text = PROGRAM.read_text()
    fixed = "                CALL sg.readframe(lun, c, type, comm, $body, err)\n                IF err < 0 THEN\n                    open = FALSE\n                ELSE\n                    sg.last"
    assert text.count(fixed) == 1
    old = fixed.replace("sg.readframe(lun, c,", "sg.readframe(lun, GETC(lun),")
    interp = start(text.replace(fixed, old), robot)
    try:
        with connect(interp.port(SYSTEM)) as sock:
            sock.sendall(request(PING))
            with pytest.raises((TimeoutError, ConnectionError)):
                read_frame(sock, timeout_s=0.3)
    finally:
        interp.stop()


def test_syntax_outside_the_subset_is_refused() -> None:
    with pytest.raises(VPlusError, match="unknown instruction"):
        load(".PROGRAM a()\n    HALT\n.END\n")
    with pytest.raises(VPlusError, match="unknown function"):
        load(".PROGRAM a()\n    x = sg.rev(1)\n.END\n")


def test_the_host_driver_against_the_interpreted_program(controller: Interpreter, robot: SimRobot) -> None:
    from hardware.adept.driver import AdeptCobra
    from hardware.adept.simple_message import CobraPose
    from hardware.facts import load_facts
    from hardware.transport import TcpTransport

    facts = load_facts().adept
    motion = TcpTransport("127.0.0.1", controller.port(MOTION), connect_timeout_s=2.0)
    system = TcpTransport("127.0.0.1", controller.port(SYSTEM), connect_timeout_s=2.0)
    with AdeptCobra(motion, system, facts) as cobra:
        cobra.ping()
        status = cobra.status()
        assert (status.drives_powered, status.e_stopped, status.mode, status.motion_possible) == (1, 0, 2, 1)
        target = CobraPose(320.0, 10.0, 300.0, 0.0, 180.0, 0.0)
        reached = cobra.move_line(target, 200.0, 50.0, timeout_s=2.0, tolerance_mm=0.5)
    assert reached.as_tuple() == target.as_tuple()
    assert robot.moves == [target.as_tuple()] and robot.here() == target.as_tuple()
