"""Robot recipes: which URDF, which names, which gains (``assets/NAME.toml``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from legged_firl.config import from_dict, load_toml
from legged_firl.errors import ConfigError
from legged_firl.paths import data_dir


@dataclass(kw_only=True)
class ActuatorConfig:
    """Joint-space PD position actuators."""

    kp: float = 80.0
    """Stiffness (N·m/rad)."""
    kd: float = 2.0
    """Damping (N·m·s/rad)."""
    effort_limit: float = 80.0
    """Torque limit (N·m); the actuator force range."""
    action_scale: float = 0.5
    """Policy action 1.0 moves the target this many radians away from the default pose."""


@dataclass(kw_only=True)
class RobotRecipe:
    """A legged robot built from an example-robot-data URDF."""

    name: str
    description_dir: str
    """Folder under example-robot-data's ``robots/`` (e.g. ``anymal_c_simple_description``)."""
    urdf: str
    """URDF path relative to ``description_dir``."""
    base_body: str = "base"
    legs: list[str] = field(default_factory=lambda: ["LF", "RF", "LH", "RH"])
    joint_suffixes: list[str] = field(default_factory=lambda: ["HAA", "HFE", "KFE"])
    foot_body_suffix: str = "SHANK"
    """The body (``{leg}_{suffix}``) that carries the foot sphere once fixed links are fused."""
    thigh_body_suffix: str = "THIGH"
    base_height_m: float = 0.6
    """Spawn height of the base above the ground."""
    actuator: ActuatorConfig = field(default_factory=ActuatorConfig)
    default_pose: dict[str, float] = field(default_factory=dict)
    """Standing joint angles: keys are joint names or suffixes (``HAA`` applies to every leg)."""

    @property
    def joint_names(self) -> list[str]:
        """Actuated joints in policy order: legs outer, joints inner (``LF_HAA, LF_HFE, ...``)."""
        return [f"{leg}_{suffix}" for leg in self.legs for suffix in self.joint_suffixes]

    def default_angle(self, joint: str) -> float:
        """Standing angle of ``joint``: its own entry, else its suffix's entry, else 0."""
        if joint in self.default_pose:
            return self.default_pose[joint]
        return self.default_pose.get(joint.split("_", 1)[-1], 0.0)


def load_robot_recipe(name: str) -> RobotRecipe:
    """Read ``assets/NAME.toml``; an unknown robot raises ``ConfigError`` naming the known ones."""
    folder = data_dir("assets")
    known = sorted(p.stem for p in folder.glob("*.toml"))
    if name not in known:
        raise ConfigError(f"unknown robot {name!r}; known robots: {', '.join(known)}")
    return from_dict(RobotRecipe, load_toml(folder / f"{name}.toml"), f"assets/{name}.toml")
