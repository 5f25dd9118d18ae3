"""The rerun pipeline of one workbench tab: two threads, the *compute* worker and the *send*
thread (see :mod:`workbench.app.client`).

The worker takes the newest request (a burst of requests is served by one rollout of the
latest state), computes its :class:`Redraw` and hands it to the send thread through a one-slot
outbox: a redraw not sent yet is replaced by a newer one (only the newest is drawn), and the
next rollout starts while the previous arrays are being sent.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from maple.errors import MapleError
from maple.scene.types import Scene
from workbench import views
from workbench.sample_view import SampleView

log = logging.getLogger(__name__)


@dataclass
class Redraw:
    """One computed redraw waiting for the send thread: the traces of one state and the
    arrays that show them. ``t_request`` is the ``perf_counter`` of the oldest request it
    serves; ``map_lines`` is None when the map need not be sent again (``map_key`` drawn)."""

    t_request: float
    t_computed: float
    rollout_ms: float
    arrays_ms: float
    scene: Scene
    t: int
    traces: dict[str, Any]
    views: dict[str, SampleView]
    offsets: np.ndarray
    box: tuple[float, float, float, float]
    map_key: tuple
    map_lines: dict[str, tuple[np.ndarray, np.ndarray]] | None
    titles: list[tuple[str, tuple[float, float, float]]]
    step: int
    selected: str | None
    frame: list[views.CopyDrawables]
    rows: list[dict[str, Any]]
    series: dict[str, Any] = field(default_factory=dict)
    diagnostics: dict[str, Any] = field(default_factory=dict)
    """:func:`workbench.diagnostics.diagnostic_series` of ``views`` (empty: the Compare tab
    computes it when it shows the redraw)."""


class RerunPipeline:
    """``compute(t_request) -> Redraw | None`` runs on the worker, ``send(redraw)`` on the send
    thread; a :class:`MapleError` of either is shown with ``error(text)``, any other exception
    logged and shown (a bug must not kill the thread). ``computes`` counts the redraws the
    worker made (some replaced in the outbox before they were sent)."""

    def __init__(self, compute: Callable[[float], Redraw | None],
                 send: Callable[[Redraw], None], error: Callable[[str], None], name: str = ""):
        self.compute, self.send, self.error, self.name = compute, send, error, name
        self.wake = threading.Condition(threading.Lock())
        self.pending: float | None = None  # perf_counter of the oldest unserved request
        self.outbox_ready = threading.Condition(threading.Lock())
        self.outbox: Redraw | None = None  # computed, not sent yet (only the newest is kept)
        self.running = True
        self._computing = self._sending = False  # set under wake / outbox_ready
        self.computes = 0

    def start(self) -> None:
        threading.Thread(target=self._work, name=f"rerun-{self.name}", daemon=True).start()
        threading.Thread(target=self._send_loop, name=f"send-{self.name}",
                         daemon=True).start()

    def stop(self) -> None:
        self.running = False
        with self.wake:
            self.wake.notify_all()
        with self.outbox_ready:
            self.outbox_ready.notify_all()

    def request(self) -> None:
        with self.wake:
            if self.pending is None:
                self.pending = time.perf_counter()
            self.wake.notify_all()

    def _guard(self, fn: Callable[[], Any], what: str) -> None:
        try:
            fn()
        except MapleError as err:
            self.error(str(err))
        except Exception as err:  # a bug must not kill the thread: show it, log it
            log.exception("%s failed", what)
            self.error(f"internal error: {err!r}")

    def _work(self) -> None:
        while True:
            with self.wake:
                while self.running and self.pending is None:
                    self.wake.wait()
                if not self.running:
                    return
                t0, self.pending = self.pending, None
                self._computing = True
            try:
                self._guard(lambda t0=t0: self._compute_and_post(t0), "rerun")
            finally:
                self._computing = False

    def _compute_and_post(self, t0: float) -> None:
        job = self.compute(t0)
        if job is not None:
            self._post(job)
            self.computes += 1

    def _post(self, job: Redraw) -> None:
        with self.outbox_ready:
            old = self.outbox
            if old is not None:  # not sent yet: the newer state replaces it
                job.t_request = min(job.t_request, old.t_request)
                if job.map_lines is None and old.map_key == job.map_key:
                    job.map_lines = old.map_lines
            self.outbox = job
            self.outbox_ready.notify_all()

    def _send_loop(self) -> None:
        while True:
            with self.outbox_ready:
                while self.running and self.outbox is None:
                    self.outbox_ready.wait()
                if not self.running:
                    return
                job, self.outbox = self.outbox, None
                self._sending = True
            try:
                self._guard(lambda job=job: self.send(job), "redraw")
            finally:
                self._sending = False

    def idle(self) -> bool:
        """Nothing requested, being computed, waiting to be sent or being sent."""
        with self.wake:
            if self.pending is not None or self._computing:
                return False
        with self.outbox_ready:
            return self.outbox is None and not self._sending


__all__ = ["Redraw", "RerunPipeline"]
