"""Terrain: builders, rasterisation, grid layout, ground truth and the export CLI.

Vertical tolerance ("one vertical quantum"): MuJoCo stores an hfield as float32 data normalised
to [0, 1] and scaled by the elevation range, so a height passes through two float32 roundings:
``heights_m`` itself (half an ulp at the top height) and the normalised data (half an ulp of 1.0
times the range). A step height is a difference of two such heights, so its error is at most one
ulp of each: ``QUANTUM = spacing(float32(h_max)) + range * 2**-24`` (~2e-7 m for 1.2 m stairs).
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from trimesh.ray.ray_triangle import RayMeshIntersector

from legged_firl.errors import ConfigError
from legged_firl.terrain import RECIPES, GroundTruth, TerrainConfig, TerrainGrid, build_terrain
from legged_firl.terrain import __main__ as terrain_cli
from legged_firl.terrain.builders import BUILDERS
from legged_firl.terrain.ground_truth import MAX_SUPPORT_M
from legged_firl.terrain.raster import cast_heights

ROOT = Path(__file__).resolve().parents[1]
RES = 0.05


@pytest.fixture(scope="module")
def ramp15() -> TerrainGrid:
    return build_terrain(TerrainConfig(recipe="ramp", params={"difficulty.easiest": 15.0}))


@pytest.fixture(scope="module")
def ramp_grid() -> TerrainGrid:
    return build_terrain(TerrainConfig(recipe="ramp", num_rows=3, num_cols=2))


@pytest.fixture(scope="module")
def stairs() -> TerrainGrid:
    return build_terrain(TerrainConfig(recipe="staircase", num_rows=3, num_cols=2))


@pytest.fixture(scope="module")
def beam() -> TerrainGrid:
    return build_terrain(TerrainConfig(recipe="platform_beam", num_rows=3, num_cols=2))


def _mujoco_roundtrip(heights: np.ndarray) -> tuple[np.ndarray, float]:
    """Heights after MuJoCo's float32 [0, 1] normalisation, and the quantum described above."""
    lo, hi = float(heights.min()), float(heights.max())
    data = ((heights.astype(np.float64) - lo) / (hi - lo)).astype(np.float32)
    back = data.astype(np.float64) * (hi - lo) + lo
    return back, float(np.spacing(np.float32(hi))) + (hi - lo) * 2.0**-24


def _tile_index(grid: TerrainGrid, x: float, y: float) -> tuple[int, int]:
    """(iy, ix) of the sample nearest world (x, y)."""
    return (
        int(round((y - grid.origin_xy[1]) / grid.resolution_m)),
        int(round((x - grid.origin_xy[0]) / grid.resolution_m)),
    )


# --- ramp --------------------------------------------------------------------------------------


def test_ramp_15deg_measures_15deg_on_its_face(ramp15: TerrainGrid) -> None:
    # nominal ramp: foot at x = 2.0, run 2.5 m, 6 m wide centred on y = 4 (terrains/ramp.toml)
    h = ramp15.heights_m.astype(np.float64)
    gy, gx = np.gradient(h, RES)
    iy0, ix0 = _tile_index(ramp15, 2.0 + 0.2, 4.0 - 2.5)
    iy1, ix1 = _tile_index(ramp15, 4.5 - 0.2, 4.0 + 2.5)
    slope_deg = np.degrees(np.arctan(np.hypot(gx, gy)[iy0:iy1, ix0:ix1]))
    assert slope_deg.size > 1000
    assert np.all(np.abs(slope_deg - 15.0) <= 0.3), (slope_deg.min(), slope_deg.max())
    assert ramp15.goals[0, 0, 2] == pytest.approx(2.5 * math.tan(math.radians(15.0)), abs=1e-4)


@settings(max_examples=60, deadline=None)
@given(x=st.floats(2.1, 4.4), y=st.floats(1.2, 6.8))
def test_ground_truth_on_ramp_face_is_the_plane(ramp15: TerrainGrid, x: float, y: float) -> None:
    gt = GroundTruth(ramp15)
    q = gt.query(torch.tensor([[x, y]]))
    t = math.tan(math.radians(15.0))
    assert q["height"][0].item() == pytest.approx((x - 2.0) * t, abs=1e-4)
    assert math.degrees(q["slope_rad"][0].item()) == pytest.approx(15.0, abs=0.3)
    s, c = math.sin(math.radians(15.0)), math.cos(math.radians(15.0))
    assert torch.allclose(q["normal"][0], torch.tensor([-s, 0.0, c]), atol=2e-3)
    assert torch.allclose(q["uphill_dir"][0], torch.tensor([c, 0.0, s]), atol=2e-3)


def test_ramp_is_wider_than_long_so_diagonal_ascent_fits(ramp15: TerrainGrid) -> None:
    h = ramp15.heights_m
    iy, ix = _tile_index(ramp15, 3.25, 4.0)  # middle of the ramp face
    across = h[:, ix] > 0.01  # samples on the ramp along y at the face's middle
    along = (h[iy, :] > 0.01) & (h[iy, :] < h.max() - 1e-4)  # samples on the sloped part along x
    assert across.sum() * RES > 2 * along.sum() * RES


# --- staircase ---------------------------------------------------------------------------------


def test_step_heights_equal_recipe_within_one_quantum(stairs: TerrainGrid) -> None:
    back, quantum = _mujoco_roundtrip(stairs.heights_m)
    assert quantum < 1e-6
    num_steps = 6
    for r, step in enumerate(stairs.difficulty):
        iy, _ = _tile_index(stairs, 0.0, r * 8.0 + 4.0)
        profile = back[iy]  # [nx] along the course through column 0 and 1
        _, ix0 = _tile_index(stairs, 1.0, 0.0)
        _, ix1 = _tile_index(stairs, 6.4, 0.0)  # nominal landing ends at 2 + 5 * 0.3 + 3 = 6.5 m
        course = profile[ix0:ix1]
        # sharp risers: every sample is on a tread (k * step), none in between, and all treads occur
        expected = np.arange(num_steps + 1) * float(step)  # [7]
        off = np.abs(course[:, None] - expected[None, :])  # [samples, 7]
        assert np.all(off.min(axis=1) <= quantum), off.min(axis=1).max()
        assert set(off.argmin(axis=1)) == set(range(num_steps + 1))
        rises = np.diff(course)
        rises = rises[np.abs(rises) > 1e-3]
        assert len(rises) == num_steps
        assert np.all(np.abs(rises - float(step)) <= quantum), np.abs(rises - float(step)).max()


# --- platform and beam -------------------------------------------------------------------------


def _beam_cross_section(grid: TerrainGrid, r: int, c: int) -> tuple[np.ndarray, float]:
    """Samples across the beam at mid-gap (y within 1 m of the beam), and the platform height."""
    ox, oy = grid.tile_origin(r, c)
    iy0, ix = _tile_index(grid, ox + 4.0, oy + 4.0)
    iy1, _ = _tile_index(grid, ox + 4.0, oy + 6.0)
    return grid.heights_m[iy0:iy1, ix], float(grid.starts[r, c, 2])


def test_beam_width_right_within_one_cell(beam: TerrainGrid) -> None:
    assert np.all(np.diff(beam.difficulty) < 0)  # narrower beam = harder
    for r, width in enumerate(beam.difficulty):
        for c in range(beam.num_cols):
            section, top = _beam_cross_section(beam, r, c)
            on_beam = np.abs(section - top) < 1e-4
            assert abs(on_beam.sum() * RES - float(width)) <= RES, (r, c, on_beam.sum(), width)
            assert np.all(np.abs(section[~on_beam]) < 1e-4)  # the drop beside it goes to the ground


def test_rows_given_one_by_one_set_each_rows_beam() -> None:
    """``difficulty.rows``: uneven rows (5 cm apart near the end), built as given; refused when they do not
    move from easiest to hardest or do not match the row count."""
    rows = [0.6, 0.45, 0.4]
    grid = build_terrain(
        TerrainConfig(recipe="platform_beam", num_rows=3, num_cols=1, params={"difficulty.rows": rows})
    )
    assert grid.difficulty.tolist() == pytest.approx(rows)
    for r, width in enumerate(rows):
        section, top = _beam_cross_section(grid, r, 0)
        assert abs(np.sum(np.abs(section - top) < 1e-4) * RES - width) <= RES, (r, width)
    with pytest.raises(ConfigError, match=r"difficulty.rows: \[0.4, 0.45, 0.6\] is not allowed; allowed: .* falling"):
        build_terrain(TerrainConfig(recipe="platform_beam", num_rows=3, params={"difficulty.rows": rows[::-1]}))
    with pytest.raises(ConfigError, match=r"difficulty.rows: 3 values for terrain.num_rows=4; allowed: one value"):
        build_terrain(TerrainConfig(recipe="platform_beam", num_rows=4, params={"difficulty.rows": rows}))


def test_support_width_is_half_the_beam_at_its_centre_line(beam: TerrainGrid) -> None:
    gt = GroundTruth(beam)
    for r, width in enumerate(beam.difficulty):
        ox, oy = beam.tile_origin(r, 0)
        x = torch.linspace(ox + 3.5, ox + 4.5, 21)
        xy = torch.stack([x, torch.full_like(x, oy + 5.0)], dim=1)  # [21, 2] on the centre line
        sw = gt.support_width_m(xy)
        assert torch.all((sw - float(width) / 2).abs() <= RES), (width, sw)
    # nominal detour (1.5 m wide, y in [0.5, 2.0]) reads ~0.75 m at its centre line
    det = gt.support_width_m(torch.tensor([[4.0, 1.25]]))
    assert det.item() == pytest.approx(0.75, abs=RES)


def test_support_width_clamps_far_from_drops() -> None:
    grid = build_terrain(TerrainConfig(recipe="flat", num_rows=2, num_cols=2))
    gt = GroundTruth(grid)
    xy = torch.rand(500, 2) * torch.tensor([16.0, 16.0])
    assert torch.all(gt.support_width_m(xy) == MAX_SUPPORT_M)
    assert torch.all(gt.uphill_dir(xy) == 0.0)
    assert torch.all(gt.slope_rad(xy) == 0.0)


def test_the_height_query_is_the_full_querys_height_bit_for_bit(stairs: TerrainGrid) -> None:
    """``height`` reads the height map alone (a quarter of the gather); its values are ``query``'s exactly,
    inside the grid, on its edges and beyond them (clamped)."""
    gt = GroundTruth(stairs)
    ny, nx = gt.shape
    span = torch.tensor([nx, ny], dtype=torch.float32) * gt.resolution_m
    xy = gt._origin - 1.0 + torch.rand(20000, 2, generator=torch.Generator().manual_seed(0)) * (span + 2.0)
    xy = torch.cat([xy, gt._origin[None], (gt._origin + span - gt.resolution_m)[None]])
    assert torch.equal(gt.height(xy), gt.query(xy)["height"])
    assert float(gt.height(xy).abs().max()) > 0.1  # the steps are in it


def test_detour_is_longer_than_the_beam(beam: TerrainGrid) -> None:
    # the detour's centre line is on the structure's top and much further than the straight beam
    start, goal = beam.starts[0, 0, :2], beam.goals[0, 0, :2]
    gt = GroundTruth(beam)
    via = np.array([[2.5, 1.25], [5.5, 1.25]])
    top = float(beam.starts[0, 0, 2])
    assert torch.allclose(gt.height(torch.tensor(via, dtype=torch.float32)), torch.tensor(top))
    detour = np.linalg.norm(via[0] - start) + np.linalg.norm(via[1] - via[0]) + np.linalg.norm(goal - via[1])
    assert detour > 2.0 * np.linalg.norm(goal - start)


# --- meshes vs heightfield ---------------------------------------------------------------------


def _planar_face_checks(grid: TerrainGrid, gt: GroundTruth, rng: np.random.Generator) -> tuple[int, int]:
    """Compare GroundTruth normals to mesh face normals inside visible up-facing faces.

    A sample counts if it lies 3 cells inside its triangle and the heightfield over its 5x5
    stencil (what the central differences and bilinear weights read) is that face's plane.
    Returns (samples checked, of which on sloped faces).
    """
    checked = sloped = 0
    offs = np.stack(np.meshgrid(np.arange(-2, 3), np.arange(-2, 3)), -1).reshape(-1, 2) * grid.resolution_m  # [25, 2]
    for mesh in grid.tile_meshes():
        up = np.nonzero(mesh.face_normals[:, 2] > 0.1)[0]
        tri = mesh.triangles[up]  # [F, 3, 3]
        nrm = mesh.face_normals[up]  # [F, 3]
        w = rng.dirichlet(np.ones(3), size=(len(up), 40))  # [F, 40, 3]
        pts = np.einsum("fsk,fkd->fsd", w, tri)  # [F, 40, 3]
        a, b = tri[:, None, [0, 1, 2], :2], tri[:, None, [1, 2, 0], :2]  # [F, 1, 3, 2] edges
        e = b - a
        rel = pts[:, :, None, :2] - a  # [F, 40, 3, 2]
        dist = np.abs(e[..., 0] * rel[..., 1] - e[..., 1] * rel[..., 0]) / np.linalg.norm(e, axis=-1)  # [F, 40, 3]
        inner = dist.min(-1) >= 3 * grid.resolution_m  # [F, 40]
        f_idx, s_idx = np.nonzero(inner)
        if len(f_idx) == 0:
            continue
        p = pts[f_idx, s_idx]  # [K, 3]
        n = nrm[f_idx]  # [K, 3]
        stencil = p[:, None, :2] + offs  # [K, 25, 2]
        plane_z = (
            p[:, None, 2]
            - (n[:, None, 0] * (stencil[..., 0] - p[:, None, 0]) + n[:, None, 1] * (stencil[..., 1] - p[:, None, 1]))
            / n[:, None, 2]
        )
        hf = gt.height(torch.tensor(stencil.reshape(-1, 2), dtype=torch.float32)).numpy().reshape(plane_z.shape)
        visible = np.all(np.abs(hf - plane_z) < 1e-4, axis=1)  # [K]
        if not visible.any():
            continue
        got = gt.normal(torch.tensor(p[visible, :2], dtype=torch.float32)).double().numpy()
        cos = np.clip(np.sum(got * n[visible], axis=1), -1.0, 1.0)
        assert np.degrees(np.arccos(cos)).max() < 1.0
        checked += int(visible.sum())
        sloped += int((n[visible, 2] < 0.999).sum())
    return checked, sloped


def test_mesh_face_normals_agree_with_heightfield_normals(
    ramp_grid: TerrainGrid, stairs: TerrainGrid, beam: TerrainGrid
) -> None:
    rng = np.random.default_rng(0)
    checked, sloped = _planar_face_checks(ramp_grid, GroundTruth(ramp_grid), rng)
    assert checked > 100 and sloped > 50  # every ramp face was reached, not only flat tops
    for grid in (stairs, beam):
        checked, _ = _planar_face_checks(grid, GroundTruth(grid), rng)
        assert checked > 100


# --- rasteriser --------------------------------------------------------------------------------


@pytest.mark.parametrize("recipe,level", [("staircase", 0.15), ("rough", 0.1), ("platform_beam", 0.3)])
def test_raster_equals_trimesh_ray_triangle(recipe: str, level: float) -> None:
    params_cls, builder = BUILDERS[recipe]
    tile = builder(params_cls(), level, (8.0, 8.0), 1.0, np.random.default_rng(3))
    rng = np.random.default_rng(1)
    # random points plus points exactly on grid lines, where risers and box edges sit
    xy = np.concatenate([rng.uniform(0.0, 8.0, size=(1500, 2)), np.round(rng.uniform(0, 8, (500, 2)) / RES) * RES])
    ours = cast_heights(tile.mesh, xy)
    origins = np.column_stack([xy, np.full(len(xy), 10.0)])
    loc, ray, _ = RayMeshIntersector(tile.mesh).intersects_location(
        origins, np.tile([0.0, 0.0, -1.0], (len(xy), 1)), multiple_hits=False
    )
    ref = np.zeros(len(xy))
    ref[ray] = loc[:, 2]
    assert len(ray) == len(xy)
    np.testing.assert_allclose(ours, ref, atol=1e-9)


# --- grid layout, difficulty, determinism -------------------------------------------------------


@pytest.mark.parametrize("recipe", RECIPES)
def test_grid_layout_border_and_starts(recipe: str) -> None:
    grid = build_terrain(TerrainConfig(recipe=recipe, num_rows=2, num_cols=2))
    ny, nx = grid.heights_m.shape
    assert grid.heights_m.dtype == np.float32
    assert grid.origin_xy == (-1.0, -1.0)
    assert grid.size_m[0] >= 2 * 8.0 + 2.0 - 1e-6 and grid.size_m[1] >= 2 * 8.0 + 2.0 - 1e-6
    border = int(round(1.0 / grid.resolution_m))
    ring = np.ones((ny, nx), dtype=bool)
    ring[border:-border, border:-border] = False
    assert np.all(grid.heights_m[ring] == 0.0)  # >= 1 m flat margin at height 0 around the grid
    assert grid.heights_m.min() >= 0.0
    assert grid.starts.shape == (2, 2, 4) and grid.goals.shape == (2, 2, 3)
    assert grid.difficulty.shape == (2,)
    gt = GroundTruth(grid)
    for arr in (grid.starts, grid.goals):
        pts = torch.tensor(arr[..., :2].reshape(-1, 2))
        # the stored z is the ground under the point, and each point lies in its own tile
        assert torch.allclose(gt.height(pts), torch.tensor(arr[..., 2].reshape(-1)), atol=1e-5)
        for r in range(2):
            for c in range(2):
                ox, oy = grid.tile_origin(r, c)
                assert ox <= arr[r, c, 0] <= ox + 8.0 and oy <= arr[r, c, 1] <= oy + 8.0
    assert len(grid.tile_meshes()) == 4


def test_difficulty_increases_over_rows(ramp_grid: TerrainGrid, stairs: TerrainGrid) -> None:
    assert ramp_grid.difficulty_name == "ramp_angle_deg"
    assert np.all(np.diff(ramp_grid.difficulty) > 0)
    assert ramp_grid.difficulty[0] == pytest.approx(5.0) and ramp_grid.difficulty[-1] == pytest.approx(25.0)
    assert np.all(np.diff(ramp_grid.goals[:, 0, 2]) > 0.1)  # nominal column: higher platform per row
    assert stairs.difficulty_name == "step_height_m"
    assert np.all(np.diff(stairs.difficulty) > 0)
    assert np.all(np.diff(stairs.goals[:, 0, 2]) > 0.1)
    rough = build_terrain(TerrainConfig(recipe="rough", num_rows=3, num_cols=1))
    peaks = [rough.heights_m[r * 160 + 20 : (r + 1) * 160 + 20].max() for r in range(3)]
    np.testing.assert_allclose(peaks, rough.difficulty, rtol=0.05)
    assert np.all(np.diff(peaks) > 0)


@pytest.mark.slow
def test_same_seed_same_grid_different_seed_different_rough() -> None:
    a = build_terrain(TerrainConfig(recipe="rough", num_rows=1, num_cols=2, seed=7))
    b = build_terrain(TerrainConfig(recipe="rough", num_rows=1, num_cols=2, seed=7))
    c = build_terrain(TerrainConfig(recipe="rough", num_rows=1, num_cols=2, seed=8))
    np.testing.assert_array_equal(a.heights_m, b.heights_m)
    np.testing.assert_array_equal(a.starts, b.starts)
    np.testing.assert_array_equal(a.goals, b.goals)
    assert np.abs(a.heights_m - c.heights_m).max() > 0.01


def test_variants_jitter_columns_but_column_zero_is_nominal() -> None:
    a = build_terrain(TerrainConfig(recipe="ramp", num_rows=1, num_cols=3, seed=0))
    b = build_terrain(TerrainConfig(recipe="ramp", num_rows=1, num_cols=3, seed=1))
    tile = 160  # 8 m / 5 cm
    np.testing.assert_array_equal(a.heights_m[:, 20 : 20 + tile], b.heights_m[:, 20 : 20 + tile])
    assert not np.array_equal(a.heights_m[:, 20 + tile :], b.heights_m[:, 20 + tile :])
    assert not np.array_equal(a.heights_m[:, 20 : 20 + tile], a.heights_m[:, 20 + tile : 20 + 2 * tile])


# --- ground truth: batching --------------------------------------------------------------------


def test_ground_truth_batched_shapes_query_and_clamping(ramp_grid: TerrainGrid) -> None:
    gt = GroundTruth(ramp_grid, device="cpu")
    xy = torch.rand(1000, 2, dtype=torch.float64) * 20.0 - 2.0  # includes points outside the grid
    q = gt.query(xy)
    assert q["height"].shape == (1000,) and q["normal"].shape == (1000, 3)
    assert q["uphill_dir"].shape == (1000, 3) and q["slope_rad"].shape == (1000,)
    assert q["support_width_m"].shape == (1000,)
    for name in ("height", "normal", "slope_rad", "uphill_dir", "support_width_m"):
        assert torch.equal(getattr(gt, name)(xy), q[name])
    assert torch.allclose(q["normal"].norm(dim=1), torch.ones(1000), atol=1e-5)
    assert torch.all(q["normal"][:, 2] > 0)
    moving = q["uphill_dir"].norm(dim=1) > 0
    assert torch.allclose(q["uphill_dir"][moving].norm(dim=1), torch.ones(int(moving.sum())), atol=1e-5)
    # the uphill direction is tangent: orthogonal to the normal
    assert torch.allclose((q["uphill_dir"] * q["normal"]).sum(1), torch.zeros(1000), atol=1e-5)
    far = gt.query(torch.tensor([[-100.0, -100.0], [500.0, 500.0]]))
    edge = gt.query(torch.tensor([[-1.0, -1.0], [ramp_grid.origin_xy[0] + ramp_grid.size_m[0], 23.0]]))
    assert torch.equal(far["height"], edge["height"])
    assert torch.equal(far["height"], torch.zeros(2))


def test_ground_truth_queries_never_read_tensor_values_on_the_host(ramp_grid: TerrainGrid) -> None:
    # meta tensors have shapes but no data: .item(), .cpu(), bool(tensor) or data-dependent
    # indexing raise on them, so this fails if a query would synchronise a GPU rollout
    gt = GroundTruth(ramp_grid, device="meta")
    q = gt.query(torch.empty(64, 2, device="meta"))
    assert all(v.device.type == "meta" for v in q.values())
    assert q["normal"].shape == (64, 3) and q["support_width_m"].shape == (64,)
    with pytest.raises(RuntimeError):
        q["height"].sum().item()  # the probe itself: meta data cannot reach the host


# --- config errors -----------------------------------------------------------------------------


def test_bad_recipe_and_bad_params_raise_config_error() -> None:
    with pytest.raises(ConfigError, match="lava.*allowed.*ramp"):
        TerrainConfig(recipe="lava")
    with pytest.raises(ConfigError, match="nope"):
        build_terrain(TerrainConfig(recipe="ramp", params={"nope": 1.0}))
    with pytest.raises(ConfigError, match="ramp_length_m"):
        build_terrain(TerrainConfig(recipe="ramp", params={"ramp_length_m": "long"}))
    with pytest.raises(ConfigError, match="ramp_length_m"):
        build_terrain(TerrainConfig(recipe="ramp", params={"ramp_length_m": -1.0}))
    with pytest.raises(ConfigError, match="difficulty.steepest"):
        build_terrain(TerrainConfig(recipe="ramp", params={"difficulty.steepest": 3.0}))
    with pytest.raises(ConfigError, match="platform"):
        build_terrain(TerrainConfig(recipe="ramp", params={"ramp_length_m": 6.0}))
    with pytest.raises(ConfigError, match="goal"):
        build_terrain(TerrainConfig(recipe="staircase", params={"goal.x_m": 2.5}))
    with pytest.raises(ConfigError, match="resolution_m"):
        TerrainConfig(recipe="flat", resolution_m=0.2)


# --- CLI ---------------------------------------------------------------------------------------


@pytest.mark.slow
def test_cli_writes_png_and_mesh(tmp_path: Path) -> None:
    out = tmp_path / "ramp"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "legged_firl.terrain",
            "--recipe",
            "ramp",
            "--rows",
            "2",
            "--cols",
            "2",
            "--out",
            str(out),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    png = (out / "heightmap.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    mesh = trimesh.load(out / "terrain.obj", force="mesh")
    assert len(mesh.faces) > 100
    heights = np.load(out / "heights.npy")
    assert heights.shape == (int(round(18.0 / RES)) + 1, int(round(18.0 / RES)) + 1)
    # the exported mesh is the rasterised terrain: same top, ground at 0 (slab below it)
    assert mesh.bounds[1, 2] == pytest.approx(float(heights.max()), abs=1e-5)
    assert heights.max() >= 2.5 * math.tan(math.radians(25.0)) * 0.9


@pytest.mark.slow
def test_cli_bad_recipe_one_stderr_line_exit_2(tmp_path: Path) -> None:
    res = subprocess.run(
        [sys.executable, "-m", "legged_firl.terrain", "--recipe", "lava", "--out", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "lava" in lines[0] and "platform_beam" in lines[0]
    assert not (tmp_path / "heightmap.png").exists()


@pytest.mark.parametrize(
    ("seed", "needle"), [("-1", "terrain.seed: -1"), ("4294967296", "--seed 4294967296 is not allowed")]
)
def test_cli_seed_out_of_range_one_stderr_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture, seed: str, needle: str
) -> None:
    assert terrain_cli.main(["--recipe", "flat", "--seed", seed, "--out", str(tmp_path / "out")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], lines
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_cli_reads_a_task_files_terrain_table(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    tasks = tmp_path / "tasks"
    tasks.mkdir()
    (tasks / "stairs_task.toml").write_text(
        '[terrain]\nrecipe = "staircase"\nnum_rows = 2\nnum_cols = 1\nparams = { num_steps = 4 }\n'
    )
    monkeypatch.setattr(terrain_cli, "data_dir", lambda kind: tasks)
    assert terrain_cli.main(["--task", "stairs_task", "--out", str(tmp_path / "out")]) == 0
    assert "staircase: 2x1 tiles" in capsys.readouterr().out
    assert (tmp_path / "out" / "heightmap.png").stat().st_size > 0
    assert terrain_cli.main(["--task", "missing", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing" in err[0] and "stairs_task" in err[0]


def test_a_set_on_a_recipe_table_means_the_task_files_dotted_key() -> None:
    # --set splits at every dot: terrain.params.difficulty.easiest=0.8 arrives as a "difficulty" table, and must
    # move the easiest row as the task file's "difficulty.easiest" does (it used to reach the builder as a param)
    from legged_firl.envs.task import load_task
    from legged_firl.terrain.config import load_recipe

    default = load_recipe(load_task("platform_beam").terrain)
    task = load_task("platform_beam", [("terrain.params.difficulty.easiest", 0.8), ("terrain.params.start.x_m", 1.2)])
    spec = load_recipe(task.terrain)
    assert (default.difficulty.easiest, spec.difficulty.easiest) == (1.0, 0.8)
    assert spec.difficulty.hardest == default.difficulty.hardest and spec.start.x_m == 1.2
    with pytest.raises(ConfigError, match="'foo.bar' is not allowed"):
        load_recipe(load_task("platform_beam", [("terrain.params.foo.bar", 1)]).terrain)
