"""What a checkpoint's stored run config may ask for unless the user trusts it (``--trust-config``).

A checkpoint carries the config its model is built from, and the file is not signed: a
downloaded or edited checkpoint can ask for a model of many gigabytes, or name a Hugging Face
folder (``model.qwen_path``) whose loading may run a pickle. Before anything is built,
:func:`check_untrusted_config` refuses:

- any ``model.qwen_path`` (pretrained weights from a folder the checkpoint names);
- a model field beyond :data:`FIELD_LIMITS` (``raster_widths``: each entry and its length);
- a model of more than :data:`MAX_PARAMS` parameters (counted on the ``meta`` device, where
  nothing is allocated).

The message names the field and the limit and says how to load it anyway. The paper-size
configs (Qwen2.5-1.5B backbone) exceed :data:`MAX_PARAMS`: their checkpoints need
``--trust-config`` (``trust_config=True``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from maple.errors import MapleInputError

MAX_PARAMS = 200_000_000
"""Parameters (and buffers) a checkpoint's model may have without ``--trust-config``."""
FIELD_LIMITS: dict[str, int] = {
    "d_model": 8192, "n_layers": 128, "n_heads": 256, "mlp_ratio": 16, "image_tokens": 4096,
    "text_tokens": 4096, "text_hash_buckets": 1_000_000, "det_queries": 4096,
    "map_queries": 4096, "route_tokens": 1024, "num_planners": 256, "ego_modes": 256,
    "motion_modes": 256, "latent_dim": 8192, "gru_hidden": 16384,
}
"""Upper bounds of the model config's size fields without ``--trust-config``."""
MAX_RASTER_STAGES = 8
MAX_RASTER_WIDTH = 4096
HINT = "pass --trust-config (trust_config=True) to load it anyway if you trust its source"


def check_untrusted_config(cfg: Any, source: str | Path) -> int:
    """Raise :class:`MapleInputError` if the run config ``cfg`` (a ``TrainConfig``) asks for
    more than the limits of the module docstring; returns the model's parameter count."""
    m = cfg.model
    if m.qwen_path:
        raise MapleInputError(
            f"the checkpoint's config loads pretrained weights from {str(m.qwen_path)[:120]!r}; "
            + HINT, source=source, field="meta.config.model.qwen_path")
    for name, limit in FIELD_LIMITS.items():
        value = getattr(m, name, None)
        if isinstance(value, int) and value > limit:
            raise MapleInputError(f"{value} is beyond the limit {limit} for a checkpoint's "
                                  "config; " + HINT, source=source,
                                  field=f"meta.config.model.{name}")
    widths = tuple(m.raster_widths)
    if len(widths) > MAX_RASTER_STAGES or any(w > MAX_RASTER_WIDTH for w in widths):
        raise MapleInputError(f"{list(widths)[:12]} is beyond the limit ({MAX_RASTER_STAGES} "
                              f"stages of at most {MAX_RASTER_WIDTH}); " + HINT,
                              source=source, field="meta.config.model.raster_widths")
    n = count_parameters(cfg)
    if n > MAX_PARAMS:
        raise MapleInputError(f"the checkpoint's config builds a model of {n:,} parameters, "
                              f"more than {MAX_PARAMS:,}; " + HINT, source=source,
                              field="meta.config.model")
    return n


def count_parameters(cfg: Any) -> int:
    """Elements of every parameter and buffer of the model ``cfg`` builds, counted on the
    ``meta`` device (no memory is allocated, no weights are read)."""
    from maple.model import MapleModel

    with torch.device("meta"):
        model = MapleModel(cfg.model, cfg.sample)
    return sum(t.numel() for t in model.state_dict().values())
