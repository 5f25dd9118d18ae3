"""`maple train --log-rerun`, `maple-workbench record` and `open`, as a user runs them."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from dataclasses import replace
from pathlib import Path

import pytest

from maple.configio import config_to_dict
from tests.train.test_trainer import _to_toml, tiny_config
from workbench.recordings import read_recording

BIN = Path(sys.executable).parent


def _run(name: str, *args, **kw):
    return subprocess.run([str(BIN / name), *map(str, args)], capture_output=True, text=True,
                          timeout=600, **kw)


def _tiny_toml(tmp: Path, **loop) -> Path:
    cfg = tiny_config(tmp / "runs")
    cfg = replace(cfg, sft=replace(cfg.sft, **loop)) if loop else cfg
    p = tmp / "tiny.toml"
    p.write_text(_to_toml(config_to_dict(cfg)))
    return p


@pytest.mark.slow
def test_train_log_rerun_writes_a_recording_with_every_rollout_step(tmp_path):
    toml = _tiny_toml(tmp_path)
    rec = tmp_path / "recordings"
    r = _run("maple", "train", "--stage", "sft", "--config", toml, "--log-rerun",
             "--rerun-every", "2", "--rerun-dir", rec)
    assert r.returncode == 0, r.stderr[-2000:]
    files = list(rec.glob("*.rrd"))
    assert len(files) == 1 and files[0].name == "t-sft.rrd"
    data = read_recording(files[0])
    steps = sorted(tr.train_step for tr in data.traces)
    assert steps == [0, 2, 4]  # the first sample of every 2nd batch of 6
    tr = data.traces[0]
    # T = 4: SFT supervises frames 0..3 (Eq. sft_loss's T terms), the trace has 4 frames
    assert tr.num_frames == 4 and tr.positions.shape[1] == 4
    assert data.maps and data.has_blueprint
    assert "sft" in data.losses and "opt/lr" in data.metrics  # the stage's loss, logged


@pytest.mark.slow
def test_killed_training_leaves_a_readable_recording(tmp_path):
    toml = _tiny_toml(tmp_path, steps=400, ckpt_every=0)
    rec = tmp_path / "recordings"
    p = subprocess.Popen([str(BIN / "maple"), "train", "--stage", "sft", "--config", str(toml),
                          "--log-rerun", "--rerun-every", "1", "--rerun-dir", str(rec)],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 240
        while time.time() < deadline:
            f = rec / "t-sft.rrd"
            if f.is_file() and f.stat().st_size > 200_000:
                break
            time.sleep(1.0)
        else:
            pytest.fail("no recording grew within 240 s")
        p.send_signal(signal.SIGKILL)
        p.wait(30)
    finally:
        if p.poll() is None:
            p.kill()
    data = read_recording(rec / "t-sft.rrd")
    assert len(data.traces) >= 2 and data.traces[0].num_frames == 4


def test_record_setups_side_by_side(tmp_path):
    out = tmp_path / "case.rrd"
    r = _run("maple-workbench", "record", "--scene", "HighwayCutIn@3", "-o", out,
             "--planner", "default", "--planner", "planner=2,scorer")
    assert r.returncode == 0, r.stderr
    assert "untrained" in r.stderr
    data = read_recording(out)
    assert sorted(t.prefix for t in data.traces) == ["default", "planner_2_scorer"]
    forced = next(t for t in data.traces if t.prefix == "planner_2_scorer")
    react = forced.planner[0, 1:][forced.planner[0, 1:] >= 0]
    assert len(react) and (react == 2).all()  # planner=2 is pool id 2, named planner_2
    assert sorted(f.name for f in tmp_path.iterdir()) == ["case.rrd"]  # no temporary left


def test_record_and_open_reject_bad_input(tmp_path):
    r = _run("maple-workbench", "record", "--scene", "HighwayCutIn@3", "-o", tmp_path / "x.rrd",
             "--planner", "planner=99")
    assert r.returncode == 2 and "planner must be" in r.stderr and "Traceback" not in r.stderr
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(b"not a recording")
    r = _run("maple-workbench", "open", bad)
    assert r.returncode == 2 and "bad.rrd" in r.stderr and "Traceback" not in r.stderr


def test_open_serves_the_web_viewer_on_localhost(tmp_path):
    out = tmp_path / "case.rrd"
    assert _run("maple-workbench", "record", "--scene", "Accident@1", "-o", out).returncode == 0
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    # its own process group: the `rerun` entry point runs the viewer binary as a child, which
    # must be stopped with it (a terminal's Ctrl-C reaches the whole group the same way)
    p = subprocess.Popen([str(BIN / "maple-workbench"), "open", str(out), "--port", str(port)],
                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env,
                         start_new_session=True)
    try:
        line = p.stdout.readline()
        assert f"http://127.0.0.1:{port}/" in line
        deadline, status = time.time() + 60, None
        while time.time() < deadline and status != 200:
            try:
                status = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5).status
            except OSError:
                time.sleep(0.5)
        assert status == 200
    finally:
        os.killpg(p.pid, signal.SIGTERM)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
