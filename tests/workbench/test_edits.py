"""Scene edits: every edit kind, its validation errors, undo / reset, saving inside a root."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from maple.errors import MapleInputError
from maple.scene.io import load_scene
from maple.scene.types import YAW, AgentType, Behavior, Role
from tests.helpers import tiny_scene
from workbench.edits import (
    AddAgent,
    DeleteAgent,
    EditHistory,
    MoveAgent,
    SetBehavior,
    SetPlanner,
    SetRole,
    SetSize,
    SetSpeed,
    SetType,
    apply_edit,
    nearest_lane,
    save_scene_json,
)


@pytest.fixture
def scene():
    return tiny_scene(num_steps=21)


def test_move_is_rigid_and_input_untouched(scene):
    before = scene.agents.states.copy()
    out = apply_edit(scene, MoveAgent("a2", 30.0, 0.5, 0.1))
    np.testing.assert_array_equal(scene.agents.states, before)
    st = out.agents.states[2]
    np.testing.assert_allclose(st[0, :3], [30.0, 0.5, 0.1])
    # the logged straight eastbound track is rotated by 0.1 rad about the step-0 pose
    d = st[-1, :2] - st[0, :2]
    assert math.isclose(math.atan2(d[1], d[0]), 0.1, abs_tol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(d), 10.0 * 2.0)
    np.testing.assert_allclose(st[:, YAW], 0.1)
    assert out.meta.source == "edited"


def test_set_speed_constant_and_scale(scene):
    out = apply_edit(scene, SetSpeed("a1", speed=5.0))
    st = out.agents.states[1]
    np.testing.assert_allclose(st[:, 3], 5.0)
    np.testing.assert_allclose(st[:, 0], 12.0 + 5.0 * np.arange(21) * 0.1)
    same = apply_edit(scene, SetSpeed("a1", scale=1.0))
    np.testing.assert_allclose(same.agents.states, scene.agents.states, atol=1e-9)
    fast = apply_edit(scene, SetSpeed("a1", scale=2.0)).agents.states[1]
    np.testing.assert_allclose(fast[-1, 0] - fast[0, 0], 2 * 10.0 * 2.0)  # past the log's end
    np.testing.assert_allclose(fast[:, 3], 20.0)


@pytest.mark.parametrize("edit, column, value", [
    (SetType("a1", AgentType.TRUCK), "types", AgentType.TRUCK),
    (SetRole("a1", Role.BACKGROUND), "role", Role.BACKGROUND),
    (SetBehavior("a1", Behavior.AGGRESSIVE), "behavior", Behavior.AGGRESSIVE),
    (SetPlanner("a1", 2), "planner", 1),  # pool id 2 = behaviour planner index 1
])
def test_attribute_edits(scene, edit, column, value):
    out = apply_edit(scene, edit)
    assert getattr(out.agents, column)[1] == int(value)
    assert getattr(scene.agents, column)[1] != int(value)


def test_set_size(scene):
    out = apply_edit(scene, SetSize("a1", 5.0, 2.2))
    assert (out.agents.length[1], out.agents.width[1]) == (5.0, 2.2)


def test_add_on_lane_and_delete(scene):
    out = apply_edit(scene, AddAgent(lane_id=1, arc_length=100.0, speed=8.0, agent_id="n"))
    assert out.agents.ids[-1] == "n" and out.agents.num_agents == 5
    st = out.agents.states[-1]
    np.testing.assert_allclose(st[0, :3], [50.0, 3.5, 0.0], atol=1e-9)
    np.testing.assert_allclose(st[-1, 0], 50.0 + 8.0 * 2.0)
    assert out.agents.role[-1] == Role.REACTIVE
    auto = apply_edit(out, AddAgent(lane_id=0, arc_length=120.0))
    assert auto.agents.ids[-1] == "new_0"
    gone = apply_edit(out, DeleteAgent("a1"))
    assert "a1" not in gone.agents.ids and gone.agents.ids[gone.ego_index] == "ego"


@pytest.mark.parametrize("edit, field", [
    (SetSize("a1", -1.0, 2.0), "agents[a1].length"),
    (SetSize("a1", 4.0, math.nan), "agents[a1].width"),
    (SetSpeed("a1", speed=-2.0), "agents[a1].speed"),
    (SetSpeed("a1", speed=math.inf), "agents[a1].speed"),
    (SetSpeed("a1", scale=-1.0), "agents[a1].speed_scale"),
    (SetSpeed("a1"), "agents[a1].speed"),
    (MoveAgent("a1", math.nan, 0.0, 0.0), "agents[a1].x"),
    (MoveAgent("nobody", 0.0, 0.0, 0.0), "agents[nobody].id"),
    (DeleteAgent("ego"), "agents[ego].id"),
    (SetRole("ego", Role.BACKGROUND), "agents[ego].role"),
    (SetPlanner("a1", -3), "agents[a1].planner"),
    (MoveAgent("a1", 40.0, 30.0, 0.0), "agents[a1].position"),  # off the map
    (MoveAgent("a1", 1.0, 0.5, 0.0), "agents[a1].position"),  # onto the ego
    (SetSize("a1", 50.0, 2.0), "agents[a1].position"),  # grows into a3
    (AddAgent(lane_id=7, arc_length=10.0, agent_id="n"), "agents[n].lane_id"),
    (AddAgent(lane_id=0, arc_length=500.0, agent_id="n"), "agents[n].arc_length"),
    (AddAgent(lane_id=0, arc_length=50.0, agent_id="n"), "agents[n].position"),  # on the ego
    (AddAgent(lane_id=0, arc_length=90.0, agent_id="a1"), "agents[a1].id"),
])
def test_invalid_edits(scene, edit, field):
    with pytest.raises(MapleInputError) as err:
        apply_edit(scene, edit)
    assert err.value.field == field
    assert field in str(err.value)


def test_history_undo_reset(scene):
    h = EditHistory(scene)
    h.apply(SetSize("a1", 5.0, 2.0))
    h.apply(DeleteAgent("a3"))
    with pytest.raises(MapleInputError):
        h.apply(DeleteAgent("ego"))
    assert len(h.edits) == 2 and h.current.agents.num_agents == 3
    assert h.undo().agents.num_agents == 4
    assert h.current.agents.length[1] == 5.0
    assert h.reset() is scene and h.current is scene and not h.can_undo
    assert h.undo() is scene


def test_save_inside_root_only(scene, tmp_path):
    root = tmp_path / "scenes"
    out = save_scene_json(apply_edit(scene, SetSize("a1", 5.0, 2.0)), "sub/edited.json", root)
    assert out == (root / "sub" / "edited.json").resolve()
    assert load_scene(out).agents.length[1] == 5.0
    for bad in ("../escape.json", str(tmp_path / "abs.json"), "a/../../x.json", ".", "x.txt"):
        with pytest.raises(MapleInputError) as err:
            save_scene_json(scene, bad, root)
        assert err.value.field == "path"
    assert not (tmp_path / "escape.json").exists() and not (tmp_path / "abs.json").exists()


def test_nearest_lane_projects_onto_the_centerlines(scene):
    """The page's map click: the lane nearest to a point, the arc length along it, the
    distance; a lane picked that way takes an added agent."""
    assert nearest_lane(scene, (12.0, 3.1)) == (1, pytest.approx(62.0), pytest.approx(0.4))
    lane, arc, dist = nearest_lane(scene, (-60.0, -1.0))  # before lane 0's start
    assert (lane, arc) == (0, 0.0) and dist == pytest.approx(math.hypot(10.0, 1.0))
    lane, arc, _ = nearest_lane(scene, (-45.0, 0.5))
    out = apply_edit(scene, AddAgent(lane, arc, speed=3.0))
    np.testing.assert_allclose(out.agents.states[-1, 0, :2], [-45.0, 0.0], atol=1e-9)
    assert nearest_lane(scene.replace(map=dataclasses.replace(scene.map, lanes=[])),
                        (0.0, 0.0)) is None
