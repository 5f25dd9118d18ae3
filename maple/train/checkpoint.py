"""Checkpoints as a safetensors file of tensors plus a JSON file of everything else (no pickle).

A checkpoint with stem ``S`` (e.g. ``runs/x/sft/step_00000500``) is two files in one folder:

``S.<h>.safetensors`` (``<h>``: the first 12 hex digits of the checkpoint's sha256)
    ``model/<name>`` the model's tensors (a DDP ``module.`` prefix stripped),
    ``optim/<param index>/<name>`` the optimizer's per-parameter state tensors,
    ``optim_group/<group index>/<key>`` tensor-valued group hyper-parameters (rare),
    ``rng/torch`` the torch CPU generator state (uint8), ``rng/cuda/<device>`` CUDA states.
``S.json``
    ``{"format": "maple.checkpoint", "version": 2, "weights": "S.<h>.safetensors",
    "sha256": <hash>, "meta": {stage, step, config, ...},
    "optimizer": {"param_groups": [...], "state": {index: {name: number}}} or null,
    "rng": {"numpy": [...], "python": [...]}}``

The hash (version 2) is the sha256 of the tensor file's bytes followed by the canonical JSON
(sorted keys, no spaces) of ``{"meta", "optimizer", "rng"}``: the run config the model is
built from is covered as well as the tensors.

Writing (one commit point). The tensor file goes to a new temporary file, is fsync'd and
renamed to its content-derived name, which no earlier checkpoint of the stem uses; then the JSON
goes to a temporary file and is renamed over ``S.json``, the single step that switches the
checkpoint from the old pair to the new one; only after that is the previous tensor file
removed. What a crash leaves behind:

- before the JSON's rename: the previous checkpoint intact (its JSON still names its own
  tensor file), plus a temporary file and perhaps the new, unreferenced tensor file;
- after it: the new checkpoint intact, plus perhaps the previous tensor file.

The leftovers are removed by the next save of the stem and by :func:`clean_checkpoint_folder`
(the training loop calls it when it starts); temporaries follow the rule of
:mod:`maple.fileio` (the writer's pid is gone, or the file is a day old).

Version 1 (written before issue 13) still loads: its tensor file is ``S.safetensors`` and its
hash covers the tensor file only. Saving always writes version 2 and removes a version-1
tensor file of the same stem once the new JSON is in place.

Loading is bounded and confined: the JSON is at most :data:`MAX_JSON_BYTES`; ``weights`` must
be a plain file name (no folder part) of a regular file in the JSON's folder (a symlink is
followed only when it stays in that folder); the tensor file's size must equal what its
safetensors header describes, checked before the data is read (:mod:`maple.train.tensorfile`).
The hash is verified; every problem raises :class:`~maple.errors.MapleInputError` naming the
file. Building a model from a checkpoint's config is bounded separately
(:mod:`maple.train.trust`). Training loops name checkpoints ``step_<8 digits>``
(:func:`checkpoint_stem`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import random
import re
import stat
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import safetensors
import safetensors.torch
import torch
from torch import Tensor, nn

from maple.errors import MapleInputError
from maple.fileio import atomic_write_bytes, clean_stale_temporaries, fsync_dir, write_temp
from maple.train.tensorfile import read_tensor_file

logger = logging.getLogger(__name__)

FORMAT = "maple.checkpoint"
FORMAT_VERSION = 2
SUPPORTED_VERSIONS = (1, 2)
STEP_PATTERN = re.compile(r"^step_(\d+)$")
MAX_LISTED = 20  # names listed per kind in a state mismatch message
MAX_JSON_BYTES = 64 * 2**20
"""A checkpoint's JSON file is at most this large (its tensors are in the other file)."""
ORPHAN_AGE_S = 60.0
"""An unreferenced tensor file of a stem is removed once it is this many seconds old."""
_WEIGHTS_NAME = re.compile(r"^[A-Za-z0-9_\-][A-Za-z0-9_.\-]*\.safetensors$")
_HASHED_NAME = re.compile(r"^(?P<stem>.+)\.[0-9a-f]{12}\.safetensors$")


@dataclass
class Checkpoint:
    """A loaded checkpoint (all tensors on the CPU)."""

    model_state: dict[str, Tensor]
    """The model's tensors by state-dict name (no ``module.`` prefix)."""
    optim_state: dict[str, Any] | None
    """An ``optimizer.state_dict()``-shaped dict (``state``, ``param_groups``), or None."""
    rng: dict[str, Any]
    """``torch`` (uint8 tensor), ``cuda`` (list of uint8 tensors), ``numpy``, ``python``."""
    meta: dict[str, Any]
    """What the saver passed as ``meta`` (stage, step, config, ...)."""
    path: Path = field(default_factory=Path)
    """The checkpoint's JSON file."""

    @property
    def step(self) -> int:
        """``meta["step"]`` (0 when absent or not a number)."""
        step = self.meta.get("step", 0)
        return step if isinstance(step, int) and not isinstance(step, bool) else 0


# ----------------------------------------------------------------------------- naming


def checkpoint_stem(folder: str | Path, step: int) -> Path:
    """``folder/step_<step, 8 digits>``: the stem training loops use."""
    return Path(folder) / f"step_{step:08d}"


def _stem_of(path: str | Path) -> Path:
    """The stem of a checkpoint given its stem, its JSON or either tensor file name."""
    path = Path(path)
    m = _HASHED_NAME.match(path.name)
    if m:
        return path.with_name(m.group("stem"))
    if path.suffix in (".json", ".safetensors"):
        return path.with_suffix("")
    return path


def _weights_files(stem: Path) -> list[Path]:
    """The tensor files of ``stem`` present in its folder (either version's name)."""
    try:
        names = os.listdir(stem.parent)
    except OSError:
        return []
    out = []
    for name in names:
        m = _HASHED_NAME.match(name)
        if name == stem.name + ".safetensors" or (m and m.group("stem") == stem.name):
            out.append(stem.parent / name)
    return sorted(out)


def list_checkpoints(folder: str | Path) -> list[Path]:
    """The JSON files of the ``step_*`` checkpoints in ``folder`` that have a tensor file
    beside them, oldest (lowest step) first (not verified: see :func:`load_newest_good`)."""
    folder = Path(folder)
    try:
        names = os.listdir(folder)
    except OSError:  # missing, or not a folder
        return []
    with_weights = set()
    for name in names:
        m = _HASHED_NAME.match(name)
        if m:
            with_weights.add(m.group("stem"))
        elif name.endswith(".safetensors"):
            with_weights.add(name[: -len(".safetensors")])
    found = []
    for name in names:
        m = STEP_PATTERN.match(name[: -len(".json")]) if name.endswith(".json") else None
        if m and name[: -len(".json")] in with_weights:
            found.append((int(m.group(1)), folder / name))
    return [p for _, p in sorted(found)]


def latest_checkpoint(folder: str | Path) -> Path | None:
    """The JSON file of the highest-step checkpoint in ``folder``, or None (not verified)."""
    found = list_checkpoints(folder)
    return found[-1] if found else None


def load_newest_good(folder: str | Path) -> Checkpoint | None:
    """The newest ``step_*`` checkpoint of ``folder`` that loads and verifies, or None when
    there is none. Each newer one that fails is reported as a warning naming the problem and
    the checkpoint used instead."""
    skipped: list[MapleInputError] = []
    for path in reversed(list_checkpoints(folder)):
        try:
            ckpt = load_checkpoint(path)
        except MapleInputError as e:
            skipped.append(e)
            continue
        for e in skipped:
            logger.warning("skipping a damaged checkpoint (%s); using %s instead", e, path)
        return ckpt
    for e in skipped:
        logger.warning("skipping a damaged checkpoint (%s)", e)
    return None


def resolve_checkpoint(path: str | Path) -> Path:
    """The JSON file of the checkpoint ``path`` names: a stem, its JSON or tensor file, or a
    folder (its ``model.json``, else its newest good ``step_*`` checkpoint)."""
    path = Path(path)
    if path.is_dir():
        if (path / "model.json").is_file():
            return path / "model.json"
        ckpt = load_newest_good(path)
        if ckpt is None:
            raise MapleInputError(
                "no checkpoint (model.json or a good step_*.json) in this folder", source=path
            )
        return ckpt.path
    return _stem_of(path).with_suffix(".json")


def keep_last(folder: str | Path, n: int) -> list[Path]:
    """Delete all but the ``n`` newest checkpoints in ``folder`` (``n <= 0``: keep all);
    returns the JSON paths removed. The JSON goes first, so a checkpoint never half-exists."""
    if n <= 0:
        return []
    old = list_checkpoints(folder)[:-n]
    for p in old:
        p.unlink(missing_ok=True)
        for w in _weights_files(p.with_suffix("")):
            w.unlink(missing_ok=True)
    return old


def clean_checkpoint_folder(folder: str | Path, *, orphan_age_s: float = ORPHAN_AGE_S
                            ) -> list[Path]:
    """Remove what crashed saves left in ``folder``: stale temporary files of checkpoints
    (the rule of :mod:`maple.fileio`) and tensor files that no checkpoint's JSON references,
    older than ``orphan_age_s``. Returns the files removed."""
    import time

    folder = Path(folder)
    removed = clean_stale_temporaries(folder, "step_", prefix=True)
    removed += clean_stale_temporaries(folder, "model.", prefix=True)
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    now = time.time()
    for name in names:
        m = _HASHED_NAME.match(name)
        if not m:
            continue
        stem = folder / m.group("stem")
        if _referenced_weights(stem.with_suffix(".json")) == name:
            continue
        path = folder / name
        with contextlib.suppress(OSError):
            if now - path.lstat().st_mtime > orphan_age_s:
                path.unlink()
                removed.append(path)
    return removed


def _referenced_weights(json_path: Path) -> str | None:
    """The ``weights`` name an existing JSON file names (None if absent or unreadable)."""
    try:
        record = _read_json(json_path)
    except MapleInputError:
        return None
    name = record.get("weights") if isinstance(record, dict) else None
    return name if isinstance(name, str) else None


# ----------------------------------------------------------------------------- save


def save_checkpoint(
    path_stem: str | Path,
    model_state: Mapping[str, Tensor],
    optimizer: torch.optim.Optimizer | None,
    meta: Mapping[str, Any],
) -> Path:
    """Write the checkpoint's tensor file and JSON (the protocol of the module docstring);
    returns the JSON path.

    ``meta`` must be JSON-serialisable (paths, tuples and numpy scalars are converted).
    """
    stem = _stem_of(path_stem)
    folder = stem.parent
    folder.mkdir(parents=True, exist_ok=True)
    json_path = stem.with_suffix(".json")

    tensors: dict[str, Tensor] = {}
    for name, t in model_state.items():
        tensors[f"model/{_strip_module(name)}"] = _cpu_copy(t)
    optim_json = None
    if optimizer is not None:
        optim_json = _split_optimizer_state(optimizer.state_dict(), tensors)
    tensors["rng/torch"] = torch.get_rng_state()
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        for i, state in enumerate(torch.cuda.get_rng_state_all()):
            tensors[f"rng/cuda/{i}"] = state.cpu()

    weights = safetensors.torch.save(tensors, metadata={"format": FORMAT})
    covered = {
        "meta": dict(meta),
        "optimizer": optim_json,
        "rng": {"numpy": _numpy_rng_state(), "python": _python_rng_state()},
    }
    covered = json.loads(json.dumps(covered, default=_json_default))  # as a reader sees it
    digest = _digest(weights, covered)
    weights_path = folder / f"{stem.name}.{digest[:12]}.safetensors"
    record = {"format": FORMAT, "version": FORMAT_VERSION, "weights": weights_path.name,
              "sha256": digest, **covered}
    text = json.dumps(record, indent=1).encode()

    clean_stale_temporaries(folder, stem.name + ".", prefix=True)
    tmp = write_temp(weights_path, weights)
    try:
        os.replace(tmp, weights_path)  # a new name: the previous checkpoint is untouched
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(folder)
    try:
        atomic_write_bytes(json_path, text)  # the commit point
    except BaseException:
        if _referenced_weights(json_path) != weights_path.name:
            weights_path.unlink(missing_ok=True)
        raise
    for old in _weights_files(stem):
        if old != weights_path:
            old.unlink(missing_ok=True)
    return json_path


def _digest(weights: bytes, covered: Mapping[str, Any]) -> str:
    """Version 2's hash: the tensor file's bytes, then the canonical JSON of ``covered``."""
    h = hashlib.sha256(weights)
    h.update(json.dumps(covered, sort_keys=True, separators=(",", ":")).encode())
    return h.hexdigest()


def _strip_module(name: str) -> str:
    while name.startswith("module."):
        name = name[len("module.") :]
    return name.removeprefix("_orig_mod.")


def _cpu_copy(t: Tensor) -> Tensor:
    # A copy: safetensors refuses tensors that share memory (tied weights) or are views.
    return t.detach().to("cpu", copy=True).contiguous()


def _split_optimizer_state(state_dict: dict[str, Any], tensors: dict[str, Tensor]) -> dict:
    """Move the tensors of ``optimizer.state_dict()`` into ``tensors``; return the rest."""
    state_json: dict[str, dict[str, Any]] = {}
    for index, per_param in state_dict["state"].items():
        numbers: dict[str, Any] = {}
        for name, value in per_param.items():
            if isinstance(value, Tensor):
                tensors[f"optim/{index}/{name}"] = _cpu_copy(value)
            else:
                numbers[name] = value
        state_json[str(index)] = numbers
    groups = []
    for g, group in enumerate(state_dict["param_groups"]):
        plain = {}
        for key, value in group.items():
            if isinstance(value, Tensor):
                tensors[f"optim_group/{g}/{key}"] = _cpu_copy(value)
            else:
                plain[key] = value
        groups.append(plain)
    return {"param_groups": groups, "state": state_json}


def _json_default(value: Any) -> Any:
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, (tuple, set, frozenset)):
        return list(value)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Tensor) and value.numel() == 1:
        return value.item()
    raise TypeError(f"checkpoint meta holds a {type(value).__name__}, which JSON cannot store")


def _numpy_rng_state() -> list[Any]:
    kind, keys, pos, has_gauss, cached = np.random.get_state()  # noqa: NPY002 (the global one)
    return [kind, keys.tolist(), int(pos), int(has_gauss), float(cached)]


def _python_rng_state() -> list[Any]:
    version, internal, gauss_next = random.getstate()
    return [version, list(internal), gauss_next]


# ----------------------------------------------------------------------------- load


def load_checkpoint(path_stem_or_json: str | Path) -> Checkpoint:
    """Read and verify a checkpoint, given its stem, JSON or tensor file path, or a folder
    (:func:`resolve_checkpoint`)."""
    json_path = resolve_checkpoint(path_stem_or_json)
    record = _read_record(json_path)
    weights_path = _weights_path(json_path, record)
    data = read_tensor_file(weights_path)
    if record["version"] == 1:
        digest = hashlib.sha256(data).hexdigest()
    else:
        digest = _digest(data, {k: record.get(k) for k in ("meta", "optimizer", "rng")})
    if digest != record["sha256"]:
        raise MapleInputError(
            f"sha256 {digest[:12]}... does not match {record['sha256'][:12]}... "
            f"recorded in {json_path.name} (a file is truncated, corrupted, edited or from "
            "another checkpoint)",
            source=weights_path,
        )
    try:
        tensors = safetensors.torch.load(data)
    except Exception as e:  # safetensors raises its own error types
        raise MapleInputError(f"not a valid safetensors file ({e})", source=weights_path) from None

    model_state = {k[len("model/") :]: v for k, v in tensors.items() if k.startswith("model/")}
    optim_state = None
    if record.get("optimizer") is not None:
        optim_state = _join_optimizer_state(record["optimizer"], tensors, weights_path)
    rng_json = record.get("rng") or {}
    cuda = [tensors[k] for k in sorted(_cuda_keys(tensors, weights_path),
                                       key=lambda k: int(k.split("/")[-1]))]
    rng = {
        "torch": tensors.get("rng/torch"),
        "cuda": cuda,
        "numpy": rng_json.get("numpy"),
        "python": rng_json.get("python"),
    }
    return Checkpoint(model_state, optim_state, rng, record.get("meta") or {}, json_path)


def read_checkpoint_meta(path_stem_or_json: str | Path) -> dict[str, Any]:
    """The ``meta`` of a checkpoint without reading its tensors (format checked, hash not)."""
    return _read_record(resolve_checkpoint(path_stem_or_json)).get("meta") or {}


def _read_json(json_path: Path) -> Any:
    """The JSON document of a checkpoint file, read with a size bound."""
    try:
        fd = os.open(json_path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
        with os.fdopen(fd, "rb") as f:
            if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
                raise MapleInputError("not a regular file", source=json_path)
            raw = f.read(MAX_JSON_BYTES + 1)
    except FileNotFoundError:
        raise MapleInputError("checkpoint not found", source=json_path) from None
    except IsADirectoryError:
        raise MapleInputError("is a folder, not a checkpoint file", source=json_path) from None
    except OSError as e:
        raise MapleInputError(f"cannot read checkpoint ({e.strerror or e})",
                              source=json_path) from None
    if len(raw) > MAX_JSON_BYTES:
        raise MapleInputError(f"larger than {MAX_JSON_BYTES >> 20} MiB: not a checkpoint's "
                              "JSON file", source=json_path)
    try:
        return json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise MapleInputError("not UTF-8 text", source=json_path) from None
    except (json.JSONDecodeError, RecursionError) as e:
        raise MapleInputError(
            f"not valid JSON ({e}); the file is truncated or corrupted", source=json_path
        ) from None


def _read_record(json_path: Path) -> dict[str, Any]:
    record = _read_json(json_path)
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        raise MapleInputError(f"not a {FORMAT} file", source=json_path, field="format")
    version = record.get("version")
    if type(version) is not int or version not in SUPPORTED_VERSIONS:
        raise MapleInputError(
            f"unknown checkpoint format version {version!r} (this version of maple reads "
            f"{', '.join(map(str, SUPPORTED_VERSIONS))})",
            source=json_path,
            field="version",
        )
    sha = record.get("sha256")
    if not (isinstance(sha, str) and re.fullmatch(r"[0-9a-f]{64}", sha)):
        raise MapleInputError("missing the sha256 (64 hex digits)", source=json_path,
                              field="sha256")
    for key, kind in (("meta", dict), ("optimizer", dict), ("rng", dict)):
        if record.get(key) is not None and not isinstance(record[key], kind):
            raise MapleInputError("must be an object", source=json_path, field=key)
    rng = record.get("rng") or {}
    for key in ("numpy", "python"):
        if rng.get(key) is not None and not isinstance(rng[key], list):
            raise MapleInputError("must be a list", source=json_path, field=f"rng.{key}")
    return record


def _weights_path(json_path: Path, record: Mapping[str, Any]) -> Path:
    """The tensor file ``record`` names, confined to the JSON's folder."""
    name = record.get("weights", json_path.stem + ".safetensors")
    if not (isinstance(name, str) and _WEIGHTS_NAME.match(name)):
        raise MapleInputError(
            f"must be a plain file name ending in .safetensors, in the checkpoint's folder; "
            f"got {str(name)[:80]!r}",
            source=json_path,
            field="weights",
        )
    folder = json_path.parent
    path = folder / name
    if path.is_symlink():
        try:
            target = path.resolve(strict=True)
            inside = target.parent == folder.resolve(strict=True)
        except (OSError, RuntimeError):
            inside = False
        if not inside:
            raise MapleInputError("is a link out of the checkpoint's folder", source=path,
                                  field="weights")
    return path


def _cuda_keys(tensors: Mapping[str, Tensor], source: Path) -> list[str]:
    keys = [k for k in tensors if k.startswith("rng/cuda/")]
    for k in keys:
        if not k.split("/")[-1].isdigit():
            raise MapleInputError(f"bad tensor name {k[:60]!r}", source=source)
    return keys


def _join_optimizer_state(
    optim_json: Any, tensors: Mapping[str, Tensor], source: Path
) -> dict[str, Any]:
    try:
        groups = [dict(g) for g in optim_json["param_groups"]]
        state: dict[int, dict[str, Any]] = {int(i): dict(v) for i, v in optim_json["state"].items()}
        for g, group in enumerate(groups):
            for key, value in group.items():
                if key != "params" and isinstance(value, list):
                    group[key] = tuple(value)  # e.g. betas
            for key, t in tensors.items():
                if key.startswith(f"optim_group/{g}/"):
                    group[key.split("/", 2)[2]] = t
        for key, t in tensors.items():
            if key.startswith("optim/"):
                _, index, name = key.split("/", 2)
                state.setdefault(int(index), {})[name] = t
    except (KeyError, TypeError, ValueError, AttributeError):
        raise MapleInputError(
            "malformed optimizer state", source=source, field="optimizer"
        ) from None
    return {"state": state, "param_groups": groups}


# ----------------------------------------------------------------------------- apply


def apply_model_state(model: nn.Module, state: Mapping[str, Tensor], source: str | Path) -> None:
    """Load ``state`` into ``model`` (DDP-wrapped or not) with strict checking.

    A mismatch raises :class:`MapleInputError` naming ``source`` and listing the missing, the
    unexpected and the shape-mismatched tensors.
    """
    while isinstance(getattr(model, "module", None), nn.Module):
        model = model.module  # DDP / DataParallel
    state = check_model_state(model, state, source)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as e:  # e.g. a dtype that does not convert
        raise MapleInputError(f"checkpoint does not load into the model ({e})",
                              source=source) from None


def check_model_state(model: nn.Module, state: Mapping[str, Tensor], source: str | Path
                      ) -> dict[str, Tensor]:
    """The state :func:`apply_model_state` would load into ``model`` (prefixes stripped, an
    earlier layout upgraded), or :class:`MapleInputError` listing what does not fit. ``model``
    may live on the ``meta`` device: only names and shapes are compared."""
    state = {_strip_module(k): v for k, v in state.items()}
    if hasattr(model, "upgrade_state_dict"):
        state = model.upgrade_state_dict(state)  # an earlier version's layout
    expected = model.state_dict()
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    shapes = [
        f"{k}: checkpoint {tuple(state[k].shape)} vs model {tuple(expected[k].shape)}"
        for k in expected
        if k in state and tuple(state[k].shape) != tuple(expected[k].shape)
    ]
    problems = []
    for label, names in (
        ("missing", missing),
        ("unexpected", unexpected),
        ("shape mismatch", shapes),
    ):
        if names:
            problems.append(f"{len(names)} {label}: {_listing(names)}")
    if problems:
        raise MapleInputError(
            "checkpoint does not fit the model; " + "; ".join(problems), source=source
        )
    return state


def apply_optimizer_state(
    optimizer: torch.optim.Optimizer, state: Mapping[str, Any], source: str | Path
) -> None:
    """``optimizer.load_state_dict(state)``, a mismatch raised as :class:`MapleInputError`."""
    try:
        optimizer.load_state_dict(dict(state))
    except (ValueError, KeyError, RuntimeError, TypeError, IndexError) as e:
        raise MapleInputError(
            f"optimizer state does not fit the optimizer ({e})", source=source, field="optimizer"
        ) from None


def _listing(names: list[str]) -> str:
    shown = ", ".join(names[:MAX_LISTED])
    rest = len(names) - MAX_LISTED
    return shown + (f" (and {rest} more)" if rest > 0 else "")


def restore_rng(ckpt: Checkpoint) -> None:
    """Restore the torch (CPU and CUDA where present), numpy and python RNG states."""
    rng = ckpt.rng
    try:
        if rng.get("torch") is not None:
            torch.set_rng_state(rng["torch"])
        cuda = rng.get("cuda") or []
        if cuda and torch.cuda.is_available():
            for i, state in enumerate(cuda[: torch.cuda.device_count()]):
                torch.cuda.set_rng_state(state, i)
        if rng.get("numpy") is not None:
            kind, keys, pos, has_gauss, cached = rng["numpy"]
            state = (kind, np.asarray(keys, dtype=np.uint32), pos, has_gauss, cached)
            np.random.set_state(state)  # noqa: NPY002 (the global one)
        if rng.get("python") is not None:
            version, internal, gauss_next = rng["python"]
            random.setstate((version, tuple(internal), gauss_next))
    except (TypeError, ValueError, RuntimeError) as e:
        raise MapleInputError(f"malformed RNG state ({e})", source=ckpt.path, field="rng") from None
