"""maple.fileio: atomic writes honour the umask, never follow a planted link, clean up after
themselves and after killed writers (issue 13, items 8 and 9)."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import time

import pytest

from maple import fileio
from maple.fileio import atomic_write_bytes, atomic_write_text, clean_stale_temporaries


@pytest.fixture
def umask():
    """Set the process umask for one test (restored after)."""
    old = os.umask(0o022)
    yield lambda mask: os.umask(mask)
    os.umask(old)


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_mode_follows_the_umask(tmp_path, umask, mask, mode):
    umask(mask)
    path = atomic_write_bytes(tmp_path / "a.json", b"{}")
    assert stat.S_IMODE(path.stat().st_mode) == mode
    atomic_write_text(path, "[]")  # replacing keeps to the umask too
    assert stat.S_IMODE(path.stat().st_mode) == mode and path.read_text() == "[]"


def test_replaces_atomically_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "sub" / "x.txt"
    atomic_write_text(path, "one")
    atomic_write_text(path, "two")
    assert path.read_text() == "two"
    assert sorted(p.name for p in path.parent.iterdir()) == ["x.txt"]


def test_a_failed_write_leaves_the_old_file(tmp_path):
    path = tmp_path / "x.txt"
    atomic_write_text(path, "old")
    with pytest.raises(TypeError):
        atomic_write_bytes(path, "not bytes")  # type: ignore[arg-type]
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.txt"]


def test_a_link_planted_at_the_temporary_name_is_not_followed(tmp_path, monkeypatch):
    outside = tmp_path / "outside.txt"
    outside.write_text("precious")
    folder = tmp_path / "out"
    folder.mkdir()
    planted = ".x.txt.1.aaaaaaaa.tmp"
    (folder / planted).symlink_to(outside)
    names = iter([planted, ".x.txt.1.bbbbbbbb.tmp"])
    monkeypatch.setattr(fileio, "temp_name", lambda final: next(names))
    atomic_write_text(folder / "x.txt", "new")
    assert outside.read_text() == "precious"
    assert (folder / "x.txt").read_text() == "new" and not (folder / "x.txt").is_symlink()
    assert (folder / planted).is_symlink()  # someone else's file: left alone


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _temp(folder, name, pid, age_s, token="0123456789ab"):
    path = folder / f".{name}.{pid}.{token}.tmp"
    path.write_bytes(b"x" * 100)
    t = time.time() - age_s
    os.utime(path, (t, t))
    return path


def test_stale_temporaries_of_the_same_target_are_removed_at_the_next_write(tmp_path):
    dead = _dead_pid()
    stale = _temp(tmp_path, "m.json", dead, 120)  # writer gone, two minutes old
    young = _temp(tmp_path, "m.json", dead, 5, token="aaaaaaaaaaaa")  # maybe still renaming
    live = _temp(tmp_path, "m.json", os.getpid(), 3600)  # a running writer's
    ancient = _temp(tmp_path, "m.json", os.getpid(), 2 * 86400, token="bbbbbbbbbbbb")
    other = _temp(tmp_path, "other.json", dead, 3600)  # another target's
    old_style = tmp_path / ".m.json.k3j4h5g6.tmp"  # an earlier maple's (no pid)
    old_style.write_bytes(b"x")
    os.utime(old_style, (time.time() - 3600, time.time() - 3600))
    atomic_write_text(tmp_path / "m.json", "{}")
    left = {p.name for p in tmp_path.iterdir()}
    assert stale.name not in left and ancient.name not in left
    assert {young.name, live.name, other.name, old_style.name, "m.json"} <= left
    assert clean_stale_temporaries(tmp_path, "m.json", now=time.time() + 2 * 86400) != []
    assert {p.name for p in tmp_path.iterdir()} == {"m.json", other.name}


def test_prefix_cleaning_covers_every_target_of_a_stem(tmp_path):
    dead = _dead_pid()
    a = _temp(tmp_path, "step_00000002.json", dead, 120)
    b = _temp(tmp_path, "step_00000002.0123456789ab.safetensors", dead, 120)
    c = _temp(tmp_path, "model.json", dead, 120)
    removed = clean_stale_temporaries(tmp_path, "step_", prefix=True)
    assert sorted(removed) == sorted([a, b]) and c.exists()
