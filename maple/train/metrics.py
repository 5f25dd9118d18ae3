"""Training metrics as JSON lines, and a running-mean meter.

One record per line: ``{"step": 10, "stage": "sft", "loss/sft": 0.41, "opt/lr": 0.0002}``.
Keys are stable and slash-named (``loss/<stage>``, ``opt/lr``, ``opt/grad_norm``,
``perf/samples_per_s``, ``perf/step_s``, plus the stage's own). Non-finite values are written as
``null``. Only the main rank writes.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

from maple.errors import MapleInputError
from maple.fileio import atomic_write_text


class MetricsWriter:
    """Appends one JSON object per :meth:`write` to ``path`` and flushes it.

    With ``enabled=False`` (any rank but the main one) it writes nothing and creates no file.
    """

    def __init__(self, path: str | Path, enabled: bool = True):
        self.path = Path(path)
        self.enabled = enabled
        self._file: IO[str] | None = None

    def write(self, step: int, stage: str, metrics: Mapping[str, float]) -> None:
        """Append ``{"step", "stage", **metrics}`` (values as floats, non-finite as null)."""
        if not self.enabled:
            return
        if self._file is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "a", encoding="utf-8")  # kept open across writes
        record: dict[str, Any] = {"step": int(step), "stage": stage}
        for key, value in metrics.items():
            record[key] = _finite_or_none(value)
        self._file.write(json.dumps(record, allow_nan=False) + "\n")
        self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> MetricsWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _finite_or_none(value: Any) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def read_metrics(path: str | Path) -> list[dict[str, Any]]:
    """Every record of a metrics file, in order. An incomplete last line (a run killed while
    writing) is skipped; any other bad line raises :class:`MapleInputError`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MapleInputError("metrics file not found", source=path) from None
    lines = text.split("\n")
    records = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            if number == len(lines):  # no newline after it: cut off mid-write
                continue
            raise MapleInputError(
                "not a JSON object", source=path, field=f"line {number}"
            ) from None
        if not isinstance(record, dict):
            raise MapleInputError("not a JSON object", source=path, field=f"line {number}")
        records.append(record)
    return records


def trim_metrics(path: str | Path, stage: str, from_step: int) -> None:
    """Drop the records of ``stage`` with ``step >= from_step`` (a resumed run rewrites them);
    the file is rewritten atomically. A missing file is left missing."""
    path = Path(path)
    if not path.is_file():
        return
    kept = [
        r
        for r in read_metrics(path)
        if not (r.get("stage") == stage and int(r.get("step", -1)) >= from_step)
    ]
    atomic_write_text(path, "".join(json.dumps(r, allow_nan=False) + "\n" for r in kept))


class Meter:
    """Running means of named values (e.g. the metrics of the steps since the last log)."""

    def __init__(self) -> None:
        self._sums: dict[str, float] = {}
        self._counts: dict[str, float] = {}

    def update(self, values: Mapping[str, float], weight: float = 1.0) -> None:
        """Add ``values`` (each counted ``weight`` times)."""
        for key, value in values.items():
            self._sums[key] = self._sums.get(key, 0.0) + float(value) * weight
            self._counts[key] = self._counts.get(key, 0.0) + weight

    def means(self) -> dict[str, float]:
        """The mean of each key since the last :meth:`reset`."""
        return {k: self._sums[k] / self._counts[k] for k in self._sums if self._counts[k] > 0}

    def reset(self) -> None:
        self._sums.clear()
        self._counts.clear()

    def __len__(self) -> int:
        return len(self._sums)
