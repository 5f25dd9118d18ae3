"""Issue 11, fault 3: inputs the paper does not give the model are off by default (and stay
available as options named privileged); and the behaviour -> planner mapping covers the pool."""

from __future__ import annotations

import dataclasses

import torch

from maple.model import ModelConfig
from maple.model.planner import default_planner
from maple.scene.types import AgentType, Behavior
from maple.train.trainer import upgrade_config
from tests.model.conftest import TINY_MODEL, tiny_model


def test_behaviour_is_not_an_input_by_default(tiny_batch):
    """An agent's intention is not observable: relabelling every agent's behaviour changes
    nothing, unless the privileged ``behavior_input`` is on."""
    other = dataclasses.replace(tiny_batch, behavior=(tiny_batch.behavior + 2) % 6)
    model = tiny_model().eval()
    assert model.agents.behavior_emb is None
    with torch.no_grad():
        a = model.encode(tiny_batch).queries
        b = model.encode(other).queries
    assert torch.equal(a, b)
    priv = tiny_model(ModelConfig(**{**TINY_MODEL.__dict__, "behavior_input": True})).eval()
    with torch.no_grad():
        a = priv.encode(tiny_batch).queries
        b = priv.encode(other).queries
    assert (a - b).abs().max() > 1e-3


def test_the_light_state_is_not_a_map_token_input_by_default(tiny_batch):
    """The traffic-state head predicts each lane's light: by default the map tokens do not
    carry it (the raster's light channels do), unless the privileged ``light_input`` is on."""
    light = tiny_batch.map_light.clone()
    light[:, :, 0] = (light[:, :, 0] + 1) % 4
    other = dataclasses.replace(tiny_batch, map_light=light)
    model = tiny_model().eval()
    with torch.no_grad():
        a = model.encode(tiny_batch).map_tokens
        b = model.encode(other).map_tokens
    assert torch.equal(a, b)
    priv = tiny_model(ModelConfig(**{**TINY_MODEL.__dict__, "light_input": True})).eval()
    with torch.no_grad():
        a = priv.encode(tiny_batch).map_tokens
        b = priv.encode(other).map_tokens
    assert (a - b).abs().max() > 1e-4


def test_every_planner_of_the_paper_pool_has_agents():
    """With N_P = 8, the six behaviour categories of cars and trucks take planners 1..6,
    cyclists 7 and pedestrians 8 (before: 7 and 8 never got an SFT gradient)."""
    beh = torch.tensor([int(b) for b in Behavior] * 2 + [0, 3, 0, 1])
    typ = torch.tensor([int(AgentType.CAR)] * 6 + [int(AgentType.TRUCK)] * 6
                       + [int(AgentType.CYCLIST), int(AgentType.CYCLIST),
                          int(AgentType.PEDESTRIAN), int(AgentType.STATIC)])
    pid = default_planner(beh, 8, typ)
    assert pid.tolist() == [1, 2, 3, 4, 5, 6] * 2 + [7, 7, 8, 8]
    assert set(pid.tolist()) == set(range(1, 9))
    # a real scene (behaviour unknown): cars, cyclists and pedestrians still differ
    unknown = default_planner(torch.zeros(3, dtype=torch.int64), 8,
                              torch.tensor([0, int(AgentType.CYCLIST),
                                            int(AgentType.PEDESTRIAN)]))
    assert unknown.tolist() == [1, 7, 8]
    # smaller pools: category modulo the pool size, as before
    assert default_planner(beh[:6], 4, typ[:6]).tolist() == [1, 2, 3, 4, 1, 2]


def test_checkpoints_from_before_the_options_keep_their_inputs():
    raw = {"model": {"d_model": 64}, "sample": {"horizon": 8}}
    up = upgrade_config(raw)
    assert up["model"]["behavior_input"] is True and up["model"]["light_input"] is True
    assert up["sample"]["route_source"] == "driven"
    assert "behavior_input" not in raw["model"]  # the input is left alone
    # a checkpoint that knew the first options but not the speed limits and the route anchor
    mid = {"model": {"behavior_input": False, "light_input": False},
           "sample": {"route_source": "lanes"}}
    up = upgrade_config(mid)
    assert up["model"]["speed_limit_input"] is False and up["model"]["ego_anchor"] == "cv"
    new = {"model": {"behavior_input": False, "light_input": False, "speed_limit_input": True,
                     "ego_anchor": "route"}, "sample": {"route_source": "lanes"}}
    assert upgrade_config(new) == new


def test_ego_history_current_hides_the_egos_past_only(tiny_batch):
    """``ego_history="current"``: the ego's token ignores its past frames and acceleration;
    other agents keep theirs."""
    hist = tiny_batch.history.clone()
    hist[:, :, :-1, 3] += 5.0  # every agent's past speeds
    per = tiny_batch.perceived.clone()
    per[:, :, 5] += 2.0  # and current accelerations
    other = dataclasses.replace(tiny_batch, history=hist, perceived=per)
    cur = tiny_model(ModelConfig(**{**TINY_MODEL.__dict__, "ego_history": "current"})).eval()
    full = tiny_model().eval()
    with torch.no_grad():
        a, b = cur.encode(tiny_batch).queries, cur.encode(other).queries
        fa, fb = full.encode(tiny_batch).queries, full.encode(other).queries
    assert torch.equal(a[:, 0], b[:, 0])
    m = tiny_batch.agent_mask[:, 1]
    assert (a[:, 1][m] - b[:, 1][m]).abs().max() > 1e-4
    assert (fa[:, 0] - fb[:, 0]).abs().max() > 1e-4
