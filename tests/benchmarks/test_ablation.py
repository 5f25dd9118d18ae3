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
         "--set", "rl.steps=2", "--set", "data.eval_scenes=0", "--set", "eval_limit=0"],
        capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads((out / "ablation.json").read_text())
    assert list(doc["rows"]) == ["no rollout (T = 1), SFT", "rollout SFT",
                                 "SFT + RL, G + r (no diversity reward)",
                                 "0 reactive agents, SFT + RL"]
    for s in doc["rows"].values():
        assert 0 <= s["closed_loop/driving_score"] <= 100
    # the no-diversity row starts RL from the rollout-SFT checkpoint
    assert doc["checkpoints"]["sft"].endswith("sft/model.json")
    md = (out / "ablation.md").read_text()
    assert md.startswith("| Method | DS |") and md.count("\n") == 6
