"""maple.limits: defaults, environment overrides, set_limits / override_limits."""

from __future__ import annotations

import dataclasses
import os

import pytest

from maple import limits
from maple.errors import MapleInputError


def test_defaults_are_the_documented_ones(monkeypatch) -> None:
    for f in dataclasses.fields(limits.Limits):
        monkeypatch.delenv(limits.env_name(f.name), raising=False)
    lim = limits.current()
    assert lim == limits.Limits()
    assert (lim.max_abs_position_m, lim.max_size_m, lim.max_speed_mps) == (1e6, 30.0, 100.0)
    assert (lim.max_steps, lim.min_dt_s, lim.max_dt_s) == (100_000, 0.01, 1.0)
    assert lim.max_decompressed_bytes == 64 * 2**20
    # every limit has a docstring (they are the reference of the README's table)
    src = open(limits.__file__).read()
    for f in dataclasses.fields(limits.Limits):
        assert f'    {f.name}: ' in src and '"""' in src.split(f"    {f.name}: ", 1)[1][:200]


def test_environment_raises_a_limit(monkeypatch) -> None:
    monkeypatch.setenv("MAPLE_MAX_AGENTS", "20000")
    monkeypatch.setenv("MAPLE_MAX_SPEED_MPS", "250.5")
    lim = limits.current()
    assert lim.max_agents == 20000 and isinstance(lim.max_agents, int)
    assert lim.max_speed_mps == 250.5


@pytest.mark.parametrize("value", ["abc", "-3", "0", "nan", "inf", "1.5"])
def test_bad_environment_value_names_the_variable(monkeypatch, value) -> None:
    monkeypatch.setenv("MAPLE_MAX_AGENTS", value)
    with pytest.raises(MapleInputError) as e:
        limits.current()
    assert "MAPLE_MAX_AGENTS" in str(e.value) and "max_agents" in str(e.value)


def test_min_dt_above_max_dt_is_refused(monkeypatch) -> None:
    monkeypatch.setenv("MAPLE_MIN_DT_S", "2")
    with pytest.raises(MapleInputError, match="min_dt_s"):
        limits.current()


def test_set_limits_reaches_the_environment_and_override_restores(monkeypatch) -> None:
    monkeypatch.delenv("MAPLE_MAX_AGENTS", raising=False)
    with limits.override_limits(max_agents=7) as lim:
        assert lim.max_agents == 7
        assert os.environ["MAPLE_MAX_AGENTS"] == "7"  # spawned workers see it
    assert "MAPLE_MAX_AGENTS" not in os.environ
    assert limits.current().max_agents == limits.Limits().max_agents


def test_set_limits_refuses_unknown_names_and_bad_values() -> None:
    with pytest.raises(MapleInputError, match="unknown limit"):
        limits.set_limits(max_bananas=3)
    with pytest.raises(MapleInputError, match="--max-agents"):
        limits.set_limits(max_agents=-1)
    assert limits.set_limits(max_agents=None) == limits.current()  # None: unchanged
