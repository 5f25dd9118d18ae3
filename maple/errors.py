"""Project exception types.

Every mistake in user input (a scene file, a dataset folder, a config key, a CLI argument) is
raised as a :class:`MapleInputError` naming *where* (file) and *what* (field). The CLI turns
it into one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

from pathlib import Path


class MapleError(Exception):
    """Base class of every error the project raises on purpose."""


class MapleInputError(MapleError, ValueError):
    """Bad user input: names the source (file or other origin) and the offending field.

    ``str(err)`` reads ``"<source>: <field>: <reason>"``.
    """

    def __init__(self, reason: str, *, source: str | Path | None = None, field: str | None = None):
        self.reason = reason
        self.source = None if source is None else str(source)
        self.field = field
        parts = [p for p in (self.source, field, reason) if p]
        super().__init__(": ".join(parts))

    def with_source(self, source: str | Path) -> MapleInputError:
        """The same error, attributed to ``source`` (used when a loader learns the file name)."""
        return MapleInputError(self.reason, source=source, field=self.field)


class SceneFormatError(MapleInputError):
    """A scene file (or a real-data file being imported) is malformed."""

    def with_source(self, source: str | Path) -> SceneFormatError:
        return SceneFormatError(self.reason, source=source, field=self.field)
