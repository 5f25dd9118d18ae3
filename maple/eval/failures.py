"""The routes a previous evaluation failed (``maple eval --rerun-failures PREV/results.json``):
a quick check after a fix runs only those."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from maple.errors import MapleInputError

MAX_RESULTS_BYTES = 64 << 20


@dataclass(frozen=True)
class Failures:
    """``suite`` the previous run's suite, ``route_ids`` its failed routes in its order (a route
    fails when it is not a success: not completed, or completed with an infraction),
    ``routes`` how many it ran."""

    suite: str
    route_ids: tuple[str, ...]
    routes: int


def read_failures(path: str | Path) -> Failures:
    """The failed routes of a ``results.json`` that ``maple eval`` wrote; a missing, malformed
    or foreign file raises :class:`MapleInputError` naming it."""
    path = Path(path)
    if path.is_dir():
        path = path / "results.json"
    try:
        if path.stat().st_size > MAX_RESULTS_BYTES:
            raise MapleInputError(f"larger than {MAX_RESULTS_BYTES >> 20} MiB", source=path,
                                  field="--rerun-failures")
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise MapleInputError("no such file", source=path, field="--rerun-failures") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise MapleInputError(f"not a results.json of maple eval ({err})", source=path,
                              field="--rerun-failures") from None
    rows = doc.get("per_route") if isinstance(doc, dict) else None
    suite = doc.get("suite") if isinstance(doc, dict) else None
    if not isinstance(rows, list) or not isinstance(suite, str):
        raise MapleInputError("not a results.json of maple eval (no suite / per_route)",
                              source=path, field="--rerun-failures")
    failed = []
    for k, r in enumerate(rows):
        if not (isinstance(r, dict) and isinstance(r.get("route_id"), str)
                and isinstance(r.get("success"), bool)):
            raise MapleInputError(f"per_route[{k}] has no route_id / success", source=path,
                                  field="--rerun-failures")
        if not r["success"]:
            failed.append(r["route_id"])
    return Failures(suite, tuple(failed), len(rows))


__all__ = ["Failures", "read_failures"]
