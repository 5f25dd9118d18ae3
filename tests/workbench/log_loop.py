"""Subprocess of the kill test: logs one trace after another until killed."""

from __future__ import annotations

import sys

import torch

from workbench.rerun.rollout_logger import RolloutLogger

if __name__ == "__main__":
    trace = torch.load(sys.argv[1], weights_only=False)
    log = RolloutLogger(sys.argv[2], recording_id="killed")
    step = 0
    while True:
        log.log_trace(trace, train_step=step)
        step += 1
        sys.stdout.write(f"logged {step}\n")
        sys.stdout.flush()
