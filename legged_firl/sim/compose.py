"""Compose a robot and a terrain heightfield into one MuJoCo model with the sensors the env reads."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from legged_firl.robots import BASE_GEOM, FOOT_GEOM_FMT, THIGH_GEOM_FMT, RobotRecipe

TERRAIN_GEOM = "terrain"
TERRAIN_CONTACTS = ("all", "feet_shanks")
"""Which robot geoms collide with the terrain: every collision geom, or the feet and shanks only (the base
and thighs then touch the ground by geometry, for the fall rule: ``legged_firl.envs.body_contact``)."""
FOOT_SENSOR_FMT = "{leg}_foot_contact"
FOOT_NORMAL_SENSOR_FMT = "{leg}_foot_normal"
BASE_SENSOR = "base_contact"
THIGH_SENSOR_FMT = "{leg}_thigh_contact"


@dataclass(kw_only=True)
class PhysicsConfig:
    """Solver settings shared by every world."""

    timestep_s: float = 0.005
    iterations: int = 10
    ls_iterations: int = 20
    friction: float = 1.0
    """Terrain sliding friction (feet take the max of their own and this; randomisation scales it)."""
    nconmax: int = 16
    """Contacts allocated per world (mujoco-warp pools them over all worlds)."""
    njmax: int = 128
    """Constraint rows allocated per world; a world needing more loses the rest for that step
    (counted as ``Health/constraint_overflows``)."""
    terrain_contacts: str = "all"
    """One of :data:`TERRAIN_CONTACTS`."""

    def validate(self) -> None:
        """Reject non-positive step sizes or iteration counts."""
        from legged_firl.errors import ConfigError

        if not self.timestep_s > 0:
            raise ConfigError(f"physics.timestep_s={self.timestep_s} is not allowed; must be > 0")
        if self.iterations < 1 or self.ls_iterations < 1:
            raise ConfigError("physics.iterations and physics.ls_iterations must be >= 1")
        if self.terrain_contacts not in TERRAIN_CONTACTS:
            raise ConfigError(
                f"physics.terrain_contacts={self.terrain_contacts!r} is not allowed; one of {', '.join(TERRAIN_CONTACTS)}"
            )
        for key in ("nconmax", "njmax"):
            value = getattr(self, key)
            if not (isinstance(value, int) and value >= 1):
                raise ConfigError(f"physics.{key}={value!r} is not allowed; must be an integer >= 1")


def add_heightfield(
    spec: mujoco.MjSpec, heights_m: np.ndarray, resolution_m: float, origin_xy: tuple[float, float], friction: float
) -> None:
    """Add ``heights_m`` ([ny, nx], row = y) as the terrain heightfield geom of ``spec`` (level ground: a plane).

    MuJoCo stores heightfield samples normalised to [0, 1] and scales them by ``size[2]``; the
    geom is placed at the minimum height so that world heights come out unchanged. Samples are
    vertices: ``nx`` samples span ``(nx - 1) * resolution_m``.
    """
    heights = np.asarray(heights_m, dtype=np.float64)
    ny, nx = heights.shape
    h_min, h_max = float(heights.min()), float(heights.max())
    z_range = max(h_max - h_min, 1e-3)
    half_x = 0.5 * (nx - 1) * resolution_m
    half_y = 0.5 * (ny - 1) * resolution_m
    if h_max == h_min:
        # Level ground is a plane: a plane contact is far cheaper than a heightfield one (on an H100 the
        # bare robot stepped 5.83M times/s on a plane vs 3.72M on a 128² heightfield at 8192 worlds).
        geom = spec.worldbody.add_geom(
            name=TERRAIN_GEOM,
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[half_x, half_y, 0.1],
            pos=[origin_xy[0] + half_x, origin_xy[1] + half_y, h_min],
        )
        geom.contype = 0
        geom.conaffinity = 1
        geom.friction = [friction, 0.005, 0.0001]
        return
    spec.add_hfield(
        name=TERRAIN_GEOM,
        size=[half_x, half_y, z_range, 1.0],
        nrow=ny,
        ncol=nx,
        userdata=((heights - h_min) / z_range).ravel().tolist(),
    )
    geom = spec.worldbody.add_geom(
        name=TERRAIN_GEOM,
        type=mujoco.mjtGeom.mjGEOM_HFIELD,
        hfieldname=TERRAIN_GEOM,
        pos=[origin_xy[0] + half_x, origin_xy[1] + half_y, h_min],
    )
    geom.contype = 0
    geom.conaffinity = 1
    geom.friction = [friction, 0.005, 0.0001]


def add_contact_sensors(spec: mujoco.MjSpec, recipe: RobotRecipe) -> None:
    """Per-foot net contact force against the terrain, and touch flags for base and thighs."""
    # intprm = (data fields, reduce, num): found|force with netforce, or found with mindist.
    found_force, netforce = 1 | 2, 3
    found, mindist, normal = 1, 1, 32
    for leg in recipe.legs:
        spec.add_sensor(
            name=FOOT_SENSOR_FMT.format(leg=leg),
            type=mujoco.mjtSensor.mjSENS_CONTACT,
            objtype=mujoco.mjtObj.mjOBJ_GEOM,
            objname=FOOT_GEOM_FMT.format(leg=leg),
            reftype=mujoco.mjtObj.mjOBJ_GEOM,
            refname=TERRAIN_GEOM,
            intprm=[found_force, netforce, 1],
        )
        # The deepest contact's normal, for the estimator's contact-normal mode.
        spec.add_sensor(
            name=FOOT_NORMAL_SENSOR_FMT.format(leg=leg),
            type=mujoco.mjtSensor.mjSENS_CONTACT,
            objtype=mujoco.mjtObj.mjOBJ_GEOM,
            objname=FOOT_GEOM_FMT.format(leg=leg),
            reftype=mujoco.mjtObj.mjOBJ_GEOM,
            refname=TERRAIN_GEOM,
            intprm=[normal, mindist, 1],
        )
    spec.add_sensor(
        name=BASE_SENSOR,
        type=mujoco.mjtSensor.mjSENS_CONTACT,
        objtype=mujoco.mjtObj.mjOBJ_GEOM,
        objname=BASE_GEOM,
        reftype=mujoco.mjtObj.mjOBJ_GEOM,
        refname=TERRAIN_GEOM,
        intprm=[found, mindist, 1],
    )
    for leg in recipe.legs:
        spec.add_sensor(
            name=THIGH_SENSOR_FMT.format(leg=leg),
            type=mujoco.mjtSensor.mjSENS_CONTACT,
            objtype=mujoco.mjtObj.mjOBJ_GEOM,
            objname=THIGH_GEOM_FMT.format(leg=leg),
            reftype=mujoco.mjtObj.mjOBJ_GEOM,
            refname=TERRAIN_GEOM,
            intprm=[found, mindist, 1],
        )


def compose_model(
    robot_spec: mujoco.MjSpec,
    recipe: RobotRecipe,
    heights_m: np.ndarray,
    resolution_m: float,
    origin_xy: tuple[float, float],
    physics: PhysicsConfig,
) -> mujoco.MjModel:
    """Compile robot + heightfield + contact sensors into one ``MjModel``."""
    if physics.terrain_contacts == "feet_shanks":
        for name in [BASE_GEOM, *(THIGH_GEOM_FMT.format(leg=leg) for leg in recipe.legs)]:
            robot_spec.geom(name).contype = 0
    add_heightfield(robot_spec, heights_m, resolution_m, origin_xy, physics.friction)
    add_contact_sensors(robot_spec, recipe)
    robot_spec.option.timestep = physics.timestep_s
    robot_spec.option.iterations = physics.iterations
    robot_spec.option.ls_iterations = physics.ls_iterations
    return robot_spec.compile()
