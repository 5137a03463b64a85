"""The cost-weight calibration: the weight it sets realises the declared share, in the env's own terms."""

from __future__ import annotations

import pytest
from conftest import run_main

from legged_firl.calibration import Calibration, measure_terms, toml_line


def test_calibrated_weight_realises_the_declared_share(fresh_flat_env) -> None:
    env = fresh_flat_env
    saved = env.task.reward.cost_weight
    try:
        progress, cost = measure_terms(env, steps=40, seed=0)
        assert progress > 0.0 and cost > 0.0
        weight = 0.25 * progress / (cost / saved)  # cost term is linear in w
        env.task.reward.cost_weight = weight
        env.reset()
        progress_after, cost_after = measure_terms(env, steps=40, seed=0)
        # Same actions, other env randomisation draws: the share lands near, not exactly on, 25 %.
        assert cost_after / progress_after == pytest.approx(0.25, rel=0.3)
        logged = env.step(env.last_actions * 0.0)[3]["log"]["Reward/cost_share"]
        assert float(logged) > 0.0
    finally:
        env.task.reward.cost_weight = saved


def test_toml_line_names_the_command_and_what_it_measured() -> None:
    cal = Calibration(
        task="ramp_climb", steps=200, num_envs=64, policy="untrained", progress_per_step=0.02,
        cost_per_step=0.04, cost_share=0.25, cost_weight=0.125, previous_cost_weight=0.05, previous_share=0.1,
    )  # fmt: skip
    line = toml_line(cal)
    assert line.startswith("cost_weight = 0.125  # 25% of progress: scripts/calibrate.py --task ramp_climb --steps 200")
    assert "0.02/step" in line and "0.04/step" in line


def test_cli_rejects_bad_input_in_one_line() -> None:
    result = run_main("calibrate.py", "--task", "nope")
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [result.stderr.strip()]
    assert "unknown task 'nope'" in result.stderr
    planar = run_main("calibrate.py", "--task", "sloped_hopper_12")
    assert planar.returncode == 2 and len(planar.stderr.strip().splitlines()) == 1
    assert "'sloped_hopper_12' is not allowed" in planar.stderr and "quadruped" in planar.stderr
