"""Fuzzed `maple` command lines: random option values for `scenes info / render / generate /
import` and `eval`. A command succeeds (exit 0), or exits 2 with one line ``error: ...`` on
stderr and leaves the working folder exactly as it was. No traceback, no other exit code."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from maple.scene.io import save_scene
from tests.fuzz.runner import assert_one_line_error, run_cli, tree
from tests.helpers import tiny_scene

FUZZ = settings(max_examples=40, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

texts = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"),
                max_size=8)
numbers = st.sampled_from(["0", "-1", "1e300", "-1e300", "nan", "inf", "1e-300", "abc", "",
                           "99999999999999999999999", "3.5", "7"]) | st.integers(-10**6,
                                                                              10**6).map(str)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """A folder with a good scene, a bad one, a file, a folder named like a PNG."""
    root = tmp_path_factory.mktemp("cli")
    save_scene(tiny_scene(num_steps=31), root / "good.json.gz")
    doc = json.loads(save_scene(tiny_scene(num_steps=11), root / "tmp.json").read_text())
    (root / "tmp.json").unlink()
    doc["agents"][1]["speed"][3] = 1e300
    (root / "bad.json").write_text(json.dumps(doc))
    (root / "FILE").write_text("keep")
    (root / "DIR.png").mkdir()
    return root


def _check(r, root: Path, before: dict) -> None:
    if r.code == 0:
        return
    assert_one_line_error(r)
    assert tree(root) == before, "a failed command changed the folder"


def _path(root: Path):
    return st.sampled_from(["good.json.gz", "bad.json", "FILE", "DIR.png", "missing.json",
                            "", "/proc/x", "FILE/sub.json"]).map(
        lambda name: str(root / name) if name and not name.startswith("/") else name)


@FUZZ
@given(data=st.data())
def test_scenes_info(work, data) -> None:
    args = ["scenes", "info", data.draw(_path(work))]
    if data.draw(st.booleans()):
        args.append("--json")
    for flag in ("--max-agents", "--max-decompressed-mb"):
        if data.draw(st.booleans()):
            args += [flag, data.draw(numbers)]
    before = tree(work)
    _check(run_cli(*args), work, before)


@FUZZ
@given(data=st.data())
def test_scenes_render(work, data) -> None:
    out = data.draw(st.sampled_from(["DIR.png", "FILE", "new.png", "x.txt", "FILE/x.png",
                                     "/proc/x.png", "sub/dir/y.png"]))
    out = out if out.startswith("/") else str(work / out)
    args = ["scenes", "render", data.draw(_path(work)), "-o", out, "--size", "64"]
    for flag, strat in (("--step", numbers), ("--view", st.sampled_from(["ego", "map"]) | texts),
                        ("--span", numbers), ("--size", numbers)):
        if data.draw(st.integers(0, 3)) == 0:
            args += [flag, data.draw(strat)]
    before = tree(work)
    r = run_cli(*args)
    _check(r, work, before)
    if r.code == 0:
        assert Path(out).read_bytes()[:4] == b"\x89PNG"
        Path(out).unlink()
        for d in (work / "sub" / "dir", work / "sub"):
            if d.is_dir():
                d.rmdir()


BAD_GENERATE = {
    "--n": ["0", "-1", "abc", "1e3", "100000000", ""],
    "--types": [",,,", " , ", "Nope", "all,Nope", "\u00e9"],
    "--duration": ["nan", "inf", "-1", "3", "1e6", "abc"],
    "--format": ["xml", "JSON", "", "json.bz2"],
    "--workers": ["-1", "x"],
}


@FUZZ
@given(data=st.data())
def test_scenes_generate_with_a_bad_argument_writes_nothing(work, data) -> None:
    """One argument is always bad (so nothing is generated): exit 2, nothing created."""
    bad = data.draw(st.sampled_from(sorted(BAD_GENERATE)))
    out = data.draw(st.sampled_from(["new", "FILE", "FILE/sub", "DIR.png"]))
    args = ["scenes", "generate", "--out", str(work / out), "--n", "1", "--types",
            "HighwayCutIn", "--duration", "9", bad, data.draw(st.sampled_from(BAD_GENERATE[bad]))]
    if data.draw(st.booleans()):
        args += ["--seed", data.draw(numbers)]
    before = tree(work)
    r = run_cli(*args)
    assert_one_line_error(r)
    assert tree(work) == before


@FUZZ
@given(data=st.data())
def test_eval_refuses_a_file_as_out_before_running(work, data) -> None:
    args = ["eval", "--suite", data.draw(st.sampled_from(["smoke", "b2d-lite", "dir:" + str(work),
                                                          "nope", ""])),
            "--policy", data.draw(st.sampled_from(["cv", "expert", "maple", "x"])),
            "--out", str(work / "FILE")]
    for flag, strat in (("--replan-hz", numbers), ("--workers", numbers), ("--limit", numbers),
                        ("--agents", st.sampled_from(["log", "reactive", "x"]))):
        if data.draw(st.integers(0, 3)) == 0:
            args += [flag, data.draw(strat)]
    before = tree(work)
    r = run_cli(*args)
    assert_one_line_error(r)
    assert tree(work) == before


@pytest.mark.parametrize("args", [
    ["scenes", "info", "{root}/bad.json"],
    ["scenes", "render", "{root}/good.json.gz", "-o", "{root}/DIR.png"],
    ["scenes", "generate", "--types", ",,,", "--out", "{root}/new"],
    ["scenes", "generate", "--n", "not-a-number", "--out", "{root}/new"],
])
def test_real_process_one_line_exit_2(work, args) -> None:
    before = tree(work)
    r = subprocess.run([sys.executable, "-m", "maple.cli", *[a.format(root=work) for a in args]],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert tree(work) == before
