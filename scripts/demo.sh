#!/usr/bin/env bash
# The main job on the built-in generator, from a fresh clone: set up .venv, generate a scene
# set and print its summary, inspect one scene and render it, then train the tiny preset through
# pretraining, rollout SFT and GRPO (a few minutes on 2 CPU cores; rerunning resumes), evaluate
# it in closed loop on the b2d-lite suite (a few minutes), and serve the workbench on the trained checkpoint at http://127.0.0.1:8080 (Ctrl-C stops;
# MAPLE_DEMO_SERVE=0 skips it, MAPLE_DEMO_PORT changes the port).
# Usage: bash scripts/demo.sh [N_SCENES]   (outputs under out/)
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
N=${1:-64}
.venv/bin/maple scenes generate --n "$N" --seed 0 --out out/scenes
first=$(ls out/scenes/*.json.gz | head -n 1)
.venv/bin/maple scenes info "$first"
.venv/bin/maple scenes render "$first" -o out/scene.png
.venv/bin/maple train --stage all --config configs/tiny.toml --set out_dir=out/runs --resume \
  --log-rerun --rerun-dir out/recordings
.venv/bin/maple eval --checkpoint out/runs/tiny/model.json --suite b2d-lite --workers 2 \
  --out out/eval/b2d-lite-maple --name "maple (tiny demo)"
if [ "${MAPLE_DEMO_SERVE:-1}" != 0 ]; then
  exec .venv/bin/maple-workbench serve --checkpoint out/runs/tiny/model.json --scenes out/scenes \
    --recordings out/recordings --port "${MAPLE_DEMO_PORT:-8080}"
fi
