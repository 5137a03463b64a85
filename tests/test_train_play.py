"""train.py and play.py through the real CLI: checkpoints, events, resume, exports, metrics."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import pytest
import torch
from conftest import run_main, run_script

pytestmark = pytest.mark.slow  # trainings and script runs: minutes on 2 cores


PROGRESS = re.compile(
    r"^iteration (\d+)/(\d+)  elapsed (\d+:\d\d:\d\d)  remaining ~(\d+:\d\d:\d\d)"
    r"  mean reward (-?[\d.]+|n/a)  success ([\d.]+)%, falls ([\d.]+)% \(last ~100 episodes\)$"
)


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, str]:
    """A 2-iteration train.py run in a fresh process: its run dir and its stdout."""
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
    return run_dir, proc.stdout


@pytest.fixture(scope="module")
def trained_run(trained) -> Path:
    return trained[0]


def test_train_prints_a_progress_line_per_iteration_and_the_next_command(trained):
    run_dir, stdout = trained
    lines = stdout.splitlines()
    progress = [m for m in map(PROGRESS.match, lines) if m]
    # 2 iterations: a line after each (the first and the last are always printed).
    assert [(m.group(1), m.group(2)) for m in progress] == [("1", "2"), ("2", "2")], stdout[-3000:]
    assert progress[-1].group(4) == "0:00:00"  # nothing left after the last iteration
    for m in progress:
        assert 0.0 <= float(m.group(6)) <= 100.0 and 0.0 <= float(m.group(7)) <= 100.0
    assert "Learning iteration" not in stdout  # rsl-rl's 40-line summary only with --full-summary
    assert f"final checkpoint: {run_dir / 'model_1.pt'}" in lines
    assert f"evaluate it with: python scripts/play.py --checkpoint {run_dir / 'model_1.pt'} --episodes 200" in lines


def test_progress_line_times_come_from_the_elapsed_time_and_the_iterations_left():
    from legged_firl.rl.logger import format_duration, progress_line

    line = progress_line(9, 0, 300, 20.0, 1.234, 0.125, 0.5)
    assert line.startswith("iteration 10/300  elapsed 0:00:20  remaining ~0:09:40  mean reward 1.23  success 12.5%")
    assert line.endswith(", falls 50.0% (last ~100 episodes)")
    # A resumed session (iterations 100 .. 199) estimates from its own iterations only.
    assert "remaining ~0:15:00" in progress_line(109, 100, 200, 100.0, None, None, None)  # 10 s x 90
    assert "mean reward n/a  success n/a" in progress_line(0, 0, 1, 1.0, None, None, None)
    assert format_duration(3 * 3600 + 62.9) == "3:01:02" and format_duration(-1.0) == "0:00:00"


def test_train_writes_checkpoint_events_config_and_exports(trained_run: Path):
    assert (trained_run / "model_1.pt").is_file()
    assert list(trained_run.glob("events.out.tfevents.*"))
    config = json.loads((trained_run / "config.json").read_text())
    assert config["run"]["task"] == "flat" and config["algo"] == "ppo" and config["torch_threads"] >= 1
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


def test_play_writes_metrics_plots_and_a_gif(trained, tmp_path: Path):
    """One play.py process (each costs ~10 s of imports on 2 cores): metrics, plots and --video, run as the
    command train.py printed (fewer episodes: argparse keeps the last --episodes)."""
    printed = next(line for line in trained[1].splitlines() if line.startswith("evaluate it with: "))
    command = shlex.split(printed.removeprefix("evaluate it with: "))
    assert command[:2] == ["python", "scripts/play.py"]
    out = tmp_path / "eval"
    proc = run_script(
        "play.py", *command[2:], "--episodes", "4", "--out", str(out), "--video", env={"MUJOCO_GL": "egl"}
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["episodes"] == 4
    for key in ("success_rate", "fall_rate", "timeout_rate", "energy_per_m", "cvar_cost", "torque_p95"):
        assert isinstance(metrics[key], (int, float)), key
    assert metrics["success_rate"] + metrics["fall_rate"] + metrics["timeout_rate"] == pytest.approx(1.0)
    assert metrics["run"]["task"] == "flat" and metrics["run"]["algo"] == "ppo"
    assert 0.1 < metrics["stance_width_m"]["front"] < 1.2  # ANYmal-C stands with its feet 0.60 m apart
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


def test_time_limit_ends_the_run_normally_after_the_iteration_that_crosses_it(tmp_path: Path, monkeypatch, capsys):
    from legged_firl.rl.logger import FirlLogger
    from legged_firl.rl.runner import FirlRunner
    from legged_firl.training import TrainRequest, plan_training, train

    ticks = iter(range(1000))  # an injected clock: 1 s passes between two readings, however fast the machine
    monkeypatch.setattr(FirlRunner, "clock", staticmethod(lambda: float(next(ticks))))
    progress_ticks = iter(
        [100.0, 130.0]
    )  # the progress line's clock: learning starts at 100 s, iteration 0 ends at 130
    monkeypatch.setattr(FirlLogger, "clock", staticmethod(lambda: next(progress_ticks)))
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
    # One line (the first iteration's): 30 s for 1 of 50 iterations, so 49 x 30 s = 24 min 30 s left.
    lines = [m for m in map(PROGRESS.match, capsys.readouterr().out.splitlines()) if m]
    assert [(m.group(1), m.group(3), m.group(4)) for m in lines] == [("1", "0:00:30", "0:24:30")]


def test_play_rows_writes_a_row_table_and_refuses_a_missing_row_before_writing(trained_run: Path, tmp_path: Path):
    ckpt = str(trained_run / "model_1.pt")
    out = tmp_path / "rows"
    proc = run_main(
        "play.py", "--checkpoint", ckpt, "--episodes", "2", "--num-envs", "2", "--rows", "0", "--out", str(out)
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    table = json.loads((out / "rows.json").read_text())
    assert [e["row"] for e in table["rows"]] == [0]
    entry = table["rows"][0]
    assert entry["success_rate"] + entry["timeout_rate"] + entry["fall_rate"] == pytest.approx(1.0)
    assert json.loads((out / "row0" / "metrics.json").read_text())["evaluation"]["row"] == 0
    lines = proc.stdout.splitlines()
    assert lines[-2].startswith("row ") and lines[-1].split()[0] == "0"  # the table ends the output
    bad = tmp_path / "bad"
    proc = run_main("play.py", "--checkpoint", ckpt, "--episodes", "2", "--rows", "0", "3", "--out", str(bad))
    assert proc.returncode == 2 and "eval.row" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not bad.exists()


def test_adopt_files_a_train_py_run_as_a_study_summary_and_refuses_what_does_not_match(
    trained_run: Path, tmp_path: Path
):
    """study.py adopt: the real run and play.py's real reports become a study result folder that
    compare.py reads; a wrong --set, a report of another condition or run, and an unnamed setting
    are refused with one line and nothing written."""
    from legged_firl.errors import InputError
    from legged_firl.eval.runs import load_run
    from legged_firl.study.adopt import _checked_sets

    ckpt = trained_run / "model_1.pt"
    reports = {}
    for condition, extra in (("eval", []), ("stochastic", ["--set", "eval.stochastic=true"])):
        out = tmp_path / condition
        proc = run_main(
            "play.py", "--checkpoint", str(ckpt), "--episodes", "2", "--num-envs", "2", "--out", str(out), *extra
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        reports[condition] = out
    results = tmp_path / "results"
    common = ["--results", str(results), "--card", "NVIDIA H200", "--commit", "abc1234"]
    bad = [
        (
            ["--eval", f"eval={reports['eval']}", "--checkpoint", str(ckpt), "--set", "reward.progress=99"],
            "reward.progress",
        ),
        (["--eval", f"eval={reports['stochastic']}", "--checkpoint", str(ckpt)], "policy 'stochastic'"),
        (["--eval", f"stochastic={reports['stochastic']}", "--checkpoint", str(ckpt)], "no eval=DIR"),
        (["--eval", f"eval={reports['eval']}", "--eval", f"wobbly={reports['eval']}"], "wobbly"),
        (["--eval", f"eval={reports['eval']}"], "--num-envs"),
        (["--eval", f"eval={reports['eval']}", "--checkpoint", str(trained_run / "model_0.pt")], "model_1.pt"),
    ]
    for args, named in bad:
        proc = run_main("study.py", "adopt", *args, *common)
        assert proc.returncode == 2 and named in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, (
            args,
            proc.stderr,
        )
        assert not results.exists()
    args = ["--eval", f"eval={reports['eval']}", "--eval", f"stochastic={reports['stochastic']}"]
    proc = run_main("study.py", "adopt", *args, "--checkpoint", str(ckpt), *common, "--train-wall-s", "12.5")
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = results / "flat" / "ppo" / "seed0"
    done = json.loads((result / "run.json").read_text())
    assert (done["iterations"], done["num_envs"], done["env_steps"]) == (2, 16, 2 * 24 * 16)
    assert (done["card"], done["commit"], done["train_wall_s"], done["sets_checked"]) == (
        "NVIDIA H200",
        "abc1234",
        12.5,
        True,
    )
    assert sorted(done["conditions"]) == ["eval", "stochastic"] and done["extra_sets"] == []
    for condition, folder in reports.items():
        assert json.loads((result / condition / "metrics.json").read_text()) == json.loads(
            (folder / "metrics.json").read_text()
        )
    assert (result / "config.json").is_file() and (result / "scalars.csv").read_text().startswith("iteration,")
    loaded = load_run(result)
    assert (loaded.task, loaded.algo, loaded.seed, loaded.variant) == ("flat", "ppo", 0, "")
    again = run_main("study.py", "adopt", *args, "--checkpoint", str(ckpt), *common)
    assert again.returncode == 2 and "already there" in again.stderr
    # A run that changed a setting no --set names is not filed as the defaults' run.
    task_config = torch.load(ckpt, map_location="cpu", weights_only=False)["infos"]["task_config"]
    task_config["reward"]["progress"] = task_config["reward"]["progress"] + 1.0
    with pytest.raises(InputError, match="reward.progress"):
        _checked_sets([], task_config, ckpt)


def test_benchmark_policy_walks_the_worlds_with_the_checkpoint_before_the_timings(trained_run: Path, tmp_path: Path):
    """benchmark.py --policy: the checkpoint's actor drives the env before the timings and its last mean action is
    the timed target; a policy of another task, or --set beside it, is refused with one line."""
    from legged_firl import bench_policy
    from legged_firl.training import build_env

    ckpt = trained_run / "model_1.pt"
    task, infos = bench_policy.policy_run(str(ckpt), "flat", "ppo", [])
    env = build_env(task, "ppo", 4, "cpu", seed=0)
    policy = bench_policy.checkpoint_policy(env, infos, str(ckpt), "cpu")
    before = int(env.common_step_counter)
    actions = bench_policy.walk_with_policy(env, policy)
    assert int(env.common_step_counter) - before == bench_policy.POLICY_STEPS
    with torch.inference_mode():
        expected = policy(env.get_observations())
    assert torch.equal(actions, expected) and not actions.is_inference()
    out = tmp_path / "bench.json"
    proc = run_main("benchmark.py", "--num-envs", "4", "--steps", "2", "--train-iterations", "1", "--policy", str(ckpt),
                    "--out", str(out))  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads(out.read_text())["results"][0]["policy"] == str(ckpt)
    for args, named in ((["--task", "ramp_climb"], "ramp_climb"), (["--set", "reward.progress=1"], "--set")):
        proc = run_main("benchmark.py", "--num-envs", "4", "--policy", str(ckpt), *args)
        assert proc.returncode == 2 and named in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
