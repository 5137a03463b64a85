"""The terrain-normal estimator on real mujoco-warp contacts (scripted trot in place on a ramp)."""

from __future__ import annotations

import pytest

from legged_firl.envs.locomotion_env import LocomotionEnv
from legged_firl.envs.task import load_task, split_overrides
from legged_firl.eval.estimator_walk import SPOTS, measure_estimator


@pytest.mark.slow
def test_estimator_tracks_a_gentle_ramp_from_real_footholds():
    task = load_task("ramp_climb", split_overrides(["terrain.num_rows=2", "terrain.num_cols=1"]))
    env = LocomotionEnv(task, num_envs=8, device="cpu", seed=0)
    results = {r.row: r for r in measure_estimator(env, SPOTS["ramp_climb"], seconds=4.0)}
    gentle = results[0]  # 5° ramp face
    assert gentle.difficulty == 5.0 and gentle.samples > 100
    # Measured 0.30° mean / 0.57° p95 with 20 worlds over 6 s (README); a broken fit or a wrong
    # sign of the uphill direction is off by degrees.
    assert gentle.p95_deg < 2.0, gentle
    # On the 5° face most samples have all four feet and the base on the ramp plane; the subset
    # excludes samples whose footholds straddle the ramp's foot, so it is never larger.
    assert 0 < gentle.uniform_samples <= gentle.samples and gentle.uniform_p95_deg < 2.0, gentle
