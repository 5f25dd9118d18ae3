"""Every bound on user input, in one place.

A scene file, an imported log or a CLI argument can hold values that are finite but absurd
(positions at 1e300 m, a time step of 1e-300 s, 100,000 agents in a 3 MB file, a gzip bomb).
Loading checks them against :class:`Limits` before building arrays, and the error names the
field, the limit and how to raise it.

The limits in force are :func:`current`: the defaults below, each overridden by an environment
variable ``MAPLE_<FIELD>`` (``MAPLE_MAX_AGENTS=20000``). The commands that load scenes also
take ``--max-agents`` and ``--max-decompressed-mb``, which :func:`set_limits` turns into those
variables, so that worker processes see the same limits.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from maple.errors import MapleInputError

ENV_PREFIX = "MAPLE_"


@dataclass(frozen=True)
class Limits:
    """Bounds checked when scenes are loaded, imported, validated or generated."""

    max_abs_position_m: float = 1e6
    """|x| and |y| of every agent state, map point, route point and goal point (metres)."""
    max_abs_yaw_rad: float = 1000.0
    """|yaw| of every agent state (radians; unwrapped headings are accepted up to this)."""
    max_size_m: float = 30.0
    """An agent's length and width (metres)."""
    max_speed_mps: float = 100.0
    """|speed| of an agent at any step, and a lane's speed limit (m/s)."""
    max_accel_mps2: float = 1000.0
    """|acceleration| of an agent at any step (m/s^2). Importers difference logged speeds, so
    one glitch between two speeds within ``max_speed_mps`` reaches up to 1000 m/s^2 at 10 Hz:
    such values are kept (and flagged by ``scenes info``); beyond this they are absurd."""
    max_steps: int = 100_000
    """Steps of a scene (``num_steps``; at least 1)."""
    min_dt_s: float = 0.01
    """Smallest time step of a scene (seconds)."""
    max_dt_s: float = 1.0
    """Largest time step of a scene (seconds)."""
    max_planners: int = 64
    """Planner overrides index a pool of at most this many planners (ids 0 .. max-1)."""
    max_agents: int = 5_000
    """Agents in one scene (checked on the file's agent list, before any array is built)."""
    max_agent_steps: int = 5_000_000
    """Agents x steps of one scene (the size of its state arrays)."""
    max_decompressed_mb: float = 64.0
    """Largest JSON text read from one file, after gzip decompression (MiB)."""
    max_scenes: int = 1_000_000
    """Scenes one ``maple scenes generate`` may be asked for (``--n``)."""

    @property
    def max_decompressed_bytes(self) -> int:
        return int(self.max_decompressed_mb * 2**20)


def env_name(field: str) -> str:
    """The environment variable that sets limit ``field``: ``MAPLE_MAX_AGENTS``."""
    return ENV_PREFIX + field.upper()


def how_to_raise(field: str) -> str:
    """The hint appended to a limit error: which variable (or flag) raises ``field``."""
    flag = {"max_agents": "--max-agents", "max_decompressed_mb": "--max-decompressed-mb"}
    extra = f" or {flag[field]}" if field in flag else ""
    return f"raise it with {env_name(field)}{extra}"


def _parse(field: dataclasses.Field, value: object, source: str) -> int | float:
    kind = int if field.type in (int, "int") else float
    try:
        v = kind(value) if not isinstance(value, str) else kind(value.strip())
    except (TypeError, ValueError, OverflowError):
        raise MapleInputError(f"expected a positive {kind.__name__}, got {value!r}",
                              source=source, field=field.name) from None
    if isinstance(value, bool) or not (math.isfinite(v) and v > 0):
        raise MapleInputError(f"expected a positive {kind.__name__}, got {value!r}",
                              source=source, field=field.name)
    return v


def _check(lim: Limits, source: str) -> Limits:
    if lim.min_dt_s > lim.max_dt_s:
        raise MapleInputError(f"min_dt_s {lim.min_dt_s} is above max_dt_s {lim.max_dt_s}",
                              source=source, field="min_dt_s")
    return lim


def current() -> Limits:
    """The limits in force: the defaults, overridden by ``MAPLE_<FIELD>`` variables."""
    values = {}
    for f in dataclasses.fields(Limits):
        raw = os.environ.get(env_name(f.name))
        if raw is not None and raw.strip():
            values[f.name] = _parse(f, raw, env_name(f.name))
    return _check(Limits(**values), "environment")


def set_limits(**values: int | float | None) -> Limits:
    """Sets limits for this process and the workers it starts (``None`` values are skipped);
    returns the limits now in force. Unknown names and non-positive values raise
    :class:`MapleInputError`."""
    fields = {f.name: f for f in dataclasses.fields(Limits)}
    parsed = {}
    for name, value in values.items():
        if value is None:
            continue
        if name not in fields:
            raise MapleInputError(f"unknown limit (known: {', '.join(fields)})", field=name)
        parsed[name] = _parse(fields[name], value, "--" + name.replace("_", "-"))
    for name, v in parsed.items():
        os.environ[env_name(name)] = repr(v)
    return current()


@contextmanager
def override_limits(**values: int | float) -> Iterator[Limits]:
    """:func:`set_limits` for the duration of a ``with`` block (tests)."""
    saved = {name: os.environ.get(env_name(name)) for name in values}
    try:
        yield set_limits(**values)
    finally:
        for name, old in saved.items():
            if old is None:
                os.environ.pop(env_name(name), None)
            else:
                os.environ[env_name(name)] = old
