"""The speed benchmarks run end to end at tiny sizes on the CPU (``--device cpu``: the same
scripts take ``--device cuda`` on a GPU) and end with their JSON line."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]


def run_script(name: str, *args: str, timeout: float = 600, codes=(0,)) -> dict:
    """Runs a benchmark; ``codes``: accepted exit codes (1 = a target missed)."""
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks" / name), *args],
                       capture_output=True, text=True, cwd=ROOT, timeout=timeout)
    assert p.returncode in codes, p.stdout[-2000:] + p.stderr[-2000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_bench_train_stages_on_cpu():
    for stage in ("sft", "rl"):
        r = run_script("bench_train.py", "--only", stage, "--batch", "2", "--rl-batch", "2",
                       "--group", "2", "--model-d", "32", "--steps", "1", "--warmup", "0",
                       "--scenes", "2", "--threads", "1", "--device", "cpu")
        assert r["stage"] == stage and r["device"] == "cpu" and r["finite"]
        assert r["samples_per_s"] > 0 and r["step_ms"] > 0


def test_bench_rollout_on_cpu():
    r = run_script("bench_rollout.py", "--batch", "2", "--scenes", "2", "--repeats", "1",
                   "--step-repeats", "1", "--horizon", "2", "--long-horizon", "4",
                   "--matmul-size", "64", "--threads", "1", "--device", "cpu",
                   codes=(0, 1))  # tiny sizes miss the speed targets; the figures are there
    assert r["device"] == "cpu" and r["cache_agree_pass"]
    assert 0 < r["achieved_over_matmul_1thread"] and math.isfinite(r["achieved_gflops"])


def test_bench_qwen_forward_on_cpu():
    pytest.importorskip("transformers")
    r = run_script("bench_qwen_forward.py", "--device", "cpu", "--dtype", "float32",
                   "--preset", "tiny", "--warmup", "0", "--iters", "1")
    assert r["device"] == "cpu" and r["mean_ms"] > 0


def test_profile_rollout_workbench_case():
    r = run_script("profile_rollout.py", "--case", "workbench", "--repeats", "1", "--rows", "3")
    assert r["workbench_ops"] > 0 and r["workbench_ops_per_frame"] > 0


@pytest.mark.slow
def test_learning_and_closed_loop_trace_scripts(tmp_path):
    """`benchmarks/learning.py` trains, measures every stage held out and in closed loop (one
    smoke route here), and `closed_loop_trace.py` prints a route's speeds and plans."""
    r = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "learning.py"), "--config",
         "configs/tiny.toml", "--out", str(tmp_path), "--closed-loop", "--suite", "smoke",
         "--limit", "1", "--workers", "1", "--windows", "8", "--set", "data.scenes=2",
         "--set", "pretrain.steps=2", "--set", "sft.steps=2", "--set", "rl.steps=2",
         "--set", "data.eval_scenes=0", "--set", "eval_limit=0"],
        capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(doc["rows"]) == {"pretrain", "sft", "rl", "cv"}
    for st in ("pretrain", "sft", "rl"):
        row = doc["rows"][st]
        assert row["windows"] == 8 and 0 <= row["react_drivable"] <= 1
        assert 0 <= row["react_on_scene_lanes"] <= 1
        assert row["log_react_on_scene_lanes"] >= 0.9  # logged vehicles drive on the lanes
        assert row["ego_ade"] > 0 and row["cv_ade"] > 0 and row["ego_progress_ratio"] >= 0
    assert 0 <= doc["rows"]["rl"]["ds"] <= 100 and "ds" not in doc["rows"]["pretrain"]
    assert (tmp_path / "learning" / "learning.json").exists()
    ck = str(tmp_path / "learning" / "model.json")
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "closed_loop_trace.py"), ck,
                        "HighwayCutIn", "--every", "4"],
                       capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    lines = r.stdout.splitlines()
    assert lines[0].startswith("== HighwayCutIn:") and sum("plan speeds" in x for x in lines) >= 5
