"""What one evaluation episode logged: :class:`EpisodeRecord`, validated on construction.

The metrics computed from it are defined in :mod:`legged_firl.eval.metrics`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from legged_firl.envs.terms import FALL_REASONS
from legged_firl.errors import InputError

OUTCOMES: tuple[str, ...] = ("success", "fall", "timeout")
"""Allowed values of :attr:`EpisodeRecord.outcome`."""


@dataclass
class EpisodeRecord:
    """What one evaluation episode logged, per control step ``t = 0 … T−1``.

    Arrays are converted to ``float64`` and checked on construction: shapes must agree and every
    value must be finite, otherwise :class:`~legged_firl.errors.InputError` names the field.
    """

    dt: float
    """Control step (s)."""
    torque: np.ndarray
    """``[T, J]`` joint torques (N·m)."""
    joint_vel: np.ndarray
    """``[T, J]`` joint velocities (rad/s)."""
    base_pos: np.ndarray
    """``[T, 3]`` base position in the world frame (m)."""
    roll: np.ndarray
    """``[T]`` base roll (rad)."""
    pitch: np.ndarray
    """``[T]`` base pitch (rad)."""
    foot_force: np.ndarray
    """``[T, F]`` foot normal contact forces (N)."""
    cost: np.ndarray
    """``[T]`` cost charged for each step, already integrated over the step; ``J = Σ_t cost[t]``."""
    estimator_error_deg: np.ndarray
    """``[T]`` angle between the estimated and the true terrain normal (deg)."""
    start_goal_distance_m: float
    """Distance from the base to the goal at the start of the episode (m)."""
    final_goal_distance_m: float
    """Distance from the base to the goal at the end of the episode (m)."""
    outcome: str
    """One of :data:`OUTCOMES`."""
    fall_reason: str | None
    """One of :data:`FALL_REASONS` when ``outcome == "fall"``, else ``None``."""
    mass_kg: float
    """Robot mass in this episode, added base mass included (kg)."""
    gravity: float = 9.81
    """Magnitude of gravity (m/s²)."""
    effort_limit_nm: float | None = None
    """Joint effort limit (N·m), for ``torque_saturation``; ``None`` where the robot has none."""
    lateral: np.ndarray | None = None
    """``[T]`` lateral coordinate in the tile frame (m), for the visitation heatmap."""
    progress: np.ndarray | None = None
    """``[T]`` coordinate along the tile's start→goal axis (m), for the visitation heatmap."""
    cost_estimated_normal: np.ndarray | None = None
    """``[T]`` like ``cost`` but with the estimator's terrain normal; None where not recorded."""
    estimator_one_plane: np.ndarray | None = None
    """``[T]`` bool: the terrain under all feet and the base was one plane; None where not recorded."""
    true_slope_deg: np.ndarray | None = None
    """``[T]`` the terrain's true slope under the base (deg); given with ``estimator_one_plane``."""
    foot_lateral: np.ndarray | None = None
    """``[T, F]`` each foot's lateral coordinate from the start→goal line (m; legs in the robot's order, for
    a quadruped LF, RF, LH, RH); None where not recorded."""
    foot_contact: np.ndarray | None = None
    """``[T, F]`` bool: the foot touches the terrain; given with ``foot_lateral``."""

    def __post_init__(self) -> None:
        for name in ("dt", "start_goal_distance_m", "final_goal_distance_m", "mass_kg", "gravity"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) or not math.isfinite(value):
                raise InputError(f"EpisodeRecord.{name}: {value!r} is not a finite number")
            setattr(self, name, float(value))
        for name in ("dt", "mass_kg", "gravity"):
            if getattr(self, name) <= 0.0:
                raise InputError(f"EpisodeRecord.{name}: {getattr(self, name)!r} must be > 0")
        self.torque = _array(self.torque, "torque", 2)
        steps, joints = self.torque.shape
        if steps < 1 or joints < 1:
            raise InputError(f"EpisodeRecord.torque: shape {self.torque.shape} needs at least one step and one joint")
        self.joint_vel = _array(self.joint_vel, "joint_vel", 2, (steps, joints))
        self.base_pos = _array(self.base_pos, "base_pos", 2, (steps, 3))
        self.roll = _array(self.roll, "roll", 1, (steps,))
        self.pitch = _array(self.pitch, "pitch", 1, (steps,))
        self.foot_force = _array(self.foot_force, "foot_force", 2)
        if self.foot_force.shape[0] != steps or self.foot_force.shape[1] < 1:
            raise InputError(f"EpisodeRecord.foot_force: shape {self.foot_force.shape}, expected [{steps}, F≥1]")
        self.cost = _array(self.cost, "cost", 1, (steps,))
        self.estimator_error_deg = _array(self.estimator_error_deg, "estimator_error_deg", 1, (steps,))
        if self.cost_estimated_normal is not None:
            self.cost_estimated_normal = _array(self.cost_estimated_normal, "cost_estimated_normal", 1, (steps,))
        if (self.estimator_one_plane is None) != (self.true_slope_deg is None):
            raise InputError("EpisodeRecord.estimator_one_plane and .true_slope_deg: give both or neither")
        if self.estimator_one_plane is not None:
            self.estimator_one_plane = _array(self.estimator_one_plane, "estimator_one_plane", 1, (steps,)).astype(bool)
            self.true_slope_deg = _array(self.true_slope_deg, "true_slope_deg", 1, (steps,))
        if (self.lateral is None) != (self.progress is None):
            raise InputError("EpisodeRecord.lateral and .progress: give both (tile-frame coordinates) or neither")
        if self.lateral is not None:
            self.lateral = _array(self.lateral, "lateral", 1, (steps,))
            self.progress = _array(self.progress, "progress", 1, (steps,))
        if (self.foot_lateral is None) != (self.foot_contact is None):
            raise InputError("EpisodeRecord.foot_lateral and .foot_contact: give both or neither")
        if self.foot_lateral is not None:
            self.foot_lateral = _array(self.foot_lateral, "foot_lateral", 2)
            if self.foot_lateral.shape[0] != steps:
                raise InputError(
                    f"EpisodeRecord.foot_lateral: shape {list(self.foot_lateral.shape)}, expected [{steps}, F]"
                )
            self.foot_contact = _array(self.foot_contact, "foot_contact", 2, self.foot_lateral.shape).astype(bool)
        if self.outcome not in OUTCOMES:
            raise InputError(f"EpisodeRecord.outcome: {self.outcome!r} is not allowed; allowed: {', '.join(OUTCOMES)}")
        if self.outcome == "fall" and self.fall_reason not in FALL_REASONS:
            raise InputError(
                f"EpisodeRecord.fall_reason: {self.fall_reason!r} for a fall; allowed: {', '.join(FALL_REASONS)}"
            )
        if self.outcome != "fall" and self.fall_reason is not None:
            raise InputError(
                f"EpisodeRecord.fall_reason: {self.fall_reason!r} given for outcome {self.outcome!r}; use None"
            )

    @property
    def steps(self) -> int:
        """Number of control steps ``T``."""
        return int(self.torque.shape[0])


def _array(value: Any, name: str, ndim: int, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Return ``value`` as a finite float64 array of ``ndim`` dimensions (and ``shape`` if given)."""
    array = np.asarray(value, dtype=np.float64)
    if array.ndim != ndim or (shape is not None and array.shape != shape):
        expected = f"[{', '.join(map(str, shape))}]" if shape is not None else f"{ndim}-D"
        raise InputError(f"EpisodeRecord.{name}: shape {list(array.shape)}, expected {expected}")
    if not np.all(np.isfinite(array)):
        raise InputError(f"EpisodeRecord.{name}: contains NaN or infinity")
    return array
