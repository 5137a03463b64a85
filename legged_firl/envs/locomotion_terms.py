"""The legged goal-reaching task's terms: reward, falls and observations, one function each.

Every function is ``(env, state) -> [N]`` (or ``[N, d]`` for observations) over the state dict
:meth:`~legged_firl.envs.locomotion_env.LocomotionEnv._read_state` builds, with the step's outcomes
added (``goal_dist``, ``success``, ``fall``, ``cost``). Weights are :class:`~legged_firl.envs.task.RewardConfig`
fields; the tables at the end are the declarations the env uses, in the order the reward sums them.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

from legged_firl.envs.math_utils import quat_rotate_inverse
from legged_firl.envs.terms import COST_PENALTY, FALL_PENALTY, FallTerm, ObsTerm, RewardTerm, State
from legged_firl.errors import InputError
from legged_firl.estimation import scan_world_xy


# ------------------------------------------------------------------------------------ reward
def progress(env: Any, s: State) -> Tensor:
    """Reduction of the xy distance to the goal in this step (m), credited up to ``reward.target_speed_mps`` × dt.

    With ``target_speed_mps = 0`` it is the potential-based progress; with a cap, approaching faster
    than the target speed earns nothing more (without it every trained policy sprinted)."""
    progress_m = env.prev_goal_dist - s["goal_dist"]  # [N]
    target = env.task.reward.target_speed_mps
    if target > 0:
        progress_m = progress_m.clamp(max=target * env.dt)
    return progress_m


def success(env: Any, s: State) -> Tensor:
    """1 on reaching the goal disc."""
    return s["success"].float()


def toward_goal(env: Any, s: State) -> Tensor:
    """Base velocity along the goal direction (m/s), capped at ``reward.target_speed_mps`` (1 m/s if 0)."""
    target = env.task.reward.target_speed_mps
    goal_dir = env.goal[:, :2] - s["base_pos"][:, :2]
    goal_dir = goal_dir / goal_dir.norm(dim=-1, keepdim=True).clamp(min=1e-6)
    return (s["lin_vel_w"][:, :2] * goal_dir).sum(-1).clamp(max=target if target > 0 else 1.0)


def shaping_anneal(env: Any) -> Tensor:
    """1 → 0 linearly over ``reward.shaping_anneal_steps`` env steps (summed over worlds); a 0-dim
    float64 tensor read from the device counter, so a replayed step graph anneals too."""
    steps = env.task.reward.shaping_anneal_steps
    return (1.0 - env.step_count.double() * env.num_envs / max(steps, 1)).clamp(min=0.0)


def action_rate(env: Any, s: State) -> Tensor:
    """‖a_t − a_{t−1}‖²."""
    return (env.actions - env.last_actions).square().sum(-1)


def torque_sq(env: Any, s: State) -> Tensor:
    """Σ τ² over joints (N²·m²)."""
    return s["torque"].square().sum(-1)


def joint_power(env: Any, s: State) -> Tensor:
    """Mechanical power Σ |τ·q̇| over joints (W)."""
    return (s["torque"] * s["joint_vel"]).abs().sum(-1)


def torque_excess(env: Any, s: State) -> Tensor:
    """Σ_j max(0, |τ_j| / effort limit − ``reward.torque_limit_ratio``): how far joints sit near saturation."""
    ratio = s["torque"].abs() / env.effort_limit_nm - env.task.reward.torque_limit_ratio  # [N, J]
    return ratio.clamp(min=0.0).sum(-1)


def foot_force_excess(env: Any, s: State) -> Tensor:
    """Σ_feet max(0, F_foot / (m·g) − ``reward.foot_force_limit_bw``): hard impacts, in body weights."""
    weight_n = env.robot_mass_kg() * env.gravity_mps2  # [N]
    return (s["foot_force"] / weight_n[:, None] - env.task.reward.foot_force_limit_bw).clamp(min=0.0).sum(-1)


def tilt_to_terrain(env: Any, s: State) -> Tensor:
    """Squared xy difference of gravity and the estimated terrain normal in the base frame."""
    normal_b = quat_rotate_inverse(s["base_quat"], -env.estimator.normal)
    return (s["gravity_b"][:, :2] - normal_b[:, :2]).square().sum(-1)


def joint_acc_sq(env: Any, s: State) -> Tensor:
    """Σ q̈² over joints, q̈ by finite difference over the control interval."""
    return ((s["joint_vel"] - env.last_joint_vel) / env.dt).square().sum(-1)


def alive(env: Any, s: State) -> Tensor:
    """1 per second alive."""
    return torch.ones_like(s["goal_dist"])


class FeetAirTime:
    """legged_gym's feet-air-time term: on touchdown, Σ (air time − target) over feet, only away from the goal.

    Keeps per-foot air time and last contact per world; :meth:`reset` clears reset worlds.
    """

    def __init__(self, env: Any) -> None:
        """Zero air time, no contact, for every world and foot."""
        n, f = env.num_envs, len(env.recipe.legs)
        self.air_time_s = torch.zeros(n, f, device=env.device)  # [N, F]
        self.last_contact = torch.zeros(n, f, dtype=torch.bool, device=env.device)  # [N, F]

    def __call__(self, env: Any, s: State) -> Tensor:
        """The term [N]; advances the air-time clocks by one interval."""
        contact = s["foot_contact"]
        first_contact = contact & ~self.last_contact & (self.air_time_s > 0.0)
        value = ((self.air_time_s - env.task.reward.air_time_target_s) * first_contact).sum(-1)
        value = value * (s["goal_dist"] > env.grid.goal_radius_m)
        self.air_time_s = torch.where(contact, torch.zeros_like(self.air_time_s), self.air_time_s + env.dt)
        self.last_contact = contact
        return value

    def state_dict(self) -> dict[str, Tensor]:
        """Copies of the clocks and last contacts."""
        return {"air_time_s": self.air_time_s.clone(), "last_contact": self.last_contact.clone()}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        """Restore a :meth:`state_dict` of the same world and foot count."""
        for name in ("air_time_s", "last_contact"):
            mine = getattr(self, name)
            if tuple(state[name].shape) != tuple(mine.shape):
                raise InputError(
                    f"saved env state {name} has shape {tuple(state[name].shape)}, this env {tuple(mine.shape)}"
                )
            setattr(self, name, state[name].to(device=mine.device, dtype=mine.dtype).clone())

    def reset(self, mask: Tensor) -> None:
        """Zero the clocks of the worlds in ``mask`` [N]."""
        self.air_time_s = torch.where(mask[:, None], torch.zeros_like(self.air_time_s), self.air_time_s)
        self.last_contact = self.last_contact & ~mask[:, None]


# ------------------------------------------------------------------------------------- falls
def torque_overload(env: Any, s: State) -> Tensor:
    """PD torque demand past ``termination.max_torque_ratio`` × effort limit (0: check off)."""
    ratio = env.task.termination.max_torque_ratio
    if ratio <= 0.0:
        return torch.zeros_like(s["base_contact"])
    return env.torque_demand_ratio(s) > ratio


def too_low(env: Any, s: State) -> Tensor:
    """Base lower than ``termination.min_base_height_m`` above the terrain under it."""
    return (s["base_pos"][:, 2] - s["ground_height"]) < env.task.termination.min_base_height_m


def tilted(env: Any, s: State) -> Tensor:
    """|roll| or |pitch| past ``termination.max_tilt_deg``."""
    tilt = math.radians(env.task.termination.max_tilt_deg)
    return (s["rpy"][:, 0].abs() > tilt) | (s["rpy"][:, 1].abs() > tilt)


def body_contact(env: Any, s: State) -> Tensor:
    """Base or thigh touching the terrain (each check switchable in ``[termination]``)."""
    term = env.task.termination
    contact = torch.zeros_like(s["base_contact"])
    if term.base_contact:
        contact = contact | s["base_contact"]
    if term.thigh_contact:
        contact = contact | s["thigh_contact"]
    return contact


# ------------------------------------------------------------------------------ observations
def goal_vector(env: Any, s: State) -> Tensor:
    """[N, 3] goal direction in the base frame (xy, unit) and distance / 5 m (capped at 1)."""
    goal_w = env.goal - s["base_pos"]
    goal_w[:, 2] = 0.0
    goal_b = quat_rotate_inverse(s["base_quat"], goal_w)
    dist = torch.linalg.norm(goal_w[:, :2], dim=-1, keepdim=True)
    return torch.cat([goal_b[:, :2] / dist.clamp(min=1e-3), dist.clamp(max=5.0) / 5.0], dim=-1)


def true_normal_b(env: Any, s: State) -> Tensor:
    """[N, 3] the terrain's true normal under the base, in the base frame."""
    return quat_rotate_inverse(s["base_quat"], env.ground.query(s["base_pos"][:, :2])["normal"])


def height_scan(env: Any, s: State) -> Tensor:
    """[N, S] base height above the critic's scan points (yaw frame), minus 0.5 m, clipped to ±1."""
    base = s["base_pos"]
    scan_xy = scan_world_xy(env.scan_points, base[:, :2], s["rpy"][:, 2])
    heights = env.ground.height(scan_xy.reshape(-1, 2)).reshape(env.num_envs, -1)
    return torch.clamp(base[:, 2:3] - heights - 0.5, -1.0, 1.0)


def actor_height_scan(env: Any, s: State) -> Tensor:
    """[N, S] base height above the actor's scan points (``[observations]``), minus 0.5 m, clipped to ±1."""
    return torch.clamp(s["base_pos"][:, 2:3] - s["scan_heights"] - 0.5, -1.0, 1.0)


def actor_scan_term(noise_m: float) -> ObsTerm:
    """The actor's height-scan block: legged_gym's scale 5 and uniform noise of ±``noise_m`` metres."""
    return ObsTerm(actor_height_scan, scale=5.0, noise=noise_m)


def _state(key: str):
    def read(env: Any, s: State) -> Tensor:
        return s[key]

    read.__doc__ = f"``state[{key!r}]``."
    return read


REWARDS: dict[str, RewardTerm] = {
    "progress": RewardTerm(progress, weight="progress"),
    "success": RewardTerm(success, weight="success_bonus"),
    "fall": FALL_PENALTY,
    "cost": COST_PENALTY,
    "goal_heading": RewardTerm(toward_goal, weight="goal_heading_shaping", dt_power=1, schedule=shaping_anneal),
    "action_rate": RewardTerm(action_rate, weight="action_rate", sign=-1.0, dt_power=1),
    "torque": RewardTerm(torque_sq, weight="torque", sign=-1.0, dt_power=1),
    "power": RewardTerm(joint_power, weight="power", sign=-1.0, dt_power=1),
    "torque_limit": RewardTerm(torque_excess, weight="torque_limit", sign=-1.0, dt_power=1),
    "foot_force": RewardTerm(foot_force_excess, weight="foot_force", sign=-1.0, dt_power=1),
    "orientation": RewardTerm(tilt_to_terrain, weight="orientation", sign=-1.0, dt_power=1),
    "joint_acc": RewardTerm(joint_acc_sq, weight="joint_acc", sign=-1.0, dt_power=1),
    "feet_air_time": RewardTerm(FeetAirTime, weight="feet_air_time", dt_power=1),
    "alive": RewardTerm(alive, weight="alive", dt_power=1),
}
"""Reward = Σ of these, in this order (weights from the task's ``[reward]``)."""

FALLS: tuple[FallTerm, ...] = (
    FallTerm(torque_overload, "over_torque"),
    FallTerm(too_low, "height"),
    FallTerm(tilted, "orientation"),
    FallTerm(body_contact, "base_contact"),
)
"""Lowest priority first: a contact fall is reported as contact even if the base is also tilted."""

ACTOR_OBS: dict[str, ObsTerm] = {
    "base_ang_vel": ObsTerm(_state("ang_vel_b"), scale=0.25, noise=0.2),
    "projected_gravity": ObsTerm(_state("gravity_b"), noise=0.05),
    "joint_pos": ObsTerm(lambda env, s: s["joint_pos"] - env.default_joint_pos, noise=0.01),
    "joint_vel": ObsTerm(_state("joint_vel"), scale=0.05, noise=1.5),
    "last_action": ObsTerm(lambda env, s: env.last_actions),
    "goal": ObsTerm(goal_vector, noise=0.02),
    "estimated_normal": ObsTerm(lambda env, s: quat_rotate_inverse(s["base_quat"], env.estimator.normal), noise=0.05),
}
"""Proprioception, goal and estimated terrain normal: 48 channels for a 12-joint robot."""

CRITIC_OBS: dict[str, ObsTerm] = {
    "base_lin_vel": ObsTerm(_state("lin_vel_b"), scale=2.0),
    "true_normal": ObsTerm(true_normal_b),
    "friction": ObsTerm(lambda env, s: env.friction[:, None]),
    "motor_strength": ObsTerm(lambda env, s: env.motor_strength[:, None]),
    "wind": ObsTerm(lambda env, s: quat_rotate_inverse(s["base_quat"], env.wind_force) / 20.0),
    "height_scan": ObsTerm(height_scan),
}
"""Privileged: true velocity, normal, friction, motor strength, wind, height scan."""
