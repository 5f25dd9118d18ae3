"""The shared strict JSON reader: files (:func:`read_json`) and typed fields (FieldReader)."""

from __future__ import annotations

import gzip
import re

import numpy as np
import pytest

from maple.errors import SceneFormatError
from maple.scene.fields import FieldReader, parse_json, read_json
from maple.scene.types import Ability, LightState

# --------------------------------------------------------------------------------------------
# Files


def _raises(fn, *args, match: str, **kw) -> SceneFormatError:
    with pytest.raises(SceneFormatError) as info:
        fn(*args, **kw)
    assert re.search(match, str(info.value)), str(info.value)
    return info.value


def test_plain_and_gzip(tmp_path) -> None:
    (tmp_path / "a.json").write_text('{"a": [1, 2.5]}')
    (tmp_path / "b.json.gz").write_bytes(gzip.compress(b'{"b": null}'))
    assert read_json(tmp_path / "a.json") == {"a": [1, 2.5]}
    assert read_json(tmp_path / "b.json.gz") == {"b": None}


def test_file_errors_name_the_file(tmp_path) -> None:
    err = _raises(read_json, tmp_path / "nope.json", match="file not found")
    assert err.source == str(tmp_path / "nope.json")
    _raises(read_json, tmp_path, match="is a directory")
    p = tmp_path / "e.json"
    p.write_text("  \n")
    _raises(read_json, p, match=r"not valid JSON \(empty file\)")
    p.write_text('{"a": ')
    err = _raises(read_json, p, match="not valid JSON")
    assert err.source == str(p) and err.field is None
    p.write_bytes(b"\xff\xfe{")
    _raises(read_json, p, match="not valid JSON")
    p.write_text("[" * 100_000 + "]" * 100_000)
    _raises(read_json, p, match=r"not valid JSON \(nested too deeply\)")


def test_gzip_errors(tmp_path) -> None:
    good = gzip.compress(b'{"a": 1}')
    p = tmp_path / "t.json.gz"
    p.write_bytes(good[: len(good) // 2])
    _raises(read_json, p, match="corrupt or truncated gzip")
    p.write_bytes(b'{"a": 1}')
    _raises(read_json, p, match="not gzip data")
    p.write_bytes(gzip.compress(b"{bad"))
    _raises(read_json, p, match="not valid JSON")


def test_gzip_refused_when_not_allowed(tmp_path) -> None:
    p = tmp_path / "x.json"
    p.write_bytes(gzip.compress(b'{"a": 1}'))
    assert read_json(p) == {"a": 1}
    _raises(read_json, p, allow_gzip=False, match="not valid JSON")


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_constants(tmp_path, token) -> None:
    p = tmp_path / "n.json"
    p.write_text(f'{{"x": [1, {token}]}}')
    err = _raises(read_json, p, match=f"non-finite number {token}")
    assert err.source == str(p) and err.field == "<json>"
    x = read_json(p, allow_nan=True)["x"][1]
    assert not np.isfinite(x)


def test_parse_json_names_source() -> None:
    assert parse_json(b'{"a": 1}', "s.json") == {"a": 1}
    err = _raises(parse_json, "[1,", "s.json", match="not valid JSON")
    assert err.source == "s.json"


# --------------------------------------------------------------------------------------------
# Fields

R = FieldReader("f.json")


def _fails(fn, *args, field: str, match: str, **kw) -> None:
    err = _raises(fn, *args, match=match, **kw)
    assert err.field == field and err.source == "f.json", str(err)


def test_unbound_reader_names_only_the_field() -> None:
    with pytest.raises(SceneFormatError) as info:
        FieldReader().int("x", "a.b")
    assert info.value.source is None and str(info.value).startswith("a.b: ")


def test_containers() -> None:
    assert R.obj({"a": 1}, "o") == {"a": 1}
    _fails(R.obj, [1], "o", field="o", match="expected an object, got list")
    assert R.key({"a": 1}, "a", "o") == 1
    assert R.key({}, "a", "o", None) is None
    _fails(R.key, {}, "a", "o", field="o.a", match="missing key")
    _fails(R.key, {}, "a", field="a", match="missing key")
    assert R.list([1, 2], "l", 2) == [1, 2]
    _fails(R.list, "ab", "l", field="l", match="expected a list, got 'ab'")
    _fails(R.list, [1], "l", 3, "per-step states", field="l",
           match="expected 3 per-step states, got 1")


def test_scalars() -> None:
    assert R.str("s", "f") == "s" and R.bool(False, "f") is False
    _fails(R.str, 3, "f", field="f", match="expected a string, got 3")
    _fails(R.bool, 0, "f", field="f", match="expected true/false")
    assert R.int(-7, "f") == -7
    _fails(R.int, True, "f", field="f", match="expected an integer")
    _fails(R.int, 1.0, "f", field="f", match="expected an integer")
    _fails(R.int, 2**70, "f", field="f", match="out of range")
    assert R.opt_int(None, "f") is None and R.opt_int(3, "f") == 3
    _fails(R.opt_int, "3", "f", field="f", match="expected an integer or null")
    assert R.num(3, "f") == 3.0 and isinstance(R.num(3, "f"), float)
    _fails(R.num, "1", "f", field="f", match="expected a number")
    _fails(R.num, True, "f", field="f", match="expected a number")
    _fails(R.num, float("nan"), "f", field="f", match="non-finite")
    _fails(R.num, 10**400, "f", field="f", match="out of range")


def test_ids() -> None:
    assert R.ident(12, "i") == "12" and R.ident("AV", "i") == "AV"
    for bad in ("", True, 1.5, None):
        _fails(R.ident, bad, "i", field="i", match="expected an integer or string id")
    assert R.int_id("42", "i") == 42
    _fails(R.int_id, "x1", "i", field="i", match="expected a numeric id")
    assert R.ints([1, 2], "l") == [1, 2]
    assert R.ints([1, None, 2], "l", skip_null=True) == [1, 2]
    _fails(R.ints, [1, None], "l", field="l[1]", match="expected an integer")
    _fails(R.ints, {}, "l", field="l", match="expected a list")


def test_enum() -> None:
    assert R.enum("Red", LightState, "s") is LightState.RED
    _fails(R.enum, "purple", LightState, "s", field="s",
           match=r"unknown value 'purple' \(allowed: unknown, red, yellow, green\)")
    some = next(iter(Ability))
    assert R.enum(some.value, Ability, "a", by_value=True) is some
    _fails(R.enum, "nope", Ability, "a", by_value=True, field="a", match="allowed: ")


def test_nums() -> None:
    assert R.nums([1, 2.5], "v").tolist() == [1.0, 2.5]
    _fails(R.nums, [1], "v", 2, field="v", match="expected 2 values, got 1")
    _fails(R.nums, [1, "a"], "v", field="v[1]", match="expected a number")
    _fails(R.nums, [1, float("inf")], "v", field="v[1]", match="non-finite")
    _fails(R.nums, [1, 10**400], "v", field="v", match="bad numbers")
    assert R.nums([1, 2, 3, "z"], "v", 3, at_least=True).tolist() == [1, 2, 3]
    _fails(R.nums, [1, 2], "v", 3, at_least=True, field="v",
           match="expected at least 3 values, got 2")
    assert R.point([1, 2], "p").shape == (2,)


def test_points() -> None:
    pts = R.points([[0, 0], [1, 2]], "p", 2)
    assert pts.shape == (2, 2) and pts.dtype == np.float64
    assert R.points([], "p").shape == (0, 2)
    _fails(R.points, [[0, 0]], "p", 2, field="p", match="needs at least 2 points, got 1")
    _fails(R.points, [[0, 0]], "p", exact=2, field="p", match="expected 2 points, got 1")
    _fails(R.points, [[0, 0], [1]], "p", field="p[1]", match="expected 2 values")


def test_xy_points() -> None:
    assert R.xy({"x": 1, "y": 2.0, "z": 9}, "q") == (1.0, 2.0)
    _fails(R.xy, {"x": 1}, "q", field="q.y", match="missing key")
    pts = R.xy_points([{"x": 0, "y": 0}, {"x": 1, "y": 1}], "g")
    assert pts.shape == (2, 2)
    assert R.xy_points([], "g").shape == (0, 2)
    _fails(R.xy_points, [{"x": 0, "y": 0}, 5], "g", field="g[1]", match="expected an object")
    _fails(R.xy_points, [{"x": "a", "y": 0}], "g", field="g[0].x", match="expected a number")
