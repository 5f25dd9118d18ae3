"""The server of ``maple-workbench serve``: the shared models and folders, one
:class:`~workbench.app.client.ClientView` per browser tab.

The server starts only on an address :func:`workbench.web_server.check_bind` accepts, and
refuses websockets from other web pages (:class:`workbench.web_server.OriginPolicy`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import viser

from maple.errors import MapleError, MapleInputError
from maple.scene.generator import generate_scene
from maple.scene.io import load_scene
from maple.scene.types import Scene
from workbench.app.client import ClientView
from workbench.app.files import list_scene_files
from workbench.app.scene_panel import DEFAULT_SCENE
from workbench.session import LoadedModel
from workbench.web_server import OriginPolicy, check_bind, origin_checked_serve

log = logging.getLogger(__name__)

LOOPBACK = ("127.0.0.1", "localhost", "::1")
FIRST_SCENE_MAX_BYTES = 2_000_000
"""The largest scene file the server loads at start (the first of ``--scenes``)."""
FIRST_SCENE_TRIES = 5


def is_loopback(host: str) -> bool:
    return host in LOOPBACK or host.startswith("127.")


class WorkbenchApp:
    """The server: shared models and directories, one :class:`ClientView` per client.

    ``models`` name -> :class:`LoadedModel` (the first is the default setups' model);
    ``scenes_dir`` the scene browser's folder (also where edited scenes are saved);
    ``recordings_dir`` the recordings picker's folder (also where comparisons are exported);
    ``recording`` a recording to offer first; ``eval_dir`` a ``maple eval`` output folder for
    the Failures tab; ``scene`` the first scene of every client (None:
    the first file of ``scenes_dir`` of at most :data:`FIRST_SCENE_MAX_BYTES`, else a
    generated one); ``allow_origins`` / ``allow_any_origin``: the web pages besides the
    served one that may connect (:class:`workbench.web_server.OriginPolicy`). The address is
    checked before viser starts (:func:`workbench.web_server.check_bind`).
    """

    def __init__(self, models: Mapping[str, LoadedModel], *, scenes_dir: str | Path,
                 recordings_dir: str | Path, recording: str | Path | None = None,
                 scene: Scene | None = None, host: str = "127.0.0.1", port: int = 8080,
                 verbose: bool = False, allow_origins: Sequence[str] = (),
                 allow_any_origin: bool = False, eval_dir: str | Path | None = None):
        if not models:
            raise ValueError("the workbench needs at least one model")
        check_bind(host)  # viser hangs on an address it cannot bind
        self.origins = OriginPolicy.make(host, allow_origins, allow_any_origin)
        self.models = dict(models)
        self.scenes_dir = Path(scenes_dir).resolve()
        self.recordings_dir = Path(recordings_dir).resolve()
        for flag, folder in (("--scenes", self.scenes_dir), ("--recordings",
                                                            self.recordings_dir)):
            try:
                folder.mkdir(parents=True, exist_ok=True)
            except OSError as err:
                raise MapleInputError(f"cannot use it as a folder: {err.strerror or err}",
                                      source=folder, field=flag) from None
        self.recording = None if recording is None else Path(recording).resolve()
        self.eval_dir = None if eval_dir is None else Path(eval_dir)
        self.host, self.warning = host, None
        if not is_loopback(host):
            self.warning = (f"bound to {host}: the workbench is reachable from other machines "
                            "and anyone who reaches it can run the model and write scenes")
        self.first_scene = scene or self._initial_scene()
        self.lock = threading.Lock()
        self.clients: dict[int, ClientView] = {}
        self.connected = threading.Condition(self.lock)
        with origin_checked_serve(self.origins):
            self.server = viser.ViserServer(host=host, port=port, label="MAPLE workbench",
                                            verbose=verbose)
        self.port = self.server.get_port()
        if self.warning:  # said once the bind happened
            log.warning(self.warning)
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

    def _initial_scene(self) -> Scene:
        """The first scene file of the folder that loads and is small enough to load at
        start (a larger one is offered in the picker, loaded when picked), else a generated
        one; at most :data:`FIRST_SCENE_TRIES` files are tried."""
        for name in list_scene_files(self.scenes_dir)[:FIRST_SCENE_TRIES]:
            path = self.scenes_dir / name
            try:
                size = path.stat().st_size
                if size > FIRST_SCENE_MAX_BYTES:
                    log.warning("not loading %s at start (%d bytes); pick it in the page",
                                name, size)
                    continue
                return load_scene(path)
            except (MapleError, OSError) as err:
                log.warning("skipping %s: %s", name, err)
        return generate_scene(*DEFAULT_SCENE)

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::", "") else self.host
        return f"http://{'[' + host + ']' if ':' in host else host}:{self.port}"

    @property
    def trained(self) -> bool:
        return any(m.trained for m in self.models.values())

    def _on_connect(self, client: viser.ClientHandle) -> None:
        view = ClientView(self, client)
        with self.lock:
            self.clients[client.client_id] = view
            self.connected.notify_all()
        view.start()

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self.lock:
            view = self.clients.pop(client.client_id, None)
        if view is not None:
            view.stop()

    def wait_for_clients(self, n: int = 1, timeout: float = 30.0) -> list[ClientView]:
        """Blocks until ``n`` clients are connected and drawn once (tests, benchmarks)."""
        deadline = time.monotonic() + timeout
        with self.lock:
            while len(self.clients) < n:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"{len(self.clients)} of {n} clients connected")
                self.connected.wait(left)
            views_ = list(self.clients.values())
        for v in views_:
            if not v.drawn.wait(max(0.0, deadline - time.monotonic())):
                raise TimeoutError("a client was not drawn in time")
        return views_

    def stop(self) -> None:
        with self.lock:
            views_ = list(self.clients.values())
        for v in views_:
            v.stop()
        self.server.stop()


__all__ = ["FIRST_SCENE_MAX_BYTES", "WorkbenchApp", "is_loopback"]
