"""Fuzzed training configs: random ``--set key=value`` overrides (real keys and made-up ones,
absurd numbers, wrong types, paths, control characters) and random TOML files either build a
:class:`TrainConfig` or raise one MapleInputError naming the key; nothing else escapes."""

from __future__ import annotations

from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from maple.configio import field_docs, load_config
from maple.errors import MapleInputError
from maple.train.trainer import TrainConfig

KEYS = sorted(field_docs(TrainConfig))
FUZZ = settings(max_examples=120, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

NASTY_VALUES = ["1e300", "-1e300", "1e-300", "nan", "inf", "-inf", "0", "-1", "2**63",
                "9223372036854775808", "1" * 5000, "true", "none", "null", "''", '""', "[]",
                "[1, 2, 3]", "[[1]]", "{a = 1}", "{}", "1979-05-27", "../../x", "/proc/x", "a/b",
                "x\x00y", "\x1b[31m", "é", " ", "=", "[", "{", '"unterminated', "0x10", "1_000",
                "+5", ".5", "5.", "-0.0", "1e", "fp16", "cuda", "cpu", "tiny"]
keys = st.sampled_from(KEYS) | st.from_regex(r"[a-z_]{1,8}(\.[a-z_]{1,8}){0,3}", fullmatch=True) \
    | st.text(max_size=12)
values = st.sampled_from(NASTY_VALUES) | st.text(max_size=12) \
    | st.integers(-(2**70), 2**70).map(str) | st.floats().map(repr)


def _load(overrides: list[str]):
    try:
        return load_config(TrainConfig, None, overrides)
    except MapleInputError as err:
        msg = str(err)
        assert msg and "Traceback" not in msg
        return None


@FUZZ
@given(st.lists(st.tuples(keys, values), min_size=1, max_size=3))
@example([("data", "1" * 5000)])  # beyond Python's int digit limit: tomllib's ValueError
@example([("sft.lr", "1e300")])  # issue 13 item 11
def test_random_overrides_build_a_config_or_raise_maple_input_error(pairs) -> None:
    _load([f"{k}={v}" for k, v in pairs])


@settings(max_examples=60, deadline=None)
@given(st.text(max_size=40))
def test_malformed_override_strings(item) -> None:
    _load([item])


@FUZZ
@given(st.lists(st.tuples(st.sampled_from([None, *sorted({k.split(".")[0] for k in KEYS
                                                          if "." in k})]),
                          keys, values), min_size=1, max_size=4),
       st.binary(max_size=20))
@example([(None, "seed", "1" * 5000)], b"")
def test_random_toml_files(tmp_path, lines, junk) -> None:
    """A TOML file of ``[section]`` / ``key = value`` lines (and, sometimes, random bytes)."""
    text = []
    for section, k, v in lines:
        if section:
            text.append(f"[{section}]")
        text.append(f"{k.split('.')[-1]} = {v}")
    p = tmp_path / "cfg.toml"
    p.write_bytes("\n".join(text).encode("utf-8", "surrogatepass") + junk)
    try:
        load_config(TrainConfig, p)
    except MapleInputError as err:
        assert str(p) in str(err) or "--set" in str(err) or "cfg.toml" in str(err), str(err)
