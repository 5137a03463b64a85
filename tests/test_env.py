"""LocomotionEnv on the real mujoco-warp CPU backend: standing, shapes, masked resets, terminations."""

from __future__ import annotations

import pytest
import torch

from legged_firl.envs.locomotion_env import LocomotionEnv


def test_robot_stands_for_two_seconds(fresh_flat_env: LocomotionEnv):
    env = fresh_flat_env
    zero = torch.zeros(env.num_envs, env.num_actions)  # zero offsets: hold the default pose
    steps = int(round(2.0 / env.dt))
    heights = []
    for _ in range(steps):
        _, _, done, _ = env.step(zero)
        assert not done.any()
        heights.append(env.last_record.base_pos[:, 2].clone())
    heights = torch.stack(heights)  # [T, N]
    assert torch.isfinite(env.sim.qpos).all()
    assert heights[-20:].min() > 0.40 and heights.max() < 0.65, (heights.min(), heights.max())


def test_observation_and_step_shapes(fresh_flat_env: LocomotionEnv):
    env = fresh_flat_env
    obs = env.get_observations()
    assert set(obs.keys()) == {"actor", "critic"}
    assert obs["actor"].shape == (env.num_envs, 48) and obs["actor"].dtype == torch.float32
    assert obs["critic"].shape[0] == env.num_envs and obs["critic"].shape[1] > 48
    obs, reward, done, extras = env.step(torch.zeros(env.num_envs, env.num_actions))
    assert reward.shape == (env.num_envs,) and reward.dtype == torch.float32
    assert done.shape == (env.num_envs,) and done.dtype == torch.bool
    assert extras["time_outs"].shape == (env.num_envs,)
    assert extras["yardstick_cost"].shape == (env.num_envs,)
    for key in ("Cost/energy", "Cost/drift", "Cost/lateral", "Cost/impact", "Estimator/error_deg", "Health/nan_resets"):
        assert key in extras["log"], key
    assert torch.isfinite(reward).all()


def test_masked_reset_changes_only_chosen_worlds(fresh_flat_env: LocomotionEnv):
    env = fresh_flat_env
    for _ in range(5):
        env.step(torch.randn(env.num_envs, env.num_actions, generator=torch.Generator().manual_seed(1)))
    # Move every world away from its start so a reset is visible.
    env.sim.qpos[:, 0] += 0.5
    before_qpos = env.sim.qpos.clone()
    before_len = env.episode_length_buf.clone()
    mask = torch.zeros(env.num_envs, dtype=torch.bool)
    mask[[1, 5]] = True
    env.reset_worlds(mask)
    after = env.sim.qpos
    assert torch.equal(after[~mask], before_qpos[~mask])
    assert not torch.allclose(after[mask], before_qpos[mask])
    assert (env.episode_length_buf[mask] == 0).all()
    assert torch.equal(env.episode_length_buf[~mask], before_len[~mask])


def test_fall_terminates_and_time_limit_times_out(fresh_flat_env: LocomotionEnv):
    env = fresh_flat_env
    # World 0: flipped upside down (orientation fall). World 1: at the time limit.
    env.sim.qpos[0, 3:7] = torch.tensor([0.0, 1.0, 0.0, 0.0])
    env.episode_length_buf[1] = env.max_episode_length - 1
    _, _, done, extras = env.step(torch.zeros(env.num_envs, env.num_actions))
    rec = env.last_record
    assert done[0] and rec.fall[0] and not extras["time_outs"][0]
    assert done[1] and extras["time_outs"][1] and not rec.fall[1]
    assert not done[2:].any()


def test_nan_world_is_reset_and_counted(fresh_flat_env: LocomotionEnv):
    env = fresh_flat_env
    before = float(env._nan_resets)
    env.sim.qvel[3, :] = float("nan")
    obs, reward, done, extras = env.step(torch.zeros(env.num_envs, env.num_actions))
    assert done[3] and not done[[0, 1, 2, 4, 5, 6, 7]].any()
    assert float(extras["log"]["Health/nan_resets"]) == before + 1
    assert torch.isfinite(env.sim.qpos).all() and torch.isfinite(env.sim.qvel).all()
    assert all(torch.isfinite(v).all() for v in obs.values())
    assert torch.isfinite(reward).all()


def test_over_torque_demand_is_a_fall_with_its_own_reason(fresh_flat_env: LocomotionEnv):
    from legged_firl.envs.base import FALL_REASONS

    env = fresh_flat_env
    term = env.task.termination
    saved = term.max_torque_ratio
    actions = torch.zeros(env.num_envs, env.num_actions)
    actions[2, 1] = 10.0  # world 2's LF hip: a target 5 rad away, a demand far past the 80 N·m limit
    try:
        term.max_torque_ratio = 0.0  # off: the same step is no fall
        env.step(actions)
        assert not env.last_record.fall.any()
        env.reset()
        term.max_torque_ratio = 1.5  # standing demands about a third of the limit
        _, _, done, _ = env.step(actions)
    finally:
        term.max_torque_ratio = saved
    rec = env.last_record
    assert done[2] and rec.fall[2] and FALL_REASONS[int(rec.fall_reason[2])] == "over_torque"
    assert not rec.fall[[0, 1, 3, 4, 5, 6, 7]].any()


def test_constraint_and_contact_overflows_are_counted_and_logged(fresh_flat_env: LocomotionEnv):
    env = fresh_flat_env
    sim = env.sim
    for _ in range(10):  # let the robots settle onto their feet: four foot contacts each
        _, _, _, extras = env.step(torch.zeros(env.num_envs, env.num_actions))
    assert (sim.nefc > 0).all() and (sim.nefc <= sim.njmax).all()
    before_c, before_k = int(sim.constraint_overflows), int(sim.contact_overflows)
    assert float(extras["log"]["Health/constraint_overflows"]) == before_c
    njmax, naconmax = sim.njmax, sim.naconmax
    try:
        # Pretend the budgets were tiny: the standing worlds' rows and contacts now overflow them.
        sim.njmax, sim.naconmax = 1, 1
        _, _, _, extras = env.step(torch.zeros(env.num_envs, env.num_actions))
    finally:
        sim.njmax, sim.naconmax = njmax, naconmax
    assert int(sim.constraint_overflows) == before_c + env.num_envs
    assert int(sim.contact_overflows) == before_k + 1
    assert float(extras["log"]["Health/constraint_overflows"]) == before_c + env.num_envs
    assert float(extras["log"]["Health/contact_overflows"]) == before_k + 1


def test_env_state_of_another_world_count_is_refused(fresh_flat_env):
    from legged_firl.errors import InputError

    state = fresh_flat_env.state_dict()
    state["episode_length_buf"] = state["episode_length_buf"][:4]
    with pytest.raises(InputError, match=r"episode_length_buf has shape \(4,\), this env \(8,\)"):
        fresh_flat_env.load_state_dict(state)
    fresh_flat_env.load_state_dict(fresh_flat_env.state_dict())  # its own state fits
