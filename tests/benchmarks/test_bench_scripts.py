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
