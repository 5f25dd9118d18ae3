"""The undo stack of a scene's edits."""

from __future__ import annotations

from maple.scene.types import Scene
from workbench.edits.apply import apply_edit
from workbench.edits.kinds import Edit


class EditHistory:
    """The original scene, the edits applied since, and the scene after each (undo stack).

    :meth:`apply` leaves the history unchanged when the edit is invalid (it raises).
    """

    def __init__(self, original: Scene):
        self.original = original
        self._scenes: list[Scene] = [original]
        self._edits: list[Edit] = []

    @property
    def current(self) -> Scene:
        return self._scenes[-1]

    @property
    def edits(self) -> tuple[Edit, ...]:
        return tuple(self._edits)

    @property
    def can_undo(self) -> bool:
        return bool(self._edits)

    def apply(self, edit: Edit) -> Scene:
        scene = apply_edit(self.current, edit)
        self._scenes.append(scene)
        self._edits.append(edit)
        return scene

    def undo(self) -> Scene:
        """Drops the last edit (nothing to undo: no change); returns the current scene."""
        if self._edits:
            self._scenes.pop()
            self._edits.pop()
        return self.current

    def reset(self) -> Scene:
        """Back to the original scene; returns it."""
        self._scenes, self._edits = [self.original], []
        return self.original


__all__ = ["EditHistory"]
