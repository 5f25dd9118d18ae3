"""Where the workbench writes a scene: a path checked to stay inside a root folder."""

from __future__ import annotations

from pathlib import Path

from maple.errors import MapleInputError
from maple.scene.io import save_scene
from maple.scene.types import Scene

SCENE_SUFFIXES = (".json", ".json.gz")
MAX_NAME_BYTES = 200
"""Longest file name the workbench writes (the file systems' limit is 255 bytes; temporary
names add a prefix and a suffix)."""
MAX_PATH_BYTES = 1024


def safe_path(path: str | Path, root: str | Path, suffixes: tuple[str, ...] = SCENE_SUFFIXES
              ) -> Path:
    """``path`` (relative names are taken inside ``root``) resolved, refused with
    :class:`MapleInputError` (field ``path``) when it leaves ``root`` or lacks a suffix."""
    text = str(path)
    if not text.strip():
        raise MapleInputError("a file name is needed", field="path")
    if any(ord(c) < 32 or ord(c) == 127 for c in text):
        raise MapleInputError(f"{text!r} holds a control character (NUL, newline, ...): not a "
                              "file name", field="path")
    if len(text.encode("utf-8", "surrogateescape")) > MAX_PATH_BYTES or any(
            len(p.encode("utf-8", "surrogateescape")) > MAX_NAME_BYTES
            for p in Path(text).parts):
        raise MapleInputError(f"{text[:40]!r}... is too long (at most {MAX_NAME_BYTES} bytes "
                              f"a name, {MAX_PATH_BYTES} in all)", field="path")
    base = Path(root).resolve()
    target = (base / Path(path)).resolve()
    if target == base or not target.is_relative_to(base):
        raise MapleInputError(f"{str(path)!r} is outside the directory {str(base)!r}",
                              field="path")
    if not target.name.endswith(suffixes):
        raise MapleInputError(f"{target.name!r} must end with one of {suffixes}", field="path")
    return target


def save_scene_json(scene: Scene, path: str | Path, root: str | Path) -> Path:
    """Writes ``scene`` atomically (:func:`maple.scene.io.save_scene`) to ``path`` inside
    ``root`` (see :func:`safe_path`); returns the resolved path."""
    return save_scene(scene, safe_path(path, root))


__all__ = ["MAX_NAME_BYTES", "MAX_PATH_BYTES", "SCENE_SUFFIXES", "safe_path", "save_scene_json"]
