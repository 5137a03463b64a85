"""Contact load per world (``python -m legged_firl.eval.contact_load``) and the physics limits it informs."""

from __future__ import annotations

import re

import mujoco_warp as mjw
import pytest
import torch
import warp as wp

from legged_firl.benchmark import COLLISION_SETS, _geom_kind, bare_world, collision_set_model, collision_set_physics
from legged_firl.envs.task import load_task
from legged_firl.errors import ConfigError
from legged_firl.eval.contact_load import contacts_per_world, measure_load


def test_a_standing_robot_has_four_foot_contacts_and_four_rows_each(fresh_flat_env):
    env = fresh_flat_env
    for _ in range(30):
        env.step(torch.zeros(env.num_envs, env.num_actions))
    per_world = contacts_per_world(env)
    assert per_world.tolist() == [4] * env.num_envs
    assert int(per_world.sum()) == int(env.sim.nacon[0])
    # a pyramidal condim-3 contact is 4 constraint rows; a standing robot is at no joint limit
    assert env.sim.nefc.tolist() == [16] * env.num_envs
    (row,) = measure_load(env, steps=5, action_std=0.0)
    assert (row.contacts_max, row.nefc_max, row.over_njmax, row.samples) == (4, 16, 0, 5 * env.num_envs)


def test_the_env_allocates_the_task_files_limits(flat_env):
    task = flat_env.task
    assert flat_env.sim.njmax == task.physics.njmax
    assert flat_env.sim.naconmax == task.physics.nconmax * flat_env.num_envs


@pytest.mark.parametrize(
    "key, value",
    [("physics.njmax", 0), ("physics.nconmax", -3), ("physics.njmax", 1.5), ("physics.terrain_contacts", "none")],
)
def test_bad_limits_are_refused_in_one_line(key, value):
    with pytest.raises(ConfigError, match=rf"{re.escape(key)}.*{re.escape(str(value))}") as err:
        load_task("flat", [(key, value)])
    assert "\n" not in str(err.value)


def test_the_collision_sets_name_every_geom_that_touches_the_terrain(flat_env):
    mj_model = flat_env.sim.mj_model
    kinds = {}
    for i in range(mj_model.ngeom):
        kind = _geom_kind(flat_env, mj_model.geom(i).name)
        assert (kind is not None) == bool(mj_model.geom_contype[i]), mj_model.geom(i).name
        kinds[kind] = kinds.get(kind, 0) + 1
    legs = len(flat_env.recipe.legs)
    assert {k: v for k, v in kinds.items() if k} == {"base": 1, "thigh": legs, "shank": legs, "foot": legs}
    speeds = collision_set_physics(flat_env, steps=2)
    assert list(speeds) == list(COLLISION_SETS) and all(v > 0 for v in speeds.values())


def test_a_collision_set_is_the_model_its_physics_steps(fresh_flat_env):
    """The bare physics of a collision set steps that set's model: with every robot geom dropped nothing touches
    the ground, with none dropped the standing robots touch it with their four feet; the env's model is untouched."""
    env = fresh_flat_env
    for _ in range(30):  # the robots settle on their feet
        env.step(torch.zeros(env.num_envs, env.num_actions))
    before = env.sim.mj_model.geom_contype.copy()
    counts = {}
    for label, dropped in {"none": (), "every": ("base", "thigh", "shank", "foot")}.items():
        m, d = bare_world(env, from_env_state=True, model=collision_set_model(env, dropped))
        with wp.ScopedDevice(env.sim.wp_device):
            for _ in range(3):
                mjw.step(m, d)
        counts[label] = int(wp.to_torch(d.nacon)[0])
    assert counts == {"none": 4 * env.num_envs, "every": 0}
    assert (env.sim.mj_model.geom_contype == before).all()


def test_bare_physics_counts_the_worlds_it_cut_short_of_constraint_rows(fresh_flat_env, monkeypatch):
    """Bare physics with the env's limits leaves standing robots whole; with room for fewer rows than four
    foot contacts need (16) every world overflows, and the count says so rather than a faster figure alone."""
    from legged_firl.benchmark import bare_physics

    env = fresh_flat_env
    for _ in range(30):  # the robots settle on their feet
        env.step(torch.zeros(env.num_envs, env.num_actions))
    rate, over_njmax = bare_physics(env, steps=2, from_env_state=True)
    assert rate > 0 and over_njmax == 0
    monkeypatch.setattr(env.sim, "njmax", 8)
    rate, over_njmax = bare_physics(env, steps=2, from_env_state=True)
    assert rate > 0 and over_njmax == env.num_envs
