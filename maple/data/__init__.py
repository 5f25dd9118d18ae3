"""Data: scene windows -> samples (roles, state tokens, map tokens, BEV rasters) -> batches.

``Batch``, ``SceneWindowDataset`` and ``collate`` (which need torch) load on first use, so the
scene importers in this package do not pull in torch.
"""

from maple.data.config import RASTER_CHANNELS, SampleConfig, rate_to_stride
from maple.data.mapindex import MapIndex
from maple.data.raster import ego_to_pixel, pixel_to_ego
from maple.data.samples import Sample, make_sample, scene_cache, select_agents, valid_windows
from maple.data.tokens import IGNORE_INDEX, dyn_tokens, state_tokens

_LAZY = ("Batch", "SceneWindowDataset", "collate")


def __getattr__(name: str):
    if name in _LAZY:
        from maple.data import dataset

        return getattr(dataset, name)
    raise AttributeError(f"module 'maple.data' has no attribute {name!r}")


__all__ = [
    "IGNORE_INDEX", "RASTER_CHANNELS", "Batch", "MapIndex", "Sample", "SampleConfig",
    "SceneWindowDataset", "collate", "dyn_tokens", "ego_to_pixel", "make_sample",
    "pixel_to_ego", "rate_to_stride", "scene_cache", "select_agents", "state_tokens",
    "valid_windows",
]
