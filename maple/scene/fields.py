"""Strict reading of JSON input files, shared by the scene loader and the dataset importers.

Two pieces:

- :func:`read_json` / :func:`parse_json`: a JSON file (optionally gzip-compressed) parsed with
  NaN / Infinity rejected; every failure (missing file, directory, unreadable, corrupt or
  truncated gzip, empty file, invalid JSON, nesting too deep) becomes one
  :class:`~maple.errors.SceneFormatError` naming the file.
- :class:`FieldReader`: typed access to the parsed value. Every check that fails raises
  :class:`~maple.errors.SceneFormatError` naming the field path (``"map.lanes[3].id"``) and,
  when the reader is bound to a source file, the file.
"""

from __future__ import annotations

import gzip
import io
import json
import math
import os
import stat
import zlib
from enum import Enum
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from maple.errors import SceneFormatError
from maple.limits import current as current_limits
from maple.limits import how_to_raise

GZIP_MAGIC = b"\x1f\x8b"
FILE_NOT_FOUND = "file not found"
MAX_INT = 2**62  # larger integers are rejected (ids, counts and indices are far smaller)
_MISSING: Any = object()

E = TypeVar("E", bound=Enum)


# --------------------------------------------------------------------------------------------
# Files


def _reject_constant(name: str) -> float:
    raise SceneFormatError(f"non-finite number {name} is not allowed", field="<json>")


def parse_json(raw: bytes | str, source: str | Path = "<string>", *,
               allow_nan: bool = False) -> Any:
    """Parses JSON text; :class:`SceneFormatError` naming ``source`` on any failure.

    NaN / Infinity constants are rejected unless ``allow_nan`` (they then parse as floats and
    :meth:`FieldReader.num` still refuses them where a finite number is needed).
    """
    if not raw.strip():
        raise SceneFormatError("not valid JSON (empty file)", source=source)
    try:
        if allow_nan:
            return json.loads(raw)
        return json.loads(raw, parse_constant=_reject_constant)
    except SceneFormatError as err:
        raise err.with_source(source) from None
    except ValueError as err:  # JSONDecodeError, UnicodeDecodeError, int digit limit
        raise SceneFormatError(f"not valid JSON ({err})", source=source) from None
    except RecursionError:
        raise SceneFormatError("not valid JSON (nested too deeply)", source=source) from None


def _too_big(path: Path, what: str, cap: int) -> SceneFormatError:
    return SceneFormatError(f"{what} more than the limit of {cap / 2**20:g} MiB "
                            f"({how_to_raise('max_decompressed_mb')})", source=path)


def read_bytes(path: str | Path, max_bytes: int | None = None) -> bytes:
    """The bytes of ``path``; :class:`SceneFormatError` naming it when it cannot be read or
    holds more than ``max_bytes`` (read no further than that)."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            if max_bytes is None:
                return fh.read()
            if stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
                if os.fstat(fh.fileno()).st_size > max_bytes:
                    raise _too_big(path, "file holds", max_bytes)
                raw = fh.read()
            else:  # a device or pipe: read in chunks, no further than the limit
                chunks, total = [], 0
                while total <= max_bytes and (chunk := fh.read(1 << 20)):
                    chunks.append(chunk)
                    total += len(chunk)
                raw = b"".join(chunks)
    except FileNotFoundError:
        raise SceneFormatError(FILE_NOT_FOUND, source=path) from None
    except IsADirectoryError:
        raise SceneFormatError("is a directory, expected a JSON file", source=path) from None
    except OSError as err:
        raise SceneFormatError(f"cannot read ({err.strerror})", source=path) from None
    if len(raw) > max_bytes:
        raise _too_big(path, "file holds", max_bytes)
    return raw


def gunzip(raw: bytes, path: str | Path, max_bytes: int) -> bytes:
    """``raw`` gzip data decompressed in chunks, stopping as soon as it exceeds ``max_bytes``
    (a gzip bomb costs no more memory than the limit)."""
    path = Path(path)
    chunks, total = [], 0
    try:
        with gzip.GzipFile(fileobj=io.BytesIO(raw)) as gz:
            while chunk := gz.read(1 << 20):
                total += len(chunk)
                if total > max_bytes:
                    raise _too_big(path, "gzip data decompresses to", max_bytes)
                chunks.append(chunk)
    except (OSError, EOFError, zlib.error) as err:
        raise SceneFormatError(f"corrupt or truncated gzip data ({err})", source=path) from None
    return b"".join(chunks)


def read_json(path: str | Path, *, allow_gzip: bool = True, allow_nan: bool = False) -> Any:
    """The parsed JSON of ``path``; :class:`SceneFormatError` naming the file otherwise.

    With ``allow_gzip``, gzip data (recognised by its magic bytes) is decompressed first, and
    a name ending in ``.gz`` must hold gzip data. Without it the bytes are parsed as they are.
    The text (after decompression) may hold at most ``max_decompressed_mb`` of
    :mod:`maple.limits`.
    """
    path = Path(path)
    cap = current_limits().max_decompressed_bytes
    raw = read_bytes(path, cap)
    if allow_gzip:
        if raw[:2] == GZIP_MAGIC:
            raw = gunzip(raw, path, cap)
        elif path.name.endswith(".gz"):
            raise SceneFormatError("not gzip data", source=path)
    return parse_json(raw, path, allow_nan=allow_nan)


# --------------------------------------------------------------------------------------------
# Fields


def describe(v: Any) -> str:
    """A short description of a JSON value for error messages: containers by type, scalars by
    their (shortened) repr."""
    if isinstance(v, dict | list | tuple):
        return type(v).__name__
    try:
        text = repr(v)
    except ValueError:  # an int beyond Python's digit limit
        return "a huge integer"
    return text if len(text) <= 60 else text[:57] + "..."


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


class FieldReader:
    """Typed access to parsed JSON; each failure raises :class:`SceneFormatError` naming the
    field path ``f`` and, when given, ``source``.

    Field paths join with ``.`` and ``[i]``; an empty path stands for the document root.
    """

    def __init__(self, source: str | Path | None = None) -> None:
        self.source = source

    def fail(self, f: str, reason: str) -> SceneFormatError:
        """The error to raise for field ``f`` (``raise reader.fail(...)``)."""
        return SceneFormatError(reason, source=self.source, field=f)

    # -- containers ---------------------------------------------------------------------------

    def obj(self, v: Any, f: str) -> dict:
        """``v`` as a JSON object."""
        if not isinstance(v, dict):
            raise self.fail(f, f"expected an object, got {describe(v)}")
        return v

    def key(self, d: dict, k: str, f: str = "", default: Any = _MISSING) -> Any:
        """``d[k]`` (``d`` is the object at path ``f``); ``default`` when given and absent."""
        if k not in d:
            if default is _MISSING:
                raise self.fail(f"{f}.{k}" if f else k, "missing key")
            return default
        return d[k]

    def list(self, v: Any, f: str, n: int | None = None, what: str = "entries") -> list:
        """``v`` as a JSON list, of exactly ``n`` entries when ``n`` is given (the message
        calls them ``what``)."""
        if not isinstance(v, list):
            raise self.fail(f, f"expected a list, got {describe(v)}")
        if n is not None and len(v) != n:
            raise self.fail(f, f"expected {n} {what}, got {len(v)}")
        return v

    # -- scalars ------------------------------------------------------------------------------

    def str(self, v: Any, f: str) -> str:
        """``v`` as a string."""
        if not isinstance(v, str):
            raise self.fail(f, f"expected a string, got {describe(v)}")
        return v

    def bool(self, v: Any, f: str) -> bool:
        """``v`` as ``true`` / ``false``."""
        if not isinstance(v, bool):
            raise self.fail(f, f"expected true/false, got {describe(v)}")
        return v

    def int(self, v: Any, f: str) -> int:
        """``v`` as an integer (not a bool, not a float) of magnitude at most 2**62."""
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(f, f"expected an integer, got {describe(v)}")
        if abs(v) > MAX_INT:
            raise self.fail(f, f"integer {describe(v)} out of range")
        return v

    def opt_int(self, v: Any, f: str) -> int | None:
        """``v`` as an integer, or ``None`` for JSON null."""
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(f, f"expected an integer or null, got {describe(v)}")
        return self.int(v, f)

    def num(self, v: Any, f: str) -> float:
        """``v`` as a finite float (an integer is accepted)."""
        if not _is_number(v):
            raise self.fail(f, f"expected a number, got {describe(v)}")
        try:
            x = float(v)
        except OverflowError:
            raise self.fail(f, f"number {describe(v)} out of range") from None
        if not math.isfinite(x):
            raise self.fail(f, f"non-finite value {v}")
        return x

    def ident(self, v: Any, f: str) -> str:
        """An id given as an integer or a non-empty string, as a string."""
        if isinstance(v, bool) or not isinstance(v, int | str) or v == "":
            raise self.fail(f, f"expected an integer or string id, got {describe(v)}")
        return str(v)

    def int_id(self, v: Any, f: str) -> int:
        """An id given as an integer or a string of digits, as an integer."""
        s = self.ident(v, f)
        try:
            return self.int(int(s), f)
        except ValueError:
            raise self.fail(f, f"expected a numeric id, got {describe(v)}") from None

    def enum(self, v: Any, cls: type[E], f: str, *, by_value: bool = False) -> E:
        """The member of ``cls`` named ``v`` (case-insensitive), or whose value is ``v`` with
        ``by_value``; unknown names list the allowed ones."""
        s = self.str(v, f)
        try:
            return cls(s) if by_value else cls[s.upper()]
        except (KeyError, ValueError):
            allowed = ", ".join(str(e.value) if by_value else e.name.lower() for e in cls)
            raise self.fail(f, f"unknown value {describe(s)} (allowed: {allowed})") from None

    # -- lists of scalars ---------------------------------------------------------------------

    def ints(self, v: Any, f: str, *, skip_null: bool = False) -> list[int]:
        """``v`` as a list of integers (ids); ``skip_null`` drops null entries."""
        items = self.list(v, f)
        return [self.int(x, f"{f}[{i}]") for i, x in enumerate(items)
                if not (skip_null and x is None)]

    def nums(self, v: Any, f: str, n: int | None = None, *, at_least: bool = False
             ) -> np.ndarray:
        """``v`` as a float array of finite numbers: exactly ``n`` of them when ``n`` is given,
        or, with ``at_least``, the first ``n`` of a list holding at least ``n``."""
        v = self.list(v, f)
        if n is not None and (len(v) < n if at_least else len(v) != n):
            raise self.fail(f, f"expected {'at least ' if at_least else ''}{n} values, got "
                               f"{len(v)}")
        if at_least:
            v = v[:n]
        for i, x in enumerate(v):
            if not _is_number(x):
                raise self.fail(f"{f}[{i}]", f"expected a number, got {describe(x)}")
        try:
            arr = np.asarray(v, dtype=np.float64).reshape(len(v))
        except (OverflowError, ValueError) as err:
            raise self.fail(f, f"bad numbers ({err})") from None
        if not np.all(np.isfinite(arr)):
            i = int(np.argwhere(~np.isfinite(arr))[0][0])
            raise self.fail(f"{f}[{i}]", "non-finite value")
        return arr

    def point(self, v: Any, f: str) -> np.ndarray:
        """``v`` as one ``[x, y]`` point, shape (2,)."""
        return self.nums(v, f, 2)

    def points(self, v: Any, f: str, min_points: int = 0, exact: int | None = None
               ) -> np.ndarray:
        """``v`` as a (P, 2) array from ``[[x, y], ...]``, with at least ``min_points`` and,
        when given, exactly ``exact`` points."""
        v = self.list(v, f)
        if exact is not None and len(v) != exact:
            raise self.fail(f, f"expected {exact} points, got {len(v)}")
        if len(v) < min_points:
            raise self.fail(f, f"needs at least {min_points} points, got {len(v)}")
        out = np.zeros((len(v), 2), dtype=np.float64)
        for i, p in enumerate(v):
            out[i] = self.nums(p, f"{f}[{i}]", 2)
        return out

    def xy(self, v: Any, f: str) -> tuple[float, float]:
        """An object ``{"x": .., "y": .., ...}`` as ``(x, y)`` (other keys are ignored)."""
        d = self.obj(v, f)
        return self.num(self.key(d, "x", f), f + ".x"), self.num(self.key(d, "y", f), f + ".y")

    def xy_points(self, v: Any, f: str) -> np.ndarray:
        """``v`` as a (P, 2) array from a list of ``{"x", "y", ...}`` objects."""
        items = self.list(v, f)
        return np.array([self.xy(p, f"{f}[{i}]") for i, p in enumerate(items)],
                        dtype=np.float64).reshape(-1, 2)
