"""scripts/main_job.py: the main job over seeds, end to end at a tiny size (in-process, real training and play)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import run_main


@pytest.mark.slow  # two 1-iteration trainings and two evaluations: about a minute on 2 cores
def test_two_seeds_are_trained_evaluated_and_tabulated(tmp_path: Path, monkeypatch):
    from legged_firl.main_job import COLUMNS, MainJobRequest, run_main_job
    from legged_firl.rl.runner import FirlRunner

    monkeypatch.setattr(FirlRunner, "export_policy_to_onnx", lambda *a, **k: None)  # the slow part of an export
    ticks = iter([0.0, 12.0, 100.0, 130.0])  # training takes 12 s for seed 3 and 30 s for seed 5
    out = tmp_path / "job"
    req = MainJobRequest(seeds=[3, 5], iterations=1, episodes=4, num_envs=8, out=str(out), clock=lambda: next(ticks))
    report = run_main_job(req)

    rows = report["seeds"]
    assert [row["seed"] for row in rows] == [3, 5]
    assert [row["train_wall_s"] for row in rows] == [12.0, 30.0]
    for row in rows:
        assert row["episodes"] == 4 and row["iterations"] == 1
        assert row["success_rate"] + row["timeout_rate"] + row["fall_rate"] == pytest.approx(1.0)
        assert Path(row["checkpoint"]).name == "model_0.pt"
        metrics = json.loads((out / f"seed{row['seed']}" / "eval" / "metrics.json").read_text())
        assert metrics["success_rate"] == row["success_rate"] and metrics["run"]["seed"] == row["seed"]
    summary = report["summary"]
    assert summary["worst"]["train_wall_s"] == 30.0 and summary["median"]["train_wall_s"] == 21.0
    assert summary["worst"]["success_rate"] == min(row["success_rate"] for row in rows)
    assert summary["worst"]["timeout_rate"] == max(row["timeout_rate"] for row in rows)
    assert set(summary["median"]) == set(COLUMNS)
    machine = report["machine"]
    assert machine["cores"] >= 1 and machine["torch_threads"] >= 1 and machine["cpu"]

    assert json.loads((out / "main_job.json").read_text()) == report
    table = (out / "main_job.md").read_text()
    assert "| 3 |" in table and "| 5 |" in table and "| median |" in table and "| worst |" in table
    assert f"{machine['torch_threads']} threads" in table and machine["cpu"] in table

    # A second call finds both seeds done and only rewrites the table (no clock reading: no training).
    assert run_main_job(req)["seeds"] == rows
    changed = MainJobRequest(seeds=[3], iterations=2, episodes=4, num_envs=8, out=str(out))
    from legged_firl.errors import InputError

    with pytest.raises(InputError, match="holds seed 3 with 1 iterations"):
        run_main_job(changed)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--seeds", "1", "1"], "a seed is repeated"),
        (["--seeds", "-1"], "--seeds"),
        (["--iterations", "0"], "--iterations"),
        (["--episodes", "0"], "--episodes"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args: list[str], message: str, tmp_path: Path):
    proc = run_main("main_job.py", *args, "--out", str(tmp_path / "job"))
    assert proc.returncode == 2 and message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "job").exists()
