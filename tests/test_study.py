"""The study harness (scripts/study.py, legged_firl.study): planning, resuming, the result folders'
summaries, the tables, curves and verdicts built from them, and the published tables regenerated."""

from __future__ import annotations

import gzip
import json
import math
import os
import shutil
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import pytest
from conftest import run_main

from legged_firl.errors import InputError
from legged_firl.eval.compare import SWEEP_POINT_FILE
from legged_firl.study import children, layout, plan, runner
from legged_firl.study.report import write_report

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ROOT / "scripts"


def _plan(tmp_path: Path, **kw) -> list[plan.StudyRun]:
    args = dict(
        tasks=["ramp_climb", "staircase"],
        methods=["ppo", "firl"],
        seeds=[0, 1],
        env_steps=1_000_000,
        num_envs=4096,
        work_root=tmp_path / "work",
        results_root=tmp_path / "results",
        device="cpu",
        episodes=10,
    )
    args.update(kw)
    return plan.plan_study(**args)


def test_plan_gives_every_method_the_same_env_steps_rounded_up(tmp_path: Path):
    runs = _plan(tmp_path)
    assert len(runs) == 8
    # 1M / (4096 · 24) = 10.17 -> 11 iterations, 1,081,344 env steps, for every run
    assert {(r.iterations, r.env_steps) for r in runs} == {(11, 11 * 4096 * 24)}
    # task-major, then seed, then method: a study cut short holds whole seeds of every method
    assert [(r.task, r.seed, r.method) for r in runs[:4]] == [
        ("ramp_climb", 0, "ppo"),
        ("ramp_climb", 0, "firl"),
        ("ramp_climb", 1, "ppo"),
        ("ramp_climb", 1, "firl"),
    ]
    assert runs[0].result_dir == tmp_path / "results" / "ramp_climb" / "ppo" / "seed0"
    argv = plan.train_argv(runs[0], SCRIPTS)
    assert argv[argv.index("--max-iterations") + 1] == "11"
    assert argv[argv.index("--run-dir") + 1] == str(tmp_path / "work" / "ramp_climb" / "ppo" / "seed0" / "train")
    assert "--resume" not in argv


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"tasks": ["ramp"]}, "--tasks: 'ramp' is not a task"),
        ({"methods": ["sac"]}, "--methods: 'sac' is not an algorithm"),
        ({"env_steps": 0}, "--env-steps"),
        ({"seeds": []}, "at least one value"),
        ({"checkpoints": [-1]}, r"--checkpoints -1: allowed: iterations 0\.\.1 of this plan's 3"),
        ({"checkpoints": [2]}, r"--checkpoints 2: .*iteration 2 is the final checkpoint"),
        ({"conditions": ["eval", "rough"]}, "--conditions: 'rough' is not a condition; allowed: eval, harder"),
        ({"conditions": []}, "--conditions needs at least one of: eval"),
    ],
)
def test_plan_refuses_bad_input(tmp_path: Path, change: dict, message: str):
    with pytest.raises(InputError, match=message):
        _plan(tmp_path, **{"env_steps": 98_304 * 3, **change})


def _config(tmp_path: Path, task: dict) -> Path:
    path = tmp_path / "config.json"
    path.write_text(json.dumps({"task": task}))
    return path


def test_harder_condition_is_one_row_up_and_stays_on_the_terrain(tmp_path: Path):
    rows = {"terrain": {"num_rows": 5}, "curriculum": {"eval_row": 2}}
    assert plan.harder_override(_config(tmp_path, rows)) == "eval.row=3"
    rows["curriculum"]["eval_row"] = 4
    assert plan.harder_override(_config(tmp_path, rows)) == "eval.row=4"
    rows["curriculum"]["eval_row"] = -1  # the last row
    assert plan.harder_override(_config(tmp_path, rows)) == "eval.row=4"
    run = _plan(tmp_path)[0]
    harder = plan.play_argv(run, Path("m.pt"), "harder", "eval.row=3", SCRIPTS)
    assert harder[harder.index("--set") + 1] == "eval.row=3"
    perturbed = plan.play_argv(run, Path("m.pt"), "perturbed", "eval.row=3", SCRIPTS)
    sets = [perturbed[i + 1] for i, arg in enumerate(perturbed) if arg == "--set"]
    assert sets == list(layout.CONDITIONS["perturbed"])
    both = plan.play_argv(run, Path("m.pt"), "harder_perturbed", "eval.row=3", SCRIPTS)
    assert [both[i + 1] for i, arg in enumerate(both) if arg == "--set"] == ["eval.row=3", *sets]
    # the same evaluation seed for every method
    assert perturbed[perturbed.index("--seed") + 1] == "1"
    assert "--step-graph" not in perturbed
    graphed = _plan(tmp_path, device="cuda", step_graph=True)[0]
    assert "--step-graph" in plan.play_argv(graphed, Path("m.pt"), "eval", "eval.row=3", SCRIPTS)
    assert "--step-graph" in plan.train_argv(graphed, SCRIPTS)
    assert "--rollout-graph" not in plan.train_argv(graphed, SCRIPTS)
    rolled = _plan(tmp_path, device="cuda", step_graph=True, rollout_graph=True)[0]
    assert "--rollout-graph" in plan.train_argv(rolled, SCRIPTS)
    assert "algo.update_graph=true" not in plan.train_argv(rolled, SCRIPTS) and rolled.train_graphs == [
        "step",
        "rollout",
    ]
    assert "--rollout-graph" not in plan.play_argv(rolled, Path("m.pt"), "eval", "eval.row=3", SCRIPTS)


def test_harder_planar_slope_is_three_degrees_steeper_and_play_builds_it(tmp_path: Path):
    from legged_firl.config import to_dict
    from legged_firl.envs.task import load_task
    from legged_firl.eval.evaluate import _perturbed_task

    hopper = to_dict(load_task("sloped_hopper_12"))
    spec = plan.harder_override(_config(tmp_path, hopper))
    assert spec == "slope_deg=15"  # the paper's 15° test of its 12° Hopper (App. M)
    key, value = spec.split("=")
    task, _ = _perturbed_task(hopper, [(key, float(value))])
    assert task.slope_deg == 15.0 and task.goal_distance_m == hopper["goal_distance_m"]
    assert plan.harder_override(_config(tmp_path, {**hopper, "slope_deg": -5.0})) == "slope_deg=-8"
    # nothing harder to set on the flat (the wind tasks): the eval course itself, no --set
    assert plan.harder_override(_config(tmp_path, {**hopper, "slope_deg": 0.0})) is None
    run = _plan(tmp_path)[0]
    assert "--set" not in plan.play_argv(run, Path("m.pt"), "harder", None, SCRIPTS)


def test_curve_csv_reads_the_tensorboard_scalars(tmp_path: Path):
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(log_dir=str(tmp_path))
    for it in range(3):
        writer.add_scalar("Episode/success_rate", 0.25 * it, it)
        if it > 0:
            writer.add_scalar("Cost/yardstick", 1.0 + it, it)
    writer.close()
    lines = layout.curve_csv(tmp_path).splitlines()
    assert lines[0] == "iteration,Episode/success_rate,Cost/yardstick"
    assert lines[1:] == ["0,0,", "1,0.25,2", "2,0.5,3"]


def test_a_summary_keeps_only_the_plotted_scalars_rounded(tmp_path: Path):
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(log_dir=str(tmp_path))
    writer.add_scalar("Episode/success_rate", 1.0 / 3.0, 0)
    writer.add_scalar("Perf/total_fps", 40059.0, 0)  # logged by every run, plotted by no report
    writer.close()
    assert "Perf/total_fps" not in layout.CURVE_TAGS
    assert layout.curve_csv(tmp_path).splitlines() == ["iteration,Episode/success_rate", "0,0.333333"]


def _fake_result(root: Path, method: str, seed: int, cvar: float, energy: float, env_steps: int = 98_304) -> Path:
    run = root / "ramp_climb" / method / f"seed{seed}"
    report = {
        "run": {"task": "ramp_climb", "algo": method, "seed": seed},
        "success_rate": 1.0,
        "fall_rate": 0.0,
        "timeout_rate": 0.0,
        "energy_per_m": energy,
        "cost_per_m": cvar / 4.0,
        "cvar_cost": cvar,
        "cvar_impact_force": 900.0,
        "torque_p95": 40.0,
        "speed_mps": {"mean": 0.9, "p95": 1.1},
        "progress_m_mean": 3.25,
        "route": {
            "off_line_share": 1.0 if method == "firl" else 0.0,
            "max_abs_lateral_m": {"mean": 0.4},
            "heading_abs_deg": 9.0,
        },
    }
    (run / "eval").mkdir(parents=True)
    (run / "eval" / "metrics.json").write_text(json.dumps(report))
    (run / "scalars.csv").write_text("iteration,Episode/success_rate,Cost/yardstick\n0,0.0,0.02\n1,0.5,0.03\n")
    info = {"task": "ramp_climb", "method": method, "seed": seed, "num_envs": 4096, "env_steps": env_steps}
    (run / layout.DONE_FILE).write_text(json.dumps(info))
    return run


def test_kept_csv_is_compressed_reproducibly_and_figures_are_copied(tmp_path: Path):
    source, target = tmp_path / "play", tmp_path / "result"
    source.mkdir()
    target.mkdir()
    rows = "episode,success\n" + "".join(f"{i},{i % 2}\n" for i in range(500))
    (source / "episodes.csv").write_text(rows)
    (source / "visitation.png").write_bytes(b"\x89PNG not really")
    (target / "episodes.csv").write_text("stale rows kept before compression")
    for name in ("episodes.csv", "visitation.png"):
        layout.keep_raw_file(source / name, target / name)
    packed = (target / "episodes.csv.gz").read_bytes()
    assert gzip.decompress(packed).decode() == rows and len(packed) < len(rows)
    assert not (target / "episodes.csv").exists()  # the stale uncompressed copy goes
    assert (target / "visitation.png").read_bytes() == b"\x89PNG not really"
    layout.keep_raw_file(source / "episodes.csv", target / "episodes.csv")
    assert (target / "episodes.csv.gz").read_bytes() == packed  # no name or time in the header
    assert sorted(p.name for p in target.iterdir()) == ["episodes.csv.gz", "visitation.png"]  # no temp files


def test_report_tables_raw_and_against_ppo(tmp_path: Path):
    results = tmp_path / "results"
    for seed in range(3):
        _fake_result(results, "ppo", seed, cvar=6.0 + seed, energy=300.0)
        _fake_result(results, "firl", seed, cvar=3.0 + seed, energy=330.0)
    out = tmp_path / "docs"
    text = write_report(results, out)
    assert "| ramp_climb | firl | 0, 1, 2 | 98,304 | 4096 |" in text
    assert "Values normalised per task to the mean of `ppo`" in text
    normalised = (out / "ramp_climb" / "eval" / "vs_ppo" / "compare.csv").read_text()
    firl_row = next(line for line in normalised.splitlines() if ",firl," in line)
    assert "0.5714" in firl_row  # CVaR 4 / 7 of PPO's mean
    assert (out / "ramp_climb" / "eval" / "vs_ppo" / "pareto.png").stat().st_size > 0
    assert (out / "ramp_climb" / "curves.png").stat().st_size > 0
    assert "Route (which way the robots went):" in text
    route = (out / "ramp_climb" / "eval" / "route" / "compare.csv").read_text()
    assert "route.off_line_share" in route.splitlines()[0]
    assert (out / "README.md").read_text() == text
    assert not (out / "ramp_climb" / "harder").exists()  # no run was evaluated there
    runs_md = (out / "ramp_climb" / "runs.md").read_text().splitlines()
    # no run was evaluated with sampled actions, so there is no column for the sampled return's CVaR
    assert runs_md[0] == (
        "| method | seed | eval: success / falls | eval: time-outs | eval: speed (m/s) | eval: progress (m)"
        " | eval: CVaR₀.₁ cost, failures charged | eval: torque at limit (% of steps) |"
    )
    assert [row.split(" | ")[:2] for row in runs_md[2:]] == [["| firl", str(s)] for s in range(3)] + [
        ["| ppo", str(s)] for s in range(3)
    ]
    assert runs_md[2] == "| firl | 0 | 1 / 0 | 0 | 0.90 | 3.25 | – | – |" and "\n".join(runs_md) in text
    assert (out / "ramp_climb" / "runs.csv").read_text().splitlines()[1] == "firl,0,1 / 0,0,0.90,3.25,–,–"


def test_report_lists_every_run_with_its_variant_and_checkpoints(tmp_path: Path):
    results = tmp_path / "results"
    plain = _fake_result(results, "firl", 0, cvar=3.0, energy=330.0)
    swept = _fake_result(results, "firl", 1, cvar=3.0, energy=330.0)
    info = json.loads((swept / layout.DONE_FILE).read_text())
    (swept / layout.DONE_FILE).write_text(json.dumps(info | {"extra_sets": ["algo.cvar_alpha=0.5"]}))
    report = json.loads((plain / "eval" / "metrics.json").read_text())
    report["run"]["iteration"] = 100  # play.py names the evaluated checkpoint's iteration
    report |= {"cvar_cost_timeout_charged": 7.254, "torque_saturation": 0.0042}
    (plain / "eval" / "metrics.json").write_text(json.dumps(report))
    (plain / "checkpoints" / "it50").mkdir(parents=True)
    checkpoint = report | {"run": report["run"] | {"iteration": 50}, "success_rate": 0.25, "fall_rate": 0.75}
    (plain / "checkpoints" / "it50" / "metrics.json").write_text(json.dumps(checkpoint))
    (plain / "perturbed").mkdir()
    perturbed = report | {"success_rate": 0.5, "fall_rate": 0.125}
    (plain / "perturbed" / "metrics.json").write_text(json.dumps(perturbed))
    (swept / "stochastic").mkdir()
    sampled = report | {"success_rate": 0.75, "training_return": {"finsler_cost_cvar": 41.6}}
    (swept / "stochastic" / "metrics.json").write_text(json.dumps(sampled))
    write_report(results, tmp_path / "docs")
    rows = (tmp_path / "docs" / "ramp_climb" / "runs.md").read_text().splitlines()
    assert rows[0] == (
        "| method | variant | seed | eval: success / falls | perturbed: success / falls | stochastic: success / falls"
        " | eval: time-outs | eval: speed (m/s) | eval: progress (m) | eval: CVaR₀.₁ cost, failures charged"
        " | eval: torque at limit (% of steps) | stochastic: return CVaR₀.₁, Finsler cost | it50: success / falls |"
    )
    assert rows[2:] == [
        "| firl |  | 0 | 1 / 0 | 0.5 / 0.125 | – | 0 | 0.90 | 3.25 | 7.25 | 0.42 | – | 0.25 / 0.75 |",
        "| firl | algo.cvar_alpha=0.5 | 1 | 1 / 0 | – | 0.75 / 0 | 0 | 0.90 | 3.25 | – | – | 41.6 | – |",
    ]


def test_report_without_finished_runs_is_a_clear_error(tmp_path: Path):
    with pytest.raises(InputError, match="no finished study run"):
        write_report(tmp_path / "empty", tmp_path / "docs")


def test_report_pools_results_folders_and_refuses_a_run_in_two(tmp_path: Path):
    longer, baselines = tmp_path / "firl_3x", tmp_path / "baselines_3x"
    _fake_result(longer, "firl", 0, cvar=3.0, energy=330.0)
    for seed in range(2):
        _fake_result(baselines, "ppo", seed, cvar=6.0 + seed, energy=300.0)
    text = write_report([longer, baselines], tmp_path / "docs")
    assert "| ramp_climb | firl | 0 | 98,304 |" in text and "| ramp_climb | ppo | 0, 1 | 98,304 |" in text
    normalised = (tmp_path / "docs" / "ramp_climb" / "eval" / "vs_ppo" / "compare.csv").read_text()
    assert "0.4615" in next(line for line in normalised.splitlines() if ",firl," in line)  # CVaR 3 / 6.5
    _fake_result(baselines, "firl", 0, cvar=4.0, energy=330.0)
    with pytest.raises(InputError, match="firl/seed0: the same task/method/seed as .*firl_3x"):
        write_report([longer, baselines], tmp_path / "docs2")
    assert not (tmp_path / "docs2").exists()


def test_a_done_run_of_another_budget_is_not_mixed_in(tmp_path: Path):
    results = tmp_path / "results"
    _fake_result(results, "ppo", 0, cvar=6.0, energy=300.0, env_steps=98_304)
    (run,) = _plan(tmp_path, tasks=["ramp_climb"], methods=["ppo"], seeds=[0], env_steps=98_304 * 2)
    outcome = runner.execute_run(run, SCRIPTS, {})
    assert outcome.status == "failed" and "use another --results folder" in outcome.message
    (same,) = _plan(tmp_path, tasks=["ramp_climb"], methods=["ppo"], seeds=[0], env_steps=98_304, num_envs=4096)
    assert runner.execute_run(same, SCRIPTS, {}).status == "skipped"


def test_cli_dry_run_and_bad_method_exit_2(tmp_path: Path):
    common = ["run", "--tasks", "ramp_climb", "--seeds", "1"]
    common += ["--env-steps", "96", "--num-envs", "4", "--results", str(tmp_path / "r"), "--work", str(tmp_path / "w")]
    dry = run_main("study.py", *common, "--methods", "ppo", "--dry-run")
    assert dry.returncode == 0, dry.stderr
    assert "# ramp_climb/ppo/seed0 (to do; 1 iterations, 96 env steps)" in dry.stdout
    assert "--step-graph" not in dry.stdout
    graphed = run_main("study.py", *common, "--methods", "ppo", "--device", "cuda", "--step-graph", "--dry-run")
    assert graphed.returncode == 0 and "--device cuda" in graphed.stdout and "--step-graph" in graphed.stdout
    updated = run_main("study.py", *common, "--methods", "ppo", "--update-graph", "--dry-run")
    assert updated.returncode == 0 and "--set algo.update_graph=true" in updated.stdout
    on_cpu = run_main("study.py", *common, "--methods", "ppo", "--device", "cpu", "--step-graph")
    assert on_cpu.returncode == 2 and "--step-graph with --device 'cpu' is not allowed" in on_cpu.stderr
    rolled_cpu = run_main("study.py", *common, "--methods", "ppo", "--device", "cpu", "--rollout-graph")
    assert rolled_cpu.returncode == 2 and "--rollout-graph with --device 'cpu' is not allowed" in rolled_cpu.stderr
    bad = run_main("study.py", *common, "--methods", "sac")
    assert bad.returncode == 2
    assert len(bad.stderr.strip().splitlines()) == 1 and "'sac' is not an algorithm" in bad.stderr
    assert not (tmp_path / "r").exists() and not (tmp_path / "w").exists()


def test_pack_refuses_a_work_folder_without_a_trained_run_and_writes_nothing(tmp_path: Path):
    run_dir = tmp_path / "work" / "ramp_climb" / "ppo" / "seed0"
    (run_dir / "train").mkdir(parents=True)
    (run_dir / plan.PLAN_FILE).write_text(json.dumps({"iterations": 3}))
    (run_dir / "train" / "model_1.pt").write_bytes(b"not the final checkpoint")
    out = tmp_path / "trained.tar.gz"
    empty = run_main("study.py", "pack", "--work", str(tmp_path / "work"), "--out", str(out))
    assert empty.returncode == 2 and "holds no trained study run" in empty.stderr and not out.exists()
    missing = run_main("study.py", "pack", "--work", str(tmp_path / "nowhere"), "--out", str(out))
    assert missing.returncode == 2 and "no such folder" in missing.stderr and not out.exists()
    bad = run_main("study.py", "pack", "--work", str(tmp_path / "work"), "--out", str(out), "--checkpoints", "x")
    assert bad.returncode == 2 and "--checkpoints 'x' is not allowed" in bad.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["work"]  # no temporary file left either


def test_only_a_work_folder_of_the_same_plan_is_resumed(tmp_path: Path):
    """A checkpoint left by a cut-off call is continued only under the plan it was started with."""
    (run,) = _plan(tmp_path, tasks=["ramp_climb"], methods=["firl"], seeds=[0])  # 11 iterations
    run.train_dir.mkdir(parents=True)
    assert plan.resumable_checkpoint(run) is None  # nothing saved yet
    (run.train_dir / "model_5.pt").write_bytes(b"")
    assert plan.resumable_checkpoint(run) is None  # no plan file: not the study's folder
    (run.work_dir / plan.PLAN_FILE).write_text(json.dumps(plan.plan_of(run)))
    assert plan.resumable_checkpoint(run) == run.train_dir / "model_5.pt"
    argv = plan.train_argv(run, SCRIPTS, resume=run.train_dir / "model_5.pt", iterations=5)
    assert argv[argv.index("--resume") + 1] == str(run.train_dir / "model_5.pt")
    assert argv[argv.index("--max-iterations") + 1] == "5"
    (alpha,) = _plan(tmp_path, tasks=["ramp_climb"], methods=["firl"], seeds=[0], extra_sets=["algo.alpha=0.25"])
    assert plan.resumable_checkpoint(alpha) is None  # same folder, another --set
    (longer,) = _plan(tmp_path, tasks=["ramp_climb"], methods=["firl"], seeds=[0], env_steps=2_000_000)
    assert plan.resumable_checkpoint(longer) is None  # another budget
    outcome = runner.execute_run(run, SCRIPTS, {}, stage="eval")  # model_5 is not the final model_10
    assert outcome.status == "failed" and "model_10.pt (this plan's final checkpoint) is not there" in outcome.message
    assert (run.train_dir / "model_5.pt").is_file()  # and nothing was trained or removed
    (run.train_dir / "model_11.pt").write_bytes(b"")
    assert plan.resumable_checkpoint(run) is None  # past the budget's last iteration (10)
    with pytest.raises(InputError, match="--stage 'both' is not allowed"):
        runner.execute_run(run, SCRIPTS, {}, stage="both")


@pytest.mark.slow
def test_study_trains_evaluates_skips_and_reports(tmp_path: Path):
    """One real run (ramp_climb, 4 worlds, two iterations, 2 s episodes) through the real train.py and
    play.py under every condition; the same command again: skipped; then the report reads the result
    folder. (What a call cut off in training or evaluation does next is checked with stand-in scripts
    in test_a_call_cut_off_in_training_or_evaluation_continues_where_it_stopped: each real child
    costs ~10 s of imports on 2 cores.)"""
    argv = [sys.executable, str(SCRIPTS / "study.py"), "run", "--tasks", "ramp_climb", "--methods", "ppo"]
    argv += ["--seeds", "1", "--env-steps", "192", "--num-envs", "4", "--device", "cpu", "--episodes", "2"]
    argv += ["--results", str(tmp_path / "results"), "--work", str(tmp_path / "work"), "--set", "episode_length_s=2"]
    result = tmp_path / "results" / "ramp_climb" / "ppo" / "seed0"
    trained = subprocess.run([*argv, "--stage", "train"], capture_output=True, text=True, cwd=ROOT)
    assert trained.returncode == 0 and "ramp_climb/ppo/seed0: trained" in trained.stderr, trained.stderr[-2000:]
    assert not result.exists()  # trained only: no evaluation, no result folder
    # Trained here, evaluated "elsewhere": the work folder travels as a pack, checkpoints without the env state.
    import torch

    pack = tmp_path / "trained.tar.gz"
    packed = subprocess.run(
        [sys.executable, str(SCRIPTS / "study.py"), "pack", "--work", str(tmp_path / "work"), "--out", str(pack)],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert packed.returncode == 0 and "1 trained run packed into" in packed.stdout, packed.stderr[-2000:]
    with tarfile.open(pack) as tar:
        tar.extractall(tmp_path / "work2", filter="data")
    original = tmp_path / "work" / "ramp_climb" / "ppo" / "seed0" / "train" / "model_1.pt"
    slim = tmp_path / "work2" / "ramp_climb" / "ppo" / "seed0" / "train" / "model_1.pt"
    assert sorted(p.name for p in slim.parent.glob("model_*.pt")) == ["model_1.pt"]  # model_0 stays behind
    full, light = torch.load(original, weights_only=True), torch.load(slim, weights_only=True)
    assert "env_state" in full and set(full) - set(light) == {"env_state", "rollout_state"}
    assert all(torch.equal(full["actor_state_dict"][k], v) for k, v in light["actor_state_dict"].items())
    argv[argv.index("--work") + 1] = str(tmp_path / "work2")
    first = subprocess.run([*argv, "--stage", "eval"], capture_output=True, text=True, cwd=ROOT)
    assert first.returncode == 0, first.stderr[-2000:]
    assert not (tmp_path / "work2" / "ramp_climb" / "ppo" / "seed0" / "train_resumed.log").exists()
    info = json.loads((result / layout.DONE_FILE).read_text())
    assert info["device"] == info["eval_device"] == "cpu" and info["train_wall_s"] > 0
    assert (info["iterations"], info["env_steps"], info["num_envs"]) == (2, 192, 4)
    assert info["checkpoint"] == "model_1.pt" and info["resumed_at_iterations"] == []
    for condition in layout.CONDITIONS:
        report = json.loads((result / condition / "metrics.json").read_text())
        assert report["episodes"] == 2 and report["run"]["iteration"] == 1
        rows = gzip.decompress((result / condition / "episodes.csv.gz").read_bytes()).decode()
        assert rows.count("\n") == 3 and rows.startswith("episode,")  # header + 2 episodes
        played = tmp_path / "work2" / "ramp_climb" / "ppo" / "seed0" / "eval" / condition / "episodes.csv"
        assert rows == played.read_text()
        assert not (result / condition / "episodes.csv").exists()  # kept compressed only
        assert (result / condition / "visitation.png").stat().st_size > 1000  # the route heatmap the report links
        assert not (result / condition / "trajectories.png").exists() and (played.parent / "trajectories.png").is_file()
    harder = json.loads((result / "harder" / "metrics.json").read_text())["evaluation"]["row"]
    assert harder == json.loads((result / "eval" / "metrics.json").read_text())["evaluation"]["row"] + 1
    assert json.loads((result / "stochastic" / "metrics.json").read_text())["evaluation"]["policy"] == "stochastic"
    assert (result / "config.json").is_file() and (result / "scalars.csv").read_text().startswith("iteration,")
    second = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT)
    assert second.returncode == 0 and "ramp_climb/ppo/seed0: skipped" in second.stderr
    text = write_report(tmp_path / "results", tmp_path / "docs")
    assert "## ramp_climb: perturbed" in text


def test_a_call_cut_off_in_training_or_evaluation_continues_where_it_stopped(tmp_path: Path):
    """A call stopped during the evaluations keeps the ones finished (metrics.json is written last)
    and trains nothing; one stopped during training resumes from the last checkpoint for the rest of
    the budget and evaluates the new final checkpoint under every condition; a done run lacking a
    condition and a checkpoint evaluation gets both in one call, the rest untouched."""
    scripts = _fake_scripts(tmp_path)
    calls = scripts / "calls.log"
    env = {"card": "cpu", "commit": "x"}
    budget = dict(tasks=["sloped_hopper_12"], methods=["ppo"], seeds=[0], env_steps=98_304 * 3, num_envs=4096)
    (run,) = _plan(tmp_path, **budget)
    n = len(layout.CONDITIONS)

    def played() -> list[tuple[str, str]]:  # (checkpoint file, output folder) of each play.py call
        out = []
        for line in calls.read_text().splitlines():
            words = line.split()
            out.append((Path(words[words.index("--checkpoint") + 1]).name, Path(words[words.index("--out") + 1]).name))
        return out

    assert runner.execute_run(run, scripts, env).status == "ok"
    assert played() == [("model_2.pt", c) for c in layout.CONDITIONS]

    for condition in ("harder", "perturbed"):  # cut off after the eval condition's play.py
        (run.work_dir / "eval" / condition / "metrics.json").unlink()
    shutil.rmtree(run.result_dir)
    assert runner.execute_run(run, scripts, env).status == "ok"
    assert played()[n:] == [("model_2.pt", "harder"), ("model_2.pt", "perturbed")]  # nothing evaluated twice
    assert not (run.work_dir / "train_resumed.log").exists()  # nor trained again
    assert all((run.result_dir / c / "metrics.json").is_file() for c in layout.CONDITIONS)

    (run.train_dir / "model_2.pt").unlink()  # cut off before the final checkpoint: model_0 is the last
    shutil.rmtree(run.result_dir)
    assert runner.execute_run(run, scripts, env).status == "ok"
    info = json.loads((run.result_dir / layout.DONE_FILE).read_text())
    assert info["checkpoint"] == "model_2.pt" and info["resumed_at_iterations"] == [1]
    command = (run.work_dir / "train_resumed.log").read_text().splitlines()[0].split()
    assert command[command.index("--resume") + 1] == str(run.train_dir / "model_0.pt")
    assert command[command.index("--max-iterations") + 1] == "2"  # iterations 1 and 2 of the plan's 3
    assert played()[n + 2 :] == [("model_2.pt", c) for c in layout.CONDITIONS]  # the new one, every condition

    shutil.rmtree(run.result_dir / "stochastic")  # a run finished before a condition existed
    shutil.rmtree(run.work_dir / "eval" / "stochastic")
    del info["conditions"]["stochastic"]
    (run.result_dir / layout.DONE_FILE).write_text(json.dumps(info))
    eval_written = (run.result_dir / "eval" / "metrics.json").stat().st_mtime_ns
    (more,) = _plan(tmp_path, **budget, checkpoints=[0])
    outcome = runner.execute_run(more, scripts, env)
    assert outcome.status == "ok" and "added stochastic; " in outcome.message
    assert outcome.message.endswith("checkpoints 0 evaluated")
    assert played()[2 * n + 2 :] == [("model_2.pt", "stochastic"), ("model_0.pt", "it0")]
    assert (run.result_dir / "eval" / "metrics.json").stat().st_mtime_ns == eval_written
    info = json.loads((run.result_dir / layout.DONE_FILE).read_text())
    assert set(info["conditions"]) == set(layout.CONDITIONS) and set(info["added_conditions"]) == {"stochastic"}
    assert set(info["checkpoint_evals"]) == {"0"}
    assert json.loads((run.result_dir / "stochastic" / "metrics.json").read_text())["run"]["iteration"] == 2


def test_report_flags_runs_of_one_task_with_different_envs(tmp_path: Path):
    results = tmp_path / "results"
    for seed, smoothing in ((0, 0.5), (1, 0.5)):
        run = _fake_result(results, "ppo", seed, cvar=6.0, energy=300.0)
        (run / "config.json").write_text(json.dumps({"task": {"estimator": {"smoothing": smoothing}, "num_envs": 8}}))
    run = _fake_result(results, "firl", 0, cvar=5.0, energy=300.0)
    (run / "config.json").write_text(json.dumps({"task": {"estimator": {"smoothing": 0.25}, "num_envs": 16}}))
    text = write_report(results, tmp_path / "docs")
    assert "**ramp_climb: the runs' task settings differ**" in text
    assert "- `estimator.smoothing`: 0.25 (firl/seed0); 0.5 (ppo/seed0, ppo/seed1)" in text
    assert "num_envs" not in text.split("settings differ")[1].split("##")[0]


def _wait_for_files(parent: subprocess.Popen, *paths: Path) -> None:
    """Until every path holds text: a handshake with the runner's children (fails if the runner died first)."""
    while not all(path.is_file() and path.read_text() for path in paths):
        assert parent.poll() is None, f"the runner exited with {parent.returncode} before its children were up"
        time.sleep(0.01)  # a polling interval only: nothing below depends on how long this took


def test_sigterm_ends_the_running_children_too(tmp_path: Path):
    """A SIGTERM to study.py (or sweep.py) alone, e.g. `kill` or `timeout --foreground`: its train.py /
    play.py children must not live on. They get SIGINT (train.py's stop: finish the iteration, save a
    checkpoint) first. (Plain `timeout` signals the whole group: test_reliability's kill-9 test.)"""
    import signal

    pid_file, marker = tmp_path / "child.pid", tmp_path / "child.signal"
    child_code = (
        "import os, signal, sys\n"
        f"signal.signal(signal.SIGINT, lambda *a: (open({str(marker)!r}, 'w').write('SIGINT'), sys.exit(0)))\n"
        f"open({str(pid_file)!r}, 'w').write(str(os.getpid()))\n"
        "while True: signal.pause()\n"
    )
    script = f"""
import sys, threading
from pathlib import Path
from legged_firl.study import children
children.stop_children_on_sigterm()
child = [sys.executable, "-c", {child_code!r}]
threading.Thread(target=children.run_logged, args=(child, Path({str(tmp_path / "child.log")!r}))).start()
threading.Event().wait()
"""
    parent = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT)
    _wait_for_files(parent, pid_file)
    child_pid = int(pid_file.read_text())
    parent.send_signal(signal.SIGTERM)
    assert parent.wait(timeout=60) == 128 + signal.SIGTERM
    assert marker.read_text() == "SIGINT"
    with pytest.raises(ProcessLookupError):  # the runner reaped it (child.wait) before it exited
        os.kill(child_pid, 0)


def test_dry_run_says_what_a_work_folder_will_get(tmp_path: Path):
    (run,) = _plan(tmp_path, tasks=["ramp_climb"], methods=["ppo"], seeds=[0], env_steps=98_304 * 3)
    assert plan.planned_training(run, SCRIPTS)[0] == "to do"
    run.train_dir.mkdir(parents=True)
    (run.work_dir / plan.PLAN_FILE).write_text(json.dumps(plan.plan_of(run)))
    (run.train_dir / "model_0.pt").write_bytes(b"")
    state, argv = plan.planned_training(run, SCRIPTS)
    assert state == "resumes after iteration 0"
    assert argv[argv.index("--resume") + 1].endswith("model_0.pt") and argv[argv.index("--max-iterations") + 1] == "2"
    (run.train_dir / "model_2.pt").write_bytes(b"")
    assert plan.planned_training(run, SCRIPTS) == ("trained; to evaluate", [])
    for condition in [c for c in layout.CONDITIONS if c != "stochastic"]:
        (run.result_dir / condition).mkdir(parents=True)
        (run.result_dir / condition / "metrics.json").write_text("{}")
    (run.result_dir / layout.DONE_FILE).write_text("{}")
    assert plan.planned_training(run, SCRIPTS) == ("done; to evaluate under stochastic", [])
    (run.result_dir / "stochastic").mkdir()
    (run.result_dir / "stochastic" / "metrics.json").write_text("{}")
    assert plan.planned_training(run, SCRIPTS) == ("done", [])


def test_no_child_starts_while_the_runner_stops(tmp_path: Path):
    """A worker whose child stops first must not start the next run's child while the handler waits for
    the others: the exiting runner would leave that one orphaned (seen: two train.py in one folder).

    A file handshake orders it: the slow child stops only once the quick worker has tried its next run
    (``worker.done``); had that run's child started, it would never stop, so worker.done would never come
    and next.pid would be there."""
    import signal

    done = tmp_path / "worker.done"

    def child(name: str, wait_for: Path | None) -> str:
        wait = f"    while not os.path.exists({str(wait_for)!r}): time.sleep(0.01)\n" if wait_for else ""
        return (
            "import os, signal, sys, time\n"
            f"def stop(*args):\n{wait}    sys.exit(0)\n"
            "signal.signal(signal.SIGINT, stop)\n"
            f"open({str(tmp_path / name)!r}, 'w').write(str(os.getpid()))\n"
            "while True: signal.pause()\n"
        )

    script = f"""
import sys, threading
from pathlib import Path
from legged_firl.study import children
children.stop_children_on_sigterm()
def worker(runs, done=None):
    codes = [children.run_logged([sys.executable, "-c", code], Path({str(tmp_path)!r}) / (name + ".log")) for name, code in runs]
    if done:
        Path(done).write_text(" ".join(map(str, codes)))
threading.Thread(target=worker, args=([("slow", {child("slow.pid", done)!r})],)).start()
quick = [("quick", {child("quick.pid", None)!r}), ("next", {child("next.pid", None)!r})]
threading.Thread(target=worker, args=(quick, {str(done)!r})).start()
threading.Event().wait()
"""
    parent = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT)
    _wait_for_files(parent, tmp_path / "slow.pid", tmp_path / "quick.pid")
    parent.send_signal(signal.SIGTERM)
    assert parent.wait(timeout=60) == 128 + signal.SIGTERM
    assert done.read_text() == f"0 {children.STOPPED_CODE}"  # the quick child stopped, the next was refused
    assert not (tmp_path / "next.pid").exists()  # the quick worker's next child never started


def test_runs_of_a_set_study_are_their_own_variant_in_compare(tmp_path: Path):
    """An α-sweep point run with the study (``--set algo.alpha=1.0``) is compared as ``firl
    [algo.alpha=1.0]``, apart from the default FiRL runs of the same task and seed."""
    from legged_firl.eval.compare import compare_runs

    dirs = []
    for sets, root in (((), "default"), (("algo.alpha=1.0",), "alpha1")):
        (run,) = _plan(tmp_path / root, tasks=["ramp_climb"], methods=["firl"], seeds=[0], extra_sets=sets)
        source = run.work_dir / "eval" / "eval"
        source.mkdir(parents=True)
        metrics = {"run": {"task": "ramp_climb", "algo": "firl", "seed": 0}, "success_rate": 1.0 if sets else 0.0}
        (source / "metrics.json").write_text(json.dumps(metrics))
        runner._keep_condition(run, "eval")
        assert (run.result_dir / "eval" / SWEEP_POINT_FILE).is_file() == bool(sets)
        dirs.append(run.result_dir / "eval")
    groups = compare_runs(dirs, metrics=["success_rate"]).groups
    rows = {group.label: group.stats["success_rate"].mean for group in groups}
    assert rows == {"firl": 0.0, "firl [algo.alpha=1.0]": 1.0}


def test_the_training_commit_is_read_when_train_py_starts(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """trained_on.json names the commit checked out when the child started, not the one the study
    started on: a long study outlives commits, and each child imports the code on disk at its start."""
    scripts = tmp_path / "scripts"
    scripts.mkdir()
    (scripts / "train.py").write_text(  # writes the plan's final checkpoint, as a finished training does
        "import sys, pathlib\n"
        "a = sys.argv\n"
        "d = pathlib.Path(a[a.index('--run-dir') + 1]); d.mkdir(parents=True, exist_ok=True)\n"
        "(d / f\"model_{int(a[a.index('--max-iterations') + 1]) - 1}.pt\").write_bytes(b'')\n"
    )
    monkeypatch.chdir(ROOT)
    (run,) = _plan(tmp_path, tasks=["ramp_climb"], methods=["ppo"], seeds=[0], env_steps=4096 * 24 * 2)
    outcome = runner.execute_run(run, scripts, {"card": "cpu", "commit": "the study's start"}, stage="train")
    assert outcome.status == "trained", outcome.message
    trained = json.loads((run.work_dir / plan.TRAINED_ON_FILE).read_text())
    assert trained["commit"] == runner.head_commit() != "the study's start"


FAKE_TRAIN = (  # a fresh run saves model_0, model_2 and its final checkpoint, a resumed one its final one
    "import json, re, sys, pathlib\n"
    "a = sys.argv\n"
    "d = pathlib.Path(a[a.index('--run-dir') + 1]); d.mkdir(parents=True, exist_ok=True)\n"
    "(d / 'config.json').write_text(json.dumps({'task': {'slope_deg': 12.0}}))\n"
    "start = int(re.search(r'model_(\\d+)', a[a.index('--resume') + 1]).group(1)) + 1 if '--resume' in a else 0\n"
    "last = start + int(a[a.index('--max-iterations') + 1]) - 1\n"
    "for n in sorted({0, 2, last} if start == 0 else {last}):\n"
    "    (d / f'model_{n}.pt').write_bytes(b'')\n"
)
FAKE_PLAY = (  # a report whose success rate is the checkpoint's iteration / 10; one line per call in calls.log
    "import json, re, sys, pathlib\n"
    "a = sys.argv\n"
    "ck = a[a.index('--checkpoint') + 1]; out = pathlib.Path(a[a.index('--out') + 1])\n"
    "it = int(re.search(r'model_(\\d+)', ck).group(1))\n"
    "with open(pathlib.Path(__file__).parent / 'calls.log', 'a') as h: h.write(' '.join(a[1:]) + '\\n')\n"
    "out.mkdir(parents=True, exist_ok=True)\n"
    "run = {'task': 'sloped_hopper_12', 'algo': 'ppo', 'seed': 0, 'checkpoint': ck, 'iteration': it}\n"
    "report = {'run': run, 'success_rate': it / 10, 'fall_rate': 1 - it / 10, 'cvar_cost': 50.0 - it}\n"
    "(out / 'metrics.json').write_text(json.dumps(report))\n"
)


def _fake_scripts(tmp_path: Path) -> Path:
    scripts = tmp_path / "scripts"
    scripts.mkdir()
    (scripts / "train.py").write_text(FAKE_TRAIN)
    (scripts / "play.py").write_text(FAKE_PLAY)
    return scripts


def test_checkpoint_evaluations_are_kept_recorded_added_and_reported(tmp_path: Path):
    """``--checkpoints``: each listed checkpoint is evaluated once under the eval condition, kept in
    ``checkpoints/it<N>/`` and recorded in run.json; a done run gets only the ones it lacks; one never
    saved fails with the saved iterations named, one whose work folder is gone is skipped; the report
    draws the evaluated learning curve, the final checkpoint last."""
    scripts = _fake_scripts(tmp_path)
    calls = scripts / "calls.log"
    env = {"card": "cpu", "commit": "x"}
    budget = dict(tasks=["sloped_hopper_12"], methods=["ppo"], seeds=[0], env_steps=98_304 * 4, num_envs=4096)
    (run,) = _plan(tmp_path, **budget, checkpoints=[2])
    assert runner.execute_run(run, scripts, env).status == "ok"
    lines = calls.read_text().splitlines()
    assert len(lines) == len(layout.CONDITIONS) + 1 and "model_2.pt" in lines[-1]
    assert "--set" not in lines[-1] and lines[-1].endswith(str(run.work_dir / "eval" / "checkpoints" / "it2"))
    kept = json.loads((run.result_dir / "checkpoints" / "it2" / "metrics.json").read_text())
    assert kept["run"]["iteration"] == 2 and kept["success_rate"] == 0.2
    info = json.loads((run.result_dir / layout.DONE_FILE).read_text())
    assert info["checkpoint_evals"] == {
        "2": {"condition": "eval", "device": "cpu", "card": "cpu", "commit": runner.head_commit()}
    }
    assert runner.execute_run(run, scripts, env).status == "skipped"  # nothing evaluated twice
    assert len(calls.read_text().splitlines()) == len(layout.CONDITIONS) + 1

    (more,) = _plan(tmp_path, **budget, checkpoints=[0, 2])
    assert plan.planned_training(more, SCRIPTS) == ("done; to evaluate checkpoints 0", [])
    outcome = runner.execute_run(more, scripts, env)
    assert outcome.status == "ok" and outcome.message.endswith("checkpoints 0 evaluated")
    assert [line.split()[1].rsplit("/", 1)[-1] for line in calls.read_text().splitlines()[-1:]] == ["model_0.pt"]
    info = json.loads((run.result_dir / layout.DONE_FILE).read_text())
    assert set(info["checkpoint_evals"]) == {"0", "2"} and info["checkpoint"] == "model_3.pt"

    (unsaved,) = _plan(tmp_path, **budget, checkpoints=[1])
    outcome = runner.execute_run(unsaved, scripts, env)
    assert outcome.status == "failed" and outcome.message.startswith("--checkpoints 1: not saved in")
    assert outcome.message.endswith("saved: 0, 2, 3")
    shutil.rmtree(run.train_dir)
    outcome = runner.execute_run(unsaved, scripts, env)
    assert outcome.status == "skipped" and "checkpoints 1 not evaluated" in outcome.message

    text = write_report(tmp_path / "results", tmp_path / "docs")
    assert "## sloped_hopper_12: evaluated learning curves (eval condition per checkpoint)" in text
    rows = [line for line in text.splitlines() if line.startswith("| sloped_hopper_12 | ppo [iteration=")]
    assert [row.split("|")[2].strip() for row in rows[-3:]] == [f"ppo [iteration={n}]" for n in (0, 2, 3)]
    sweep = (tmp_path / "docs" / "sloped_hopper_12" / "checkpoints" / "sweep.csv").read_text()
    assert (
        "0.3" in sweep and (tmp_path / "docs" / "sloped_hopper_12" / "checkpoints" / "sweep_success_rate.png").is_file()
    )


def test_cli_refuses_checkpoints_that_are_not_iterations(tmp_path: Path):
    argv = ["run", "--tasks", "sloped_hopper_12", "--methods", "ppo"]
    argv += ["--env-steps", str(98_304 * 3), "--num-envs", "4096", "--work", str(tmp_path / "w"), "--dry-run"]
    for value, message in (("250,x", "--checkpoints '250,x' is not allowed"), ("5", "--checkpoints 5: allowed")):
        done = run_main("study.py", *argv, "--checkpoints", value)
        assert done.returncode == 2 and message in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "w").exists()


def test_a_run_evaluated_under_some_conditions_gets_the_others_later(tmp_path: Path):
    """``--conditions``: a call evaluates only those (when CPU time is short); the run is done with
    them, its run.json lists only what its result folder holds, and a later call adds the rest."""
    scripts = _fake_scripts(tmp_path)
    calls = scripts / "calls.log"
    env = {"card": "cpu", "commit": "x"}
    budget = dict(tasks=["sloped_hopper_12"], methods=["ppo"], seeds=[0], env_steps=98_304 * 3, num_envs=4096)
    (first,) = _plan(tmp_path, **budget, conditions=["perturbed", "eval"])
    assert first.conditions == ("eval", "perturbed")  # in CONDITIONS' order
    assert runner.execute_run(first, scripts, env).status == "ok"
    assert len(calls.read_text().splitlines()) == 2  # play.py twice
    assert sorted(p.name for p in first.result_dir.iterdir() if p.is_dir()) == ["eval", "perturbed"]
    info = json.loads((first.result_dir / layout.DONE_FILE).read_text())
    assert info["conditions"] == {"eval": [], "perturbed": list(layout.CONDITIONS["perturbed"])}
    assert runner.execute_run(first, scripts, env).status == "skipped"

    (every,) = _plan(tmp_path, **budget)
    rest = [c for c in layout.CONDITIONS if c not in ("eval", "perturbed")]
    assert rest == ["harder", "harder_perturbed", "stochastic"]
    assert plan.planned_training(every, SCRIPTS) == (f"done; to evaluate under {', '.join(rest)}", [])
    outcome = runner.execute_run(every, scripts, env)
    assert outcome.status == "ok" and outcome.message.endswith(f"added {', '.join(rest)}")
    assert len(calls.read_text().splitlines()) == 2 + len(rest)  # no condition evaluated twice
    info = json.loads((every.result_dir / layout.DONE_FILE).read_text())
    assert list(info["conditions"]) == list(layout.CONDITIONS) and set(info["added_conditions"]) == set(rest)
    assert all((every.result_dir / c / "metrics.json").is_file() for c in layout.CONDITIONS)


def _claim_results(root: Path) -> Path:
    for seed in range(3):
        _fake_result(root / "results", "ppo", seed, cvar=6.0 + seed, energy=300.0)
        _fake_result(root / "results", "firl", seed, cvar=3.0 + seed / 10, energy=330.0 + seed)
    return root


@pytest.mark.parametrize(
    ("check", "gate", "verdict"),
    [
        ({"metric": "eval.cvar_cost", "better": "lower", "b": "ppo"}, None, "holds"),  # 3.1 vs 7, the CI below 0
        ({"metric": "eval.energy_per_m", "better": "lower", "b": "ppo"}, None, "does not hold"),  # 331 vs 300
        ({"metric": "eval.success_rate", "better": "not_lower", "b": "ppo"}, None, "holds"),  # 1 vs 1
        ({"metric": "eval.success_rate", "better": "higher", "b": "ppo"}, None, "inconclusive"),  # equal: unclear
        ({"metric": "eval.success_rate", "better": "higher", "paper_value": 0.98}, None, "holds"),
        ({"metric": "eval.cvar_cost", "better": "lower", "paper_value": 1.0}, None, "does not hold"),
        ({"metric": "eval.cvar_cost", "better": "lower", "paper_value": 3.1}, None, "inconclusive"),  # inside the CI
        ({"metric": "eval.cvar_cost", "better": "lower", "b": "ppo"}, {"value": 1.0}, "inconclusive"),  # gate fails
    ],
)
def test_a_claims_verdict_follows_its_rule(tmp_path: Path, check: dict, gate: dict | None, verdict: str):
    from legged_firl.study.claims import evaluate_claim

    root = _claim_results(tmp_path)
    groups = {name: {"results": ["results"], "method": name} for name in ("firl", "ppo")}
    claim = {"id": "c", "task": "ramp_climb", "groups": groups, "check": [{"a": "firl", **check}]}
    if gate is not None:
        claim["gate"] = [{"group": "ppo", "metric": "eval.success_rate", "op": ">", "why": "no one arrives", **gate}]
    result = evaluate_claim(root, claim)
    assert result.verdict == verdict, result.checks
    assert result.budget == "0.0983M env steps, 3 seeds"
    if gate is not None:
        assert result.reason == "no one arrives: ppo's `eval.success_rate` is 1"


def test_welch_difference_matches_its_closed_form():
    from legged_firl.study.claims import welch_difference

    difference, low, high = welch_difference([1.0, 2.0, 3.0], [0.0, 1.0, 2.0])
    # va = vb = 1/3, df = (2/3)^2 / (2 · (1/3)^2 / 2) = 4, t(0.975, 4) = 2.776445
    assert difference == pytest.approx(1.0)
    assert (low, high) == pytest.approx((1.0 - 2.776445 * (2.0 / 3.0) ** 0.5, 1.0 + 2.776445 * (2.0 / 3.0) ** 0.5))
    assert welch_difference([1.0, 1.0], [0.0, 0.0]) == (1.0, 1.0, 1.0)  # no spread: a point


def test_generated_blocks_are_replaced_and_unknown_ones_refused():
    from legged_firl.study.publish import fill_blocks

    text = "prose\n<!-- generated: verdicts -->\nold table\n<!-- end generated -->\nmore prose\n"
    assert fill_blocks(text, {"verdicts": "| new |\n"}) == text.replace("old table\n", "| new |\n")
    with pytest.raises(InputError, match=r"generated blocks \['runs'\] are not made"):
        fill_blocks(text.replace("verdicts", "runs"), {"verdicts": ""})


def test_the_published_tables_regenerate_byte_for_byte(tmp_path: Path):
    """Every table under docs/results/ and every generated block of docs/RESULTS.md is what
    `study.py report` makes from the committed summaries now, and no other table is there."""
    from legged_firl.study.publish import OUT_DIR, README, RESULTS_DOC, fill_blocks, regenerate

    blocks = regenerate(ROOT, tmp_path, figures=False)
    made = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.suffix in (".md", ".csv"))
    published = sorted(
        p.relative_to(ROOT / OUT_DIR) for p in (ROOT / OUT_DIR).rglob("*") if p.suffix in (".md", ".csv")
    )
    assert made == published
    for path in made:
        assert (tmp_path / path).read_bytes() == (ROOT / OUT_DIR / path).read_bytes(), path
    doc = (ROOT / RESULTS_DOC).read_text(encoding="utf-8")
    first_screen = "\n".join(doc.splitlines()[:60])
    assert "<!-- generated: verdicts -->" in first_screen and "<!-- end generated -->" in first_screen
    assert fill_blocks(doc, blocks) == doc
    readme = (ROOT / README).read_text(encoding="utf-8")
    assert "<!-- generated: readme_verdicts -->" in readme and fill_blocks(readme, blocks) == readme


def test_every_figure_the_docs_cite_is_committed_and_small():
    """Figures under docs/results/ are ignored unless a doc cites them (.gitignore lets those through)."""
    import re

    cited = {
        m for doc in (ROOT / "docs").glob("*.md") for m in re.findall(r"\((results/[^)]+\.png)\)", doc.read_text())
    }
    assert cited
    for figure in sorted(cited):
        path = ROOT / "docs" / figure
        assert path.is_file() and path.stat().st_size <= 300_000, figure
        ignored = subprocess.run(["git", "check-ignore", "-q", str(path)], cwd=ROOT)
        assert ignored.returncode == 1, f"{figure} is cited but ignored by .gitignore"


def _test_claim(claim_id: str, family: str) -> dict:
    """A claim resting on one fixed-before test: firl's cvar_cost below ppo's (3 vs 3 seeds: p = 1/20)."""
    test = {"results": ["results"], "a": ["ppo"], "b": ["firl"], "metric": "eval.cvar_cost", "alpha": 0.1}
    if family:
        test["family"] = family
    return {"id": claim_id, "task": "ramp_climb", "check": [{"test": test}]}


def test_a_family_of_tests_is_holm_adjusted_and_the_verdicts_follow(tmp_path: Path):
    from legged_firl.study.claims import apply_families, evaluate_claim

    root = _claim_results(tmp_path)  # every firl cvar below every ppo cvar: one-sided exact p = 1 / C(6, 3)
    alone = apply_families([evaluate_claim(root, _test_claim("alone", ""))])
    assert alone[0].verdict == "holds" and alone[0].checks[0].p_value == pytest.approx(0.05)
    family = apply_families([evaluate_claim(root, _test_claim(f"c{i}", "primary")) for i in range(3)])
    # three tests at p = 0.05 each: Holm multiplies the smallest by 3 → 0.15 > α = 0.1 for all of them
    assert [r.verdict for r in family] == ["inconclusive"] * 3
    assert all("Holm p = 0.150 (3 tests)" in r.checks[0].ours for r in family)
    pair = apply_families([evaluate_claim(root, _test_claim(f"c{i}", "primary")) for i in range(2)])
    assert [r.verdict for r in pair] == ["inconclusive"] * 2  # 2 · 0.05 = 0.1 is not below 0.1
    assert pair[0].checks[0].ours.endswith("Holm p = 0.100 (2 tests)")


def test_an_untestable_member_of_a_family_still_counts_in_holms_correction(tmp_path: Path):
    """A plan fixes three hypotheses; where one cannot be tested (too few runs satisfy its ``given``), Holm
    still corrects over three (the untestable one as p = 1), not over the two that could be tested."""
    from legged_firl.errors import InputError
    from legged_firl.study.claims import apply_families, evaluate_claim

    root = _claim_results(tmp_path)  # ppo cvar 6, 7, 8 > firl 3.0–3.2: each testable member p = 0.05

    def member(claim_id: str, **test: object) -> dict:
        claim = _test_claim(claim_id, "primary")
        claim["check"][0]["test"].update(alpha=0.12, **test)
        return claim

    short = member("energy", given="eval.cvar_cost<7.5", min_kept=3)  # keeps ppo 2 of 3 (6, 7), firl 3
    results = apply_families([evaluate_claim(root, c) for c in (member("a"), member("b"), short)])
    assert "kept 2 vs 3 (fewer than 3): not testable" in results[2].checks[0].ours
    assert results[2].verdict == "inconclusive"
    # 0.05 · 3 = 0.15 ≥ 0.12: over the two testable ones alone it would be 0.05 · 2 = 0.10 < 0.12 and hold
    assert [r.verdict for r in results[:2]] == ["inconclusive", "inconclusive"]
    assert all("Holm p = 0.150 (3 tests)" in r.checks[0].ours for r in results[:2])
    pair = apply_families([evaluate_claim(root, c) for c in (member("a"), member("b"))])
    assert [r.verdict for r in pair] == ["holds", "holds"]
    # without min_kept the same condition is testable on 2 vs 3 runs (p = 1 / C(5, 2) = 0.1)
    loose = evaluate_claim(root, member("energy", given="eval.cvar_cost<7.5"))
    assert loose.checks[0].p_value == pytest.approx(0.1)
    for bad in (0, "3", True):
        with pytest.raises(InputError, match="min_kept"):
            evaluate_claim(root, member("bad", min_kept=bad))


def test_a_test_for_less_reads_as_less_and_gives_the_same_p(tmp_path: Path):
    from legged_firl.study.claims import evaluate_claim

    root = _claim_results(tmp_path)
    greater = evaluate_claim(root, _test_claim("g", ""))  # ppo > firl
    claim = _test_claim("l", "")
    claim["check"][0]["test"].update(a=["firl"], b=["ppo"], alternative="less")
    less = evaluate_claim(root, claim)
    assert less.checks[0].p_value == pytest.approx(greater.checks[0].p_value) == pytest.approx(0.05)
    assert less.checks[0].text.endswith("firl < ppo") and greater.checks[0].text.endswith("ppo > firl")
    assert less.verdict == greater.verdict == "holds"


def _git(root: Path, *args: str) -> None:
    import subprocess

    ident = ["-c", "user.name=t", "-c", "user.email=t@t", "-c", "commit.gpgsign=false"]
    subprocess.run(["git", "-C", str(root), *ident, *args], check=True, capture_output=True)


def test_a_claim_counts_only_runs_made_under_its_plan(tmp_path: Path):
    import hashlib

    from legged_firl.study.claims import evaluate_claim

    root = _claim_results(tmp_path)
    plan_file = root / "docs" / "study-plan.md"
    plan_file.parent.mkdir()
    plan_file.write_text("# plan\nthe primary test is fixed here\n")
    digest = hashlib.sha256(plan_file.read_bytes()).hexdigest()
    claim = {**_test_claim("c", ""), "plan": "docs/study-plan.md"}
    done_files = sorted((root / "results").glob("ramp_climb/*/seed*/run.json"))
    assert len(done_files) == 6

    def stamp(files, value):
        for f in files:
            info = json.loads(f.read_text())
            info["plan_sha256"] = value
            f.write_text(json.dumps(info))

    result = evaluate_claim(root, claim)
    assert result.verdict == "inconclusive" and result.reason.startswith("6 run(s) not made under docs/study-plan.md")
    stamp(done_files, digest)
    result = evaluate_claim(root, claim)  # the right hash, but no history to show the plan came first
    assert result.verdict == "inconclusive" and "is not a git work tree" in result.reason
    _git(root, "init", "-q")
    assert "plan docs/study-plan.md is not committed" in evaluate_claim(root, claim).reason
    _git(root, "add", "docs")
    _git(root, "commit", "-q", "-m", "plan")
    assert evaluate_claim(root, claim).verdict == "holds"  # summaries not committed yet: newer than the plan
    _git(root, "add", "results")
    _git(root, "commit", "-q", "-m", "runs")
    assert evaluate_claim(root, claim).verdict == "holds"
    stamp(done_files[:1], "0" * 64)  # one run made under another version of the plan
    result = evaluate_claim(root, claim)
    assert result.verdict == "inconclusive" and "1 run(s) not made under" in result.reason
    plan_file.write_text("# plan, edited after the runs\n")
    assert "6 run(s)" in evaluate_claim(root, claim).reason


def test_a_plan_committed_with_or_after_its_runs_confirms_nothing(tmp_path: Path):
    import hashlib

    from legged_firl.study.claims import evaluate_claim

    root = _claim_results(tmp_path)
    plan_file = root / "docs" / "study-plan.md"
    plan_file.parent.mkdir()
    plan_file.write_text("# plan\n")
    claim = {**_test_claim("c", ""), "plan": "docs/study-plan.md"}
    done_files = sorted((root / "results").glob("ramp_climb/*/seed*/run.json"))
    for f in done_files:
        f.write_text(json.dumps({**json.loads(f.read_text()), "plan_sha256": hashlib.sha256(b"# plan\n").hexdigest()}))
    _git(root, "init", "-q")
    _git(root, "add", "results/ramp_climb/ppo")  # three summaries first, then the plan with the other three
    _git(root, "commit", "-q", "-m", "runs")
    _git(root, "add", "-A")
    _git(root, "commit", "-q", "-m", "plan and runs")
    result = evaluate_claim(root, claim)
    assert result.verdict == "inconclusive"
    assert result.reason.startswith("6 run summary(ies) committed before or with docs/study-plan.md")
    plan_file.write_text("# plan\n\n")  # uncommitted edit (its hash no longer matches either)
    assert "6 run(s) not made under" in evaluate_claim(root, claim).reason


def test_run_json_records_the_plan_the_run_was_trained_under(tmp_path: Path):
    scripts = _fake_scripts(tmp_path)
    budget = dict(tasks=["sloped_hopper_12"], methods=["ppo"], seeds=[0], env_steps=98_304 * 3, num_envs=4096)
    (one,) = _plan(tmp_path, **budget, conditions=["eval"])
    assert runner.execute_run(one, scripts, {"card": "cpu", "commit": "x", "plan_sha256": "ab" * 32}).status == "ok"
    assert json.loads((one.result_dir / layout.DONE_FILE).read_text())["plan_sha256"] == "ab" * 32
    (other,) = _plan(tmp_path / "no_plan", **budget, conditions=["eval"])
    assert runner.execute_run(other, scripts, {"card": "cpu", "commit": "x"}).status == "ok"
    assert "plan_sha256" not in json.loads((other.result_dir / layout.DONE_FILE).read_text())
    assert "train_graphs" not in json.loads((other.result_dir / layout.DONE_FILE).read_text())
    # the update graph is a speed option: recorded as trained, and no --set variant of the defaults
    (fast,) = _plan(tmp_path / "update_graph", **budget, conditions=["eval"], update_graph=True)
    argv = plan.train_argv(fast, scripts)
    assert argv[argv.index("--set") + 1] == "algo.update_graph=true" and fast.extra_sets == ()
    assert runner.execute_run(fast, scripts, {"card": "cpu", "commit": "x"}).status == "ok"
    info = json.loads((fast.result_dir / layout.DONE_FILE).read_text())
    assert info["train_graphs"] == ["update"] and info["extra_sets"] == []
    assert (fast.result_dir / "eval" / "metrics.json").is_file()
    assert not (fast.result_dir / "eval" / SWEEP_POINT_FILE).exists()
    done = run_main(
        "study.py",
        "run",
        "--tasks",
        "ramp_climb",
        "--methods",
        "ppo",
        "--env-steps",
        "98304",
        "--work",
        str(tmp_path / "w"),
        "--plan",
        str(tmp_path / "missing.md"),
        "--dry-run",
    )
    assert done.returncode == 2 and "--plan" in done.stderr and len(done.stderr.strip().splitlines()) == 1


def test_a_report_links_a_figure_only_where_git_keeps_it(tmp_path: Path):
    """Outside git, or where .gitignore lets the figure through, a link; where git ignores it, its name."""
    from legged_firl.study.report import figure_ref

    assert figure_ref(tmp_path, "ramp_climb/curves.png") == "[ramp_climb/curves.png](ramp_climb/curves.png)"
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / ".gitignore").write_text("*.png\n!/kept/curves.png\n")
    assert figure_ref(tmp_path, "ramp_climb/curves.png").startswith("`ramp_climb/curves.png` (drawn by")
    assert figure_ref(tmp_path, "kept/curves.png") == "[kept/curves.png](kept/curves.png)"
    assert figure_ref(tmp_path / "not" / "made", "yet/curves.png").startswith("`yet/curves.png`")  # asked higher up


def _arm_run(root: Path, method: str, seed: int, success: float, sets: list[str]) -> None:
    run = root / "staircase" / method / f"seed{seed}"
    (run / "eval").mkdir(parents=True)
    report = {"run": {"task": "staircase", "algo": method, "seed": seed}, "success_rate": success}
    (run / "eval" / "metrics.json").write_text(json.dumps(report))
    info = {"task": "staircase", "method": method, "seed": seed, "num_envs": 8192, "env_steps": 1, "extra_sets": sets}
    (run / layout.DONE_FILE).write_text(json.dumps(info))


def _stairs_rule(*arms: dict, **keys: str) -> dict:
    return {
        "out": "x",
        "task": "staircase",
        "metric": "eval.success_rate",
        "methods": ["ppo", "firl"],
        "seeds": [0, 1],
        "arms": list(arms),
        **keys,
    }


def test_an_ablation_rule_chooses_the_highest_worst_seed_once_no_arm_that_could_still_win_lacks_runs(tmp_path: Path):
    from legged_firl.study.rules import choice, load_arms, rule_markdown

    for method, seed, success in [("ppo", 0, 1.0), ("ppo", 1, 0.9), ("firl", 0, 0.8), ("firl", 1, 0.95)]:
        _arm_run(tmp_path / "b", method, seed, success, ["algo.entropy_coef=0.01"])
    for method, seed, success in [("ppo", 0, 1.0), ("ppo", 1, 0.99)]:
        _arm_run(tmp_path / "c", method, seed, success, ["algo.min_std=0.25"])
    rule = _stairs_rule(
        {"name": "(b)", "variant": "algo.entropy_coef=0.01", "results": ["b"], "not_kept": []},
        {"name": "(c)", "variant": "algo.min_std=0.25", "results": ["c"]},
        {"name": "(e)", "variant": "algo.max_std=0.5", "results": ["e"]},  # not run yet
    )
    arms = load_arms(tmp_path, rule)
    assert [arm.worst for arm in arms[:2]] == [0.8, 0.99] and math.isnan(arms[2].worst)
    chosen, open_ = choice(arms)
    assert chosen is None and open_ == {"(b)": True, "(c)": True, "(e)": True}
    text = rule_markdown(rule, arms)
    assert "**Not chosen yet**: (c) lacks firl 0, firl 1; (e) lacks ppo 0, ppo 1, firl 0, firl 1." in text
    assert "| (c) | `algo.min_std=0.25` | 1 | 0.99 | not run | not run | 0.99 | yes |" in text
    # (c)'s first FiRL seed ties (b)'s complete worst: (c), listed after it, can no longer be chosen whatever its
    # last seed gives, so (b) is chosen before (c) has all its runs — once (e), which could still win, is dropped.
    _arm_run(tmp_path / "c", "firl", 0, 0.8, ["algo.min_std=0.25"])
    assert choice(load_arms(tmp_path, rule)) == (None, {"(b)": True, "(c)": False, "(e)": True})
    # Only the runs that could still change the choice are asked for: (e)'s, not (c)'s last seed.
    assert "**Not chosen yet**: (e) lacks ppo 0, ppo 1, firl 0, firl 1.\n" in rule_markdown(
        rule, load_arms(tmp_path, rule)
    )
    early = {**rule, "arms": rule["arms"][:2]}
    chosen, open_ = choice(load_arms(tmp_path, early))
    assert chosen is not None and chosen.name == "(b)" and open_ == {"(b)": True, "(c)": False}
    assert (
        "**Chosen: (b)** (`algo.entropy_coef=0.01`), worst seed 0.8; decided before (c) had all its runs: a worst "
        "seed can only fall as seeds are added." in rule_markdown(early, load_arms(tmp_path, early))
    )
    shutil.rmtree(tmp_path / "c" / "staircase" / "firl")
    # (c) complete below (b)? No: (c)'s FiRL seeds land, its worst falls to 0.7 — (b) is chosen, with (e) dropped.
    for seed, success in [(0, 0.7), (1, 1.0)]:
        _arm_run(tmp_path / "c", "firl", seed, success, ["algo.min_std=0.25"])
    rule["arms"] = rule["arms"][:2]
    chosen, open_ = choice(load_arms(tmp_path, rule))
    assert chosen is not None and chosen.name == "(b)" and open_ == {"(b)": True, "(c)": False}
    # A tie goes to the arm listed first; a run named as not kept is left out of the worst seed, and said so.
    rule["arms"] = [rule["arms"][1], {**rule["arms"][0], "not_kept": ["firl 0"]}]
    shutil.rmtree(tmp_path / "b" / "staircase" / "firl" / "seed0")
    for seed, success in [(0, 0.9), (1, 0.9)]:
        shutil.rmtree(tmp_path / "c" / "staircase" / "firl" / f"seed{seed}")
        _arm_run(tmp_path / "c", "firl", seed, success, ["algo.min_std=0.25"])
    text = rule_markdown(rule, load_arms(tmp_path, rule))
    assert "**Chosen: (c)** (`algo.min_std=0.25`), worst seed 0.9 (over the kept runs; 1 run not kept)." in text
    assert "| (b) | `algo.entropy_coef=0.01` | 1 | 0.9 | not kept | 0.95 | 0.9 | no |" in text
    # A run of another variant in an arm's folder is refused.
    _arm_run(tmp_path / "c", "ppo", 2, 1.0, ["algo.min_std=0.3"])
    rule["seeds"] = [0, 1, 2]
    with pytest.raises(InputError, match="variant 'algo.min_std=0.3'"):
        load_arms(tmp_path, rule)


def test_an_ablation_rule_drops_an_arm_whose_screen_run_scores_zero(tmp_path: Path):
    from legged_firl.study.rules import choice, load_arms, rule_markdown

    _arm_run(tmp_path / "a", "ppo", 0, 0.0, [])
    _arm_run(tmp_path / "b", "ppo", 0, 0.5, ["algo.entropy_coef=0.01"])
    rule = _stairs_rule(
        {"name": "(a)", "variant": "", "results": ["a"]},
        {"name": "(b)", "variant": "algo.entropy_coef=0.01", "results": ["b"]},
        screen="ppo 0",
    )
    arms = load_arms(tmp_path, rule)
    assert [(arm.dropped, arm.missing) for arm in arms] == [(True, ()), (False, (("ppo", 1), ("firl", 0), ("firl", 1)))]
    # (a) dropped, (b) is the only arm left and its screen is in: chosen, whatever its other runs give.
    assert choice(arms) == (arms[1], {"(a)": False, "(b)": True})
    text = rule_markdown(rule, arms)
    assert "| (a) | `defaults` | 0 | not run | not run | not run | 0 | dropped at the screen |" in text
    assert "**Chosen: (b)** (`algo.entropy_coef=0.01`), worst seed 0.5; decided before (b) had all its runs" in text
    # While (b)'s screen is not in, the screen could still drop it: nothing is chosen.
    shutil.rmtree(tmp_path / "b")
    _arm_run(tmp_path / "b", "ppo", 1, 0.5, ["algo.entropy_coef=0.01"])
    assert choice(load_arms(tmp_path, rule)) == (None, {"(a)": False, "(b)": True})
    assert "**Not chosen yet**: (b) lacks ppo 0, firl 0, firl 1." in rule_markdown(rule, load_arms(tmp_path, rule))
    # (b)'s runs land: chosen, though (a) — listed first, the tie-break's favourite — never ran its other seeds.
    _arm_run(tmp_path / "b", "ppo", 0, 0.5, ["algo.entropy_coef=0.01"])
    shutil.rmtree(tmp_path / "b" / "staircase" / "ppo" / "seed1")
    for method, seed in [("ppo", 1), ("firl", 0), ("firl", 1)]:
        _arm_run(tmp_path / "b", method, seed, 0.9, ["algo.entropy_coef=0.01"])
    chosen, _ = choice(load_arms(tmp_path, rule))
    assert chosen is not None and chosen.name == "(b)"
    # A screen that drops every arm chooses none, and says the task is unsolved at this budget.
    rule["arms"] = rule["arms"][:1]
    assert choice(load_arms(tmp_path, rule)) == (None, {"(a)": False})
    assert "**None chosen**: the screen (ppo 0) dropped every arm" in rule_markdown(rule, load_arms(tmp_path, rule))
    with pytest.raises(InputError, match="screen 'ppo 7'"):
        load_arms(tmp_path, {**rule, "screen": "ppo 7"})


def test_an_arm_at_the_metrics_floor_loses_to_every_settled_arm_listed_before_it(tmp_path: Path):
    """With ``floor = 0``, an arm at 0 % can at best tie an earlier arm, and ties go first: once the screen can no
    longer drop that earlier arm, the floored one is out, and a single arm left is chosen with runs missing."""
    from legged_firl.study.rules import choice, load_arms, rule_markdown

    beam = "terrain.params.difficulty.rows=[1.0,0.5]"
    _arm_run(tmp_path / "a", "ppo", 0, 0.0, [])
    _arm_run(tmp_path / "b", "ppo", 1, 0.9, [beam])
    _arm_run(tmp_path / "d", "ppo", 1, 0.935, [beam, "algo.max_std=0.5"])
    _arm_run(tmp_path / "d", "firl", 0, 0.0, [beam, "algo.max_std=0.5"])
    arms = [
        {"name": "(a)", "variant": "", "results": ["a"]},
        {"name": "(b)", "variant": beam, "results": ["b"], "not_kept": ["ppo 0"]},
        {"name": "(d)", "variant": f"algo.max_std=0.5,{beam}", "results": ["d"], "not_kept": ["ppo 0"]},
    ]
    rule = _stairs_rule(*arms, screen="ppo 0", floor=0.0)
    chosen, open_ = choice(load_arms(tmp_path, rule), 0.0)
    assert chosen is not None and chosen.name == "(b)" and open_ == {"(a)": False, "(b)": True, "(d)": False}
    assert (
        f"**Chosen: (b)** (`{beam}`), worst seed 0.9 (over the kept runs; 2 runs not kept); decided before (b), (d)"
        " had all their runs: a worst seed can only fall as seeds are added, and none below the metric's floor 0."
    ) in rule_markdown(rule, load_arms(tmp_path, rule))
    # Without the floor the rule cannot tell: (d) might still end above (b).
    assert choice(load_arms(tmp_path, rule))[0] is None
    # While the screen may still drop (b) (its screen run neither in nor named not kept), (d) stays open.
    unsettled = _stairs_rule(arms[0], {**arms[1], "not_kept": []}, arms[2], screen="ppo 0", floor=0.0)
    assert choice(load_arms(tmp_path, unsettled), 0.0) == (None, {"(a)": False, "(b)": True, "(d)": True})
    with pytest.raises(InputError, match="floor '0' is not allowed"):
        rule_markdown({**rule, "floor": "0"}, load_arms(tmp_path, rule))


def _budget_run(root: Path, seed: int, curve: dict[int, float], iterations: int) -> None:
    """A budget-finding run's summary: ``curve`` maps checkpoint N (model_N.pt) → success; the final one is ``iterations``."""
    run = root / "ramp_climb" / "ppo" / f"seed{seed}"
    for name, value in [("eval", curve.pop(iterations - 1))] + [(f"checkpoints/it{n}", v) for n, v in curve.items()]:
        (run / name).mkdir(parents=True)
        (run / name / "metrics.json").write_text(json.dumps({"success_rate": value}))
    done = {
        "iterations": iterations,
        "env_steps": iterations * 8192 * 24,
        "extra_sets": [],
        "card": "C",
        "commit": "abc",
    }
    done["checkpoint_evals"] = {str(n): {"condition": "eval"} for n in curve}
    (run / layout.DONE_FILE).write_text(json.dumps(done))


def test_a_budget_is_the_margin_times_the_latest_first_crossing_over_the_seeds(tmp_path: Path):
    from legged_firl.study.budget import budget_iterations, budget_markdown, load_curves

    spec = {
        "out": "x",
        "task": "ramp_climb",
        "results": ["b"],
        "method": "ppo",
        "seeds": [0, 1, 2],
        "metric": "success_rate",
        "threshold": 0.9,
        "margin": 1.25,
    }
    _budget_run(tmp_path / "b", 0, {50: 0.95, 100: 0.85, 199: 1.0}, 200)  # crosses at 51: the first crossing counts
    _budget_run(tmp_path / "b", 1, {50: 0.2, 100: 0.9, 199: 1.0}, 200)  # exactly at the threshold: 101
    curves = load_curves(tmp_path, spec)
    assert curves[0].points == ((51, 0.95), (101, 0.85), (200, 1.0)) and curves[1].first_crossing(0.9) == 101
    assert budget_iterations(curves, spec) is None  # seed 2 not run
    assert "| 2 | not run | – | – |" in budget_markdown(spec, curves)
    _budget_run(tmp_path / "b", 2, {50: 0.0, 100: 0.5, 199: 0.8}, 200)
    text = budget_markdown(spec, load_curves(tmp_path, spec))
    assert "| 2 | 51 → 0, 101 → 0.5, 200 → 0.8 | not reached | C, abc |" in text
    assert "**No budget yet**: seed 2 not run or not crossed." in text
    shutil.rmtree(tmp_path / "b" / "ramp_climb" / "ppo" / "seed2")
    _budget_run(tmp_path / "b", 2, {50: 0.0, 100: 0.5, 199: 0.91}, 200)
    curves = load_curves(tmp_path, spec)
    assert budget_iterations(curves, spec) == 250  # ⌈1.25 × 200⌉
    assert "**Budget: 250 iterations = 49,152,000 env steps** for every method on `ramp_climb`." in budget_markdown(
        spec, curves
    )
    # The committed ramp_climb budget runs give the budget the plan records: 101 iterations to cross, 127 with the margin.
    ramp = {**spec, "results": ["results/ramp_climb_budget"]}
    assert budget_iterations(load_curves(ROOT, ramp), ramp) == 127
    # A run trained with a --set is no budget run of the task; an unknown key is refused.
    done = tmp_path / "b" / "ramp_climb" / "ppo" / "seed2" / layout.DONE_FILE
    done.write_text(json.dumps({**json.loads(done.read_text()), "extra_sets": ["algo.min_std=0.25"]}))
    with pytest.raises(InputError, match="algo.min_std=0.25"):
        load_curves(tmp_path, spec)
    with pytest.raises(InputError, match=r"\['seed'\]"):
        load_curves(tmp_path, {**spec, "seed": 0})


def test_study_run_takes_each_tasks_generated_budget(tmp_path: Path):
    """``--env-steps budget``: ramp_climb's 127 iterations from its committed budget runs; none yet for the stairs."""
    args = ["--methods", "ppo,firl", "--seeds", "0-0", "--num-envs", "8192", "--work", str(tmp_path / "w")]
    args += ["--results", str(tmp_path / "r")]
    done = run_main("study.py", "run", "--tasks", "ramp_climb", "--env-steps", "budget", *args, "--dry-run")
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("127 iterations, 24969216 env steps") == 2
    stairs = run_main("study.py", "run", "--tasks", "ramp_climb,staircase", "--env-steps", "budget", *args, "--dry-run")
    assert stairs.returncode == 2 and "'staircase' has no budget yet" in stairs.stderr
    assert len(stairs.stderr.strip().splitlines()) == 1
    bad = run_main("study.py", "run", "--tasks", "ramp_climb", "--env-steps", "2e7", *args, "--dry-run")
    assert bad.returncode == 2 and "--env-steps '2e7' is not allowed" in bad.stderr
    none = run_main("study.py", "run", "--tasks", ",", "--env-steps", "budget", *args, "--dry-run")
    assert none.returncode == 2 and "--tasks ',' is not allowed" in none.stderr


def test_a_claim_at_budget_holds_its_runs_to_the_generated_budget_and_the_budget_runs_task(tmp_path: Path):
    """The committed ramp comparison passes (24,969,216 env steps, the budget runs' task settings); runs of another
    budget or with a task setting moved make the claim inconclusive, as does a task without a budget."""
    from legged_firl.study.claims import evaluate_claim
    from legged_firl.study.publish import SPEC_FILE, load_spec

    claim = next(c for c in load_spec(ROOT / SPEC_FILE)["claim"] if c["id"] == "ramp-cvar-budget")
    assert claim["at_budget"] and evaluate_claim(ROOT, claim).failed == ()
    # The same claim on a copy whose FiRL seed 3 trained with a heavier fall penalty: held to the budget runs' task.
    (tmp_path / SPEC_FILE).parent.mkdir(parents=True)
    (tmp_path / SPEC_FILE).write_text((ROOT / SPEC_FILE).read_text())
    for folder in ("results/ramp_budget", "results/ramp_climb_budget"):
        shutil.copytree(ROOT / folder, tmp_path / folder)
    config = tmp_path / "results/ramp_budget/ramp_climb/firl/seed3/config.json"
    moved = json.loads(config.read_text())
    moved["task"]["reward"]["fall_penalty"] += 1.0
    config.write_text(json.dumps(moved))
    result = evaluate_claim(tmp_path, claim)
    assert result.verdict == "inconclusive"
    assert result.failed == (
        "1 run(s) not of the budget runs' task settings: results/ramp_budget/ramp_climb/firl/seed3",
    )
    # The first round's runs (9.93M env steps) were not trained for the budget.
    short = {**claim, "groups": {name: {**group, "results": ["results"]} for name, group in claim["groups"].items()}}
    assert any("not trained for the budget, 24,969,216 env steps" in why for why in evaluate_claim(ROOT, short).failed)
    # A task without a budget yet: nothing to hold the runs to.
    stairs = {**claim, "task": "staircase", "check": claim["check"][1:]}
    stairs["groups"] = {name: {**group, "results": ["results"]} for name, group in claim["groups"].items()}
    assert (
        evaluate_claim(ROOT, stairs)
        .failed[-1]
        .startswith("no budget to hold its runs to: 'staircase' has no budget yet")
    )


def test_a_claim_without_runs_yet_is_inconclusive_and_stays_in_its_family(tmp_path: Path):
    """A pre-registered claim whose results folder is not made yet: inconclusive, saying which runs it lacks, its
    test p = 1 in the family's Holm correction; the README's table lists only the claims marked ``readme``."""
    from legged_firl.errors import InputError
    from legged_firl.study.claims import apply_families, evaluate_claim, readme_table

    root = _claim_results(tmp_path)
    testable = _test_claim("made", "primary")
    testable["check"][0]["test"]["alpha"] = 0.12
    later = _test_claim("later", "primary")
    later["check"][0]["test"]["results"] = ["results/round2"]
    later["groups"] = {name: {"results": ["results/round2"], "method": name} for name in ("firl", "ppo")}
    later["readme"] = True
    later.update(claim="FiRL later", evidence="study-plan.md")
    results = apply_families([evaluate_claim(root, c) for c in (testable, later)])
    assert results[1].verdict == "inconclusive" and results[1].budget == "not run yet"
    assert results[1].reason == "no finished run yet of firl, ppo in results/round2"
    assert results[1].checks[0].p_value == 1.0
    # 0.05 alone would hold at α = 0.12; over the family of two (the missing one as p = 1) Holm gives 0.1 < 0.12
    assert results[0].checks[0].ours.endswith("Holm p = 0.100 (2 tests)") and results[0].verdict == "holds"
    table = readme_table(results)
    assert "FiRL later | **inconclusive** | not run yet | [→](docs/study-plan.md)" in table
    assert table.count("\n") == 3  # header, rule, the one marked row
    with pytest.raises(InputError, match="readme 'yes' is not allowed"):
        evaluate_claim(root, {**later, "readme": "yes"})
