"""Rerun logger and reader: round trip, rrd verify, a killed writer, the blueprint, bad files."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from maple.errors import MapleInputError
from maple.train.hooks import RunInfo, TraceInfo, TrainObserver
from workbench.recordings import list_entities, read_recording
from workbench.rerun.observer import RerunObserver
from workbench.rerun.rollout_logger import RolloutLogger
from workbench.rerun.schema import REWARD_TERMS, STEP_TERMS

ROOT = Path(__file__).resolve().parents[2]
RERUN = Path(sys.executable).parent / "rerun"


def world_xy(trace, n: int) -> np.ndarray:
    """(A, R, 2) world positions of rollout row n, computed here independently."""
    p = trace.states[n, :, :, :2].double().numpy()
    o, y = trace.origin[n].double().numpy(), float(trace.yaw[n])
    rot = np.array([[np.cos(y), -np.sin(y)], [np.sin(y), np.cos(y)]])
    return o + p @ rot.T


def verify(path: Path, footer: bool = True) -> subprocess.CompletedProcess:
    args = [str(RERUN), "rrd", "verify", str(path)]
    if not footer:
        args += ["--check-footers", "false"]
    return subprocess.run(args, capture_output=True, text=True, timeout=60)


@pytest.fixture(scope="module")
def recording(tmp_path_factory, wb_trace, wb_batch, wb_scenes):
    path = tmp_path_factory.mktemp("rec") / "run.rrd"
    with RolloutLogger(path, recording_id="roundtrip") as log:
        log.log_map(wb_scenes[0])
        log.log_map(wb_batch, 1)
        log.log_trace(wb_trace, train_step=7)
        log.log_trace(wb_trace, train_step=7, sample=1, prefix="rl", sim_time=0.0)
        log.log_losses(7, {"loss/sft": 1.25, "plan": 0.5})
        log.log_metrics(7, {"rollout/min_ttc": 2.0})
    return path, read_recording(path)


@pytest.mark.parametrize("sample,prefix", [(0, ""), (1, "rl")])
def test_round_trip(recording, wb_trace, sample, prefix):
    _, data = recording
    tr = wb_trace
    G, R, nc = tr.group_size, tr.horizon + 1, tr.num_controlled
    got = data.trace(7, prefix)
    assert got.scene == tr.scene_id[sample] and got.group_size == G
    assert got.agent_ids == list(tr.agent_ids[sample])
    assert got.num_frames == R and got.positions.shape[1] == R  # one entry per rollout step
    for q in range(G):
        n = sample * G + q
        ok = (tr.valid[n] & tr.agent_mask[n, :, None]).numpy()  # (A, R)
        want = world_xy(tr, n)
        have = got.positions[q].transpose(1, 0, 2)  # (A, R, 2)
        assert np.isfinite(have[ok]).all() and np.isnan(have[~ok]).all()
        np.testing.assert_allclose(have[ok], want[ok], atol=1e-2)  # float32 boxes in rerun
        yaw = (tr.states[n, :, :, 2].double() + float(tr.yaw[n])).numpy()
        dyaw = np.angle(np.exp(1j * (got.yaw[q].T[ok] - yaw[ok])))
        assert np.abs(dyaw).max() < 1e-3
        np.testing.assert_array_equal(got.planner[q], tr.planner[n].numpy())
        names = [tr.planner_names[p] if p >= 0 else "" for p in tr.planner[n].tolist()]
        assert got.planner_name[q] == names
        ttc = np.minimum(tr.ttc[n].double().numpy(), 3.0)
        np.testing.assert_allclose(got.ttc[q].T[ok], ttc[ok], atol=1e-6)
        assert np.isnan(got.ttc[q].T[~ok]).all()
        rw = tr.rewards
        rows = slice(sample * G, sample * G + G)
        for term, field in zip(REWARD_TERMS[:4], ("global_", "vehicle_total", "diversity",
                                                  "total"), strict=True):
            np.testing.assert_allclose(got.rewards[term][q], float(getattr(rw, field)[n]),
                                       rtol=1e-6, atol=1e-6)
        adv = float(rw.total[n] - rw.total[rows].mean())
        np.testing.assert_allclose(got.rewards["advantage"][q], adv, atol=1e-5)
        np.testing.assert_allclose(got.rewards["vehicle_agent"][q], rw.vehicle[n].numpy(),
                                   rtol=1e-6, atol=1e-6)
        sv = rw.step_valid[n].numpy()
        for term in STEP_TERMS:
            v = got.step_rewards[term][q]
            assert v.shape == (nc, tr.horizon)
            np.testing.assert_allclose(v[sv], getattr(rw, term)[n].numpy()[sv], atol=1e-5)
    hits = (tr.collision & tr.valid & tr.agent_mask[..., None])[sample * G:sample * G + G]
    assert len(got.collisions) == int(hits.sum())
    for c in got.collisions:
        assert hits[c.group, c.slot, c.rollout_step]
    if prefix:
        np.testing.assert_allclose(got.sim_time, float(tr.dt[sample * G]) * np.arange(R))
    else:
        assert got.sim_time is None



@pytest.mark.parametrize("sample,prefix", [(0, ""), (1, "rl")])
def test_plans_and_motion_read_back(recording, wb_trace, sample, prefix):
    """The logged plans (controlled agents) and followed motion modes (background agents) of
    every group member come back where the agent was valid (NaN elsewhere)."""
    from workbench.sample_view import sample_view

    got, v = recording[1].trace(7, prefix), sample_view(wb_trace, sample)
    nc = v.num_controlled
    ok = v.valid & v.mask  # (G, R, A)
    assert got.plans.shape == v.plans.shape
    assert got.background.shape[:3] == v.background.shape[:3]
    np.testing.assert_allclose(got.plans[ok[..., :nc]], v.plans[ok[..., :nc]], atol=1e-3)
    bg = ok[..., nc:]
    np.testing.assert_allclose(got.background[:, :, nc:][bg], v.background[:, :, nc:][bg],
                               atol=1e-3)
    assert np.isnan(got.plans[~ok[..., :nc]]).all()
    assert np.isnan(got.background[:, :, :nc]).all()

def test_map_and_scalars(recording, wb_batch, wb_scenes):
    _, data = recording
    scene = wb_scenes[0]
    m = data.maps[scene.meta.scene_id]
    assert len(m.polylines["centerlines"]) == len(scene.map.lanes)
    np.testing.assert_allclose(m.polylines["centerlines"][0], scene.map.lanes[0].centerline,
                               atol=1e-3)
    # the batch map of sample 1, taken to the world
    bm = data.maps[wb_batch.scene_id[1]]
    k = int(wb_batch.map_mask[1].sum())
    assert len(bm.polylines["centerlines"]) == k
    o, y = wb_batch.origin[1].numpy(), float(wb_batch.yaw[1])
    rot = np.array([[np.cos(y), -np.sin(y)], [np.sin(y), np.cos(y)]])
    first = wb_batch.map_points[1][wb_batch.map_mask[1]][0].double().numpy()
    np.testing.assert_allclose(bm.polylines["centerlines"][0], o + first @ rot.T, atol=1e-2)
    assert data.losses["sft"][1].tolist() == [1.25] and data.losses["plan"][0].tolist() == [7]
    assert data.metrics["rollout/min_ttc"][1].tolist() == [2.0]
    assert data.recording_id == "roundtrip" and data.application_id == "maple"


def test_rrd_verify_and_blueprint(recording):
    path, data = recording
    res = verify(path)
    assert res.returncode == 0, res.stderr
    assert data.has_blueprint
    bp = list_entities(path, blueprint=True)
    assert "viewport" in bp and sum(e.startswith("view/") for e in bp) >= 5
    ents = list_entities(path)
    for want in ("world", "events/collisions", "tables/step_000007/planners",
                 "tables/rl/step_000007/planners",
                 "plots/reward/total/group_0", "plots/ttc/step_000007/group_1", "losses/sft"):
        assert want in ents


def test_killed_writer_leaves_a_readable_file(tmp_path, wb_trace):
    saved = tmp_path / "trace.pt"
    torch.save(wb_trace, saved)
    path = tmp_path / "killed.rrd"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "tests.workbench.log_loop", str(saved),
                             str(path)], cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        seen = 0
        while seen < 3 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            assert line, "the logging subprocess ended early"
            seen += 1
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL and seen >= 3
    data = read_recording(path)
    assert len(data.traces) >= 3 and data.has_blueprint
    for t in data.traces[:3]:
        assert np.isfinite(t.positions[:, :, 0]).all()  # the ego of every frame
        assert np.isfinite(t.rewards["total"]).all()
    assert verify(path, footer=False).returncode == 0


def test_cut_off_last_message_is_skipped(recording, tmp_path):
    path, _ = recording
    raw = path.read_bytes()
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(raw[: len(raw) // 2])
    data = read_recording(cut)
    assert data.recording_id == "roundtrip"


@pytest.mark.parametrize("content", [None, b"", b"hello world\n", os.urandom(64), b"RRF2"])
def test_bad_file(tmp_path, content):
    path = tmp_path / "bad.rrd"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(MapleInputError, match="bad.rrd"):
        read_recording(path)
    with pytest.raises(MapleInputError, match="bad.rrd"):
        list_entities(path)


def test_observer(tmp_path, wb_trace, wb_scenes):
    scenes = {s.meta.scene_id: s for s in wb_scenes}
    obs = RerunObserver(out_dir=tmp_path, every=2, scenes=scenes)
    assert isinstance(obs, TrainObserver)
    info = RunInfo(stage="rl", run_id="tiny-run", out_dir=tmp_path)
    obs.on_start(info)
    for step in range(3):
        obs.on_trace(wb_trace, TraceInfo(stage="rl", step=step))
    obs.on_metrics(2, "rl", {"loss/rl": 0.5, "reward/total": 1.0})
    obs.on_end()
    path = tmp_path / "tiny-run.rrd"
    data = read_recording(path)
    assert [t.train_step for t in data.traces] == [0, 2]
    assert all(t.prefix == "rl" and t.group_size == wb_trace.group_size for t in data.traces)
    assert wb_trace.scene_id[0] in data.maps
    assert data.recording_id == RerunObserver.derived_recording_id("tiny-run")
    assert data.losses["rl"][1].tolist() == [0.5] and "reward/total" in data.metrics
    # another rank shares the id and writes nothing unless it is the logging rank
    other = RerunObserver(out_dir=tmp_path / "r1")
    other.on_start(RunInfo(stage="rl", run_id="tiny-run", out_dir=tmp_path, rank=1))
    other.on_trace(wb_trace, TraceInfo(stage="rl", step=0, rank=1))
    other.on_end()
    assert not (tmp_path / "r1").exists()


def test_trace_without_rewards_and_odd_ids(tmp_path, wb_trace, wb_batch):
    from dataclasses import replace

    from maple.rollout import rollout
    from tests.model.conftest import tiny_model

    with torch.no_grad():
        tr = rollout(tiny_model().eval(), wb_batch, policy="greedy", rewards=False)
    tr = replace(tr, scene_id=["my scene:1/x", "b"],
                 agent_ids=[[f"id {i}/z" for i in range(len(a))] for a in tr.agent_ids])
    path = tmp_path / "plain.rrd"
    with RolloutLogger(path) as log:
        key = log.log_trace(tr, train_step=0)
        assert log.log_trace(wb_trace, train_step=0) == f"{key}_2"  # same step: kept apart
    data = read_recording(path)
    got = data.trace(0)
    assert got.scene == "my scene:1/x" and got.agent_ids[1] == "id 1/z"
    assert got.rewards == {} and got.group_size == 1
    assert np.isfinite(got.positions[0, :, 0]).all()
    np.testing.assert_allclose(got.positions[0, :, 0], world_xy(tr, 0)[0], atol=1e-2)
    assert len(data.traces) == 2
    second = data.traces[1]
    assert second.key.endswith("_2") and second.group_size == wb_trace.group_size
    np.testing.assert_allclose(second.rewards["total"], wb_trace.rewards.total[:2].numpy(),
                               atol=1e-6)
