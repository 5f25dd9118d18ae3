"""Output paths of the commands: checked before any work starts, created only after.

A command that writes a folder (``generate --out``, ``import --out``, ``eval --out``) or a file
(``render -o``) first refuses a path that exists as the wrong kind or cannot be written (with
:class:`~maple.errors.MapleInputError` naming the flag and the path), so a mistake costs no
work and leaves nothing behind; an ``OSError`` while writing becomes the same one-line error.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from maple.errors import MapleInputError


def _writable_ancestor(path: Path, flag: str) -> None:
    """The nearest existing folder above ``path`` must be a folder we can create files in
    (probed with a temporary file, which also catches root on a read-only or virtual file
    system such as /proc)."""
    parent = path.absolute().parent
    while not parent.exists() and not parent.is_symlink():
        parent = parent.parent
    if not parent.is_dir():
        raise MapleInputError(f"{parent} is not a folder", source=path, field=flag)
    try:
        with tempfile.TemporaryFile(dir=parent):
            pass
    except OSError as err:
        raise MapleInputError(f"cannot write in {parent} ({err.strerror})", source=path,
                              field=flag) from None


def check_output_dir(path: Path, flag: str) -> None:
    """Refuses an output folder that exists as something else or cannot be created; creates
    nothing."""
    if path.exists() or path.is_symlink():
        if not path.is_dir():
            raise MapleInputError("exists and is not a folder", source=path, field=flag)
        _writable_ancestor(path / "x", flag)
        return
    _writable_ancestor(path, flag)


def check_output_file(path: Path, flag: str) -> None:
    """Refuses an output file that exists as a folder (or other non-file) or cannot be
    written; creates nothing."""
    if path.is_dir():
        raise MapleInputError("is a folder, expected a file name", source=path, field=flag)
    if path.exists() and not path.is_file():
        raise MapleInputError("exists and is not a regular file", source=path, field=flag)
    _writable_ancestor(path, flag)


def make_dir(path: Path, flag: str) -> None:
    """Creates ``path`` (and its parents); an ``OSError`` becomes a one-line error."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise MapleInputError(f"cannot create the folder ({err.strerror})", source=path,
                              field=flag) from None


def writing_error(err: OSError, path: Path) -> MapleInputError:
    """The one-line error for ``err``, raised while writing under ``path``."""
    return MapleInputError(f"cannot write ({err.strerror})", source=err.filename or path)
