"""A tiny rollout trace with every field (GRPO groups, planner selection, rewards)."""

from __future__ import annotations

import pytest
import torch

from maple.data.dataset import SceneWindowDataset, collate
from maple.model.planner import OUTPUT_INIT_SCALE
from maple.rollout import rollout
from maple.scene.generator import generate_scene
from tests.model.conftest import TINY_DATA, tiny_model


@pytest.fixture(scope="session")
def wb_scenes():
    return [generate_scene("HighwayCutIn", 3), generate_scene("SignalizedJunctionLeftTurn", 4)]


@pytest.fixture(scope="session")
def wb_batch(wb_scenes):
    ds = SceneWindowDataset(wb_scenes, TINY_DATA)
    return collate([ds[0], ds[len(ds) - 1]]).validate()


@pytest.fixture(scope="session")
def wb_trace(wb_batch):
    torch.manual_seed(0)
    model = tiny_model().eval()
    with torch.no_grad():  # planners with the default init's wide random plans (collisions
        # happen), not the near-anchor start of training (maple.model.planner.OUTPUT_INIT_SCALE)
        model.planner_pool.outp.weight.div_(OUTPUT_INIT_SCALE)
        return rollout(model, wb_batch, policy="sample", group_size=2,
                       rewards=True, select_planners=True, ego_mode="scorer").validate()
