"""Robots: example-robot-data URDFs turned into MuJoCo specs (recipes in ``assets/``)."""

from legged_firl.robots.recipe import ActuatorConfig, RobotRecipe, load_robot_recipe
from legged_firl.robots.urdf_to_spec import (
    BASE_GEOM,
    FOOT_GEOM_FMT,
    SHANK_GEOM_FMT,
    THIGH_GEOM_FMT,
    build_robot_spec,
    robot_data_dir,
)

__all__ = [
    "ActuatorConfig",
    "RobotRecipe",
    "load_robot_recipe",
    "build_robot_spec",
    "robot_data_dir",
    "BASE_GEOM",
    "FOOT_GEOM_FMT",
    "SHANK_GEOM_FMT",
    "THIGH_GEOM_FMT",
]
