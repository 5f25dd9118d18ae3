"""The web server against hostile input, as a user (or another web page) meets it: a real
``maple-workbench serve`` process on 127.0.0.1, driven by a raw websocket client
(:mod:`tests.workbench.viser_ws`) that speaks viser's protocol as a browser tab does."""

from __future__ import annotations

import os
import subprocess
import time

import pytest
import websockets.exceptions

from maple.errors import MapleInputError
from tests.workbench.test_serve import BIN, _free_port, _serve, _stop
from tests.workbench.viser_ws import Tab, connect, is_download
from workbench.web_server import OriginPolicy, check_bind, normalize_origin

FRIEND = "http://friend.example.com:9000"


def _serve_fails(*args, timeout: float = 60.0) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.monotonic()
    r = subprocess.run([str(BIN / "maple-workbench"), "serve", *map(str, args)],
                       capture_output=True, text=True, timeout=timeout)
    return r, time.monotonic() - t0


@pytest.mark.parametrize("host", ["999.1.1.1", "192.0.2.1", "no-such-host.invalid"])
def test_a_host_that_cannot_be_bound_exits_2_at_once(host, tmp_path):
    """999.1.1.1 hung forever after viser gave up on its ports; 192.0.2.1 (TEST-NET-1) is
    resolvable but no address of this machine."""
    r, took = _serve_fails("--host", host, "--scenes", tmp_path / "s", "--recordings",
                           tmp_path / "r")
    assert r.returncode == 2, r.stderr
    assert took < 5.0, f"took {took:.1f} s"
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --host:") and host in lines[0]
    assert "MAPLE workbench at" not in r.stdout and "bound to" not in r.stdout + r.stderr
    assert not (tmp_path / "s").exists()  # nothing made before the check


@pytest.mark.parametrize(("args", "field"), [
    (["--threads", "-5"], "--threads"),
    (["--allow-origin", "evil.example.com"], "--allow-origin"),
    (["--allow-origin", "http://x.example.com/page"], "--allow-origin"),
    (["--port", "0"], "--port"),
])
def test_bad_serve_options_are_one_line(args, field, tmp_path):
    r, took = _serve_fails(*args, "--scenes", tmp_path / "s")
    assert r.returncode == 2 and took < 5.0, (r.stderr, took)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and field in lines[0], lines


def test_scenes_that_is_a_file_names_scenes(tmp_path):
    f = tmp_path / "scenes.json"
    f.write_text("{}")
    r, _ = _serve_fails("--scenes", f, "--port", str(_free_port()))
    assert r.returncode == 2, r.stderr
    line = r.stderr.strip().splitlines()[-1]
    assert "--scenes" in line and "not a folder" in line and "--port" not in line


def test_check_bind_and_origins():
    assert "127.0.0.1" in check_bind("127.0.0.1")
    with pytest.raises(MapleInputError, match="--host"):
        check_bind("192.0.2.1")
    with pytest.raises(MapleInputError, match="--host"):
        check_bind("a\x00b")
    assert normalize_origin("HTTP://Friend.Example.com:80/") == "http://friend.example.com"
    assert normalize_origin("http://[::1]:8080") == "http://[::1]:8080"
    p = OriginPolicy.make("127.0.0.1", [FRIEND])
    for ok in ("http://127.0.0.1:8080", "http://localhost:8080", "http://[::1]:8080", FRIEND,
               None):
        assert p.allows(ok, 8080), ok
    for bad in ("http://evil.example.com", "http://127.0.0.1:8081", "https://localhost:8080",
                "null", "http://localhost:8080.evil.example.com", "http://friend.example.com"):
        assert not p.allows(bad, 8080), bad
    assert OriginPolicy.make("127.0.0.1", allow_any=True).allows("http://evil.example.com", 1)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """One real server for the tests below (a start costs ~15 s on a small machine)."""
    tmp = tmp_path_factory.mktemp("web")
    port = _free_port()
    p, line = _serve("--port", port, "--scene", "HighwayCutIn@0", "--scenes", tmp / "scenes",
                     "--recordings", tmp / "recs", "--allow-origin", FRIEND)
    url = line.split(" at ", 1)[1].split()[0]
    yield p, url, tmp
    code, err = _stop(p)
    assert code == 0 and "Traceback" not in err, err[-3000:]


def _ready(tab: Tab, timeout: float = 120.0) -> None:
    tab.wait_for(lambda m: "Ready:" in str(m.get("updates", {}).get("_markdown", "")),
                 timeout)


def _threads(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/task"))


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _settle(pid: int, quiet_s: float = 1.5, timeout: float = 120.0) -> None:
    """Waits until the server uses (almost) no CPU for ``quiet_s``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        c0 = _cpu_s(pid)
        time.sleep(quiet_s)
        if _cpu_s(pid) - c0 < 0.1 * quiet_s:
            return
    raise AssertionError("the server never went idle")


@pytest.mark.slow
def test_foreign_origin_is_refused_before_any_gui(server):
    p, url, _ = server
    port = url.rsplit(":", 1)[1]
    for origin in ("http://evil.example.com", f"http://evil.example.com:{port}",
                   f"http://127.0.0.1:{int(port) + 1}", "null"):
        with pytest.raises(websockets.exceptions.InvalidStatus) as err:
            connect(url, origin=origin)
        assert err.value.response.status_code == 403, origin
    # the served page's own origins, its loopback aliases, an allowed one: the full GUI
    for origin in (f"http://127.0.0.1:{port}", f"http://localhost:{port}", FRIEND, None):
        with Tab(url, origin=origin) as tab:
            tab.button("Generate")
    assert p.poll() is None


@pytest.mark.slow
def test_twenty_exports_leave_the_thread_count_alone(server):
    p, url, tmp = server
    with Tab(url) as tab:
        export = tab.button("Export comparison (.rrd)")
        _ready(tab)

        def one() -> None:
            n = len(tab.messages)
            tab.click(export)
            tab.wait_for(is_download, 60, start=n)

        one()  # the first one starts the lazily made threads (torch, rerun)
        _settle(p.pid)
        before = _threads(p.pid)
        for _ in range(20):
            one()
        _settle(p.pid)
        after = _threads(p.pid)
    assert after <= before + 2, (before, after)  # it was 4 more per export
    recs = tmp / "recs"
    assert (recs / "comparison.rrd").is_file()
    assert not [f.name for f in recs.iterdir() if f.name != "comparison.rrd"]


@pytest.mark.slow
def test_export_through_a_planted_link_and_bad_names(server, tmp_path):
    """A link planted at the old temporary name is never followed; a NUL byte or a
    300-character name is a message in the page, not an internal error."""
    p, url, tmp = server
    recs = tmp / "recs"
    recs.mkdir(exist_ok=True)
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    (recs / "planted.rrd.partial.rrd").symlink_to(victim)
    with Tab(url) as tab:
        export = tab.button("Export comparison (.rrd)")
        name_box = tab.wait_for(lambda m: m.get("type") == "GuiTextMessage"
                                and m["props"]["label"] == "Export as")["uuid"]
        _ready(tab)

        def export_as(name: str) -> dict:
            n = len(tab.messages)
            tab.set_value(name_box, name)
            tab.click(export)
            return tab.wait_for(lambda m: is_download(m) or "Not applied" in str(m), 60,
                                start=n)

        assert is_download(export_as("planted.rrd"))
        for bad, why in (("a\x00b.rrd", "control character"), ("x" * 300 + ".rrd", "too long")):
            m = export_as(bad)
            assert not is_download(m) and why in str(m) and "internal error" not in str(m), m
    assert victim.read_text() == "keep me"
    assert (recs / "planted.rrd").is_file() and not (recs / "planted.rrd").is_symlink()
    (recs / "planted.rrd.partial.rrd").unlink()
    (recs / "planted.rrd").unlink()
    assert p.poll() is None


@pytest.mark.slow
def test_a_burst_of_generate_clicks_is_coalesced(server):
    """200 clicks on Generate cost about what two do (95 s of server CPU before), and a new
    tab is served at once afterwards."""
    p, url, _ = server
    with Tab(url) as tab:
        gen = tab.button("Generate")
        _ready(tab)
        _settle(p.pid)
        c0 = _cpu_s(p.pid)
        n = len(tab.messages)
        tab.click(gen)
        tab.wait_for(lambda m: "generated" in str(m), 60, start=n)
        _settle(p.pid)
        one = max(_cpu_s(p.pid) - c0, 0.05)
        c1 = _cpu_s(p.pid)
        for _ in range(200):
            tab.click(gen)
        tab.pump(1.0)
        _settle(p.pid)
        burst = _cpu_s(p.pid) - c1
    assert burst < 4 * one + 2.0, (burst, one)
    t0 = time.monotonic()
    with Tab(url) as late:
        _ready(late)
    assert time.monotonic() - t0 < 30.0
