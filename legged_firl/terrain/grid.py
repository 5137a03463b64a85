"""The terrain grid: tiles of one recipe, rows = difficulty levels, columns = variants.

Layout (world frame, metres): tile ``(r, c)`` spans ``x in [c*sx, (c+1)*sx]``, ``y in [r*sy, (r+1)*sy]``
so tile (0, 0) starts at the world origin, difficulty grows with y and variants go along x. The
heightfield adds a flat border of ``border_m`` at height 0 on every side, so
``origin_xy = (-border_m, -border_m)`` and ``heights_m[iy, ix]`` is the height at
``(origin_x + ix*res, origin_y + iy*res)``. Samples are corners (MuJoCo's hfield convention: the
first and last samples sit on the field's edges), so the field spans ``(nx-1)*res`` by ``(ny-1)*res``.

Every course runs along +x inside its tile; starts face +x (yaw 0 unless the recipe says otherwise).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field

import numpy as np
import trimesh
from tqdm import tqdm

from legged_firl.errors import ConfigError
from legged_firl.terrain.builders import BUILDERS, GROUND_THICKNESS_M, box, recipe_params
from legged_firl.terrain.config import TerrainConfig, difficulty_values, load_recipe
from legged_firl.terrain.raster import cast_heights

LEVEL_TOL_M = 1e-4
"""How far the heights under a goal disc may stray from the goal surface's height."""


@dataclass
class TerrainGrid:
    """A rasterised terrain grid with its starts, goals and per-tile meshes (see module docstring)."""

    heights_m: np.ndarray
    """[ny, nx] float32; ``heights_m[iy, ix]`` is the height at x = origin_x + ix*res, y = origin_y + iy*res."""
    resolution_m: float
    origin_xy: tuple[float, float]
    """World xy of ``heights_m[0, 0]``."""
    num_rows: int
    num_cols: int
    tile_size_m: tuple[float, float]
    """(sx, sy) of a tile; tile (r, c) spans x in [c*sx, (c+1)*sx], y in [r*sy, (r+1)*sy]."""
    starts: np.ndarray
    """[num_rows, num_cols, 4] float32: x, y, ground z at the start, yaw (rad) facing the course."""
    goals: np.ndarray
    """[num_rows, num_cols, 3] float32: goal disc centre x, y and ground z there."""
    goal_radius_m: float
    difficulty: np.ndarray
    """[num_rows] float32: the recipe's difficulty value per row (increasing)."""
    difficulty_name: str
    """What ``difficulty`` measures, with its unit (``ramp_angle_deg``, ``step_height_m``, ...)."""
    recipe: str
    border_m: float
    """Width of the flat margin at height 0 around the tiles."""
    meshes: list[trimesh.Trimesh] = field(repr=False)
    """Per-tile solids in the world frame, row-major (index ``r * num_cols + c``)."""

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) of the heightfield."""
        return self.heights_m.shape  # type: ignore[return-value]

    @property
    def size_m(self) -> tuple[float, float]:
        """World extent (x, y) spanned by the heightfield samples."""
        ny, nx = self.heights_m.shape
        return ((nx - 1) * self.resolution_m, (ny - 1) * self.resolution_m)

    def tile_origin(self, row: int, col: int) -> tuple[float, float]:
        """World xy of tile (row, col)'s corner."""
        return (col * self.tile_size_m[0], row * self.tile_size_m[1])

    def tile_meshes(self) -> list[trimesh.Trimesh]:
        """Per-tile solids in the world frame, row-major."""
        return self.meshes

    def mesh(self) -> trimesh.Trimesh:
        """The whole grid as one mesh: all tiles plus the flat border (for export and viewing)."""
        x0, y0 = self.origin_xy
        x1, y1 = x0 + self.size_m[0], y0 + self.size_m[1]
        tx, ty = self.num_cols * self.tile_size_m[0], self.num_rows * self.tile_size_m[1]
        z0 = -GROUND_THICKNESS_M
        border = [
            box(x0, x1, y0, 0.0, z0, 0.0),
            box(x0, x1, ty, y1, z0, 0.0),
            box(x0, 0.0, 0.0, ty, z0, 0.0),
            box(tx, x1, 0.0, ty, z0, 0.0),
        ]
        return trimesh.util.concatenate(self.meshes + border)


def _tile_rng(seed: int, row: int, col: int) -> np.random.Generator:
    # one independent stream per tile: changing the grid size does not reshuffle existing tiles
    return np.random.default_rng([seed, row, col])


def _bilinear(heights: np.ndarray, origin: tuple[float, float], res: float, x: float, y: float) -> float:
    ny, nx = heights.shape
    fx = min(max((x - origin[0]) / res, 0.0), nx - 1.0)
    fy = min(max((y - origin[1]) / res, 0.0), ny - 1.0)
    ix, iy = min(int(fx), nx - 2), min(int(fy), ny - 2)
    tx, ty = fx - ix, fy - iy
    h = heights.astype(np.float64)
    return float(
        (1 - ty) * ((1 - tx) * h[iy, ix] + tx * h[iy, ix + 1])
        + ty * ((1 - tx) * h[iy + 1, ix] + tx * h[iy + 1, ix + 1])
    )


def build_terrain(cfg: TerrainConfig, progress: bool = False) -> TerrainGrid:
    """Build and rasterise the grid ``cfg`` describes; deterministic for a given ``cfg`` (seed included).

    ``progress`` shows a tqdm bar over the tiles when stderr is a terminal (quiet in CI logs).

    Raises ``ConfigError`` for a bad recipe, unknown or ill-typed parameter, or a layout that does
    not fit (a part beyond the tile, a goal disc that is not on the goal surface).
    """
    spec = load_recipe(cfg)
    _, builder = BUILDERS[cfg.recipe]
    params = recipe_params(cfg.recipe, spec.params)
    sx, sy = spec.tile_size_m
    res, border = cfg.resolution_m, spec.border_m
    rows, cols = cfg.num_rows, cfg.num_cols
    origin = (-border, -border)
    # ceil keeps the border at least border_m wide when the extent is not a multiple of res
    nx = int(math.ceil((cols * sx + 2 * border) / res - 1e-9)) + 1
    ny = int(math.ceil((rows * sy + 2 * border) / res - 1e-9)) + 1
    xs = origin[0] + np.arange(nx) * res  # [nx]
    ys = origin[1] + np.arange(ny) * res  # [ny]
    heights = np.zeros((ny, nx), dtype=np.float64)  # [ny, nx]; the border stays at 0
    # each sample belongs to one tile (the last row/column of tiles also takes the far edge)
    col_of_x = np.where((xs >= 0) & (xs <= cols * sx), np.minimum(np.floor(xs / sx), cols - 1), -1).astype(int)
    row_of_y = np.where((ys >= 0) & (ys <= rows * sy), np.minimum(np.floor(ys / sy), rows - 1), -1).astype(int)

    levels = difficulty_values(spec.difficulty, rows)
    meshes: list[trimesh.Trimesh] = []
    tiles = []
    bar = tqdm(
        total=rows * cols, desc=f"terrain {cfg.recipe}", unit="tile", disable=not (progress and sys.stderr.isatty())
    )
    for r in range(rows):
        iy = np.nonzero(row_of_y == r)[0]
        for c in range(cols):
            rng = _tile_rng(cfg.seed, r, c)
            jitter = rng.uniform(-1.0, 1.0)
            scale = 1.0 if c == 0 else 1.0 + spec.variant_jitter * jitter  # column 0 is the nominal recipe
            tile = builder(params, levels[r], (sx, sy), scale, rng)
            ix = np.nonzero(col_of_x == c)[0]
            gx, gy = np.meshgrid(xs[ix], ys[iy])  # [len(iy), len(ix)]
            local = np.column_stack([gx.ravel() - c * sx, gy.ravel() - r * sy])  # [M, 2]
            heights[np.ix_(iy, ix)] = cast_heights(tile.mesh, local).reshape(gx.shape)
            world = tile.mesh.copy()
            world.apply_translation([c * sx, r * sy, 0.0])
            meshes.append(world)
            tiles.append(tile)
            bar.update()
    bar.close()

    heights32 = heights.astype(np.float32)
    starts = np.zeros((rows, cols, 4), dtype=np.float32)
    goals = np.zeros((rows, cols, 3), dtype=np.float32)
    yaw = math.radians(spec.start.yaw_deg)
    for r in range(rows):
        for c in range(cols):
            tile = tiles[r * cols + c]
            ox, oy = c * sx, r * sy
            s_xy = (ox + spec.start.x_m, oy + spec.start.y_m)
            g_xy = (ox + spec.goal.x_m, oy + spec.goal.y_m)
            s_z = _bilinear(heights32, origin, res, *s_xy)
            g_z = _bilinear(heights32, origin, res, *g_xy)
            _check_level(heights32, xs, ys, g_xy, spec.goal.radius_m, tile.goal_z_m, "goal", (r, c), (ox, oy))
            _check_level(heights32, xs, ys, s_xy, 0.0, tile.start_z_m, "start", (r, c), (ox, oy))
            starts[r, c] = (s_xy[0], s_xy[1], s_z, yaw)
            goals[r, c] = (g_xy[0], g_xy[1], g_z)

    return TerrainGrid(
        heights_m=heights32,
        resolution_m=res,
        origin_xy=origin,
        num_rows=rows,
        num_cols=cols,
        tile_size_m=(sx, sy),
        starts=starts,
        goals=goals,
        goal_radius_m=spec.goal.radius_m,
        difficulty=np.asarray(levels, dtype=np.float32),
        difficulty_name=spec.difficulty.name,
        recipe=cfg.recipe,
        border_m=border,
        meshes=meshes,
    )


def _check_level(
    heights: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    centre: tuple[float, float],
    radius: float,
    level: float | None,
    what: str,
    tile: tuple[int, int],
    tile_origin: tuple[float, float],
) -> None:
    """Raise ``ConfigError`` unless every sample within ``radius`` of ``centre`` is at ``level``."""
    if level is None:
        return
    # at least the samples within one cell, so a zero radius still checks the point itself
    reach = max(radius, float(xs[1] - xs[0]))
    ix = np.nonzero(np.abs(xs - centre[0]) <= reach)[0]
    iy = np.nonzero(np.abs(ys - centre[1]) <= reach)[0]
    gx, gy = np.meshgrid(xs[ix], ys[iy])
    inside = (gx - centre[0]) ** 2 + (gy - centre[1]) ** 2 <= reach**2
    near = heights[np.ix_(iy, ix)][inside]
    if (np.abs(near - level) > LEVEL_TOL_M).any():
        lx, ly = centre[0] - tile_origin[0], centre[1] - tile_origin[1]
        raise ConfigError(
            f"{what}: ({lx:.2f}, {ly:.2f}) (radius {radius:.2f} m) in tile {tile} is not on the {what} "
            f"surface at z = {level:.3f} m; allowed: a {what} placement on that surface "
            "(change start/goal x_m, y_m or the course lengths)"
        )
