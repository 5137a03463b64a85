"""mujoco-warp worlds: model composition, captured stepping, torch views, masked resets."""

from legged_firl.sim.compose import (
    BASE_SENSOR,
    FOOT_NORMAL_SENSOR_FMT,
    FOOT_SENSOR_FMT,
    TERRAIN_GEOM,
    THIGH_SENSOR_FMT,
    PhysicsConfig,
    add_heightfield,
    compose_model,
)
from legged_firl.sim.world import PER_WORLD_FIELDS, CompileReport, SimWorld, resolve_device

__all__ = [
    "BASE_SENSOR",
    "FOOT_NORMAL_SENSOR_FMT",
    "FOOT_SENSOR_FMT",
    "TERRAIN_GEOM",
    "THIGH_SENSOR_FMT",
    "PER_WORLD_FIELDS",
    "CompileReport",
    "PhysicsConfig",
    "SimWorld",
    "add_heightfield",
    "compose_model",
    "resolve_device",
]
