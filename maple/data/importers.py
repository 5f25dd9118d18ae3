"""One entry point for the real-data loaders (what ``maple scenes import`` calls).

``import_scenes(fmt, path)`` accepts one scenario or a directory holding several:

- ``av2``: a ``scenario_<id>.parquet`` file (its ``log_map_archive_*.json`` beside it), a
  scenario folder (AV2 layout ``<id>/scenario_<id>.parquet`` + ``log_map_archive_<id>.json``),
  or a folder with such files or folders at any depth (e.g. an AV2 split).
- ``womd``: one GPUDrive JSON file, or a folder of them (``*.json`` directly inside it; the
  Nocturne / GPUDrive index files ``valid_files.json`` and ``invalid_files.json`` are skipped).
- ``bench2drive``: one clip folder (holding ``anno/``), or a folder of clip folders.
- ``commonroad``: one CommonRoad XML file, or a folder of them (``*.xml`` at any depth; needs
  the ``commonroad`` extra).
- ``av2-sensor``: one Argoverse 2 sensor log folder (holding ``annotations_with_ego.feather``),
  or a folder with such log folders at any depth.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from maple.data.av2 import load_av2
from maple.data.av2_sensor import ANNOTATIONS, is_sensor_log, load_av2_sensor
from maple.data.bench2drive import load_bench2drive
from maple.data.commonroad import load_commonroad
from maple.data.womd import load_womd
from maple.errors import MapleInputError
from maple.scene.types import Scene

FORMATS = ("av2", "womd", "bench2drive", "av2-sensor", "commonroad")
WOMD_INDEX_FILES = ("valid_files.json", "invalid_files.json")

LOADERS: dict[str, Callable[[Path], Scene]] = {
    "av2": load_av2,
    "womd": load_womd,
    "bench2drive": load_bench2drive,
    "av2-sensor": load_av2_sensor,
    "commonroad": load_commonroad,
}


def _check_format(fmt: str) -> None:
    if fmt not in FORMATS:
        raise MapleInputError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}",
                              field="format")


def _visible(p: Path) -> bool:
    return not p.name.startswith(".")


def find_sources(fmt: str, path: str | Path) -> list[Path]:
    """The scenario sources (files or clip folders) under ``path`` for ``fmt``, sorted.

    Raises :class:`MapleInputError` for an unknown format, a missing path, or a path holding
    no scenario of that format.
    """
    _check_format(fmt)
    path = Path(path)
    if not path.exists():
        raise MapleInputError("no such file or directory", source=path)
    found: list[Path]
    if fmt == "av2":
        if path.is_file():
            found = [path] if path.suffix == ".parquet" else []
        else:
            found = sorted(p for p in path.rglob("scenario_*.parquet")
                           if p.is_file() and _visible(p))
            if not found:
                found = sorted(p for p in path.glob("*.parquet") if p.is_file() and _visible(p))
        what = "no AV2 scenario parquet (scenario_<id>.parquet)"
    elif fmt == "womd":
        if path.is_file():
            found = [path] if path.suffix == ".json" else []
        else:
            found = sorted(p for p in path.glob("*.json") if p.is_file() and _visible(p)
                           and p.name not in WOMD_INDEX_FILES)
        what = "no WOMD GPUDrive JSON file (*.json)"
    elif fmt == "commonroad":
        if path.is_file():
            found = [path] if path.suffix == ".xml" else []
        else:
            found = sorted(p for p in path.rglob("*.xml") if p.is_file() and _visible(p)
                           and not p.name.startswith("solution_"))
        what = "no CommonRoad scenario (*.xml)"
    elif fmt == "av2-sensor":
        if path.is_file():
            found = [path.parent] if path.name == ANNOTATIONS else []
        elif is_sensor_log(path):
            found = [path]
        else:
            found = sorted(p.parent for p in path.rglob(ANNOTATIONS)
                           if p.is_file() and _visible(p.parent))
        what = f"no AV2 sensor log (a folder holding {ANNOTATIONS})"
    else:
        if path.is_file():
            found = []
        elif (path / "anno").is_dir():
            found = [path]
        else:
            found = sorted(p for p in path.iterdir()
                           if p.is_dir() and _visible(p) and (p / "anno").is_dir())
        what = "no Bench2Drive clip (a folder holding anno/NNNNN.json.gz)"
    if not found:
        raise MapleInputError(f"{what} found for format {fmt!r}", source=path)
    return found


def load_source(fmt: str, source: str | Path) -> Scene:
    """Loads one scenario source found by :func:`find_sources`."""
    _check_format(fmt)
    return LOADERS[fmt](Path(source))


def import_scenes(fmt: str, path: str | Path) -> list[Scene]:
    """Every scenario of format ``fmt`` at ``path`` as validated scenes, in path order.

    Raises :class:`MapleInputError` (or its subclass :class:`SceneFormatError`, naming the file
    and the field) on bad input; nothing else.
    """
    return [load_source(fmt, src) for src in find_sources(fmt, path)]
