"""Transports move bytes; drivers speak commands over them.

``Transport.write`` / ``read`` / ``read_until`` call the private hooks a concrete transport
implements (``_write``, ``_read_some``, ``_close``) and log and record every frame: a write as
``tx`` once it has been written, or as ``tx_failed`` when the write failed. Reads always take a timeout and raise ``LinkTimeout`` when it passes; a
closed or broken link raises ``LinkError``. With a ``MotionGate``, every write but a stop or a
read-only query is made under the gate and refused (``StopEngaged``, nothing written) while the
stop latch is engaged.

Concrete transports: ``SerialTransport`` (the hand, or its emulator's pseudo-terminal),
``TcpTransport`` (the Cobra's V+ server, or its emulator on 127.0.0.1) and ``LoopbackTransport``
(one end of an in-process socket pair whose other end an emulator serves: the simulated rig).
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from abc import ABC, abstractmethod

from hardware.errors import LinkError, LinkTimeout, StopEngaged
from hardware.gate import MotionGate
from hardware.recorder import Recorder

log = logging.getLogger(__name__)

_POLL_S = 0.02


class Transport(ABC):
    """A byte link to one device. Reads and writes may come from different threads."""

    def __init__(self, device: str, recorder: Recorder | None = None, gate: MotionGate | None = None) -> None:
        self.device = device
        self.recorder = recorder if recorder is not None else Recorder()
        self.gate = gate
        self._buffer = bytearray()
        self._read_lock = threading.Lock()
        self._write_lock = threading.Lock()
        self._closed = False

    # Public methods log and record; subclasses implement the private hooks only.
    def write(self, data: bytes, *, stop: bool = False, read_only: bool = False) -> None:
        """Write ``data``. ``stop=True`` marks a stop and ``read_only=True`` a query that cannot move
        anything (a heartbeat, a status or position read): the gate never holds either back."""
        if self._closed:
            self.recorder.record(self.device, "tx_failed", data)
            raise LinkError(self.device, "write on a closed transport")
        if stop or read_only or self.gate is None:
            self._write_and_record(data)
            return
        try:
            with self.gate.command(self.device):
                self._write_and_record(data)
        except StopEngaged:
            self.recorder.event(self.device, f"not written, the stop latch is engaged: {data!r}")
            raise

    def _write_and_record(self, data: bytes) -> None:
        with self._write_lock:
            try:
                self._write(data)
            except LinkError:
                log.debug("%s TX failed %r", self.device, data)
                self.recorder.record(self.device, "tx_failed", data)
                raise
        log.debug("%s TX %r", self.device, data)
        self.recorder.record(self.device, "tx", data)

    def read(self, size: int, timeout_s: float) -> bytes:
        """Exactly ``size`` bytes, or ``LinkTimeout`` after ``timeout_s``."""
        with self._read_lock:
            deadline = time.monotonic() + timeout_s
            while len(self._buffer) < size:
                self._fill(deadline, f"{size} bytes")
            data = bytes(self._buffer[:size])
            del self._buffer[:size]
        self._received(data)
        return data

    def read_until(self, terminator: bytes, timeout_s: float) -> bytes:
        """Bytes up to and including ``terminator``, or ``LinkTimeout`` after ``timeout_s``."""
        with self._read_lock:
            deadline = time.monotonic() + timeout_s
            while (index := self._buffer.find(terminator)) < 0:
                self._fill(deadline, repr(terminator))
            end = index + len(terminator)
            data = bytes(self._buffer[:end])
            del self._buffer[:end]
        self._received(data)
        return data

    def wait_for_data(self, timeout_s: float) -> bool:
        """True once at least one unread byte is available; False if none came in ``timeout_s``."""
        with self._read_lock:
            deadline = time.monotonic() + timeout_s
            while not self._buffer:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                if self._closed:
                    raise LinkError(self.device, "read on a closed transport")
                self._buffer += self._read_some(4096, min(remaining, _POLL_S))
            return True

    def discard_input(self) -> bytes:
        """Drop and return whatever has arrived and not been read (recorded as received)."""
        with self._read_lock:
            while chunk := self._read_some(4096, 0.0):
                self._buffer += chunk
            data = bytes(self._buffer)
            self._buffer.clear()
        if data:
            self._received(data)
        return data

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            log.debug("%s closed", self.device)
            self._close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _fill(self, deadline: float, waiting_for: str) -> None:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            partial = bytes(self._buffer)
            if partial:
                self.recorder.record(self.device, "rx", partial)
            raise LinkTimeout(self.device, f"no reply within the timeout waiting for {waiting_for}; got {partial!r}")
        if self._closed:
            raise LinkError(self.device, "read on a closed transport")
        self._buffer += self._read_some(4096, min(remaining, _POLL_S))

    def _received(self, data: bytes) -> None:
        log.debug("%s RX %r", self.device, data)
        self.recorder.record(self.device, "rx", data)

    @abstractmethod
    def _write(self, data: bytes) -> None: ...

    @abstractmethod
    def _read_some(self, max_size: int, timeout_s: float) -> bytes:
        """Up to ``max_size`` bytes; ``b""`` if none arrived in ``timeout_s``; ``LinkError`` on EOF."""

    @abstractmethod
    def _close(self) -> None: ...


class SerialTransport(Transport):
    """A serial port through pyserial (the Barrett Hand, or the emulator's pseudo-terminal)."""

    def __init__(
        self,
        port: str,
        *,
        baud: int,
        bytesize: int = 8,
        parity: str = "N",
        stopbits: int = 1,
        device: str = "barrett",
        recorder: Recorder | None = None,
        gate: MotionGate | None = None,
    ) -> None:
        import serial
        import termios

        super().__init__(device, recorder, gate)
        # pyserial lets termios.error escape from in_waiting on a pty whose other end closed.
        self._serial_exception = (serial.SerialException, termios.error)
        try:
            self._serial = serial.Serial(
                port,
                baudrate=baud,
                bytesize=bytesize,
                parity=parity,
                stopbits=stopbits,
                timeout=_POLL_S,
                write_timeout=5.0,
                xonxoff=False,
                rtscts=False,
                dsrdtr=False,
            )
        except (serial.SerialException, OSError) as exc:
            raise LinkError(device, f"cannot open serial port {port}: {exc}") from exc

    def _write(self, data: bytes) -> None:
        try:
            self._serial.write(data)
            self._serial.flush()
        except (*self._serial_exception, OSError) as exc:
            raise LinkError(self.device, f"serial write failed: {exc}") from exc

    def _read_some(self, max_size: int, timeout_s: float) -> bytes:
        try:
            if timeout_s <= 0:
                waiting = self._serial.in_waiting
                return self._serial.read(min(waiting, max_size)) if waiting else b""
            return self._serial.read(max(1, min(self._serial.in_waiting, max_size)))
        except (*self._serial_exception, OSError, TypeError) as exc:
            raise LinkError(self.device, f"serial link lost: {exc}") from exc

    def _close(self) -> None:
        self._serial.close()


class SocketTransport(Transport):
    """A connected stream socket; ``address`` names its peer in messages."""

    def __init__(
        self, sock: socket.socket, address: object, *, device: str, recorder: Recorder | None = None, gate: MotionGate | None = None
    ) -> None:
        super().__init__(device, recorder, gate)
        self._socket = sock
        self.address = address

    def _write(self, data: bytes) -> None:
        try:
            self._socket.sendall(data)
        except OSError as exc:
            raise LinkError(self.device, f"send to {self.address} failed: {exc}") from exc

    def _read_some(self, max_size: int, timeout_s: float) -> bytes:
        try:
            self._socket.settimeout(timeout_s if timeout_s > 0 else 0.0)
            chunk = self._socket.recv(max_size)
        except (socket.timeout, BlockingIOError):
            return b""
        except OSError as exc:
            raise LinkError(self.device, f"connection {self.address} lost: {exc}") from exc
        if not chunk:
            raise LinkError(self.device, f"connection {self.address} closed by the peer")
        return chunk

    def _close(self) -> None:
        try:
            self._socket.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._socket.close()


class TcpTransport(SocketTransport):
    """A TCP connection (the Cobra's V+ server, or the emulator on 127.0.0.1)."""

    def __init__(
        self,
        host: str,
        port: int,
        *,
        connect_timeout_s: float,
        device: str = "adept",
        recorder: Recorder | None = None,
        gate: MotionGate | None = None,
    ) -> None:
        try:
            connected = socket.create_connection((host, port), timeout=connect_timeout_s)
        except OSError as exc:
            raise LinkError(device, f"cannot connect to {host}:{port}: {exc}") from exc
        connected.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        super().__init__(connected, (host, port), device=device, recorder=recorder, gate=gate)


class LoopbackTransport(SocketTransport):
    """One end of an in-process socket pair (``socket.socketpair()``): no port, no pty, nothing leaves
    the process; an emulator serves the other end (``AdeptEmulator.connect``, ``BarrettEmulator.attach``)."""

    def __init__(self, sock: socket.socket, *, device: str, recorder: Recorder | None = None, gate: MotionGate | None = None) -> None:
        super().__init__(sock, f"the in-process {device} emulator", device=device, recorder=recorder, gate=gate)
