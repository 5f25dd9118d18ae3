"""Run configs that would write outside the output folder, explode or crash (issue 13, items
10 and 11): one MapleInputError naming the key (one line and exit 2 from the CLI), and nothing
written."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from maple.errors import MapleInputError
from maple.train.trainer import TrainConfig, check_run_dir, load_train_config, train


@pytest.mark.parametrize("name", ["../../x", "a/b", "..", ".", "", "a\\b", "x" * 201])
def test_a_run_name_is_one_path_component(name):
    with pytest.raises(MapleInputError) as e:
        load_train_config(None, [f"name={name}"])
    assert e.value.field == "name" and e.value.source == "--set"


def test_a_bad_name_in_a_file_names_the_file_and_key(tmp_path):
    toml = tmp_path / "run.toml"
    toml.write_text('name = "../escape"\nout_dir = "runs"\n')
    with pytest.raises(MapleInputError) as e:
        load_train_config(toml)
    assert e.value.field == "name" and e.value.source == str(toml)


@pytest.mark.parametrize("item, key", [
    ("sft.lr=1e300", "sft.lr"), ("sft.lr=inf", "sft.lr"), ("rl.lr=nan", "rl.lr"),
    ("pretrain.grad_clip=-inf", "pretrain.grad_clip"), ("model.dropout=1e10", "model.dropout"),
    ("sft.betas=[0.9, 1e300]", "sft.betas[1]"),
])
def test_non_finite_and_absurd_numbers_are_refused_with_the_key(item, key):
    with pytest.raises(MapleInputError, match="finite number") as e:
        load_train_config(None, [item])
    assert e.value.field == key


def test_reasonable_numbers_still_pass():
    cfg = load_train_config(None, ["sft.lr=3e-4", "sft.min_lr_ratio=1e-300", "rl.lr=1"])
    assert cfg.sft.lr == 3e-4 and cfg.rl.lr == 1.0


def test_a_symlink_loop_or_a_device_as_config(tmp_path):
    loop = tmp_path / "loop.toml"
    loop.symlink_to(loop)
    with pytest.raises(MapleInputError) as e:
        load_train_config(loop)
    assert e.value.source == str(loop)
    t0 = time.monotonic()
    with pytest.raises(MapleInputError, match="not a regular file"):
        load_train_config("/dev/zero")  # an unbounded read otherwise
    assert time.monotonic() - t0 < 5


def test_an_out_dir_that_is_a_file_or_unwritable_is_refused_before_anything(tmp_path):
    file = tmp_path / "file"
    file.write_text("keep")
    for out_dir, key in ((file, "out_dir"), (file / "sub", "out_dir"),
                         ("/proc/maple-test", "out_dir")):
        cfg = TrainConfig(out_dir=str(out_dir))
        with pytest.raises(MapleInputError) as e:
            train(cfg, "sft")
        assert e.value.field == key
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "run").write_text("a file where the run folder goes")
    with pytest.raises(MapleInputError, match="not a folder") as e:
        check_run_dir(TrainConfig(out_dir=str(tmp_path / "runs")))
    assert e.value.field == "name"
    assert file.read_text() == "keep"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "runs"]


def test_cli_one_line_exit_2_nothing_written(tmp_path):
    exe = Path(sys.executable).with_name("maple")
    file = tmp_path / "file"
    file.write_text("keep")
    loop = tmp_path / "loop.toml"
    loop.symlink_to(loop)
    work = tmp_path / "work"
    work.mkdir()
    cases = [
        ["--set", f"out_dir={file}"],
        ["--set", "out_dir=/proc/maple-test"],
        ["--set", f"out_dir={work}", "--set", "name=../../escaped"],
        ["--set", f"out_dir={work}", "--set", "sft.lr=1e300"],
        ["--config", str(loop)],
    ]
    for args in cases:
        r = subprocess.run([str(exe), "train", "--stage", "sft", *args], capture_output=True,
                           text=True, timeout=300, cwd=work)
        assert r.returncode == 2, (args, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), (args, r.stderr)
    assert file.read_text() == "keep" and os.listdir(work) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "loop.toml", "work"]
