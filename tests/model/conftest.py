"""Tiny configs, scenes and batches shared by the model and rollout tests."""

from __future__ import annotations

import pytest
import torch

from maple.data.config import SampleConfig
from maple.data.dataset import SceneWindowDataset, collate
from maple.model import MapleModel, ModelConfig
from maple.scene.generator import generate_scene

TINY_DATA = SampleConfig(num_reactive=3, max_background=6, max_map_segments=12,
                         segment_points=8, route_points=16, raster_size=32,
                         raster_resolution=2.0, max_detections=8, horizon=4)
TINY_MODEL = ModelConfig(d_model=32, n_layers=2, n_heads=2, image_tokens=4,
                         raster_widths=(8,), det_queries=4, map_queries=4, text_tokens=8,
                         text_hash_buckets=16, num_planners=4, latent_dim=8, gru_hidden=16)
QWEN_TINY = ModelConfig(**{**TINY_MODEL.__dict__, "backbone": "qwen2", "qwen_preset": "tiny"})


def tiny_model(cfg: ModelConfig = TINY_MODEL, data: SampleConfig = TINY_DATA,
               seed: int = 0) -> MapleModel:
    torch.manual_seed(seed)
    return MapleModel(cfg, data)


@pytest.fixture(scope="session")
def tiny_scenes():
    return [generate_scene("HighwayCutIn", 3), generate_scene("SignalizedJunctionLeftTurn", 4)]


@pytest.fixture(scope="session")
def tiny_batch(tiny_scenes):
    ds = SceneWindowDataset(tiny_scenes, TINY_DATA)
    idx = [0, len(ds) // 3, len(ds) // 2, len(ds) - 1]
    return collate([ds[i] for i in idx]).validate()
