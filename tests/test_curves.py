"""scripts/curves.py: training curves of train.py runs against env steps, grouped by label."""

from __future__ import annotations

import csv
import importlib.util
import json
from pathlib import Path

import pytest
from torch.utils.tensorboard import SummaryWriter

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("curves_cli", ROOT / "scripts" / "curves.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run(path: Path, num_envs: int, successes: list[float]) -> Path:
    """A run directory as train.py leaves it: config.json's run section and a real event file."""
    path.mkdir(parents=True)
    config = {"run": {"num_envs": num_envs, "train_cfg": {"num_steps_per_env": 24}}}
    (path / "config.json").write_text(json.dumps(config))
    writer = SummaryWriter(log_dir=str(path))
    for it, value in enumerate(successes):
        writer.add_scalar("Episode/success_rate", value, it)
        writer.add_scalar("Train/mean_reward", 10 * value, it)
    writer.close()
    return path


def test_runs_are_drawn_against_env_steps_and_grouped_by_label(tmp_path: Path, capsys) -> None:
    a = _run(tmp_path / "a", 8, [0.0, 0.5, 1.0])
    b = _run(tmp_path / "b", 8, [0.0, 0.25, 0.5])
    c = _run(tmp_path / "c", 16, [0.0, 1.0])
    out = tmp_path / "fig" / "curves.png"
    args = [str(a), str(b), str(c), "--labels", "x,x,y", "--out", str(out)]
    assert _script().main(args) == 0
    assert out.stat().st_size > 1000 and "wrote" in capsys.readouterr().out
    rows = list(csv.DictReader(open(out.with_suffix(".csv"))))
    assert [(r["label"], r["run"], r["env_steps"]) for r in rows] == [
        ("x", "0", "192"), ("x", "0", "384"), ("x", "0", "576"),
        ("x", "1", "192"), ("x", "1", "384"), ("x", "1", "576"),
        ("y", "0", "384"), ("y", "0", "768"),
    ]  # fmt: skip
    assert [float(r["Episode/success_rate"]) for r in rows[3:6]] == [0.0, 0.25, 0.5]
    assert float(rows[-1]["Train/mean_reward"]) == 10.0


def test_a_directory_without_a_run_is_refused(tmp_path: Path) -> None:
    from legged_firl.errors import InputError

    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="has no config.json"):
        _script().main([str(tmp_path / "empty"), "--out", str(tmp_path / "c.png")])
    run = tmp_path / "noevents"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"run": {"num_envs": 8, "train_cfg": {"num_steps_per_env": 24}}}))
    with pytest.raises(InputError, match="no tensorboard event file"):
        _script().main([str(run), "--out", str(tmp_path / "c.png")])
    assert not (tmp_path / "c.png").exists() and not (tmp_path / "c.csv").exists()
