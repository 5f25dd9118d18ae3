"""CommonRoad importer against an independent parse of the XML (ElementTree here), the goal
region in closed loop, and a solution file written and read back with commonroad-io."""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"
XML = REAL / "commonroad" / "USA_Peach-4_8_T-1.xml"
BIN = Path(sys.executable).parent

pytestmark = [
    pytest.mark.skipif(not XML.is_file(), reason=f"CommonRoad sample not found under {REAL}"),
    pytest.mark.filterwarnings("ignore::DeprecationWarning"),
]
commonroad = pytest.importorskip("commonroad", reason="the commonroad extra is not installed")

from maple.data.commonroad import EGO_LENGTH, load_commonroad, write_solution  # noqa: E402
from maple.scene import io  # noqa: E402
from maple.scene.types import AgentType, LightState  # noqa: E402


def _pts(el):
    return np.array([[float(p.find("x").text), float(p.find("y").text)]
                     for p in el.findall("point")])


@pytest.fixture(scope="module")
def root():
    return ET.parse(XML).getroot()


@pytest.fixture(scope="module")
def scene():
    return load_commonroad(XML)


def test_facts_match_an_independent_parse(scene, root):
    lanelets = root.findall("lanelet")
    assert len(scene.map.lanes) == len(lanelets) == 79
    by_id = {ln.id: ln for ln in scene.map.lanes}
    for el in lanelets:
        ln = by_id[int(el.get("id"))]
        left, right = _pts(el.find("leftBound")), _pts(el.find("rightBound"))
        np.testing.assert_allclose(ln.left_boundary, left)
        np.testing.assert_allclose(ln.right_boundary, right)
        np.testing.assert_allclose(ln.centerline[[0, -1]], ((left + right) / 2)[[0, -1]],
                                   atol=1e-6)
        assert ln.successors == sorted(int(s.get("ref")) for s in el.findall("successor"))
        adj = el.find("adjacentRight")
        same = adj is not None and adj.get("drivingDir") == "same"
        assert ln.right_neighbor == (int(adj.get("ref")) if same else None)
    # speed limits from the max-speed signs (R2-1, m/s in the file)
    signs = {int(s.get("id")): s for s in root.findall("trafficSign")}
    el = lanelets[0]
    sign = signs[int(el.find("trafficSignRef").get("ref"))]
    value = float(sign.find("trafficSignElement").find("additionalValue").text)
    assert by_id[int(el.get("id"))].speed_limit == pytest.approx(value)
    assert len(scene.map.traffic_lights) == len(root.findall("trafficLight")) == 4
    lights_on = {int(r.get("ref")) for el in lanelets for r in el.findall("trafficLightRef")}
    assert {tl.id for tl in scene.map.traffic_lights} == lights_on
    assert all(set(tl.states.tolist()) <= {int(s) for s in LightState}
               for tl in scene.map.traffic_lights)
    # obstacles: ids, sizes, initial states and trajectory lengths
    obst = root.findall("dynamicObstacle")
    ag = scene.agents
    assert ag.num_agents == len(obst) + 1 and ag.types[0] == AgentType.CAR
    for o in obst:
        a = ag.ids.index(o.get("id"))
        rect = o.find("shape").find("rectangle")
        assert ag.length[a] == pytest.approx(float(rect.find("length").text))
        assert ag.width[a] == pytest.approx(float(rect.find("width").text))
        ini = o.find("initialState")
        np.testing.assert_allclose(ag.states[a, 0, :2], _pts(ini.find("position"))[0])
        assert ag.states[a, 0, 3] == pytest.approx(float(ini.find("velocity/exact").text))
        n = len(o.findall("trajectory/state"))
        assert ag.valid[a].sum() == n + 1
    # the ego: the planning problem's initial state, valid at step 0 only; the goal
    pp = root.find("planningProblem")
    ini = pp.find("initialState")
    np.testing.assert_allclose(ag.states[0, 0, :2], _pts(ini.find("position"))[0])
    assert ag.states[0, 0, 2] == pytest.approx(float(ini.find("orientation/exact").text))
    assert ag.valid[0].tolist() == [True] + [False] * (scene.num_steps - 1)
    assert ag.length[0] == EGO_LENGTH
    g = pp.find("goalState")
    assert scene.goal.problem_id == int(pp.get("id"))
    assert scene.goal.step_start == int(g.find("time/intervalStart").text) == 52
    assert sorted(scene.goal.lane_ids) == sorted(int(r.get("ref"))
                                                 for r in g.findall("position/lanelet"))
    assert len(scene.goal.polygons) == 4
    # the route: from the ego's lanelet into the goal lanelets, the left turn
    assert scene.route_lanes[-1] in scene.goal.lane_ids
    assert np.hypot(*(scene.route[0] - ag.states[0, 0, :2])) < 3.0
    assert io.dumps(io.loads(io.dumps(scene))) == io.dumps(scene)
    from maple.scene.summary import format_summary, scene_summary

    assert "planning problem 603" in format_summary(scene_summary(scene))


def test_closed_loop_and_solution_file_round_trip(tmp_path):
    """Import, evaluate with the expert writing solution files, read them back with
    commonroad-io's solution reader: the trajectory is the one the simulator drove."""
    from commonroad.common.solution import CommonRoadSolutionReader

    scenes = tmp_path / "scenes"
    r = subprocess.run([str(BIN / "maple"), "scenes", "import", "--format", "commonroad",
                        str(XML.parent), "--out", str(scenes)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    sol = tmp_path / "sol"
    ev = tmp_path / "ev"
    r = subprocess.run([str(BIN / "maple"), "eval", "--policy", "expert", "--suite",
                        f"dir:{scenes}", "--out", str(ev), "--commonroad-solutions", str(sol)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    files = sorted(sol.iterdir())
    assert [f.name for f in files] == ["solution_KS2:JB1:USA_Peach-4_8_T-1:2020a.xml"]
    back = CommonRoadSolutionReader.open(str(files[0]))
    pps = back.planning_problem_solutions
    assert len(pps) == 1 and pps[0].planning_problem_id == 603
    states = pps[0].trajectory.state_list
    scene = io.load_scene(io.scene_files(scenes)[0])
    from maple.eval.sim import ExpertPolicy, run_route

    res = run_route(scene, ExpertPolicy())
    assert len(states) == len(res.x)
    np.testing.assert_allclose([s.position for s in states], np.stack([res.x, res.y], 1))
    np.testing.assert_allclose([s.velocity for s in states], res.speed)
    np.testing.assert_allclose([s.orientation for s in states], res.yaw)
    assert [s.time_step for s in states] == list(range(len(states)))


def test_write_solution_refuses_a_scene_without_a_planning_problem(tmp_path):
    from maple.errors import MapleInputError
    from maple.scene.generator import generate_scene

    sc = generate_scene("HighwayCutIn", 1)
    with pytest.raises(MapleInputError, match="not a CommonRoad planning problem"):
        write_solution(sc, np.zeros((3, 5)), np.zeros(3), tmp_path)


def test_bad_xml(tmp_path):
    from maple.errors import SceneFormatError

    p = tmp_path / "bad.xml"
    p.write_text(XML.read_text()[:20000])
    with pytest.raises(SceneFormatError, match="not a readable CommonRoad file") as e:
        load_commonroad(p)
    assert Path(e.value.source).name == "bad.xml"
    text = XML.read_text()
    i, j = text.index("<planningProblem"), text.index("</planningProblem>")
    p.write_text(text[:i] + text[j + len("</planningProblem>"):])
    with pytest.raises(SceneFormatError, match="no planning problem"):
        load_commonroad(p)


def test_missing_extra_names_it(tmp_path):
    code = ("import sys; sys.modules['commonroad'] = None\n"
            "from maple.data.commonroad import load_commonroad\n"
            "from maple.errors import MapleInputError\n"
            "try:\n    load_commonroad(sys.argv[1])\nexcept MapleInputError as e:\n"
            "    print('ERR', e)\n")
    r = subprocess.run([sys.executable, "-c", code, str(XML)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert "ERR" in r.stdout and "maple-workbench[commonroad]" in r.stdout
