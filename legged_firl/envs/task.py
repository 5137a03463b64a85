"""Tasks as data: ``tasks/NAME.toml`` validated into a :class:`TaskConfig`, plus the registry.

The registry is a dict of name -> TOML path. It holds the files in this project's ``tasks/``
folder and any that installed packages declare under the entry-point group
``legged_firl.tasks`` (an entry point's value is ``"package.module:attr"`` where ``attr`` is the
path of a TOML file or of a folder of them), so a lab can ship its own tasks without forking.
"""

from __future__ import annotations

import copy
import importlib
import importlib.metadata
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from legged_firl.config import from_dict, load_toml, parse_value, set_path
from legged_firl.cost import CostConfig
from legged_firl.envs.task_base import TaskBase
from legged_firl.errors import ConfigError, LeggedFirlError
from legged_firl.estimation import ESTIMATOR_MODES, MAX_SCAN_POINTS, scan_axis
from legged_firl.paths import data_dir
from legged_firl.ranges import check_task_ranges
from legged_firl.sim import PhysicsConfig
from legged_firl.terrain import TerrainConfig
from legged_firl.validation import check_number, check_range

ENTRY_POINT_GROUP = "legged_firl.tasks"
_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")


def check_pair(name: str, value: object) -> None:
    """``value`` is two positive numbers (a size in m)."""
    if not (
        isinstance(value, (list, tuple))
        and len(value) == 2
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 for v in value)
    ):
        raise ConfigError(f"{name}={value!r} is not allowed; must be two positive numbers [length, width]")


def _check_nonneg(section: str, obj: object, names: tuple[str, ...]) -> None:
    for name in names:
        check_number(f"{section}.{name}", getattr(obj, name))


@dataclass(kw_only=True)
class TerminationConfig:
    """When an episode ends as a fall."""

    min_base_height_m: float = 0.25
    """Fall when the base is lower than this above the terrain under it."""
    max_tilt_deg: float = 60.0
    """Fall when |roll| or |pitch| exceeds this."""
    base_contact: bool = True
    thigh_contact: bool = True
    max_torque_ratio: float = 0.0
    """Over-torque fall when a joint's PD torque demand at the end of a control interval,
    ``strength·(kp·(target − q) − kd·q̇)``, exceeds this multiple of the actuator's effort limit
    (the applied torque is clipped at the limit; the demand says how hard the policy pushes
    past it). 0 turns the check off."""

    def validate(self) -> None:
        """Limits must be positive."""
        _check_nonneg("termination", self, ("min_base_height_m", "max_tilt_deg", "max_torque_ratio"))


@dataclass(kw_only=True)
class RewardConfig:
    """Reward = progress + success − fall − cost_weight·cost·dt − regularisers (+ annealed shaping).

    Regularisers (action rate, torque, joint acceleration, feet air time, orientation) are rates:
    their weights are per second and multiplied by the control interval, as in legged_gym.
    """

    progress: float = 2.0
    """Per metre of reduction of the xy distance to the goal, credited up to ``target_speed_mps``."""
    target_speed_mps: float = 0.8
    """Progress per control interval is capped at this speed × dt (0: no cap, potential-based
    progress). Without a cap, discounting makes the fastest approach the best one: every trained
    policy sprinted at the torque limit. ANYmal-C's real walking speeds are up to about 1 m/s."""
    success_bonus: float = 10.0
    fall_penalty: float = 10.0
    """The paper's failure penalty M."""
    cost_weight: float = 0.05
    """w in −w·c_t·dt, c_t the cost the algorithm asks for (isotropic, finsler or anf); the same w for
    every algorithm. Set by ``scripts/calibrate.py --task T`` so the Finsler cost term is
    ``cost_share`` of the progress term (:mod:`legged_firl.calibration`)."""
    cost_share: float = 0.25
    """Declared share of the cost term in the progress term that the calibration aims for (0.25 = 25 %)."""
    goal_heading_shaping: float = 1.0
    """Per m/s of base velocity toward the goal; annealed to 0 over ``shaping_anneal_steps``."""
    shaping_anneal_steps: int = 20_000_000
    """Env steps (summed over worlds) over which the shaping term decays linearly to 0."""
    action_rate: float = 0.01
    torque: float = 1e-5
    power: float = 5e-4
    """Per W of mechanical power Σ|τ·q̇| (a per-second rate, like the other regularisers)."""
    torque_limit: float = 5.0
    """Per unit of Σ_j max(0, |τ_j|/effort_limit − ``torque_limit_ratio``): keeps joints off saturation."""
    torque_limit_ratio: float = 0.8
    foot_force: float = 2.0
    """Per body weight of Σ_feet max(0, F_foot/(m·g) − ``foot_force_limit_bw``): hard impacts."""
    foot_force_limit_bw: float = 1.0
    orientation: float = 0.5
    """Penalty on the squared tilt of the base relative to the terrain normal."""
    joint_acc: float = 2.5e-7
    feet_air_time: float = 1.0
    """Reward for steps longer than ``air_time_target_s`` (legged_gym's term), only while moving."""
    air_time_target_s: float = 0.3
    alive: float = 0.0

    def validate(self) -> None:
        """Every weight is a magnitude; signs are fixed by the reward formula."""
        names = tuple(k for k, v in self.__dict__.items() if isinstance(v, float))
        _check_nonneg("reward", self, names)


@dataclass(kw_only=True)
class EstimatorConfig:
    """Terrain-normal estimator feeding β(x) to the cost."""

    mode: str = "footholds"
    """``footholds`` (least-squares plane of recent stance feet), ``contact_normal`` (mean contact
    normal of the stance feet) or ``scan_plane`` (least-squares plane of the height-scan points in
    ``scan_footprint_m``, with the scan's noise; exteroceptive)."""
    use_ground_truth: bool = False
    """Ablation: feed the cost the terrain's true normal instead of the estimate."""
    history: int = 8
    """Touchdowns stored for the plane fit (recency-weighted)."""
    kink_fit: bool = True
    """Refit on the newest ``recent`` footholds where the stored ones straddle a kink (below)."""
    recent: int = 4
    """Touchdowns of the fit used where the stored ones straddle a kink (about one per foot)."""
    plane_tol_m: float = 0.015
    """RMS distance of the stored footholds from their plane above which they straddle a kink: then
    the newest ``recent`` are fitted and that estimate replaces the old one unfiltered. Chosen by
    replaying the footholds of a trained PPO ramp_climb gait (0.95 m/s; 15° and 20° rows, 32 worlds
    × 500 steps) through the estimator: p95 error on the ramp's face (one plane under all feet and
    the base) 1.65° / 1.45°, against 6.5° / 7.7° for the plain fit over 8 footholds (the lag of the
    flat footholds left from before the ramp's foot); 0.01 m: 1.55° / 1.37° but p99 3.8° under
    tests/test_estimator.py's 1 cm foothold noise (0.015 m: 2.2°, as the plain fit); 0.02 m:
    1.88° / 1.51°. A walking policy's footholds on flat ground never straddle (0 of its updates);
    an untrained robot's flailing feet do, which is why ``flat`` turns ``kink_fit`` off."""
    smoothing: float = 0.5
    """Weight of the previous estimate in the exponential filter."""
    scan_footprint_m: list[float] = field(default_factory=lambda: [1.2, 0.8])
    """``scan_plane``: length and width (m, yaw frame, centred on the base) of the box whose scan points
    the plane is fitted to: a little more than where ANYmal-C's feet stand (0.8 m x 0.5 m), because
    with the scan's ±0.1 m noise a plane through the 45 points under the feet tilts by 6.9° at p95 and
    one through the 117 points of this box by about half that (tests/test_height_scan.py); the
    ``smoothing`` filter halves it again."""

    def validate(self) -> None:
        """Mode and filter settings."""
        if self.mode not in ESTIMATOR_MODES:
            raise ConfigError(f"estimator.mode={self.mode!r} is not allowed; allowed: {', '.join(ESTIMATOR_MODES)}")
        check_pair("estimator.scan_footprint_m", self.scan_footprint_m)
        if not 0.0 <= self.smoothing < 1.0:
            raise ConfigError(f"estimator.smoothing={self.smoothing} is not allowed; must be in [0, 1)")
        if self.history < 3:
            raise ConfigError(f"estimator.history={self.history} is not allowed; must be >= 3")
        if not 3 <= self.recent <= self.history:
            raise ConfigError(f"estimator.recent={self.recent} is not allowed; must be in [3, history={self.history}]")
        if not self.plane_tol_m > 0.0:
            raise ConfigError(f"estimator.plane_tol_m={self.plane_tol_m} is not allowed; must be > 0")


@dataclass(kw_only=True)
class ObservationsConfig:
    """What the actor observes besides proprioception, the goal and the estimated normal.

    ``height_scan`` adds a grid of terrain heights around the robot to the actor's observation, the
    same for every algorithm on the task (legged_gym's rough-terrain scan: 17 × 11 points on
    1.6 m × 1.0 m at 0.1 m, in the base's yaw frame, uniform noise of ±0.1 m). Each value is the
    base's height above the point minus 0.5 m, clipped to ±1 m and scaled by 5 (legged_gym's
    scaling). The heights are the terrain's ground truth at the points, so the scan costs a few
    gathers a step. The critic always sees its own coarser noise-free scan.
    """

    height_scan: bool = False
    scan_size_m: list[float] = field(default_factory=lambda: [1.6, 1.0])
    """Length (along the heading) and width of the grid (m)."""
    scan_spacing_m: float = 0.1
    scan_offset_m: list[float] = field(default_factory=lambda: [0.0, 0.0])
    """Centre of the grid relative to the base, (forward, left) in the yaw frame (m)."""
    scan_noise_m: float = 0.1
    """Half-width of the uniform noise on each height (m), times ``randomization.observation_noise``."""

    def validate(self) -> None:
        """A grid of at most :data:`MAX_SCAN_POINTS` points with positive size and spacing."""
        check_pair("observations.scan_size_m", self.scan_size_m)
        if not (isinstance(self.scan_spacing_m, (int, float)) and self.scan_spacing_m > 0):
            raise ConfigError(f"observations.scan_spacing_m={self.scan_spacing_m!r} is not allowed; must be > 0")
        if len(self.scan_offset_m) != 2:
            raise ConfigError(f"observations.scan_offset_m={self.scan_offset_m!r} is not allowed; must be [x, y]")
        check_number("observations.scan_noise_m", self.scan_noise_m)
        count = len(scan_axis(self.scan_size_m[0], self.scan_spacing_m)) * len(
            scan_axis(self.scan_size_m[1], self.scan_spacing_m)
        )
        if count > MAX_SCAN_POINTS:
            raise ConfigError(
                f"observations: a {self.scan_size_m} m scan at {self.scan_spacing_m} m has {count} points; "
                f"allowed: at most {MAX_SCAN_POINTS}"
            )


@dataclass(kw_only=True)
class RandomizationConfig:
    """Per-episode draws (CVaR needs real stochasticity). Ranges are [low, high]."""

    friction_range: list[float] = field(default_factory=lambda: [0.6, 1.25])
    added_base_mass_kg: list[float] = field(default_factory=lambda: [-2.0, 5.0])
    motor_strength_range: list[float] = field(default_factory=lambda: [0.9, 1.1])
    wind_force_n: list[float] = field(default_factory=lambda: [0.0, 20.0])
    """Magnitude of a lateral force on the base, constant over an episode, random side."""
    push_interval_s: float = 8.0
    push_velocity_mps: float = 0.5
    """Random planar base velocity kick of up to this magnitude every ``push_interval_s``."""
    observation_noise: float = 1.0
    """Scale of the per-channel uniform observation noise (0 disables)."""
    start_yaw_noise_rad: float = 0.3
    start_xy_noise_m: float = 0.3

    def validate(self) -> None:
        """Ranges ordered and physical."""
        check_range("randomization.friction_range", self.friction_range, lower=0.0)
        check_range("randomization.added_base_mass_kg", self.added_base_mass_kg)
        check_range("randomization.motor_strength_range", self.motor_strength_range, lower=0.0)
        check_range("randomization.wind_force_n", self.wind_force_n, lower=0.0)
        _check_nonneg(
            "randomization",
            self,
            ("push_interval_s", "push_velocity_mps", "observation_noise", "start_yaw_noise_rad", "start_xy_noise_m"),
        )


@dataclass(kw_only=True)
class CurriculumConfig:
    """Terrain rows as difficulty levels."""

    enabled: bool = True
    initial_max_row: int = 0
    """New worlds start on a random row in [0, initial_max_row]."""
    eval_row: int = -1
    """Row used by play.py by default (-1: the top row)."""
    demote_below_progress: float = 0.0
    """A time-out demotes its world one row when it covered less than this fraction of its start-goal
    distance (legged_gym demotes a robot that walked less than half of what its command asked);
    0 keeps the row on every time-out. Success promotes and a fall demotes either way (unless the two
    options below say otherwise)."""
    every_fall_demotes: bool = True
    """A fall demotes its world; false: a fall demotes only by the time-out's distance rule above
    (legged_gym's rule looks at the distance walked, not at how the episode ended)."""
    promote_above_progress: float = 1.0
    """An episode that ended without arriving but covered more than this fraction of its start-goal
    distance promotes its world as a success does (legged_gym: more than half its terrain's length);
    1 promotes on success only."""

    def validate(self) -> None:
        """The fractions are in [0, 1]."""
        for name in ("demote_below_progress", "promote_above_progress"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"curriculum.{name}={value!r} is not allowed; must be in [0, 1]")


@dataclass(kw_only=True)
class TaskConfig(TaskBase):
    """A goal-reaching locomotion task: robot, terrain, start/goal, terminations, reward, cost, randomisation."""

    env: str = "locomotion"
    robot: str = "anymal_c"
    episode_length_s: float = 20.0
    control_decimation: int = 4
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    termination: TerminationConfig = field(default_factory=TerminationConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    observations: ObservationsConfig = field(default_factory=ObservationsConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)

    def validate(self) -> None:
        """Top-level numbers."""
        if not self.episode_length_s > 0:
            raise ConfigError(f"episode_length_s={self.episode_length_s} is not allowed; must be > 0")
        if self.num_envs <= 0:
            raise ConfigError(f"num_envs={self.num_envs} is not allowed; must be > 0")
        if self.control_decimation < 1:
            raise ConfigError(f"control_decimation={self.control_decimation} is not allowed; must be >= 1")


def _entry_point_tasks() -> dict[str, Path]:
    found: dict[str, Path] = {}
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            target = ep.load()
        except Exception as err:  # a broken third-party package must not break our CLI
            raise ConfigError(f"task entry point {ep.name!r} ({ep.value}) failed to load: {err}") from None
        path = Path(str(target))
        files = sorted(path.glob("*.toml")) if path.is_dir() else [path]
        for file in files:
            found.setdefault(file.stem, file)
    return found


def task_registry() -> dict[str, Path]:
    """All known tasks: this project's ``tasks/*.toml`` and those of installed entry points."""
    registry = {p.stem: p for p in sorted(data_dir("tasks").glob("*.toml"))}
    for name, path in _entry_point_tasks().items():
        registry.setdefault(name, path)
    return registry


def list_tasks() -> list[str]:
    """Names of all known tasks, sorted."""
    return sorted(task_registry())


def split_overrides(pairs: list[str]) -> list[tuple[str, Any]]:
    """Parse ``key=value`` strings (``--set``) into (dotted key, value) pairs."""
    out = []
    for pair in pairs:
        key, sep, text = pair.partition("=")
        key = key.strip()
        if not sep or not key or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*", key):
            raise ConfigError(
                f"--set {pair!r} is not allowed; expected key=value with a dotted key like reward.progress=2"
            )
        out.append((key, parse_value(text.strip())))
    return out


COST_KIND_BY_ALGO_HINT = "firl, ppo_finsler: finsler; anf: anf; ppo, cvar_ppo, qr_ac, riemannian_ppo, qrl: isotropic"
"""Which reward cost each ``--algo`` charges (the algorithm, not the task, picks it)."""


def check_no_cost_kind(cost_section: dict[str, Any], where: str) -> None:
    """``cost.kind`` is the algorithm's choice: a task file or ``--set`` naming it is an error.

    Silently replacing a task's ``cost.kind`` by the algorithm's cost (as earlier versions did) made
    ``--set cost.kind=anf`` train with the isotropic cost under ``--algo ppo``.
    """
    if "kind" in cost_section:
        raise ConfigError(
            f"{where}: cost.kind={cost_section['kind']!r} is not allowed in a task; the algorithm picks the "
            f"reward cost ({COST_KIND_BY_ALGO_HINT}): choose --algo instead"
        )


def load_task(name: str, overrides: list[tuple[str, Any]] | None = None) -> Any:
    """Load task ``name`` with ``--set`` overrides applied, validated like the file itself."""
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise ConfigError(f"task name {name!r} is not allowed; known tasks: {', '.join(list_tasks())}")
    registry = task_registry()
    if name not in registry:
        raise ConfigError(f"unknown task {name!r}; known tasks: {', '.join(sorted(registry))}")
    data = load_toml(registry[name])
    # The name is the task's identity in checkpoints and run folders (runs/NAME/...): it must be the
    # registry name, never a path a task file could smuggle in.
    if data.setdefault("name", name) != name:
        raise ConfigError(
            f"task {name!r}: name = {data['name']!r} in {registry[name]} is not allowed; it must be {name!r}"
        )
    check_no_cost_kind(data.get("cost", {}), f"task {name!r}")
    return task_from_data(name, data, overrides)


def yardstick_cost(task: Any, overrides: list[tuple[str, Any]] | None = None) -> tuple[CostConfig, str]:
    """The cost every policy on ``task`` is scored by, and where it came from.

    It is the task file's own ``cost`` table (the registry's, as the code stands now), so a run
    trained with ``--set cost.eta=0`` is scored with the same ruler as the defaults' runs of an
    η sweep; ``overrides`` (evaluation-time ``cost.*`` pairs) change the ruler itself. A task no
    longer in the registry falls back to ``task.cost`` (the checkpoint's, overrides applied):
    source ``"checkpoint"`` instead of ``"task file"``.
    """
    if task.name not in task_registry():
        return task.cost, "checkpoint"
    pairs = [(key, value) for key, value in overrides or [] if key.startswith("cost.")]
    return load_task(task.name, pairs).cost, "task file"


def task_from_data(name: str, data: dict[str, Any], overrides: list[tuple[str, Any]] | None = None) -> Any:
    """Validate a task table (a task file's, or a checkpoint's resolved ``task_config``) with ``--set``
    overrides applied; ``algo.*`` keys go into its ``algo`` table. ``data`` is not modified."""
    data = copy.deepcopy(data)
    for key, value in overrides or []:
        check_no_cost_kind({key[len("cost.") :]: value} if key.startswith("cost.") else {}, "--set")
        if key.startswith("algo."):
            data.setdefault("algo", {})[key[len("algo.") :]] = value
        else:
            set_path(data, key, value)
    from legged_firl.envs.kinds import check_kind, config_class

    try:
        task: Any = from_dict(config_class(check_kind(data.get("env", "locomotion"))), data, "")
        check_task_ranges(task)
        return task
    except LeggedFirlError as err:
        raise ConfigError(f"task {name!r}: {err}") from None
