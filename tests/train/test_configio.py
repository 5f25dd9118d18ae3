from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from maple.configio import config_from_dict, config_to_dict, field_docs, load_config
from maple.errors import MapleInputError


@dataclass(frozen=True)
class ModelCfg:
    """A model section."""

    width: int = 8
    """Hidden width."""
    kind: Literal["compact", "qwen2"] = "compact"
    """Backbone kind."""
    dropout: float = 0.0
    """Dropout probability."""

    def __post_init__(self) -> None:
        if self.width <= 0:
            raise ValueError(f"width must be positive, got {self.width}")


@dataclass(frozen=True)
class LoopCfg:
    lr: float = 1e-3
    """Learning rate."""
    betas: tuple[float, float] = (0.9, 0.999)
    """AdamW betas."""
    rates: tuple[float, ...] = (1.0, 2.0)
    """Rates."""
    progress: bool = True
    """Progress bar."""
    max_grad: float | None = None
    """Optional clip."""


@dataclass(frozen=True)
class RunCfg:
    name: str = "run"
    """Run name."""
    seed: int = 0
    """Seed."""
    model: ModelCfg = field(default_factory=ModelCfg)
    """The model."""
    loop: LoopCfg = field(default_factory=LoopCfg)
    """The loop."""


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_defaults_without_a_file():
    assert load_config(RunCfg, None) == RunCfg()


def test_nested_sections_and_conversions(tmp_path):
    p = write(
        tmp_path / "a.toml",
        'seed = 3\n[model]\nwidth = 16\nkind = "qwen2"\n[loop]\nlr = 1\nbetas = [0.8, 0.9]\n'
        "rates = [0.5, 1, 10]\nprogress = false\nmax_grad = 2\n",
    )
    cfg = load_config(RunCfg, p)
    assert cfg.seed == 3 and cfg.model.width == 16 and cfg.model.kind == "qwen2"
    assert cfg.loop.lr == 1.0 and isinstance(cfg.loop.lr, float)
    assert cfg.loop.betas == (0.8, 0.9) and cfg.loop.rates == (0.5, 1.0, 10.0)
    assert cfg.loop.progress is False and cfg.loop.max_grad == 2.0
    assert cfg.model.dropout == 0.0  # untouched keys keep their defaults


def test_overrides_apply_after_the_file(tmp_path):
    p = write(tmp_path / "a.toml", "[loop]\nlr = 0.1\n")
    cfg = load_config(
        RunCfg,
        p,
        [
            "loop.lr=0.5",
            "model.kind=qwen2",
            "name=123",
            "loop.betas=[0.1, 0.2]",
            "loop.max_grad=none",
            "seed=7",
        ],
    )
    assert cfg.loop.lr == 0.5 and cfg.model.kind == "qwen2" and cfg.name == "123"
    assert cfg.loop.betas == (0.1, 0.2) and cfg.loop.max_grad is None and cfg.seed == 7


@pytest.mark.parametrize(
    ("text", "expected"),
    [("true", True), ("false", False), ("True", True), ("no", False), ("on", True)],
)
def test_bool_parsing(text, expected):
    assert load_config(RunCfg, None, [f"loop.progress={text}"]).loop.progress is expected


def test_extends_loads_the_preset_first(tmp_path):
    (tmp_path / "presets").mkdir()
    write(tmp_path / "presets" / "base.toml", 'name = "base"\nseed = 1\n[model]\nwidth = 4\n')
    write(tmp_path / "presets" / "mid.toml", 'extends = "base.toml"\nseed = 2\n')
    p = write(tmp_path / "top.toml", 'extends = "presets/mid.toml"\n[model]\nkind = "qwen2"\n')
    cfg = load_config(RunCfg, p)
    assert (cfg.name, cfg.seed, cfg.model.width, cfg.model.kind) == ("base", 2, 4, "qwen2")


def test_extends_cycle_and_missing_preset(tmp_path):
    write(tmp_path / "a.toml", 'extends = "b.toml"\n')
    write(tmp_path / "b.toml", 'extends = "a.toml"\n')
    with pytest.raises(MapleInputError, match="cycle"):
        load_config(RunCfg, tmp_path / "a.toml")
    write(tmp_path / "c.toml", 'extends = "nope.toml"\n')
    with pytest.raises(MapleInputError, match="nope.toml"):
        load_config(RunCfg, tmp_path / "c.toml")


def test_unknown_key_names_file_key_and_valid_keys(tmp_path):
    p = write(tmp_path / "bad.toml", "[loop]\nlearning_rate = 0.1\n")
    with pytest.raises(MapleInputError) as e:
        load_config(RunCfg, p)
    msg = str(e.value)
    assert str(p) in msg and "loop.learning_rate" in msg
    for key in ("lr", "betas", "rates", "progress", "max_grad"):
        assert key in msg


def test_unknown_section_lists_top_level_keys(tmp_path):
    p = write(tmp_path / "bad.toml", "[optim]\nlr = 0.1\n")
    with pytest.raises(MapleInputError) as e:
        load_config(RunCfg, p)
    msg = str(e.value)
    assert "optim" in msg and "[model]" in msg and "[loop]" in msg and "seed" in msg


def test_unknown_override_names_set(tmp_path):
    with pytest.raises(MapleInputError) as e:
        load_config(RunCfg, None, ["model.depth=3"])
    assert e.value.source == "--set" and e.value.field == "model.depth"
    assert "width" in str(e.value) and "kind" in str(e.value)
    with pytest.raises(MapleInputError, match="KEY=VALUE"):
        load_config(RunCfg, None, ["model.width"])
    with pytest.raises(MapleInputError, match="not a section"):
        load_config(RunCfg, None, ["seed.x=1"])


def test_wrong_type(tmp_path):
    p = write(tmp_path / "bad.toml", '[model]\nwidth = "wide"\n')
    with pytest.raises(MapleInputError) as e:
        load_config(RunCfg, p)
    assert e.value.field == "model.width" and "integer" in str(e.value)
    with pytest.raises(MapleInputError, match="expected a number"):
        load_config(RunCfg, None, ["loop.lr=fast"])
    with pytest.raises(MapleInputError, match="bool"):
        load_config(RunCfg, None, ["loop.progress=2"])
    with pytest.raises(MapleInputError, match="2 values"):
        load_config(RunCfg, None, ["loop.betas=[0.9]"])
    with pytest.raises(MapleInputError, match="section"):
        load_config(RunCfg, None, ["model=3"])


def test_literal_choice_lists_choices():
    with pytest.raises(MapleInputError) as e:
        load_config(RunCfg, None, ["model.kind=llama"])
    msg = str(e.value)
    assert "'compact'" in msg and "'qwen2'" in msg and "llama" in msg


def test_post_init_error_names_the_key(tmp_path):
    with pytest.raises(MapleInputError) as e:
        load_config(RunCfg, None, ["model.width=-1"])
    assert e.value.field == "model.width" and "positive" in str(e.value)
    p = write(tmp_path / "bad.toml", "[model]\nwidth = 0\n")
    with pytest.raises(MapleInputError) as e:
        load_config(RunCfg, p)
    assert e.value.source == str(p) and "model" in e.value.field


def test_bad_toml_and_missing_file(tmp_path):
    p = write(tmp_path / "bad.toml", "[loop\n")
    with pytest.raises(MapleInputError, match="not valid TOML"):
        load_config(RunCfg, p)
    with pytest.raises(MapleInputError, match="not found"):
        load_config(RunCfg, tmp_path / "missing.toml")


def test_dict_round_trip_is_json_friendly():
    cfg = load_config(RunCfg, None, ["loop.max_grad=1.5", "model.kind=qwen2"])
    d = config_to_dict(cfg)
    assert d["loop"]["betas"] == [0.9, 0.999]
    assert config_from_dict(RunCfg, json.loads(json.dumps(d)), "meta") == cfg
    with pytest.raises(MapleInputError) as e:
        config_from_dict(RunCfg, {"loop": {"lr": "x"}}, "ckpt.json")
    assert e.value.source == "ckpt.json" and e.value.field == "loop.lr"


def test_field_docs():
    docs = field_docs(RunCfg)
    assert docs["seed"] == "Seed."
    assert docs["model"] == "The model."
    assert docs["model.width"] == "Hidden width."
    assert docs["loop.max_grad"] == "Optional clip."
    assert list(docs)[:3] == ["name", "seed", "model"]
