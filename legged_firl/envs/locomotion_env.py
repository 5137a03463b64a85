"""LocomotionEnv: goal-reaching legged locomotion in batched mujoco-warp worlds, an rsl-rl ``VecEnv``.

One :meth:`step` = one captured graph replay (all decimation substeps) plus batched torch for
observations, cost, reward, terminations, curriculum and masked resets. Nothing in the step
synchronises with the host: no ``.item()``, ``.cpu()`` or Python loop over worlds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from legged_firl.cost import CostInputs, step_cost
from legged_firl.envs import curriculum
from legged_firl.envs.common import episode_state, load_episode_state, setup_common
from legged_firl.envs.episode_stats import EpisodeAverages
from legged_firl.envs.math_utils import quat_rotate, quat_rotate_inverse, roll_pitch_yaw, yaw_quat
from legged_firl.envs.randomization import random_sign, uniform
from legged_firl.envs.task import TaskConfig
from legged_firl.estimation import TerrainNormalEstimator, angular_error_deg
from legged_firl.robots import FOOT_GEOM_FMT, build_robot_spec, load_robot_recipe
from legged_firl.sim import BASE_SENSOR, FOOT_NORMAL_SENSOR_FMT, FOOT_SENSOR_FMT, THIGH_SENSOR_FMT, SimWorld, compose_model
from legged_firl.terrain import GroundTruth, build_terrain

FALL_REASONS = ("base_contact", "orientation", "height", "over_torque")

# Height-scan pattern for the critic: points in the base's yaw frame (m).
_SCAN_X = torch.linspace(-0.6, 1.0, 9)
_SCAN_Y = torch.linspace(-0.4, 0.4, 5)


@dataclass
class StepRecord:
    """What happened in the last step, for evaluation (play.py); all [N, ...] tensors on the device."""

    torque: torch.Tensor  # [N, J]
    joint_vel: torch.Tensor  # [N, J]
    base_pos: torch.Tensor  # [N, 3]
    roll_pitch_yaw: torch.Tensor  # [N, 3]
    foot_force: torch.Tensor  # [N, F]
    yardstick_cost: torch.Tensor  # [N] Finsler cost of the step with the TRUE terrain normal
    estimator_error_deg: torch.Tensor  # [N]
    goal_distance: torch.Tensor  # [N]
    done: torch.Tensor  # [N] bool
    success: torch.Tensor  # [N] bool
    fall: torch.Tensor  # [N] bool
    time_out: torch.Tensor  # [N] bool
    fall_reason: torch.Tensor  # [N] long, index into FALL_REASONS (-1: none)
    control_sq: torch.Tensor | None = None
    """[N] ‖u‖²·dt of the step (the App. K energy of torque-controlled models); None where not defined."""
    yardstick_cost_estimated_normal: torch.Tensor | None = None
    """[N] the yardstick with the estimator's normal instead of the true one (``yardstick_cost``);
    None where the cost sees the true slope anyway (planar tasks)."""


class LocomotionEnv(VecEnv):
    """A task from ``tasks/*.toml`` simulated in ``num_envs`` mujoco-warp worlds."""

    EPISODE_STATE = (
        "common_step_counter", "episode_length_buf", "actions", "_targets", "last_actions", "last_joint_vel", "rows",
        "cols", "goal", "start_xy", "prev_goal_dist", "friction", "motor_strength", "wind_force", "feet_air_time",
        "last_contact", "_nan_resets",
    )
    """Attributes :meth:`state_dict` saves besides the simulator, estimator, averages, observations and
    generator: timers, goals, randomisation draws, action/contact history, curriculum rows, and the
    env-step counter the goal-heading shaping anneals with."""

    def __init__(
        self,
        task: TaskConfig,
        num_envs: int | None = None,
        device: str = "cpu",
        seed: int = 0,
        cost_kind: str = "finsler",
        capture: bool = True,
    ) -> None:
        """Build robot, terrain and worlds; ``cost_kind`` picks the cost in the reward."""
        setup_common(self, task, num_envs, device, seed, cost_kind)
        self.recipe = load_robot_recipe(task.robot)
        self.grid = build_terrain(task.terrain)
        model = compose_model(
            build_robot_spec(self.recipe),
            self.recipe,
            self.grid.heights_m,
            self.grid.resolution_m,
            self.grid.origin_xy,
            task.physics,
        )
        self.sim = SimWorld(model, self.num_envs, device, task.control_decimation, capture=capture)
        self.dt = self.sim.dt
        self.ground = GroundTruth(self.grid, device)
        self.estimator = TerrainNormalEstimator(
            self.num_envs,
            len(self.recipe.legs),
            device,
            mode=task.estimator.mode,
            history=task.estimator.history,
            smoothing=task.estimator.smoothing,
        )
        self._setup_indices(model)
        self._setup_buffers()
        self.max_episode_length = int(math.ceil(task.episode_length_s / self.dt))
        self.num_actions = len(self.joint_names)
        self.common_step_counter = 0
        self.reset()

    # ----------------------------------------------------------------------------------- setup
    def _setup_indices(self, model) -> None:
        dev = self.device
        self.joint_names = self.recipe.joint_names
        self._qpos_idx = torch.tensor([int(model.joint(j).qposadr[0]) for j in self.joint_names], device=dev)
        self._qvel_idx = torch.tensor([int(model.joint(j).dofadr[0]) for j in self.joint_names], device=dev)
        self._act_idx = torch.tensor([int(model.actuator(j).id) for j in self.joint_names], device=dev)
        self._foot_geom_idx = torch.tensor(
            [int(model.geom(FOOT_GEOM_FMT.format(leg=leg)).id) for leg in self.recipe.legs], device=dev
        )
        self._foot_radius = float(model.geom_size[int(self._foot_geom_idx[0])][0])
        foot_slices = [self.sim.sensor_slice(FOOT_SENSOR_FMT.format(leg=leg)) for leg in self.recipe.legs]
        self._foot_found_col = torch.tensor([s.start for s in foot_slices], device=dev)
        self._foot_force_cols = torch.tensor([[s.start + 1 + k for k in range(3)] for s in foot_slices], device=dev)
        self._foot_normal_cols = torch.tensor(
            [[self.sim.sensor_slice(FOOT_NORMAL_SENSOR_FMT.format(leg=leg)).start + k for k in range(3)] for leg in self.recipe.legs],
            device=dev,
        )
        self._base_found_col = self.sim.sensor_slice(BASE_SENSOR).start
        self._thigh_found_cols = torch.tensor(
            [self.sim.sensor_slice(THIGH_SENSOR_FMT.format(leg=leg)).start for leg in self.recipe.legs], device=dev
        )
        self._base_body = int(model.body(self.recipe.base_body).id)
        self.total_mass_kg = float(sum(model.body_mass))
        self.default_joint_pos = torch.tensor(
            [self.recipe.default_angle(j) for j in self.joint_names], device=dev, dtype=torch.float32
        )  # [J]
        self._base_mass0 = float(model.body_mass[self._base_body])
        self._kp = self.recipe.actuator.kp
        self._kd = self.recipe.actuator.kd
        self._effort_limit = self.recipe.actuator.effort_limit
        self._gravity_mps2 = math.hypot(*(float(g) for g in model.opt.gravity))
        self._terrain_geom = int(model.geom("terrain").id)
        scan = torch.stack(torch.meshgrid(_SCAN_X, _SCAN_Y, indexing="ij"), dim=-1).reshape(-1, 2)
        self._scan_points = scan.to(dev)  # [S, 2]
        self._starts = torch.as_tensor(self.grid.starts, dtype=torch.float32, device=dev)  # [R, C, 4]
        self._goals = torch.as_tensor(self.grid.goals, dtype=torch.float32, device=dev)  # [R, C, 3]

    def _setup_buffers(self) -> None:
        n, dev, j = self.num_envs, self.device, len(self.joint_names)
        f = len(self.recipe.legs)
        z = lambda *shape: torch.zeros(*shape, device=dev)  # noqa: E731
        self.episode_length_buf = torch.zeros(n, dtype=torch.long, device=dev)
        self.actions = z(n, j)
        self._targets = self.default_joint_pos.expand(n, j).clone()
        self.last_actions = z(n, j)
        self.last_joint_vel = z(n, j)
        self.rows = torch.zeros(n, dtype=torch.long, device=dev)
        self.cols = torch.zeros(n, dtype=torch.long, device=dev)
        self.goal = z(n, 3)
        self.start_xy = z(n, 2)
        self.prev_goal_dist = z(n)
        self.friction = torch.ones(n, device=dev)
        self.motor_strength = torch.ones(n, device=dev)
        self.wind_force = z(n, 3)
        self.feet_air_time = z(n, f)
        self.last_contact = torch.zeros(n, f, dtype=torch.bool, device=dev)
        self._nan_resets = torch.zeros((), device=dev)
        self._episode_avg = EpisodeAverages(("success", "fall"), dev)
        self.last_record: StepRecord | None = None
        self.last_reward_terms: dict[str, torch.Tensor] = {}
        """Each reward term of the last step per world [N] (after the weights; see ``_reward``)."""
        # Constants used every step live on the device once (no per-step host-to-device copies).
        self._up = torch.tensor([0.0, 0.0, 1.0], device=dev).expand(n, 3)
        self._forward = torch.tensor([1.0, 0.0, 0.0], device=dev).expand(n, 3)
        self._metric_diag = torch.tensor(self.task.cost.metric_diag, device=dev)  # [3]
        self._noise_scale = self._noise_vector() * self.task.randomization.observation_noise  # [48]

    # ------------------------------------------------------------------------------ VecEnv API
    def get_observations(self) -> TensorDict:
        """Observations of the current state (groups ``actor`` and ``critic``)."""
        return self._obs

    def reset(self) -> TensorDict:
        """Reset every world (new tiles and randomisation draws)."""
        all_worlds = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        high = min(self.task.curriculum.initial_max_row, self.grid.num_rows - 1) + 1
        self.rows = torch.randint(0, high, (self.num_envs,), device=self.device, generator=self.generator)
        if not self.task.curriculum.enabled:
            self.rows = torch.randint(0, self.grid.num_rows, (self.num_envs,), device=self.device, generator=self.generator)
        self._reset_worlds(all_worlds)
        self._state = self._read_state()
        self._obs = self._observations(self._state)
        return self._obs

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """Apply joint-position actions for one control interval; auto-reset finished worlds."""
        self.actions = torch.clamp(actions, -10.0, 10.0)
        targets = self.default_joint_pos + self.recipe.actuator.action_scale * self.actions
        self.sim.ctrl[:, self._act_idx] = targets
        self._targets = targets
        self._apply_pushes()
        self.sim.step()
        self.episode_length_buf = self.episode_length_buf + 1
        self.common_step_counter += 1

        state = self._read_state()
        healthy = state["finite"]
        est = self.estimator.update(state["foot_pos"], state["foot_contact"], state["foot_normal"])
        gt = self.ground.query(state["base_pos"][:, :2])
        cost_normal = gt["normal"] if self.task.estimator.use_ground_truth else est.normal
        cost_slope = gt["slope_rad"] if self.task.estimator.use_ground_truth else est.slope_rad
        cost_uphill = gt["uphill_dir"] if self.task.estimator.use_ground_truth else est.uphill_dir
        cost_inputs = CostInputs(
            v_world=state["lin_vel_w"],
            heading_world=state["heading_w"],
            normal=cost_normal,
            slope_rad=cost_slope,
            uphill_dir=cost_uphill,
            friction=self.friction,
            support_width_m=gt["support_width_m"],
            impact_n=state["foot_force"].max(dim=-1).values,
            yaw_rate=state["ang_vel_w"][:, 2],
        )
        reward_cost, cost_terms = step_cost(self._reward_cost_cfg, cost_inputs)
        # The yardstick is one ruler for every policy: the true terrain normal, not the policy's
        # own estimate; the estimated-normal figure is kept beside it.
        yardstick_est, _ = step_cost(self._yardstick_cost_cfg, cost_inputs)
        true_inputs = replace(
            cost_inputs, normal=gt["normal"], slope_rad=gt["slope_rad"], uphill_dir=gt["uphill_dir"]
        )
        yardstick, _ = step_cost(self._yardstick_cost_cfg, true_inputs)
        est_error = angular_error_deg(est.normal, gt["normal"])

        goal_dist = torch.linalg.norm(self.goal[:, :2] - state["base_pos"][:, :2], dim=-1)
        success = goal_dist < self.grid.goal_radius_m
        fall, fall_reason = self._falls(state, gt["height"])
        fall = fall & ~success
        success = success & healthy
        fall = fall & healthy
        time_out = (self.episode_length_buf >= self.max_episode_length) & ~success & ~fall
        nan_reset = ~healthy
        done = success | fall | time_out | nan_reset

        reward, reward_terms = self._reward(state, goal_dist, success, fall, reward_cost)
        self.last_reward_terms = reward_terms  # per world [N]: the calibration measures them
        # A world that blew up gets no reward and no bootstrap: its numbers mean nothing.
        reward = torch.where(healthy, reward, torch.zeros_like(reward))
        yardstick = torch.where(healthy, yardstick * self.dt, torch.zeros_like(yardstick))
        yardstick_est = torch.where(healthy, yardstick_est * self.dt, torch.zeros_like(yardstick_est))

        self.last_record = StepRecord(
            torque=torch.nan_to_num(self.sim.actuator_force[:, self._act_idx]),
            joint_vel=torch.nan_to_num(state["joint_vel"]),
            base_pos=torch.nan_to_num(state["base_pos"]),
            roll_pitch_yaw=torch.nan_to_num(state["rpy"]),
            foot_force=torch.nan_to_num(state["foot_force"]),
            yardstick_cost=yardstick,
            yardstick_cost_estimated_normal=yardstick_est,
            estimator_error_deg=torch.nan_to_num(est_error),
            goal_distance=torch.nan_to_num(goal_dist),
            done=done,
            success=success,
            fall=fall,
            time_out=time_out,
            fall_reason=torch.where(fall, fall_reason, torch.full_like(fall_reason, -1)),
        )
        self._nan_resets += nan_reset.sum()
        self._episode_avg.update(done, {"success": success.float(), "fall": fall.float()})

        self.prev_goal_dist = torch.where(healthy, goal_dist, self.prev_goal_dist)
        self.last_actions = self.actions.clone()
        self.last_joint_vel = torch.nan_to_num(state["joint_vel"])

        if self.task.curriculum.enabled:
            new_rows = curriculum.update_rows(self.rows, success, fall, self.grid.num_rows, self.generator)
            self.rows = torch.where(done, new_rows, self.rows)
        self._reset_worlds(done)
        state = self._read_state()
        self._state = state
        self._obs = self._observations(state)

        log = {f"Cost/{k}": v.mean() for k, v in cost_terms.items()}
        log["Cost/total"] = reward_cost.mean()
        log["Cost/yardstick"] = yardstick.mean()
        log["Cost/yardstick_estimated_normal"] = yardstick_est.mean()
        log.update({f"Reward/{k}": v.mean() for k, v in reward_terms.items()})
        # Realised share of the cost term in the progress term (the calibration's target: reward.cost_share).
        log["Reward/cost_share"] = reward_terms["cost"].abs().mean() / reward_terms["progress"].abs().mean().clamp(min=1e-9)
        log["Estimator/error_deg"] = torch.nan_to_num(est_error).mean()
        episodes = self._episode_avg.averages()  # over about the last 100 finished episodes
        log["Episode/success_rate"] = episodes["success"]
        log["Episode/fall_rate"] = episodes["fall"]
        log["Curriculum/mean_row"] = self.rows.float().mean()
        log["Health/nan_resets"] = self._nan_resets.clone()
        log["Health/constraint_overflows"] = self.sim.constraint_overflows.clone()
        log["Health/contact_overflows"] = self.sim.contact_overflows.clone()
        extras = {
            "time_outs": time_out,
            "log": log,
            "yardstick_cost": yardstick,
            "metric_scale": self._metric_scale(state),
        }
        return self._obs, reward, done, extras

    # ---------------------------------------------------------------------------- state / obs
    def _read_state(self) -> dict[str, torch.Tensor]:
        sim = self.sim
        qpos, qvel = sim.qpos, sim.qvel
        base_pos = qpos[:, 0:3]
        base_quat = qpos[:, 3:7] / torch.linalg.norm(qpos[:, 3:7], dim=-1, keepdim=True).clamp(min=1e-6)
        lin_vel_w = qvel[:, 0:3]  # MuJoCo free joint: linear velocity in world frame
        ang_vel_b = qvel[:, 3:6]  # ... angular velocity in body frame
        sensordata = sim.sensordata
        foot_force = torch.linalg.norm(sensordata[:, self._foot_force_cols], dim=-1)  # [N, F]
        foot_contact = sensordata[:, self._foot_found_col] > 0.5  # [N, F]
        finite = torch.isfinite(qpos).all(-1) & torch.isfinite(qvel).all(-1) & (qvel.abs().max(-1).values < 1e3)
        up, fwd = self._up, self._forward
        return {
            "base_pos": base_pos,
            "base_quat": base_quat,
            "lin_vel_w": lin_vel_w,
            "lin_vel_b": quat_rotate_inverse(base_quat, lin_vel_w),
            "ang_vel_b": ang_vel_b,
            "ang_vel_w": quat_rotate(base_quat, ang_vel_b),
            "gravity_b": quat_rotate_inverse(base_quat, -up),
            "heading_w": quat_rotate(base_quat, fwd),
            "rpy": roll_pitch_yaw(base_quat),
            "joint_pos": qpos[:, self._qpos_idx],
            "joint_vel": qvel[:, self._qvel_idx],
            "foot_pos": sim.geom_xpos[:, self._foot_geom_idx],
            "foot_contact": foot_contact,
            "foot_force": foot_force,
            # MuJoCo's contact normal points from geom1 (foot) to geom2 (terrain): flip it to point up.
            "foot_normal": -sensordata[:, self._foot_normal_cols],
            "base_contact": sensordata[:, self._base_found_col] > 0.5,
            "thigh_contact": (sensordata[:, self._thigh_found_cols] > 0.5).any(-1),
            "finite": finite,
        }

    def _observations(self, s: dict[str, torch.Tensor]) -> TensorDict:
        n = self.num_envs
        goal_w = self.goal - s["base_pos"]
        goal_w[:, 2] = 0.0
        goal_b = quat_rotate_inverse(s["base_quat"], goal_w)
        dist = torch.linalg.norm(goal_w[:, :2], dim=-1, keepdim=True)
        goal_obs = torch.cat([goal_b[:, :2] / dist.clamp(min=1e-3), dist.clamp(max=5.0) / 5.0], dim=-1)  # [N, 3]
        est_normal_b = quat_rotate_inverse(s["base_quat"], self.estimator.normal)
        proprio = torch.cat(
            [
                s["ang_vel_b"] * 0.25,
                s["gravity_b"],
                s["joint_pos"] - self.default_joint_pos,
                s["joint_vel"] * 0.05,
                self.last_actions,
                goal_obs,
                est_normal_b,
            ],
            dim=-1,
        )  # [N, 48]
        proprio = torch.nan_to_num(proprio, nan=0.0, posinf=0.0, neginf=0.0)
        noise_scale = self._noise_scale
        actor = proprio + noise_scale * (2.0 * torch.rand(proprio.shape, device=self.device, generator=self.generator) - 1.0)

        gt = self.ground.query(s["base_pos"][:, :2])
        true_normal_b = quat_rotate_inverse(s["base_quat"], gt["normal"])
        yaw = s["rpy"][:, 2]
        cos, sin = torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]
        px, py = self._scan_points[:, 0][None], self._scan_points[:, 1][None]
        scan_xy = torch.stack([s["base_pos"][:, :1] + cos * px - sin * py, s["base_pos"][:, 1:2] + sin * px + cos * py], -1)
        heights = self.ground.height(scan_xy.reshape(-1, 2)).reshape(n, -1)
        scan = torch.clamp(s["base_pos"][:, 2:3] - heights - 0.5, -1.0, 1.0)  # [N, S]
        critic = torch.cat(
            [
                proprio,
                s["lin_vel_b"] * 2.0,
                true_normal_b,
                self.friction[:, None],
                self.motor_strength[:, None],
                quat_rotate_inverse(s["base_quat"], self.wind_force) / 20.0,
                scan,
            ],
            dim=-1,
        )
        critic = torch.nan_to_num(critic, nan=0.0, posinf=0.0, neginf=0.0)
        return TensorDict({"actor": actor, "critic": critic}, batch_size=[n], device=self.device)

    def _noise_vector(self) -> torch.Tensor:
        j = len(self.joint_names)
        parts = [
            torch.full((3,), 0.2 * 0.25),
            torch.full((3,), 0.05),
            torch.full((j,), 0.01),
            torch.full((j,), 1.5 * 0.05),
            torch.zeros(j),
            torch.full((3,), 0.02),
            torch.full((3,), 0.05),
        ]
        return torch.cat(parts).to(self.device)

    # ----------------------------------------------------------------------- reward and falls
    def _falls(self, s: dict[str, torch.Tensor], ground_height: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        term = self.task.termination
        tilt = math.radians(term.max_tilt_deg)
        orientation = (s["rpy"][:, 0].abs() > tilt) | (s["rpy"][:, 1].abs() > tilt)
        height = (s["base_pos"][:, 2] - ground_height) < term.min_base_height_m
        contact = torch.zeros_like(height)
        if term.base_contact:
            contact = contact | s["base_contact"]
        if term.thigh_contact:
            contact = contact | s["thigh_contact"]
        over_torque = torch.zeros_like(height)
        if term.max_torque_ratio > 0.0:
            over_torque = self.torque_demand_ratio(s) > term.max_torque_ratio
        # Reason priority: contact, then orientation, then height, then over-torque (later wins).
        reason = torch.full_like(s["rpy"][:, 0], -1, dtype=torch.long)
        for name, hit in (("over_torque", over_torque), ("height", height), ("orientation", orientation), ("base_contact", contact)):
            reason = torch.where(hit, torch.full_like(reason, FALL_REASONS.index(name)), reason)
        return contact | orientation | height | over_torque, reason

    def torque_demand_ratio(self, s: dict[str, torch.Tensor]) -> torch.Tensor:
        """[N] max over joints of |PD torque demand| / effort limit at the end of the last interval.

        The demand ``strength·(kp·(target − q) − kd·q̇)`` is what the position actuators ask for
        before MuJoCo clips it at the effort limit; above 1 the joint is saturated."""
        demand = self.motor_strength[:, None] * (self._kp * (self._targets - s["joint_pos"]) - self._kd * s["joint_vel"])
        return torch.nan_to_num(demand.abs(), nan=0.0).amax(-1) / self._effort_limit

    def _reward(
        self,
        s: dict[str, torch.Tensor],
        goal_dist: torch.Tensor,
        success: torch.Tensor,
        fall: torch.Tensor,
        cost: torch.Tensor,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        rc = self.task.reward
        goal_dir = self.goal[:, :2] - s["base_pos"][:, :2]
        goal_dir = goal_dir / goal_dir.norm(dim=-1, keepdim=True).clamp(min=1e-6)
        shaping_scale = max(0.0, 1.0 - self.common_step_counter * self.num_envs / max(rc.shaping_anneal_steps, 1))
        speed_cap = rc.target_speed_mps if rc.target_speed_mps > 0 else 1.0
        toward = (s["lin_vel_w"][:, :2] * goal_dir).sum(-1).clamp(max=speed_cap)
        contact = s["foot_contact"]
        first_contact = contact & ~self.last_contact & (self.feet_air_time > 0.0)
        air_time_reward = ((self.feet_air_time - rc.air_time_target_s) * first_contact).sum(-1)
        air_time_reward = air_time_reward * (goal_dist > self.grid.goal_radius_m)
        self.feet_air_time = torch.where(contact, torch.zeros_like(self.feet_air_time), self.feet_air_time + self.dt)
        self.last_contact = contact
        torque = self.sim.actuator_force[:, self._act_idx]
        progress_m = self.prev_goal_dist - goal_dist  # [N]
        if rc.target_speed_mps > 0:  # no credit for approaching faster than the target speed
            progress_m = progress_m.clamp(max=rc.target_speed_mps * self.dt)
        torque_excess = (torque.abs() / self._effort_limit - rc.torque_limit_ratio).clamp(min=0.0)  # [N, J]
        weight_n = self.robot_mass_kg() * self._gravity_mps2  # [N]
        force_excess = (s["foot_force"] / weight_n[:, None] - rc.foot_force_limit_bw).clamp(min=0.0)  # [N, F]
        tilt = (s["gravity_b"][:, :2] - quat_rotate_inverse(s["base_quat"], -self.estimator.normal)[:, :2]).square().sum(-1)
        terms = {
            "progress": rc.progress * progress_m,
            "success": rc.success_bonus * success.float(),
            "fall": -rc.fall_penalty * fall.float(),
            "cost": -rc.cost_weight * cost * self.dt,
            "goal_heading": rc.goal_heading_shaping * shaping_scale * toward * self.dt,
            "action_rate": -rc.action_rate * (self.actions - self.last_actions).square().sum(-1) * self.dt,
            "torque": -rc.torque * torque.square().sum(-1) * self.dt,
            "power": -rc.power * (torque * s["joint_vel"]).abs().sum(-1) * self.dt,
            "torque_limit": -rc.torque_limit * torque_excess.sum(-1) * self.dt,
            "foot_force": -rc.foot_force * force_excess.sum(-1) * self.dt,
            "orientation": -rc.orientation * tilt * self.dt,
            "joint_acc": -rc.joint_acc * ((s["joint_vel"] - self.last_joint_vel) / self.dt).square().sum(-1) * self.dt,
            "feet_air_time": rc.feet_air_time * air_time_reward * self.dt,
            "alive": torch.full_like(goal_dist, rc.alive * self.dt),
        }
        terms = {k: torch.nan_to_num(v, nan=0.0, posinf=0.0, neginf=0.0) for k, v in terms.items()}
        return torch.stack(list(terms.values())).sum(0), terms

    def _metric_scale(self, s: dict[str, torch.Tensor]) -> torch.Tensor:
        """Per-world scale for Riemannian PPO: 1 / (1 + vᵀMv) with the cost's metric M."""
        return 1.0 / (1.0 + (torch.nan_to_num(s["lin_vel_w"]).square() * self._metric_diag).sum(-1))

    # --------------------------------------------------------------------------------- resets
    def _apply_pushes(self) -> None:
        rc = self.task.randomization
        interval = int(round(rc.push_interval_s / self.dt)) if rc.push_interval_s > 0 else 0
        if interval <= 0 or rc.push_velocity_mps <= 0:
            return
        due = (self.episode_length_buf % interval == interval - 1)[:, None]
        kick = uniform(-rc.push_velocity_mps, rc.push_velocity_mps, (self.num_envs, 2), self.generator, self.device)
        self.sim.qvel[:, 0:2] += torch.where(due, kick, torch.zeros_like(kick))

    def _reset_worlds(self, mask: torch.Tensor) -> None:
        n, dev, g = self.num_envs, self.device, self.generator
        rc = self.task.randomization
        self.cols = torch.where(mask, torch.randint(0, self.grid.num_cols, (n,), device=dev, generator=g), self.cols)
        start = self._starts[self.rows, self.cols]  # [N, 4]
        xy = start[:, :2] + uniform(-rc.start_xy_noise_m, rc.start_xy_noise_m, (n, 2), g, dev)
        yaw = start[:, 3] + uniform(-rc.start_yaw_noise_rad, rc.start_yaw_noise_rad, (n,), g, dev)
        ground = self.ground.height(xy)
        qpos = self.sim.qpos0.expand(n, -1).clone()
        qpos[:, 0:2] = xy
        qpos[:, 2] = ground + self.recipe.base_height_m
        qpos[:, 3:7] = yaw_quat(yaw)
        qvel = torch.zeros_like(self.sim.qvel)
        self.sim.reset_worlds(mask, qpos, qvel)
        self.sim.ctrl.copy_(torch.where(mask[:, None], self.default_joint_pos.expand(n, -1), self.sim.ctrl))

        friction = uniform(*rc.friction_range, (n,), g, dev)
        self.friction = torch.where(mask, friction, self.friction)
        self.sim.geom_friction[:, :, 0] = self.friction[:, None]
        added = uniform(*rc.added_base_mass_kg, (n,), g, dev)
        base_mass = self.sim.body_mass[:, self._base_body]
        self.sim.body_mass[:, self._base_body] = torch.where(mask, self._base_mass0 + added, base_mass)
        strength = uniform(*rc.motor_strength_range, (n,), g, dev)
        self.motor_strength = torch.where(mask, strength, self.motor_strength)
        self.sim.actuator_gainprm[:, :, 0] = self._kp * self.motor_strength[:, None]
        self.sim.actuator_biasprm[:, :, 1] = -self._kp * self.motor_strength[:, None]
        self.sim.actuator_biasprm[:, :, 2] = -self._kd * self.motor_strength[:, None]
        wind_mag = uniform(*rc.wind_force_n, (n,), g, dev) * random_sign((n,), g, dev)
        lateral = torch.stack([-torch.sin(start[:, 3]), torch.cos(start[:, 3]), torch.zeros_like(yaw)], -1)
        self.wind_force = torch.where(mask[:, None], lateral * wind_mag[:, None], self.wind_force)
        self.sim.xfrc_applied[:, self._base_body, 0:3] = self.wind_force

        self.goal = torch.where(mask[:, None], self._goals[self.rows, self.cols], self.goal)
        self.start_xy = torch.where(mask[:, None], xy, self.start_xy)
        dist = torch.linalg.norm(self.goal[:, :2] - xy, dim=-1)
        self.prev_goal_dist = torch.where(mask, dist, self.prev_goal_dist)
        zero_j = torch.zeros_like(self.actions)
        self.actions = torch.where(mask[:, None], zero_j, self.actions)
        self.last_actions = torch.where(mask[:, None], zero_j, self.last_actions)
        self.last_joint_vel = torch.where(mask[:, None], zero_j, self.last_joint_vel)
        self.feet_air_time = torch.where(mask[:, None], torch.zeros_like(self.feet_air_time), self.feet_air_time)
        self.last_contact = self.last_contact & ~mask[:, None]
        self.episode_length_buf = torch.where(mask, torch.zeros_like(self.episode_length_buf), self.episode_length_buf)
        self.estimator.reset(mask)

    # ------------------------------------------------------------------------------- helpers
    def set_rows(self, rows: torch.Tensor) -> None:
        """Pin every world to the given difficulty rows [N] (evaluation) and reset all worlds."""
        self.rows = rows.to(self.device).long().clamp(0, self.grid.num_rows - 1)
        all_worlds = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        self._reset_worlds(all_worlds)
        self._state = self._read_state()
        self._obs = self._observations(self._state)

    def robot_mass_kg(self) -> torch.Tensor:
        """Total robot mass per world [N], added base mass included."""
        return self.total_mass_kg - self._base_mass0 + self.sim.body_mass[:, self._base_body]

    def state_dict(self) -> dict:
        """Everything a resumed run needs to continue these worlds bit for bit (a few MB)."""
        return {**episode_state(self, self.EPISODE_STATE), "estimator": self.estimator.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        """Continue from a :meth:`state_dict` of an env of the same task and world count (``InputError`` otherwise)."""
        load_episode_state(self, state, self.EPISODE_STATE)
        self.estimator.load_state_dict(state["estimator"])

    def curriculum_state(self) -> dict[str, torch.Tensor]:
        """Difficulty rows, for checkpoints (resume continues the curriculum)."""
        return {"rows": self.rows.clone()}

    def load_curriculum_state(self, state: dict[str, torch.Tensor]) -> None:
        """Restore rows saved by :meth:`curriculum_state` (sizes may differ: tiled / cut)."""
        rows = state["rows"].to(self.device).long()
        reps = (self.num_envs + rows.numel() - 1) // max(rows.numel(), 1)
        self.rows = rows.repeat(reps)[: self.num_envs].clamp(0, self.grid.num_rows - 1)
