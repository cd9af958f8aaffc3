"""A raw viser websocket client for tests: what a browser tab would receive, batch by batch."""

from __future__ import annotations

import time

import msgspec
import viser
import websockets.sync.client
import zstandard


def decode_batch(raw: bytes) -> list[dict]:
    """The messages of one websocket frame (viser 1.1 wire format: sizes, zstd msgpack, binary buffers)."""
    size, compressed = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + compressed], max_output_size=size)
    return msgspec.msgpack.decode(inner)["messages"]


class WireClient:
    """Connects like a browser tab (subprotocol viser-v<version>), reports a camera (viser counts a tab as
    connected from its first camera message, and only then sends it notifications) and collects frames."""

    def __init__(self, server: viser.ViserServer, timeout_s: float = 10.0) -> None:
        before = set(server.get_clients())
        self.connection = websockets.sync.client.connect(
            f"ws://127.0.0.1:{server.get_port()}",
            subprotocols=[f"viser-v{viser.__version__}"],
            max_size=None,
            compression=None,
            open_timeout=timeout_s,
        )
        camera = {
            "type": "ViewerCameraMessage",
            "wxyz": (1.0, 0.0, 0.0, 0.0),
            "position": (0.0, -0.1, 0.2),
            "fov": 1.0,
            "near": 0.01,
            "far": 100.0,
            "image_height": 600,
            "image_width": 800,
            "look_at": (0.0, 0.0, 0.0),
            "up_direction": (0.0, 0.0, 1.0),
        }
        self.connection.send(msgspec.msgpack.encode(camera))
        deadline = time.monotonic() + timeout_s
        while set(server.get_clients()) == before and time.monotonic() < deadline:
            time.sleep(0.01)
        assert set(server.get_clients()) != before, "the server did not register the test tab"

    def type_value(self, handle: viser.GuiInputHandle, value: object) -> None:
        """Send a GUI input's new value as a tab does (at every keystroke in a number field)."""
        self.connection.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": handle._impl.uuid, "updates": {"value": value}}))

    def receive(self, quiet_s: float = 0.4, timeout_s: float = 10.0) -> list[bytes]:
        """Frames arriving until none came for quiet_s (or timeout_s passed)."""
        frames, deadline = [], time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                frames.append(self.connection.recv(timeout=quiet_s))
            except TimeoutError:
                break
        return frames

    def close(self) -> None:
        self.connection.close()
