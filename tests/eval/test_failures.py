"""``maple eval --rerun-failures PREV/results.json``: only the routes that failed before."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from maple.errors import MapleInputError
from maple.eval.failures import read_failures

BIN = Path(sys.executable).parent


def write_results(path: Path, rows: list[dict], suite: str = "smoke") -> Path:
    path.write_text(json.dumps({"suite": suite, "per_route": rows}))
    return path


def test_the_failed_routes_are_the_ones_without_success(tmp_path):
    p = write_results(tmp_path / "results.json", [
        {"route_id": "A:1", "success": True}, {"route_id": "B:2", "success": False},
        {"route_id": "C:3", "success": False}])
    f = read_failures(p)
    assert f.suite == "smoke" and f.route_ids == ("B:2", "C:3") and f.routes == 3
    assert read_failures(tmp_path).route_ids == f.route_ids  # the folder works too


def test_bad_previous_results_are_refused(tmp_path):
    (tmp_path / "cut.json").write_text('{"suite": "smoke", "per_')
    (tmp_path / "other.json").write_text('{"loss": 1.0}')
    write_results(tmp_path / "rows.json", [{"route_id": "A:1"}])
    for name, what in (("missing.json", "no such file"), ("cut.json", "not a results.json"),
                       ("other.json", "no suite"), ("rows.json", r"per_route\[0\]")):
        with pytest.raises(MapleInputError, match=what) as e:
            read_failures(tmp_path / name)
        assert e.value.field == "--rerun-failures"


@pytest.mark.slow
def test_rerun_failures_runs_only_the_failed_routes(tmp_path):
    first, second = tmp_path / "first", tmp_path / "second"
    r = subprocess.run([str(BIN / "maple"), "eval", "--suite", "smoke", "--policy", "cv",
                        "--out", str(first)], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    before = json.loads((first / "results.json").read_text())
    failed = [x["route_id"] for x in before["per_route"] if not x["success"]]
    assert failed, "constant velocity should fail a smoke route"
    r = subprocess.run([str(BIN / "maple"), "eval", "--policy", "cv", "--rerun-failures",
                        str(first / "results.json"), "--out", str(second)],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    after = json.loads((second / "results.json").read_text())
    assert [x["route_id"] for x in after["per_route"]] == failed
    assert after["suite"] == "smoke" and f"running {len(failed)}" in r.stderr
    bad = subprocess.run([str(BIN / "maple"), "eval", "--policy", "cv", "--suite", "b2d-lite",
                          "--rerun-failures", str(first)], capture_output=True, text=True,
                         timeout=300)
    assert bad.returncode == 2 and "leave --suite out" in bad.stderr
