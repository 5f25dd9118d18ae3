"""`benchmarks/ablation.py` end to end at a tiny budget (train, evaluate, table)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_ablation_rows_train_and_evaluate(tmp_path):
    out = tmp_path / "abl"
    r = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "ablation.py"), "--out", str(out),
         "--rows", "t1,sft,nodiv,nr0", "--suite", "smoke", "--limit", "1", "--workers", "1",
         "--set", "data.scenes=2", "--set", "pretrain.steps=2", "--set", "sft.steps=2",
         "--set", "dagger.steps=2", "--set", "rl.steps=2", "--set", "data.eval_scenes=0",
         "--set", "eval_limit=0", "--set", "data.dagger.scenes=1",
         "--set", "data.dagger.workers=1", "--set", "data.dagger.min_offset=0",
         "--set", "data.recovery.per_scene=1"],
        capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads((out / "ablation.json").read_text())
    assert list(doc["rows"]) == ["no rollout (T = 1), SFT + DAgger", "rollout SFT",
                                 "RL with G + r (no diversity reward)",
                                 "0 reactive agents, the recipe"]
    for s in doc["rows"].values():
        assert 0 <= s["closed_loop/driving_score"] <= 100
    # the sft row is the recipe's own SFT checkpoint; nodiv's RL starts from its DAgger one
    assert "/base/sft/step_" in doc["checkpoints"]["sft"]
    assert "/t1/dagger/step_" in doc["checkpoints"]["t1"]
    log = json.loads((out / "nodiv" / "summary.json").read_text())
    assert list(log["stages"]) == ["rl"]
    md = (out / "ablation.md").read_text()
    assert md.startswith("| Method | DS |") and md.count("\n") == 6
