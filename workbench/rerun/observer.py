"""The training observer :class:`RerunObserver` (:mod:`maple.train.hooks`): rollout traces and
metrics of ``maple train --log-rerun`` to a :class:`~workbench.rerun.rollout_logger.RolloutLogger`.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from maple.train.hooks import BaseObserver, RunInfo, TraceInfo
from workbench.rerun.rollout_logger import RolloutLogger
from workbench.rerun.schema import part


class RerunObserver(BaseObserver):
    """Training observer (:mod:`maple.train.hooks`) writing ``<out_dir>/<run_id>.rrd``.

    Logs sample 0 (with all its GRPO group members) of every ``every``-th trace it is handed,
    the first one included, under the stage as prefix; the metrics of every log step
    (``loss/*`` to ``losses/``, the rest to ``metrics/``). Only rank ``rank_logs`` logs traces;
    all ranks share ``recording_id`` (default: derived from ``info.run_id``). Metrics arrive on
    rank 0 only: when another rank logs traces, rank 0 writes them to
    ``<run_id>.rank0.rrd`` with the same recording id (the viewer merges the two files).
    ``scenes``: scene id -> :class:`~maple.scene.types.Scene` (a mapping or a callable
    returning None when unknown) whose maps are logged the first time a scene's trace is;
    traces carry no map, so without it the recording has no map. ``sim_time``: add the
    ``sim_time`` timeline (None: for stages named ``eval*``). A file that exists already (a
    resumed run) is kept: the new one is ``<run_id>.<n>.rrd``.
    """

    def __init__(self, out_dir: str | Path = "recordings", every: int = 10, rank_logs: int = 0,
                 recording_id: str | None = None,
                 scenes: Mapping[str, Any] | Callable[[str], Any] | None = None,
                 sim_time: bool | None = None):
        if int(every) < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self.out_dir = Path(out_dir)
        self.every = int(every)
        self.rank_logs = int(rank_logs)
        self.recording_id = recording_id
        self.scenes = scenes
        self.sim_time = sim_time
        self.logger: RolloutLogger | None = None
        self.path: Path | None = None
        self._info: RunInfo | None = None
        self._seen = 0

    @staticmethod
    def derived_recording_id(run_id: str) -> str:
        """The recording id every rank derives from the run id."""
        digest = hashlib.sha1(run_id.encode()).hexdigest()[:16]
        return f"maple-{part(run_id)[:48]}-{digest}"

    def on_start(self, info: RunInfo) -> None:
        self.on_end()
        self._info = info
        self._seen = 0
        if info.rank == self.rank_logs:
            self._open("")

    def _open(self, suffix: str) -> RolloutLogger:
        info = self._info
        assert info is not None
        name = re.sub(r"[^\w.\-]+", "_", info.run_id) + suffix
        path = self.out_dir / f"{name}.rrd"
        n = 0
        while path.exists():
            n += 1
            path = self.out_dir / f"{name}.{n}.rrd"
        rid = self.recording_id or self.derived_recording_id(info.run_id)
        self.logger = RolloutLogger(path, recording_id=rid, blueprint=not suffix)
        self.path = path
        return self.logger

    def on_trace(self, trace: object, info: TraceInfo) -> None:
        if self.logger is None or self._info is None or self._info.rank != self.rank_logs:
            return
        n = self._seen
        self._seen += 1
        if n % self.every:
            return
        scene_id = str(trace.scene_id[0])  # type: ignore[attr-defined]
        scene = self._lookup(scene_id)
        if scene is not None:
            self.logger.log_map(scene)
        use_sim = info.stage.startswith("eval") if self.sim_time is None else self.sim_time
        prefix = re.sub(r"[^A-Za-z0-9_\-]", "_", info.stage) or None
        if prefix is not None and info.batch_index:
            prefix = f"{prefix}_b{info.batch_index}"
        self.logger.log_trace(trace, train_step=info.step, sample=0, prefix=prefix,
                              sim_time=0.0 if use_sim else None)

    def _lookup(self, scene_id: str) -> Any:
        if self.scenes is None:
            return None
        if callable(self.scenes):
            return self.scenes(scene_id)
        return self.scenes.get(scene_id)

    def on_metrics(self, step: int, stage: str, metrics: dict[str, float]) -> None:
        if self._info is None:
            return
        if self.logger is None:
            self._open(f".rank{self._info.rank}")
        assert self.logger is not None
        losses = {k: v for k, v in metrics.items() if k.startswith("loss")}
        rest = {k: v for k, v in metrics.items() if not k.startswith("loss")}
        self.logger.log_losses(step, losses)
        self.logger.log_metrics(step, rest)

    def on_end(self) -> None:
        if self.logger is not None:
            self.logger.close()
            self.logger = None


__all__ = ["RerunObserver"]
