"""Sub-terrain builders: one trimesh solid per tile, in the tile's frame ``[0, sx] x [0, sy]``.

Each recipe is a parameter dataclass plus a function ``(params, difficulty, tile_size_m, scale,
rng) -> Tile``. ``difficulty`` is the row's value (deg, m) and ``scale`` the column's jitter factor
applied to lengths/widths named in each docstring. Every course runs along +x (the start faces +x)
and every tile meets its neighbours at height 0 along its rim, so tiles join without seams.

Solids may overlap (a ramp sits on the ground slab): the rasteriser keeps the highest surface,
so no boolean union is needed. Vertical faces (risers, cliffs) are kept exactly vertical.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import trimesh

from legged_firl.config import from_dict
from legged_firl.errors import ConfigError

GROUND_THICKNESS_M = 0.1
"""Thickness of the ground slab under each tile (only visible in mesh exports)."""


@dataclass
class Tile:
    """One built tile."""

    mesh: trimesh.Trimesh
    """Tile-local solid(s), z up, ground top at z = 0."""
    goal_z_m: float | None
    """Height of the level surface the goal disc must lie on; None where the goal surface is not level."""
    start_z_m: float | None
    """Height of the level surface under the start; None where it is not level."""


def _check_positive(obj: Any) -> None:
    """Every numeric field of a parameter dataclass must be > 0 (all are lengths or counts)."""
    for f in fields(obj):
        value = getattr(obj, f.name)
        if isinstance(value, (int, float)) and not value > 0:
            raise ConfigError(f"params.{f.name}: {value!r} is not allowed; allowed: > 0")


def _check_fits(end: float, limit: float, what: str) -> None:
    if end > limit + 1e-9:
        raise ConfigError(
            f"params: the {what} ends at {end:.3f} m, beyond the tile ({limit:.3f} m); "
            "allowed: shorter parts or a larger tile_size_m"
        )


def box(x0: float, x1: float, y0: float, y1: float, z0: float, z1: float) -> trimesh.Trimesh:
    """Axis-aligned box spanning the given ranges (outward normals)."""
    b = trimesh.creation.box(extents=[x1 - x0, y1 - y0, z1 - z0])
    b.apply_translation([(x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2])
    return b


def wedge(x0: float, x1: float, y0: float, y1: float, height: float) -> trimesh.Trimesh:
    """Solid ramp rising along +x from z = 0 at x0 to ``height`` at x1 (vertical back face)."""
    corners = np.array(
        [[x0, y0, 0.0], [x1, y0, 0.0], [x1, y0, height], [x0, y1, 0.0], [x1, y1, 0.0], [x1, y1, height]]
    )  # [6, 3]
    return trimesh.Trimesh(vertices=corners).convex_hull


def ground(sx: float, sy: float) -> trimesh.Trimesh:
    """The ground slab of a tile, top at z = 0."""
    return box(0.0, sx, 0.0, sy, -GROUND_THICKNESS_M, 0.0)


@dataclass(kw_only=True)
class FlatParams:
    """Flat ground (sanity task). No parameters."""


def build_flat(
    p: FlatParams, difficulty: float, tile_size_m: tuple[float, float], scale: float, rng: np.random.Generator
) -> Tile:
    """A level tile at height 0; difficulty and jitter have no effect."""
    return Tile(mesh=ground(*tile_size_m), goal_z_m=0.0, start_z_m=0.0)


@dataclass(kw_only=True)
class RampParams:
    """Flat run-up, a rigid ramp rising along +x, and a raised platform carrying the goal.

    The platform height is ``ramp_length_m * tan(angle)``: the ramp's horizontal run is fixed so the
    course layout (and the goal) stays put while the angle grows over the rows. The ramp is wider
    (y) than it is long (x), so a diagonal ascent at a gentler effective slope is possible.
    """

    run_up_m: float = 2.0
    """Flat ground from the tile's start edge to the ramp's foot."""
    ramp_length_m: float = 2.5
    """Horizontal run of the ramp (jittered)."""
    ramp_width_m: float = 6.0
    """Width of ramp and platform across the course (jittered), centred on the tile."""
    platform_length_m: float = 3.0
    """Length of the raised platform beyond the ramp's top edge."""

    def validate(self) -> None:
        """Raise ``ConfigError`` for non-positive lengths."""
        _check_positive(self)


def build_ramp(
    p: RampParams, angle_deg: float, tile_size_m: tuple[float, float], scale: float, rng: np.random.Generator
) -> Tile:
    """Ramp at ``angle_deg``; ``ramp_length_m`` and ``ramp_width_m`` scale with ``scale``."""
    if not 0.0 < angle_deg < 60.0:
        raise ConfigError(f"ramp_angle_deg: {angle_deg!r} is not allowed; allowed: 0 < angle < 60")
    sx, sy = tile_size_m
    length, width = p.ramp_length_m * scale, p.ramp_width_m * scale
    _check_fits(width, sy, "ramp width")
    height = length * math.tan(math.radians(angle_deg))
    x0, x1 = p.run_up_m, p.run_up_m + length
    x2 = x1 + p.platform_length_m
    _check_fits(x2, sx, "platform")
    y0, y1 = (sy - width) / 2, (sy + width) / 2
    parts = [ground(sx, sy), wedge(x0, x1, y0, y1, height), box(x1, x2, y0, y1, 0.0, height)]
    return Tile(mesh=trimesh.util.concatenate(parts), goal_z_m=height, start_z_m=0.0)


@dataclass(kw_only=True)
class StaircaseParams:
    """Flat run-up, a straight flight of ``num_steps`` risers up along +x, and a landing with the goal.

    Riser ``k`` (0-based) stands at ``run_up_m + k * step_depth_m``; the last riser leads onto the
    landing at ``num_steps * step_height``.
    """

    run_up_m: float = 2.0
    step_depth_m: float = 0.3
    """Tread depth (jittered)."""
    num_steps: int = 6
    """Number of risers, the last one onto the landing."""
    stair_width_m: float = 4.0
    """Width of the flight and landing (jittered), centred on the tile."""
    landing_length_m: float = 3.0

    def validate(self) -> None:
        """Raise ``ConfigError`` for non-positive values."""
        _check_positive(self)


def build_staircase(
    p: StaircaseParams, step_height_m: float, tile_size_m: tuple[float, float], scale: float, rng: np.random.Generator
) -> Tile:
    """Staircase with ``step_height_m`` risers; ``step_depth_m`` and ``stair_width_m`` scale."""
    if not 0.0 < step_height_m <= 0.5:
        raise ConfigError(f"step_height_m: {step_height_m!r} is not allowed; allowed: 0 < h <= 0.5")
    sx, sy = tile_size_m
    depth, width = p.step_depth_m * scale, p.stair_width_m * scale
    _check_fits(width, sy, "stair width")
    landing_x0 = p.run_up_m + (p.num_steps - 1) * depth
    landing_x1 = landing_x0 + p.landing_length_m
    _check_fits(landing_x1, sx, "landing")
    y0, y1 = (sy - width) / 2, (sy + width) / 2
    parts = [ground(sx, sy)]
    for k in range(p.num_steps - 1):
        x0 = p.run_up_m + k * depth
        parts.append(box(x0, x0 + depth, y0, y1, 0.0, (k + 1) * step_height_m))
    top = p.num_steps * step_height_m
    parts.append(box(landing_x0, landing_x1, y0, y1, 0.0, top))
    return Tile(mesh=trimesh.util.concatenate(parts), goal_z_m=top, start_z_m=0.0)


@dataclass(kw_only=True)
class PlatformBeamParams:
    """Two wide platforms joined by a narrow beam (short, risky) and a wide detour (long, safe).

    Everything walkable is raised ``platform_height_m`` above the ground at z = 0, so the drop
    beside the beam is that deep and the heightfield stays >= 0. Both platforms span the tile's
    width less ``rim_m``; the beam runs along +x at ``beam_y_m``; the detour bridge runs along the
    low-y side of the gap, so going round is much longer than crossing the beam.
    """

    platform_height_m: float = 1.0
    rim_m: float = 0.5
    """Ground strip around the structure, so neighbouring tiles join at z = 0."""
    platform_length_m: float = 2.0
    """Length (x) of the start platform; the goal platform fills the tile beyond the gap."""
    gap_length_m: float = 3.0
    """Length of the drop between the platforms, i.e. of beam and detour (jittered)."""
    beam_y_m: float = 5.0
    """Beam centre line (tile-local y)."""
    detour_width_m: float = 1.5
    """Width of the detour bridge (jittered)."""

    def validate(self) -> None:
        """Raise ``ConfigError`` for non-positive values."""
        _check_positive(self)


def build_platform_beam(
    p: PlatformBeamParams, beam_width_m: float, tile_size_m: tuple[float, float], scale: float, rng: np.random.Generator
) -> Tile:
    """Platforms, beam of ``beam_width_m`` and detour; ``gap_length_m`` and ``detour_width_m`` scale."""
    if not 0.0 < beam_width_m <= 2.0:
        raise ConfigError(f"beam_width_m: {beam_width_m!r} is not allowed; allowed: 0 < w <= 2")
    sx, sy = tile_size_m
    h, rim = p.platform_height_m, p.rim_m
    gap, detour = p.gap_length_m * scale, p.detour_width_m * scale
    a0, a1 = rim, rim + p.platform_length_m  # start platform x range
    b0, b1 = a1 + gap, sx - rim  # goal platform x range: the rest of the tile, so jitter keeps it inside
    _check_fits(b0 + 1.0, b1, "gap (the goal platform needs >= 1 m)")
    y0, y1 = rim, sy - rim
    beam_y0, beam_y1 = p.beam_y_m - beam_width_m / 2, p.beam_y_m + beam_width_m / 2
    _check_fits(beam_y1, y1, "beam (beam_y_m + width/2)")
    if beam_y0 <= y0 + detour + beam_width_m:
        raise ConfigError(
            f"params.beam_y_m: {p.beam_y_m!r} puts the beam next to the detour; "
            f"allowed: > {y0 + detour + 1.5 * beam_width_m:.3f} m so a drop separates them"
        )
    parts = [
        ground(sx, sy),
        box(a0, a1, y0, y1, 0.0, h),
        box(b0, b1, y0, y1, 0.0, h),
        box(a1, b0, beam_y0, beam_y1, 0.0, h),
        box(a1, b0, y0, y0 + detour, 0.0, h),
    ]
    return Tile(mesh=trimesh.util.concatenate(parts), goal_z_m=h, start_z_m=h)


@dataclass(kw_only=True)
class RoughParams:
    """Random smooth bumps (Gaussian), seeded per tile; the highest point equals the row's height.

    The bumps fade to zero over ``taper_m`` inside a flat ``rim_m`` so tiles join at z = 0.
    """

    num_bumps: int = 60
    bump_radius_min_m: float = 0.15
    """Gaussian sigma range of the bumps (jittered)."""
    bump_radius_max_m: float = 0.5
    mesh_spacing_m: float = 0.1
    """Vertex spacing of the surface mesh."""
    rim_m: float = 0.5
    taper_m: float = 1.0

    def validate(self) -> None:
        """Raise ``ConfigError`` for non-positive values or a reversed radius range."""
        _check_positive(self)
        if self.bump_radius_max_m < self.bump_radius_min_m:
            raise ConfigError(
                f"params.bump_radius_max_m: {self.bump_radius_max_m!r} is not allowed; "
                f"allowed: >= bump_radius_min_m ({self.bump_radius_min_m})"
            )


def build_rough(
    p: RoughParams, bump_height_m: float, tile_size_m: tuple[float, float], scale: float, rng: np.random.Generator
) -> Tile:
    """Bumpy surface whose maximum is ``bump_height_m``; bump radii scale with ``scale``."""
    if not 0.0 < bump_height_m <= 1.0:
        raise ConfigError(f"bump_height_m: {bump_height_m!r} is not allowed; allowed: 0 < h <= 1")
    sx, sy = tile_size_m
    nvx, nvy = int(round(sx / p.mesh_spacing_m)) + 1, int(round(sy / p.mesh_spacing_m)) + 1
    gx, gy = np.meshgrid(np.linspace(0.0, sx, nvx), np.linspace(0.0, sy, nvy))  # [nvy, nvx] each
    centres = rng.uniform([0.0, 0.0], [sx, sy], size=(p.num_bumps, 2))  # [B, 2]
    sigmas = rng.uniform(p.bump_radius_min_m, p.bump_radius_max_m, size=p.num_bumps) * scale  # [B]
    amps = rng.uniform(0.3, 1.0, size=p.num_bumps)  # [B]
    d2 = (gx[..., None] - centres[:, 0]) ** 2 + (gy[..., None] - centres[:, 1]) ** 2  # [nvy, nvx, B]
    field = (amps * np.exp(-d2 / (2 * sigmas**2))).sum(-1)  # [nvy, nvx]

    def taper(u: np.ndarray, size: float) -> np.ndarray:
        # smoothstep from 0 at the rim to 1 one taper length inside: no cliffs at the tile border
        t = np.clip((np.minimum(u, size - u) - p.rim_m) / p.taper_m, 0.0, 1.0)
        return t * t * (3 - 2 * t)

    field *= taper(gx, sx) * taper(gy, sy)
    peak = field.max()
    z = field * (bump_height_m / peak) if peak > 0 else field
    vertices = np.column_stack([gx.ravel(), gy.ravel(), z.ravel()])  # [nvy*nvx, 3]
    idx = np.arange(nvy * nvx).reshape(nvy, nvx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])  # counter-clockwise: +z
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    return Tile(mesh=mesh, goal_z_m=None, start_z_m=None)


BuilderFn = Callable[[Any, float, tuple[float, float], float, np.random.Generator], Tile]

BUILDERS: dict[str, tuple[type, BuilderFn]] = {
    "flat": (FlatParams, build_flat),
    "ramp": (RampParams, build_ramp),
    "staircase": (StaircaseParams, build_staircase),
    "platform_beam": (PlatformBeamParams, build_platform_beam),
    "rough": (RoughParams, build_rough),
}
"""Recipe name -> (parameter dataclass, builder)."""


def recipe_params(recipe: str, data: dict[str, Any]) -> Any:
    """Validate a recipe's ``[params]`` table into its dataclass (unknown key -> ``ConfigError``)."""
    params_cls, _ = BUILDERS[recipe]
    return from_dict(params_cls, data, where=f"{recipe}.params")
