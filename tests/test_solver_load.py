"""Solver iterations per world and the accuracy of a lower cap (``python -m legged_firl.eval.solver_load``)."""

from __future__ import annotations

import torch

from legged_firl.eval.solver_load import _solve, measure_caps


def _rollout(env, steps: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(3)
    for _ in range(steps):
        env.step(0.5 * torch.randn(env.num_envs, env.num_actions, generator=gen))
    return env.sim.qpos.clone()


def test_a_cap_at_the_reference_agrees_and_one_iteration_does_not(fresh_flat_env):
    env = fresh_flat_env
    ref = env.task.physics.iterations
    one, same = measure_caps(env, steps=12, every=4, caps=[1, ref], reference=ref, action_std=0.5)
    assert one.samples == same.samples > 0
    assert (same.converged_share, same.base_acc_err_max, same.joint_acc_err_p99) == (1.0, 0.0, 0.0)
    assert one.converged_share < 1.0
    assert one.base_acc_err_max > 0.0 and one.joint_acc_err_p99 > 0.0
    assert same.base_acc_ref_p99 > 0.0


def test_measuring_leaves_the_rollout_as_it_would_have_been(fresh_flat_env):
    env = fresh_flat_env
    start = env.state_dict()
    plain = _rollout(env, 9)
    env.load_state_dict(start)
    gen = torch.Generator().manual_seed(3)
    for step in range(9):
        env.step(0.5 * torch.randn(env.num_envs, env.num_actions, generator=gen))
        if step % 3 == 2:  # solve the same instant again, capped and converged
            _solve(env, 2, env.task.physics.ls_iterations)
            _solve(env, 20, 50)
    assert torch.equal(env.sim.qpos, plain)
