"""train.py and play.py through the real CLI: checkpoints, events, resume, exports, metrics."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from conftest import run_main, run_script

pytestmark = pytest.mark.slow  # trainings and script runs: minutes on 2 cores


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("runs") / "flat_ppo"
    proc = run_script(
        "train.py",
        "--task",
        "flat",
        "--num-envs",
        "16",
        "--max-iterations",
        "2",
        "--device",
        "cpu",
        "--run-dir",
        str(run_dir),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return run_dir


def test_train_writes_checkpoint_events_config_and_exports(trained_run: Path):
    assert (trained_run / "model_1.pt").is_file()
    assert list(trained_run.glob("events.out.tfevents.*"))
    config = json.loads((trained_run / "config.json").read_text())
    assert config["run"]["task"] == "flat" and config["algo"] == "ppo"
    assert (trained_run / "exported" / "policy.onnx").is_file()
    assert (trained_run / "exported" / "policy.pt").is_file()
    ckpt = torch.load(trained_run / "model_1.pt", weights_only=True)
    assert ckpt["iter"] == 1 and ckpt["infos"]["obs_dims"]["actor"] == 48
    assert not list(trained_run.glob("*.tmp"))


def test_resume_continues_the_iteration_count(trained_run: Path):
    # No --task / --algo: both come from the checkpoint.
    proc = run_script(
        "train.py",
        "--num-envs",
        "16",
        "--max-iterations",
        "1",
        "--device",
        "cpu",
        "--resume",
        str(trained_run / "model_1.pt"),
        "--run-dir",
        str(trained_run),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    resumed = torch.load(trained_run / "model_2.pt", weights_only=True)
    assert resumed["iter"] == 2


def test_list_tasks_names_flat():
    proc = run_main("train.py", "--list-tasks")
    assert proc.returncode == 0 and "flat" in proc.stdout.split()


def _gl_available() -> bool:
    import mujoco

    try:
        renderer = mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>"), 8, 8)
    except Exception:
        return False
    renderer.close()
    return True


def test_play_writes_metrics_plots_and_a_gif(trained_run: Path, tmp_path: Path):
    """One play.py process (each costs ~10 s of imports on 2 cores): metrics, plots and --video."""
    out = tmp_path / "eval"
    proc = run_script(
        "play.py",
        "--checkpoint",
        str(trained_run / "model_1.pt"),
        "--episodes",
        "4",
        "--out",
        str(out),
        "--video",
        env={"MUJOCO_GL": "egl"},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["episodes"] == 4
    for key in ("success_rate", "fall_rate", "timeout_rate", "energy_per_m", "cvar_cost", "torque_p95"):
        assert isinstance(metrics[key], (int, float)), key
    assert metrics["success_rate"] + metrics["fall_rate"] + metrics["timeout_rate"] == pytest.approx(1.0)
    assert metrics["run"]["task"] == "flat" and metrics["run"]["algo"] == "ppo"
    for png in ("visitation.png", "trajectories.png", "cost_hist.png"):
        assert (out / png).stat().st_size > 1000
    if not _gl_available():
        assert "--video skipped" in proc.stderr
        pytest.skip("no OpenGL context here: play.py skipped the video with a one-line message")
    from PIL import Image

    gif = Image.open(out / "episodes.gif")
    assert gif.n_frames >= 5 and gif.size == (480, 360)
    assert metrics["evaluation"]["video"].endswith("episodes.gif")


def test_single_rank_torchrun_launch(tmp_path: Path):
    """The --distributed wiring through torchrun with one rank (no multi-GPU machine in CI)."""
    import subprocess
    import sys

    from conftest import ROOT

    run_dir = tmp_path / "ddp"
    stale = run_dir / ".model_0.pt.abc.tmp"
    run_dir.mkdir()
    stale.write_bytes(b"half a checkpoint")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--nproc_per_node=1",
            str(ROOT / "scripts" / "train.py"),
            "--distributed",
            "--task",
            "flat",
            "--num-envs",
            "8",
            "--max-iterations",
            "1",
            "--device",
            "cpu",
            "--run-dir",
            str(run_dir),
        ],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=str(ROOT),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (run_dir / "model_0.pt").is_file()
    assert not stale.exists()


def test_time_limit_ends_the_run_normally_after_the_iteration_that_crosses_it(tmp_path: Path, monkeypatch):
    from legged_firl.rl.runner import FirlRunner
    from legged_firl.training import TrainRequest, plan_training, train

    ticks = iter(range(1000))  # an injected clock: 1 s passes between two readings, however fast the machine
    monkeypatch.setattr(FirlRunner, "clock", staticmethod(lambda: float(next(ticks))))
    run_dir = tmp_path / "timed"
    plan = plan_training(
        TrainRequest(
            task="flat", num_envs=8, max_iterations=50, device="cpu", run_dir=str(run_dir), time_limit_min=1e-4
        )
    )
    assert plan.time_limit_s == pytest.approx(0.006)
    assert train(plan) == run_dir  # returns normally: no TrainingStopped escapes
    assert sorted(p.name for p in run_dir.glob("model_*.pt")) == ["model_0.pt"]
    assert torch.load(run_dir / "model_0.pt", weights_only=True)["iter"] == 0
    assert (run_dir / "exported" / "policy.onnx").is_file() and (run_dir / "exported" / "policy.pt").is_file()
