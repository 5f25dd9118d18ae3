"""A browser tab's GUI actions, run one at a time in click order by one worker thread.

viser runs every callback on a shared thread pool: 200 clicks on "Generate" were 200 scene
generations and rollouts competing for two cores (a new tab then waited 20 s). A tab's button
callbacks only :meth:`ActionQueue.submit` here. An action submitted with a ``key`` replaces the
pending one of that key (not started yet), which moves to the end of the queue: the burst runs
the action once more after the one in progress, with the widgets' values of the last click (the
actions read the widgets when they run). Actions without a key (undo, delete: each click counts)
are queued as they come. At most ``limit`` actions wait per tab; a click beyond that is refused
(``submit`` returns False) and the tab is told.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Hashable
from itertools import count

log = logging.getLogger(__name__)

DEFAULT_LIMIT = 16


class ActionQueue:
    """One tab's queue (see the module docstring). ``run`` calls an action and reports its
    errors (it must not raise). Counters for tests: ``submitted``, ``coalesced`` (replaced
    before they ran), ``refused``, ``ran``."""

    def __init__(self, run: Callable[[Callable[[], None]], None], *, limit: int = DEFAULT_LIMIT,
                 name: str = "actions"):
        if limit < 1:
            raise ValueError(f"limit must be >= 1, got {limit}")
        self._run, self.limit = run, int(limit)
        self._pending: dict[Hashable, Callable[[], None]] = {}  # in submission order
        self._fresh = count()  # keys of the actions that are not coalesced
        self._cond = threading.Condition()
        self._busy = False
        self._running = True
        self.submitted = self.coalesced = self.refused = self.ran = 0
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def submit(self, action: Callable[[], None], key: Hashable | None = None) -> bool:
        """Queue ``action`` (coalesced with the pending one of ``key``); False: refused (the
        queue is full or stopped)."""
        with self._cond:
            if not self._running:
                return False
            k = ("fresh", next(self._fresh)) if key is None else ("key", key)
            if k in self._pending:
                del self._pending[k]  # the newer click replaces it, at the end
                self.coalesced += 1
            elif len(self._pending) >= self.limit:
                self.refused += 1
                return False
            self._pending[k] = action
            self.submitted += 1
            self._cond.notify_all()
            return True

    def _loop(self) -> None:
        while True:
            with self._cond:
                while self._running and not self._pending:
                    self._cond.wait()
                if not self._running:
                    return
                k = next(iter(self._pending))
                action = self._pending.pop(k)
                self._busy = True
            try:
                self._run(action)
            except Exception:  # run reports errors; a bug there must not stop the tab
                log.exception("action failed")
            finally:
                with self._cond:
                    self._busy = False
                    self.ran += 1
                    self._cond.notify_all()

    def pending(self) -> int:
        with self._cond:
            return len(self._pending)

    def idle(self) -> bool:
        """Nothing waiting or running."""
        with self._cond:
            return not self._pending and not self._busy

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Blocks until :meth:`idle` (False on timeout)."""
        with self._cond:
            return self._cond.wait_for(lambda: not self._pending and not self._busy, timeout)

    def stop(self) -> None:
        """Drop the waiting actions and end the worker (after the action in progress)."""
        with self._cond:
            self._running = False
            self._pending.clear()
            self._cond.notify_all()


__all__ = ["ActionQueue", "DEFAULT_LIMIT"]
