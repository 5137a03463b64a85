"""Slope quantities from a terrain normal, and the angular error between normals."""

from __future__ import annotations

import torch
from torch import Tensor

_FLAT_SIN = 1e-6
"""sin(theta) below which a surface counts as flat, so its uphill direction is zero, not noise."""


def uphill_and_slope(normal: Tensor) -> tuple[Tensor, Tensor]:
    """Unit uphill tangent direction [N, 3] (zero on flat ground) and slope [N] (rad) of up-normals [N, 3]."""
    sin_theta = torch.linalg.vector_norm(normal[..., :2], dim=-1)  # [N]
    slope_rad = torch.atan2(sin_theta, normal[..., 2])  # [N], accurate for small and large angles
    up = torch.zeros_like(normal)
    up[..., 2] = 1.0
    # steepest ascent in the plane = world up minus its normal component; its length is sin(theta)
    ascent = up - normal[..., 2:3] * normal  # [N, 3]
    flat = sin_theta < _FLAT_SIN
    uphill = torch.where(flat[..., None], torch.zeros_like(ascent), ascent / sin_theta.clamp(min=_FLAT_SIN)[..., None])
    return uphill, slope_rad


def angular_error_deg(n_est: Tensor, n_true: Tensor) -> Tensor:
    """Angle between two batches of normals [N, 3] in degrees [N] (atan2 form: exact near 0 deg too)."""
    cross = torch.linalg.vector_norm(torch.linalg.cross(n_est, n_true, dim=-1), dim=-1)  # [N]
    dot = (n_est * n_true).sum(dim=-1)  # [N]
    return torch.rad2deg(torch.atan2(cross, dot))
