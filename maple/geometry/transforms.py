"""Angles and 2D frame transforms (world <-> agent frame).

Conventions: right-handed world frame, angles in radians counter-clockwise from +x, wrapped to
(-pi, pi]. An agent frame has its origin at the agent's position and its +x axis along the
agent's heading (+y to its left).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from maple.geometry._common import as_float

TWO_PI = 2.0 * math.pi


def wrap_angle(angle: Tensor) -> Tensor:
    """Wrap angles to (-pi, pi]. Any shape; differentiable (gradient 1)."""
    (angle,) = as_float(angle)
    out = math.pi - torch.remainder(math.pi - angle, TWO_PI)
    # remainder can round up to exactly 2*pi for tiny negative arguments.
    return torch.where(out <= -math.pi, out + TWO_PI, out)


def heading_error(yaw: Tensor, ref_heading: Tensor) -> Tensor:
    """Signed heading error ``yaw - ref_heading`` wrapped to (-pi, pi]; broadcasts."""
    yaw, ref_heading = as_float(yaw, ref_heading)
    return wrap_angle(yaw - ref_heading)


def rotate(points: Tensor, yaw: Tensor) -> Tensor:
    """Rotate ``points`` (..., 2) counter-clockwise by ``yaw`` (...) about the origin.

    ``yaw`` broadcasts against ``points[..., 0]``. Returns (..., 2).
    """
    points, yaw = as_float(points, yaw)
    c, s = torch.cos(yaw), torch.sin(yaw)
    x, y = points[..., 0], points[..., 1]
    return torch.stack([c * x - s * y, s * x + c * y], dim=-1)


def to_frame(points: Tensor, origin: Tensor, yaw: Tensor) -> Tensor:
    """World points (..., 2) into the frame at ``origin`` (..., 2) with heading ``yaw`` (...).

    ``origin`` broadcasts against ``points`` and ``yaw`` against ``points[..., 0]``; e.g. a
    trajectory (A, T, 2) into each agent's own frame takes ``origin[:, None]``, ``yaw[:, None]``.
    Headings transform as ``wrap_angle(heading - yaw)``. Inverse of :func:`from_frame`.
    """
    points, origin, yaw = as_float(points, origin, yaw)
    return rotate(points - origin, -yaw)


def from_frame(points: Tensor, origin: Tensor, yaw: Tensor) -> Tensor:
    """Points (..., 2) given in the frame at ``origin`` (..., 2), heading ``yaw`` (...), into the
    world frame. Headings transform as ``wrap_angle(heading + yaw)``. Inverse of :func:`to_frame`.
    """
    points, origin, yaw = as_float(points, origin, yaw)
    return rotate(points, yaw) + origin
