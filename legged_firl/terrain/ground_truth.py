"""Ground-truth terrain queries at world (x, y), batched in torch on any device.

Everything is read from the heightfield (what MuJoCo collides with), not from the meshes:

- height: bilinear interpolation of ``heights_m``;
- surface normal: bilinear interpolation of central-difference gradient maps (one-sided at the
  field's border), ``n = (-dh/dx, -dh/dy, 1) / |.|``. On a riser or cliff the one-cell gradient is
  steep, as is the triangulated hfield MuJoCo builds there;
- slope angle ``theta = atan(|grad h|)``;
- uphill direction: the unit tangent of steepest ascent ``(gx, gy, |g|^2) / |.|``, the zero vector
  where ``|grad h| < flat_tol`` (flat ground has no uphill);
- support width: distance to the nearest drop edge, from a precomputed map. A cell is a drop edge
  if a 4-neighbour is lower by more than ``drop_m``; the edge itself lies between the two cells, so
  the map is the Euclidean distance to the nearest edge cell (``scipy.ndimage.distance_transform_edt``)
  plus half a cell, clamped to ``max_support_m``. On a beam of width w the centre line reads ~w/2.
  The cells below a cliff are not edges (nothing to fall from there) but do read a small width.

All queries are pure batched torch: no Python loop over points and no host synchronisation, so
they run inside a captured GPU rollout. Points outside the field clamp to its border.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy import ndimage

from legged_firl.terrain.grid import TerrainGrid

ONE_PLANE_TOLERANCE_DEG = 1.0
"""Largest angle between the true normals under a foot and under the base for "one plane"."""
ONE_PLANE_TOLERANCE_M = 0.02
"""Largest height gap between the terrain under a foot and the base's tangent plane (so two stair
treads, level but 5 cm apart, are not one plane)."""
DROP_M = 0.3
"""Height fall over one cell that counts as a drop edge (m)."""
MAX_SUPPORT_M = 2.0
"""Support width reported far from any drop (m)."""
FLAT_TOL = 1e-4
"""Gradient norm below which the ground has no uphill direction (tan of ~0.006 deg)."""


def central_gradients(heights: np.ndarray, res: float) -> tuple[np.ndarray, np.ndarray]:
    """(dh/dx, dh/dy) of a [ny, nx] field, central differences inside, one-sided at the border."""
    gy, gx = np.gradient(heights.astype(np.float64), res)  # each [ny, nx]
    return gx, gy


def support_width_map(
    heights: np.ndarray, res: float, drop_m: float = DROP_M, max_support_m: float = MAX_SUPPORT_M
) -> np.ndarray:
    """[ny, nx] distance (m) from each sample to the nearest drop edge, clamped to ``max_support_m``."""
    h = heights.astype(np.float64)
    edge = np.zeros(h.shape, dtype=bool)  # [ny, nx] high side of a drop
    edge[:, :-1] |= h[:, :-1] - h[:, 1:] > drop_m
    edge[:, 1:] |= h[:, 1:] - h[:, :-1] > drop_m
    edge[:-1, :] |= h[:-1, :] - h[1:, :] > drop_m
    edge[1:, :] |= h[1:, :] - h[:-1, :] > drop_m
    if not edge.any():
        return np.full(h.shape, max_support_m)
    dist = ndimage.distance_transform_edt(~edge, sampling=res)  # [ny, nx] to the nearest edge cell
    return np.minimum(dist + 0.5 * res, max_support_m)


class GroundTruth:
    """Batched ground-truth queries on a ``TerrainGrid``'s heightfield (see module docstring)."""

    def __init__(
        self,
        grid: TerrainGrid,
        device: str | torch.device = "cpu",
        *,
        drop_m: float = DROP_M,
        max_support_m: float = MAX_SUPPORT_M,
        flat_tol: float = FLAT_TOL,
    ) -> None:
        """Precompute the height, gradient and support-width maps on ``device`` (float32)."""
        self.device = torch.device(device)
        self.resolution_m = float(grid.resolution_m)
        self.flat_tol = float(flat_tol)
        ny, nx = grid.heights_m.shape
        self.shape = (ny, nx)
        gx, gy = central_gradients(grid.heights_m, grid.resolution_m)
        sw = support_width_map(grid.heights_m, grid.resolution_m, drop_m, max_support_m)
        maps = np.stack([grid.heights_m.astype(np.float64), gx, gy, sw], axis=-1)  # [ny, nx, 4]
        # one [ny*nx, 4] table so a query gathers all four maps with one index per corner
        self._maps = torch.as_tensor(maps.reshape(ny * nx, 4), dtype=torch.float32, device=self.device)
        # the height map alone, for the queries that need nothing else (scans, body contact): a quarter of the gather
        self._heights = self._maps[:, 0].contiguous()
        self._origin = torch.tensor(grid.origin_xy, dtype=torch.float32, device=self.device)  # [2]
        self._hi = torch.tensor([nx - 1, ny - 1], dtype=torch.float32, device=self.device)  # [2] last index
        self._nx = nx

    def _interp(self, xy: torch.Tensor, table: torch.Tensor | None = None) -> torch.Tensor:
        """Bilinear interpolation of the four maps at ``xy`` [N, 2] -> [N, 4] (h, gx, gy, support); of
        ``table`` ([cells] or [cells, K], e.g. the height map alone) instead -> [N] or [N, K]."""
        table = self._maps if table is None else table
        f = ((xy.to(self._maps) - self._origin) / self.resolution_m).clamp(min=0.0)  # [N, 2] fractional index
        f = torch.minimum(f, self._hi)
        i0 = torch.minimum(f.floor(), self._hi - 1).long()  # [N, 2]; last cell uses its left corner
        t = f - i0  # [N, 2] in [0, 1]
        ix, iy = i0[:, 0], i0[:, 1]
        base = iy * self._nx + ix  # [N]
        corners = torch.stack([base, base + 1, base + self._nx, base + self._nx + 1], dim=1)  # [N, 4]
        v = table[corners]  # [N, 4 corners(, K maps)]
        tx, ty = t[:, 0], t[:, 1]  # [N]
        if v.dim() == 3:
            tx, ty = tx[:, None], ty[:, None]  # [N, 1] against [N, K]
        bottom = v[:, 0] * (1 - tx) + v[:, 1] * tx  # [N(, K)]
        top = v[:, 2] * (1 - tx) + v[:, 3] * tx
        return bottom * (1 - ty) + top * ty

    def query(self, xy: torch.Tensor) -> dict[str, torch.Tensor]:
        """All queries at once: ``height`` [N], ``normal`` [N, 3], ``slope_rad`` [N],
        ``uphill_dir`` [N, 3], ``support_width_m`` [N]."""
        v = self._interp(xy)  # [N, 4]
        height, gx, gy, support = v[:, 0], v[:, 1], v[:, 2], v[:, 3]
        ones = torch.ones_like(gx)
        normal = torch.stack([-gx, -gy, ones], dim=1)  # [N, 3]
        normal = normal / normal.norm(dim=1, keepdim=True)
        g2 = gx * gx + gy * gy  # [N]
        g = g2.sqrt()
        slope = torch.atan(g)  # [N]
        uphill = torch.stack([gx, gy, g2], dim=1)  # [N, 3] tangent: moving along it by (gx, gy) climbs g2
        uphill_norm = uphill.norm(dim=1, keepdim=True).clamp(min=1e-12)
        uphill = torch.where((g > self.flat_tol).unsqueeze(1), uphill / uphill_norm, torch.zeros_like(uphill))
        return {
            "height": height,
            "normal": normal,
            "slope_rad": slope,
            "uphill_dir": uphill,
            "support_width_m": support,
        }

    def on_one_plane(self, base_xy: torch.Tensor, base: dict[str, torch.Tensor], foot_xy: torch.Tensor) -> torch.Tensor:
        """[N] bool: the terrain under every foot ``foot_xy`` [N, F, 2] lies on the true tangent plane
        under the base at ``base_xy`` [N, 2] (``base`` is :meth:`query` there): normals within
        :data:`ONE_PLANE_TOLERANCE_DEG`, heights within :data:`ONE_PLANE_TOLERANCE_M` of the plane.
        False where the feet straddle a kink (ramp foot, stair nosing, beam edge)."""
        n, feet = foot_xy.shape[:2]
        under = self.query(foot_xy.reshape(-1, 2))
        normals = under["normal"].reshape(n, feet, 3)  # [N, F, 3]
        normal = base["normal"][:, None, :]  # [N, 1, 3]
        cos_tol = float(np.cos(np.deg2rad(ONE_PLANE_TOLERANCE_DEG)))
        angle_ok = (normals * normal).sum(dim=-1) >= cos_tol  # [N, F]; both are unit normals
        d = foot_xy - base_xy[:, None, :]  # [N, F, 2]
        plane_h = base["height"][:, None] - (normal[..., 0] * d[..., 0] + normal[..., 1] * d[..., 1]) / normal[..., 2]
        height_ok = (under["height"].reshape(n, feet) - plane_h).abs() <= ONE_PLANE_TOLERANCE_M  # [N, F]
        return (angle_ok & height_ok).all(dim=1)

    def height(self, xy: torch.Tensor) -> torch.Tensor:
        """Terrain height (m) at ``xy`` [N, 2] -> [N]."""
        return self._interp(xy, self._heights)

    def normal(self, xy: torch.Tensor) -> torch.Tensor:
        """Unit surface normal (z > 0) at ``xy`` [N, 2] -> [N, 3]."""
        return self.query(xy)["normal"]

    def slope_rad(self, xy: torch.Tensor) -> torch.Tensor:
        """Slope angle theta (rad) at ``xy`` [N, 2] -> [N]."""
        return self.query(xy)["slope_rad"]

    def uphill_dir(self, xy: torch.Tensor) -> torch.Tensor:
        """Unit uphill direction in the tangent plane at ``xy`` [N, 2] -> [N, 3]; zero where flat."""
        return self.query(xy)["uphill_dir"]

    def support_width_m(self, xy: torch.Tensor) -> torch.Tensor:
        """Distance (m) to the nearest drop edge at ``xy`` [N, 2] -> [N], at most ``max_support_m``."""
        return self._interp(xy)[:, 3]
