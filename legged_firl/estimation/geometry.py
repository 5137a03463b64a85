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


def smallest_eigenpair_sym3(cov: Tensor) -> tuple[Tensor, Tensor]:
    """Eigenvalues [N, 3] (ascending) and the least-eigenvalue unit eigenvector [N, 3] of symmetric [N, 3, 3].

    Closed form (Smith 1961, trigonometric roots of the characteristic cubic), then the eigenvector
    as the largest cross product of two rows of ``cov - lambda_min I``. Unlike ``torch.linalg.eigh``,
    which on CUDA waits for the solver's error flag on the host every call, this is a handful of
    elementwise kernels with no host synchronisation. Computed in float64. Where the two smallest
    eigenvalues coincide the eigenvector is any unit vector of their plane (as for eigh).
    """
    a = cov.double()
    a00, a11, a22 = a[:, 0, 0], a[:, 1, 1], a[:, 2, 2]
    a01, a02, a12 = a[:, 0, 1], a[:, 0, 2], a[:, 1, 2]
    q = (a00 + a11 + a22) / 3.0  # [N]
    p1 = a01**2 + a02**2 + a12**2
    p2 = (a00 - q) ** 2 + (a11 - q) ** 2 + (a22 - q) ** 2 + 2.0 * p1
    p = torch.sqrt(p2 / 6.0)  # [N]
    eye = torch.eye(3, dtype=a.dtype, device=a.device)
    b = (a - q[:, None, None] * eye) / p.clamp(min=1e-300)[:, None, None]  # [N, 3, 3]
    det = (  # cofactor expansion: torch.linalg.det would go through a batched LU
        b[:, 0, 0] * (b[:, 1, 1] * b[:, 2, 2] - b[:, 1, 2] * b[:, 2, 1])
        - b[:, 0, 1] * (b[:, 1, 0] * b[:, 2, 2] - b[:, 1, 2] * b[:, 2, 0])
        + b[:, 0, 2] * (b[:, 1, 0] * b[:, 2, 1] - b[:, 1, 1] * b[:, 2, 0])
    )
    r = (det / 2.0).clamp(-1.0, 1.0)
    phi = torch.acos(r) / 3.0
    lam_max = q + 2.0 * p * torch.cos(phi)
    lam_min = q + 2.0 * p * torch.cos(phi + 2.0 * torch.pi / 3.0)
    lam_mid = 3.0 * q - lam_max - lam_min
    evals = torch.stack([lam_min, lam_mid, lam_max], dim=-1)  # [N, 3]

    m = a - lam_min[:, None, None] * eye  # [N, 3, 3], rank <= 2
    crosses = torch.stack(
        [
            torch.linalg.cross(m[:, 0], m[:, 1]),
            torch.linalg.cross(m[:, 0], m[:, 2]),
            torch.linalg.cross(m[:, 1], m[:, 2]),
        ],
        dim=1,
    )  # [N, 3, 3]
    lengths = torch.linalg.vector_norm(crosses, dim=-1)  # [N, 3]
    best = lengths.argmax(dim=1)  # [N]
    rows = torch.arange(a.shape[0], device=a.device)
    vec = crosses[rows, best]  # [N, 3]
    length = lengths[rows, best]
    # rank < 2 (the two smallest eigenvalues coincide): any unit vector orthogonal to the one
    # remaining row is an eigenvector; cross that row with the axis it leans on least
    row_norms = torch.linalg.vector_norm(m, dim=-1)  # [N, 3]
    row = m[rows, row_norms.argmax(dim=1)]  # [N, 3]
    axis = eye[row.abs().argmin(dim=1)]  # [N, 3]
    ortho = torch.linalg.cross(row, axis)
    ortho_len = torch.linalg.vector_norm(ortho, dim=-1)
    ortho = torch.where((ortho_len > 0.0)[:, None], ortho / ortho_len.clamp(min=1e-300)[:, None], eye[2].expand_as(vec))
    rank2 = length > 1e-10 * row_norms.amax(dim=1) ** 2  # cross of two independent rows, relative to their size
    vec = torch.where(rank2[:, None], vec / length.clamp(min=1e-300)[:, None], ortho)
    return evals.to(cov.dtype), vec.to(cov.dtype)
