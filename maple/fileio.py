"""Atomic file writes: the one writer every module of maple uses for a file it replaces.

:func:`atomic_write_bytes` writes ``data`` to a new temporary file beside the target, named
``.<name>.<pid>.<token>.tmp``, created with ``O_CREAT | O_EXCL | O_NOFOLLOW`` (it never follows
or reuses a file or link planted at that name) and mode ``0o666`` less the process umask (the
kernel applies it, as for any ``open``); it flushes and fsyncs the file, renames it over the
target (one ``rename``: a reader sees the old file or the new one, never a part) and fsyncs the
folder. On any failure the temporary file is removed and the target is left as it was.

A process killed mid-write leaves its temporary file behind. Every write first removes the
stale temporaries *of the same target name* in that folder (:func:`clean_stale_temporaries`):
one whose pid is not a running process on this machine and that is more than
:data:`STALE_DEAD_PID_S` seconds old, and any older than :data:`STALE_ANY_S` (a pid reused by
another process, a file system shared with another machine, or a temporary of an earlier maple
without a pid in its name). A temporary of a live writer younger than that is never touched.
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
import time
from pathlib import Path

STALE_DEAD_PID_S = 60.0
"""A temporary whose writer's pid is gone is removed once it is this many seconds old."""
STALE_ANY_S = 24 * 3600.0
"""A temporary is removed once it is this many seconds old, whatever its pid."""

_TEMP = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.(?P<token>[0-9a-f]{8,})\.tmp$")


def temp_name(final_name: str) -> str:
    """The name of a new temporary file for ``final_name``: ``.<name>.<pid>.<token>.tmp``."""
    return f".{final_name}.{os.getpid()}.{secrets.token_hex(6)}.tmp"


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Replace ``path`` with ``data`` atomically (see the module docstring); returns ``path``.

    The parent folder is created when missing. Errors (``OSError``) propagate unchanged after
    the temporary file is removed.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = write_temp(path, data)
    try:
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    return path


def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """:func:`atomic_write_bytes` of ``text`` encoded with ``encoding``."""
    return atomic_write_bytes(path, text.encode(encoding))


def write_temp(final: Path, data: bytes) -> Path:
    """``data`` in a new fsync'd temporary file beside ``final`` (removed again on failure);
    returns its path. Stale temporaries of ``final``'s name are cleaned first."""
    fd, tmp = _open_temp(final)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return tmp


def clean_stale_temporaries(folder: str | Path, name: str, *, prefix: bool = False,
                            now: float | None = None) -> list[Path]:
    """Remove the stale temporary files of target ``name`` in ``folder`` (the rule is in the
    module docstring); ``prefix=True``: of every target whose name starts with ``name``.
    Returns the files removed; a folder that cannot be listed is left alone."""
    folder = Path(folder)
    now = time.time() if now is None else now
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        fname = entry.name
        if not (fname.startswith("." + name) and fname.endswith(".tmp")):
            continue
        m = _TEMP.match(fname)
        if m is not None:
            target = m.group("name")
            if not (target.startswith(name) if prefix else target == name):
                continue
        elif not (prefix or fname.startswith(f".{name}.")):
            continue  # an older maple's temporary (no pid), or another target's
        try:
            st = entry.stat(follow_symlinks=False)
        except OSError:
            continue
        age = now - st.st_mtime
        dead = m is not None and not _pid_alive(int(m.group("pid")))
        if age > STALE_ANY_S or (dead and age > STALE_DEAD_PID_S):
            with contextlib.suppress(OSError):
                os.unlink(entry.path)
                removed.append(Path(entry.path))
    return removed


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, OverflowError):
        return False  # no such process (or no such pid at all)
    except OSError:
        return True  # e.g. PermissionError: another user's running process
    return True


def new_temp(final: Path) -> Path:
    """A new empty temporary file beside ``final`` for a writer that opens its output by path
    (rerun's file sink), created like :func:`atomic_write_bytes`'s (``O_EXCL | O_NOFOLLOW``,
    an unpredictable name, the umask applied; the folder is created when missing; stale
    temporaries of ``final``'s name removed first). Fill it, then :func:`replace_temp`.
    Raises :class:`OSError`."""
    final.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _open_temp(final)
    os.close(fd)
    return tmp


def _open_temp(final: Path) -> tuple[int, Path]:
    """A new temporary file beside ``final``, open for writing: ``O_CREAT | O_EXCL |
    O_NOFOLLOW`` under a fresh :func:`temp_name` (mode 0666 less the umask), after removing
    the stale temporaries of ``final``'s name. Raises :class:`OSError`."""
    clean_stale_temporaries(final.parent, final.name)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
    flags |= getattr(os, "O_CLOEXEC", 0)
    for _ in range(100):
        tmp = final.parent / temp_name(final.name)
        try:
            return os.open(tmp, flags, 0o666), tmp  # the umask applies
        except FileExistsError:
            continue  # a name taken (a planted file or link): draw another
    raise FileExistsError(f"no free temporary name beside {final}")


def replace_temp(tmp: Path, final: Path) -> None:
    """Rename ``tmp`` over ``final`` (atomic; a link at ``final`` is replaced itself)."""
    os.replace(tmp, final)
    fsync_dir(final.parent)


def fsync_dir(folder: str | Path) -> None:
    """fsync a folder (so a rename in it is durable); silently skipped where not allowed."""
    with contextlib.suppress(OSError):  # not every platform / file system allows it
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
