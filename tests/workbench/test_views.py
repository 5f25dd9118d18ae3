"""Drawable arrays: map, lights, agent boxes, setup offsets, comparison table and series."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from maple.rollout import rollout
from maple.scene.types import LightState
from tests.helpers import tiny_scene
from tests.model.conftest import tiny_model
from workbench.rerun_log import sample_view
from workbench.views import (
    TABLE_REWARDS,
    agent_boxes,
    comparison_series,
    comparison_table,
    light_colors,
    map_arrays,
    scene_extent,
    setup_offsets,
)


def test_map_arrays_shapes():
    arrays = map_arrays(tiny_scene(num_steps=11))
    counts = {k: len(v) for k, v in arrays.items()}
    assert counts == {"centerlines": 2, "boundaries": 4, "road_edges": 2, "crosswalks": 1,
                      "stop_lines": 1}
    for strips in arrays.values():
        for a in strips:
            assert a.dtype == np.float32 and a.ndim == 2 and a.shape[1] == 3
            assert np.all(a[:, 2] == 0)
    assert arrays["centerlines"][0].shape == (21, 3)
    cw = arrays["crosswalks"][0]
    assert cw.shape == (5, 3) and np.array_equal(cw[0], cw[-1])
    assert arrays["stop_lines"][0].shape == (2, 3)


def test_light_colors_follow_state():
    scene = tiny_scene(num_steps=11)
    scene.map.traffic_lights[0].states[5:] = int(LightState.RED)
    pos, rgb = light_colors(scene, 0)
    assert pos.shape == (1, 3) and rgb.shape == (1, 3) and rgb.dtype == np.uint8
    np.testing.assert_allclose(pos[0], [140.0, -3.0, 0.0])
    red = light_colors(scene, 99)[1]  # clipped to the last step
    assert rgb[0, 1] > rgb[0, 0] and red[0, 0] > red[0, 1]


def test_setup_offsets():
    np.testing.assert_array_equal(setup_offsets(2, 100.0), [[0, 0], [100, 0]])
    four = setup_offsets(4, 50.0)
    assert four.shape == (4, 2) and len({tuple(r) for r in four}) == 4
    assert setup_offsets(3, 10.0).shape == (3, 2)
    for bad in (0, 5):
        with pytest.raises(ValueError):
            setup_offsets(bad, 1.0)
    assert scene_extent(tiny_scene(num_steps=3)) > 200.0


@pytest.fixture(scope="module")
def traces(wb_batch):
    model = tiny_model().eval()
    out = {}
    for name, pool_id in (("planner_1", 1), ("planner_3", 3)):
        override = torch.full((wb_batch.batch_size, wb_batch.num_reactive), pool_id)
        torch.manual_seed(0)
        with torch.no_grad():
            out[name] = rollout(model, wb_batch, planner_override=override).validate()
    return out


def test_agent_boxes(traces):
    view = sample_view(traces["planner_1"], 0)
    boxes = agent_boxes(view, 1)
    n = len(boxes["slots"])
    assert n >= 2 and boxes["ids"][0] == view.agent_ids[0]
    assert boxes["centers"].shape == (n, 3) and boxes["sizes"].shape == (n, 3)
    assert boxes["yaws"].shape == (n,) and boxes["rgb"].shape == (n, 3)
    assert boxes["roles"][0] == "ego" and len(boxes["labels"]) == n
    assert any("[planner_1]" in label for label in boxes["labels"])
    np.testing.assert_allclose(boxes["centers"][:, :2],
                               view.positions[0, 1, boxes["slots"]], atol=1e-3)


def test_comparison_table_differs_by_planner(traces):
    rows = comparison_table(traces)
    assert [r["setup"] for r in rows] == ["planner_1", "planner_3"]
    for r in rows:
        for key in ("collisions", "ego_collision", "min_ttc", "progress", "planners_used"):
            assert key in r
        for term in TABLE_REWARDS:
            assert math.isfinite(r[f"reward/{term}"])
        assert math.isfinite(r["progress"])
    assert all("planner_1" in p for p in rows[0]["planners"][1:])
    assert all("planner_3" in p for p in rows[1]["planners"][1:])
    assert rows[0]["planners"] != rows[1]["planners"]
    assert any(rows[0][f"reward/{t}"] != rows[1][f"reward/{t}"] for t in TABLE_REWARDS)


def test_comparison_series(traces):
    s = comparison_series(traces)
    R = traces["planner_1"].horizon + 1
    for name in traces:
        assert s["ttc_min"][name].shape == (R,) and s["ego_ttc"][name].shape == (R,)
        assert np.all(s["ttc_min"][name] <= 3.0)
        assert s["reward_step"][name].shape == (R - 1,)
        np.testing.assert_array_equal(s["frames"][name], np.arange(R))
