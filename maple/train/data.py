"""Training data: scene sets from the built-in generator or a folder, and the deterministic
batch stream every stage reads.

The stream is an endless sequence of epochs; epoch ``e`` visits the dataset in the order of a
permutation seeded by ``(seed, e)``. Global batch ``k`` is positions ``k * B .. (k + 1) * B - 1``
of that sequence, so ``batches(start_step)`` restarts the very same stream from any step (exact
resume). Under ``torchrun`` rank ``r`` of ``W`` takes the contiguous ``r``-th share of every
global batch (the per-rank batch is ``B / W``), so W ranks together see exactly the samples one
process would see.

Samples are built (windows cut, BEV rasters drawn, collated) in ``workers`` DataLoader worker
processes ahead of the training step (``prefetch`` batches each), so the step does not wait on
them; ``workers=0`` builds them in the training process. Both give the same batches: an item
depends only on ``(seed, epoch, index)``.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from maple.data.config import SampleConfig
from maple.data.dataset import Batch, SceneWindowDataset, collate
from maple.data.recovery import DaggerConfig, RecoveryConfig, read_windows, recovery_windows
from maple.errors import MapleInputError
from maple.scene.generator import generate_scenes, list_scenario_types
from maple.train.distributed import DistInfo


@dataclass(frozen=True)
class DataConfig:
    """Where training and held-out scenes come from and how they are batched."""

    source: str = "generator"
    """'generator' (the built-in scenario generator) or a folder of scene files."""
    types: tuple[str, ...] = ()
    """Generator: scenario types to draw from (empty: all of them)."""
    scenes: int = 64
    """Generator: number of training scenes."""
    seed: int = 0
    """Generator: base seed of the training scenes; also seeds the batch order."""
    eval_source: str = "generator"
    """'generator' or a folder of held-out scene files."""
    eval_scenes: int = 16
    """Generator: number of held-out scenes."""
    eval_seed: int = 1_000_000
    """Generator: base seed of the held-out scenes (far from the training seeds)."""
    window_step: int = 2
    """Keep every n-th window start of each scene."""
    random_rate: bool = False
    """Draw each sample's rollout rate among sample.rates_hz."""
    batch_size: int = 8
    """Global batch size (split across ranks under torchrun)."""
    eval_batch_size: int = 16
    """Batch size of held-out evaluation."""
    workers: int = 1
    """Processes that generate scenes (0: one per CPU core)."""
    loader_workers: int = 1
    """DataLoader processes that build training batches ahead of the step (0: build them in
    the training process)."""
    prefetch: int = 2
    """Batches each loader worker builds ahead."""
    duration_s: float = 15.0
    """Generator: scene length in seconds."""
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    """Generator: recovery windows, the ego's state at a window start perturbed and the
    expert's drive from there as the target (:mod:`maple.data.recovery`; off by default)."""
    dagger: DaggerConfig = field(default_factory=DaggerConfig)
    """The DAgger stage's drives (``dagger.steps`` > 0): which training scenes, how many
    branch points per drive (:mod:`maple.eval.dagger`)."""
    extra_windows: tuple[str, ...] = ()
    """Folders of extra training windows (scene files and their ``windows.json``), e.g. the
    DAgger windows ``maple scenes dagger`` writes: added to the training set as they are."""

    def __post_init__(self) -> None:
        if self.scenes < 1 or self.eval_scenes < 0 or self.batch_size < 1:
            raise ValueError("scenes and batch_size must be >= 1, eval_scenes >= 0")
        if self.loader_workers < 0 or self.prefetch < 1:
            raise ValueError("loader_workers must be >= 0 and prefetch >= 1")
        unknown = set(self.types) - set(list_scenario_types())
        if unknown:
            raise ValueError(f"types: unknown scenario types {sorted(unknown)} "
                             f"(see `maple scenes types`)")


def load_scenes(source: str, n: int, seed: int, cfg: DataConfig,
                with_attempts: bool = False) -> list:
    """Scenes of a source: generated (``n`` from ``seed``) or read from a folder;
    ``with_attempts``: ``(scene, attempt)`` pairs, the generator's draw each scene came from
    (0 for scenes read from files)."""
    if source == "generator":
        import os

        workers = cfg.workers if cfg.workers > 0 else (os.cpu_count() or 1)
        out = list(generate_scenes(list(cfg.types) or None, n, seed, workers=workers,
                                   duration_s=cfg.duration_s, with_report=True))
        return ([(sc, rep["attempts"] - 1) for sc, rep in out] if with_attempts
                else [sc for sc, _ in out])
    path = Path(source)
    if not path.exists():
        raise MapleInputError("no such scene folder", source=path, field="data.source")
    scenes = list(SceneWindowDataset(path, SampleConfig()).scenes)
    return [(sc, 0) for sc in scenes] if with_attempts else scenes


def build_datasets(cfg: DataConfig, sample: SampleConfig
                   ) -> tuple[SceneWindowDataset, SceneWindowDataset | None]:
    """The training and held-out window datasets (the training set with its recovery
    windows, :mod:`maple.data.recovery`, when ``cfg.recovery.per_scene`` > 0, and the windows
    of ``cfg.extra_windows``, e.g. DAgger's, :mod:`maple.eval.dagger`)."""
    pairs = load_scenes(cfg.source, cfg.scenes, cfg.seed, cfg, with_attempts=True)
    scenes = [sc for sc, _ in pairs]
    extra = []
    if cfg.recovery.per_scene > 0 and cfg.source == "generator":
        extra = recovery_windows(scenes, [a for _, a in pairs], cfg.recovery, sample,
                                 seed=cfg.seed, window_step=cfg.window_step,
                                 duration_s=cfg.duration_s)
    for folder in cfg.extra_windows:
        extra = extra + read_windows(folder, field="data.extra_windows")
    train = SceneWindowDataset(scenes, sample, window_step=cfg.window_step,
                               random_rate=cfg.random_rate, seed=cfg.seed, extra=extra)
    train.attempts = [a for _, a in pairs]  # the generator's draw of each scene (DAgger)
    held = None
    if cfg.eval_scenes > 0 or cfg.eval_source != "generator":
        held = SceneWindowDataset(load_scenes(cfg.eval_source, cfg.eval_scenes, cfg.eval_seed,
                                              cfg), sample, window_step=cfg.window_step)
    return train, held


def global_batch_indices(n: int, batch_size: int, step: int, seed: int
                         ) -> list[tuple[int, int]]:
    """``(epoch, index)`` of the samples of global batch ``step`` (module docstring)."""
    out = []
    perms: dict[int, np.ndarray] = {}
    for p in range(step * batch_size, (step + 1) * batch_size):
        e, o = divmod(p, n)
        if e not in perms:
            perms[e] = np.random.default_rng([seed, e]).permutation(n)
        out.append((e, int(perms[e][o])))
    return out


class _EpochItems(Dataset):
    """``ds`` indexed by ``(epoch, index)`` pairs (what a loader worker builds)."""

    def __init__(self, ds: SceneWindowDataset):
        self.ds = ds

    def __len__(self) -> int:
        return len(self.ds)

    def __getitem__(self, key: tuple[int, int]):
        e, i = key
        self.ds.set_epoch(e)
        return self.ds[i]


class _StepBatches:
    """The ``(epoch, index)`` lists of this rank's batches from ``start_step`` on (endless)."""

    def __init__(self, n: int, batch_size: int, seed: int, start_step: int, repeat: int,
                 rank: int, local: int):
        self.n, self.batch_size, self.seed = n, batch_size, seed
        self.start, self.repeat, self.rank, self.local = start_step, repeat, rank, local

    def __iter__(self) -> Iterator[list[tuple[int, int]]]:
        step = self.start
        r, k = self.rank, self.local
        while True:
            picks = global_batch_indices(self.n, self.batch_size, step // self.repeat, self.seed)
            yield picks[r * k:(r + 1) * k]
            step += 1


def _worker_init(_: int) -> None:
    torch.set_num_threads(1)  # numpy work; leave the cores to the training step


def batch_stream(ds: SceneWindowDataset, batch_size: int, seed: int,
                 dist: DistInfo | None = None, repeat: int = 1, workers: int = 0,
                 prefetch: int = 2, pin_memory: bool = False):
    """A ``batches(start_step)`` factory for :func:`maple.train.loop.run_loop`; each global
    batch is yielded ``repeat`` times in a row (GRPO inner iterations). ``workers`` > 0
    builds the batches in that many DataLoader processes, ``prefetch`` batches ahead each
    (the same batches as in-process; module docstring); ``pin_memory``: page-locked batches
    for fast copies to a GPU. Close the iterator (or let it go) to stop the workers."""
    dist = dist or DistInfo()
    W, r = dist.world_size, dist.rank
    if batch_size % W:
        raise MapleInputError(f"batch size {batch_size} is not divisible by the {W} ranks",
                              field="data.batch_size")
    local = batch_size // W
    items = _EpochItems(ds)

    def in_process(start_step: int) -> Iterator[Batch]:
        for picks in _StepBatches(len(ds), batch_size, seed, start_step, repeat, r, local):
            yield collate([items[key] for key in picks])

    def loaded(start_step: int) -> Iterator[Batch]:
        sampler = _StepBatches(len(ds), batch_size, seed, start_step, repeat, r, local)
        loader = DataLoader(items, batch_sampler=sampler, num_workers=workers,
                            collate_fn=collate, prefetch_factor=prefetch,
                            worker_init_fn=_worker_init, persistent_workers=False,
                            pin_memory=pin_memory,
                            # its own generator: the loader's worker seed must not draw from
                            # the global RNG, which the step's sampling uses (and a resumed
                            # run restores at the checkpoint, after the loader starts)
                            generator=torch.Generator().manual_seed(seed))
        it = iter(loader)
        try:
            yield from it
        finally:
            del it  # the last reference: the loader's iterator stops its workers now

    return loaded if workers > 0 else in_process


def eval_batches(ds: SceneWindowDataset, batch_size: int, limit: int | None = None
                 ) -> Iterator[Batch]:
    """Held-out batches in dataset order (at most ``limit`` samples)."""
    n = len(ds) if limit is None else min(limit, len(ds))
    for s in range(0, n, batch_size):
        yield collate([ds[i] for i in range(s, min(n, s + batch_size))])
