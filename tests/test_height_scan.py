"""The actor's height scan and the scan-plane normal against the terrains' known geometry (no training)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from legged_firl.errors import ConfigError
from legged_firl.estimation import ScanPlaneEstimator, angular_error_deg, scan_grid, scan_world_xy
from legged_firl.terrain import GroundTruth, TerrainConfig, build_terrain

# legged_gym's rough-terrain scan: 17 x 11 points on 1.6 m x 1.0 m at 0.1 m
GRID = scan_grid([1.6, 1.0], 0.1, [0.0, 0.0])
FOOTPRINT = [1.2, 0.8]  # the estimator's default


def _scan(ground: GroundTruth, base_xy: tuple[float, float], yaw: float) -> tuple[torch.Tensor, torch.Tensor]:
    """World points [S, 2] and the ground truth's heights [S] of a scan of a robot at ``base_xy``."""
    xy = scan_world_xy(GRID, torch.tensor([base_xy]), torch.tensor([yaw]))[0]
    return xy, ground.height(xy)


def test_the_grid_is_legged_gyms():
    assert GRID.shape == (187, 2)
    assert torch.allclose(GRID[0], torch.tensor([-0.8, -0.5])) and torch.allclose(GRID[-1], torch.tensor([0.8, 0.5]))
    # x-major: the first 11 points share the rearmost x
    assert torch.allclose(GRID[:11, 0], torch.full((11,), -0.8))


def test_scan_reads_the_steps_where_the_recipe_puts_them():
    """Staircase row 2 (12.5 cm steps), column 0 (no jitter): riser k at tile-local x = 2.0 + 0.3 k."""
    grid = build_terrain(TerrainConfig(recipe="staircase", num_rows=3, num_cols=1))
    ground = GroundTruth(grid)
    row, step = 2, float(grid.difficulty[2])
    ox, oy = grid.tile_origin(row, 0)
    yaw = 0.3  # the scan turns with the robot's heading
    xy, heights = _scan(ground, (ox + 2.05, oy + 4.0), yaw)
    local_x = xy[:, 0] - ox
    risers = 2.0 + 0.3 * np.arange(6)
    # expected height: one step per riser passed; skip points within a cell of a riser (interpolated edge)
    expected = step * (local_x[:, None] >= torch.tensor(risers)[None]).sum(-1).float()
    near_edge = (local_x[:, None] - torch.tensor(risers)[None]).abs().min(-1).values < grid.resolution_m
    assert (~near_edge).sum() > 120
    assert torch.allclose(heights[~near_edge], expected[~near_edge], atol=1e-3)
    assert set(torch.round(expected[~near_edge] / step).long().tolist()) >= {0, 1, 2, 3}


def test_scan_sees_the_beam_edge_and_the_drop():
    """platform_beam row 1 (50 cm beam) at mid-gap: beam points at the platform height, beside it the ground."""
    grid = build_terrain(TerrainConfig(recipe="platform_beam", num_rows=3, num_cols=1))
    ground = GroundTruth(grid)
    row = 1
    width = float(grid.difficulty[row])
    ox, oy = grid.tile_origin(row, 0)
    platform = float(grid.starts[row, 0, 2])
    xy, heights = _scan(ground, (ox + 4.0, oy + 5.0), 0.0)
    off_axis = (xy[:, 1] - (oy + 5.0)).abs()
    on_beam = off_axis < width / 2 - grid.resolution_m
    beside = off_axis > width / 2 + grid.resolution_m
    assert on_beam.sum() >= 3 * 17 and beside.sum() >= 4 * 17
    assert torch.allclose(heights[on_beam], torch.full_like(heights[on_beam], platform), atol=1e-3)
    assert (heights[beside] < platform - 0.5).all(), heights[beside].max()


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.0])
def test_scan_plane_normal_is_the_ramps_on_its_face(yaw: float):
    grid = build_terrain(TerrainConfig(recipe="ramp", num_rows=3, num_cols=1))
    ground = GroundTruth(grid)
    row = 2  # 15 degrees
    ox, oy = grid.tile_origin(row, 0)
    base = (ox + 3.25, oy + 4.0)  # middle of the 2.5 m face: the footprint (0.8 m long) lies on it
    _, heights = _scan(ground, base, yaw)
    est = ScanPlaneEstimator(1, GRID, FOOTPRINT, "cpu")
    out = est.update(heights[None], torch.tensor([yaw]))
    truth = ground.query(torch.tensor([base]))
    assert float(angular_error_deg(out.normal, truth["normal"])[0]) < 0.2
    assert math.isclose(math.degrees(float(out.slope_rad[0])), float(grid.difficulty[row]), abs_tol=0.2)


def test_scan_plane_averages_the_noise_and_resets_flat():
    grid = build_terrain(TerrainConfig(recipe="ramp", num_rows=3, num_cols=1))
    ground = GroundTruth(grid)
    ox, oy = grid.tile_origin(1, 0)
    _, heights = _scan(ground, (ox + 3.25, oy + 4.0), 0.0)
    n = 256
    gen = torch.Generator().manual_seed(0)
    noisy = heights[None] + 0.2 * torch.rand(n, heights.numel(), generator=gen) - 0.1  # legged_gym's +-0.1 m
    est = ScanPlaneEstimator(n, GRID, FOOTPRINT, "cpu")
    out = est.update(noisy, torch.zeros(n))
    truth = ground.query(torch.tensor([[ox + 3.25, oy + 4.0]]))["normal"].expand(n, 3)
    err = angular_error_deg(out.normal, truth)
    # 117 points: the noise (0.058 m RMS) tilts a single fit by ~0.8 deg along, ~1.2 deg across (RMS)
    assert float(torch.quantile(err, 0.95)) < 4.0
    under_feet = ScanPlaneEstimator(n, GRID, [0.8, 0.5], "cpu").update(noisy, torch.zeros(n))
    assert float(torch.quantile(angular_error_deg(under_feet.normal, truth), 0.95)) > 4.0  # why the box is larger
    filtered = ScanPlaneEstimator(n, GRID, FOOTPRINT, "cpu", smoothing=0.5)
    for _ in range(20):
        noisy = heights[None] + 0.2 * torch.rand(n, heights.numel(), generator=gen) - 0.1
        smooth = filtered.update(noisy, torch.zeros(n))
    assert torch.quantile(angular_error_deg(smooth.normal, truth), 0.95) < 0.75 * torch.quantile(err, 0.95)
    mask = torch.zeros(n, dtype=torch.bool)
    mask[:3] = True
    est.reset(mask)
    assert torch.equal(est.normal[:3], torch.tensor([[0.0, 0.0, 1.0]] * 3))
    assert torch.equal(est.normal[3:], out.normal[3:])
    restored = ScanPlaneEstimator(n, GRID, FOOTPRINT, "cpu")
    restored.load_state_dict(est.state_dict())
    assert torch.equal(restored.normal, est.normal)


def test_a_footprint_without_a_plane_is_refused():
    with pytest.raises(ConfigError, match="scan_footprint_m"):
        ScanPlaneEstimator(1, GRID, [0.8, 0.05], "cpu")  # one row of points: collinear


def test_env_actor_sees_the_scan_and_the_estimator_fits_it():
    """A staircase env with the scan on: the actor's last 187 channels are the scan of the true terrain."""
    from legged_firl.envs.locomotion_env import LocomotionEnv
    from legged_firl.envs.task import load_task, split_overrides

    sets = ["terrain.num_rows=3", "terrain.num_cols=1", "randomization.observation_noise=0.0"]
    sets += ["observations.height_scan=true", "estimator.mode=scan_plane"]
    env = LocomotionEnv(load_task("staircase", split_overrides(sets)), num_envs=2, device="cpu", seed=0)
    obs = env.get_observations()
    assert obs["actor"].shape[-1] == 48 + 187
    env.step(torch.zeros(2, env.num_actions))
    obs = env.get_observations()
    s = env._state
    xy = scan_world_xy(GRID, s["base_pos"][:, :2], s["rpy"][:, 2])
    truth = env.ground.height(xy.reshape(-1, 2)).reshape(2, -1)
    expected = 5.0 * torch.clamp(s["base_pos"][:, 2:3] - truth - 0.5, -1.0, 1.0)
    assert torch.allclose(obs["actor"][:, -187:], expected, atol=1e-5)
    # on the run-up (flat) the scan plane is level
    assert (angular_error_deg(env.estimator.normal, torch.tensor([[0.0, 0.0, 1.0]] * 2)) < 1.0).all()


def test_the_scan_tells_the_beams_rows_apart_by_about_one_point_per_10_cm():
    """``legged_firl.eval.scan_width`` on the finer rows: a 50-cm beam reads more scan points on its top than a
    40-cm one at every lateral offset, while 45 and 40 cm read alike at about half of them (the 0.1-m scan's grain)."""
    from legged_firl.envs.task import load_task
    from legged_firl.eval.scan_width import OFFSETS_M, beam_counts, main

    rows = [1.0, 0.85, 0.7, 0.6, 0.5, 0.45, 0.4, 0.35, 0.3]
    task = load_task("platform_beam", [("terrain.num_cols", 1), ("terrain.params.difficulty.rows", rows)])
    by_width = {round(r.width_m, 2): r.counts for r in beam_counts(task)}
    assert sorted(by_width) == sorted(rows)
    assert all(len(c) == len(OFFSETS_M) for c in by_width.values())
    assert all(a > b for a, b in zip(by_width[0.5], by_width[0.4], strict=True))
    same = sum(a == b for a, b in zip(by_width[0.45], by_width[0.4], strict=True))
    assert len(OFFSETS_M) // 3 <= same <= 2 * len(OFFSETS_M) // 3  # 10 of the 21 offsets
    medians = [float(np.median(by_width[w])) for w in sorted(by_width)]
    assert medians == sorted(medians)  # wider beams never read fewer points
    assert main(["--task", "ramp_climb"]) == 2
