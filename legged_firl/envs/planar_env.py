"""PlanarEnv: gymnasium's Hopper / Walker2d / HalfCheetah in batched mujoco-warp worlds, an rsl-rl ``VecEnv``.

The paper's MuJoCo tasks (App. K, L.1, L.2) behind the same train/play/compare pipeline as the
legged tasks: the same ``StepRecord``, extras keys and evaluation hooks as
:class:`~legged_firl.envs.locomotion_env.LocomotionEnv`, so ``training.py`` and ``evaluation.py``
need no special case. One :meth:`step` is one captured graph replay of ``frame_skip`` physics
steps plus batched torch; nothing in it synchronises with the host.

Frames (see :mod:`legged_firl.envs.planar_task`): the simulation frame is the slope frame, gravity
is rotated by θ about y. ``_slope_to_world`` turns slope-frame vectors into the physical frame the
cost works in, where the uphill direction is ``(cos θ, 0, sin θ)`` and the surface normal
``(−sin θ, 0, cos θ)``.
"""

from __future__ import annotations

import importlib.util
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from legged_firl.cost import CostInputs, step_cost
from legged_firl.envs.common import episode_state, load_episode_state, setup_common
from legged_firl.envs.episode_stats import EpisodeAverages
from legged_firl.envs.locomotion_env import FALL_REASONS, StepRecord
from legged_firl.envs.planar_task import PLANAR_MODELS, PlanarModel, PlanarTaskConfig
from legged_firl.errors import ConfigError
from legged_firl.sim import SimWorld

_ORIENTATION = FALL_REASONS.index("orientation")
_HEIGHT = FALL_REASONS.index("height")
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


@dataclass(frozen=True)
class PlanarActuators:
    """What play.py reads of a robot recipe: actions are controls in ``ctrlrange`` ([-1, 1] in all three models)."""

    action_scale: float = 1.0


@dataclass(frozen=True)
class PlanarRecipe:
    """The recipe-like object play.py expects (``recipe.actuator.action_scale``)."""

    actuator: PlanarActuators
    joint_names: tuple[str, ...]


@dataclass
class CourseGrid:
    """The one-row "terrain" play.py draws: the slope surface, flat in the slope frame, start to goal.

    Mirrors the attributes of :class:`~legged_firl.terrain.TerrainGrid` that evaluation reads.
    """

    heights_m: np.ndarray  # [ny, nx] zeros: heights are measured from the slope surface
    resolution_m: float
    origin_xy: tuple[float, float]
    goals: np.ndarray  # [1, 1, 3]
    starts: np.ndarray  # [1, 1, 4] x, y, z, yaw
    difficulty: np.ndarray  # [1] slope (deg)
    difficulty_name: str = "slope_deg"
    num_rows: int = 1
    num_cols: int = 1
    goal_radius_m: float = 0.0


def make_course_grid(task: PlanarTaskConfig) -> CourseGrid:
    """A flat strip from ``−2 m`` to ``goal + 2 m`` along x, ±1 m in y."""
    length = task.goal_distance_m + 2 * _COURSE_MARGIN_M
    nx = int(math.ceil(length / _COURSE_RESOLUTION_M)) + 1
    ny = int(round(2 * 1.0 / _COURSE_RESOLUTION_M)) + 1
    return CourseGrid(
        heights_m=np.zeros((ny, nx)),
        resolution_m=_COURSE_RESOLUTION_M,
        origin_xy=(-_COURSE_MARGIN_M, -1.0),
        goals=np.array([[[task.goal_distance_m, 0.0, 0.0]]]),
        starts=np.zeros((1, 1, 4)),
        difficulty=np.array([task.slope_deg]),
    )


class PlanarEnv(VecEnv):
    """A planar task from ``tasks/*.toml`` (``env = "planar"``) in ``num_envs`` mujoco-warp worlds."""

    EPISODE_STATE = (
        "episode_length_buf", "actions", "goal", "start_xy", "prev_goal_dist", "rows", "friction_scale", "added_mass_kg",
        "wind_active", "gust_left_s", "episode_control_sq", "episode_mech_energy_j", "_nan_resets",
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
        setup_common(self, task, num_envs, device, seed, cost_kind)
        self.info: PlanarModel = PLANAR_MODELS[task.model]

        model = build_planar_model(task)
        self.sim = SimWorld(
            model, self.num_envs, device, task.frame_skip, nconmax=self.info.nconmax, njmax=self.info.njmax, capture=capture
        )
        self.dt = self.sim.dt
        self.max_episode_length = task.episode_steps
        self.num_actions = int(model.nu)
        self.grid = make_course_grid(task)
        self._setup_model(model)
        self._setup_frames()
        self._setup_buffers()
        self.reset()

    # ----------------------------------------------------------------------------------- setup
    def _setup_model(self, model: mujoco.MjModel) -> None:
        dev = self.device
        torso = model.body(self.info.torso_body)
        self._torso_body = int(torso.id)
        root = [j for j in range(model.njnt) if int(model.jnt_bodyid[j]) == self._torso_body]
        slides = [j for j in root if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE]
        hinges = [j for j in root if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        rootx = next(j for j in slides if abs(model.jnt_axis[j][0]) > 0.5)
        rootz = next(j for j in slides if abs(model.jnt_axis[j][2]) > 0.5)
        rooty = hinges[0]
        self._rootx, self._rootz = int(model.jnt_qposadr[rootx]), int(model.jnt_qposadr[rootz])
        self._rooty = int(model.jnt_qposadr[rooty])
        self._rootx_dof, self._rootz_dof = int(model.jnt_dofadr[rootx]), int(model.jnt_dofadr[rootz])
        # The hinge turns about ±y: its angle times this sign is the rotation about +y (nose down / lean toward +x).
        self._hinge_sign = float(np.sign(model.jnt_axis[rooty][1]))
        self._obs_qpos_idx = torch.tensor([i for i in range(model.nq) if i != self._rootx], device=dev)  # gymnasium drops x

        act_joints = [int(model.actuator_trnid[a][0]) for a in range(model.nu)]
        self.joint_names = tuple(model.joint(j).name for j in act_joints)
        self.recipe = PlanarRecipe(actuator=PlanarActuators(), joint_names=self.joint_names)
        self._act_dof = torch.tensor([int(model.jnt_dofadr[j]) for j in act_joints], device=dev)  # [J]
        self._gear = torch.tensor(model.actuator_gear[:, 0], dtype=torch.float32, device=dev)  # [J]
        ctrl = model.actuator_ctrlrange.astype(np.float32)
        self._ctrl_lo = torch.tensor(ctrl[:, 0], device=dev)  # [J]
        self._ctrl_hi = torch.tensor(ctrl[:, 1], device=dev)  # [J]

        self._foot_found_cols = torch.tensor(
            [self.sim.sensor_slice(foot_sensor_name(g)).start for g in self.info.foot_geoms], device=dev
        )  # [F]
        self._foot_force_cols = torch.tensor(
            [[self.sim.sensor_slice(foot_sensor_name(g)).start + 1 + k for k in range(3)] for g in self.info.foot_geoms],
            device=dev,
        )  # [F, 3]
        self.total_mass_kg = float(sum(model.body_mass))
        self._torso_mass0 = float(model.body_mass[self._torso_body])
        self._friction0 = torch.tensor(model.geom_friction[:, 0], dtype=torch.float32, device=dev)  # [ngeom]
        self._floor_friction0 = float(model.geom_friction[model.geom(self.info.floor_geom).id][0])

        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        # The torso origin sits at the root slides' displacement plus a fixed offset (rootz has ref=1.25
        # in Hopper/Walker2d, the cheetah's torso is placed 0.7 m up): base position = qpos + offset.
        self._torso_offset = torch.tensor(
            [data.xpos[self._torso_body][0] - data.qpos[self._rootx], data.xpos[self._torso_body][2] - data.qpos[self._rootz]],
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
        self._gravity_dir_slope = torch.tensor([-s, 0.0, -c], device=dev)  # [3] unit gravity in the sim frame
        wind = self.task.wind
        direction = torch.tensor(wind.direction, dtype=torch.float32, device=dev)
        direction = direction / direction.norm()
        self._wind_slope = (self._slope_to_world.T @ direction) * wind.force_n  # [3] in the sim frame
        self._metric_diag = torch.tensor(self.task.cost.metric_diag, device=dev)  # [3] M of eq. 1

    def _setup_buffers(self) -> None:
        n, dev, j = self.num_envs, self.device, self.num_actions
        z = lambda *shape: torch.zeros(*shape, device=dev)  # noqa: E731
        self.episode_length_buf = torch.zeros(n, dtype=torch.long, device=dev)
        self.actions = z(n, j)
        self.goal = z(n, 3)
        self.goal[:, 0] = self.task.goal_distance_m
        self.start_xy = z(n, 2)
        self.prev_goal_dist = z(n)
        self.rows = torch.zeros(n, dtype=torch.long, device=dev)
        self.friction_scale = torch.ones(n, device=dev)
        self.added_mass_kg = z(n)
        self.wind_active = torch.zeros(n, dtype=torch.bool, device=dev)
        self.gust_left_s = z(n)
        self.episode_control_sq = z(n)
        self.episode_mech_energy_j = z(n)
        self._episode_avg = EpisodeAverages(("success", "fall", "control_sq", "mech_power"), dev)
        self._nan_resets = torch.zeros((), device=dev)
        self.last_record: StepRecord | None = None

    # ------------------------------------------------------------------------------ VecEnv API
    def get_observations(self) -> TensorDict:
        """Observations of the current state (groups ``actor`` and ``critic``)."""
        return self._obs

    def reset(self) -> TensorDict:
        """Reset every world."""
        self._reset_worlds(torch.ones(self.num_envs, dtype=torch.bool, device=self.device))
        self._obs = self._observations()
        return self._obs

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """Apply controls ``actions`` [N, J] (clipped to ``ctrlrange``) for one control step; auto-reset finished worlds."""
        u = torch.maximum(torch.minimum(actions, self._ctrl_hi), self._ctrl_lo)  # [N, J]
        self.actions = u
        self.sim.ctrl.copy_(u)
        self._apply_wind()
        self.sim.step()
        self.episode_length_buf += 1

        s = self._read_state()
        finite = s["finite"]
        cost_inputs = self._cost_inputs(s)
        reward_cost, cost_terms = step_cost(self._reward_cost_cfg, cost_inputs)
        yardstick, _ = step_cost(self._yardstick_cost_cfg, cost_inputs)

        goal_dist = self.goal[:, 0] - s["x"]  # [N] signed: negative past the goal line
        success = goal_dist <= 0.0
        fall, fall_reason = self._falls(s)
        fall = fall & ~success & finite
        success = success & finite
        time_out = (self.episode_length_buf >= self.max_episode_length) & ~success & ~fall
        done = success | fall | time_out | ~finite

        torque = self.sim.actuator_force * self._gear  # [N, J] joint torque of a motor = gear · actuator force
        joint_vel = s["joint_vel"]
        control_sq = u.square().sum(-1)  # [N]
        mech_power = (torque * joint_vel).abs().sum(-1)  # [N]
        reward, reward_terms = self._reward(s, goal_dist, success, fall, control_sq, reward_cost)
        # A world that blew up gets no reward: its numbers mean nothing.
        reward = torch.where(finite, reward, torch.zeros_like(reward))
        yardstick = torch.where(finite, yardstick * self.dt, torch.zeros_like(yardstick))
        self.episode_control_sq += torch.nan_to_num(control_sq) * self.dt
        self.episode_mech_energy_j += torch.nan_to_num(mech_power) * self.dt

        pitch_w = self._hinge_sign * s["angle"] - self.slope_rad  # [N] torso pitch against gravity's upright
        zeros = torch.zeros_like(pitch_w)
        self.last_record = StepRecord(
            torque=torch.nan_to_num(torque),
            joint_vel=torch.nan_to_num(joint_vel),
            base_pos=torch.nan_to_num(torch.stack([s["x"] + self._torso_offset[0], zeros, s["z"] + self._torso_offset[1]], -1)),
            roll_pitch_yaw=torch.nan_to_num(torch.stack([zeros, pitch_w, zeros], -1)),
            foot_force=torch.nan_to_num(s["foot_force"]),
            yardstick_cost=yardstick,
            estimator_error_deg=zeros,  # the slope is known exactly: no terrain estimator here
            goal_distance=torch.nan_to_num(goal_dist.abs()),
            done=done,
            success=success,
            fall=fall,
            time_out=time_out,
            fall_reason=torch.where(fall, fall_reason, torch.full_like(fall_reason, -1)),
            control_sq=torch.nan_to_num(control_sq) * self.dt,
        )
        log = self._log(done, success, fall, ~finite, reward_cost, yardstick, cost_terms, reward_terms)
        self.prev_goal_dist = torch.where(finite, goal_dist, self.prev_goal_dist)

        self._reset_worlds(done)
        self._obs = self._observations()
        extras = {
            "time_outs": time_out,
            "log": log,
            "yardstick_cost": yardstick,
            "metric_scale": self._metric_scale(cost_inputs.v_world),
        }
        return self._obs, reward, done, extras

    # ---------------------------------------------------------------------------- state / obs
    def _read_state(self) -> dict[str, torch.Tensor]:
        qpos, qvel, sd = self.sim.qpos, self.sim.qvel, self.sim.sensordata
        finite = torch.isfinite(qpos).all(-1) & torch.isfinite(qvel).all(-1)
        return {
            "x": qpos[:, self._rootx],
            "z": qpos[:, self._rootz],
            "angle": qpos[:, self._rooty],
            "v_slope": torch.stack([qvel[:, self._rootx_dof], torch.zeros_like(qvel[:, 0]), qvel[:, self._rootz_dof]], -1),
            "joint_vel": qvel[:, self._act_dof],
            "foot_force": torch.linalg.norm(sd[:, self._foot_force_cols], dim=-1),  # [N, F]
            "foot_contact": sd[:, self._foot_found_cols] > 0.5,  # [N, F]
            "finite": finite,
        }

    def _gravity_in_torso(self, angle: torch.Tensor) -> torch.Tensor:
        """Unit gravity in the torso frame, (x, z) [N, 2]: what an IMU reads, and how the policy can tell the slope."""
        phi = self._hinge_sign * angle
        c, s = torch.cos(phi), torch.sin(phi)
        gx, gz = self._gravity_dir_slope[0], self._gravity_dir_slope[2]
        return torch.stack([c * gx - s * gz, s * gx + c * gz], -1)

    def _observations(self) -> TensorDict:
        qpos, qvel = self.sim.qpos, self.sim.qvel
        remaining = ((self.goal[:, 0] - qpos[:, self._rootx]) / self.task.goal_distance_m).clamp(-1.0, 1.0)
        actor = torch.cat(
            [
                qpos[:, self._obs_qpos_idx],  # gymnasium's observation: positions without x ...
                qvel.clamp(-10.0, 10.0),  # ... and velocities clipped to ±10
                self._gravity_in_torso(qpos[:, self._rooty]),
                remaining[:, None],
            ],
            dim=-1,
        )  # [N, nq - 1 + nv + 3]
        actor = torch.nan_to_num(actor, nan=0.0, posinf=0.0, neginf=0.0)
        wind_now = self.wind_active[:, None] * self._wind_slope[None, [0, 2]]  # [N, 2]; y does nothing
        critic = torch.cat(
            [
                actor,
                wind_now / 50.0,
                self.friction_scale[:, None],
                (self.added_mass_kg / self._torso_mass0)[:, None],
            ],
            dim=-1,
        )
        critic = torch.nan_to_num(critic, nan=0.0, posinf=0.0, neginf=0.0)
        return TensorDict({"actor": actor, "critic": critic}, batch_size=[self.num_envs], device=self.device)

    # ------------------------------------------------------------------------ cost and reward
    def _cost_inputs(self, s: dict[str, torch.Tensor]) -> CostInputs:
        n = self.num_envs
        v_world = torch.nan_to_num(s["v_slope"]) @ self._slope_to_world.T  # [N, 3] physical frame
        zeros = torch.zeros(n, device=self.device)
        return CostInputs(
            v_world=v_world,
            heading_world=self._course_dir_w.expand(n, 3),
            normal=self._normal_w.expand(n, 3),
            slope_rad=torch.full((n,), abs(self.slope_rad), device=self.device),
            uphill_dir=self._uphill_dir_w.expand(n, 3),
            friction=self._floor_friction0 * self.friction_scale,
            support_width_m=torch.full((n,), _SUPPORT_WIDTH_M, device=self.device),
            impact_n=torch.nan_to_num(s["foot_force"]).max(dim=-1).values,
            yaw_rate=zeros,  # a planar robot cannot turn
        )

    def _falls(self, s: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Leaving a healthy range is a fall: ([N] bool, [N] index into FALL_REASONS).

        The state-range check (gymnasium's ``healthy_state_range``: a velocity or angle past ±100)
        has no reason of its own in FALL_REASONS; it is reported as ``orientation``.
        """
        h = self.task.healthy
        height = torch.zeros_like(s["x"], dtype=torch.bool)
        orientation = torch.zeros_like(height)
        if h.z_range_m is not None:
            height = ~((s["z"] > h.z_range_m[0]) & (s["z"] < h.z_range_m[1]))
        if h.angle_range_rad is not None:
            angle = s["angle"]
            orientation = ~((angle > h.angle_range_rad[0]) & (angle < h.angle_range_rad[1]))
        if h.state_range is not None:
            state = torch.cat([self.sim.qpos[:, 2:], self.sim.qvel], dim=-1)
            orientation = orientation | ~((state > h.state_range[0]) & (state < h.state_range[1])).all(-1)
        reason = torch.full_like(s["x"], -1, dtype=torch.long)
        reason = torch.where(height, torch.full_like(reason, _HEIGHT), reason)
        reason = torch.where(orientation, torch.full_like(reason, _ORIENTATION), reason)
        return height | orientation, reason

    def _reward(
        self,
        s: dict[str, torch.Tensor],
        goal_dist: torch.Tensor,
        success: torch.Tensor,
        fall: torch.Tensor,
        control_sq: torch.Tensor,
        cost: torch.Tensor,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        rc = self.task.reward
        healthy = (~fall & s["finite"]).float()
        steps_left = (self.max_episode_length - self.episode_length_buf).clamp(min=0).float()
        credit = rc.healthy_reward * steps_left if rc.credit_healthy_on_success else torch.zeros_like(steps_left)
        terms = {
            "progress": rc.progress_weight * (self.prev_goal_dist - goal_dist) / self.dt,
            "healthy": rc.healthy_reward * healthy,
            "control": -rc.ctrl_cost_weight * control_sq,
            "success": (rc.success_bonus + credit) * success.float(),
            "fall": -rc.fall_penalty * fall.float(),
            "cost": -rc.cost_weight * cost * self.dt,
        }
        terms = {k: torch.nan_to_num(v, nan=0.0, posinf=0.0, neginf=0.0) for k, v in terms.items()}
        return torch.stack(list(terms.values())).sum(0), terms

    def _metric_scale(self, v_world: torch.Tensor) -> torch.Tensor:
        """Per-world scale for Riemannian PPO: 1 / (1 + vᵀMv) with the cost's metric M."""
        return 1.0 / (1.0 + (v_world.square() * self._metric_diag).sum(-1))

    def _log(
        self,
        done: torch.Tensor,
        success: torch.Tensor,
        fall: torch.Tensor,
        nan_reset: torch.Tensor,
        reward_cost: torch.Tensor,
        yardstick: torch.Tensor,
        cost_terms: dict[str, torch.Tensor],
        reward_terms: dict[str, torch.Tensor],
    ) -> dict[str, torch.Tensor]:
        """Scalar tensors for tensorboard; episode figures are averages over recently finished episodes."""
        per_episode = {
            "success": success.float(),
            "fall": fall.float(),
            "control_sq": self.episode_control_sq,
            "mech_power": self.episode_mech_energy_j,
        }
        self._episode_avg.update(done, per_episode)
        avg = self._episode_avg.averages()
        self._nan_resets += nan_reset.sum()
        log = {f"Cost/{k}": v.mean() for k, v in cost_terms.items()}
        log["Cost/total"] = reward_cost.mean()
        log["Cost/yardstick"] = yardstick.mean()
        log.update({f"Reward/{k}": v.mean() for k, v in reward_terms.items()})
        log["Episode/success_rate"] = avg["success"]
        log["Episode/fall_rate"] = avg["fall"]
        # ∫‖u‖² dt per episode is the energy App. K evaluates; ∫Σ|τ·q̇| dt (J) is what play.py's
        # energy_per_m integrates. Both are reported so the two yardsticks can be compared.
        log["Energy/control_sq"] = avg["control_sq"]
        log["Energy/mech_power"] = avg["mech_power"]
        log["Wind/active_fraction"] = self.wind_active.float().mean()
        log["Health/nan_resets"] = self._nan_resets.clone()
        log["Health/constraint_overflows"] = self.sim.constraint_overflows.clone()
        log["Health/contact_overflows"] = self.sim.contact_overflows.clone()
        return log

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
            self.gust_left_s = torch.where(starts & (self.gust_left_s <= 0.0), torch.full_like(self.gust_left_s, wind.gust_duration_s), self.gust_left_s)
            self.wind_active = self.gust_left_s > 0.0
        else:
            self.wind_active = torch.ones_like(self.wind_active)
        self.sim.xfrc_applied[:, self._torso_body, 0:3] = self.wind_active[:, None] * self._wind_slope

    def _uniform(self, lo: float, hi: float, shape: tuple[int, ...]) -> torch.Tensor:
        return lo + (hi - lo) * torch.rand(shape, device=self.device, generator=self.generator)

    def _reset_worlds(self, mask: torch.Tensor) -> None:
        """Gymnasium's reset for the worlds in ``mask`` [N]: qpos0 + U(−s, s), qvel noise, fresh draws."""
        n, task = self.num_envs, self.task
        s = task.reset_noise_scale
        nq, nv = self.sim.qpos.shape[1], self.sim.qvel.shape[1]
        qpos = self.sim.qpos0.expand(n, -1) + self._uniform(-s, s, (n, nq))
        if task.reset_qvel_noise == "normal":
            qvel = s * torch.randn((n, nv), device=self.device, generator=self.generator)
        else:
            qvel = self._uniform(-s, s, (n, nv))
        self.sim.reset_worlds(mask, qpos, qvel)
        self.sim.ctrl.masked_fill_(mask[:, None], 0.0)

        rc = task.randomization
        self.friction_scale = torch.where(mask, self._uniform(*rc.friction_range, (n,)), self.friction_scale)
        self.sim.geom_friction[:, :, 0] = self._friction0[None, :] * self.friction_scale[:, None]
        self.added_mass_kg = torch.where(mask, self._uniform(*rc.added_base_mass_kg, (n,)), self.added_mass_kg)
        self.sim.body_mass[:, self._torso_body] = self._torso_mass0 + self.added_mass_kg

        # A constant wind blows from the first step; gusts start calm.
        constant = task.wind.force_n > 0.0 and task.wind.gust_mean_interval_s <= 0.0
        self.wind_active = torch.where(mask, torch.full_like(self.wind_active, constant), self.wind_active)
        self.gust_left_s = torch.where(mask, torch.zeros_like(self.gust_left_s), self.gust_left_s)
        x = self.sim.qpos[:, self._rootx]
        self.start_xy = torch.where(mask[:, None], torch.stack([x, torch.zeros_like(x)], -1), self.start_xy)
        self.prev_goal_dist = torch.where(mask, self.goal[:, 0] - x, self.prev_goal_dist)
        self.episode_length_buf = torch.where(mask, torch.zeros_like(self.episode_length_buf), self.episode_length_buf)
        self.episode_control_sq = torch.where(mask, torch.zeros_like(self.episode_control_sq), self.episode_control_sq)
        self.episode_mech_energy_j = torch.where(mask, torch.zeros_like(self.episode_mech_energy_j), self.episode_mech_energy_j)
        self.actions = torch.where(mask[:, None], torch.zeros_like(self.actions), self.actions)

    # ------------------------------------------------------------------------------- helpers
    def set_rows(self, rows: torch.Tensor) -> None:
        """Evaluation hook of the legged env: the course has one row, so this only resets every world."""
        self.rows = rows.to(self.device).long().clamp(0, self.grid.num_rows - 1)
        self.reset()

    def robot_mass_kg(self) -> torch.Tensor:
        """Total robot mass per world [N], added torso mass included."""
        return self.total_mass_kg + self.added_mass_kg

    def state_dict(self) -> dict:
        """Everything a resumed run needs to continue these worlds bit for bit."""
        return episode_state(self, self.EPISODE_STATE)

    def load_state_dict(self, state: dict) -> None:
        """Continue from a :meth:`state_dict` of an env of the same task and world count (``InputError`` otherwise)."""
        load_episode_state(self, state, self.EPISODE_STATE)

    def curriculum_state(self) -> dict[str, torch.Tensor]:
        """Nothing to carry over: the planar course has no curriculum (kept for the checkpoint protocol)."""
        return {"rows": self.rows.clone()}

    def load_curriculum_state(self, state: dict[str, torch.Tensor]) -> None:
        """Accept what :meth:`curriculum_state` saved; there is only row 0."""
        self.rows = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
