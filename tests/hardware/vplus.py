"""A small interpreter for the V+ subset that ``hardware/adept/softgrasp.v2`` uses, with a simulated arm.

It exists so the controller program is tested from its own text, byte for byte, and not only
through the host's codec. Semantics follow the V+ manuals as far as the program depends on them:
variables are global unless declared AUTO (parameters are references when the argument is a
variable), TRUE is -1, ``GETC`` consumes the byte it returns and in no-wait mode (mode bit 1)
answers -526 when no byte is there, ``$LNGB``/``$FLTB`` are big-endian, motion instructions
return at once and ``BREAK`` waits for the motion to end. Syntax outside the subset raises
``VPlusError`` when the program is loaded, so the test fails if the program grows past it.
"""

from __future__ import annotations

import logging
import math
import re
import select
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger(__name__)

TRUE = -1.0
FALSE = 0.0
NO_DATA = -526.0  # V+ "*No data received*"
# What GETC answers once the client has gone: V+'s "*Unexpected end of file*". The code a real
# controller gives for a closed TCP client is unconfirmed; the program only relies on it being
# negative and not -526.
CLIENT_GONE = -504.0
_POLL_S = 0.002


class VPlusError(Exception):
    """Syntax outside the subset, or a V+ run-time error (undefined value, robot not attached...)."""


class Halted(Exception):
    """Raised in every task when the interpreter stops."""


_TOKEN = re.compile(r'\s*(?:(\d+\.\d*|\.\d+|\d+)|("[^"]*")|(\$?[A-Za-z][A-Za-z0-9._]*)|(==|<>|<=|>=|[<>=+\-*/()\[\],:]))')


def tokenize(text: str) -> list[str]:
    tokens, pos, text = [], 0, text.rstrip()
    while pos < len(text):
        match = _TOKEN.match(text, pos)
        if match is None:
            raise VPlusError(f"cannot read {text[pos:]!r}")
        tokens.append(next(group for group in match.groups() if group is not None))
        pos = match.end()
    return tokens


def strip_comment(line: str) -> str:
    quoted = False
    for i, ch in enumerate(line):
        if ch == '"':
            quoted = not quoted
        elif ch == ";" and not quoted:
            return line[:i]
    return line


# --- expressions ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Num:
    value: float


@dataclass(frozen=True)
class Str:
    value: bytes


@dataclass(frozen=True)
class Var:
    name: str


@dataclass(frozen=True)
class Index:
    name: str
    index: Any


@dataclass(frozen=True)
class Func:
    name: str
    args: tuple


@dataclass(frozen=True)
class BinOp:
    op: str
    left: Any
    right: Any


@dataclass(frozen=True)
class Unary:
    op: str
    operand: Any


FUNCTIONS = {
    "TIMER",
    "GETC",
    "IOSTAT",
    "LEN",
    "$MID",
    "$CHR",
    "$LNGB",
    "LNGB",
    "$FLTB",
    "FLTB",
    "$ENCODE",
    "$ERROR",
    "SWITCH",
    "STATE",
    "ERROR",
    "INRANGE",
    "TRANS",
}
_RELOPS = {"==", "<>", "<", ">", "<=", ">="}


class Parser:
    """Recursive descent over one line's tokens."""

    def __init__(self, tokens: list[str], where: str) -> None:
        self.tokens, self.pos, self.where = tokens, 0, where

    def peek(self, offset: int = 0) -> str | None:
        i = self.pos + offset
        return self.tokens[i] if i < len(self.tokens) else None

    def take(self, expected: str | None = None) -> str:
        token = self.peek()
        if token is None or (expected is not None and token.upper() != expected):
            raise VPlusError(f"{self.where}: expected {expected or 'more'}, found {token!r}")
        self.pos += 1
        return token

    def accept(self, expected: str) -> bool:
        if (self.peek() or "").upper() == expected:
            self.pos += 1
            return True
        return False

    def done(self) -> None:
        if self.peek() is not None:
            raise VPlusError(f"{self.where}: unexpected {self.tokens[self.pos :]}")

    def expr(self) -> Any:
        node = self.and_expr()
        while self.accept("OR"):
            node = BinOp("OR", node, self.and_expr())
        return node

    def and_expr(self) -> Any:
        node = self.not_expr()
        while self.accept("AND"):
            node = BinOp("AND", node, self.not_expr())
        return node

    def not_expr(self) -> Any:
        if self.accept("NOT"):
            return Unary("NOT", self.not_expr())
        node = self.bit_expr()
        if self.peek() in _RELOPS:
            node = BinOp(self.take(), node, self.bit_expr())
        return node

    def bit_expr(self) -> Any:
        node = self.add_expr()
        while self.accept("BAND"):
            node = BinOp("BAND", node, self.add_expr())
        return node

    def add_expr(self) -> Any:
        node = self.mul_expr()
        while self.peek() in ("+", "-"):
            node = BinOp(self.take(), node, self.mul_expr())
        return node

    def mul_expr(self) -> Any:
        node = self.unary()
        while self.peek() in ("*", "/"):
            node = BinOp(self.take(), node, self.unary())
        return node

    def unary(self) -> Any:
        if self.accept("-"):
            return Unary("-", self.unary())
        return self.primary()

    def primary(self) -> Any:
        token = self.take()
        if token == "(":
            node = self.expr()
            self.take(")")
            return node
        if token[0].isdigit() or token[0] == ".":
            return Num(float(token))
        if token[0] == '"':
            return Str(token[1:-1].encode("latin-1"))
        upper = token.upper()
        if upper in ("TRUE", "FALSE"):
            return Num(TRUE if upper == "TRUE" else FALSE)
        if token == "POWER":
            return Var("power")
        if self.peek() == "(":
            if upper not in FUNCTIONS:
                raise VPlusError(f"{self.where}: unknown function {token}")
            self.take("(")
            args = [] if self.peek() == ")" else self.args()
            self.take(")")
            return Func(upper, tuple(args))
        if not re.fullmatch(r"\$?[a-z][a-z0-9._]*", token):
            raise VPlusError(f"{self.where}: unexpected {token!r} (variables are lower case here)")
        if self.accept("["):
            index = self.expr()
            self.take("]")
            return Index(token, index)
        return Var(token)

    def args(self) -> list[Any]:
        out = [self.expr()]
        while self.accept(","):
            out.append(self.expr())
        return out


# --- statements -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Stmt:
    kind: str
    args: tuple = ()
    body: tuple = ()
    orelse: tuple = ()
    line: int = 0


@dataclass(frozen=True)
class Program:
    name: str
    params: tuple[str, ...]
    body: tuple[Stmt, ...]


def load(text: str) -> dict[str, Program]:
    """Parses every ``.PROGRAM`` of ``text``; raises ``VPlusError`` on anything outside the subset."""
    lines = [(n + 1, strip_comment(raw).strip()) for n, raw in enumerate(text.splitlines())]
    lines = [(n, s) for n, s in lines if s]
    programs: dict[str, Program] = {}
    i = 0
    while i < len(lines):
        n, line = lines[i]
        head = re.fullmatch(r"\.PROGRAM\s+([a-z][a-z0-9._]*)\(([^)]*)\)", line)
        if head is None:
            raise VPlusError(f"line {n}: expected .PROGRAM, found {line!r}")
        params = tuple(p.strip() for p in head.group(2).split(",") if p.strip())
        body, i = _block(lines, i + 1, (".END",))
        programs[head.group(1)] = Program(head.group(1), params, tuple(body))
        i += 1
    return programs


def _block(lines: list[tuple[int, str]], i: int, ends: tuple[str, ...]) -> tuple[list[Stmt], int]:
    body: list[Stmt] = []
    while i < len(lines):
        line = lines[i][1]
        if line.split()[0].upper().rstrip(":") in ends:
            return body, i
        stmt, i = _statement(lines, i)
        body.append(stmt)
    raise VPlusError(f"missing {' or '.join(ends)} at end of text")


def _statement(lines: list[tuple[int, str]], i: int) -> tuple[Stmt, int]:
    n, line = lines[i]
    p = Parser(tokenize(line), f"line {n}")
    word = p.take().upper()
    if word == "IF":
        cond = _until(p, "THEN")
        body, i = _block(lines, i + 1, ("ELSE", "END"))
        orelse: list[Stmt] = []
        if lines[i][1].upper() == "ELSE":
            orelse, i = _block(lines, i + 1, ("END",))
        return Stmt("IF", (cond,), tuple(body), tuple(orelse), n), i + 1
    if word == "WHILE":
        cond = _until(p, "DO")
        body, i = _block(lines, i + 1, ("END",))
        return Stmt("WHILE", (cond,), tuple(body), (), n), i + 1
    if word == "FOR":
        var = p.take()
        p.take("=")
        start = p.expr()
        p.take("TO")
        stop = p.expr()
        p.done()
        body, i = _block(lines, i + 1, ("END",))
        return Stmt("FOR", (var, start, stop), tuple(body), (), n), i + 1
    if word == "CASE":
        subject = _until(p, "OF")
        return _case(lines, i + 1, subject, n)
    stmt = _simple(p, word, n)
    p.done()
    return stmt, i + 1


def _until(p: Parser, keyword: str) -> Any:
    node = p.expr()
    p.take(keyword)
    p.done()
    return node


def _case(lines: list[tuple[int, str]], i: int, subject: Any, n: int) -> tuple[Stmt, int]:
    arms: list[tuple[tuple, tuple]] = []
    any_body: tuple = ()
    while True:
        m, line = lines[i]
        p = Parser(tokenize(line), f"line {m}")
        word = p.take().upper()
        if word == "END":
            return Stmt("CASE", (subject, tuple(arms)), (), any_body, n), i + 1
        if word == "VALUE":
            values = p.args()
            p.take(":")
            p.done()
            body, i = _block(lines, i + 1, ("VALUE", "ANY", "END"))
            arms.append((tuple(values), tuple(body)))
        elif word == "ANY":
            p.done()
            body, i = _block(lines, i + 1, ("VALUE", "END"))
            any_body = tuple(body)
        else:
            raise VPlusError(f"line {m}: expected VALUE, ANY or END in CASE, found {line!r}")


def _paren_args(p: Parser) -> list[Any]:
    p.take("(")
    args = [] if p.peek() == ")" else p.args()
    p.take(")")
    return args


def _simple(p: Parser, word: str, n: int) -> Stmt:
    if word == "AUTO":
        loc = p.accept("LOC")
        decls = []
        while True:
            name = p.take()
            size = None
            if p.accept("["):
                size = p.expr()
                p.take("]")
            decls.append((name, size))
            if not p.accept(","):
                break
        return Stmt("AUTO", (loc, tuple(decls)), line=n)
    if word == "CALL":
        name = p.take()
        return Stmt("CALL", (name, tuple(_paren_args(p))), line=n)
    if word in ("RETURN", "BREAK", "BRAKE"):
        return Stmt(word, line=n)
    if word == "TYPE":
        return Stmt("TYPE", tuple(p.args()), line=n)
    if word == "EXECUTE":
        task = p.expr()
        name = p.take()
        return Stmt("EXECUTE", (task, name, tuple(_paren_args(p))), line=n)
    if word == "SELECT":
        p.take("ROBOT")
        p.take("=")
        return Stmt("SELECT", (p.expr(),), line=n)
    if word == "ATTACH":
        args = _paren_args(p)
        device = p.expr() if p.peek() is not None else None
        return Stmt("ATTACH", (tuple(args), device), line=n)
    if word in ("DETACH", "FCLOSE"):
        return Stmt(word, tuple(_paren_args(p)), line=n)
    if word == "FOPEN":
        args = _paren_args(p)
        return Stmt("FOPEN", (tuple(args), p.expr()), line=n)
    if word == "WRITE":
        (lun,) = _paren_args(p)
        data = p.expr()
        p.take(",")
        p.take("/")
        p.take("S")
        return Stmt("WRITE", (lun, data), line=n)
    if word == "WAIT.EVENT":
        p.take(",")
        return Stmt("WAIT.EVENT", (p.expr(),), line=n)
    if word == "TOOL":
        p.take("NULL")
        return Stmt("TOOL", line=n)
    if word == "SPEED":
        value = p.expr()
        p.take("MMPS")
        p.take("ALWAYS")
        return Stmt("SPEED", (value,), line=n)
    if word == "ACCEL":
        return Stmt("ACCEL", tuple(p.args()), line=n)
    if word in ("MOVES", "HERE"):
        return Stmt(word, (p.take(),), line=n)
    if word == "DECOMPOSE":
        target = p.primary()
        p.take("=")
        return Stmt("DECOMPOSE", (target, p.take()), line=n)
    if word == "SET":
        name = p.take()
        p.take("=")
        value = p.expr()
        if not (isinstance(value, Func) and value.name == "TRANS"):
            raise VPlusError(f"line {n}: SET supports TRANS(...) only")
        return Stmt("SET", (name, value), line=n)
    if not re.fullmatch(r"\$?[a-z][a-z0-9._]*", p.tokens[0]):
        raise VPlusError(f"line {n}: unknown instruction {word!r}")
    p.pos -= 1
    target = p.primary()
    if not isinstance(target, (Var, Index)) or not p.accept("="):
        raise VPlusError(f"line {n}: unknown instruction {word!r}")
    return Stmt("LET", (target, p.expr()), line=n)


# --- the simulated arm ----------------------------------------------------------------------
Pose = tuple[float, float, float, float, float, float]


@dataclass
class SimRobot:
    """Robot 1 as the program sees it: power, e-stop, manual mode, fatal error and a straight-line
    motion at the SPEED set, interpolated in time; BRAKE freezes the arm where it is."""

    pose: Pose = (300.0, 0.0, 300.0, 0.0, 180.0, 0.0)
    power: bool = True
    estop: bool = False
    manual: bool = False
    error_code: int = 0
    reach_mm: float = 600.0
    speed_mm_s: float = 0.0
    _start: Pose = (0.0,) * 6
    _target: Pose | None = None
    _t0: float = 0.0
    _duration: float = 0.0
    _lock: threading.Lock = field(default_factory=threading.Lock)
    moves: list[Pose] = field(default_factory=list)

    def here(self) -> Pose:
        with self._lock:
            return self._settle()

    def _settle(self) -> Pose:
        if self._target is not None:
            f = 1.0 if self._duration <= 0 else min(1.0, (time.monotonic() - self._t0) / self._duration)
            self.pose = tuple(a + (b - a) * f for a, b in zip(self._start, self._target))  # type: ignore[assignment]
            if f >= 1.0:
                self._target = None
        return self.pose

    @property
    def moving(self) -> bool:
        with self._lock:
            self._settle()
            return self._target is not None

    def moves_to(self, target: Pose) -> None:
        if not self.power or self.estop:
            raise VPlusError("*Robot power off*")
        if self.speed_mm_s <= 0:
            raise VPlusError("*Invalid argument* (SPEED)")
        with self._lock:
            self._start = self._settle()
            self._target = target
            self._t0 = time.monotonic()
            self._duration = math.dist(self._start[:3], target[:3]) / self.speed_mm_s
            self.moves.append(target)

    def brake(self) -> None:
        with self._lock:
            self._settle()
            self._target = None

    def set(self, **state: Any) -> None:
        """Changes the controller state; an e-stop also drops power, and either stops the arm."""
        for key, value in state.items():
            setattr(self, key, value)
        if self.estop:
            self.power = False
        if not self.power:
            self.brake()

    def inrange(self, loc: Pose) -> int:
        x, y, z = loc[:3]
        return 0 if math.hypot(x, y) <= self.reach_mm and 177.0 <= z <= 387.0 else 1

    def state(self, select: int) -> int:
        if select == 1:
            if self.error_code:
                return 1
            if not self.power:
                return 2
            return 4 if self.manual else 7
        if select == 4:
            return 4 if self.estop else 0
        raise VPlusError(f"STATE({select}) is outside the subset")


# --- TCP logical units ----------------------------------------------------------------------
class TcpLun:
    """A V+ TCP server lun with /CLIENTS 1: one client at a time, accepted when the program reads."""

    def __init__(self) -> None:
        self.listener: socket.socket | None = None
        self.client: socket.socket | None = None
        self.buffer = bytearray()
        self.status = 1.0

    def open(self, port: int) -> None:
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", port))
        listener.listen(1)
        self.listener = listener

    @property
    def port(self) -> int:
        assert self.listener is not None
        return self.listener.getsockname()[1]

    def _accept(self, timeout_s: float) -> bool:
        if self.client is not None:
            return True
        if self.listener is None or not select.select([self.listener], [], [], timeout_s)[0]:
            return False
        self.client, _ = self.listener.accept()
        self.buffer.clear()
        return True

    def getc(self, wait: bool, halted: threading.Event) -> float:
        if self.listener is None and self.client is None:
            return CLIENT_GONE
        while True:
            if halted.is_set():
                raise Halted
            if self.buffer:
                return float(self.buffer.pop(0))
            if self._accept(_POLL_S if wait else 0.0):
                assert self.client is not None
                if select.select([self.client], [], [], _POLL_S if wait else 0.0)[0]:
                    try:
                        data = self.client.recv(4096)
                    except OSError:
                        data = b""
                    if not data:
                        self._drop()
                        return CLIENT_GONE
                    self.buffer.extend(data)
                    continue
            if not wait:
                return NO_DATA

    def write(self, data: bytes) -> None:
        if self.client is None:
            self.status = CLIENT_GONE
            return
        try:
            self.client.sendall(data)
            self.status = 1.0
        except OSError:
            self._drop()
            self.status = CLIENT_GONE

    def _drop(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None

    def close(self) -> None:
        self._drop()
        if self.listener is not None:
            self.listener.close()
            self.listener = None


# --- the interpreter ------------------------------------------------------------------------
class Cell:
    __slots__ = ("value",)

    def __init__(self, value: Any = None) -> None:
        self.value = value


class _Return(Exception):
    pass


@dataclass
class _Frame:
    program: Program
    cells: dict[str, Cell] = field(default_factory=dict)
    arrays: dict[str, dict[int, Cell]] = field(default_factory=dict)


class Interpreter:
    """Runs a V+ program text: one thread per task, TCP server ports on 127.0.0.1.

    ``ports`` maps the program's /LOCAL_PORT numbers to the ports really bound (0 = ephemeral,
    kept across FCLOSE/FOPEN so that a client can reconnect to the same number).
    """

    def __init__(self, text: str, robot: SimRobot | None = None, ports: dict[int, int] | None = None) -> None:
        self.programs = load(text)
        self.robot = robot or SimRobot()
        self.ports = dict(ports or {})
        self.globals: dict[str, Cell] = {}
        self.global_arrays: dict[str, dict[int, Cell]] = {}
        self.luns: dict[int, TcpLun] = {}
        self.typed: list[str] = []
        self.errors: list[BaseException] = []
        self.halted = threading.Event()
        self._threads: list[threading.Thread] = []
        self._next_lun = 10
        self._bound = threading.Condition()
        self._robot_task: int | None = None
        self.opens: dict[int, int] = {}

    # lifecycle
    def start(self, program: str = "sg.main") -> None:
        self._spawn(0, program, ())

    def stop(self) -> None:
        self.halted.set()
        for thread in self._threads:
            thread.join(timeout=2.0)
        for lun in list(self.luns.values()):
            lun.close()

    def wait_opened(self, program_port: int, times: int, timeout_s: float = 2.0) -> None:
        """Waits until the program has opened /LOCAL_PORT ``program_port`` ``times`` times."""
        with self._bound:
            if not self._bound.wait_for(lambda: self.opens.get(program_port, 0) >= times, timeout_s):
                raise TimeoutError(f"port {program_port} opened {self.opens.get(program_port, 0)} times, not {times}")

    def port(self, program_port: int, timeout_s: float = 2.0) -> int:
        """The real port behind /LOCAL_PORT ``program_port``, once the program opened it."""
        with self._bound:
            if not self._bound.wait_for(lambda: self.ports.get(program_port, 0) != 0, timeout_s):
                raise TimeoutError(f"the program did not open port {program_port}")
            return self.ports[program_port]

    def _spawn(self, task: int, name: str, args: tuple) -> None:
        def run() -> None:
            try:
                self.call(name, [Cell(a) for a in args], task)
            except Halted:
                pass
            except BaseException as exc:  # recorded: the test asserts no task died
                log.exception("V+ task %d died", task)
                self.errors.append(exc)

        thread = threading.Thread(target=run, name=f"vplus-task-{task}", daemon=True)
        self._threads.append(thread)
        thread.start()

    # programs and variables
    def call(self, name: str, args: list[Cell], task: int) -> None:
        program = self.programs.get(name)
        if program is None:
            raise VPlusError(f"*Undefined program* {name}")
        if len(args) > len(program.params):
            raise VPlusError(f"{name}: {len(args)} arguments for {len(program.params)} parameters")
        frame = _Frame(program)
        for param, cell in zip(program.params, args):
            frame.cells[param] = cell
        try:
            self._run(program.body, frame, task)
        except _Return:
            pass

    def _cell(self, frame: _Frame, name: str, create: bool) -> Cell:
        cell = frame.cells.get(name) or self.globals.get(name)
        if cell is None:
            if not create:
                raise VPlusError(f"*Undefined value* {name} in {frame.program.name}")
            cell = self.globals[name] = Cell()
        return cell

    def _element(self, frame: _Frame, node: Index, create: bool) -> Cell:
        array = frame.arrays.get(node.name)
        if array is None:
            array = self.global_arrays.setdefault(node.name, {})
        index = int(self.eval(node.index, frame))
        if index not in array:
            if not create:
                raise VPlusError(f"*Undefined value* {node.name}[{index}]")
            array[index] = Cell()
        return array[index]

    def _ref(self, node: Any, frame: _Frame, create: bool) -> Cell:
        if isinstance(node, Var):
            return self._cell(frame, node.name, create)
        return self._element(frame, node, create)

    # statements
    def _run(self, body: tuple[Stmt, ...], frame: _Frame, task: int) -> None:
        for stmt in body:
            if self.halted.is_set():
                raise Halted
            try:
                self._exec(stmt, frame, task)
            except VPlusError as exc:
                raise VPlusError(f"{frame.program.name} line {stmt.line}: {exc}") from None

    def _exec(self, s: Stmt, frame: _Frame, task: int) -> None:
        k, a = s.kind, s.args
        if k == "LET":
            value = self.eval(a[1], frame)
            self._ref(a[0], frame, create=True).value = value
        elif k == "IF":
            self._run(s.body if self.truth(a[0], frame) else s.orelse, frame, task)
        elif k == "WHILE":
            while self.truth(a[0], frame):
                self._run(s.body, frame, task)
        elif k == "FOR":
            cell = self._cell(frame, a[0], create=True)
            cell.value = self.eval(a[1], frame)
            while cell.value <= self.eval(a[2], frame):
                self._run(s.body, frame, task)
                cell.value += 1
        elif k == "CASE":
            subject = self.eval(a[0], frame)
            for values, body in a[1]:
                if any(self.eval(v, frame) == subject for v in values):
                    self._run(body, frame, task)
                    return
            self._run(s.orelse, frame, task)
        elif k == "AUTO":
            for name, size in a[1]:
                if size is None:
                    frame.cells[name] = Cell()
                else:
                    frame.arrays[name] = {}
        elif k == "CALL":
            self.call(a[0], [self._arg(node, frame) for node in a[1]], task)
        elif k == "RETURN":
            raise _Return
        else:
            self._instruction(k, a, frame, task)

    def _arg(self, node: Any, frame: _Frame) -> Cell:
        # V+ passes a variable by reference and an expression by value.
        if isinstance(node, (Var, Index)):
            return self._ref(node, frame, create=True)
        return Cell(self.eval(node, frame))

    def _instruction(self, k: str, a: tuple, frame: _Frame, task: int) -> None:
        robot = self.robot
        if k == "TYPE":
            text = "".join(self._text(self.eval(node, frame)) for node in a)
            log.info("V+ TYPE: %s", text)
            self.typed.append(text)
        elif k == "EXECUTE":
            self._spawn(int(self.eval(a[0], frame)), a[1], tuple(self.eval(n, frame) for n in a[2]))
        elif k == "SELECT":
            if self.eval(a[0], frame) != 1:
                raise VPlusError("only robot 1 exists")
        elif k == "ATTACH":
            self._attach(a, frame, task)
        elif k == "DETACH":
            self.luns.pop(int(self.eval(a[0], frame)), None)
        elif k == "FOPEN":
            self._fopen(a, frame)
        elif k == "FCLOSE":
            self._lun(a[0], frame).close()
        elif k == "WRITE":
            self._lun(a[0], frame).write(self._bytes(self.eval(a[1], frame)))
        elif k == "WAIT.EVENT":
            self.sleep(float(self.eval(a[0], frame)))
        elif k == "TOOL":
            pass
        elif k == "SPEED":
            robot.speed_mm_s = float(self.eval(a[0], frame))
        elif k == "ACCEL":
            [self.eval(n, frame) for n in a]
        elif k == "MOVES":
            if self._robot_task != task:
                raise VPlusError("*Robot not attached to this program*")
            robot.moves_to(self._cell(frame, a[0], create=False).value)
        elif k == "BREAK":
            while robot.moving:
                self.sleep(_POLL_S)
        elif k == "BRAKE":
            robot.brake()
        elif k == "HERE":
            self._cell(frame, a[0], create=True).value = robot.here()
        elif k == "DECOMPOSE":
            target, source = a
            first = int(self.eval(target.index, frame))
            for i, value in enumerate(self._cell(frame, source, create=False).value):
                self._element(frame, Index(target.name, Num(first + i)), create=True).value = value
        elif k == "SET":
            self._cell(frame, a[0], create=True).value = tuple(float(self.eval(n, frame)) for n in a[1].args)
        else:
            raise VPlusError(f"no semantics for {k}")

    def _attach(self, a: tuple, frame: _Frame, task: int) -> None:
        args, device = a
        if not args:
            self._robot_task = task
            return
        if self.eval(args[1], frame) != 4 or self.eval(device, frame) != b"TCP":
            raise VPlusError('only ATTACH (lun, 4) "TCP" is in the subset')
        self._next_lun += 1
        self.luns[self._next_lun] = TcpLun()
        self._ref(args[0], frame, create=True).value = float(self._next_lun)

    def _fopen(self, a: tuple, frame: _Frame) -> None:
        args, spec = a
        lun = self._lun(args[0], frame)
        text = self._bytes(self.eval(spec, frame)).decode("latin-1")
        match = re.fullmatch(r"/LOCAL_PORT\s+(\d+)\s+/CLIENTS 1 /BUFFER_SIZE 1024", text)
        if self.eval(args[1], frame) != 16 or match is None:
            raise VPlusError(f"FOPEN {text!r} is outside the subset")
        program_port = int(match.group(1))
        try:
            lun.open(self.ports.get(program_port, 0))
        except OSError as exc:
            log.warning("V+ FOPEN %s failed: %s", text, exc)
            lun.status = -1.0
            return
        lun.status = 1.0
        with self._bound:
            self.ports[program_port] = lun.port
            self.opens[program_port] = self.opens.get(program_port, 0) + 1
            self._bound.notify_all()

    def _lun(self, node: Any, frame: _Frame) -> TcpLun:
        number = int(self.eval(node, frame))
        if number not in self.luns:
            raise VPlusError(f"*Device not attached* lun {number}")
        return self.luns[number]

    def sleep(self, seconds: float) -> None:
        if self.halted.wait(seconds):
            raise Halted

    # expressions
    def truth(self, node: Any, frame: _Frame) -> bool:
        return self.eval(node, frame) != 0

    def eval(self, node: Any, frame: _Frame) -> Any:
        if isinstance(node, (Num, Str)):
            return node.value
        if isinstance(node, (Var, Index)):
            value = self._ref(node, frame, create=False).value
            if value is None:
                raise VPlusError(f"*Undefined value* {node}")
            return value
        if isinstance(node, Unary):
            value = self.eval(node.operand, frame)
            return -value if node.op == "-" else (TRUE if value == 0 else FALSE)
        if isinstance(node, BinOp):
            return self._binop(node.op, self.eval(node.left, frame), self.eval(node.right, frame))
        if isinstance(node, Func):
            return self._function(node, frame)
        raise VPlusError(f"cannot evaluate {node}")

    @staticmethod
    def _binop(op: str, left: Any, right: Any) -> Any:
        if op == "+":
            if isinstance(left, bytes) != isinstance(right, bytes):
                raise VPlusError("*Illegal operation* string + real")
            return left + right
        if isinstance(left, bytes) or isinstance(right, bytes):
            raise VPlusError(f"*Illegal operation* {op} on a string")
        arithmetic: dict[str, Callable[[float, float], Any]] = {
            "-": lambda x, y: x - y,
            "*": lambda x, y: x * y,
            "/": lambda x, y: x / y,
            "BAND": lambda x, y: float(int(x) & int(y)),
            "AND": lambda x, y: TRUE if x != 0 and y != 0 else FALSE,
            "OR": lambda x, y: TRUE if x != 0 or y != 0 else FALSE,
            "==": lambda x, y: TRUE if x == y else FALSE,
            "<>": lambda x, y: TRUE if x != y else FALSE,
            "<": lambda x, y: TRUE if x < y else FALSE,
            ">": lambda x, y: TRUE if x > y else FALSE,
            "<=": lambda x, y: TRUE if x <= y else FALSE,
            ">=": lambda x, y: TRUE if x >= y else FALSE,
        }
        return arithmetic[op](left, right)

    def _function(self, node: Func, frame: _Frame) -> Any:
        name, args = node.name, node.args
        if name == "SWITCH":
            if args != (Var("power"),):
                raise VPlusError("only SWITCH(POWER) is in the subset")
            return TRUE if self.robot.power else FALSE
        if name == "INRANGE":
            return float(self.robot.inrange(self._cell(frame, args[0].name, create=False).value))
        values = [self.eval(n, frame) for n in args]
        if name == "TIMER":
            if values != [-3.0]:
                raise VPlusError("only TIMER(-3) is in the subset")
            return time.monotonic()
        if name == "GETC":
            mode = int(values[1]) if len(values) > 1 else 0
            if mode not in (0, 1):
                raise VPlusError(f"GETC mode {mode} is outside the subset")
            return self._lun(args[0], frame).getc(wait=mode == 0, halted=self.halted)
        if name == "IOSTAT":
            return self._lun(args[0], frame).status
        if name == "LEN":
            return float(len(values[0]))
        if name == "$MID":
            text, first, count = values[0], int(values[1]), int(values[2])
            return text[first - 1 : first - 1 + count]
        if name == "$CHR":
            return bytes([int(values[0])])
        if name == "$LNGB":
            return struct.pack(">i", int(values[0]))
        if name == "LNGB":
            return float(struct.unpack(">i", values[0][:4])[0])
        if name == "$FLTB":
            return struct.pack(">f", values[0])
        if name == "FLTB":
            return float(struct.unpack(">f", values[0][:4])[0])
        if name == "$ENCODE":
            return b" " + self._text(values[0]).encode()
        if name == "$ERROR":
            return f"*error {int(values[0])}*".encode()
        if name == "STATE":
            return float(self.robot.state(int(values[0])))
        if name == "ERROR":
            if values != [0.0, 0.0]:
                raise VPlusError("only ERROR(0, 0) is in the subset")
            return float(self.robot.error_code)
        raise VPlusError(f"{name} outside an instruction that takes it")

    @staticmethod
    def _text(value: Any) -> str:
        if isinstance(value, bytes):
            return value.decode("latin-1")
        return str(int(value)) if float(value).is_integer() else repr(value)

    @staticmethod
    def _bytes(value: Any) -> bytes:
        if not isinstance(value, bytes):
            raise VPlusError("*Illegal value* string expected")
        return value
