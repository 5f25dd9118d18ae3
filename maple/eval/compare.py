"""Comparing two closed-loop runs of one suite route by route (``maple eval compare A B``).

Both runs drove the same routes, so the honest comparison is paired: per route the difference
B - A of the driving score, the route completion and the infraction counts, and a bootstrap
confidence interval of the mean difference (routes resampled with replacement; percentile
interval). A difference whose interval contains 0 is not a result. The routes that changed
most show where the difference comes from.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from maple.errors import MapleInputError

METRICS: tuple[tuple[str, str], ...] = (
    ("DS", "driving_score"), ("RC (%)", "route_completion"), ("success", "success"),
    ("collisions", "collisions"), ("red lights", "red_light"), ("stop signs", "stop_sign"),
    ("timeouts", "timeout"),
)
"""(label, per-route key) of the compared quantities; the infraction ones are counts."""


@dataclass(frozen=True)
class Run:
    """One ``maple eval`` run: ``path`` (its results.json), ``suite``, ``name`` (the policy and
    checkpoint) and per route id its values of :data:`METRICS`."""

    path: Path
    suite: str
    name: str
    routes: dict[str, dict[str, float]]
    scenario: dict[str, str] = field(default_factory=dict)


def _route_values(r: dict) -> dict[str, float]:
    kinds = [str(e.get("kind", "")) for e in r.get("infractions") or []]
    return {"driving_score": float(r["driving_score"]),
            "route_completion": float(r.get("route_completion", float("nan"))),  # percent
            "success": float(bool(r.get("success", False))),
            "collisions": float(sum(k.startswith("collision") for k in kinds)),
            "red_light": float(sum(k == "red_light" for k in kinds)),
            "stop_sign": float(sum(k == "stop_sign" for k in kinds)),
            "timeout": float(sum(k == "scenario_timeout" for k in kinds))}


def read_run(path: str | Path, field_name: str) -> Run:
    """A run from its ``results.json`` or its folder; a missing or malformed file is refused
    naming it and ``field_name`` (the CLI argument)."""
    p = Path(path)
    if p.is_dir():
        p = p / "results.json"
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError:
        raise MapleInputError("no results.json here (the output folder of `maple eval`)",
                              source=p, field=field_name) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise MapleInputError(f"not a readable results.json ({err})", source=p,
                              field=field_name) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("per_route"), list):
        raise MapleInputError("not a results.json of `maple eval` (no per_route list)",
                              source=p, field=field_name)
    routes, scen = {}, {}
    for k, r in enumerate(doc["per_route"]):
        try:
            rid = str(r["route_id"])
            routes[rid] = _route_values(r)
            scen[rid] = str(r.get("scenario", ""))
        except (KeyError, TypeError, ValueError):
            raise MapleInputError(f"per_route[{k}] has no route_id / driving_score", source=p,
                                  field=field_name) from None
    pol = doc.get("policy") if isinstance(doc.get("policy"), dict) else {}
    name = str(pol.get("kind", "?")) + (f" ({pol['checkpoint']})" if pol.get("checkpoint")
                                        else "")
    return Run(p, str(doc.get("suite", "")), name, routes, scen)


@dataclass
class Comparison:
    """``b - a`` route by route over the ``routes`` both runs drove: per metric the means of
    a and b, the mean difference and its bootstrap interval ``(lo, hi)`` at ``level``;
    ``changed`` the routes with the largest |DS difference| (route, scenario, DS a, DS b);
    ``only_a`` / ``only_b`` route ids in one run only."""

    a: Run
    b: Run
    routes: list[str]
    level: float
    resamples: int
    rows: list[dict[str, Any]]
    changed: list[tuple[str, str, float, float]]
    only_a: list[str]
    only_b: list[str]

    def row(self, key: str) -> dict[str, Any]:
        return next(r for r in self.rows if r["key"] == key)

    def markdown(self) -> str:
        pct = int(round(100 * self.level))
        lines = [f"A: {self.a.name} ({self.a.path})", f"B: {self.b.name} ({self.b.path})",
                 f"{len(self.routes)} routes of suite {self.a.suite!r} in both; "
                 f"B - A per route, {pct} % bootstrap interval of the mean "
                 f"({self.resamples} resamples)", "",
                 f"| metric | A | B | B - A | {pct} % interval | |",
                 "|---|---:|---:|---:|---|---|"]
        for r in self.rows:
            verdict = ("B higher" if r["lo"] > 0 else "B lower" if r["hi"] < 0
                       else "no difference shown")
            lines.append(f"| {r['label']} | {r['mean_a']:.2f} | {r['mean_b']:.2f} | "
                         f"{r['diff']:+.2f} | [{r['lo']:+.2f}, {r['hi']:+.2f}] | {verdict} |")
        if self.changed:
            lines += ["", "Routes that changed most (DS):", "", "| route | scenario | DS A | "
                      "DS B | B - A |", "|---|---|---:|---:|---:|"]
            for rid, sc, da, db in self.changed:
                lines.append(f"| {rid} | {sc} | {da:.1f} | {db:.1f} | {db - da:+.1f} |")
        for name, ids in (("A", self.only_a), ("B", self.only_b)):
            if ids:
                lines.append(f"\n{len(ids)} route(s) only in {name} (not compared), e.g. "
                             f"{ids[0]}")
        return "\n".join(lines)

    def as_dict(self) -> dict[str, Any]:
        return {"a": str(self.a.path), "b": str(self.b.path), "suite": self.a.suite,
                "routes": len(self.routes), "level": self.level, "resamples": self.resamples,
                "metrics": self.rows,
                "changed": [{"route_id": r, "scenario": s, "a": a, "b": b}
                            for r, s, a, b in self.changed],
                "only_a": self.only_a, "only_b": self.only_b}


def bootstrap_interval(diff: np.ndarray, *, level: float = 0.95, resamples: int = 10_000,
                       seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval ``(lo, hi)`` of the mean of ``diff`` (n,): ``resamples``
    means of n values drawn with replacement (seeded, so the interval is reproducible)."""
    diff = np.asarray(diff, float)
    if len(diff) == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = np.empty(resamples)
    for lo in range(0, resamples, 1000):  # bounded memory
        n = min(1000, resamples - lo)
        idx = rng.integers(0, len(diff), (n, len(diff)))
        means[lo:lo + n] = diff[idx].mean(1)
    q = (1.0 - level) / 2
    return float(np.quantile(means, q)), float(np.quantile(means, 1.0 - q))


def compare(a: Run, b: Run, *, level: float = 0.95, resamples: int = 10_000, seed: int = 0,
            top: int = 10) -> Comparison:
    """The paired comparison of runs ``a`` and ``b`` (module docstring). Runs of different
    suites, or without a route in common, are refused."""
    if a.suite != b.suite:
        raise MapleInputError(f"the runs are of different suites ({a.suite!r} and "
                              f"{b.suite!r}): compare runs of one suite", field="B")
    if not 0.0 < level < 1.0:
        raise MapleInputError(f"level must be in (0, 1), got {level}", field="--level")
    if resamples < 100:
        raise MapleInputError(f"resamples must be >= 100, got {resamples}",
                              field="--resamples")
    common = [r for r in a.routes if r in b.routes]
    if not common:
        raise MapleInputError("the runs have no route in common", field="B")
    rows = []
    for k, (label, key) in enumerate(METRICS):
        va = np.array([a.routes[r][key] for r in common])
        vb = np.array([b.routes[r][key] for r in common])
        lo, hi = bootstrap_interval(vb - va, level=level, resamples=resamples, seed=seed + k)
        rows.append({"label": label, "key": key, "mean_a": float(va.mean()),
                     "mean_b": float(vb.mean()), "diff": float((vb - va).mean()),
                     "lo": lo, "hi": hi})
    ds = sorted(common, key=lambda r: (-abs(b.routes[r]["driving_score"]
                                            - a.routes[r]["driving_score"]), r))
    changed = [(r, a.scenario.get(r, ""), a.routes[r]["driving_score"],
                b.routes[r]["driving_score"]) for r in ds[:top]
               if b.routes[r]["driving_score"] != a.routes[r]["driving_score"]]
    return Comparison(a, b, common, level, resamples, rows, changed,
                      [r for r in a.routes if r not in b.routes],
                      [r for r in b.routes if r not in a.routes])


__all__ = ["METRICS", "Comparison", "Run", "bootstrap_interval", "compare", "read_run"]
