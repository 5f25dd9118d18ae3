"""Reading ``.rrd`` files (rerun-sdk 0.41, ``rerun.chunk.RrdReader``; ``rerun.dataframe`` no
longer exists): the message framing (:func:`check_complete`), the chunks of a recording or
blueprint store (:func:`read_chunks`, reading a file whose last message was cut off up to its
last complete one), the chunks as per-entity column tables (:func:`chunk_tables`), the entity
paths (:func:`list_entities`) and the stored layout (:func:`read_blueprint`). Bad files raise
:class:`~maple.errors.MapleInputError` naming the file. :mod:`workbench.recordings` decodes
MAPLE's recordings on top of this.
"""

from __future__ import annotations

import struct
import tempfile
import warnings
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from maple.errors import MapleInputError

_SKIP = ("rerun.controls.RowId", "log_time")


def _complete_prefix(path: Path) -> int | None:
    """Byte length of the leading complete messages of an .rrd stream (None: not an rrd)."""
    data = path.read_bytes()
    if len(data) < 12 or data[:4] != b"RRF2":
        return None
    off = 12
    while off + 16 <= len(data):
        kind, length = struct.unpack_from("<QQ", data, off)
        if kind == 0 or off + 16 + length > len(data):
            break
        off += 16 + length
    return off


FOOTER_MAGIC = b"RRF2FOOT"
_TRAILER = 32  # after the end message: footer offset, length, checksum, magic, version


def check_complete(path: str | Path) -> None:
    """Raises :class:`MapleInputError` unless ``path`` is a whole ``.rrd`` stream: every
    message complete, and where the end-of-stream message is present, the footer after it.
    A writer killed between messages leaves a file without end message that passes (it holds
    every message it wrote); a file cut inside a message or its footer (a copy cut short, a
    disk that filled up) does not. Reads only the message headers."""
    path = Path(path)
    try:
        size = path.stat().st_size
        with path.open("rb") as f:
            head = f.read(12)
            if len(head) < 12 or head[:4] != b"RRF2":
                raise MapleInputError("not a Rerun recording (no RRF2 header)", source=path)
            off = 12
            while off < size:
                f.seek(off)
                hdr = f.read(16)
                if len(hdr) < 16:
                    break
                kind, length = struct.unpack("<QQ", hdr)
                end = off + 16 + length
                if end > size:
                    break
                if kind == 0:  # end of stream: the footer follows
                    f.seek(end)
                    tail = f.read(_TRAILER)
                    if len(tail) == _TRAILER and tail[-12:-4] == FOOTER_MAGIC:
                        off = end + _TRAILER
                        if off < size:  # a second stream appended
                            f.seek(off)
                            if f.read(4) != b"RRF2":
                                break
                            off += 12
                        continue
                    break
                off = end
            else:
                return
    except OSError as err:
        raise MapleInputError(f"cannot read it: {err.strerror or err}", source=path) from None
    raise MapleInputError(f"truncated: the recording is cut off at byte {size} inside the "
                          f"message at byte {off} (an incomplete copy or a full disk?)",
                          source=path)


def read_chunks(path: Path, store: str = "recording") -> tuple[Any, list]:
    """(store entry, chunks) of the first recording (or blueprint) store of ``path``."""
    import rerun.chunk as rc

    def read(p: Path) -> tuple[Any, list]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "no footer/manifest": a killed writer
            reader = rc.RrdReader(str(p))
            entries = reader.recordings() if store == "recording" else reader.blueprints()
            if not entries:
                return None, []
            return entries[0], reader.stream(store=entries[0]).to_chunks()

    if not path.exists():
        raise MapleInputError("no such recording file", source=path)
    if not path.is_file():
        raise MapleInputError("not a file", source=path)
    try:
        return read(path)
    except Exception as err:  # noqa: BLE001 - rerun raises RuntimeError / ValueError
        first = err
    # a message cut off mid-write (the writer was killed): read the complete ones
    n = _complete_prefix(path)
    if n and n > 12 and n < path.stat().st_size:
        with tempfile.TemporaryDirectory() as tmp:
            cut = Path(tmp) / "cut.rrd"
            cut.write_bytes(path.read_bytes()[:n])
            try:
                return read(cut)
            except Exception:  # noqa: BLE001
                pass
    raise MapleInputError(f"not a readable Rerun recording ({first})", source=path) from None


def chunk_tables(chunks: list) -> dict[str, dict[str, list]]:
    """entity path (without the leading '/') -> column name -> values (rows of all chunks;
    ``__static`` tells static rows; a column a chunk lacks holds None there)."""
    parts: dict[str, list[tuple[dict[str, list], int]]] = defaultdict(list)
    for ch in chunks:
        rb = ch.to_record_batch()
        cols = {n: rb.column(n).to_pylist() for n in rb.schema.names if n not in _SKIP}
        cols["__static"] = [bool(ch.is_static)] * rb.num_rows
        parts[str(ch.entity_path).lstrip("/")].append((cols, rb.num_rows))
    out: dict[str, dict[str, list]] = {}
    for ent, pieces in parts.items():
        names = {n for cols, _ in pieces for n in cols}
        out[ent] = {n: [v for cols, rows in pieces for v in cols.get(n, [None] * rows)]
                    for n in names}
    return out


def list_entities(path: str | Path, *, blueprint: bool = False) -> list[str]:
    """Sorted entity paths of the recording in ``path`` (``blueprint``: of its blueprint)."""
    _, chunks = read_chunks(Path(path), "blueprint" if blueprint else "recording")
    return sorted({str(ch.entity_path).lstrip("/") for ch in chunks})


@dataclass(frozen=True)
class ViewInfo:
    """One view of a stored blueprint: ``kind`` its class (``Spatial3D``, ``TimeSeries``,
    ``TextDocument``, ``TextLog``, ...), ``name`` its title, ``origin`` its entity path (no
    leading '/')."""

    kind: str
    name: str
    origin: str


@dataclass(frozen=True)
class BlueprintInfo:
    """The blueprint a viewer opens a file with (the newest blueprint store of the file):
    ``timeline`` the time panel's timeline (None: not set), ``views`` every view."""

    timeline: str | None
    views: list[ViewInfo]
    stores: int
    """How many blueprint stores the file holds (each ``send_blueprint`` adds one)."""


def read_blueprint(path: str | Path) -> BlueprintInfo | None:
    """The newest blueprint of ``path`` (the one sent last, by log time), None without one."""
    import rerun.chunk as rc

    path = Path(path)
    read_chunks(path, "blueprint")  # a clear error for a bad file
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = rc.RrdReader(str(path))
        stores = [reader.stream(store=e).to_chunks() for e in reader.blueprints()]
    if not stores:
        return None

    def newest(chunks: list) -> int:
        """The store's latest log time (ns)."""
        times = [int(v) for ch in chunks for rb in (ch.to_record_batch(),)
                 if "log_time" in rb.schema.names
                 for v in rb.column("log_time").cast("int64").to_pylist() if v is not None]
        return max(times, default=0)

    tabs = chunk_tables(max(stores, key=newest))
    timeline = None
    tp = tabs.get("time_panel", {}).get("TimePanelBlueprint:timeline")
    if tp and tp[-1] is not None:
        timeline = str(tp[-1][0] if isinstance(tp[-1], list) else tp[-1])
    views = []
    for ent, tab in sorted(tabs.items()):
        kind = tab.get("ViewBlueprint:class_identifier")
        if not ent.startswith("view/") or not kind:
            continue
        name, origin = (tab.get(f"ViewBlueprint:{c}", [None])[-1] for c in ("display_name",
                                                                            "space_origin"))
        views.append(ViewInfo(str(_first(kind[-1])), str(_first(name) or ""),
                              str(_first(origin) or "").lstrip("/")))
    return BlueprintInfo(timeline, views, len(stores))


def _first(v: Any) -> Any:
    return v[0] if isinstance(v, list) and v else v


__all__ = ["FOOTER_MAGIC", "BlueprintInfo", "ViewInfo", "check_complete", "chunk_tables",
           "list_entities", "read_blueprint", "read_chunks"]
