"""Road layouts and the expert world built on them."""

from __future__ import annotations

import numpy as np
import pytest

from maple.scene import roads
from maple.scene.types import LightState
from maple.scene.world import build_world


def _lateral(a: np.ndarray, b: np.ndarray) -> float:
    """Signed offset of polyline b's midpoint to the left of polyline a."""
    t = a[-1] - a[0]
    t = t / np.linalg.norm(t)
    e = b[len(b) // 2] - a[len(a) // 2]
    return float(t[0] * e[1] - t[1] * e[0])


@pytest.mark.parametrize("n,n_opp", [(1, 0), (2, 1), (3, 2), (4, 4)])
def test_straight_road_lanes_and_neighbours(n, n_opp):
    lay = roads.straight_road(n, n_opp)
    m = lay.map
    assert len([h for h in lay.handles if h.startswith("fwd")]) == n
    assert len([h for h in lay.handles if h.startswith("opp")]) == n_opp
    for lane in m.lanes:
        assert np.allclose(np.linalg.norm(lane.left_boundary - lane.right_boundary, axis=1), 3.5)
        if lane.left_neighbor is not None:
            left = m.lane(lane.left_neighbor)
            assert _lateral(lane.centerline, left.centerline) == pytest.approx(3.5, abs=1e-6)
            assert left.right_neighbor == lane.id
        for s in lane.successors:
            assert np.allclose(m.lane(s).centerline[0], lane.centerline[-1])
            assert lane.id in m.lane(s).predecessors
    # lane 0 is the outer right lane: every other forward lane lies to its left
    f0 = m.lane(lay.handles["fwd0"][0]).centerline
    for k in range(1, n):
        assert _lateral(f0, m.lane(lay.handles[f"fwd{k}"][0]).centerline) > 0
    assert m.drivable_areas and m.road_edges


def test_highway_ramps_connect():
    lay = roads.highway(3)
    m = lay.map
    ramp_in, acc0, acc1 = lay.handles["onramp"]
    assert m.lane(ramp_in).successors == [acc0] and m.lane(acc0).successors == [acc1]
    assert m.lane(acc0).left_neighbor == lay.handles["main0"][2]
    assert not m.lane(acc1).successors  # the acceleration lane ends: merge by lane change
    w = build_world(m)
    assert w.dead_end[w.routes_from(ramp_in)[0]]
    taper_out, dec, ramp_out = lay.handles["offramp"]
    pred = m.lane(taper_out).predecessors[0]
    assert pred in lay.handles["main0"] and len(m.lane(pred).successors) == 2  # diverge
    assert not m.lane(ramp_out).successors


@pytest.mark.parametrize("arms,control", [("ENWS", "lights"), ("ENWS", "all_stop"),
                                          ("EWS", "minor_stop"), ("ENWS", "none")])
def test_junction_turn_lanes(arms, control):
    lay = roads.junction(arms, 2, 2, control)
    m = lay.map
    turns = [ln for ln in m.lanes if ln.is_intersection]
    assert turns and all(ln.predecessors and ln.successors for ln in turns)
    def bend(c: np.ndarray) -> float:
        a, b = c[1] - c[0], c[-1] - c[-2]
        return abs(a[0] * b[1] - a[1] * b[0])

    curved = [ln for ln in turns if bend(ln.centerline) > 1e-3]
    assert curved, "turn lanes must be curved"
    n_signs = {"lights": 0, "all_stop": len(arms), "minor_stop": 1, "none": 0}[control]
    assert len(m.stop_signs) == n_signs
    assert len(lay.light_groups) == (len(arms) if control == "lights" else 0)
    assert len(m.stop_lines) == len(arms) and len(m.crosswalks) == len(arms)


def test_light_cycle_never_conflicting():
    cyc = roads.LightCycle(green=(10.0, 8.0), yellow=3.0, all_red=1.0)
    st = roads.light_states(cyc, 600, offset_s=3.3)
    go = st != int(LightState.RED)
    assert not np.any(go[0] & go[1])
    for ph in range(2):
        assert {int(LightState.GREEN), int(LightState.YELLOW), int(LightState.RED)} <= set(
            st[ph].tolist())


def test_world_conflicts_and_routes():
    lay = roads.junction("ENWS", 1, 1, "none")
    w = build_world(lay.map, list(lay.walk_paths.values()))
    assert w.num_routes == 12 + len(lay.walk_paths)
    assert np.isfinite(w.conf_s).sum() > 0
    # rules are antisymmetric: never both give way by rule
    assert not np.any(w.conf_yield & w.conf_yield.T)
    straight = roads.straight_road(2, 0)
    ws = build_world(straight.map)
    assert np.isfinite(ws.conf_s).sum() == 0
    assert np.isfinite(ws.nb_offset).sum() == 2 * len(straight.handles["fwd0"])
