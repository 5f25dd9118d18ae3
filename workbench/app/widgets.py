"""Small helpers over viser's GUI handles shared by the panels."""

from __future__ import annotations

from typing import Any


def set_options(dropdown: Any, options: list[str]) -> None:
    """Assign a dropdown's options unless they are the same (viser sends them every time)."""
    if tuple(dropdown.options) != tuple(options):
        dropdown.options = options


def css(rgb: tuple[int, int, int]) -> str:
    return "rgb({}, {}, {})".format(*rgb)


__all__ = ["css", "set_options"]
