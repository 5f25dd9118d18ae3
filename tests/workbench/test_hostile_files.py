"""Files the workbench writes and reads against hostile input: recording streams released,
temporary files that never follow a planted link, names with NUL bytes or too long, cut
recordings, the CLI leaving nothing behind on a usage error."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import rerun as rr

from maple.errors import MapleInputError
from workbench.action_queue import ActionQueue
from workbench.edits import safe_path
from workbench.recordings import check_complete, read_recording
from workbench.rerun.rollout_logger import RolloutLogger
from workbench.tempfiles import new_temp

BIN = Path(sys.executable).parent


def _threads() -> int:
    return len(os.listdir("/proc/self/task"))  # native threads too (rerun's are not Python's)


def test_closed_loggers_release_their_threads(tmp_path):
    RolloutLogger(tmp_path / "warm.rrd").close()
    before = _threads()
    for i in range(20):
        with RolloutLogger(tmp_path / f"{i}.rrd") as log:
            log.stream.log("world/x", rr.Points3D([[0.0, 0.0, 0.0]]))
    assert _threads() <= before + 1  # each held 4 threads (2 its own, 2 its blueprint's)
    data = read_recording(tmp_path / "19.rrd")
    assert data.has_blueprint and "world/x" in data.entities


def test_new_temp_never_follows_a_planted_link(tmp_path):
    victim = tmp_path / "victim"
    victim.write_text("keep")
    final = tmp_path / "recs" / "out.rrd"
    final.parent.mkdir()
    (final.parent / "out.rrd.partial.rrd").symlink_to(victim)
    tmps = {new_temp(final) for _ in range(50)}
    assert len(tmps) == 50
    for t in tmps:
        assert t.parent == final.parent and t.is_file() and not t.is_symlink()
        assert t.stat().st_size == 0 and t.name.startswith(".out.rrd.")
    assert victim.read_text() == "keep"


@pytest.mark.parametrize(("name", "why"), [
    ("a\x00b.rrd", "control character"), ("x" * 300 + ".rrd", "too long"),
    ("a\nb.rrd", "control character"), ("", "needed"), ("../x.rrd", "outside"),
])
def test_bad_names_are_a_clear_message(tmp_path, name, why):
    with pytest.raises(MapleInputError, match=why) as err:
        safe_path(name, tmp_path, (".rrd",))
    assert err.value.field == "path"


def test_check_complete_refuses_every_cut(tmp_path):
    path = tmp_path / "whole.rrd"
    with RolloutLogger(path) as log:
        log.stream.log("world/x", rr.Points3D([[1.0, 2.0, 3.0]]))
    check_complete(path)
    data = path.read_bytes()
    cut = tmp_path / "cut.rrd"
    for n in range(13, len(data), max(1, len(data) // 97)):
        cut.write_bytes(data[:n])
        with pytest.raises(MapleInputError, match="truncated"):
            check_complete(cut)
    cut.write_bytes(b"nonsense" * 10)
    with pytest.raises(MapleInputError, match="not a Rerun recording"):
        check_complete(cut)


def test_action_queue_coalesces_keyed_bursts_and_bounds_the_rest():
    gate, ran = threading.Event(), []

    def action(tag: str):
        def fn() -> None:
            gate.wait(10)
            ran.append(tag)
        return fn

    q = ActionQueue(lambda fn: fn(), limit=4)
    try:
        assert q.submit(action("first"), "scene")  # running, held by the gate
        deadline = time.monotonic() + 10
        while q.pending() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert q.pending() == 0 and not q.idle()
        for i in range(200):
            assert q.submit(action(f"gen{i}"), "scene")
        assert q.submit(action("undo1")) and q.submit(action("undo2"))
        assert q.submit(action("export"), "export")
        assert not q.submit(action("undo3"))  # 4 waiting: refused
        assert q.submit(action("gen-last"), "scene")  # a pending key still coalesces
        assert q.pending() == 4 and q.coalesced == 200 and q.refused == 1
        gate.set()
        assert q.wait_idle(10)
        assert ran == ["first", "undo1", "undo2", "export", "gen-last"]
    finally:
        q.stop()
    assert not q.submit(action("late"))


def test_record_leaves_nothing_on_a_usage_error(tmp_path):
    out = tmp_path / "rec" / "x.rrd"
    r = subprocess.run([str(BIN / "maple-workbench"), "record", "--scene", "HighwayCutIn@3",
                        "-o", str(out), "--planner", "default", "--planner", "bogus"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "--planner" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists() and not (out.parent.exists() and list(out.parent.iterdir()))


def test_open_refuses_a_truncated_recording(tmp_path):
    whole = tmp_path / "whole.rrd"
    with RolloutLogger(whole) as log:
        log.stream.log("world/x", rr.Points3D([[1.0, 2.0, 3.0]]))
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(whole.read_bytes()[:-100])
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = subprocess.run([str(BIN / "maple-workbench"), "open", str(cut), "--port", "1"],
                       capture_output=True, text=True, timeout=120, env=env)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith("error:") and "cut.rrd" in lines[0] and "truncated" in lines[0]
