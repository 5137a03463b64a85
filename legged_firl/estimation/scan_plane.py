"""Height-scan grids and the terrain normal of a least-squares plane through a scan's points.

A scan is a fixed grid of points in the base's yaw frame (forward, left); the env reads the terrain's
height under each. :class:`ScanPlaneEstimator` fits ``z = a·x + b·y + c`` to the scan heights inside a
footprint box under the base. The grid is the same for every world and every step, so the least-squares
solution is one precomputed [3, K] matrix applied to the heights: a matmul a step, no solve, no host
synchronisation.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from legged_firl.cost.terms import beta
from legged_firl.errors import ConfigError, InputError
from legged_firl.estimation.geometry import uphill_and_slope
from legged_firl.estimation.normal_estimator import EstimatorOutput

SCAN_MODE = "scan_plane"
"""The task's ``estimator.mode`` that picks :class:`ScanPlaneEstimator`."""
MAX_SCAN_POINTS = 2048
"""Most points a scan may have (legged_gym's is 187)."""


def scan_axis(length_m: float, spacing_m: float) -> list[float]:
    """Offsets (m) of a centred row of points ``spacing_m`` apart spanning ``length_m`` (ends included)."""
    half = int(math.floor(length_m / (2.0 * spacing_m) + 1e-9))
    return [k * spacing_m for k in range(-half, half + 1)]


def scan_grid(size_m: list[float], spacing_m: float, offset_m: list[float]) -> Tensor:
    """[S, 2] scan points (forward, left) in the yaw frame: x-major, the forward axis varying slowest."""
    xs = torch.tensor(scan_axis(size_m[0], spacing_m)) + offset_m[0]
    ys = torch.tensor(scan_axis(size_m[1], spacing_m)) + offset_m[1]
    return torch.stack(torch.meshgrid(xs, ys, indexing="ij"), dim=-1).reshape(-1, 2)


def scan_world_xy(points: Tensor, base_xy: Tensor, yaw: Tensor) -> Tensor:
    """[N, S, 2] world positions of the yaw-frame ``points`` [S, 2] of robots at ``base_xy`` [N, 2], ``yaw`` [N]."""
    cos, sin = torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]
    px, py = points[:, 0][None], points[:, 1][None]
    return torch.stack([base_xy[:, :1] + cos * px - sin * py, base_xy[:, 1:2] + sin * px + cos * py], dim=-1)


class ScanPlaneEstimator:
    """Terrain normal from the height-scan points under the base: a least-squares plane, no memory.

    ``points`` [S, 2] is the scan (yaw frame); the plane is fitted to the ones inside the box
    ``footprint_m`` = (length, width) centred on the base. Unlike the foothold estimator it sees the
    terrain before the feet reach it and needs no touchdowns; like it, it is one plane: on stairs it
    gives the mean incline under the robot, not the tread's (flat) normal. Each fit is blended into
    the estimate by an exponential filter (``smoothing`` = weight of the previous estimate, as in the
    foothold estimator); the first fit after a reset replaces the flat reset value.
    """

    def __init__(
        self,
        num_envs: int,
        points: Tensor,
        footprint_m: list[float],
        device: torch.device | str,
        smoothing: float = 0.0,
    ) -> None:
        """Select the footprint's points and precompute the plane fit's pseudo-inverse."""
        if not 0.0 <= smoothing < 1.0:
            raise ConfigError(f"estimator.smoothing={smoothing!r} is not allowed; must be in [0, 1)")
        self.num_envs, self.device, self.smoothing = num_envs, torch.device(device), smoothing
        inside = (points[:, 0].abs() <= footprint_m[0] / 2 + 1e-6) & (points[:, 1].abs() <= footprint_m[1] / 2 + 1e-6)
        self.index = torch.nonzero(inside).flatten().to(self.device)  # [K] columns of the scan in the fit
        design = torch.cat([points[inside].double(), torch.ones(int(inside.sum()), 1, dtype=torch.float64)], dim=1)
        if design.shape[0] < 3 or torch.linalg.matrix_rank(design) < 3:
            raise ConfigError(
                f"estimator.scan_footprint_m={list(footprint_m)} holds {design.shape[0]} scan points, not spread "
                "in two directions; allowed: a box that holds at least 3 non-collinear scan points"
            )
        self._solve = torch.linalg.pinv(design).float().to(self.device)  # [3, K]: (a, b, c) = solve @ heights
        self._normal = torch.zeros(num_envs, 3, device=self.device)
        self._normal[:, 2] = 1.0
        self._has_estimate = torch.zeros(num_envs, dtype=torch.bool, device=self.device)

    @property
    def normal(self) -> Tensor:
        """[N, 3] current estimate (a view; do not write)."""
        return self._normal

    def state_dict(self) -> dict[str, Tensor]:
        """The current estimate and which worlds have one (the fit keeps nothing else)."""
        return {"normal": self._normal.clone(), "has_estimate": self._has_estimate.clone()}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        """Restore a :meth:`state_dict`; ``InputError`` for another world count or another estimator's state."""
        mine = self.state_dict()
        if set(state) != set(mine) or any(tuple(state[k].shape) != tuple(v.shape) for k, v in mine.items()):
            got = {k: tuple(v.shape) for k, v in state.items()}
            raise InputError(f"saved estimator state {got} is not a scan-plane estimate of {self.num_envs} worlds")
        self._normal = state["normal"].to(device=self.device, dtype=self._normal.dtype).clone()
        self._has_estimate = state["has_estimate"].to(device=self.device, dtype=torch.bool).clone()

    def reset(self, env_mask: Tensor) -> None:
        """Set the estimate of the worlds in ``env_mask`` [N] bool flat, to be replaced by their next fit."""
        mask = env_mask.to(self.device, torch.bool)
        flat = torch.zeros_like(self._normal)
        flat[:, 2] = 1.0
        self._normal = torch.where(mask[:, None], flat, self._normal)
        self._has_estimate = self._has_estimate & ~mask

    def update(self, scan_heights: Tensor, yaw: Tensor) -> EstimatorOutput:
        """Fit the plane to ``scan_heights`` [N, S] (the whole scan, noise included) of robots with ``yaw`` [N]."""
        if scan_heights.ndim != 2 or scan_heights.shape[0] != self.num_envs:
            raise InputError(
                f"scan-plane update: scan_heights {tuple(scan_heights.shape)}; expected ({self.num_envs}, S)"
            )
        coef = scan_heights[:, self.index] @ self._solve.T  # [N, 3]: slope along the heading, to the left, offset
        cos, sin = torch.cos(yaw), torch.sin(yaw)
        gx = coef[:, 0] * cos - coef[:, 1] * sin  # world-frame gradient of the plane
        gy = coef[:, 0] * sin + coef[:, 1] * cos
        raw = torch.stack([-gx, -gy, torch.ones_like(gx)], dim=-1)
        raw = raw / torch.linalg.vector_norm(raw, dim=-1, keepdim=True)
        blended = self.smoothing * self._normal + (1.0 - self.smoothing) * raw
        blended = blended / torch.linalg.vector_norm(blended, dim=-1, keepdim=True)
        self._normal = torch.where(self._has_estimate[:, None], blended, raw)
        self._has_estimate = torch.ones_like(self._has_estimate)
        uphill, slope = uphill_and_slope(self._normal)
        return EstimatorOutput(normal=self._normal.clone(), uphill_dir=uphill, slope_rad=slope, beta=beta(slope, 1.0))
