"""Base and thigh ground contact from geometry (``physics.terrain_contacts = "feet_shanks"``) against the touch sensors."""

from __future__ import annotations

import math

import pytest
import torch
from host_traffic import HostTraffic
from hypothesis import given, settings
from hypothesis import strategies as st

from legged_firl.envs.body_contact import SPACING_M, body_contact_for, box_surface_points
from legged_firl.envs.locomotion_env import FALL_REASONS, LocomotionEnv
from legged_firl.envs.task import load_task, split_overrides
from legged_firl.robots import BASE_GEOM, FOOT_GEOM_FMT, SHANK_GEOM_FMT, THIGH_GEOM_FMT

half = st.floats(min_value=0.005, max_value=0.5)


@settings(max_examples=40, deadline=None)
@given(half, half, half)
def test_the_sample_points_cover_the_box_surface_and_only_it(hx, hy, hz):
    size = torch.tensor([hx, hy, hz])
    points = box_surface_points((hx, hy, hz))
    scaled = points.abs() / size
    assert torch.all(scaled <= 1 + 1e-5)
    assert torch.all(scaled.amax(dim=-1) >= 1 - 1e-5)  # each point on a face
    corners = {
        tuple(c)
        for c in (torch.tensor([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * size).tolist()
    }
    assert corners <= {tuple(p) for p in points.tolist()}
    for axis in range(3):  # along every edge, no gap wider than the spacing
        values = torch.unique(points[:, axis])
        gaps = values[1:] - values[:-1]
        assert gaps.max() <= SPACING_M + 1e-6 or len(values) == 2 and 2 * size[axis] <= SPACING_M + 1e-6


def test_boxes_grouped_by_size_keep_their_own_columns():
    """Boxes of two sizes, interleaved: each world's column g is box g, whichever size group computed it."""
    from legged_firl.envs.body_contact import BodyContact
    from legged_firl.terrain import GroundTruth, TerrainConfig, build_terrain

    ground = GroundTruth(build_terrain(TerrainConfig(recipe="flat", num_rows=1, num_cols=1)))
    sizes = [(0.3, 0.1, 0.05), (0.05, 0.05, 0.1), (0.3, 0.1, 0.05), (0.05, 0.05, 0.1)]
    contact = BodyContact([0, 1, 2, 3], sizes, "cpu")
    heights = torch.tensor([[0.5, 0.05, 0.5, 0.5], [0.02, 0.5, 0.5, 0.08]])  # [N = 2, 4] box centres above z = 0
    xpos = torch.stack([torch.full_like(heights, 4.0), torch.full_like(heights, 4.0), heights], dim=-1)
    xmat = torch.eye(3).expand(2, 4, 3, 3)
    expected = heights <= torch.tensor([h[2] for h in sizes])  # touching where the half height reaches z = 0
    assert contact.touching(xpos, xmat, ground).tolist() == expected.tolist()
    assert expected.tolist() == [[False, True, False, False], [True, False, False, True]]


def _drop(env: LocomotionEnv, gen: torch.Generator, max_height_m: float) -> None:
    """Every world's robot at a random orientation, its base 0 to ``max_height_m`` above the terrain, one step."""
    n = env.num_envs
    qpos = env.sim.qpos.clone()
    quat = torch.randn(n, 4, generator=gen)
    qpos[:, 3:7] = quat / quat.norm(dim=-1, keepdim=True)
    qpos[:, 2] = env.ground.height(qpos[:, :2]) + max_height_m * torch.rand(n, generator=gen)
    env.sim.reset_worlds(torch.ones(n, dtype=torch.bool), qpos, torch.zeros_like(env.sim.qvel))
    env.sim.step()


@pytest.mark.parametrize("task_name", ["staircase", "platform_beam"])
def test_geometry_says_what_the_touch_sensors_say(task_name):
    task = load_task(task_name, split_overrides(["curriculum.enabled=false"]))
    env = LocomotionEnv(task, num_envs=32, device="cpu", seed=0)
    geometric = body_contact_for(env.sim.mj_model, env.recipe.legs, env.sim, "feet_shanks", "cpu")
    sensed = body_contact_for(env.sim.mj_model, env.recipe.legs, env.sim, "all", "cpu")
    gen = torch.Generator().manual_seed(0)
    counts = {"base": [0, 0], "thigh": [0, 0]}  # [touches, disagreements]
    for _ in range(8):
        env.reset()  # new starts over the course's rows and columns
        _drop(env, gen, max_height_m=0.6)
        for name, by_sensor, by_geometry in zip(
            ("base", "thigh"), sensed.read(env.sim, env.ground), geometric.read(env.sim, env.ground), strict=True
        ):
            counts[name][0] += int(by_sensor.sum())
            counts[name][1] += int((by_sensor != by_geometry).sum())
    for name, (touches, disagreements) in counts.items():
        assert 40 <= touches <= 256 - 40, (name, touches)  # both answers occur often
        assert disagreements <= 0.02 * 256, (name, disagreements)


def test_a_diet_model_lets_the_base_through_and_the_fall_rule_still_sees_it():
    task = load_task(
        "ramp_climb", split_overrides(["physics.terrain_contacts=feet_shanks", "curriculum.enabled=false"])
    )
    env = LocomotionEnv(task, num_envs=4, device="cpu", seed=0)
    model = env.sim.mj_model
    for leg in env.recipe.legs:
        assert model.geom(THIGH_GEOM_FMT.format(leg=leg)).contype == 0
        assert (
            model.geom(SHANK_GEOM_FMT.format(leg=leg)).contype == model.geom(FOOT_GEOM_FMT.format(leg=leg)).contype == 1
        )
    base = model.geom(BASE_GEOM)
    assert base.contype == 0
    env.step(torch.zeros(4, env.num_actions))  # a first step makes its per-device caches (as a graph's warm-up does)
    # upside down, the base's back 4 cm into the ground, the legs in the air
    qpos = env.sim.qpos.clone()
    qpos[:, 3:7] = torch.tensor([math.cos(math.pi / 2), math.sin(math.pi / 2), 0.0, 0.0])
    qpos[:, 2] = env.ground.height(qpos[:, :2]) + float(base.size[2]) - 0.04
    env.sim.reset_worlds(torch.ones(4, dtype=torch.bool), qpos, torch.zeros_like(env.sim.qvel))
    traffic = HostTraffic()
    with traffic:  # the geometric reading adds no host data or read-backs to the step (a GPU graph's rule)
        env.step(torch.zeros(4, env.num_actions))
    assert not traffic.hits, dict(traffic.hits)
    record = env.last_record
    assert record is not None and record.fall.all()
    assert (record.fall_reason == FALL_REASONS.index("base_contact")).all()
    live = int(env.sim.nacon[0])
    touching = env.sim.data.contact.geom.numpy()[:live]
    assert base.id not in touching  # no base contact in the physics
