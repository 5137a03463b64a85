"""What the cost needs to know about each world at one control step."""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor


@dataclass
class CostInputs:
    """Per-world state features for the cost, all ``[N, ...]`` tensors on one device and dtype.

    ``normal``/``slope_rad``/``uphill_dir`` come from the terrain-normal estimator by default, or
    from the terrain's ground truth as an ablation; the cost does not care which.
    """

    v_world: Tensor
    """[N, 3] base linear velocity in the world frame (m/s)."""
    heading_world: Tensor
    """[N, 3] unit forward axis of the base in the world frame."""
    normal: Tensor
    """[N, 3] unit terrain normal, pointing up."""
    slope_rad: Tensor
    """[N] terrain slope angle theta (rad)."""
    uphill_dir: Tensor
    """[N, 3] unit direction of steepest ascent in the tangent plane; zero on flat ground."""
    friction: Tensor
    """[N] friction coefficient mu."""
    support_width_m: Tensor
    """[N] width of the support surface under the robot (m); small on a beam."""
    impact_n: Tensor
    """[N] maximum foot normal force over the control interval (N)."""
    yaw_rate: Tensor
    """[N] base yaw rate (rad/s)."""
