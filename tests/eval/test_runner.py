"""Suites, the runner (simulator result -> Bench2Drive record -> summary) and `maple eval`."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from maple.errors import MapleInputError
from maple.eval import metrics as M
from maple.eval.runner import PolicySpec, evaluate, summary, to_record
from maple.eval.sim import SimEvent, SimResult
from maple.eval.suites import (
    B2D_LITE_SEEDS,
    check_held_out,
    eval_seeds,
    get_suite,
)
from maple.scene.generator import list_scenario_types
from maple.scene.io import save_scene

BIN = Path(sys.executable).parent


def test_b2d_lite_covers_every_type_with_held_out_seeds():
    routes = get_suite("b2d-lite")
    types = list_scenario_types()
    assert len(routes) == len(types) * B2D_LITE_SEEDS >= 80
    seeds = eval_seeds("b2d-lite")
    for t in types:
        assert sum(1 for tt, _ in seeds if tt == t) >= 5
    # none is a training scene of the presets' plans (tiny: 64 scenes, seed 0; eval 1000000)
    check_held_out("b2d-lite", [(None, 5000, 0), (None, 5000, 1), (None, 200, 1_000_000)])
    with pytest.raises(ValueError, match="training scenes"):
        _fake_overlap()  # a plan that shares a route is refused
    assert len(get_suite("smoke")) == 3 and len(get_suite("b2d-lite", limit=7)) == 7


def _fake_overlap():
    from maple.eval import suites

    orig = suites.scene_plan
    try:
        suites.scene_plan = lambda types, n, seed: eval_seeds("smoke")[:1]
        check_held_out("smoke", [(None, 1, 0)])
    finally:
        suites.scene_plan = orig


def test_suite_errors(tmp_path):
    with pytest.raises(MapleInputError, match="unknown suite"):
        get_suite("b2d-full")
    with pytest.raises(MapleInputError, match="no such folder"):
        get_suite(f"dir:{tmp_path / 'nope'}")
    with pytest.raises(MapleInputError, match="no scene files"):
        get_suite(f"dir:{tmp_path}")


def test_dir_suite_runs_scene_files(tmp_path, wb_scene):
    save_scene(wb_scene, tmp_path / "a.json.gz")
    routes = get_suite(f"dir:{tmp_path}")
    assert [r.route_id for r in routes] == ["a.json.gz"]
    out = evaluate(routes, PolicySpec("cv", agents="log"))
    assert out[0].record.route_id == "a.json.gz"


def test_dir_suite_on_a_generated_folder_skips_its_summary(tmp_path):
    """`maple scenes generate` writes summary.json beside the scenes (and into subfolders here):
    `maple eval --suite dir:` runs the scenes and never reads the summary as one."""
    out = tmp_path / "set" / "sub"
    r = subprocess.run([str(BIN / "maple"), "scenes", "generate", "--out", str(out), "--n", "2",
                        "--types", "HighwayCutIn", "--duration", "9", "--workers", "1"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert (out / "summary.json").exists()
    routes = get_suite(f"dir:{tmp_path / 'set'}")
    assert len(routes) == 2 and all(rt.route_id.startswith("sub/") for rt in routes)
    assert not any("summary" in rt.route_id for rt in routes)
    ev = tmp_path / "ev"
    r = subprocess.run([str(BIN / "maple"), "eval", "--suite", f"dir:{tmp_path / 'set'}",
                        "--policy", "cv", "--workers", "1", "--out", str(ev)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert json.loads((ev / "results.json").read_text())["routes"] == 2


@pytest.fixture(scope="module")
def wb_scene():
    from maple.scene.generator import generate_scene

    return generate_scene("HighwayCutIn", 3)


def _result(**kw) -> SimResult:
    T = 11
    base = dict(scene_id="s", scenario_type="HighwayCutIn", ability="merging",
                route_length=100.0, progress=100.0, termination="completed", events=[],
                off_route_share=0.0, driven=100.0, time_budget=70.0, t=np.arange(T) * 0.1,
                x=np.arange(T) * 1.0, y=np.zeros(T), yaw=np.zeros(T), speed=np.full(T, 10.0),
                accel=np.zeros(T), steer=np.zeros(T), surround_speed=np.full(T, 10.0),
                agent_states=np.zeros((1, T, 5)), agent_valid=np.ones((1, T), bool))
    base.update(kw)
    return SimResult(**base)


def test_to_record_maps_events_and_terminations():
    progress = np.linspace(0, 100, 11)
    r = to_record("x", _result(events=[SimEvent("collision_vehicle", 0.5, 5, "veh1"),
                                       SimEvent("route_deviation", 0.9, 9, None)]), progress)
    assert [e.kind for e in r.infractions] == [M.InfractionKind.COLLISION_VEHICLE]
    assert M.driving_score(r) == pytest.approx(60.0)
    half = to_record("y", _result(progress=50.0, termination="end_of_scene"),
                     np.linspace(0, 50, 11))
    # the log ran out: its own outcome, not Bench2Drive's timeout (no infraction either)
    assert half.termination == "end_of_log" and M.driving_score(half) == pytest.approx(50.0)
    assert not M.success(half) and not half.infractions
    counts = M.summarize([half])
    assert counts["termination/end_of_log"] == 1.0 and counts["termination/timeout"] == 0.0
    red = to_record("z", _result(events=[SimEvent("red_light", 0.2, 2, "light:1")]), progress)
    assert M.driving_score(red) == pytest.approx(70.0)


@pytest.mark.slow
def test_smoke_suite_expert_beats_constant_velocity():
    routes = get_suite("smoke")
    expert = summary(evaluate(routes, PolicySpec("expert")))
    cv = summary(evaluate(routes, PolicySpec("cv")))
    assert expert["closed_loop/driving_score"] >= 80
    assert expert["closed_loop/num_routes"] == 3
    assert cv["closed_loop/driving_score"] < expert["closed_loop/driving_score"]


def test_policy_spec_errors():
    with pytest.raises(MapleInputError, match="needs --checkpoint"):
        PolicySpec("maple").check()
    with pytest.raises(MapleInputError, match="policy must be"):
        PolicySpec("oracle").check()
    with pytest.raises(MapleInputError, match="replan"):
        PolicySpec("cv", replan_hz=0).check()
    with pytest.raises(MapleInputError, match="ego mode") as e:
        PolicySpec("maple", "m.json", ego_mode="random").check()
    assert e.value.field == "--ego-mode"


def test_maple_eval_ego_mode_reaches_the_policy(tmp_path):
    """``--ego-mode scorer`` builds the MAPLE policy with the mode scorer (what RL trains)."""
    from maple.configio import config_to_dict
    from maple.model import MapleModel
    from maple.train.checkpoint import save_checkpoint
    from tests.train.test_trainer import tiny_config

    cfg = tiny_config(tmp_path)
    ckpt = save_checkpoint(tmp_path / "run" / "model", MapleModel(cfg.model, cfg.sample)
                           .state_dict(), None, {"config": config_to_dict(cfg)})
    for mode in ("command", "scorer"):
        pol = PolicySpec("maple", str(ckpt), ego_mode=mode).check().build()
        assert pol.ego_mode == mode


@pytest.mark.slow
def test_maple_eval_cli_smoke(tmp_path):
    """`maple eval` on the smoke suite with a checkpoint, 2 workers and --log-rerun."""
    from maple.configio import config_to_dict
    from maple.model import MapleModel
    from maple.train.checkpoint import save_checkpoint
    from tests.train.test_trainer import tiny_config
    from workbench.recordings import read_sim_recording

    cfg = tiny_config(tmp_path)
    ckpt = save_checkpoint(tmp_path / "run" / "model", MapleModel(cfg.model, cfg.sample)
                           .state_dict(), None, {"config": config_to_dict(cfg)})
    out = tmp_path / "eval"
    r = subprocess.run([str(BIN / "maple"), "eval", "--suite", "smoke", "--checkpoint",
                        str(ckpt), "--workers", "2", "--log-rerun", "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "| Method | DS | SR (%) | Efficiency | Comfort | Merging" in r.stdout
    doc = json.loads((out / "results.json").read_text())
    assert doc["routes"] == 3 and len(doc["per_route"]) == 3
    s = doc["summary"]
    assert 0 <= s["closed_loop/driving_score"] <= 100 and np.isfinite(s["open_loop/l2"])
    assert (out / "table.md").read_text().startswith("| Method |")
    routes = read_sim_recording(out / "eval.rrd")
    assert [x.route_id for x in routes] == [d["route_id"] for d in doc["per_route"]]
    assert all(len(x.time) > 10 for x in routes)


def test_maple_eval_cli_bad_input(tmp_path):
    bad = tmp_path / "model.json"
    bad.write_text("{")
    for args, what in ((["--policy", "maple"], "--checkpoint"),
                       (["--policy", "maple", "--checkpoint", str(bad)], "model.json"),
                       (["--policy", "cv", "--suite", "nope"], "unknown suite"),
                       (["--policy", "cv", "--workers", "0", "--suite", "smoke"], "workers"),
                       (["--policy", "cv", "--ego-mode", "best", "--suite", "smoke"],
                        "--ego-mode")):
        r = subprocess.run([str(BIN / "maple"), "eval", *args], capture_output=True, text=True,
                           timeout=120)
        assert r.returncode == 2, (args, r.stderr[-1500:])
        assert "Traceback" not in r.stderr and what in r.stderr, (args, r.stderr)


def test_real_suite_covers_every_format(tmp_path, monkeypatch):
    from maple.eval.suites import real_data_dir

    if not real_data_dir().is_dir():
        pytest.skip(f"real samples not found under {real_data_dir()}")
    pytest.importorskip("commonroad", reason="the commonroad extra is not installed")
    routes = get_suite("real")
    fmts = [r.route_id.split(":")[0] for r in routes]
    assert fmts == ["womd", "av2", "av2-sensor", "commonroad"]
    out = evaluate(routes, PolicySpec("cv"))
    terms = {o.record.route_id.split(":")[0]: o.record.termination for o in out}
    assert terms["commonroad"] in ("completed", "end_of_log")  # scored against its goal
    assert all(o.record.route_length > 0 for o in out)
    monkeypatch.setenv("MAPLE_REAL_DATA", str(tmp_path / "none"))
    with pytest.raises(MapleInputError, match="MAPLE_REAL_DATA"):
        get_suite("real")
