"""Reading a safetensors file with its size bounded by its own header (before any data is read).

A safetensors file is an 8-byte little-endian header length ``n``, ``n`` bytes of JSON header
(``{name: {"dtype", "shape", "data_offsets": [start, end]}, "__metadata__": {...}}``) and the
tensor data, whose size is the largest end offset. :func:`read_tensor_file` opens a regular file
only (never blocking on a FIFO or reading a device such as ``/dev/zero``), caps the header at
:data:`MAX_HEADER_BYTES` and refuses a file whose size differs from ``8 + n + data``: a
truncated file, appended bytes and a header that claims more than the file holds all fail
before the data is read. (safetensors checks dtypes, shapes and offsets when it parses.)
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

from maple.errors import MapleInputError

MAX_HEADER_BYTES = 100 * 2**20
"""A tensor file's safetensors header is at most this large (safetensors' own limit)."""


def read_tensor_file(path: Path) -> bytes:
    """The bytes of the safetensors file at ``path``, read only once its size matches what its
    header describes; any problem raises :class:`MapleInputError` naming ``path``."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise MapleInputError("checkpoint weights file is missing", source=path) from None
    except OSError as e:
        raise MapleInputError(f"cannot read ({e.strerror or e})", source=path) from None
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(f.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise MapleInputError("not a regular file", source=path, field="weights")
        size = st.st_size
        first = f.read(8)
        if len(first) < 8:
            raise MapleInputError(f"{size} bytes: too short for a safetensors file "
                                  "(truncated)", source=path)
        n = int.from_bytes(first, "little")
        if n > MAX_HEADER_BYTES or n > size - 8:
            raise MapleInputError(
                f"the safetensors header claims {n} bytes, more than "
                f"{'the file holds' if n <= MAX_HEADER_BYTES else 'the 100 MiB limit'} "
                "(truncated or not a safetensors file)", source=path)
        header = f.read(n)
        expected = 8 + n + _data_bytes(header, path)
        if size != expected:
            raise MapleInputError(
                f"the file is {size} bytes, its safetensors header describes {expected} "
                "(truncated, or extra bytes)", source=path)
        rest = f.read(expected - 8 - n + 1)
    data = first + header + rest
    if len(data) != expected:
        raise MapleInputError("the file changed while being read", source=path)
    return data


def _data_bytes(header: bytes, path: Path) -> int:
    """The size of the tensor data a safetensors header describes (its largest end offset)."""
    try:
        doc = json.loads(header.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        raise MapleInputError("the safetensors header is not valid JSON (not a safetensors "
                              "file)", source=path) from None
    if not isinstance(doc, dict):
        raise MapleInputError("the safetensors header is not an object", source=path)
    end = 0
    for name, info in doc.items():
        if name == "__metadata__":
            continue
        offsets = info.get("data_offsets") if isinstance(info, dict) else None
        if not (isinstance(offsets, list) and len(offsets) == 2
                and all(type(o) is int and o >= 0 for o in offsets)
                and offsets[0] <= offsets[1]):
            raise MapleInputError(f"the safetensors header has bad data_offsets for "
                                  f"{str(name)[:60]!r}", source=path)
        end = max(end, offsets[1])
    return end
