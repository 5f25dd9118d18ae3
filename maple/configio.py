"""Load nested frozen dataclasses from TOML files and ``--set section.key=value`` overrides.

A config is a tree of frozen dataclasses; a TOML table (section) maps to a nested dataclass
field and a key to a plain field::

    extends = "base.toml"        # optional: a preset loaded first (relative to this file)
    seed = 1

    [loop]
    lr = 2e-4
    betas = [0.9, 0.999]         # tuple[float, float]

Layers are applied in order over the dataclass defaults: the ``extends`` chain (the base first),
the file itself, then each override. Values are checked against the field annotations (``int``,
``float`` (ints accepted), ``bool``, ``str``, ``Path``, ``tuple[...]``, ``list[...]``,
``dict[str, ...]``, ``X | None``, ``Literal[...]``, enums, nested dataclasses). Every mistake
raises :class:`~maple.errors.MapleInputError` naming the file (or ``--set``) and the dotted key.

``None`` has no TOML spelling: an optional field takes ``"none"`` / ``"null"`` (any case) for
None; :func:`config_to_dict` writes None as JSON ``null``.

Field documentation is the string literal right after each field in the class body; it is read
back by :func:`field_docs` for ``--help``-style listings.
"""

from __future__ import annotations

import ast
import dataclasses
import enum
import inspect
import math
import os
import stat
import textwrap
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

from maple.errors import MapleInputError

T = TypeVar("T")

OVERRIDE_SOURCE = "--set"
EXTENDS_KEY = "extends"
_NONE_WORDS = ("none", "null")
_TRUE_WORDS = ("true", "yes", "on", "1")
_FALSE_WORDS = ("false", "no", "off", "0")
MAX_ABS_FLOAT = 1e9
"""Every float field is finite and at most this in magnitude (none of maple's needs more)."""
MAX_CONFIG_BYTES = 4 * 2**20
"""A config file is at most this large."""


# ----------------------------------------------------------------------------- public API


def load_config(cls: type[T], path: str | Path | None, overrides: Sequence[str] = ()) -> T:
    """Build ``cls`` from its defaults, the TOML file at ``path`` (with its ``extends`` chain)
    and ``overrides`` (``section.key=value`` strings, the value a TOML literal or a bare string).
    """
    _require_dataclass(cls)
    cfg = _build(cls, {}, source="<defaults>", prefix="", base=None)
    if path is not None:
        for layer_path, data in _read_chain(Path(path)):
            cfg = _build(cls, data, source=str(layer_path), prefix="", base=cfg)
    for item in overrides:
        cfg = apply_override(cfg, item)
    return cfg


def apply_override(cfg: T, item: str) -> T:
    """``cfg`` with one ``section.key=value`` override applied (source ``--set``)."""
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise MapleInputError(
            f"expected KEY=VALUE (e.g. loop.lr=1e-4), got {item!r}", source=OVERRIDE_SOURCE
        )
    parts = key.split(".")
    tp = _field_type(type(cfg), parts, OVERRIDE_SOURCE)
    value = _parse_literal(text.strip())
    if not isinstance(value, str) and _accepts_str(tp):
        value = text.strip()  # `--set run.name=123` means the string "123"
    data: Any = value
    for part in reversed(parts):
        data = {part: data}
    return _build(type(cfg), data, source=OVERRIDE_SOURCE, prefix="", base=cfg)


def config_from_dict(cls: type[T], d: Mapping[str, Any], source: str | Path) -> T:
    """Build ``cls`` from a plain dict (e.g. the config stored in a checkpoint's JSON); keys not
    in ``d`` take their defaults."""
    _require_dataclass(cls)
    return _build(cls, d, source=str(source), prefix="", base=None)


def config_to_dict(cfg: Any) -> Any:
    """A JSON / TOML friendly copy of ``cfg``: dataclasses become dicts, tuples lists, paths
    strings, enums their names (None stays None, i.e. JSON null)."""
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        return {f.name: config_to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, enum.Enum):
        return cfg.name
    if isinstance(cfg, Path):
        return str(cfg)
    if isinstance(cfg, Mapping):
        return {str(k): config_to_dict(v) for k, v in cfg.items()}
    if isinstance(cfg, (tuple, list)):
        return [config_to_dict(v) for v in cfg]
    return cfg


def field_docs(cls: type) -> dict[str, str]:
    """``{dotted key: doc}`` for every field of ``cls`` and its nested dataclasses, in
    declaration order (a field without a docstring maps to ``""``)."""
    _require_dataclass(cls)
    out: dict[str, str] = {}
    _collect_docs(cls, "", out)
    return out


# ----------------------------------------------------------------------------- reading files


def _read_chain(path: Path, seen: tuple[Path, ...] = ()) -> list[tuple[Path, dict[str, Any]]]:
    """The layers of ``path``: its ``extends`` chain first, then the file itself."""
    try:
        resolved = path.resolve(strict=True)
    except FileNotFoundError:
        raise MapleInputError("config file not found", source=path) from None
    except (OSError, RuntimeError) as e:  # a symlink loop (RuntimeError before Python 3.13)
        reason = getattr(e, "strerror", None) or str(e)
        raise MapleInputError(f"cannot open the config file ({reason})", source=path) from None
    if resolved in seen:
        chain = " -> ".join(str(p) for p in (*seen, resolved))
        raise MapleInputError(f"'extends' forms a cycle: {chain}", source=path, field=EXTENDS_KEY)
    data = _read_toml(path)
    base = data.pop(EXTENDS_KEY, None)
    layers: list[tuple[Path, dict[str, Any]]] = []
    if base is not None:
        if not isinstance(base, str) or not base:
            raise MapleInputError(
                "must be a file name (a string), relative to this file",
                source=path,
                field=EXTENDS_KEY,
            )
        base_path = path.parent / base
        if not base_path.is_file():
            raise MapleInputError(
                f"the preset {str(base_path)!r} does not exist", source=path, field=EXTENDS_KEY
            )
        layers = _read_chain(base_path, (*seen, resolved))
    layers.append((path, data))
    return layers


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
        with os.fdopen(fd, "rb") as f:
            mode = os.fstat(f.fileno()).st_mode
            if stat.S_ISDIR(mode):
                raise IsADirectoryError
            if not stat.S_ISREG(mode):
                raise MapleInputError("not a regular file", source=path)
            raw = f.read(MAX_CONFIG_BYTES + 1)
        if len(raw) > MAX_CONFIG_BYTES:
            raise MapleInputError(f"larger than {MAX_CONFIG_BYTES >> 20} MiB: not a config file",
                                  source=path)
        return tomllib.loads(raw.decode("utf-8"))
    except FileNotFoundError:
        raise MapleInputError("config file not found", source=path) from None
    except IsADirectoryError:
        raise MapleInputError("is a folder, not a config file", source=path) from None
    except OSError as e:
        raise MapleInputError(f"cannot read the config file ({e.strerror or e})",
                              source=path) from None
    except tomllib.TOMLDecodeError as e:
        raise MapleInputError(f"not valid TOML ({e})", source=path) from None
    except UnicodeDecodeError:
        raise MapleInputError("not valid TOML (not UTF-8 text)", source=path) from None
    except ValueError as e:  # e.g. an integer beyond Python's 4300-digit conversion limit
        raise MapleInputError(f"not a usable TOML value ({e})", source=path) from None


def _parse_literal(text: str) -> Any:
    """A TOML literal (``3``, ``1e-4``, ``true``, ``[1, 2]``, ``"x"``), else the bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except ValueError:  # not TOML (TOMLDecodeError), or an integer beyond 4300 digits
        return text


# ----------------------------------------------------------------------------- building


def _build(cls: type, data: Any, *, source: str, prefix: str, base: Any) -> Any:
    """An instance of dataclass ``cls`` from ``data`` (a mapping) over ``base`` (an instance
    whose values fill the keys ``data`` leaves out; None: the field defaults)."""
    where = prefix or "<top level>"
    if not isinstance(data, Mapping):
        raise MapleInputError(
            f"expected a section (a table of keys: {_valid_keys(cls)}), got {_describe(data)}",
            source=source,
            field=where,
        )
    hints = _hints(cls)
    init_fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        dotted = f"{prefix}.{key}" if prefix else str(key)
        if key not in init_fields:
            level = f"in [{prefix}]" if prefix else "at the top level"
            raise MapleInputError(
                f"unknown key (valid keys {level}: {_valid_keys(cls)})", source=source, field=dotted
            )
        current = getattr(base, key) if base is not None else None
        kwargs[key] = _convert(value, hints[key], source=source, key=dotted, current=current)
    for name, f in init_fields.items():
        if name in kwargs:
            continue
        if base is not None:
            kwargs[name] = getattr(base, name)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            if dataclasses.is_dataclass(hints[name]):
                kwargs[name] = _build(
                    hints[name], {}, source=source, prefix=_join(prefix, name), base=None
                )
            else:
                raise MapleInputError(
                    "missing required key", source=source, field=_join(prefix, name)
                )
    try:
        return cls(**kwargs)
    except MapleInputError as e:
        raise (e if e.source else e.with_source(source)) from None
    except (ValueError, TypeError) as e:
        # Name the key when this layer set exactly one key here (an override does); otherwise
        # the section.
        field = _join(prefix, next(iter(data))) if len(data) == 1 else where
        raise MapleInputError(str(e), source=source, field=field) from None


def _convert(value: Any, tp: Any, *, source: str, key: str, current: Any = None) -> Any:
    """``value`` checked against annotation ``tp`` and converted (lists to tuples, ...)."""
    origin = get_origin(tp)
    args = get_args(tp)

    if tp is Any or tp is object:
        return value
    if origin in (typing.Union, types.UnionType):
        options = [a for a in args if a is not type(None)]
        if type(None) in args and (
            value is None or (isinstance(value, str) and value.lower() in _NONE_WORDS)
        ):
            return None
        optional = type(None) in args
        if len(options) == 1:
            try:
                return _convert(value, options[0], source=source, key=key, current=current)
            except MapleInputError as e:
                if not optional or e.field != key:
                    raise
                raise MapleInputError(f"{e.reason} (or none)", source=source, field=key) from None
        for option in options:
            try:
                return _convert(value, option, source=source, key=key, current=current)
            except MapleInputError:
                continue
        expected = " or ".join([_type_name(o) for o in options] + ["none"] * optional)
        raise _type_error(value, expected, source, key)
    if origin is Literal:
        for choice in args:
            if value == choice and type(value) is type(choice):
                return choice
        choices = ", ".join(repr(c) for c in args)
        raise MapleInputError(f"must be one of {choices}, got {value!r}", source=source, field=key)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, source=source, prefix=key, base=current)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return _convert_enum(value, tp, source, key)
    if origin is tuple:
        return _convert_tuple(value, args, source, key)
    if origin is list:
        if not isinstance(value, (list, tuple)):
            raise _type_error(value, "a list", source, key)
        item = args[0] if args else Any
        return [_convert(v, item, source=source, key=f"{key}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, Mapping):
            raise _type_error(value, "a table", source, key)
        vt = args[1] if len(args) == 2 else Any
        return {str(k): _convert(v, vt, source=source, key=f"{key}.{k}") for k, v in value.items()}
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in _TRUE_WORDS + _FALSE_WORDS:
            return value.lower() in _TRUE_WORDS
        raise _type_error(value, "a bool (true or false)", source, key)
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise _type_error(value, "an integer", source, key)
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            try:
                x = float(value)
            except OverflowError:
                x = math.inf
            if not (math.isfinite(x) and abs(x) <= MAX_ABS_FLOAT):
                raise MapleInputError(
                    f"must be a finite number of magnitude at most {MAX_ABS_FLOAT:g}, got "
                    f"{value!r}", source=source, field=key)
            return x
        raise _type_error(value, "a number", source, key)
    if tp is str:
        if isinstance(value, str):
            return value
        raise _type_error(value, "a string", source, key)
    if tp is Path:
        if isinstance(value, (str, Path)):
            return Path(value)
        raise _type_error(value, "a path (a string)", source, key)
    if isinstance(tp, type):
        if isinstance(value, tp):
            return value
        raise _type_error(value, _type_name(tp), source, key)
    return value


def _convert_tuple(value: Any, args: tuple, source: str, key: str) -> tuple:
    if not isinstance(value, (list, tuple)):
        raise _type_error(value, "a list", source, key)
    if len(args) == 2 and args[1] is Ellipsis:
        item_types = [args[0]] * len(value)
    elif not args:
        item_types = [Any] * len(value)
    else:
        item_types = list(args)
        if len(value) != len(args):
            raise MapleInputError(
                f"expected a list of {len(args)} values "
                f"({', '.join(_type_name(a) for a in args)}), got {len(value)}",
                source=source,
                field=key,
            )
    return tuple(
        _convert(v, t, source=source, key=f"{key}[{i}]")
        for i, (v, t) in enumerate(zip(value, item_types, strict=True))
    )


def _convert_enum(value: Any, tp: type[enum.Enum], source: str, key: str) -> enum.Enum:
    if isinstance(value, tp):
        return value
    for member in tp:
        if isinstance(value, str) and value.lower() == member.name.lower():
            return member
        if value == member.value and type(value) is type(member.value):
            return member
    choices = ", ".join(repr(m.name.lower()) for m in tp)
    raise MapleInputError(f"must be one of {choices}, got {value!r}", source=source, field=key)


def _field_type(cls: type, parts: list[str], source: str) -> Any:
    """The annotation of the dotted key ``parts`` in ``cls`` (raising for an unknown key)."""
    tp: Any = cls
    for i, part in enumerate(parts):
        prefix = ".".join(parts[:i])
        target = _dataclass_of(tp)
        if target is None:
            raise MapleInputError(
                f"{prefix!r} is a value, not a section", source=source, field=".".join(parts)
            )
        names = [f.name for f in dataclasses.fields(target) if f.init]
        if part not in names:
            level = f"in [{prefix}]" if prefix else "at the top level"
            raise MapleInputError(
                f"unknown key (valid keys {level}: {_valid_keys(target)})",
                source=source,
                field=".".join(parts),
            )
        tp = _hints(target)[part]
    return tp


def _dataclass_of(tp: Any) -> type | None:
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return tp
    if get_origin(tp) in (typing.Union, types.UnionType):
        for a in get_args(tp):
            if dataclasses.is_dataclass(a) and isinstance(a, type):
                return a
    return None


def _accepts_str(tp: Any) -> bool:
    if tp is str or tp is Path:
        return True
    if get_origin(tp) in (typing.Union, types.UnionType):
        return any(_accepts_str(a) for a in get_args(tp))
    if get_origin(tp) is Literal:
        return any(isinstance(a, str) for a in get_args(tp))
    return False


# ----------------------------------------------------------------------------- docs


def _collect_docs(cls: type, prefix: str, out: dict[str, str]) -> None:
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if dataclasses.is_dataclass(klass):
            docs.update(_attribute_docs(klass))
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        dotted = _join(prefix, f.name)
        out[dotted] = docs.get(f.name, "")
        sub = _dataclass_of(hints[f.name])
        if sub is not None:
            _collect_docs(sub, dotted, out)


def _attribute_docs(klass: type) -> dict[str, str]:
    """``{name: docstring}`` of the attributes declared in ``klass``'s own body."""
    try:
        source = textwrap.dedent(inspect.getsource(klass))
    except (OSError, TypeError):
        return {}
    tree = ast.parse(source)
    node = next((n for n in tree.body if isinstance(n, ast.ClassDef)), None)
    if node is None:
        return {}
    docs: dict[str, str] = {}
    body = node.body
    for stmt, nxt in zip(body, [*body[1:], None], strict=True):
        if not (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name)):
            continue
        if (
            isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[stmt.target.id] = inspect.cleandoc(nxt.value.value)
    return docs


# ----------------------------------------------------------------------------- small helpers


def _require_dataclass(cls: Any) -> None:
    if not (dataclasses.is_dataclass(cls) and isinstance(cls, type)):
        raise TypeError(f"{cls!r} is not a dataclass type")


def _hints(cls: type) -> dict[str, Any]:
    return get_type_hints(cls)


def _valid_keys(cls: type) -> str:
    hints = _hints(cls)
    names = []
    for f in dataclasses.fields(cls):
        if f.init:
            names.append(f"[{f.name}]" if _dataclass_of(hints[f.name]) else f.name)
    return ", ".join(names) or "(none)"


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _type_name(tp: Any) -> str:
    if get_origin(tp) is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if get_origin(tp) is tuple:
        return "a list"
    if dataclasses.is_dataclass(tp):
        return "a section"
    return getattr(tp, "__name__", str(tp))


def _describe(value: Any) -> str:
    kind = {bool: "bool", int: "integer", float: "number", str: "string"}.get(type(value))
    if kind is None:
        kind = "list" if isinstance(value, (list, tuple)) else type(value).__name__
        if isinstance(value, Mapping):
            kind = "table"
    return f"{kind} {value!r}"


def _type_error(value: Any, expected: str, source: str, key: str) -> MapleInputError:
    return MapleInputError(f"expected {expected}, got {_describe(value)}", source=source, field=key)
