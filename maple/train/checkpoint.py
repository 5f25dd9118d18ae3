"""Checkpoints as a safetensors file of tensors plus a JSON file of everything else (no pickle).

A checkpoint with stem ``S`` is two files:

``S.safetensors``
    ``model/<name>`` the model's tensors (a DDP ``module.`` prefix stripped),
    ``optim/<param index>/<name>`` the optimizer's per-parameter state tensors,
    ``optim_group/<group index>/<key>`` tensor-valued group hyper-parameters (rare),
    ``rng/torch`` the torch CPU generator state (uint8), ``rng/cuda/<device>`` CUDA states.
``S.json``
    ``{"format": "maple.checkpoint", "version": 1, "weights": "S.safetensors",
    "sha256": <hash of the safetensors file>, "meta": {stage, step, config, ...},
    "optimizer": {"param_groups": [...], "state": {index: {name: number}}} or null,
    "rng": {"numpy": [...], "python": [...]}}``

Both are written to temporary files in the same folder and fsync'd; then the safetensors file
is renamed into place and the JSON last, so a checkpoint exists (has its JSON) only once both
files are complete. A failure while writing leaves an older checkpoint of the same stem intact.
Loading verifies the hash; every problem raises :class:`~maple.errors.MapleInputError` naming
the file. Training loops name checkpoints ``step_<8 digits>`` (:func:`checkpoint_stem`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import random
import re
import tempfile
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

FORMAT = "maple.checkpoint"
FORMAT_VERSION = 1
SUPPORTED_VERSIONS = (1,)
STEP_PATTERN = re.compile(r"^step_(\d+)$")
MAX_LISTED = 20  # names listed per kind in a state mismatch message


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
        """``meta["step"]`` (0 when absent)."""
        return int(self.meta.get("step", 0))


# ----------------------------------------------------------------------------- naming


def checkpoint_stem(folder: str | Path, step: int) -> Path:
    """``folder/step_<step, 8 digits>``: the stem training loops use."""
    return Path(folder) / f"step_{step:08d}"


def _stem_of(path: str | Path) -> Path:
    path = Path(path)
    if path.suffix in (".json", ".safetensors"):
        return path.with_suffix("")
    return path


def list_checkpoints(folder: str | Path) -> list[Path]:
    """The JSON files of the ``step_*`` checkpoints in ``folder`` with both files present,
    oldest (lowest step) first."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = []
    for p in folder.glob("step_*.json"):
        m = STEP_PATTERN.match(p.stem)
        if m and p.with_suffix(".safetensors").is_file():
            found.append((int(m.group(1)), p))
    return [p for _, p in sorted(found)]


def latest_checkpoint(folder: str | Path) -> Path | None:
    """The JSON file of the highest-step checkpoint in ``folder``, or None."""
    found = list_checkpoints(folder)
    return found[-1] if found else None


def keep_last(folder: str | Path, n: int) -> list[Path]:
    """Delete all but the ``n`` newest checkpoints in ``folder`` (``n <= 0``: keep all);
    returns the JSON paths removed. The JSON goes first, so a checkpoint never half-exists."""
    if n <= 0:
        return []
    old = list_checkpoints(folder)[:-n]
    for p in old:
        p.unlink(missing_ok=True)
        p.with_suffix(".safetensors").unlink(missing_ok=True)
    return old


# ----------------------------------------------------------------------------- save


def save_checkpoint(
    path_stem: str | Path,
    model_state: Mapping[str, Tensor],
    optimizer: torch.optim.Optimizer | None,
    meta: Mapping[str, Any],
) -> Path:
    """Write ``<stem>.safetensors`` and ``<stem>.json`` atomically; returns the JSON path.

    ``meta`` must be JSON-serialisable (paths, tuples and numpy scalars are converted).
    """
    stem = _stem_of(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    weights_path = stem.with_suffix(".safetensors")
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
    record = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "weights": weights_path.name,
        "sha256": hashlib.sha256(weights).hexdigest(),
        "meta": dict(meta),
        "optimizer": optim_json,
        "rng": {"numpy": _numpy_rng_state(), "python": _python_rng_state()},
    }
    text = json.dumps(record, indent=1, default=_json_default).encode()

    tmp_weights = _write_temp(weights_path, weights)
    try:
        tmp_json = _write_temp(json_path, text)
    except BaseException:
        tmp_weights.unlink(missing_ok=True)
        raise
    try:
        os.replace(tmp_weights, weights_path)
        os.replace(tmp_json, json_path)
    finally:
        tmp_weights.unlink(missing_ok=True)
        tmp_json.unlink(missing_ok=True)
    _fsync_dir(stem.parent)
    return json_path


def _write_temp(final: Path, data: bytes) -> Path:
    """``data`` in a fsync'd temporary file beside ``final`` (removed again on failure)."""
    fd, name = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent)
    tmp = Path(name)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return tmp


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):  # not every platform / file system allows it
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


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
    """Read and verify a checkpoint (given its stem, JSON or safetensors path)."""
    stem = _stem_of(path_stem_or_json)
    json_path = stem.with_suffix(".json")
    record = _read_record(json_path)
    weights_path = json_path.parent / str(record.get("weights", stem.name + ".safetensors"))
    try:
        data = weights_path.read_bytes()
    except FileNotFoundError:
        raise MapleInputError("checkpoint weights file is missing", source=weights_path) from None
    except OSError as e:
        raise MapleInputError(f"cannot read ({e})", source=weights_path) from None
    digest = hashlib.sha256(data).hexdigest()
    if digest != record.get("sha256"):
        raise MapleInputError(
            f"sha256 {digest[:12]}... does not match {str(record.get('sha256'))[:12]}... "
            f"recorded in {json_path.name} (the file is truncated, corrupted or from another "
            "checkpoint)",
            source=weights_path,
        )
    try:
        tensors = safetensors.torch.load(data)
    except Exception as e:  # safetensors raises its own error types
        raise MapleInputError(f"not a valid safetensors file ({e})", source=weights_path) from None

    model_state = {k[len("model/") :]: v for k, v in tensors.items() if k.startswith("model/")}
    optim_state = None
    if record.get("optimizer") is not None:
        optim_state = _join_optimizer_state(record["optimizer"], tensors, json_path)
    rng_json = record.get("rng") or {}
    cuda = [tensors[k] for k in sorted(_cuda_keys(tensors), key=lambda k: int(k.split("/")[-1]))]
    rng = {
        "torch": tensors.get("rng/torch"),
        "cuda": cuda,
        "numpy": rng_json.get("numpy"),
        "python": rng_json.get("python"),
    }
    meta = record.get("meta") or {}
    if not isinstance(meta, dict):
        raise MapleInputError("'meta' must be an object", source=json_path, field="meta")
    return Checkpoint(model_state, optim_state, rng, meta, json_path)


def read_checkpoint_meta(path_stem_or_json: str | Path) -> dict[str, Any]:
    """The ``meta`` of a checkpoint without reading its tensors (format checked, hash not)."""
    json_path = _stem_of(path_stem_or_json).with_suffix(".json")
    meta = _read_record(json_path).get("meta") or {}
    if not isinstance(meta, dict):
        raise MapleInputError("'meta' must be an object", source=json_path, field="meta")
    return meta


def _read_record(json_path: Path) -> dict[str, Any]:
    try:
        text = json_path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MapleInputError("checkpoint not found", source=json_path) from None
    except (OSError, UnicodeDecodeError) as e:
        raise MapleInputError(f"cannot read checkpoint ({e})", source=json_path) from None
    try:
        record = json.loads(text)
    except json.JSONDecodeError as e:
        raise MapleInputError(
            f"not valid JSON ({e}); the file is truncated or corrupted", source=json_path
        ) from None
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        raise MapleInputError(f"not a {FORMAT} file", source=json_path, field="format")
    version = record.get("version")
    if version not in SUPPORTED_VERSIONS:
        raise MapleInputError(
            f"unknown checkpoint format version {version!r} (this version of maple reads "
            f"{', '.join(map(str, SUPPORTED_VERSIONS))})",
            source=json_path,
            field="version",
        )
    if not isinstance(record.get("sha256"), str):
        raise MapleInputError("missing the weights' sha256", source=json_path, field="sha256")
    return record


def _cuda_keys(tensors: Mapping[str, Tensor]) -> list[str]:
    return [k for k in tensors if k.startswith("rng/cuda/")]


def _join_optimizer_state(
    optim_json: Any, tensors: Mapping[str, Tensor], json_path: Path
) -> dict[str, Any]:
    try:
        groups = [dict(g) for g in optim_json["param_groups"]]
        state: dict[int, dict[str, Any]] = {int(i): dict(v) for i, v in optim_json["state"].items()}
    except (KeyError, TypeError, ValueError, AttributeError):
        raise MapleInputError(
            "malformed optimizer state", source=json_path, field="optimizer"
        ) from None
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
    return {"state": state, "param_groups": groups}


# ----------------------------------------------------------------------------- apply


def apply_model_state(model: nn.Module, state: Mapping[str, Tensor], source: str | Path) -> None:
    """Load ``state`` into ``model`` (DDP-wrapped or not) with strict checking.

    A mismatch raises :class:`MapleInputError` naming ``source`` and listing the missing, the
    unexpected and the shape-mismatched tensors.
    """
    while isinstance(getattr(model, "module", None), nn.Module):
        model = model.module  # DDP / DataParallel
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
    model.load_state_dict(state, strict=True)


def apply_optimizer_state(
    optimizer: torch.optim.Optimizer, state: Mapping[str, Any], source: str | Path
) -> None:
    """``optimizer.load_state_dict(state)``, a mismatch raised as :class:`MapleInputError`."""
    try:
        optimizer.load_state_dict(dict(state))
    except (ValueError, KeyError, RuntimeError) as e:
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
    if rng.get("torch") is not None:
        torch.set_rng_state(rng["torch"])
    cuda = rng.get("cuda") or []
    if cuda and torch.cuda.is_available():
        for i, state in enumerate(cuda[: torch.cuda.device_count()]):
            torch.cuda.set_rng_state(state, i)
    try:
        if rng.get("numpy") is not None:
            kind, keys, pos, has_gauss, cached = rng["numpy"]
            state = (kind, np.asarray(keys, dtype=np.uint32), pos, has_gauss, cached)
            np.random.set_state(state)  # noqa: NPY002 (the global one)
        if rng.get("python") is not None:
            version, internal, gauss_next = rng["python"]
            random.setstate((version, tuple(internal), gauss_next))
    except (TypeError, ValueError) as e:
        raise MapleInputError(f"malformed RNG state ({e})", source=ckpt.path, field="rng") from None
