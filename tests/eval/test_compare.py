"""`maple eval compare`: paired route-by-route differences with a bootstrap interval."""

from __future__ import annotations

import json

import numpy as np
import pytest

from maple.errors import MapleInputError
from maple.eval.compare import bootstrap_interval, compare, read_run


def _write(path, suite, rows, kind="cv"):
    path.mkdir(parents=True, exist_ok=True)
    doc = {"suite": suite, "policy": {"kind": kind}, "per_route": [
        {"route_id": rid, "scenario": rid.split(":")[0], "driving_score": ds,
         "route_completion": rc, "success": ds == 100.0, "infractions": inf}
        for rid, ds, rc, inf in rows]}
    (path / "results.json").write_text(json.dumps(doc))
    return path


def _rows(ds, rng=None):
    return [(f"T{i % 4}:{i}", float(d), 100.0, []) for i, d in enumerate(ds)]


def test_identical_runs_give_a_zero_interval(tmp_path):
    ds = np.random.default_rng(0).uniform(20, 100, 40)
    a = read_run(_write(tmp_path / "a", "b2d-lite", _rows(ds)), "A")
    b = read_run(_write(tmp_path / "b", "b2d-lite", _rows(ds)), "B")
    c = compare(a, b)
    row = c.row("driving_score")
    assert row["diff"] == 0.0 and row["lo"] == 0.0 and row["hi"] == 0.0
    assert c.changed == [] and "no difference shown" in c.markdown()


def test_a_known_change_has_the_right_sign(tmp_path):
    rng = np.random.default_rng(1)
    ds = rng.uniform(20, 90, 60)
    better = np.minimum(ds + rng.uniform(2.0, 12.0, 60), 100.0)
    a = read_run(_write(tmp_path / "a", "b2d-lite", _rows(ds)), "A")
    b = read_run(_write(tmp_path / "b", "b2d-lite", _rows(better)), "B")
    row = compare(a, b).row("driving_score")
    assert 0.0 < row["lo"] < row["diff"] < row["hi"]
    assert row["diff"] == pytest.approx(float((better - ds).mean()))
    worse = compare(b, a).row("driving_score")
    assert worse["hi"] < 0.0
    # a small change against large route-to-route noise: the interval holds 0
    noisy = ds + rng.normal(0.5, 20.0, 60)
    n = compare(a, read_run(_write(tmp_path / "n", "b2d-lite", _rows(noisy)), "B"))
    assert n.row("driving_score")["lo"] < 0.0 < n.row("driving_score")["hi"]


def test_infraction_counts_and_changed_routes(tmp_path):
    col = [{"kind": "collision_vehicle", "t": 3.0, "detail": "veh1"}]
    a = read_run(_write(tmp_path / "a", "smoke", [("X:1", 60.0, 100.0, col),
                                                  ("Y:2", 100.0, 100.0, [])]), "A")
    b = read_run(_write(tmp_path / "b", "smoke", [("X:1", 100.0, 100.0, []),
                                                  ("Y:2", 100.0, 100.0, [])]), "B")
    c = compare(a, b, resamples=500)
    assert c.row("collisions")["diff"] == pytest.approx(-0.5)
    assert c.changed == [("X:1", "X", 60.0, 100.0)]


def test_refusals(tmp_path):
    a = read_run(_write(tmp_path / "a", "smoke", [("X:1", 60.0, 100.0, [])]), "A")
    b = read_run(_write(tmp_path / "b", "b2d-lite", [("X:1", 60.0, 100.0, [])]), "B")
    with pytest.raises(MapleInputError, match="different suites"):
        compare(a, b)
    with pytest.raises(MapleInputError, match="no results.json"):
        read_run(tmp_path / "missing", "A")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "results.json").write_text("{not json")
    with pytest.raises(MapleInputError, match="not a readable"):
        read_run(tmp_path / "bad", "B")


def test_bootstrap_interval_is_reproducible_and_covers_the_mean():
    d = np.random.default_rng(3).normal(1.0, 2.0, 100)
    lo, hi = bootstrap_interval(d, seed=7)
    assert (lo, hi) == bootstrap_interval(d, seed=7)
    assert lo < d.mean() < hi and hi - lo < 1.5


def test_compare_cli(tmp_path):
    from typer.testing import CliRunner

    from maple.cli import app
    a = _write(tmp_path / "a", "smoke", [("X:1", 60.0, 100.0, []), ("Y:2", 80.0, 90.0, [])])
    b = _write(tmp_path / "b", "smoke", [("X:1", 70.0, 100.0, []), ("Y:2", 80.0, 90.0, [])])
    r = CliRunner().invoke(app, ["eval", "compare", str(a), str(b), "--out",
                                 str(tmp_path / "c.json")])
    assert r.exit_code == 0, r.output
    assert "| DS | 70.00 | 75.00 | +5.00 |" in r.output
    assert json.loads((tmp_path / "c.json").read_text())["routes"] == 2
