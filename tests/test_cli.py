"""The `maple` CLI as a user runs it: real processes, exit codes, no tracebacks."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from maple.scene.io import load_scene, save_scene
from tests.helpers import tiny_scene


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "maple.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=300)


def test_info_on_malformed_file_exits_2_without_traceback(tmp_path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"schema": "maple.scene", "version": 1, "meta": {')
    r = run("scenes", "info", str(bad))
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert str(bad) in r.stderr and "not valid JSON" in r.stderr


def test_info_on_wrong_version_names_field(tmp_path) -> None:
    p = save_scene(tiny_scene(), tmp_path / "s.json")
    doc = json.loads(p.read_text())
    doc["version"] = 7
    p.write_text(json.dumps(doc))
    r = run("scenes", "info", str(p))
    assert r.returncode == 2
    assert "version" in r.stderr and "Traceback" not in r.stderr


def test_info_and_render_on_a_scene(tmp_path) -> None:
    p = save_scene(tiny_scene(), tmp_path / "s.json.gz")
    r = run("scenes", "info", str(p), "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["agents"]["total"] == 4
    assert info["agents"]["by_role"]["ego"] == 1
    assert info["map"]["lanes"] == 2 and info["map"]["traffic_lights"] == 1
    out = tmp_path / "s.png"
    r = run("scenes", "render", str(p), "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_render_bad_step_is_a_clear_error(tmp_path) -> None:
    p = save_scene(tiny_scene(), tmp_path / "s.json")
    r = run("scenes", "render", str(p), "--step", "5000", "-o", str(tmp_path / "x.png"))
    assert r.returncode == 2 and "--step" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x.png").exists()


def test_generate_unknown_type_lists_valid_ones(tmp_path) -> None:
    r = run("scenes", "generate", "--types", "Nope", "--n", "1", "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    assert "Nope" in r.stderr and "HighwayCutIn" in r.stderr and "Traceback" not in r.stderr


def test_generate_duration_sets_the_scene_length(tmp_path) -> None:
    out = tmp_path / "long"
    r = run("scenes", "generate", "--types", "HighwayCutIn", "--n", "1", "--duration", "24",
            "--out", str(out))
    assert r.returncode == 0, r.stderr
    scene = load_scene(next(out.glob("*.json.gz")))
    assert scene.agents.num_steps == 241  # 24 s at 10 Hz, both ends
    for bad in ("3", "nan", "1e6"):
        r = run("scenes", "generate", "--n", "1", "--duration", bad, "--out", str(tmp_path / bad))
        assert r.returncode == 2 and "--duration" in r.stderr and "Traceback" not in r.stderr
        assert not (tmp_path / bad).exists()


@pytest.mark.slow
def test_generate_then_info(tmp_path) -> None:
    out = tmp_path / "scenes"
    r = run("scenes", "generate", "--n", "3", "--seed", "5", "--out", str(out))
    assert r.returncode == 0, r.stderr
    files = sorted(out.glob("*.json.gz"))
    assert len(files) == 3
    for f in files:
        load_scene(f).validate()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenes"] == 3
    assert "3 scenes" in r.stdout
    r = run("scenes", "info", str(out))
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("scenario  ") == 3


REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
needs_real = pytest.mark.skipif(not REAL.is_dir(),
                                reason=f"real samples not found under {REAL}")


@needs_real
@pytest.mark.parametrize("fmt,sub,agents", [("av2", "av2", 56), ("womd", "womd", 62)])
def test_import_real_then_info_and_render(tmp_path, fmt, sub, agents) -> None:
    out = tmp_path / fmt
    r = run("scenes", "import", "--format", fmt, str(REAL / sub), "--out", str(out))
    assert r.returncode == 0, r.stderr
    (scene_file,) = sorted(out.glob("*.json.gz"))
    r = run("scenes", "info", str(scene_file), "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["source"] == fmt and info["agents"]["total"] == agents
    assert info["agents"]["by_role"]["ego"] == 1 and info["agents"]["by_role"]["reactive"] == 8
    png = tmp_path / f"{fmt}.png"
    r = run("scenes", "render", str(scene_file), "-o", str(png), "--size", "256")
    assert r.returncode == 0, r.stderr
    assert png.stat().st_size > 1000


def test_import_bench2drive_clip(tmp_path) -> None:
    from tests.data.b2d_fixture import write_clip

    clip = write_clip(tmp_path / "clips", num_frames=20)
    out = tmp_path / "b2d"
    r = run("scenes", "import", "--format", "bench2drive", str(clip), "--out", str(out))
    assert r.returncode == 0, r.stderr
    (scene_file,) = sorted(out.glob("*.json.gz"))
    scene = load_scene(scene_file)
    assert scene.meta.source == "bench2drive" and scene.num_steps == 20
    r = run("scenes", "render", str(scene_file), "-o", str(tmp_path / "b.png"), "--size", "256")
    assert r.returncode == 0, r.stderr


def test_import_unknown_format_and_bad_path(tmp_path) -> None:
    r = run("scenes", "import", "--format", "nuscenes", str(tmp_path), "--out", str(tmp_path))
    assert r.returncode == 2 and "nuscenes" in r.stderr and "av2" in r.stderr
    r = run("scenes", "import", "--format", "womd", str(tmp_path / "missing"), "--out",
            str(tmp_path / "o"))
    assert r.returncode == 2 and "Traceback" not in r.stderr


# -- issue 13: outputs of the wrong kind, unwritable outputs, absurd inputs: one line, exit 2,
# nothing written


def _one_line_error(r: subprocess.CompletedProcess, *words: str) -> None:
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])


def _tree(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def test_outputs_of_the_wrong_kind_are_refused_before_any_work(tmp_path) -> None:
    scene = save_scene(tiny_scene(), tmp_path / "s.json")
    (tmp_path / "DIR.png").mkdir()
    (tmp_path / "FILE").write_text("keep")
    before = _tree(tmp_path)
    _one_line_error(run("scenes", "render", str(scene), "-o", str(tmp_path / "DIR.png")),
                    "DIR.png", "--output", "is a folder")
    _one_line_error(run("scenes", "generate", "--n", "1", "--out", str(tmp_path / "FILE")),
                    "FILE", "--out", "not a folder")
    _one_line_error(run("scenes", "generate", "--n", "1",
                        "--out", str(tmp_path / "FILE" / "sub")), "is not a folder")
    _one_line_error(run("scenes", "import", "--format", "womd", str(scene),
                        "--out", str(tmp_path / "FILE")), "--out", "not a folder")
    # eval: refused before the routes run (the smoke suite would take seconds per route)
    r = run("eval", "--suite", "smoke", "--policy", "cv", "--out", str(tmp_path / "FILE"))
    _one_line_error(r, "FILE", "--out")
    assert _tree(tmp_path) == before
    assert (tmp_path / "FILE").read_text() == "keep"


def test_unwritable_outputs_are_one_line(tmp_path) -> None:
    scene = save_scene(tiny_scene(), tmp_path / "s.json")
    _one_line_error(run("scenes", "render", str(scene), "-o", "/proc/x.png"), "/proc/x.png")
    _one_line_error(run("scenes", "generate", "--n", "1", "--out", "/proc/x"), "/proc/x")
    _one_line_error(run("scenes", "import", "--format", "womd", str(scene), "--out", "/proc/x"),
                    "/proc/x", "--out")
    _one_line_error(run("eval", "--suite", "smoke", "--policy", "cv", "--out", "/proc/x/e"),
                    "/proc/x/e", "--out")
    assert not Path("/proc/x").exists()


def test_generate_with_no_types_creates_nothing(tmp_path) -> None:
    out = tmp_path / "o"
    _one_line_error(run("scenes", "generate", "--types", ",,,", "--n", "1", "--out", str(out)),
                    "--types", "HighwayCutIn")
    assert not out.exists()


def test_generate_n_beyond_the_limit_is_refused_at_once(tmp_path) -> None:
    out = tmp_path / "o"
    r = run("scenes", "generate", "--n", "100000000", "--out", str(out))
    _one_line_error(r, "--n", "100,000,000", "MAPLE_MAX_SCENES")
    assert not out.exists()


def test_absurd_scene_values_are_one_line_errors(tmp_path) -> None:
    doc = json.loads((save_scene(tiny_scene(num_steps=11), tmp_path / "s.json")).read_text())
    cases = {
        "dt": (lambda d: d["meta"].update(dt=1e-300), "meta.dt"),
        "planner": (lambda d: d["agents"][1].update(planner=500), "agents[1].planner"),
        "lanes": (lambda d: d["map"]["lanes"][0]["centerline"][0].__setitem__(0, 1e200),
                  "map.lanes[0].centerline[0]"),
        "ego": (lambda d: d["agents"][0].update(x=[(v + 1) * 1e15 for v in d["agents"][0]["x"]]),
                "agents[0].x[0]"),
    }
    for name, (fn, field) in cases.items():
        d = json.loads(json.dumps(doc))
        fn(d)
        p = tmp_path / f"{name}.json"
        p.write_text(json.dumps(d))
        _one_line_error(run("scenes", "info", str(p)), str(p), field)
        png = tmp_path / f"{name}.png"
        _one_line_error(run("scenes", "render", str(p), "-o", str(png)), field)
        assert not png.exists()


def test_max_agents_flag_and_environment(tmp_path) -> None:
    p = save_scene(tiny_scene(), tmp_path / "s.json")
    _one_line_error(run("scenes", "info", str(p), "--max-agents", "3"),
                    "agents: 4 is more than the limit of 3")
    r = subprocess.run([sys.executable, "-m", "maple.cli", "scenes", "info", str(p)],
                       capture_output=True, text=True, timeout=300,
                       env={**os.environ, "MAPLE_MAX_AGENTS": "2"})
    _one_line_error(r, "MAPLE_MAX_AGENTS")
    r = run("scenes", "info", str(p), "--max-agents", "4", "--max-decompressed-mb", "1")
    assert r.returncode == 0, r.stderr
