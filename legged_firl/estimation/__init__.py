"""Terrain-normal estimation from footholds, contact normals or a height scan, feeding beta(x) of the Finsler cost."""

from legged_firl.estimation.geometry import angular_error_deg, uphill_and_slope
from legged_firl.estimation.normal_estimator import FOOT_MODES, EstimatorOutput, TerrainNormalEstimator
from legged_firl.estimation.scan_plane import (
    MAX_SCAN_POINTS,
    SCAN_MODE,
    ScanPlaneEstimator,
    scan_axis,
    scan_grid,
    scan_world_xy,
)

ESTIMATOR_MODES: tuple[str, ...] = (*FOOT_MODES, SCAN_MODE)
"""Allowed values of a task's ``estimator.mode``."""

__all__ = [
    "ESTIMATOR_MODES",
    "FOOT_MODES",
    "MAX_SCAN_POINTS",
    "SCAN_MODE",
    "EstimatorOutput",
    "ScanPlaneEstimator",
    "TerrainNormalEstimator",
    "angular_error_deg",
    "scan_axis",
    "scan_grid",
    "scan_world_xy",
    "uphill_and_slope",
]
