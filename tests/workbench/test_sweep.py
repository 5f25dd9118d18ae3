"""Counterfactual sweeps: the variants, one batched rollout equal to separate ones, the
critical value, bad parameters refused, and ``maple-workbench sweep``."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import workbench.sweep as sweep_mod
from maple.data.samples import valid_windows
from maple.errors import MapleInputError
from maple.scene.generator import generate_scene
from maple.scene.types import YAW, Behavior
from tests.model.conftest import TINY_DATA, tiny_model
from workbench.sweep import MAX_VARIANTS, SweepSpec, run_sweep, variant_scene

BIN = Path(sys.executable).parent
AGENT = "veh7"  # a reactive agent of HighwayCutIn@3 (the nearest to the ego)


@pytest.fixture(scope="module")
def scene():
    return generate_scene("HighwayCutIn", 3)


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return tiny_model().eval()


@pytest.fixture(scope="module")
def t(scene):
    return valid_windows(scene, TINY_DATA)[0]


def test_variants_change_only_the_agent_as_asked(scene, t):
    i = scene.agents.ids.index(AGENT)
    st = scene.agents.states[i]
    fast = variant_scene(scene, t, AGENT, "speed", 14.0)
    a = fast.agents.states[i]
    np.testing.assert_allclose(a[t, :2], st[t, :2], atol=1e-6)  # where the log has it at t
    assert a[t, 3] == 14.0
    step = np.hypot(*(a[t + 1, :2] - a[t, :2]))
    assert step == pytest.approx(14.0 * scene.meta.dt, rel=1e-3)
    others = [j for j in range(scene.agents.num_agents) if j != i]
    np.testing.assert_array_equal(fast.agents.states[others], scene.agents.states[others])
    np.testing.assert_array_equal(scene.agents.states[i], st)  # the input is not changed
    ahead = variant_scene(scene, t, AGENT, "lon", 5.0).agents.states[i]
    assert np.hypot(*(ahead[t, :2] - st[t, :2])) == pytest.approx(5.0, abs=0.05)
    left = variant_scene(scene, t, AGENT, "lat", 1.5).agents.states[i]
    side = left[t, :2] - st[t, :2]
    normal = np.array([-np.sin(st[t, YAW]), np.cos(st[t, YAW])])
    np.testing.assert_allclose(side, 1.5 * normal, atol=1e-6)
    turned = variant_scene(scene, t, AGENT, "heading", 10.0).agents.states[i]
    np.testing.assert_allclose(turned[t, :2], st[t, :2], atol=1e-6)
    assert math.remainder(turned[t, YAW] - st[t, YAW] - math.radians(10), 2 * math.pi) \
        == pytest.approx(0.0, abs=1e-9)
    late = variant_scene(scene, t, AGENT, "delay", 1.0).agents.states[i]
    np.testing.assert_allclose(late[t + 10, :2], st[t, :2], atol=1e-6)  # 1 s behind
    beh = variant_scene(scene, t, AGENT, "behavior", float(Behavior.AGGRESSIVE))
    assert beh.agents.behavior[i] == Behavior.AGGRESSIVE


def test_a_sweep_is_one_rollout_equal_to_separate_rollouts(scene, t, model, monkeypatch):
    calls = []
    real = sweep_mod.rollout
    monkeypatch.setattr(sweep_mod, "rollout", lambda *a, **k: calls.append(1) or real(*a, **k))
    spec = SweepSpec.make(AGENT, "lon", -12, 12, 5)
    batched = run_sweep(model, TINY_DATA, scene, spec)
    assert len(calls) == 1 and len(batched.values) == 5
    for k, v in enumerate(spec.values):
        one = run_sweep(model, TINY_DATA, scene, SweepSpec(AGENT, "lon", (v,)))
        assert one.ego_collision[0] == batched.ego_collision[k]
        assert one.min_ttc[0] == pytest.approx(batched.min_ttc[k], abs=1e-4)
        assert one.progress[0] == pytest.approx(batched.progress[k], abs=1e-3)
        assert one.total_reward[0] == pytest.approx(batched.total_reward[k], abs=1e-3)
    assert len(calls) == 6


def test_the_critical_value_is_the_first_bad_variant(scene, t, model):
    spec = SweepSpec.make(AGENT, "lon", -12, 12, 5)
    r = run_sweep(model, TINY_DATA, scene, spec, threshold=10.0)  # every TTC counts
    assert r.critical == 0 and r.critical_value == -12.0
    r = run_sweep(model, TINY_DATA, scene, spec, threshold=-1.0)
    bad = r.ego_collision
    assert r.critical == (int(np.argmax(bad)) if bad.any() else None)
    rows = list(csv.DictReader(r.csv_text().splitlines()))
    assert [row["lon"] for row in rows] == ["-12", "-6", "0", "6", "12"]
    assert {"ego_collision", "min_ttc_s", "ego_progress_m", "total_reward", "critical"} <= \
        set(rows[0])


def test_bad_sweeps_are_refused(scene, model):
    for kwargs, what in (
            ({"param": "colour", "lo": 0, "hi": 1}, "unknown parameter"),
            ({"param": "speed", "lo": 3, "hi": 3, "n": 8}, "empty"),
            ({"param": "speed", "lo": 0, "hi": 10, "n": MAX_VARIANTS + 1}, "at most"),
            ({"param": "speed", "lo": 0, "hi": "fast"}, "not a number"),
            ({"param": "speed", "lo": -4, "hi": 2}, ">= 0"),
            ({"param": "behavior", "values": ["reckless"]}, "unknown behavior"),
            ({"param": "speed", "lo": 0, "hi": 1, "n": 0}, "positive")):
        with pytest.raises(MapleInputError, match=what):
            SweepSpec.make(AGENT, **kwargs)
    with pytest.raises(MapleInputError, match="no agent 'ghost'"):
        run_sweep(model, TINY_DATA, scene, SweepSpec.make("ghost", "speed", 0, 4, 2))
    ego = scene.agents.ids[scene.ego_index]
    with pytest.raises(MapleInputError, match="another agent than the ego"):
        run_sweep(model, TINY_DATA, scene, SweepSpec.make(ego, "speed", 0, 4, 2))


@pytest.mark.slow
def test_the_sweep_command_writes_csv_and_a_recording(tmp_path):
    out, rrd = tmp_path / "sweep.csv", tmp_path / "sweep.rrd"
    r = subprocess.run([str(BIN / "maple-workbench"), "sweep", "--scene", "HighwayCutIn@3",
                        "--agent", AGENT, "--param", "speed", "--range", "2:14", "--n", "4",
                        "-o", str(out), "--rrd", str(rrd)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    rows = list(csv.DictReader(out.read_text().splitlines()))
    assert [row["speed"] for row in rows] == ["2", "6", "10", "14"]
    assert "critical" in r.stdout and "one batched rollout" in r.stdout
    from workbench.recordings import read_recording

    rec = read_recording(rrd)
    assert len(rec.traces) == 4
    bad = subprocess.run([str(BIN / "maple-workbench"), "sweep", "--scene", "HighwayCutIn@3",
                          "--agent", "ghost", "--param", "speed", "--range", "2:14",
                          "-o", str(tmp_path / "x.csv")], capture_output=True, text=True,
                         timeout=300)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and "ghost" in bad.stderr
    assert not (tmp_path / "x.csv").exists()


def test_chart_data_sorts_bridges_and_marks_two_variants():
    from workbench.app.sweep_panel import chart_data

    x, y, crit, var = chart_data([3.0, 1.0, 2.0], [[30.0, np.nan, 20.0]], 0, 1)
    # sorted by value, the NaN bridged (held from its finite neighbour), value 3 (variant 0,
    # critical) and value 1 (variant 1, shown) each tripled with a vertical line in the middle
    np.testing.assert_array_equal(x, [1, 1, 1, 2, 3, 3, 3])
    np.testing.assert_array_equal(y, [20, 20, 20, 20, 30, 30, 30])
    np.testing.assert_array_equal(crit, [-1, -1, -1, -1, -1, 2, -1])
    np.testing.assert_array_equal(var, [-1, 2, -1, -1, -1, -1, -1])
    x, y, crit, var = chart_data([0.0, 1.0], [[5.0, 6.0]], None, 0)  # no critical value
    assert len(x) == len(y) == len(crit) == len(var) == 6
    assert (crit == -1).all() and (var == 2).sum() == 1


def test_sweep_charts_plot_the_result_and_the_recording_reads_back(scene, model, tmp_path):
    from workbench.app.sweep_panel import CHARTS, critical_text, sweep_charts, y_range
    from workbench.recordings import read_recording
    from workbench.sweep import sweep_recording

    r = run_sweep(model, TINY_DATA, scene, SweepSpec.make(AGENT, "speed", 14, 2, 4),
                  threshold=10.0)  # every TTC counts: variant 0 is critical
    charts = sweep_charts(r, 2)
    assert tuple(charts) == CHARTS
    order = np.argsort(r.values)
    want = {"collision": r.ego_collision.astype(float), "ttc": r.min_ttc,
            "progress": r.progress, "reward": r.total_reward}
    for name, (title, data, (lo, hi)) in charts.items():
        assert "vs speed (m/s)" in title and lo < want[name].min() <= want[name].max() < hi
        x, y = data[0], data[1]
        _, first = np.unique(x, return_index=True)
        np.testing.assert_allclose(x[first], r.values[order])
        np.testing.assert_allclose(y[first], want[name][order])
        crit, var = data[-2], data[-1]
        assert x[crit == 2].tolist() == [14.0] and x[var == 2].tolist() == [r.values[2]]
    assert (charts["ttc"][1][2] == 10.0).all()  # the threshold line
    assert critical_text(r) == "speed = 14 m/s (variant 0)"
    assert y_range([[42.0, 42.0 + 1e-5]]) == pytest.approx((39.9, 44.1), abs=1e-3)  # flat
    assert y_range([[0.0, 10.0]]) == pytest.approx((-1.0, 11.0))
    path = tmp_path / "sweep.rrd"
    sweep_recording(r, scene, path)
    rec = read_recording(path)
    assert len(rec.traces) == 4 and sorted(tr.train_step for tr in rec.traces) == [0, 1, 2, 3]
