"""Private helpers shared by the geometry modules: tensor coercion and safe arithmetic."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

# Default overlap tolerance (metres) per dtype: boxes must interpenetrate by more than this along
# every separating axis to count as overlapping. Far below anything physical, far above rounding
# at driving-scene coordinates (float64: ~1e-12 m at 1e4 m; float32: ~4e-6 m at 60 m).
DEFAULT_TOL = {torch.float64: 1e-9, torch.float32: 1e-5, torch.float16: 1e-2, torch.bfloat16: 1e-1}


def as_float(*xs: Any) -> list[Tensor]:
    """Turn tensors, numpy arrays and Python numbers into tensors of one common float dtype.

    The dtype is the promotion of the floating inputs (tensors and arrays); integer or Python
    inputs alone give ``torch.get_default_dtype()``. The device is that of the first tensor.
    """
    ts = [x if isinstance(x, Tensor) else torch.as_tensor(x) for x in xs]
    dtype = None
    device = None
    for x, t in zip(xs, ts, strict=True):
        if device is None and isinstance(x, Tensor):
            device = t.device
        if t.is_floating_point() and not isinstance(x, (float, int)):
            dtype = t.dtype if dtype is None else torch.promote_types(dtype, t.dtype)
    dtype = torch.get_default_dtype() if dtype is None else dtype
    return [t.to(device=device, dtype=dtype) for t in ts]


def as_mask(valid: Any, like: Tensor) -> Tensor:
    """A bool mask tensor on ``like``'s device (``valid`` may be a tensor, array or list)."""
    return torch.as_tensor(valid, device=like.device).to(torch.bool)


def default_tol(tol: float | None, dtype: torch.dtype) -> float:
    """``tol`` itself, or the per-dtype default of :data:`DEFAULT_TOL`."""
    if tol is not None:
        return float(tol)
    return DEFAULT_TOL.get(dtype, 1e-5)


def safe_norm(v: Tensor, dim: int = -1) -> Tensor:
    """Euclidean norm along ``dim`` whose gradient is 0 (not NaN) at the zero vector."""
    sq = (v * v).sum(dim)
    pos = sq > 0
    return torch.where(pos, torch.sqrt(torch.where(pos, sq, torch.ones_like(sq))),
                       torch.zeros_like(sq))


def safe_div(num: Tensor, den: Tensor) -> Tensor:
    """``num / den`` where ``den != 0``, else 0, with finite gradients everywhere."""
    nz = den != 0
    return torch.where(nz, num / torch.where(nz, den, torch.ones_like(den)),
                       torch.zeros_like(num))
