"""The cost terms, one function each. Pure tensor ops: they run inside a GPU rollout (no host sync).

Every term returns an unweighted ``[N]`` tensor; ``legged_firl.cost.step`` applies the weights.
"""

from __future__ import annotations

import torch
from torch import Tensor

from legged_firl.cost.config import CostConfig
from legged_firl.cost.inputs import CostInputs

_EPS = 1e-9


def beta(slope_rad: Tensor, eta: float) -> Tensor:
    """Uphill weight beta(x) = eta * max(0, sin theta(x)) (App. M): 0.2079 at 12 deg, 0.0872 at 5 deg. [N]"""
    return eta * torch.clamp(torch.sin(slope_rad), min=0.0)


_METRICS: dict[tuple, Tensor] = {}
"""``diag(M)`` as a tensor per (values, dtype, device), made once: a step copies no host data to the
device (a copy from unpinned host memory cannot be captured in a CUDA graph, and costs a sync)."""


def _metric(metric_diag: list[float], like: Tensor) -> Tensor:
    key = (tuple(float(x) for x in metric_diag), like.dtype, like.device)
    if key not in _METRICS:
        _METRICS[key] = torch.as_tensor(key[0], dtype=like.dtype, device=like.device)  # [3]
    return _METRICS[key]


def energy_sqrt_quadratic(v: Tensor, metric_diag: list[float]) -> Tensor:
    """sqrt(v^T M v) with M = diag(metric_diag) (eq. 1): a norm, hence 1-homogeneous and subadditive. [N]"""
    m = _metric(metric_diag, v)
    # clamp guards the sqrt against -0.0 from rounding; the value at v = 0 stays exactly 0
    return torch.sqrt(torch.clamp((v * v * m).sum(dim=-1), min=0.0))


def energy_squared_speed(v: Tensor) -> Tensor:
    """||v||^2 as eq. 11/12 write it. Quadratic, so NOT 1-homogeneous: F(cv) = c^2 F(v) for this term. [N]"""
    return (v * v).sum(dim=-1)


def uphill_drift(v: Tensor, uphill_dir: Tensor, slope_rad: Tensor, eta: float) -> Tensor:
    """beta(x) * max(0, n(x) . v) (eq. 2 with n the unit uphill tangent direction). [N]

    For a velocity in the tangent plane n . v * sin(theta) is the climb rate, so with eta = 1 this
    term is the vertical speed against gravity; downhill and level motion cost nothing here.
    """
    along_uphill = (v * uphill_dir).sum(dim=-1)  # [N]
    return beta(slope_rad, eta) * torch.clamp(along_uphill, min=0.0)


def lateral_direction(heading_world: Tensor, normal: Tensor) -> Tensor:
    """Unit tangent-plane direction orthogonal to the heading, [N, 3]; zero if the heading is along the normal."""
    heading_t = heading_world - (heading_world * normal).sum(dim=-1, keepdim=True) * normal  # [N, 3]
    lateral = torch.linalg.cross(normal, heading_t, dim=-1)  # [N, 3], |lateral| = |heading_t|
    norm = torch.linalg.vector_norm(lateral, dim=-1, keepdim=True)  # [N, 1]
    # a base pointing along the normal (fallen over) has no defined lateral axis; the term is then 0
    return torch.where(norm > _EPS, lateral / norm.clamp(min=_EPS), torch.zeros_like(lateral))


def lateral_friction(cfg: CostConfig, v: Tensor, inp: CostInputs) -> Tensor:
    """lambda * ||P_lat v|| / mu, times ``narrow_support_gain`` on support narrower than the threshold. [N]

    Eq. 3 with the friction and support-width scaling of App. D.1.
    """
    lateral = lateral_direction(inp.heading_world, inp.normal)  # [N, 3]
    lateral_speed = torch.abs((v * lateral).sum(dim=-1))  # [N] = ||P_lat v|| for a rank-1 projector
    scale = cfg.lam / torch.clamp(inp.friction, min=cfg.friction_floor)  # [N]
    narrow = inp.support_width_m < cfg.support_threshold_m  # [N] bool
    gain = torch.where(narrow, torch.full_like(scale, cfg.narrow_support_gain), torch.ones_like(scale))
    return scale * gain * lateral_speed


def impact(cfg: CostConfig, inp: CostInputs) -> Tensor:
    """Max foot normal force over the interval / ``impact_scale_n``. [N]

    A state feature, not part of the metric: it does not scale with v.
    """
    return torch.clamp(inp.impact_n, min=0.0) / cfg.impact_scale_n


def curvature(inp: CostInputs) -> Tensor:
    """|yaw rate| (rad/s): the cost of heading changes, App. J.1 (iii). [N]"""
    return torch.abs(inp.yaw_rate)


def speed(v: Tensor) -> Tensor:
    """||v||, the Euclidean speed used by the isotropic and ANF costs. [N]"""
    return torch.linalg.vector_norm(v, dim=-1)


def uphill_indicator(v: Tensor, uphill_dir: Tensor) -> Tensor:
    """1[n . v > 0] of eq. 9 as a float [N]; always 0 on flat ground, where ``uphill_dir`` is zero."""
    return ((v * uphill_dir).sum(dim=-1) > 0.0).to(v.dtype)
