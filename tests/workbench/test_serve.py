"""`maple-workbench serve` as a user runs it: a real server process on 127.0.0.1."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from maple.configio import config_to_dict
from maple.model import MapleModel
from maple.train.checkpoint import save_checkpoint
from tests.train.test_trainer import tiny_config

BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ctrl_c_stops() -> None:
    """In the child: Ctrl-C (SIGINT) raises KeyboardInterrupt even when the test suite runs as
    a background job, whose children inherit SIGINT ignored (the shell's rule for ``cmd &``)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _serve(*args) -> tuple[subprocess.Popen, str]:
    p = subprocess.Popen([str(BIN / "maple-workbench"), "serve", *map(str, args)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=_ctrl_c_stops)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        line = p.stdout.readline()
        if "MAPLE workbench at" in line:
            return p, line
        if p.poll() is not None:
            raise AssertionError(f"serve exited: {p.stderr.read()[-2000:]}")
    p.kill()
    raise AssertionError("serve did not start")


def _stop(p: subprocess.Popen) -> tuple[int, str]:
    p.send_signal(signal.SIGINT)
    try:
        _, err = p.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        p.kill()
        _, err = p.communicate()
    return p.returncode, err


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ckpt")
    cfg = tiny_config(tmp)
    model = MapleModel(cfg.model, cfg.sample)
    return save_checkpoint(tmp / "run" / "model", model.state_dict(), None,
                           {"config": config_to_dict(cfg), "stage": "sft", "step": 0})


@pytest.mark.slow
def test_serve_untrained_answers_on_loopback(tmp_path):
    port = _free_port()
    p, line = _serve("--port", port, "--scene", "HighwayCutIn@0", "--scenes", tmp_path / "s",
                     "--recordings", tmp_path / "r")
    try:
        assert f"http://127.0.0.1:{port}" in line and "untrained" in line
        with urllib.request.urlopen(f"http://127.0.0.1:{port}", timeout=10) as r:
            assert r.status == 200
    finally:
        code, err = _stop(p)
    assert "no --checkpoint: serving an untrained model" in err
    assert "Traceback" not in err and code == 0


@pytest.mark.slow
def test_serve_checkpoint(tmp_path, checkpoint):
    port = _free_port()
    p, line = _serve("--checkpoint", checkpoint, "--port", port, "--scenes", tmp_path / "s",
                     "--recordings", tmp_path / "r", "--scene", "Accident@1")
    try:
        assert "models: run" in line
        with urllib.request.urlopen(f"http://127.0.0.1:{port}", timeout=10) as r:
            assert r.status == 200
    finally:
        code, err = _stop(p)
    assert "untrained" not in err and code == 0


def test_serve_bad_input_is_one_clear_line(tmp_path):
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(b"not a recording")
    junk = tmp_path / "model.json"
    junk.write_text("{")
    cases = [
        (["--checkpoint", tmp_path / "missing.json"], "missing.json"),
        (["--checkpoint", junk], "model.json"),
        (["--recording", bad], "bad.rrd"),
        (["--port", "70000"], "--port"),
        (["--scene", "NoSuchType@1"], "NoSuchType"),
    ]
    for args, what in cases:
        r = subprocess.run([str(BIN / "maple-workbench"), "serve", *map(str, args),
                            "--scenes", str(tmp_path / "s")], capture_output=True, text=True,
                           timeout=120)
        assert r.returncode == 2, (args, r.stderr[-1500:])
        assert "Traceback" not in r.stderr and what in r.stderr, (args, r.stderr)
        assert r.stderr.strip().splitlines()[-1].startswith("error:")


@pytest.mark.slow
def test_serve_port_in_use(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        p, line = _serve("--port", port, "--scene", "HighwayCutIn@0", "--scenes",
                         tmp_path / "s", "--recordings", tmp_path / "r")
        try:  # the next free port, and the user is told
            assert f"127.0.0.1:{port}" not in line
            url = line.split(" at ", 1)[1].split()[0]
            with urllib.request.urlopen(url, timeout=10) as r:
                assert r.status == 200
        finally:
            code, err = _stop(p)
    assert f"port {port} is in use" in err and code == 0
