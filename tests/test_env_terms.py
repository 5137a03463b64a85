"""Reward, fall and observation terms as declarations (legged_firl.envs.terms) on the shared flat env."""

from __future__ import annotations

import pytest
import torch

from legged_firl.envs.base import EvalEnv
from legged_firl.envs.locomotion_env import LocomotionEnv
from legged_firl.envs.terms import FallTerm, RewardTerm, RewardTerms
from legged_firl.errors import ConfigError


def joint_power(env, s):
    """A new penalty declared in one place: Σ |τ·q̇| (W), read from the state."""
    return (s["torque"] * s["joint_vel"]).abs().sum(-1)


def test_a_new_term_reads_torque_joint_velocity_foot_force_and_base_velocity(fresh_flat_env: LocomotionEnv):
    env = fresh_flat_env
    for _ in range(10):  # let the robots settle onto their feet
        env.step(torch.zeros(env.num_envs, env.num_actions))
    s = env.state
    for key in ("torque", "joint_vel", "foot_force", "foot_contact", "lin_vel_w", "ang_vel_b"):
        assert key in s and s[key].shape[0] == env.num_envs, key
    terms = RewardTerms(
        {
            "joint_power": RewardTerm(joint_power, weight=None, sign=-1.0, dt_power=1),
            "foot_force": RewardTerm(lambda env, s: s["foot_force"].sum(-1), weight="torque", sign=-1.0),
            "speed": RewardTerm(lambda env, s: s["lin_vel_w"].norm(dim=-1), weight="progress"),
        },
        env,
        env.task.reward,
    )
    total, parts = terms.compute(env, s)
    expected_power = -(s["torque"] * s["joint_vel"]).abs().sum(-1) * env.dt
    assert torch.equal(parts["joint_power"], expected_power) and (parts["joint_power"] < 0).any()
    assert torch.allclose(parts["foot_force"], -env.task.reward.torque * s["foot_force"].sum(-1))
    assert (parts["foot_force"] < 0).any()  # the robots stand: their feet push on the ground
    assert torch.allclose(total, parts["joint_power"] + parts["foot_force"] + parts["speed"])


def test_step_reward_is_the_sum_of_the_logged_terms(fresh_flat_env: LocomotionEnv):
    env = fresh_flat_env
    _, reward, done, extras = env.step(
        0.3 * torch.randn(env.num_envs, env.num_actions, generator=torch.Generator().manual_seed(0))
    )
    assert not done.any()
    # Reward/cost_share is a ratio of two terms, not a term.
    log = extras["log"]
    assert "Reward/cost_share" in log
    logged = {
        k.removeprefix("Reward/"): v for k, v in log.items() if k.startswith("Reward/") and k != "Reward/cost_share"
    }
    assert list(logged) == list(env.reward_terms)
    assert float(sum(logged.values())) == pytest.approx(float(reward.mean()), abs=1e-5)
    assert isinstance(env, EvalEnv)


def test_declarations_are_checked():
    class NoWeights:
        progress = 1.0

    with pytest.raises(ConfigError, match="'nope'.*NoWeights"):
        RewardTerms({"x": RewardTerm(lambda env, s: s, weight="nope")}, None, NoWeights())
    with pytest.raises(ConfigError, match="fall reason 'slipped'"):
        FallTerm(lambda env, s: s, "slipped")
