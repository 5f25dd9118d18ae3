"""The failure browser's data: an eval folder's routes by DS with infractions, the scene and
window of an infraction, the closed loop replayed up to it, the regression scene's note."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from maple.errors import MapleInputError
from maple.eval.runner import PolicySpec, evaluate, write_report
from maple.eval.sim import ConstantVelocityPolicy
from maple.eval.suites import get_suite
from maple.scene.io import load_scene, save_scene
from workbench.failure_browser import EvalFolder, drive_until, regression_scene, window_before


@pytest.fixture(scope="module")
def cv_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "smoke-cv"
    spec = PolicySpec("cv")
    outcomes = evaluate(get_suite("smoke"), spec)
    write_report(out, "cv", spec, "smoke", outcomes, 1.0)
    return out, outcomes


def test_the_routes_come_sorted_by_driving_score_with_their_infractions(cv_run):
    out, outcomes = cv_run
    folder = EvalFolder.read(out)  # the folder or its results.json
    assert folder.suite == "smoke" and folder.policy["kind"] == "cv"
    ds = [r.driving_score for r in folder.rows]
    assert ds == sorted(ds) and len(ds) == len(outcomes)
    by_id = {o.record.route_id: o for o in outcomes}
    for r in folder.rows:
        rec = by_id[r.route_id].record
        assert [(i.kind, i.t) for i in r.infractions] == sorted(
            (e.kind.value, e.t) for e in rec.infractions)
    assert "| route | DS |" in folder.table_markdown()
    assert any(r.infractions for r in folder.rows), "cv should have an infraction on smoke"


def test_an_infraction_opens_its_scene_before_it_and_the_drive_reaches_it(cv_run):
    out, _ = cv_run
    folder = EvalFolder.read(out / "results.json")
    row = next(r for r in folder.rows if r.infractions)
    inf = row.infractions[0]
    scene = folder.scene(row.route_id)
    want = next(r for r in get_suite("smoke") if r.route_id == row.route_id).load()
    assert scene.meta.scene_id == want.meta.scene_id
    np.testing.assert_array_equal(scene.agents.states, want.agents.states)
    from maple.data.config import SampleConfig
    from maple.data.samples import valid_windows

    cfg = SampleConfig()
    t = window_before(scene, inf.step, cfg)
    wins = valid_windows(scene, cfg)
    assert t in wins and (t <= inf.step - 10 or t == wins[0])
    assert all(w > inf.step - 10 for w in wins if w > t)  # the latest such window
    drive = drive_until(scene, ConstantVelocityPolicy(), inf.step)
    assert len(drive.result.t) == inf.step + 1
    kinds = {"collision_vehicle", "collision_pedestrian", "collision_static", "red_light",
             "stop_sign"}
    if inf.kind in kinds:  # the same event at the same time, replayed
        got = [(e.kind, round(e.time, 3)) for e in drive.result.events]
        assert (inf.kind, round(inf.t, 3)) in got, (inf, got)
    assert drive.imagined is None  # constant velocity imagines nothing


def test_a_maple_drive_has_the_imagination_of_its_last_replan(cv_run):
    from maple.eval.policies import MaplePolicy
    from tests.model.conftest import TINY_DATA, tiny_model

    out, _ = cv_run
    folder = EvalFolder.read(out)
    scene = folder.scene(folder.rows[0].route_id)
    torch.manual_seed(0)
    drive = drive_until(scene, MaplePolicy(tiny_model().eval(), TINY_DATA), 23)
    assert drive.imagined is not None and drive.imagined.step == 20  # replans every 5 steps


def test_a_regression_scene_says_where_it_came_from(cv_run, tmp_path):
    out, _ = cv_run
    folder = EvalFolder.read(out)
    row = next(r for r in folder.rows if r.infractions)
    scene = regression_scene(folder.scene(row.route_id), folder, row, row.infractions[0],
                             edits=2)
    save_scene(scene, tmp_path / "reg.json")
    back = load_scene(tmp_path / "reg.json")
    assert back.meta.source == "edited"
    note = back.meta.notes[-1]
    assert row.route_id in note and row.infractions[0].kind in note and "2 edit(s)" in note


def test_bad_eval_folders_are_refused(tmp_path):
    (tmp_path / "cut").mkdir()
    (tmp_path / "cut" / "results.json").write_text('{"suite": "smoke", "per_')
    (tmp_path / "rows.json").write_text(json.dumps(
        {"suite": "smoke", "per_route": [{"route_id": "A:1", "driving_score": "x"}]}))
    for path, what in ((tmp_path, "no results.json"), (tmp_path / "cut", "not a results"),
                       (tmp_path / "rows.json", r"per_route\[0\]: no driving_score")):
        with pytest.raises(MapleInputError, match=what) as e:
            EvalFolder.read(path)
        assert e.value.field == "--eval"


def test_the_workbench_window_at_a_replan_replays_the_imagination(cv_run):
    """The closed loop put into the scene (``closed_loop_scene``) and opened at the last replan
    before the infraction: the workbench's own rollout there is the policy's imagined one."""
    from maple.data.samples import valid_windows
    from maple.eval.policies import MaplePolicy
    from tests.model.conftest import TINY_DATA, tiny_model
    from workbench.failure_browser import closed_loop_scene
    from workbench.sample_view import sample_view
    from workbench.session import LoadedModel, Session, Setup

    out, _ = cv_run
    folder = EvalFolder.read(out)
    row = next(r for r in folder.rows if r.infractions)
    scene = folder.scene(row.route_id)
    torch.manual_seed(0)
    model = tiny_model().eval()
    step = row.infractions[0].step
    drive = drive_until(scene, MaplePolicy(model, TINY_DATA), step)
    im = drive.imagined
    assert im is not None and im.step <= step
    opened = closed_loop_scene(scene, drive)
    np.testing.assert_array_equal(opened.agents.states[:, : step + 1],
                                  drive.result.agent_states[:, : step + 1])
    np.testing.assert_array_equal(opened.agents.states[:, step + 1:],
                                  scene.agents.states[:, step + 1:])
    assert im.step in valid_windows(opened, TINY_DATA)
    ses = Session({"tiny": LoadedModel("tiny", model, TINY_DATA, False, "test")}, opened)
    ses.set_setups([Setup("default", model="tiny")])
    ses.set_t(im.step)
    v = sample_view(ses.run()["default"])
    compared = 0
    for a, aid in enumerate(im.agent_ids):
        if aid and aid in v.agent_ids:
            b = v.agent_ids.index(aid)
            ok = im.valid[:, a]
            np.testing.assert_allclose(v.positions[0, ok, b], im.states[ok, a, :2], atol=1e-4)
            compared += 1
    assert compared >= 3


def test_eval_folders_are_found_newest_first(tmp_path):
    import os

    from workbench.failure_browser import find_eval_folders

    root = tmp_path / "out" / "eval"
    for k, name in enumerate(["old", "new", "mid"]):
        (root / name).mkdir(parents=True)
        f = root / name / "results.json"
        f.write_text("{}")
        os.utime(f, (1000 + k * 10 * (name != "mid") + 5 * (name == "mid"),) * 2)
    (root / "empty").mkdir()  # no results.json: not a run
    (root / "file.txt").write_text("x")
    direct = tmp_path / "single"
    direct.mkdir()
    (direct / "results.json").write_text("{}")
    os.utime(direct / "results.json", (2000, 2000))
    got = find_eval_folders([root, direct, tmp_path / "missing"])
    assert [p.name for p in got] == ["single", "new", "mid", "old"]
    assert find_eval_folders([root], limit=2) == got[1:3]


def test_a_run_folder_and_its_model_json_are_the_same_checkpoint(tmp_path, monkeypatch):
    from workbench.failure_browser import same_checkpoint

    run = tmp_path / "runs" / "a"
    run.mkdir(parents=True)
    (run / "model.json").write_text("{}")
    monkeypatch.chdir(tmp_path)  # relative paths are from the current folder
    assert same_checkpoint(run, "runs/a/model.json")
    assert same_checkpoint("runs/a", run / "model.json")
    assert not same_checkpoint(run, tmp_path / "runs" / "b" / "model.json")


def test_a_stage_folder_is_its_newest_checkpoint(tmp_path, monkeypatch):
    """``maple eval --checkpoint runs/x/rl`` records the step file it loaded; the workbench
    served on the same folder is that run's checkpoint."""
    from maple.train.checkpoint import save_checkpoint
    from workbench.failure_browser import same_checkpoint

    stage = tmp_path / "runs" / "x" / "rl"
    state = {"w": torch.zeros(2)}
    old = save_checkpoint(stage / "step_00000050", state, None, {"step": 50})
    new = save_checkpoint(stage / "step_00000100", state, None, {"step": 100})
    monkeypatch.chdir(tmp_path)
    assert same_checkpoint("runs/x/rl", new)
    assert same_checkpoint(stage, "runs/x/rl/step_00000100.json")
    assert not same_checkpoint(stage, old)
