"""The files a workbench tab offers in its pickers: scene files and recordings of a folder."""

from __future__ import annotations

from pathlib import Path

from maple.scene.io import is_scene_file_name
from workbench.edits import SCENE_SUFFIXES


def list_files(root: Path | None, suffixes: tuple[str, ...]) -> list[str]:
    """Files under ``root`` (two levels deep) ending with ``suffixes``, relative, sorted."""
    if root is None or not root.is_dir():
        return []
    out = []
    for pattern in ("*", "*/*"):
        out += [p for p in root.glob(pattern) if p.is_file() and p.name.endswith(suffixes)
                and not p.name.startswith(".")]
    return sorted(str(p.relative_to(root)) for p in out)


def list_scene_files(root: Path | None) -> list[str]:
    """The scene files of :func:`list_files` (``.json`` / ``.json.gz``), without the
    ``summary.json`` that ``maple scenes generate`` / ``import`` write beside them."""
    return [name for name in list_files(root, SCENE_SUFFIXES)
            if is_scene_file_name(Path(name).name)]


__all__ = ["list_files", "list_scene_files"]
