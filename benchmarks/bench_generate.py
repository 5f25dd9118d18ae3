"""Benchmark the built-in scenario generator: scenes/s, agents per scene, safety of the logs.

Generates N scenes of ``scene_plan(None, N, seed)`` (round-robin over all scenario types) with
:func:`maple.scene.generator.generate_scenes`: once in one process (with the per-scene safety
report: the raw expert's counts of collisions / red-light runs / stop-sign violations, before
any re-draw, and the final counts), then with ``--workers`` processes (throughput only; the
scenes are the same). Also measures the traffic density around the ego in the training
windows (:func:`window_density`, printed per scenario type; not timed) and the overtaking
scenes' pass rates (:func:`overtake_passes`). Prints the figures and ends with one JSON line
(``wall_s_workers``: the wall time with ``--workers`` processes; ``loadavg_start`` /
``loadavg_end``: the 1/5/15-minute load averages when the run started and ended: timings taken
on a loaded machine, load above 1 on 2 cores, are not comparable with quiet ones).

    .venv/bin/python benchmarks/bench_generate.py --n 1000 [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

KINDS = ("collisions", "red_light_runs", "stop_sign_violations")


def window_density(scenes, every: int = 5) -> dict:
    """Traffic density around the ego in training windows.

    Over every ``every``-th window of :func:`maple.data.samples.valid_windows` (default
    :class:`~maple.data.config.SampleConfig`) of each scene, counts the non-ego agents that
    :func:`~maple.data.samples.select_agents` fills in: reactive slots (of N_R) and background
    slots. Returns ``{"overall": row, "per_type": {type: row}}`` with rows ``{"scenes",
    "windows", "mean_agents", "mean_reactive", "mean_background", "full_windows"
    (fraction with all reactive slots and >= 8 background), "max_agents",
    "first_window_mean" (mean agents at the first window)}``.
    """
    per: dict[str, list] = {}
    for sc in scenes:
        per.setdefault(sc.meta.scenario_type, []).extend(scene_windows(sc, every))
    return summarise_density(per)


def scene_windows(scene, every: int = 5) -> list[tuple[int, int, bool, str]]:
    """``(reactive filled, background filled, first window?, scene id)`` per window of
    ``scene`` (every ``every``-th of the default config's valid windows)."""
    from maple.data.config import SampleConfig
    from maple.data.samples import select_agents, valid_windows

    cfg = SampleConfig()
    nr = cfg.num_reactive
    out = []
    for i, t in enumerate(valid_windows(scene, cfg)[::every]):
        slots = select_agents(scene, t, cfg)
        out.append((int((slots[1:1 + nr] >= 0).sum()), int((slots[1 + nr:] >= 0).sum()),
                    i == 0, scene.meta.scene_id))
    return out


def summarise_density(per: dict[str, list]) -> dict:
    """:func:`window_density`'s result from per-type lists of :func:`scene_windows` rows."""
    from maple.data.config import SampleConfig

    nr = SampleConfig().num_reactive

    def row(items: list) -> dict:
        if not items:
            return {"scenes": 0, "windows": 0}
        a = np.array([(r, b, f) for r, b, f, _ in items], float)
        tot = a[:, 0] + a[:, 1]
        first = tot[a[:, 2] > 0]
        return {"scenes": len({it[3] for it in items}), "windows": len(items),
                "mean_agents": round(float(tot.mean()), 2),
                "mean_reactive": round(float(a[:, 0].mean()), 2),
                "mean_background": round(float(a[:, 1].mean()), 2),
                "full_windows": round(float(((a[:, 0] == nr) & (a[:, 1] >= 8)).mean()), 3),
                "max_agents": int(tot.max()),
                "first_window_mean": round(float(first.mean()), 2) if len(first) else 0.0}

    allrows = [it for v in per.values() for it in v]
    return {"overall": row(allrows), "per_type": {k: row(v) for k, v in per.items()}}


def overtake_passes(scene) -> bool | None:
    """Whether the ego got past the blocking obstacle of an overtaking scene (None: no blocker
    ahead in its lane). Blockers: static agents and cyclists within 2.5 m of the ego's initial
    lane line and ahead of it at the first step; passed: the ego's final position (along its
    initial heading) is beyond the farthest blocker's position at the last step."""
    from maple.scene.types import AgentType

    ag = scene.agents
    st = ag.states
    x0, y0, yaw0 = st[0, 0, 0], st[0, 0, 1], st[0, 0, 2]
    c, s = np.cos(yaw0), np.sin(yaw0)

    def lon_lat(x, y):
        dx, dy = x - x0, y - y0
        return dx * c + dy * s, -dx * s + dy * c

    best = None
    for a in range(1, ag.num_agents):
        if not ag.valid[a, 0]:
            continue
        blocker = ag.ids[a].startswith("static_") or ag.types[a] == int(AgentType.CYCLIST)
        lon, lat = lon_lat(st[a, 0, 0], st[a, 0, 1])
        if blocker and lon > 5.0 and abs(lat) < 2.5:
            last = int(np.flatnonzero(ag.valid[a])[-1])
            lon_end = lon_lat(st[a, last, 0], st[a, last, 1])[0] + ag.length[a] / 2
            best = lon_end if best is None else max(best, lon_end)
    if best is None:
        return None
    return bool(lon_lat(st[0, -1, 0], st[0, -1, 1])[0] > best + 2.0)


def density_table(d: dict) -> str:
    """A text table of :func:`window_density`'s result (one line per scenario type)."""
    head = (f"{'type':34s} {'scenes':>6s} {'wins':>5s} {'agents':>7s} {'react':>6s} "
            f"{'bg':>6s} {'full':>6s} {'max':>4s} {'first':>6s}")
    lines = [head]
    items = sorted(d["per_type"].items()) + [("OVERALL", d["overall"])]
    for name, r in items:
        if not r.get("windows"):
            continue
        lines.append(f"{name:34s} {r['scenes']:6d} {r['windows']:5d} {r['mean_agents']:7.2f} "
                     f"{r['mean_reactive']:6.2f} {r['mean_background']:6.2f} "
                     f"{r['full_windows']:6.3f} {r['max_agents']:4d} "
                     f"{r['first_window_mean']:6.2f}")
    return "\n".join(lines)


def main() -> None:
    from maple.scene.generator import generate_scenes
    from maple.scene.types import Ability

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="number of scenes")
    ap.add_argument("--seed", type=int, default=0, help="base seed")
    ap.add_argument("--workers", type=int, default=2, help="worker processes of the second run "
                    "(0: skip it)")
    args = ap.parse_args()
    load0 = [round(x, 2) for x in os.getloadavg()]
    print(f"load average at start: {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}")
    t0 = time.perf_counter()
    agents, raw, final, attempts = [], dict.fromkeys(KINDS, 0), dict.fromkeys(KINDS, 0), 0
    raw_bad = 0
    per: dict[str, list] = {}
    passes: dict[str, list[bool]] = {}
    measure_s = 0.0
    for scene, rep in generate_scenes(None, args.n, args.seed, with_report=True):
        agents.append(scene.agents.num_agents)
        attempts += rep["attempts"]
        raw_bad += (rep["raw"]["collisions"] + rep["raw"]["red_light_runs"]) > 0
        for k in KINDS:
            raw[k] += rep["raw"][k]
            final[k] += rep["final"][k]
        t1 = time.perf_counter()
        name = scene.meta.scenario_type
        per.setdefault(name, []).extend(scene_windows(scene))
        if scene.meta.ability == Ability.OVERTAKING:
            ok = overtake_passes(scene)
            if ok is not None:
                passes.setdefault(name, []).append(ok)
        measure_s += time.perf_counter() - t1
    wall1 = time.perf_counter() - t0 - measure_s
    n = len(agents)
    agents = np.array(agents)
    dens = summarise_density(per)
    res = {"scenes": n, "wall_s_1proc": round(wall1, 2), "scenes_per_s_1proc": round(n / wall1, 2),
           "agents_mean": round(float(agents.mean()), 1), "agents_min": int(agents.min()),
           "agents_max": int(agents.max()), "draws": attempts,
           "raw_unsafe_scenes": int(raw_bad),
           **{f"raw_{k}": raw[k] for k in KINDS}, **{f"final_{k}": final[k] for k in KINDS},
           "density": dens["overall"],
           "pass_rate": {k: round(float(np.mean(v)), 3) for k, v in sorted(passes.items())}}
    print(f"1 process: {n} scenes in {wall1:.1f} s: {n / wall1:.2f} scenes/s "
          f"({1000 * wall1 / n:.1f} ms per scene, {attempts} draws)")
    if args.workers > 1:
        t0 = time.perf_counter()
        m = sum(1 for _ in generate_scenes(None, args.n, args.seed, workers=args.workers))
        wall2 = time.perf_counter() - t0
        res.update({"workers": args.workers, "wall_s_workers": round(wall2, 2),
                    "scenes_per_s_workers": round(m / wall2, 2)})
        print(f"{args.workers} workers: {m} scenes in {wall2:.1f} s: {m / wall2:.2f} scenes/s")
    print(f"agents per scene: mean {res['agents_mean']}, min {res['agents_min']}, "
          f"max {res['agents_max']}")
    print(density_table(dens))
    rates = ", ".join(f"{k} {v:.2f}" for k, v in res["pass_rate"].items())
    print(f"overtaking pass rates: {rates}")
    print(f"raw expert logs: {raw['collisions']} collisions, {raw_bad} unsafe scenes "
          f"({100 * raw_bad / n:.2f}%), {raw['red_light_runs']} red-light runs, "
          f"{raw['stop_sign_violations']} stop-sign violations")
    print(f"final logs: {final['collisions']} collisions, {final['red_light_runs']} red-light "
          f"runs, {final['stop_sign_violations']} stop-sign violations")
    load1 = [round(x, 2) for x in os.getloadavg()]
    print(f"load average at end: {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}")
    res.update({"loadavg_start": load0, "loadavg_end": load1})
    print(json.dumps(res))


if __name__ == "__main__":
    main()
