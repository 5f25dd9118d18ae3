"""A minimal viser websocket client for tests: what a browser tab sends and receives, without
the browser. It connects with viser's subprotocol (``viser-v<version>``), decodes the server's
frames (two little-endian uint64 sizes, zstd-compressed msgpack ``{"messages": [...]}``, raw
buffers) and clicks buttons as the page does (a ``GuiUpdateMessage`` setting ``value``)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import msgspec.msgpack
import viser
import websockets.sync.client
import zstandard


def ws_url(http_url: str) -> str:
    return "ws" + http_url.removeprefix("http")


def connect(http_url: str, origin: str | None = None, timeout: float = 30.0):
    """A raw websocket to the server (raises ``websockets.exceptions.InvalidStatus`` when the
    upgrade is refused)."""
    return websockets.sync.client.connect(
        ws_url(http_url), origin=origin, subprotocols=[f"viser-v{viser.__version__}"],
        max_size=None, open_timeout=timeout, compression=None)


def decode(frame: bytes) -> list[dict[str, Any]]:
    """The messages of one server frame."""
    n_in, n_zip = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16:16 + n_zip],
                                                    max_output_size=n_in)
    return list(msgspec.msgpack.decode(inner)["messages"])


class Tab:
    """One connected "tab": every message received so far in ``messages``."""

    def __init__(self, http_url: str, origin: str | None = None, timeout: float = 30.0):
        self.ws = connect(http_url, origin, timeout)
        self.messages: list[dict[str, Any]] = []
        self.send_camera()  # viser calls the app's on_client_connect after the first one

    def send_camera(self) -> None:
        self.ws.send(msgspec.msgpack.encode({
            "type": "ViewerCameraMessage", "wxyz": (1.0, 0.0, 0.0, 0.0),
            "position": (0.0, 0.0, 100.0), "fov": 1.0, "near": 0.01, "far": 1000.0,
            "image_height": 900, "image_width": 1400, "look_at": (0.0, 0.0, 0.0),
            "up_direction": (0.0, 0.0, 1.0)}))

    def close(self) -> None:
        self.ws.close()

    def __enter__(self) -> Tab:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def pump(self, seconds: float) -> int:
        """Receive for up to ``seconds``; returns how many messages came."""
        n0 = len(self.messages)
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            try:
                frame = self.ws.recv(timeout=left)
            except TimeoutError:
                break
            if isinstance(frame, bytes):
                self.messages += decode(frame)
        return len(self.messages) - n0

    def wait_for(self, pred: Callable[[dict[str, Any]], bool], timeout: float = 60.0,
                 start: int = 0) -> dict[str, Any]:
        """The first message from index ``start`` on that satisfies ``pred`` (receiving
        until it comes)."""
        deadline = time.monotonic() + timeout
        i = start
        while True:
            while i < len(self.messages):
                if pred(self.messages[i]):
                    return self.messages[i]
                i += 1
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("no such message")
            self.pump(min(left, 1.0))

    def button(self, label: str, timeout: float = 60.0) -> str:
        """The uuid of the button labelled ``label`` (waits for the GUI)."""
        m = self.wait_for(lambda m: m.get("type") == "GuiButtonMessage"
                          and m["props"]["label"] == label, timeout)
        return str(m["uuid"])

    def set_value(self, uuid: str, value: Any) -> None:
        """As the page does when a field is edited."""
        self.ws.send(msgspec.msgpack.encode(
            {"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}}))

    def click(self, uuid: str) -> None:
        self.ws.send(msgspec.msgpack.encode(
            {"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": True}}))

    def count(self, pred: Callable[[dict[str, Any]], bool], start: int = 0) -> int:
        return sum(1 for m in self.messages[start:] if pred(m))


def is_download(m: dict[str, Any]) -> bool:
    return m.get("type") == "FileTransferStartDownload"


__all__ = ["Tab", "connect", "decode", "is_download", "ws_url"]
