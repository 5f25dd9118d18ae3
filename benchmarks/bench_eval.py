"""Closed-loop evaluation speed and the suite's sanity rows: routes per minute with 1 and 2
worker processes for the MAPLE policy, and the whole ``b2d-lite`` suite with 2 workers.

    .venv/bin/python benchmarks/bench_eval.py [--checkpoint CKPT] [--routes 20] [--full]
        [--baselines]

Without ``--checkpoint`` the default model (``ModelConfig()``, untrained) is saved to a
temporary checkpoint and used. ``--baselines`` also runs the expert and constant velocity on
the whole suite (the sanity check: the expert reaches DS >= 90, constant velocity far lower).
Target (issue 6): ``b2d-lite`` in at most 10 minutes with 2 workers; issue 10: at most 75 s.
Each timing is printed with the machine's load average (compare runs only at a like load).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from maple.eval import metrics as M
from maple.eval.runner import PolicySpec, evaluate, summary
from maple.eval.suites import get_suite


def default_checkpoint(tmp: Path) -> str:
    from maple.configio import config_to_dict
    from maple.data.config import SampleConfig
    from maple.model import MapleModel, ModelConfig
    from maple.train.checkpoint import save_checkpoint
    from maple.train.trainer import TrainConfig

    cfg = TrainConfig(name="default", sample=SampleConfig(), model=ModelConfig())
    model = MapleModel(cfg.model, cfg.sample)
    return str(save_checkpoint(tmp / "model", model.state_dict(), None,
                               {"config": config_to_dict(cfg)}))


def timed(routes, spec, workers):
    t0 = time.perf_counter()
    out = evaluate(routes, spec, workers=workers)
    sec = time.perf_counter() - t0
    return out, sec


def load() -> str:
    return "load average " + " ".join(f"{v:.2f}" for v in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--routes", type=int, default=20, help="routes for the 1 / 2 worker rows")
    ap.add_argument("--full", action="store_true", help="the whole b2d-lite with 2 workers")
    ap.add_argument("--baselines", action="store_true")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    ckpt = args.checkpoint or default_checkpoint(tmp)
    spec = PolicySpec("maple", ckpt)
    rows, table = {}, {}
    load_start = os.getloadavg()
    sub = get_suite("b2d-lite", limit=args.routes)
    for w in (1, 2):
        _, sec = timed(sub, spec, w)
        rows[f"maple_{w}w_routes_per_min"] = 60 * len(sub) / sec
        print(f"maple, {len(sub)} routes, {w} worker(s): {sec:.1f} s = "
              f"{60 * len(sub) / sec:.1f} routes/min ({load()})", flush=True)
    full = get_suite("b2d-lite")
    if args.full:
        out, sec = timed(full, spec, 2)
        rows["maple_b2d_lite_2w_s"] = sec
        table["maple"] = summary(out)
        print(f"maple, b2d-lite ({len(full)} routes), 2 workers: {sec:.1f} s (target <= 75 s, "
              f"{load()})", flush=True)
    if args.baselines:
        for kind in ("expert", "cv"):
            out, sec = timed(full, PolicySpec(kind), 2)
            rows[f"{kind}_b2d_lite_2w_s"] = sec
            table[kind] = summary(out)
            print(f"{kind}, b2d-lite, 2 workers: {sec:.1f} s, DS "
                  f"{table[kind]['closed_loop/driving_score']:.1f} ({load()})", flush=True)
    if table:
        print(M.markdown_table(table))
    print(json.dumps({"checkpoint": ckpt, **rows,
                      **{f"{k}_ds": v["closed_loop/driving_score"] for k, v in table.items()},
                      "loadavg_start": list(load_start), "loadavg_end": list(os.getloadavg())}))


if __name__ == "__main__":
    main()
