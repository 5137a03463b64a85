"""benchmark.py's table: the optional columns print a dash where a measurement was not asked for."""

from __future__ import annotations

from legged_firl.benchmark import table


def _row(**extra: object) -> dict:
    row = {
        "num_envs": 8192, "bare_physics_steps_per_s": 2.7e6, "bare_physics_from_env_state_steps_per_s": 1.5e6,
        "env_physics_steps_per_s": 1.9e6, "physics_ratio": 0.7, "physics_ratio_same_state": 1.24,
        "env_steps_per_s": 4.7e5, "env_steps_per_s_step_graph": None, "train_steps_per_s": 3.1e5,
        "train_steps_per_s_step_graph": None, "train_iteration_s": 0.637, "update_s": 0.134,
    }  # fmt: skip
    return {**row, **extra}


def test_the_update_graph_columns_show_their_figures_or_a_dash() -> None:
    report = {"task": "ramp_climb", "algo": "ppo", "device": "cuda", "device_name": "H100"}
    plain = table({**report, "results": [_row()]}).splitlines()
    graphed = table(
        {**report, "results": [_row(train_steps_per_s_update_graph=4.1e5, update_s_update_graph=0.051)]}
    ).splitlines()
    assert plain[1].split()[-6:] == ["train/s", "updgr", "upd", "s", "rollgr", "train/s"]
    assert plain[2].split()[-3:] == ["-", "-", "-"]
    assert graphed[2].split()[-3:] == ["410000", "0.051", "-"]
