"""LocomotionEnv: goal-reaching legged locomotion in batched mujoco-warp worlds, an rsl-rl ``VecEnv``.

The step's order is :class:`~legged_firl.envs.base.GoalReachingEnv`'s; this class says what the robot, terrain,
state and resets are (terms: :mod:`legged_firl.envs.locomotion_terms`). The step never synchronises with the host.
"""

from __future__ import annotations

import math
from dataclasses import replace

import torch

from legged_firl.cost import CostInputs
from legged_firl.envs import curriculum
from legged_firl.envs import locomotion_terms as terms
from legged_firl.envs.base import FALL_REASONS, CourseMap, GoalReachingEnv, StepOutcome, StepRecord
from legged_firl.envs.body_contact import body_contact_for
from legged_firl.envs.math_utils import quat_rotate, quat_rotate_inverse, roll_pitch_yaw, yaw_quat
from legged_firl.envs.randomization import random_sign, uniform, uniform_in
from legged_firl.envs.task import TaskConfig
from legged_firl.envs.terms import State
from legged_firl.estimation import (
    SCAN_MODE,
    ScanPlaneEstimator,
    TerrainNormalEstimator,
    angular_error_deg,
    scan_grid,
    scan_world_xy,
)
from legged_firl.robots import FOOT_GEOM_FMT, build_robot_spec, load_robot_recipe
from legged_firl.sim import FOOT_NORMAL_SENSOR_FMT, FOOT_SENSOR_FMT, SimWorld, compose_model
from legged_firl.terrain import GroundTruth, build_terrain

__all__ = ["FALL_REASONS", "LocomotionEnv", "StepRecord"]

# Height-scan pattern for the critic: points in the base's yaw frame (m).
_SCAN_X = torch.linspace(-0.6, 1.0, 9)
_SCAN_Y = torch.linspace(-0.4, 0.4, 5)


class LocomotionEnv(GoalReachingEnv):
    """A task from ``tasks/*.toml`` simulated in ``num_envs`` mujoco-warp worlds."""

    reward_terms = terms.REWARDS
    fall_terms = terms.FALLS
    actor_terms = terms.ACTOR_OBS
    critic_terms = terms.CRITIC_OBS
    actor_noise = True
    log_cost_share = True
    keeps_reward_terms = True

    EPISODE_STATE = (
        "common_step_counter",
        "episode_length_buf",
        "actions",
        "_targets",
        "last_actions",
        "last_joint_vel",
        "rows",
        "cols",
        "goal",
        "start_xy",
        "prev_goal_dist",
        "friction",
        "motor_strength",
        "wind_force",
        "_nan_resets",
    )
    """Attributes :meth:`state_dict` saves besides the simulator, estimator, reward-term memory (feet air
    time, last contact), averages, observations and generator: timers, goals, randomisation draws,
    action history, curriculum rows, and the env-step counter the goal-heading shaping anneals with."""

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
        self._setup_common(task, num_envs, device, seed, cost_kind)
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
        limits = task.physics  # contacts and constraint rows per world
        self.sim = SimWorld(
            model, self.num_envs, device, task.control_decimation, limits.nconmax, limits.njmax, capture
        )
        self.dt = self.sim.dt
        self.ground = GroundTruth(self.grid, device)
        obs = task.observations
        points = scan_grid(obs.scan_size_m, obs.scan_spacing_m, obs.scan_offset_m)
        self.actor_scan_points: torch.Tensor | None = None
        """[S, 2] the actor's height-scan grid (yaw frame) where the task's observations or estimator use one."""
        if obs.height_scan or task.estimator.mode == SCAN_MODE:
            self.actor_scan_points = points.to(self.device)
        if obs.height_scan:
            self.actor_terms = {**terms.ACTOR_OBS, "height_scan": terms.actor_scan_term(obs.scan_noise_m)}
        self.estimator = self._build_estimator(task, points)
        self.num_rows = self.grid.num_rows
        row = task.curriculum.eval_row
        self.default_eval_row = self.num_rows - 1 if row < 0 else row
        self._setup_indices(model)
        self.num_actions = len(self.joint_names)
        self._setup_buffers()
        self.max_episode_length = int(math.ceil(task.episode_length_s / self.dt))
        self.reset()

    # ----------------------------------------------------------------------------------- setup
    def _build_estimator(self, task: TaskConfig, points: torch.Tensor) -> TerrainNormalEstimator | ScanPlaneEstimator:
        est = task.estimator
        if est.mode == SCAN_MODE:
            return ScanPlaneEstimator(self.num_envs, points, est.scan_footprint_m, self.device, est.smoothing)
        return TerrainNormalEstimator(
            self.num_envs,
            len(self.recipe.legs),
            self.device,
            mode=est.mode,
            history=est.history,
            smoothing=est.smoothing,
            recent=est.recent,
            plane_tol_m=est.plane_tol_m if est.kink_fit else math.inf,
        )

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
            [
                [self.sim.sensor_slice(FOOT_NORMAL_SENSOR_FMT.format(leg=leg)).start + k for k in range(3)]
                for leg in self.recipe.legs
            ],
            device=dev,
        )
        # base and thigh touches for the fall rule: sensors, or geometry where they do not collide
        self._body_contact = body_contact_for(
            model, self.recipe.legs, self.sim, self.task.physics.terrain_contacts, dev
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
        self.effort_limit_nm: float | None = self._effort_limit
        """Actuator torque limit, for evaluation's torque-saturation figure."""
        self.gravity_mps2 = math.hypot(*(float(g) for g in model.opt.gravity))
        self._terrain_geom = int(model.geom("terrain").id)
        scan = torch.stack(torch.meshgrid(_SCAN_X, _SCAN_Y, indexing="ij"), dim=-1).reshape(-1, 2)
        self.scan_points = scan.to(dev)  # [S, 2]
        self._starts = torch.as_tensor(self.grid.starts, dtype=torch.float32, device=dev)  # [R, C, 4]
        self._goals = torch.as_tensor(self.grid.goals, dtype=torch.float32, device=dev)  # [R, C, 3]

    def _setup_buffers(self) -> None:
        self._setup_episode_buffers()
        n, dev, j = self.num_envs, self.device, self.num_actions
        self._targets = self.default_joint_pos.expand(n, j).clone()
        self.last_actions = torch.zeros(n, j, device=dev)
        self.last_joint_vel = torch.zeros(n, j, device=dev)
        self.cols = torch.zeros(n, dtype=torch.long, device=dev)
        self.friction = torch.ones(n, device=dev)
        self.motor_strength = torch.ones(n, device=dev)
        self.wind_force = torch.zeros(n, 3, device=dev)
        # Constants used every step live on the device once (no per-step host-to-device copies).
        self._up = torch.tensor([0.0, 0.0, 1.0], device=dev).expand(n, 3)
        self._forward = torch.tensor([1.0, 0.0, 0.0], device=dev).expand(n, 3)
        self._metric_diag = torch.tensor(self.task.cost.metric_diag, device=dev)  # [3]

    # ------------------------------------------------------------------------------ step hooks
    def _choose_rows(self) -> None:
        if self.rows_pinned:  # an evaluation's rows (set_rows)
            return
        high = min(self.task.curriculum.initial_max_row, self.num_rows - 1) + 1
        self.rows = torch.randint(0, high, (self.num_envs,), device=self.device, generator=self.generator)
        if not self.task.curriculum.enabled:
            self.rows = torch.randint(0, self.num_rows, (self.num_envs,), device=self.device, generator=self.generator)

    def _apply_actions(self, actions: torch.Tensor) -> None:
        """Joint-position offsets, clipped to ±10 and scaled by the recipe's ``action_scale``."""
        self.actions = torch.clamp(actions, -10.0, 10.0)
        targets = self.default_joint_pos + self.recipe.actuator.action_scale * self.actions
        self.sim.ctrl[:, self._act_idx] = targets
        self._targets = targets

    def _before_physics(self) -> None:
        self._apply_pushes()

    def _read_state(self) -> State:
        sim = self.sim
        qpos, qvel = sim.qpos, sim.qvel
        base_quat = qpos[:, 3:7] / torch.linalg.norm(qpos[:, 3:7], dim=-1, keepdim=True).clamp(min=1e-6)
        lin_vel_w = qvel[:, 0:3]  # MuJoCo free joint: linear velocity in world frame
        ang_vel_b = qvel[:, 3:6]  # ... angular velocity in body frame
        sensordata = sim.sensordata
        finite = torch.isfinite(qpos).all(-1) & torch.isfinite(qvel).all(-1) & (qvel.abs().max(-1).values < 1e3)
        rpy = roll_pitch_yaw(base_quat)
        state = {
            "base_pos": qpos[:, 0:3],
            "base_quat": base_quat,
            "lin_vel_w": lin_vel_w,
            "lin_vel_b": quat_rotate_inverse(base_quat, lin_vel_w),
            "ang_vel_b": ang_vel_b,
            "ang_vel_w": quat_rotate(base_quat, ang_vel_b),
            "gravity_b": quat_rotate_inverse(base_quat, -self._up),
            "heading_w": quat_rotate(base_quat, self._forward),
            "rpy": rpy,
            "joint_pos": qpos[:, self._qpos_idx],
            "joint_vel": qvel[:, self._qvel_idx],
            "torque": sim.actuator_force[:, self._act_idx],  # [N, J] applied (clipped) joint torque
            "foot_pos": sim.geom_xpos[:, self._foot_geom_idx],
            "foot_contact": sensordata[:, self._foot_found_col] > 0.5,  # [N, F]
            "foot_force": torch.linalg.norm(sensordata[:, self._foot_force_cols], dim=-1),  # [N, F]
            # MuJoCo's contact normal points from geom1 (foot) to geom2 (terrain): flip it to point up.
            "foot_normal": -sensordata[:, self._foot_normal_cols],
            "finite": finite,
        }
        state["base_contact"], state["thigh_contact"] = self._body_contact.read(sim, self.ground)
        if self.actor_scan_points is not None:
            # [N, S] terrain heights under the actor's scan points (ground truth; noise is the observation's)
            xy = scan_world_xy(self.actor_scan_points, qpos[:, 0:2], rpy[:, 2])
            state["scan_heights"] = self.ground.height(xy.reshape(-1, 2)).reshape(self.num_envs, -1)
        return state

    def _sense(self, s: State) -> CostInputs:
        """Update the terrain estimator; add ``ground_height`` and ``est_error_deg`` to ``s``."""
        if isinstance(self.estimator, ScanPlaneEstimator):
            half = self.task.observations.scan_noise_m * self._noise_level()
            heights = s["scan_heights"]
            noise = uniform(-half, half, tuple(heights.shape), self.generator, self.device) if half > 0 else 0.0
            est = self.estimator.update(heights + noise, s["rpy"][:, 2])
        else:
            est = self.estimator.update(s["foot_pos"], s["foot_contact"], s["foot_normal"])
        gt = self.ground.query(s["base_pos"][:, :2])
        s["ground_height"] = gt["height"]
        s["est_error_deg"] = angular_error_deg(est.normal, gt["normal"])
        s["true_normal"], s["true_slope_rad"], s["true_uphill_dir"] = gt["normal"], gt["slope_rad"], gt["uphill_dir"]
        truth = self.task.estimator.use_ground_truth
        return CostInputs(
            v_world=s["lin_vel_w"],
            heading_world=s["heading_w"],
            normal=gt["normal"] if truth else est.normal,
            slope_rad=gt["slope_rad"] if truth else est.slope_rad,
            uphill_dir=gt["uphill_dir"] if truth else est.uphill_dir,
            friction=self.friction,
            support_width_m=gt["support_width_m"],
            impact_n=s["foot_force"].max(dim=-1).values,
            yaw_rate=s["ang_vel_w"][:, 2],
        )

    def _true_cost_inputs(self, s: State, cost_inputs: CostInputs) -> CostInputs | None:
        """The cost inputs with the TRUE terrain normal (the yardstick's), not the estimator's."""
        return replace(
            cost_inputs, normal=s["true_normal"], slope_rad=s["true_slope_rad"], uphill_dir=s["true_uphill_dir"]
        )

    def _goal_distance(self, s: State) -> torch.Tensor:
        return torch.linalg.norm(self.goal[:, :2] - s["base_pos"][:, :2], dim=-1)

    def _reached(self, goal_dist: torch.Tensor) -> torch.Tensor:
        return goal_dist < self.grid.goal_radius_m

    def _record_kinematics(self, s: State, out: StepOutcome) -> dict[str, torch.Tensor]:
        return {
            "torque": s["torque"],
            "joint_vel": s["joint_vel"],
            "base_pos": s["base_pos"],
            "roll_pitch_yaw": s["rpy"],
            "foot_force": s["foot_force"],
            "estimator_error_deg": s["est_error_deg"],
            "goal_distance": out.goal_dist,
            **self._estimator_support(s),
        }

    def _estimator_support(self, s: State) -> dict[str, torch.Tensor]:
        """Where the estimator's error is the plane fit's own, and the feet (evaluation only: four terrain queries)."""
        if not self.records_estimator_support:
            return {}
        base_xy, foot_xy = s["base_pos"][:, :2], s["foot_pos"][:, :, :2]
        base = {"normal": s["true_normal"], "height": s["ground_height"]}
        return {
            "estimator_one_plane": self.ground.on_one_plane(base_xy, base, foot_xy),
            "true_slope_deg": torch.rad2deg(s["true_slope_rad"]),
            "foot_xy": foot_xy,
            "foot_contact": s["foot_contact"],
        }

    def _end_step(self, s: State, out: StepOutcome) -> None:
        self.last_actions = self.actions.clone()
        self.last_joint_vel = torch.nan_to_num(s["joint_vel"])
        cur = self.task.curriculum
        if cur.enabled and not self.rows_pinned:
            course = torch.linalg.norm(self.goal[:, :2] - self.start_xy, dim=-1)
            covered = course - out.goal_dist
            demote = curriculum.demotions(
                out.fall, out.time_out, covered, course, cur.demote_below_progress, cur.every_fall_demotes
            )
            promote = curriculum.promotions(out.success, out.done, covered, course, cur.promote_above_progress)
            new_rows = curriculum.update_rows(self.rows, promote, demote, self.num_rows, self.generator)
            self.rows = torch.where(out.done, new_rows, self.rows)

    def _extra_log(self, s: State, episodes: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        log = {
            "Estimator/error_deg": torch.nan_to_num(s["est_error_deg"]).mean(),
            "Curriculum/mean_row": self.rows.float().mean(),
        }
        if self.task.curriculum.enabled:
            # the share of worlds on each row (a one-hot mean: no host synchronisation, unlike bincount)
            share = (self.rows[:, None] == torch.arange(self.num_rows, device=self.device)).float().mean(0)
            log.update({f"Curriculum/row_{r}": share[r] for r in range(self.num_rows)})
        return log

    def _metric_scale(self, cost_inputs: CostInputs) -> torch.Tensor:
        """Per-world scale for Riemannian PPO: 1 / (1 + vᵀMv) with the cost's metric M.

        Taken at the state the returned observation shows (after this step's resets), where the
        planar env takes it before the reset; the regression test pins both as they were."""
        v = torch.nan_to_num(self._state["lin_vel_w"])
        return 1.0 / (1.0 + (v.square() * self._metric_diag).sum(-1))

    def _noise_level(self) -> float:
        return self.task.randomization.observation_noise

    def torque_demand_ratio(self, s: State) -> torch.Tensor:
        """[N] max over joints of |PD torque demand| / effort limit at the end of the last interval.

        The demand ``strength·(kp·(target − q) − kd·q̇)`` is what the position actuators ask for
        before MuJoCo clips it at the effort limit; above 1 the joint is saturated."""
        demand = self.motor_strength[:, None] * (
            self._kp * (self._targets - s["joint_pos"]) - self._kd * s["joint_vel"]
        )
        return torch.nan_to_num(demand.abs(), nan=0.0).amax(-1) / self._effort_limit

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

        friction = uniform_in(rc.friction_range, (n,), g, dev)
        self.friction = torch.where(mask, friction, self.friction)
        self.sim.geom_friction[:, :, 0] = self.friction[:, None]
        added = uniform_in(rc.added_base_mass_kg, (n,), g, dev)
        base_mass = self.sim.body_mass[:, self._base_body]
        self.sim.body_mass[:, self._base_body] = torch.where(mask, self._base_mass0 + added, base_mass)
        strength = uniform_in(rc.motor_strength_range, (n,), g, dev)
        self.motor_strength = torch.where(mask, strength, self.motor_strength)
        self.sim.actuator_gainprm[:, :, 0] = self._kp * self.motor_strength[:, None]
        self.sim.actuator_biasprm[:, :, 1] = -self._kp * self.motor_strength[:, None]
        self.sim.actuator_biasprm[:, :, 2] = -self._kd * self.motor_strength[:, None]
        wind_mag = uniform_in(rc.wind_force_n, (n,), g, dev) * random_sign((n,), g, dev)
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
        self.rewards.reset(mask)
        self.episode_length_buf = torch.where(mask, torch.zeros_like(self.episode_length_buf), self.episode_length_buf)
        self.estimator.reset(mask)

    # ------------------------------------------------------------------------------- helpers
    def robot_mass_kg(self) -> torch.Tensor:
        """Total robot mass per world [N], added base mass included."""
        return self.total_mass_kg - self._base_mass0 + self.sim.body_mass[:, self._base_body]

    def base_mass_kg(self) -> float:
        """The base's nominal mass (the body ``randomization.added_base_mass_kg`` loads)."""
        return self._base_mass0

    def state_dict(self) -> dict:
        """Everything a resumed run needs to continue these worlds bit for bit (a few MB)."""
        return {**super().state_dict(), "estimator": self.estimator.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        """Continue from a :meth:`state_dict` of an env of the same task and world count (``InputError`` otherwise)."""
        super().load_state_dict(state)
        self.estimator.load_state_dict(state["estimator"])

    def difficulty(self, row: int) -> tuple[str, float]:
        """(name, value) of the terrain difficulty of ``row``."""
        return self.grid.difficulty_name, float(self.grid.difficulty[row])

    def course_map(self, row: int) -> CourseMap:
        """The terrain heightfield and the goal of ``row``'s first column."""
        grid = self.grid
        ny, nx = grid.heights_m.shape
        x0, y0 = grid.origin_xy
        extent = (x0, x0 + (nx - 1) * grid.resolution_m, y0, y0 + (ny - 1) * grid.resolution_m)
        return CourseMap(heights_m=grid.heights_m, extent=extent, goal_xy=tuple(grid.goals[row, 0, :2]))

    def curriculum_state(self) -> dict[str, torch.Tensor]:
        """Difficulty rows, for checkpoints (resume continues the curriculum)."""
        return {"rows": self.rows.clone()}

    def load_curriculum_state(self, state: dict[str, torch.Tensor]) -> None:
        """Restore rows saved by :meth:`curriculum_state` (sizes may differ: tiled / cut) and respawn every
        world on its row: a world left on the tile it was spawned on would end its first episode there, and
        the curriculum would move the restored row by that episode."""
        rows = state["rows"].to(self.device).long()
        reps = (self.num_envs + rows.numel() - 1) // max(rows.numel(), 1)
        self.set_rows(rows.repeat(reps)[: self.num_envs], pin=False)
