"""Rerun's web viewer in the tests: ``rerun --serve-web`` on free loopback ports (killed by its
pid afterwards) and a headless Chromium page on it (Debian's chromium through Playwright)."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import quote

RERUN = Path(sys.executable).parent / "rerun"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]
"""The software rasteriser draws the viewer's WebGL canvas."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def serve_web(rrd: Path) -> Iterator[str]:
    """Serve ``rrd`` with ``rerun --serve-web``; yields the viewer URL with the data source."""
    web, grpc = free_port(), free_port()
    proc = subprocess.Popen([str(RERUN), "--serve-web", "--bind", "127.0.0.1",
                             "--web-viewer-port", str(web), "--port", str(grpc), str(rrd)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)  # the wrapper starts the viewer binary
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                socket.create_connection(("127.0.0.1", web), 0.5).close()
                break
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise AssertionError("rerun --serve-web did not start") from None
                time.sleep(0.3)
        source = quote(f"rerun+http://127.0.0.1:{grpc}/proxy", safe="")
        yield f"http://127.0.0.1:{web}/?url={source}"
    finally:  # the whole group: `rerun` is a Python wrapper around rerun_cli's binary
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=20)


def canvas_stats(png: bytes) -> tuple[float, int]:
    """(share of pixels differing from the most common colour, distinct colours) of a PNG."""
    import io

    import numpy as np
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).reshape(-1, 3)
    packed = (img[:, 0].astype(np.int64) << 16) | (img[:, 1].astype(np.int64) << 8) | img[:, 2]
    values, counts = np.unique(packed, return_counts=True)
    return 1.0 - counts.max() / len(packed), len(values)


def colour_pixels(png: bytes, rgb: tuple[int, int, int], tolerance: int = 25,
                  right: float = 1.0) -> int:
    """Pixels of a PNG within ``tolerance`` of ``rgb`` (every channel), in its left ``right``
    share."""
    import io

    import numpy as np
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int64)
    img = img[:, : int(img.shape[1] * right)]
    return int((np.abs(img - np.asarray(rgb)).max(-1) <= tolerance).sum())
