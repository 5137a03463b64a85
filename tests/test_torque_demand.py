"""The torque-demand measurement that sets the over-torque threshold, on the real CPU env."""

from __future__ import annotations

import pytest

from legged_firl.errors import InputError
from legged_firl.eval.torque_demand import THRESHOLDS, measure_demand


def test_standing_demands_less_than_random_actions_and_restores_the_threshold(fresh_flat_env):
    env = fresh_flat_env
    saved = env.task.termination.max_torque_ratio
    env.task.termination.max_torque_ratio = 1.5
    try:
        zero = measure_demand(env, "zero", steps=20)
        noisy = measure_demand(env, "gaussian_1.0", steps=20)
        assert env.task.termination.max_torque_ratio == 1.5
    finally:
        env.task.termination.max_torque_ratio = saved
    # Holding the robot's weight takes a fraction of the 80 N·m limit; N(0, 1) actions saturate joints.
    assert 0.1 < zero.p50 < 0.8 and zero.max < 1.0 and zero.above[1.5] == 0.0
    assert noisy.p99 > 1.0 and noisy.max > zero.max
    assert set(noisy.above) == set(THRESHOLDS) and noisy.steps > 0


def test_unknown_source_names_the_allowed_ones(fresh_flat_env):
    with pytest.raises(InputError, match="source='jump'.*zero, gaussian_0.5, gaussian_1.0, trot"):
        measure_demand(fresh_flat_env, "jump", steps=1)
