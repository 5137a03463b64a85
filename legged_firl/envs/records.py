"""What a step hands evaluation and the env's own bookkeeping: :class:`StepRecord`, :class:`StepOutcome`,
:class:`CourseMap` (dataclasses of tensors and arrays; :mod:`legged_firl.envs.base` re-exports them)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class StepRecord:
    """What happened in the last step, for evaluation (play.py); all [N, ...] tensors on the device."""

    torque: torch.Tensor  # [N, J]
    joint_vel: torch.Tensor  # [N, J]
    base_pos: torch.Tensor  # [N, 3]
    roll_pitch_yaw: torch.Tensor  # [N, 3]
    foot_force: torch.Tensor  # [N, F]
    yardstick_cost: torch.Tensor  # [N] Finsler cost of the step with the TRUE terrain normal
    estimator_error_deg: torch.Tensor  # [N]
    goal_distance: torch.Tensor  # [N]
    done: torch.Tensor  # [N] bool
    success: torch.Tensor  # [N] bool
    fall: torch.Tensor  # [N] bool
    time_out: torch.Tensor  # [N] bool
    fall_reason: torch.Tensor  # [N] long, index into FALL_REASONS (-1: none)
    control_sq: torch.Tensor | None = None
    """[N] ‖u‖²·dt of the step (the App. K energy of torque-controlled models); None where not defined."""
    yardstick_cost_estimated_normal: torch.Tensor | None = None
    """[N] the yardstick with the estimator's normal instead of the true one (``yardstick_cost``);
    None where the cost sees the true slope anyway (planar tasks)."""
    estimator_one_plane: torch.Tensor | None = None
    """[N] bool: the terrain under all feet and the base is one plane (the estimator's error there is
    the fit's own, not a foothold straddling a kink); only while ``records_estimator_support``."""
    true_slope_deg: torch.Tensor | None = None
    """[N] the terrain's true slope under the base (deg); only while ``records_estimator_support``."""
    foot_xy: torch.Tensor | None = None
    """[N, F, 2] each foot's horizontal position (world frame); legged models, while ``records_estimator_support``."""
    foot_contact: torch.Tensor | None = None
    """[N, F] bool: the foot touches the terrain; given with ``foot_xy``."""


@dataclass
class StepOutcome:
    """How each world's step ended, [N] tensors."""

    goal_dist: torch.Tensor
    """Distance to the goal after the step (signed for a goal line: negative past it)."""
    success: torch.Tensor
    fall: torch.Tensor
    fall_reason: torch.Tensor
    """Index into FALL_REASONS where ``fall``, else -1."""
    time_out: torch.Tensor
    healthy: torch.Tensor
    """Finite state; an unhealthy world is reset without reward or bootstrap."""
    done: torch.Tensor


@dataclass(frozen=True)
class CourseMap:
    """What evaluation plots draw under the trajectories of a row."""

    heights_m: np.ndarray  # [ny, nx]
    extent: tuple[float, float, float, float]
    """(x0, x1, y0, y1) of the height map (m)."""
    goal_xy: tuple[float, float]
