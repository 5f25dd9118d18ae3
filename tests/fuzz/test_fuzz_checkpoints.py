"""Fuzzing checkpoints (issue 13): whatever the JSON and the tensor file hold, loading either
succeeds or raises MapleInputError, never another exception, a hang or an unbounded read.

The mutated files get a recomputed hash where the test says so, so that the parsing behind the
hash check is reached too (a hostile file can carry a matching hash: the hash is not a
signature)."""

from __future__ import annotations

import json
import random
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from maple.errors import MapleInputError
from maple.train import checkpoint as ck
from maple.train.checkpoint import (
    apply_model_state,
    apply_optimizer_state,
    load_checkpoint,
    restore_rng,
    save_checkpoint,
)
from maple.train.optim import build_optimizer
from tests.train.helpers import tiny_mlp

SETTINGS = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats()
    | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=10), inner,
                                                                max_size=5),
    max_leaves=20,
)


def _template() -> tuple[dict, bytes]:
    """A real checkpoint (model, optimizer, RNG) as its JSON record and tensor bytes."""
    folder = Path(tempfile.mkdtemp())
    try:
        model = tiny_mlp()
        opt = build_optimizer(model, lr=1e-2, weight_decay=0.1, betas=(0.9, 0.99))
        model(torch.zeros(2, 4)).sum().backward()
        opt.step()
        path = save_checkpoint(folder / "c", model.state_dict(), opt,
                               {"step": 1, "stage": "t", "config": {"a": 1}})
        record = json.loads(path.read_text())
        return record, (folder / record["weights"]).read_bytes()
    finally:
        shutil.rmtree(folder)


RECORD, WEIGHTS = _template()


def _write(folder: Path, record, weights: bytes, rehash: bool) -> Path:
    if rehash and isinstance(record, dict):
        covered = {k: record.get(k) for k in ("meta", "optimizer", "rng")}
        try:
            record["sha256"] = ck._digest(weights, covered)
        except (TypeError, ValueError):
            pass
    name = record.get("weights") if isinstance(record, dict) else None
    target = folder / (name if isinstance(name, str) and "/" not in name and name not in
                       ("", ".", "..") and "\0" not in name else "c.0123456789ab.safetensors")
    try:
        target.write_bytes(weights)
    except OSError:
        pass
    path = folder / "c.json"
    path.write_text(json.dumps(record))
    return path


def _exercise(path: Path) -> None:
    """Load, then use what was loaded the way a resume does; only MapleInputError may escape."""
    saved = (torch.get_rng_state(), np.random.get_state(), random.getstate())  # noqa: NPY002
    try:
        ckpt = load_checkpoint(path)
        model = tiny_mlp()
        apply_model_state(model, ckpt.model_state, ckpt.path)
        if ckpt.optim_state is not None:
            opt = build_optimizer(model, lr=1e-2, weight_decay=0.1, betas=(0.9, 0.99))
            apply_optimizer_state(opt, ckpt.optim_state, ckpt.path)
        restore_rng(ckpt)
        _ = ckpt.step
    except MapleInputError:
        pass
    finally:
        torch.set_rng_state(saved[0])
        np.random.set_state(saved[1])  # noqa: NPY002
        random.setstate(saved[2])


KEYS = ("format", "version", "weights", "sha256", "meta", "optimizer", "rng")


@SETTINGS
@given(changes=st.dictionaries(st.sampled_from(KEYS + ("extra",)), json_values, max_size=3),
       dropped=st.sets(st.sampled_from(KEYS), max_size=2), rehash=st.booleans())
def test_fuzz_the_json_record(tmp_path_factory, changes, dropped, rehash):
    record = json.loads(json.dumps(RECORD))
    record.update(changes)
    for k in dropped:
        record.pop(k, None)
    _exercise(_write(tmp_path_factory.mktemp("j"), record, WEIGHTS, rehash))


@SETTINGS
@given(path=st.lists(st.sampled_from(["meta", "optimizer", "rng", "param_groups", "state", "0",
                                      "numpy", "python", "betas", "params", "step", "lr"]),
                     min_size=1, max_size=4),
       value=json_values)
def test_fuzz_nested_fields_with_a_matching_hash(tmp_path_factory, path, value):
    record = json.loads(json.dumps(RECORD))
    node = record
    for key in path[:-1]:
        nxt = node.get(key) if isinstance(node, dict) else None
        if isinstance(node, list) and key.isdigit() and int(key) < len(node):
            nxt = node[int(key)]
        if not isinstance(nxt, (dict, list)):
            break
        node = nxt
    if isinstance(node, dict):
        node[path[-1]] = value
    elif isinstance(node, list) and node:
        node[0] = value
    _exercise(_write(tmp_path_factory.mktemp("n"), record, WEIGHTS, rehash=True))


@SETTINGS
@given(data=st.binary(max_size=300), rehash=st.booleans())
def test_fuzz_arbitrary_tensor_bytes(tmp_path_factory, data, rehash):
    record = json.loads(json.dumps(RECORD))
    _exercise(_write(tmp_path_factory.mktemp("b"), record, data, rehash))


@SETTINGS
@given(flips=st.lists(st.tuples(st.integers(0, len(WEIGHTS) - 1), st.integers(1, 255)),
                      max_size=4),
       cut=st.one_of(st.none(), st.integers(0, len(WEIGHTS))),
       header_len=st.one_of(st.none(), st.integers(0, 2**64 - 1)))
def test_fuzz_damaged_tensor_files_with_a_matching_hash(tmp_path_factory, flips, cut,
                                                        header_len):
    data = bytearray(WEIGHTS)
    for i, x in flips:
        data[i] ^= x
    if header_len is not None:
        data[:8] = header_len.to_bytes(8, "little")
    if cut is not None:
        data = data[:cut]
    record = json.loads(json.dumps(RECORD))
    _exercise(_write(tmp_path_factory.mktemp("t"), record, bytes(data), rehash=True))


@SETTINGS
@given(header=json_values, body=st.binary(max_size=64))
def test_fuzz_safetensors_headers(tmp_path_factory, header, body):
    raw = json.dumps(header).encode()
    data = len(raw).to_bytes(8, "little") + raw + body
    record = json.loads(json.dumps(RECORD))
    _exercise(_write(tmp_path_factory.mktemp("h"), record, data, rehash=True))


@SETTINGS
@given(raw=st.binary(max_size=200))
def test_fuzz_raw_json_bytes(tmp_path_factory, raw):
    folder = tmp_path_factory.mktemp("r")
    (folder / "c.json").write_bytes(raw)
    _exercise(folder / "c.json")


def _model_template() -> tuple[dict, dict]:
    from maple.configio import config_to_dict
    from maple.train.trainer import TrainConfig, build_model
    from tests.model.conftest import TINY_DATA, TINY_MODEL

    cfg = TrainConfig(sample=TINY_DATA, model=TINY_MODEL)
    torch.manual_seed(0)
    return config_to_dict(cfg), build_model(cfg).state_dict()


CONFIG, STATE = _model_template()
MODEL_KEYS = sorted(CONFIG["model"])


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(changes=st.dictionaries(st.sampled_from(MODEL_KEYS),
                               st.integers(-5, 10**7) | json_values, max_size=3),
       section=st.sampled_from(["model", "sample", "data", None]),
       junk=json_values)
def test_fuzz_the_stored_config_through_load_model(tmp_path_factory, changes, section, junk):
    """The config a checkpoint carries: a model is built only when it fits the limits and the
    tensors; anything else is one MapleInputError."""
    from maple.train.trainer import load_model

    config = json.loads(json.dumps(CONFIG))
    config["model"].update(changes)
    if section is not None and not changes:
        config[section] = junk
    folder = tmp_path_factory.mktemp("m")
    save_checkpoint(folder / "model", STATE, None, {"config": config, "stage": "sft"})
    try:
        model, cfg = load_model(folder)
        assert cfg.model.d_model == CONFIG["model"]["d_model"]  # only the saved shapes fit
        assert sum(p.numel() for p in model.parameters()) > 0
    except MapleInputError:
        pass
