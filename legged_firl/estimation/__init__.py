"""Terrain-normal estimation from footholds or contact normals, feeding beta(x) of the Finsler cost."""

from legged_firl.estimation.geometry import angular_error_deg, uphill_and_slope
from legged_firl.estimation.normal_estimator import ESTIMATOR_MODES, EstimatorOutput, TerrainNormalEstimator

__all__ = ["ESTIMATOR_MODES", "EstimatorOutput", "TerrainNormalEstimator", "angular_error_deg", "uphill_and_slope"]
