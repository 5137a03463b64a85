"""The paper's MuJoCo tasks as data: planar Hopper / Walker2d / HalfCheetah on a slope or in wind (App. L).

A task file with ``env = "planar"`` is validated into a :class:`PlanarTaskConfig`. The robots are
the standard MJCF models gymnasium ships (read from its installed package, never copied); which
file, which torso body and which foot geoms belong to a model name is the table
:data:`PLANAR_MODELS`. Everything a task varies (slope, horizon, goal, healthy limits, reward and
cost weights, wind) is a field here, with gymnasium's ``-v5`` values as the defaults a task file
restates.

Frames. The slope is made as App. L.1 makes it: gravity rotated by θ about the y axis,
``g = (−9.81 sin θ, 0, −9.81 cos θ)``, over the models' flat floor. The simulation frame is
therefore the *slope* frame (x along the surface, z normal to it); the physical frame, in which
gravity points down, is that frame rotated by θ about y. Heights and healthy ranges are measured
in the slope frame (height above the surface, as gymnasium's ``qpos[1]``); the cost sees velocities
in the physical frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from legged_firl.envs.task_base import TaskBase
from legged_firl.errors import ConfigError
from legged_firl.validation import check_interval, check_number

QVEL_NOISE_KINDS = ("uniform", "normal")
"""Allowed values of ``PlanarTaskConfig.reset_qvel_noise`` (gymnasium: Hopper/Walker2d uniform, HalfCheetah normal)."""


@dataclass(frozen=True)
class PlanarModel:
    """Where a planar robot lives in gymnasium's assets and which of its parts the env reads."""

    xml: str
    """File name under ``gymnasium/envs/mujoco/assets``."""
    torso_body: str
    """Body the wind acts on and whose slide/hinge joints are the root."""
    foot_geoms: tuple[str, ...]
    """Geoms whose contact force against the floor is the foot force (impact feature, play.py)."""
    nconmax: int
    """Contacts per world: two per capsule touching the floor, with room for a fallen robot."""
    njmax: int
    """Constraint rows per world: 4 per pyramidal condim-3 contact plus the joint limits."""
    floor_geom: str = "floor"


PLANAR_MODELS: dict[str, PlanarModel] = {
    # Hopper: 4 capsules that also collide with each other (contype = conaffinity = 1), 3 limits.
    "hopper": PlanarModel(xml="hopper.xml", torso_body="torso", foot_geoms=("foot_geom",), nconmax=24, njmax=96),
    # Walker2d v5 (the file with the left foot's friction fixed): 7 capsules, 6 limits.
    "walker2d": PlanarModel(
        xml="walker2d_v5.xml", torso_body="torso", foot_geoms=("foot_geom", "foot_left_geom"), nconmax=24, njmax=112
    ),
    # HalfCheetah: 8 capsules against the floor only (conaffinity 0), 6 limits.
    "half_cheetah": PlanarModel(
        xml="half_cheetah.xml", torso_body="torso", foot_geoms=("bfoot", "ffoot"), nconmax=24, njmax=112
    ),
}
"""Model name (a task's ``model`` key) -> what the env needs to know about its MJCF."""


@dataclass(kw_only=True)
class HealthyConfig:
    """Gymnasium's healthy-state limits; leaving them is a fall. ``None`` switches a check off.

    Hopper-v5: z in (0.7, inf), angle in (−0.2, 0.2), every entry of ``qpos[2:]`` and ``qvel`` in
    (−100, 100). Walker2d-v5: z in (0.8, 2.0), angle in (−1, 1). HalfCheetah-v5 has no healthy
    check; its tasks use the angle alone as a flip check.
    """

    z_range_m: list[float] | None = None
    """Range of the root z coordinate (gymnasium's ``qpos[1]``: torso height above the slope surface)."""
    angle_range_rad: list[float] | None = None
    """Range of the torso angle (the root hinge, gymnasium's ``qpos[2]``), measured from the slope
    normal as gymnasium measures it on its floor, and as the paper, which only rotated gravity, kept
    it. On the 12° slope gravity leans 0.21 rad from that normal, more than Hopper's ±0.2 band: a
    healthy hopper keeps its torso near the normal and its leg angled downhill of its centre of
    mass, and tipping back with the gravity is the fall App. L describes."""
    state_range: list[float] | None = None
    """Range of every entry of ``qpos[2:]`` and ``qvel`` (gymnasium's ``healthy_state_range``)."""

    def validate(self) -> None:
        """Ranges ordered."""
        check_interval("healthy.z_range_m", self.z_range_m)
        check_interval("healthy.angle_range_rad", self.angle_range_rad)
        check_interval("healthy.state_range", self.state_range)


@dataclass(kw_only=True)
class PlanarRewardConfig:
    """Per-step reward = progress + healthy − control + success − fall − cost_weight·cost·dt.

    ``progress`` is gymnasium's forward reward: the reduction of the distance to the goal line in
    this step divided by dt, i.e. the torso's velocity toward the goal (m/s) times ``progress_weight``.
    """

    progress_weight: float = 1.0
    """Per m/s toward the goal (gymnasium's ``forward_reward_weight``)."""
    healthy_reward: float = 1.0
    """Per step while healthy (gymnasium: 1 for Hopper and Walker2d, none for HalfCheetah)."""
    ctrl_cost_weight: float = 1e-3
    """Times ‖u‖² per step, u the applied (clipped) controls (gymnasium: 1e-3 Hopper/Walker2d, 0.1 HalfCheetah)."""
    success_bonus: float = 100.0
    """On reaching the goal line without a fall."""
    credit_healthy_on_success: bool = True
    """Also pay, on success, the healthy reward of the steps left in the horizon. Without it a
    per-step healthy reward makes loitering until the time-out worth more than reaching the goal."""
    fall_penalty: float = 100.0
    """The paper's failure penalty M, on leaving the healthy range."""
    cost_weight: float = 25.0
    """w in −w·c_t·dt, c_t the cost rate the algorithm asks for (isotropic, finsler or anf)."""

    def validate(self) -> None:
        """Every weight is a magnitude; signs are fixed by the reward formula."""
        for name in (
            "progress_weight",
            "healthy_reward",
            "ctrl_cost_weight",
            "success_bonus",
            "fall_penalty",
            "cost_weight",
        ):
            check_number(f"reward.{name}", getattr(self, name))


@dataclass(kw_only=True)
class WindConfig:
    """A force on the torso's centre of mass (App. L.2), written into ``xfrc_applied`` before every step.

    These models are planar: their root joints are slides along x and z and a hinge about y, so a
    force along y does no work on any joint and leaves the motion unchanged. The paper's lateral
    wind (+y, 50 N) is kept as written for fidelity and is a physical no-op here; a fore-aft
    (x) force is the wind that acts on a planar robot.
    """

    force_n: float = 0.0
    """Magnitude (N); 0 disables the wind."""
    direction: list[float] = field(default_factory=lambda: [0.0, 1.0, 0.0])
    """Direction in the physical frame (x along the course, z up against gravity); normalised on use."""
    gust_mean_interval_s: float = 0.0
    """0: the wind blows all the time. > 0: it blows in gusts; the calm before each lasts this long on
    average (a gust starts with probability dt / interval at each calm step)."""
    gust_duration_s: float = 1.0
    """How long each gust lasts (s)."""

    def validate(self) -> None:
        """Magnitudes non-negative, direction a non-zero 3-vector."""
        for name in ("force_n", "gust_mean_interval_s", "gust_duration_s"):
            check_number(f"wind.{name}", getattr(self, name))
        if len(self.direction) != 3 or not all(math.isfinite(v) for v in self.direction) or not any(self.direction):
            raise ConfigError(f"wind.direction={self.direction} is not allowed; must be 3 finite numbers, not all 0")
        if self.gust_mean_interval_s > 0 and self.gust_duration_s <= 0:
            raise ConfigError(f"wind.gust_duration_s={self.gust_duration_s} is not allowed with gusts; must be > 0")


@dataclass(kw_only=True)
class PlanarRandomizationConfig:
    """Per-episode draws, [low, high]; the defaults draw nothing (gymnasium's tasks have no randomisation).

    Field names match the legged tasks' so play.py's ``eval.friction_scale`` and
    ``eval.added_mass_kg`` perturbations (App. M: −20 % friction, +10 % torso mass) work here too.
    """

    friction_range: list[float] = field(default_factory=lambda: [1.0, 1.0])
    """Factor on every geom's sliding friction (the models' own frictions differ per geom)."""
    added_base_mass_kg: list[float] = field(default_factory=lambda: [0.0, 0.0])
    """Mass added to the torso (kg)."""

    def validate(self) -> None:
        """Ranges ordered; friction factor positive."""
        check_interval("randomization.friction_range", self.friction_range, strict=False)
        check_interval("randomization.added_base_mass_kg", self.added_base_mass_kg, strict=False)
        if not (
            math.isfinite(self.friction_range[0])
            and self.friction_range[0] > 0
            and math.isfinite(self.friction_range[1])
        ):
            raise ConfigError(
                f"randomization.friction_range={self.friction_range} is not allowed; factors must be finite and > 0"
            )
        if not all(math.isfinite(v) for v in self.added_base_mass_kg):
            raise ConfigError(
                f"randomization.added_base_mass_kg={self.added_base_mass_kg} is not allowed; must be finite"
            )


@dataclass(kw_only=True)
class PlanarTaskConfig(TaskBase):
    """A planar MuJoCo goal-distance task: model, slope, horizon, goal, healthy limits, reward, cost, wind."""

    env: str = "planar"
    model: str = "hopper"
    """One of :data:`PLANAR_MODELS`."""
    slope_deg: float = 0.0
    """θ: gravity rotated about y so that +x (toward the goal) is uphill for θ > 0."""
    episode_steps: int = 1000
    """Horizon in control steps (App. L.1: 1000; SlopedHopper-12°: 500)."""
    frame_skip: int = 4
    """Physics steps per control step (gymnasium: 4 for Hopper/Walker2d at 2 ms, 5 for HalfCheetah at 10 ms)."""
    goal_distance_m: float = 8.0
    """x of the goal line along the slope surface; crossing it healthy is a success."""
    reset_noise_scale: float = 5e-3
    """Gymnasium's ``reset_noise_scale``: qpos0 + U(−s, s), qvel + U(−s, s) or s·N(0, 1)."""
    reset_qvel_noise: str = "uniform"
    """Distribution of the initial velocity noise: ``uniform`` (Hopper, Walker2d) or ``normal`` (HalfCheetah)."""
    healthy: HealthyConfig = field(default_factory=HealthyConfig)
    reward: PlanarRewardConfig = field(default_factory=PlanarRewardConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    randomization: PlanarRandomizationConfig = field(default_factory=PlanarRandomizationConfig)

    def validate(self) -> None:
        """Top-level values."""
        if self.env != "planar":
            raise ConfigError(f"env={self.env!r} is not allowed for a planar task config; must be 'planar'")
        if self.model not in PLANAR_MODELS:
            raise ConfigError(f"model={self.model!r} is not allowed; allowed: {', '.join(PLANAR_MODELS)}")
        if not (math.isfinite(self.slope_deg) and -45.0 < self.slope_deg < 45.0):
            raise ConfigError(f"slope_deg={self.slope_deg} is not allowed; must be in (-45, 45)")
        for name in ("episode_steps", "frame_skip", "num_envs"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name}={getattr(self, name)} is not allowed; must be >= 1")
        if not (math.isfinite(self.goal_distance_m) and self.goal_distance_m > 0):
            raise ConfigError(f"goal_distance_m={self.goal_distance_m} is not allowed; must be a finite number > 0")
        check_number("reset_noise_scale", self.reset_noise_scale)
        if self.reset_qvel_noise not in QVEL_NOISE_KINDS:
            raise ConfigError(
                f"reset_qvel_noise={self.reset_qvel_noise!r} is not allowed; allowed: {', '.join(QVEL_NOISE_KINDS)}"
            )
