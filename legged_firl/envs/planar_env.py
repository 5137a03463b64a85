"""PlanarEnv: gymnasium's Hopper / Walker2d / HalfCheetah in batched mujoco-warp worlds, an rsl-rl ``VecEnv``.

The paper's MuJoCo tasks (App. K, L.1, L.2) behind the same train/play/compare pipeline as the
legged tasks: the step's order is :class:`~legged_firl.envs.base.GoalReachingEnv`'s, the terms are
declared in :mod:`legged_firl.envs.planar_terms`, and evaluation reads both envs through
:class:`~legged_firl.envs.base.EvalEnv`. One :meth:`step` is one captured graph replay of
``frame_skip`` physics steps plus batched torch; nothing in it synchronises with the host.

Frames (see :mod:`legged_firl.envs.planar_task`): the simulation frame is the slope frame, gravity
is rotated by θ about y. ``_slope_to_world`` turns slope-frame vectors into the physical frame the
cost works in, where the uphill direction is ``(cos θ, 0, sin θ)`` and the surface normal
``(−sin θ, 0, cos θ)``.
"""

from __future__ import annotations

import importlib.util
import math
import warnings
from pathlib import Path

import mujoco
import numpy as np
import torch

from legged_firl.cost import CostInputs
from legged_firl.envs import planar_terms as terms
from legged_firl.envs.base import CourseMap, GoalReachingEnv, StepOutcome
from legged_firl.envs.planar_task import PLANAR_MODELS, PlanarModel, PlanarTaskConfig
from legged_firl.envs.randomization import uniform, uniform_in
from legged_firl.envs.terms import State
from legged_firl.errors import ConfigError
from legged_firl.sim import SimWorld

_SUPPORT_WIDTH_M = 1e3
"""A planar robot has no beam under it: a support wider than any threshold keeps the lateral gain at 1."""
_COURSE_MARGIN_M = 2.0
_COURSE_RESOLUTION_M = 0.25


def gymnasium_asset(xml: str) -> Path:
    """Path of ``xml`` in the installed gymnasium's MuJoCo assets (located without importing
    ``gymnasium.envs.mujoco``, whose renderer needs packages this project does not install)."""
    spec = importlib.util.find_spec("gymnasium")
    if spec is None or not spec.submodule_search_locations:
        raise ConfigError("gymnasium is not installed; the planar tasks load its MuJoCo models")
    path = Path(list(spec.submodule_search_locations)[0]) / "envs" / "mujoco" / "assets" / xml
    if not path.is_file():
        raise ConfigError(f"gymnasium asset {xml!r} not found at {path}; this gymnasium has no such model")
    return path


def foot_sensor_name(geom: str) -> str:
    """Name of the contact sensor reading ``geom``'s net force against the floor."""
    return f"{geom}_floor_contact"


def slope_gravity(slope_deg: float, g: float = 9.81) -> list[float]:
    """App. L.1: gravity rotated by θ about y, ``(−g sin θ, 0, −g cos θ)``; pulls toward −x for θ > 0."""
    theta = math.radians(slope_deg)
    return [-g * math.sin(theta), 0.0, -g * math.cos(theta)]


def build_planar_model(task: PlanarTaskConfig) -> mujoco.MjModel:
    """The task's gymnasium MJCF with rotated gravity and one net-force contact sensor per foot."""
    info = PLANAR_MODELS[task.model]
    spec = mujoco.MjSpec.from_file(str(gymnasium_asset(info.xml)))
    found_force, netforce = 1 | 2, 3  # intprm = (data fields, reduce, num): found + force, summed
    for geom in info.foot_geoms:
        spec.add_sensor(
            name=foot_sensor_name(geom),
            type=mujoco.mjtSensor.mjSENS_CONTACT,
            objtype=mujoco.mjtObj.mjOBJ_GEOM,
            objname=geom,
            reftype=mujoco.mjtObj.mjOBJ_GEOM,
            refname=info.floor_geom,
            intprm=[found_force, netforce, 1],
        )
    spec.option.gravity = slope_gravity(task.slope_deg)
    with warnings.catch_warnings():
        # half_cheetah.xml sets compiler settotalmass, which MuJoCo 4 deprecates; the file is gymnasium's.
        warnings.filterwarnings("ignore", message=".*settotalmass.*")
        return spec.compile()


class PlanarEnv(GoalReachingEnv):
    """A planar task from ``tasks/*.toml`` (``env = "planar"``) in ``num_envs`` mujoco-warp worlds."""

    reward_terms = terms.REWARDS
    fall_terms = terms.FALLS
    actor_terms = terms.ACTOR_OBS
    critic_terms = terms.CRITIC_OBS
    episode_values = ("success", "fall", "control_sq", "mech_power")

    EPISODE_STATE = (
        "episode_length_buf",
        "actions",
        "goal",
        "start_xy",
        "prev_goal_dist",
        "rows",
        "friction_scale",
        "added_mass_kg",
        "wind_active",
        "gust_left_s",
        "episode_control_sq",
        "episode_mech_energy_j",
        "_nan_resets",
    )
    """Attributes :meth:`state_dict` saves besides the simulator, averages, observations and generator."""

    def __init__(
        self,
        task: PlanarTaskConfig,
        num_envs: int | None = None,
        device: str = "cpu",
        seed: int = 0,
        cost_kind: str = "finsler",
        capture: bool = True,
    ) -> None:
        """Build the model and worlds; ``cost_kind`` picks the cost charged in the reward."""
        self._setup_common(task, num_envs, device, seed, cost_kind)
        self.info: PlanarModel = PLANAR_MODELS[task.model]

        model = build_planar_model(task)
        self.sim = SimWorld(
            model,
            self.num_envs,
            device,
            task.frame_skip,
            nconmax=self.info.nconmax,
            njmax=self.info.njmax,
            capture=capture,
        )
        self.dt = self.sim.dt
        self.max_episode_length = task.episode_steps
        self.num_actions = int(model.nu)
        self._setup_model(model)
        self._setup_frames()
        self._setup_buffers()
        self.reset()

    # ----------------------------------------------------------------------------------- setup
    def _setup_model(self, model: mujoco.MjModel) -> None:
        dev = self.device
        torso = model.body(self.info.torso_body)
        self.torso_body = int(torso.id)
        root = [j for j in range(model.njnt) if int(model.jnt_bodyid[j]) == self.torso_body]
        slides = [j for j in root if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE]
        hinges = [j for j in root if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        rootx = next(j for j in slides if abs(model.jnt_axis[j][0]) > 0.5)
        rootz = next(j for j in slides if abs(model.jnt_axis[j][2]) > 0.5)
        rooty = hinges[0]
        self.root_qpos = {k: int(model.jnt_qposadr[j]) for k, j in (("x", rootx), ("z", rootz), ("angle", rooty))}
        """qpos column of the root slides (``x``, ``z``) and hinge (``angle``)."""
        self.root_dof = {"x": int(model.jnt_dofadr[rootx]), "z": int(model.jnt_dofadr[rootz])}
        """qvel column of the root slides."""
        # The hinge turns about ±y: its angle times this sign is the rotation about +y (nose down / lean toward +x).
        self.hinge_sign = float(np.sign(model.jnt_axis[rooty][1]))
        obs_idx = [i for i in range(model.nq) if i != self.root_qpos["x"]]  # gymnasium drops x
        self.obs_qpos_idx = torch.tensor(obs_idx, device=dev)

        act_joints = [int(model.actuator_trnid[a][0]) for a in range(model.nu)]
        self.joint_names = tuple(model.joint(j).name for j in act_joints)
        self._act_dof = torch.tensor([int(model.jnt_dofadr[j]) for j in act_joints], device=dev)  # [J]
        self._gear = torch.tensor(model.actuator_gear[:, 0], dtype=torch.float32, device=dev)  # [J]
        ctrl = model.actuator_ctrlrange.astype(np.float32)
        self._ctrl_lo = torch.tensor(ctrl[:, 0], device=dev)  # [J]
        self._ctrl_hi = torch.tensor(ctrl[:, 1], device=dev)  # [J]

        self._foot_found_cols = torch.tensor(
            [self.sim.sensor_slice(foot_sensor_name(g)).start for g in self.info.foot_geoms], device=dev
        )  # [F]
        self._foot_force_cols = torch.tensor(
            [
                [self.sim.sensor_slice(foot_sensor_name(g)).start + 1 + k for k in range(3)]
                for g in self.info.foot_geoms
            ],
            device=dev,
        )  # [F, 3]
        self.total_mass_kg = float(sum(model.body_mass))
        self.torso_mass0 = float(model.body_mass[self.torso_body])
        self._friction0 = torch.tensor(model.geom_friction[:, 0], dtype=torch.float32, device=dev)  # [ngeom]
        self._floor_friction0 = float(model.geom_friction[model.geom(self.info.floor_geom).id][0])

        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        # The torso origin sits at the root slides' displacement plus a fixed offset (rootz has ref=1.25
        # in Hopper/Walker2d, the cheetah's torso is placed 0.7 m up): base position = qpos + offset.
        x_adr, z_adr = self.root_qpos["x"], self.root_qpos["z"]
        self._torso_offset = torch.tensor(
            [data.xpos[self.torso_body][0] - data.qpos[x_adr], data.xpos[self.torso_body][2] - data.qpos[z_adr]],
            dtype=torch.float32,
            device=dev,
        )  # [2] (x, z)

    def _setup_frames(self) -> None:
        theta = math.radians(self.task.slope_deg)
        self.slope_rad = theta
        c, s = math.cos(theta), math.sin(theta)
        dev = self.device
        # Rotation slope frame -> physical frame (about y by −θ): slope x becomes (cos θ, 0, sin θ).
        self._slope_to_world = torch.tensor([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]], device=dev)  # [3, 3]
        self._course_dir_w = self._slope_to_world[:, 0].clone()  # [3] uphill for θ > 0
        self._normal_w = self._slope_to_world[:, 2].clone()  # [3]
        sign = float(np.sign(theta))
        self._uphill_dir_w = self._course_dir_w * sign  # [3] zero on level ground, as CostInputs expects
        self.gravity_dir_slope = torch.tensor([-s, 0.0, -c], device=dev)  # [3] unit gravity in the sim frame
        wind = self.task.wind
        direction = torch.tensor(wind.direction, dtype=torch.float32, device=dev)
        direction = direction / direction.norm()
        self.wind_slope = (self._slope_to_world.T @ direction) * wind.force_n  # [3] in the sim frame
        self._metric_diag = torch.tensor(self.task.cost.metric_diag, device=dev)  # [3] M of eq. 1

    def _setup_buffers(self) -> None:
        self._setup_episode_buffers()
        n, dev = self.num_envs, self.device
        self.goal[:, 0] = self.task.goal_distance_m
        self.friction_scale = torch.ones(n, device=dev)
        self.added_mass_kg = torch.zeros(n, device=dev)
        self.wind_active = torch.zeros(n, dtype=torch.bool, device=dev)
        self.gust_left_s = torch.zeros(n, device=dev)
        self.episode_control_sq = torch.zeros(n, device=dev)
        self.episode_mech_energy_j = torch.zeros(n, device=dev)

    # ------------------------------------------------------------------------------ step hooks
    def _apply_actions(self, actions: torch.Tensor) -> None:
        """Controls clipped to ``ctrlrange``."""
        u = torch.maximum(torch.minimum(actions, self._ctrl_hi), self._ctrl_lo)  # [N, J]
        self.actions = u
        self.sim.ctrl.copy_(u)

    def _before_physics(self) -> None:
        self._apply_wind()

    def _read_state(self) -> State:
        qpos, qvel, sd = self.sim.qpos, self.sim.qvel, self.sim.sensordata
        finite = torch.isfinite(qpos).all(-1) & torch.isfinite(qvel).all(-1)
        vx, vz = qvel[:, self.root_dof["x"]], qvel[:, self.root_dof["z"]]
        joint_vel = qvel[:, self._act_dof]
        torque = self.sim.actuator_force * self._gear  # [N, J] joint torque of a motor = gear · actuator force
        return {
            "x": qpos[:, self.root_qpos["x"]],
            "z": qpos[:, self.root_qpos["z"]],
            "angle": qpos[:, self.root_qpos["angle"]],
            "v_slope": torch.stack([vx, torch.zeros_like(qvel[:, 0]), vz], -1),
            "joint_vel": joint_vel,
            "torque": torque,
            "control_sq": self.actions.square().sum(-1),  # [N]
            "mech_power": (torque * joint_vel).abs().sum(-1),  # [N]
            "foot_force": torch.linalg.norm(sd[:, self._foot_force_cols], dim=-1),  # [N, F]
            "foot_contact": sd[:, self._foot_found_cols] > 0.5,  # [N, F]
            "finite": finite,
        }

    def _sense(self, s: State) -> CostInputs:
        n = self.num_envs
        v_world = torch.nan_to_num(s["v_slope"]) @ self._slope_to_world.T  # [N, 3] physical frame
        s["lin_vel_w"] = v_world
        return CostInputs(
            v_world=v_world,
            heading_world=self._course_dir_w.expand(n, 3),
            normal=self._normal_w.expand(n, 3),
            slope_rad=torch.full((n,), abs(self.slope_rad), device=self.device),
            uphill_dir=self._uphill_dir_w.expand(n, 3),
            friction=self._floor_friction0 * self.friction_scale,
            support_width_m=torch.full((n,), _SUPPORT_WIDTH_M, device=self.device),
            impact_n=torch.nan_to_num(s["foot_force"]).max(dim=-1).values,
            yaw_rate=torch.zeros(n, device=self.device),  # a planar robot cannot turn
        )

    def _goal_distance(self, s: State) -> torch.Tensor:
        return self.goal[:, 0] - s["x"]  # [N] signed: negative past the goal line

    def _reached(self, goal_dist: torch.Tensor) -> torch.Tensor:
        return goal_dist <= 0.0

    def _after_reward(self, s: State) -> None:
        self.episode_control_sq += torch.nan_to_num(s["control_sq"]) * self.dt
        self.episode_mech_energy_j += torch.nan_to_num(s["mech_power"]) * self.dt

    def _record_kinematics(self, s: State, out: StepOutcome) -> dict[str, torch.Tensor]:
        pitch_w = self.hinge_sign * s["angle"] - self.slope_rad  # [N] torso pitch against gravity's upright
        zeros = torch.zeros_like(pitch_w)
        return {
            "torque": s["torque"],
            "joint_vel": s["joint_vel"],
            "base_pos": torch.stack([s["x"] + self._torso_offset[0], zeros, s["z"] + self._torso_offset[1]], -1),
            "roll_pitch_yaw": torch.stack([zeros, pitch_w, zeros], -1),
            "foot_force": s["foot_force"],
            "estimator_error_deg": zeros,  # the slope is known exactly: no terrain estimator here
            "goal_distance": out.goal_dist.abs(),
            "control_sq": torch.nan_to_num(s["control_sq"]) * self.dt,
        }

    def _episode_values(self, s: State, out: StepOutcome) -> dict[str, torch.Tensor]:
        values = super()._episode_values(s, out)
        values.update(control_sq=self.episode_control_sq, mech_power=self.episode_mech_energy_j)
        return values

    def _extra_log(self, s: State, episodes: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        # ∫‖u‖² dt per episode is the energy App. K evaluates; ∫Σ|τ·q̇| dt (J) is what play.py's
        # energy_per_m integrates. Both are reported so the two yardsticks can be compared.
        return {
            "Energy/control_sq": episodes["control_sq"],
            "Energy/mech_power": episodes["mech_power"],
            "Wind/active_fraction": self.wind_active.float().mean(),
        }

    def _metric_scale(self, cost_inputs: CostInputs) -> torch.Tensor:
        """Per-world scale for Riemannian PPO: 1 / (1 + vᵀMv) with the cost's metric M, at the step's state."""
        return 1.0 / (1.0 + (cost_inputs.v_world.square() * self._metric_diag).sum(-1))

    # --------------------------------------------------------------------------------- resets
    def _apply_wind(self) -> None:
        """Advance the gusts and write this step's wind into the torso's ``xfrc_applied``."""
        wind = self.task.wind
        if wind.force_n <= 0.0:
            return
        if wind.gust_mean_interval_s > 0.0:
            self.gust_left_s = (self.gust_left_s - self.dt).clamp(min=0.0)
            start_p = min(1.0, self.dt / wind.gust_mean_interval_s)
            starts = torch.rand(self.num_envs, device=self.device, generator=self.generator) < start_p
            self.gust_left_s = torch.where(
                starts & (self.gust_left_s <= 0.0),
                torch.full_like(self.gust_left_s, wind.gust_duration_s),
                self.gust_left_s,
            )
            self.wind_active = self.gust_left_s > 0.0
        else:
            self.wind_active = torch.ones_like(self.wind_active)
        self.sim.xfrc_applied[:, self.torso_body, 0:3] = self.wind_active[:, None] * self.wind_slope

    def _reset_worlds(self, mask: torch.Tensor) -> None:
        """Gymnasium's reset for the worlds in ``mask`` [N]: qpos0 + U(−s, s), qvel noise, fresh draws."""
        n, task = self.num_envs, self.task
        s = task.reset_noise_scale
        nq, nv = self.sim.qpos.shape[1], self.sim.qvel.shape[1]
        qpos = self.sim.qpos0.expand(n, -1) + uniform(-s, s, (n, nq), self.generator, self.device)
        if task.reset_qvel_noise == "normal":
            qvel = s * torch.randn((n, nv), device=self.device, generator=self.generator)
        else:
            qvel = uniform(-s, s, (n, nv), self.generator, self.device)
        self.sim.reset_worlds(mask, qpos, qvel)
        self.sim.ctrl.masked_fill_(mask[:, None], 0.0)

        rc = task.randomization
        self.friction_scale = torch.where(
            mask, uniform_in(rc.friction_range, (n,), self.generator, self.device), self.friction_scale
        )
        self.sim.geom_friction[:, :, 0] = self._friction0[None, :] * self.friction_scale[:, None]
        self.added_mass_kg = torch.where(
            mask, uniform_in(rc.added_base_mass_kg, (n,), self.generator, self.device), self.added_mass_kg
        )
        self.sim.body_mass[:, self.torso_body] = self.torso_mass0 + self.added_mass_kg

        # A constant wind blows from the first step; gusts start calm.
        constant = task.wind.force_n > 0.0 and task.wind.gust_mean_interval_s <= 0.0
        self.wind_active = torch.where(mask, torch.full_like(self.wind_active, constant), self.wind_active)
        self.gust_left_s = torch.where(mask, torch.zeros_like(self.gust_left_s), self.gust_left_s)
        x = self.sim.qpos[:, self.root_qpos["x"]]
        self.start_xy = torch.where(mask[:, None], torch.stack([x, torch.zeros_like(x)], -1), self.start_xy)
        self.prev_goal_dist = torch.where(mask, self.goal[:, 0] - x, self.prev_goal_dist)
        self.episode_length_buf = torch.where(mask, torch.zeros_like(self.episode_length_buf), self.episode_length_buf)
        self.episode_control_sq = torch.where(mask, torch.zeros_like(self.episode_control_sq), self.episode_control_sq)
        self.episode_mech_energy_j = torch.where(
            mask, torch.zeros_like(self.episode_mech_energy_j), self.episode_mech_energy_j
        )
        self.actions = torch.where(mask[:, None], torch.zeros_like(self.actions), self.actions)

    # ------------------------------------------------------------------------------- helpers
    def robot_mass_kg(self) -> torch.Tensor:
        """Total robot mass per world [N], added torso mass included."""
        return self.total_mass_kg + self.added_mass_kg

    def base_mass_kg(self) -> float:
        """The torso's nominal mass (the body ``randomization.added_base_mass_kg`` loads)."""
        return self.torso_mass0

    def difficulty(self, row: int) -> tuple[str, float]:
        """The course has one row: its slope (deg)."""
        return "slope_deg", float(self.task.slope_deg)

    def course_map(self, row: int) -> CourseMap:
        """A flat strip (heights from the slope surface) from 2 m behind the start to 2 m past the goal, ±1 m in y."""
        length = self.task.goal_distance_m + 2 * _COURSE_MARGIN_M
        nx = int(math.ceil(length / _COURSE_RESOLUTION_M)) + 1
        ny = int(round(2 * 1.0 / _COURSE_RESOLUTION_M)) + 1
        x0, y0 = -_COURSE_MARGIN_M, -1.0
        extent = (x0, x0 + (nx - 1) * _COURSE_RESOLUTION_M, y0, y0 + (ny - 1) * _COURSE_RESOLUTION_M)
        return CourseMap(heights_m=np.zeros((ny, nx)), extent=extent, goal_xy=(self.task.goal_distance_m, 0.0))
