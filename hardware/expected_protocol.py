"""A transport that checks a driver's exact byte exchange against an expected script.

After pymeasure's ``expected_protocol``: the script is a list of ``(sent, reply)`` pairs. Each
write must equal the next ``sent``; its ``reply`` then becomes readable. ``sent=None`` makes a
reply arrive unsolicited (a banner); ``reply=None`` keeps the device silent, so the next read
times out at once (no waiting). ``check()`` fails on a mismatch and on leftover pairs or unread
reply bytes, so a test cannot pass while the driver sent less than the script expects.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager

from hardware.errors import LinkError
from hardware.recorder import Recorder
from hardware.transport import Transport

Exchange = tuple[bytes | None, bytes | None]


class ProtocolMismatch(AssertionError):
    """The driver sent something other than the next expected bytes."""


class ExpectedProtocolTransport(Transport):
    def __init__(self, script: Sequence[Exchange], device: str = "expected", recorder: Recorder | None = None) -> None:
        super().__init__(device, recorder)
        self._script = list(script)
        self._pending = bytearray()
        self._sent = bytearray()
        self.mismatch: ProtocolMismatch | None = None
        self._release_unsolicited()

    def _release_unsolicited(self) -> None:
        while self._script and self._script[0][0] is None:
            reply = self._script.pop(0)[1]
            self._pending += reply or b""

    def _write(self, data: bytes) -> None:
        if self.mismatch is not None:
            raise LinkError(self.device, "write after a protocol mismatch")
        self._sent += data
        if not self._script:
            self.mismatch = ProtocolMismatch(f"{self.device}: unexpected write {bytes(self._sent)!r}; script exhausted")
            raise LinkError(self.device, str(self.mismatch))
        expected, reply = self._script[0]
        assert expected is not None
        if not expected.startswith(bytes(self._sent)):
            self.mismatch = ProtocolMismatch(f"{self.device}: sent {bytes(self._sent)!r}, expected {expected!r}")
            raise LinkError(self.device, str(self.mismatch))
        if len(self._sent) == len(expected):
            self._script.pop(0)
            self._sent.clear()
            self._pending += reply or b""
            self._release_unsolicited()

    def _read_some(self, max_size: int, timeout_s: float) -> bytes:
        chunk = bytes(self._pending[:max_size])
        del self._pending[:max_size]
        return chunk

    def _fill(self, deadline: float, waiting_for: str) -> None:
        if not self._pending:
            deadline = 0.0  # a silent device: time out now rather than after the real timeout
        super()._fill(deadline, waiting_for)

    def wait_for_data(self, timeout_s: float) -> bool:
        return bool(self._pending or self._buffer)

    def _close(self) -> None:
        pass

    def check(self) -> None:
        """Raise ``ProtocolMismatch`` on a mismatch, leftover pairs or unread reply bytes."""
        if self.mismatch is not None:
            raise self.mismatch
        if self._sent:
            raise ProtocolMismatch(f"{self.device}: partial write {bytes(self._sent)!r} left over")
        if self._script:
            raise ProtocolMismatch(f"{self.device}: {len(self._script)} expected exchange(s) left over: {self._script!r}")
        if self._pending or self._buffer:
            raise ProtocolMismatch(f"{self.device}: reply bytes never read: {bytes(self._pending + self._buffer)!r}")


@contextmanager
def expected_protocol(
    script: Sequence[Exchange], device: str = "expected", recorder: Recorder | None = None
) -> Iterator[ExpectedProtocolTransport]:
    """Yield an ``ExpectedProtocolTransport``; on exit, fail unless the script was used up exactly."""
    transport = ExpectedProtocolTransport(script, device, recorder)
    yield transport
    transport.check()
