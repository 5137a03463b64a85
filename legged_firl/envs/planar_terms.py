"""The planar tasks' terms (gymnasium's Hopper / Walker2d / HalfCheetah, App. K, L): reward, falls, observations.

Each function is ``(env, state) -> [N]`` (``[N, d]`` for observations) over the state dict of
:meth:`~legged_firl.envs.planar_env.PlanarEnv._read_state` plus the step's outcomes. Weights are
:class:`~legged_firl.envs.planar_task.PlanarRewardConfig` fields.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from legged_firl.envs.terms import COST_PENALTY, FALL_PENALTY, FallTerm, ObsTerm, RewardTerm, State


# ------------------------------------------------------------------------------------ reward
def progress(env: Any, s: State) -> Tensor:
    """Reduction of the distance to the goal line in this step (m); over dt, gymnasium's forward velocity."""
    return env.prev_goal_dist - s["goal_dist"]


def healthy(env: Any, s: State) -> Tensor:
    """1 per step while healthy (no fall, finite state)."""
    return (~s["fall"] & s["finite"]).float()


def control_sq(env: Any, s: State) -> Tensor:
    """‖u‖² of the applied (clipped) controls."""
    return s["control_sq"]


def success_with_credit(env: Any, s: State) -> Tensor:
    """On success: the bonus, plus (``credit_healthy_on_success``) the healthy reward of the steps left.

    Without the credit a per-step healthy reward makes loitering until the time-out worth more
    than reaching the goal."""
    rc = env.task.reward
    steps_left = (env.max_episode_length - env.episode_length_buf).clamp(min=0).float()
    credit = rc.healthy_reward * steps_left if rc.credit_healthy_on_success else torch.zeros_like(steps_left)
    return (rc.success_bonus + credit) * s["success"].float()


# ------------------------------------------------------------------------------------- falls
def out_of_height(env: Any, s: State) -> Tensor:
    """Root z outside ``healthy.z_range_m`` (None: never)."""
    z_range = env.task.healthy.z_range_m
    if z_range is None:
        return torch.zeros_like(s["x"], dtype=torch.bool)
    return ~((s["z"] > z_range[0]) & (s["z"] < z_range[1]))


def out_of_angle_or_state(env: Any, s: State) -> Tensor:
    """Torso angle outside ``healthy.angle_range_rad``, or any of ``qpos[2:]``, ``qvel`` outside ``healthy.state_range``.

    The state-range check (gymnasium's ``healthy_state_range``) has no reason of its own in
    FALL_REASONS; it is reported as ``orientation``."""
    h = env.task.healthy
    orientation = torch.zeros_like(s["x"], dtype=torch.bool)
    if h.angle_range_rad is not None:
        orientation = ~((s["angle"] > h.angle_range_rad[0]) & (s["angle"] < h.angle_range_rad[1]))
    if h.state_range is not None:
        state = torch.cat([env.sim.qpos[:, 2:], env.sim.qvel], dim=-1)
        orientation = orientation | ~((state > h.state_range[0]) & (state < h.state_range[1])).all(-1)
    return orientation


# ------------------------------------------------------------------------------ observations
def gravity_in_torso(env: Any, s: State) -> Tensor:
    """[N, 2] unit gravity in the torso frame (x, z): what an IMU reads, and how the policy can tell the slope."""
    phi = env.hinge_sign * env.sim.qpos[:, env.root_qpos["angle"]]
    c, sn = torch.cos(phi), torch.sin(phi)
    gx, gz = env.gravity_dir_slope[0], env.gravity_dir_slope[2]
    return torch.stack([c * gx - sn * gz, sn * gx + c * gz], -1)


def remaining_course(env: Any, s: State) -> Tensor:
    """[N, 1] distance left to the goal line over the course length, clipped to ±1."""
    x = env.sim.qpos[:, env.root_qpos["x"]]
    return ((env.goal[:, 0] - x) / env.task.goal_distance_m).clamp(-1.0, 1.0)[:, None]


def wind_now(env: Any, s: State) -> Tensor:
    """[N, 2] this step's wind on the torso (slope frame x, z) / 50 N; y does nothing to a planar robot."""
    return env.wind_active[:, None] * env.wind_slope[None, 0::2] / 50.0


REWARDS: dict[str, RewardTerm] = {
    "progress": RewardTerm(progress, weight="progress_weight", dt_power=-1),
    "healthy": RewardTerm(healthy, weight="healthy_reward"),
    "control": RewardTerm(control_sq, weight="ctrl_cost_weight", sign=-1.0),
    "success": RewardTerm(success_with_credit, weight=None),
    "fall": FALL_PENALTY,
    "cost": COST_PENALTY,
}
"""Per-step reward = Σ of these, in this order."""

FALLS: tuple[FallTerm, ...] = (FallTerm(out_of_height, "height"), FallTerm(out_of_angle_or_state, "orientation"))
"""Lowest priority first."""

ACTOR_OBS: dict[str, ObsTerm] = {
    "qpos": ObsTerm(lambda env, s: env.sim.qpos[:, env.obs_qpos_idx]),  # gymnasium's: positions without x ...
    "qvel": ObsTerm(lambda env, s: env.sim.qvel.clamp(-10.0, 10.0)),  # ... and velocities clipped to ±10
    "gravity": ObsTerm(gravity_in_torso),
    "remaining": ObsTerm(remaining_course),
}
"""gymnasium's observation, gravity in the torso frame and the course left: nq − 1 + nv + 3 channels."""

CRITIC_OBS: dict[str, ObsTerm] = {
    "wind": ObsTerm(wind_now),
    "friction_scale": ObsTerm(lambda env, s: env.friction_scale[:, None]),
    "added_mass": ObsTerm(lambda env, s: (env.added_mass_kg / env.torso_mass0)[:, None]),
}
"""Privileged: the wind now, the friction factor and the added torso mass (fraction)."""
