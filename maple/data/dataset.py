"""A torch ``Dataset`` over scene windows, and batches of samples.

:class:`SceneWindowDataset` indexes every (scene, t) window that fits at the config's rate (every
``window_step``-th one). With ``random_rate`` each item draws its stride among
``config.rates_hz`` (rounded, see :mod:`maple.data.config`), uniformly over the strides whose
window fits at that t; the draw and the track-query noise use a generator seeded by ``(seed,
epoch, index)``, so an item is reproducible for a given epoch (``set_epoch``) and independent of
the worker that loads it.

Track-query noise (``SampleConfig.noise_position`` / ``noise_yaw`` / ``noise_speed``) perturbs
only ``perceived``, the state that initialises each agent's track query; targets stay exact.

:func:`collate` stacks samples into a :class:`Batch` (torch tensors, leading B axis); every
sample of one config has the same padded sizes, so stacking needs no further padding.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from maple.data.config import SampleConfig
from maple.data.samples import SAMPLE_FIELDS, Sample, make_sample, valid_windows
from maple.data.tokens import IGNORE_INDEX
from maple.errors import MapleInputError
from maple.scene.io import load_scene, scene_files
from maple.scene.types import Scene

_STR_FIELDS = ("scene_id", "scenario_type", "ability", "description")
_SCALAR_FIELDS = ("t", "stride", "waypoint_stride", "yaw")


@dataclass
class Batch:
    """Samples stacked along a leading batch axis B; every other axis as in :class:`Sample`.

    Axis order: (B, A, ...) agents (slot 0 ego, 1..N_R reactive, then background), H history
    frames, R = T + 1 rollout frames, W waypoints, M map tokens, P points, E edge pieces, Q route
    points, C raster channels, D detections. Shapes: ``agent_mask`` (B, A); ``history`` (B, A, H,
    5); ``rollout`` (B, A, R, 5); ``future`` (B, A, R, W, 5) with valid masks ``history_valid``
    (B, A, H), ``rollout_valid`` (B, A, R), ``future_valid`` (B, A, R, W); ``dyn`` (B, A, R, 6);
    ``ms``, ``ts`` (B, A, R) int64 (-100 where invalid, MS none = M); ``perceived`` (B, A, 6);
    ``route`` (B, Q, 2); ``ref_route`` (B, 1 + N_R, Q, 2); ``map_points`` (B, M, P, 2);
    ``map_light`` (B, M, R); ``map_speed_limit`` (B, M) and ``route_speed_limit`` (B, Q) m/s;
    ``ego_since_stop`` (B, 1) s;
    ``raster`` (B, H, C, n, n) uint8 (None without rasters);
    ``det_boxes`` (B, H, D, 6). Per-sample scalars (``t``, ``stride``, ``waypoint_stride`` int64,
    ``yaw`` float64) are (B,); ``origin`` (B, 2) float64; strings are lists of length B and
    ``agent_ids`` a (B, A) list of lists. Floats are float32 unless noted, masks bool, indices
    and categories int64.
    """

    scene_id: list[str]
    t: torch.Tensor
    stride: torch.Tensor
    waypoint_stride: torch.Tensor
    num_reactive: int
    origin: torch.Tensor
    yaw: torch.Tensor
    scenario_type: list[str]
    ability: list[str]
    description: list[str]
    history_steps: torch.Tensor
    rollout_steps: torch.Tensor
    agent_ids: list[list[str]]
    agent_index: torch.Tensor
    agent_mask: torch.Tensor
    types: torch.Tensor
    behavior: torch.Tensor
    planner: torch.Tensor
    size: torch.Tensor
    history: torch.Tensor
    history_valid: torch.Tensor
    rollout: torch.Tensor
    rollout_valid: torch.Tensor
    future: torch.Tensor
    future_valid: torch.Tensor
    dyn: torch.Tensor
    ms: torch.Tensor
    ts: torch.Tensor
    perceived: torch.Tensor
    history_poses: torch.Tensor
    commands: torch.Tensor
    route: torch.Tensor
    ref_route: torch.Tensor
    ref_route_mask: torch.Tensor
    map_points: torch.Tensor
    map_left: torch.Tensor
    map_right: torch.Tensor
    map_mask: torch.Tensor
    map_has_bounds: torch.Tensor
    map_intersection: torch.Tensor
    map_stop_sign: torch.Tensor
    map_in_raster: torch.Tensor
    map_lane_id: torch.Tensor
    map_type: torch.Tensor
    map_light: torch.Tensor
    map_speed_limit: torch.Tensor
    route_speed_limit: torch.Tensor
    ego_since_stop: torch.Tensor
    edge_points: torch.Tensor
    edge_mask: torch.Tensor
    raster: torch.Tensor | None = None
    det_boxes: torch.Tensor | None = None
    det_types: torch.Tensor | None = None
    det_slot: torch.Tensor | None = None
    det_mask: torch.Tensor | None = None

    @property
    def batch_size(self) -> int:
        return int(self.agent_mask.shape[0])

    @property
    def reactive_slots(self) -> slice:
        return slice(1, 1 + self.num_reactive)

    @property
    def background_slots(self) -> slice:
        return slice(1 + self.num_reactive, int(self.agent_mask.shape[1]))

    def to(self, device: torch.device | str, non_blocking: bool = False) -> Batch:
        """A copy with every tensor on ``device`` (strings and ints unchanged)."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.to(device, non_blocking=non_blocking) if torch.is_tensor(v) else v
        return Batch(**out)

    def pin_memory(self) -> Batch:
        """A copy with every tensor in page-locked memory (what a DataLoader's ``pin_memory``
        calls; copies to a GPU can then overlap with compute)."""
        return Batch(**{f.name: (getattr(self, f.name).pin_memory()
                                 if torch.is_tensor(getattr(self, f.name))
                                 else getattr(self, f.name)) for f in fields(self)})

    def validate(self) -> Batch:
        """Checks shapes, dtypes and mask consistency across the batch; raises ``ValueError``."""
        B, A = self.agent_mask.shape
        H, R = self.history_steps.shape[1], self.rollout_steps.shape[1]
        W = self.future.shape[3]
        M, P = self.map_points.shape[1:3]
        nc = 1 + self.num_reactive
        expect = {
            "t": (B,), "stride": (B,), "origin": (B, 2), "yaw": (B,), "types": (B, A),
            "size": (B, A, 2), "history": (B, A, H, 5), "history_valid": (B, A, H),
            "rollout": (B, A, R, 5), "rollout_valid": (B, A, R), "future": (B, A, R, W, 5),
            "future_valid": (B, A, R, W), "dyn": (B, A, R, 6), "ms": (B, A, R),
            "ts": (B, A, R), "perceived": (B, A, 6), "history_poses": (B, H, 3),
            "commands": (B, R), "ref_route": (B, nc, self.route.shape[1], 2),
            "ref_route_mask": (B, nc), "map_left": (B, M, P, 2), "map_right": (B, M, P, 2),
            "map_mask": (B, M), "map_light": (B, M, R), "map_type": (B, M),
        }
        for name, shape in expect.items():
            got = tuple(getattr(self, name).shape)
            _check(got == shape, f"{name}: shape {got}, expected {shape}")
        for name in ("agent_mask", "history_valid", "rollout_valid", "future_valid", "map_mask",
                     "ref_route_mask", "edge_mask"):
            _check(getattr(self, name).dtype == torch.bool, f"{name}: dtype must be bool")
        for name in ("history", "rollout", "future", "dyn", "perceived", "route", "ref_route",
                     "map_points", "size"):
            v = getattr(self, name)
            _check(v.dtype == torch.float32, f"{name}: dtype {v.dtype}, expected float32")
            _check(bool(torch.isfinite(v).all()), f"{name}: non-finite values")
        for name in ("types", "ms", "ts", "commands", "map_light", "agent_index"):
            v = getattr(self, name)
            _check(v.dtype == torch.int64, f"{name}: dtype {v.dtype}, expected int64")
        am = self.agent_mask
        _check(bool(am[:, 0].all()), "slot 0 (the ego) must be present in every sample")
        _check(not bool((self.rollout_valid & ~am[..., None]).any()), "valid padding slot")
        _check(not bool((self.history_valid & ~am[..., None]).any()), "valid padding slot")
        _check(bool(((self.ms == IGNORE_INDEX) == ~self.rollout_valid).all()), "ms mask")
        if self.raster is not None:
            _check(self.raster.dtype == torch.uint8, "raster: dtype must be uint8")
            _check(tuple(self.raster.shape[:2]) == (B, H), f"raster shape {self.raster.shape}")
            _check(self.det_mask is not None and self.det_mask.shape[:2] == (B, H), "det_mask")
        return self


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise ValueError(f"invalid Batch: {message}")


def collate(samples: Sequence[Sample]) -> Batch:
    """Stacks samples (of one config) into a :class:`Batch`."""
    if not samples:
        raise MapleInputError("cannot collate an empty list of samples", field="samples")
    out: dict = {}
    for name in SAMPLE_FIELDS:
        vals = [getattr(s, name) for s in samples]
        if name in _STR_FIELDS:
            out[name] = [str(v) for v in vals]
        elif name == "agent_ids":
            out[name] = [list(v) for v in vals]
        elif name == "num_reactive":
            if len(set(vals)) != 1:
                raise MapleInputError("samples disagree on num_reactive", field="num_reactive")
            out[name] = int(vals[0])
        elif name in _SCALAR_FIELDS:
            dtype = torch.float64 if name == "yaw" else torch.int64
            out[name] = torch.tensor(vals, dtype=dtype)
        elif all(v is None for v in vals):
            out[name] = None
        elif any(v is None for v in vals):
            raise MapleInputError("some samples have rasters and some do not", field=name)
        else:
            shapes = {v.shape for v in vals}
            if len(shapes) != 1:
                raise MapleInputError(f"samples of different configs: shapes {sorted(shapes)}",
                                      field=name)
            out[name] = torch.from_numpy(np.stack(vals))
    return Batch(**out)


class SceneWindowDataset(Dataset):
    """Samples of every window of a list of scenes or a folder of scene JSON files.

    ``scenes``: Scene objects, or a path (a folder of ``*.json`` / ``*.json.gz`` scene files or a
    single file, read with :func:`maple.scene.io.load_scene`; a bad file raises
    :class:`SceneFormatError` naming it). ``window_step``: keep every n-th valid t per scene.
    ``random_rate``: draw each item's stride among ``config.rates_hz`` (module docstring).
    ``extra``: ``(scene, window starts)`` pairs whose windows are added as they are (e.g. the
    recovery windows of :mod:`maple.data.recovery`), after every window of ``scenes``.
    """

    def __init__(self, scenes: Sequence[Scene] | str | Path, config: SampleConfig | None = None,
                 *, window_step: int = 1, random_rate: bool = False, seed: int = 0,
                 extra: Sequence[tuple[Scene, Sequence[int]]] = ()) -> None:
        self.config = config or SampleConfig()
        if window_step < 1:
            raise MapleInputError(f"window_step must be >= 1, got {window_step}",
                                  field="window_step")
        source = "<scenes>"
        if isinstance(scenes, str | Path):
            source = str(scenes)
            files = scene_files(scenes)
            if not files:
                raise MapleInputError("no scene files (*.json, *.json.gz) in this folder",
                                      source=scenes)
            scenes = [load_scene(f) for f in files]
        self.scenes: list[Scene] = list(scenes)
        if not self.scenes:
            raise MapleInputError("no scenes given", source=source)
        self.random_rate = random_rate
        self.seed = seed
        self.epoch = 0
        self.items: list[tuple[int, int]] = []
        for i, sc in enumerate(self.scenes):
            self.items += [(i, t) for t in valid_windows(sc, self.config)[::window_step]]
        self.num_base = len(self.scenes)
        self.window_step, self.attempts = window_step, [0] * len(self.scenes)
        self.num_extra = 0
        self._add_extra(extra)
        if not self.items:
            before, after = self.config.span()
            raise MapleInputError(
                f"no window fits: a window needs {before + after + 1} steps with the ego valid "
                f"throughout (longest scene: {max(s.num_steps for s in self.scenes)} steps)",
                source=source)

    def __len__(self) -> int:
        return len(self.items)

    def with_extra(self, extra: Sequence[tuple[Scene, Sequence[int]]]) -> SceneWindowDataset:
        """A dataset of this one's windows and, after them, ``extra``'s (the scenes are
        shared, not copied)."""
        out = SceneWindowDataset.__new__(SceneWindowDataset)
        out.__dict__.update(self.__dict__)
        out.scenes, out.items = list(self.scenes), list(self.items)
        out._add_extra(extra)
        return out

    def _add_extra(self, extra: Sequence[tuple[Scene, Sequence[int]]]) -> None:
        for sc, starts in extra:
            self.scenes.append(sc)
            fit = set(valid_windows(sc, self.config))
            add = [(len(self.scenes) - 1, int(t)) for t in starts if int(t) in fit]
            self.items += add
            self.num_extra += len(add)

    def set_epoch(self, epoch: int) -> None:
        """Changes the per-item random draws (stride, noise) for a new epoch."""
        self.epoch = int(epoch)

    def strides_at(self, scene: Scene, t: int) -> list[int]:
        """Strides among ``config.strides`` whose window fits at ``t``."""
        ego = scene.agents.valid[scene.ego_index]
        out = []
        for s in sorted(set(self.config.strides)):
            before, after = self.config.span(s)
            lo, hi = t - before, t + after
            if lo >= 0 and hi < scene.num_steps and ego[lo:hi + 1].all():
                out.append(s)
        return out

    def __getitem__(self, index: int) -> Sample:
        if not 0 <= index < len(self.items):
            raise IndexError(f"index {index} out of range for {len(self.items)} windows")
        si, t = self.items[index]
        scene = self.scenes[si]
        rng = np.random.default_rng([self.seed, self.epoch, index])
        stride = None
        if self.random_rate:
            options = self.strides_at(scene, t) or [self.config.stride]
            stride = int(options[int(rng.integers(len(options)))])
        return make_sample(scene, t, self.config, rng=rng, stride=stride)
