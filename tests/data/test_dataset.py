"""Dataset over scene windows, collate / Batch, DataLoader with and without workers."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from maple.data.config import SampleConfig
from maple.data.dataset import Batch, SceneWindowDataset, collate
from maple.data.samples import make_sample
from maple.errors import MapleInputError, SceneFormatError
from maple.scene.io import save_scene
from tests.helpers import tiny_scene

SMALL = SampleConfig(raster_size=32, raster_resolution=2.0, max_background=8,
                     max_map_segments=16, max_detections=8)


def _scenes():
    a, b = tiny_scene(), tiny_scene(num_agents=6)
    b.meta.scene_id = "tiny-b"
    return [a, b]


def test_dataset_over_scenes():
    ds = SceneWindowDataset(_scenes(), SMALL, window_step=4)
    assert len(ds) == 8  # 16 windows per scene (t = 15..30), every fourth
    s = ds[3].validate()
    assert s.raster.shape == (4, 10, 32, 32) and s.agent_mask.sum() == 4
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_random_rate_is_seeded_per_item():
    ds = SceneWindowDataset(_scenes(), SampleConfig(render_raster=False), random_rate=True,
                            seed=3)
    strides = [ds[i].stride for i in range(len(ds))]
    assert set(strides) <= {1, 2, 5} and len(set(strides)) > 1  # 7, 10, 20 do not fit
    assert strides == [ds[i].stride for i in range(len(ds))]
    ds.set_epoch(1)
    assert strides != [ds[i].stride for i in range(len(ds))]
    for i in range(len(ds)):
        ds[i].validate()


def test_collate_and_batch():
    ds = SceneWindowDataset(_scenes(), SMALL, window_step=4)
    b = collate([ds[0], ds[5]]).validate()
    assert isinstance(b, Batch) and b.batch_size == 2
    assert b.history.shape == (2, 17, 4, 5) and b.history.dtype == torch.float32
    assert b.future.shape == (2, 17, 9, 6, 5) and b.future_valid.dtype == torch.bool
    assert b.raster.shape == (2, 4, 10, 32, 32) and b.raster.dtype == torch.uint8
    assert b.ms.dtype == torch.int64 and b.origin.dtype == torch.float64
    assert b.scene_id == ["tiny", "tiny-b"] and b.agent_ids[1][:2] == ["ego", "a1"]
    assert b.reactive_slots == slice(1, 9) and b.background_slots == slice(9, 17)
    c = b.to("cpu").validate()
    assert torch.equal(c.rollout, b.rollout)
    b.rollout_valid[0, 10, 0] = True  # a valid padding slot is caught
    with pytest.raises(ValueError, match="padding"):
        b.validate()


def test_collate_rejects_mixed_configs():
    sc = tiny_scene()
    with pytest.raises(MapleInputError):
        collate([make_sample(sc, 20, SMALL), make_sample(sc, 20, SampleConfig())])
    with pytest.raises(MapleInputError):
        collate([])


@pytest.mark.parametrize("workers", [0, 2])
def test_dataloader(workers):
    ds = SceneWindowDataset(_scenes(), SMALL, window_step=4, random_rate=True)
    dl = DataLoader(ds, batch_size=3, shuffle=False, num_workers=workers, collate_fn=collate)
    batches = [b.validate() for b in dl]
    assert sum(b.batch_size for b in batches) == len(ds)
    ref = collate([ds[i] for i in range(3)])
    assert torch.equal(batches[0].rollout, ref.rollout)
    assert torch.equal(batches[0].stride, ref.stride)
    assert torch.equal(batches[0].raster, ref.raster)


def test_folder_of_scene_files(tmp_path):
    for sc in _scenes():
        save_scene(sc, tmp_path / f"{sc.meta.scene_id}.json")
    ds = SceneWindowDataset(tmp_path, SMALL, window_step=8)
    assert len(ds) == 4 and {s.meta.scene_id for s in ds.scenes} == {"tiny", "tiny-b"}
    ds[0].validate()


def test_bad_inputs(tmp_path):
    with pytest.raises(MapleInputError, match="no scene files"):
        SceneWindowDataset(tmp_path, SMALL)
    with pytest.raises(MapleInputError, match="no scenes"):
        SceneWindowDataset([], SMALL)
    with pytest.raises(MapleInputError, match="no window fits"):
        SceneWindowDataset([tiny_scene(num_steps=30)], SMALL)
    (tmp_path / "bad.json").write_text('{"schema": "maple.scene", "version": 1}')
    with pytest.raises(SceneFormatError, match="bad.json"):
        SceneWindowDataset(tmp_path, SMALL)
    with pytest.raises(SceneFormatError):
        SceneWindowDataset(tmp_path / "missing", SMALL)


def test_noise_is_reproducible_per_item():
    cfg = SampleConfig(render_raster=False, noise_position=1.0)
    ds = SceneWindowDataset(_scenes(), cfg)
    a, b = ds[2], ds[2]
    np.testing.assert_array_equal(a.perceived, b.perceived)
    assert not np.array_equal(a.perceived, a.dyn[:, 0])
    np.testing.assert_array_equal(a.dyn, b.dyn)
