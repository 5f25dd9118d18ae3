"""Oriented boxes: corners, signed separation and overlap (separating axis theorem).

A box is ``center`` (..., 2), ``yaw`` (...) radians counter-clockwise from +x, ``length`` (...)
along the heading and ``width`` (...) across it. Box arguments broadcast against each other.

Overlap convention: two boxes *overlap* when their intersection has positive area. Boxes whose
edges or corners only touch do not overlap (shapely: ``a.intersection(b).area > 0``, not
``a.intersects(b)``). Numerically, boxes overlap when they interpenetrate by more than ``tol``
metres along every separating axis; ``tol=None`` takes a per-dtype default (1e-9 m for float64,
1e-5 m for float32), so exactly touching boxes stay apart despite rounding. A negative ``tol``
makes near-touching (within ``|tol|``) count as overlap.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from maple.geometry._common import as_float, as_mask, default_tol


def box_corners(center: Tensor, yaw: Tensor, length: Tensor, width: Tensor) -> Tensor:
    """Corners of oriented boxes, counter-clockwise: rear-right, front-right, front-left, rear-left.

    ``center`` (..., 2), ``yaw``, ``length``, ``width`` (...), broadcasting. Returns (..., 4, 2).
    Differentiable in every argument.
    """
    center, yaw, length, width = as_float(center, yaw, length, width)
    c, s = torch.cos(yaw), torch.sin(yaw)
    hl, hw = length / 2, width / 2
    # Corner offsets in the box frame, CCW starting rear-right: (-hl,-hw) (hl,-hw) (hl,hw) (-hl,hw)
    sign_l = torch.tensor([-1.0, 1.0, 1.0, -1.0], dtype=c.dtype, device=c.device)
    sign_w = torch.tensor([-1.0, -1.0, 1.0, 1.0], dtype=c.dtype, device=c.device)
    lx = hl[..., None] * sign_l  # (..., 4)
    ly = hw[..., None] * sign_w  # (..., 4)
    c, s = c[..., None], s[..., None]
    x = center[..., None, 0] + c * lx - s * ly
    y = center[..., None, 1] + s * lx + c * ly
    return torch.stack([x, y], dim=-1)


class SatTerms(NamedTuple):
    """Separating-axis terms of pairs of boxes a, b (internal to the geometry package).

    Axes are a's heading ``(ca, sa)``, a's normal ``(-sa, ca)``, b's heading ``(cb, sb)``, b's
    normal ``(-sb, cb)``; ``radius`` holds, per axis, the half-extent of a plus that of b
    projected on it. Boxes with centre offset d overlap iff ``|d . axis_k| < radius_k`` for
    all four k. Fields keep their own (broadcastable) shapes.
    """

    ca: Tensor
    sa: Tensor
    cb: Tensor
    sb: Tensor
    radius: tuple[Tensor, Tensor, Tensor, Tensor]

    def project(self, dx: Tensor, dy: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Signed components of the vector (dx, dy) on the four axes."""
        return (dx * self.ca + dy * self.sa, dy * self.ca - dx * self.sa,
                dx * self.cb + dy * self.sb, dy * self.cb - dx * self.sb)


def sat_terms(
    yaw_a: Tensor, length_a: Tensor, width_a: Tensor,
    yaw_b: Tensor, length_b: Tensor, width_b: Tensor,
) -> SatTerms:
    """The :class:`SatTerms` of boxes a and b; arguments (...) broadcast."""
    ca, sa, cb, sb = torch.cos(yaw_a), torch.sin(yaw_a), torch.cos(yaw_b), torch.sin(yaw_b)
    # Relative rotation of b in a's frame, from products (accurate for tiny angle differences).
    cos_ab = (ca * cb + sa * sb).abs()
    sin_ab = (ca * sb - sa * cb).abs()
    hla, hwa, hlb, hwb = length_a / 2, width_a / 2, length_b / 2, width_b / 2
    radius = (
        hla + hlb * cos_ab + hwb * sin_ab,
        hwa + hlb * sin_ab + hwb * cos_ab,
        hlb + hla * cos_ab + hwa * sin_ab,
        hwb + hla * sin_ab + hwa * cos_ab,
    )
    return SatTerms(ca, sa, cb, sb, radius)


def box_separation(
    center_a: Tensor, yaw_a: Tensor, length_a: Tensor, width_a: Tensor,
    center_b: Tensor, yaw_b: Tensor, length_b: Tensor, width_b: Tensor,
) -> Tensor:
    """Signed separation of two broadcastable sets of oriented boxes (metres), shape (...).

    The largest gap ``|d . axis| - radius`` over the four separating axes (the boxes' edge
    normals; d is the centre offset). Negative: the boxes overlap and ``-separation`` is their
    penetration depth (the shortest translation that separates them). Positive: they are apart,
    and the value is a lower bound of their Euclidean distance (exact when the closest features
    are an edge and a vertex facing it). Zero: touching. Differentiable (piecewise), e.g. as a
    hinge in a collision loss.
    """
    center_a, yaw_a, length_a, width_a, center_b, yaw_b, length_b, width_b = as_float(
        center_a, yaw_a, length_a, width_a, center_b, yaw_b, length_b, width_b)
    sat = sat_terms(yaw_a, length_a, width_a, yaw_b, length_b, width_b)
    d = center_b - center_a
    proj = sat.project(d[..., 0], d[..., 1])
    gap = proj[0].abs() - sat.radius[0]
    for p, r in zip(proj[1:], sat.radius[1:], strict=True):
        gap = torch.maximum(gap, p.abs() - r)
    return gap


def boxes_overlap(
    center_a: Tensor, yaw_a: Tensor, length_a: Tensor, width_a: Tensor,
    center_b: Tensor, yaw_b: Tensor, length_b: Tensor, width_b: Tensor,
    *, tol: float | None = None,
) -> Tensor:
    """Whether boxes a and b overlap (positive-area intersection), bool (...), broadcasting.

    ``tol``: required interpenetration in metres (None: per-dtype default, see module doc).
    Touching boxes do not overlap; identical and contained boxes do.
    """
    sep = box_separation(center_a, yaw_a, length_a, width_a, center_b, yaw_b, length_b, width_b)
    return sep < -default_tol(tol, sep.dtype)


def pairwise_overlap(
    center: Tensor, yaw: Tensor, length: Tensor, width: Tensor,
    valid: Tensor | None = None, *, tol: float | None = None,
) -> Tensor:
    """Overlap between every pair of N boxes: bool (..., N, N), symmetric, diagonal False.

    ``center`` (..., N, 2); ``yaw``, ``length``, ``width`` (..., N) (broadcasting, e.g. scalar
    sizes); ``valid`` (..., N) bool, optional: invalid boxes overlap nothing.
    """
    center, yaw, length, width = as_float(center, yaw, length, width)
    yaw, length, width, _ = torch.broadcast_tensors(yaw, length, width, center[..., 0])
    overlap = boxes_overlap(
        center[..., :, None, :], yaw[..., :, None], length[..., :, None], width[..., :, None],
        center[..., None, :, :], yaw[..., None, :], length[..., None, :], width[..., None, :],
        tol=tol,
    )
    return overlap & pair_mask(valid, overlap)


def pair_mask(valid: Tensor | None, like: Tensor) -> Tensor:
    """Bool (..., N, N): both agents valid and not the same agent, for pair results ``like``.

    ``valid`` (..., N) or None (all valid).
    """
    n = like.shape[-1]
    mask = ~torch.eye(n, dtype=torch.bool, device=like.device)
    if valid is not None:
        v = as_mask(valid, like)
        mask = mask & v[..., :, None] & v[..., None, :]
    return mask
