"""Temporary files for the workbench's writers that open their output by path (rerun's file
sink): :func:`maple.fileio.new_temp` (a new file beside the target, ``O_CREAT | O_EXCL |
O_NOFOLLOW``, an unpredictable name, so a file or link planted beside the target is never
followed or reused) and :func:`maple.fileio.replace_temp` (renamed over the target: a link at
the target's name is replaced, not followed), re-exported here, and :func:`write_error`.
"""

from __future__ import annotations

from pathlib import Path

from maple.errors import MapleInputError
from maple.fileio import new_temp, replace_temp


def write_error(err: OSError, path: Path, field: str) -> MapleInputError:
    """An :class:`OSError` of writing ``path`` as the user's mistake (one line)."""
    return MapleInputError(f"cannot write {path.name!r} in {str(path.parent)!r}: "
                           f"{err.strerror or err}", field=field)


__all__ = ["new_temp", "replace_temp", "write_error"]
