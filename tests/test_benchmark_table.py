"""benchmark.py's table: the optional columns print a dash where a measurement was not asked for."""

from __future__ import annotations

import pytest

from legged_firl.bench_table import table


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


def test_overflows_get_a_line_only_where_there_were_some() -> None:
    report = {"task": "ramp_climb", "algo": "ppo", "device": "cuda", "device_name": "H200"}
    clean = table({**report, "results": [_row(bare_overflow_worlds=[0, 0], env_constraint_overflows=0)]})
    assert "njmax" not in clean and len(clean.splitlines()) == 3
    over = table({**report, "results": [_row(bare_overflow_worlds=[0, 37], env_constraint_overflows=0)]})
    assert over.splitlines()[3] == (
        "8192 worlds, over njmax (rows dropped): bare physics 0 / 37 worlds (keyframe / env states), env 0 world-steps"
    )


def test_a_failed_setting_prints_failed_and_its_error() -> None:
    report = {"task": "ramp_climb", "algo": "ppo", "device": "cuda", "device_name": "H100"}
    row = _row(
        train_steps_per_s_update_graph=4.1e5,
        update_s_update_graph=0.051,
        errors={"rollout_graph": "AcceleratorError: CUDA error: operation not permitted when stream is capturing"},
    )
    lines = table({**report, "results": [row]}).splitlines()
    assert lines[2].split()[-3:] == ["410000", "0.051", "failed"]
    assert lines[3] == (
        "8192 worlds, rollout_graph failed: AcceleratorError: CUDA error: operation not permitted when stream is capturing"
    )


def test_a_failing_setting_leaves_the_other_figures_measured(monkeypatch) -> None:
    """The real ``flat`` env on the CPU, two world counts: the update graph's training raises (as a CUDA capture
    did on a card), and still every other figure is measured, the error is in the row, and each row reaches
    ``on_row`` as soon as it is done."""
    import legged_firl.benchmark as bench

    train = bench._train

    def failing(env, cfg, *args, **kwargs):
        if cfg["algorithm"].get("update_graph"):
            raise RuntimeError("CUDA error: operation not permitted when stream is capturing\nmore detail")
        return train(env, cfg, *args, **kwargs)

    monkeypatch.setattr(bench, "_train", failing)
    seen: list[int] = []
    report = bench.measure(
        bench.BenchRequest(
            task="flat",
            num_envs=[4, 6],
            steps=2,
            train_iterations=1,
            overrides=[],
            update_graph=True,
            profile_iteration=True,
        ),  # fmt: skip
        on_row=lambda row: seen.append(row["num_envs"]),
    )
    assert seen == [4, 6]
    for row in report["results"]:
        assert row["errors"] == {
            "update_graph": "RuntimeError: CUDA error: operation not permitted when stream is capturing",
            "profile_iteration": "not run: update_graph failed before it",  # a failed capture can break what follows
        }
        assert row["profile_iteration"] is None
        assert row["train_steps_per_s_update_graph"] is None and row["update_s_update_graph"] is None
        assert row["env_steps_per_s"] > 0 and row["train_steps_per_s"] > 0 and row["bare_physics_steps_per_s"] > 0
    assert "failed" in table(report).splitlines()[2]


def test_benchmark_py_writes_each_world_count_to_out_as_it_is_measured(tmp_path, monkeypatch) -> None:
    """A run cut off after its first world count (here: the second raises what nothing catches) still leaves
    that row in ``--out``, marked partial; ``--out`` is written whole, never half."""
    import json

    from conftest import run_main

    import legged_firl.benchmark as bench

    def measure(req, on_row=None):
        on_row(_row(num_envs=req.num_envs[0], errors={}))
        raise KeyboardInterrupt  # the machine taken back mid-run

    monkeypatch.setattr(bench, "measure", measure)
    out = tmp_path / "bench" / "b.json"
    with pytest.raises(KeyboardInterrupt):
        run_main("benchmark.py", "--num-envs", "64", "128", "--out", str(out))
    report = json.loads(out.read_text())
    assert report["partial"] is True and [r["num_envs"] for r in report["results"]] == [64]
    assert sorted(p.name for p in out.parent.iterdir()) == ["b.json"]  # no temporary file left


def test_a_planar_model_is_benchmarked_too() -> None:
    """The planar models take torques, not the quadruped's position targets: their bare physics starts from
    zero torque (it used to read the quadruped's rest pose and stop with an AttributeError), and the eager
    figure builds a planar env too (it used to build the quadruped's)."""
    import legged_firl.benchmark as bench

    report = bench.measure(
        bench.BenchRequest(task="sloped_hopper_12", num_envs=[4], steps=5, train_iterations=1, overrides=[], eager=True)
    )
    (row,) = report["results"]
    assert row["bare_physics_steps_per_s"] > 0 and row["env_steps_per_s"] > 0 and row["train_steps_per_s"] > 0
    assert row["bare_overflow_worlds"] == [0, 0] and row["errors"] == {}
    assert row["env_steps_per_s_eager"] > 0
