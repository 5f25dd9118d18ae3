"""Helpers of the fuzz suite: the `maple` CLI run in-process as a user's shell runs it, and a
snapshot of a folder to show that a failed command left it unchanged."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

from typer.testing import CliRunner


@dataclass(frozen=True)
class CliResult:
    code: int
    stdout: str
    stderr: str


def run_cli(*args: str) -> CliResult:
    """``maple ARGS`` through :func:`maple.cli.main` (exit code, stdout, stderr). Anything but
    ``SystemExit`` (a traceback for the user) propagates and fails the test. The ``MAPLE_*``
    limits a command sets (``--max-agents``) are restored afterwards."""
    from maple.cli import main

    saved = {k: v for k, v in os.environ.items() if k.startswith("MAPLE_")}
    argv = sys.argv
    with CliRunner().isolation() as streams:
        sys.argv = ["maple", *args]
        try:
            main()
            code = 0
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
        finally:
            sys.argv = argv
            for k in [k for k in os.environ if k.startswith("MAPLE_")]:
                if k not in saved:
                    del os.environ[k]
            os.environ.update(saved)
        out, err = (s.getvalue().decode("utf-8", "replace") for s in streams[:2])
    return CliResult(code, out, err)


def assert_one_line_error(r: CliResult) -> str:
    """Exit 2 with exactly one line ``error: ...`` on stderr; returns that line."""
    lines = r.stderr.strip().splitlines()
    assert r.code == 2, (r.code, r.stderr)
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert "Traceback" not in r.stderr
    return lines[0]


def tree(root: Path) -> dict[str, tuple[str, int, int]]:
    """Every path under ``root``: kind, size and mtime (a failed command must leave it so)."""
    out = {}
    for p in sorted(root.rglob("*")):
        st = p.lstat()
        kind = "link" if p.is_symlink() else "dir" if p.is_dir() else "file"
        out[str(p.relative_to(root))] = (kind, st.st_size if kind == "file" else 0,
                                         st.st_mtime_ns if kind == "file" else 0)
    return out
