"""Reliability: every bad input one clear line and exit 2, NaN worlds reset, ``kill -9``
never loses a run, shared checkpoints run no code, same seed same result.

Cost control: the bad-input table runs the real ``scripts/train.py`` / ``scripts/play.py`` code
(argparse, ``main``, ``run_cli``) for every row inside ONE child interpreter (a fresh interpreter
per row would cost ~8 s of imports each); a few rows are also run as separate processes to check
what a shell sees. One small real checkpoint is trained once per module and the corrupt,
truncated, foreign and malicious ones are derived from it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch
from conftest import ROOT, run_script

pytestmark = pytest.mark.slow  # trainings and script runs: minutes on 2 cores

SCRIPTS = ROOT / "scripts"


def _error_lines(stderr: str) -> list[str]:
    """stderr's lines (warp's CUDA-driver warning is silenced on cpu, so it is not filtered here)."""
    return [line for line in stderr.strip().splitlines() if line]


# --------------------------------------------------------------------------------------------
# Fixtures: one real checkpoint, files derived from it, a task package with broken task files.


@pytest.fixture(scope="module")
def base_ckpt(tmp_path_factory) -> Path:
    """train.py's code path in this interpreter (a fresh one costs ~8 s of imports)."""
    from legged_firl.training import TrainRequest, plan_training, train

    run_dir = tmp_path_factory.mktemp("base") / "run"
    train(plan_training(TrainRequest(task="flat", num_envs=8, max_iterations=1, run_dir=str(run_dir))))
    return run_dir / "model_0.pt"


class _CreatesFile:
    """Unpickling this calls ``open(path, "w")``: a stand-in for any code a crafted checkpoint runs."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


@pytest.fixture(scope="module")
def files(base_ckpt: Path, tmp_path_factory) -> dict[str, Path]:
    """Bad checkpoints (all from the real one) and a marker file a malicious one would create."""
    d = tmp_path_factory.mktemp("ckpts")
    good = torch.load(base_ckpt, weights_only=True)
    raw = base_ckpt.read_bytes()
    out = {"good": base_ckpt, "missing": d / "no_such_model.pt"}

    out["truncated"] = d / "truncated.pt"
    out["truncated"].write_bytes(raw[: len(raw) // 2])
    out["garbage"] = d / "garbage.pt"
    out["garbage"].write_bytes(b"this is not a checkpoint\n" * 64)
    out["empty"] = d / "empty.pt"
    out["empty"].write_bytes(b"")
    out["bad_opcode"] = d / "bad_opcode.pt"
    out["bad_opcode"].write_bytes(b"xyz" * 10)
    out["not_a_dict"] = d / "not_a_dict.pt"
    torch.save(torch.zeros(3), out["not_a_dict"])

    def variant(name: str, edit) -> None:
        ckpt = torch.load(base_ckpt, weights_only=True)
        edit(ckpt)
        out[name] = d / f"{name}.pt"
        torch.save(ckpt, out[name])

    variant("foreign_task", lambda c: c["infos"].update(task="ramp_climb"))
    variant("foreign_obs", lambda c: c["infos"]["obs_dims"].update(actor=c["infos"]["obs_dims"]["actor"] + 3))
    first = next(k for k, v in good["actor_state_dict"].items() if v.ndim == 2)

    def widen(c):
        w = c["actor_state_dict"][first]
        c["actor_state_dict"][first] = torch.zeros(w.shape[0], w.shape[1] + 3)

    variant("misfit_weights", widen)
    variant("plain_rsl_rl", lambda c: c.update(infos=None))

    marker = d / "PWNED"
    out["marker"] = marker
    # The crafted file is really dangerous: an ordinary unpickling creates the marker ...
    probe = d / "probe.pt"
    torch.save({"actor_state_dict": {}, "payload": _CreatesFile(marker)}, probe)
    torch.load(probe, weights_only=False)
    assert marker.exists()
    marker.unlink()
    # ... and this one, with a real model in it, is what the CLIs are handed.
    evil = torch.load(base_ckpt, weights_only=True)
    evil["infos"]["payload"] = _CreatesFile(marker)
    out["malicious"] = d / "malicious.pt"
    torch.save(evil, out["malicious"])
    return out


@pytest.fixture(scope="module")
def task_site(tmp_path_factory) -> Path:
    """A tmp installed package that registers broken task files through the ``legged_firl.tasks`` entry point."""
    site = tmp_path_factory.mktemp("site")
    tasks = site / "reliab_tasks" / "tasks"
    tasks.mkdir(parents=True)
    (site / "reliab_tasks" / "__init__.py").write_text(
        "from pathlib import Path\nTASK_DIR = Path(__file__).parent / 'tasks'\n"
    )
    flat = (ROOT / "tasks" / "flat.toml").read_text()
    (tasks / "bad_key.toml").write_text(flat.replace("[reward]\n", "[reward]\nspeed = 3.0\n"))
    (tasks / "bad_type.toml").write_text(flat.replace("progress = 2.0", 'progress = "fast"'))
    (tasks / "evil_name.toml").write_text('name = "../../evil"\n' + flat)
    dist = site / "reliab_tasks-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: reliab-tasks\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[legged_firl.tasks]\nreliab = reliab_tasks:TASK_DIR\n")
    return site


# --------------------------------------------------------------------------------------------
# 1 + 4. The bad-input table.

INJECTED = "__import__('os').system('touch {marker}')"

# (id, script, argv, substrings the one stderr line must contain). {name} is a file from `files`;
# {run} a fresh --run-dir and {out} a fresh --out that must not exist afterwards.
BAD_INPUTS = [
    ("unknown_task", "train.py", ["--task", "moon_walk"], ["moon_walk", "known tasks", "flat"]),
    ("unknown_algo", "train.py", ["--algo", "sac"], ["'sac'", "allowed", "firl", "ppo"]),
    ("alpha_above_1", "train.py", ["--algo", "firl", "--set", "algo.alpha=1.5"], ["alpha=1.5", "(0, 1]"]),
    ("alpha_zero", "train.py", ["--algo", "firl", "--set", "algo.alpha=0"], ["alpha=0", "(0, 1]"]),
    ("cost_weight_negative", "train.py", ["--set", "cost.w_drift=-1"], ["w_drift", "-1", ">= 0"]),
    ("cost_weight_nan", "train.py", ["--set", "cost.w_drift=nan"], ["w_drift", "NaN"]),
    ("num_envs_zero", "train.py", ["--num-envs", "0"], ["--num-envs 0", "[1, 1048576]"]),
    ("num_envs_negative", "train.py", ["--num-envs", "-4"], ["--num-envs -4", "[1, 1048576]"]),
    ("num_envs_oversized", "train.py", ["--num-envs", "2000000"], ["--num-envs 2000000", "[1, 1048576]"]),
    ("seed_negative", "train.py", ["--seed", "-1"], ["--seed -1", "[0, 4294967295]"]),
    ("seed_oversized", "train.py", ["--seed", "4294967296"], ["--seed 4294967296", "[0, 4294967295]"]),
    ("num_envs_not_int", "train.py", ["--num-envs", "many"], ["--num-envs", "'many'", "int"]),
    ("rollout_graph_cpu", "train.py", ["--rollout-graph"], ["--rollout-graph", "CUDA", "cpu"]),
    ("max_iterations_negative", "train.py", ["--max-iterations", "-1"], ["--max-iterations -1", "[0, 1000000000]"]),
    ("max_iterations_oversized", "train.py", ["--max-iterations", "10000000000"], ["10000000000", "[0, 1000000000]"]),
    ("save_interval_zero", "train.py", ["--save-interval", "0"], ["--save-interval 0", "[1, 1000000000]"]),
    ("save_interval_oversized", "train.py", ["--save-interval", "10000000000"], ["--save-interval", "[1, 1000000000]"]),
    ("time_limit_zero", "train.py", ["--time-limit-min", "0"], ["--time-limit-min 0", "(0, 1e+07]"]),
    ("time_limit_nan", "train.py", ["--time-limit-min", "nan"], ["--time-limit-min nan", "(0, 1e+07]"]),
    ("time_limit_inf", "train.py", ["--time-limit-min", "inf"], ["--time-limit-min inf", "(0, 1e+07]"]),
    (
        "set_terrain_seed_oversized",
        "train.py",
        ["--set", "terrain.seed=4294967296"],
        ["terrain.seed=4294967296", "[0, 4294967295]"],
    ),
    ("set_episode_length_inf", "train.py", ["--set", "episode_length_s=inf"], ["episode_length_s=inf", "(0, 1e+06]"]),
    (
        "set_decimation_huge",
        "train.py",
        ["--set", "control_decimation=1000000000000"],
        ["control_decimation=", "[1, 1000]"],
    ),
    ("set_history_huge", "train.py", ["--set", "estimator.history=100000"], ["estimator.history=100000", "[3, 1000]"]),
    (
        "set_initial_row_negative",
        "train.py",
        ["--set", "curriculum.initial_max_row=-1"],
        ["initial_max_row=-1", "[0, "],
    ),
    (
        "set_shaping_steps_negative",
        "train.py",
        ["--set", "reward.shaping_anneal_steps=-1"],
        ["shaping_anneal_steps=-1", "[1, "],
    ),
    ("set_learning_rate_inf", "train.py", ["--set", "algo.learning_rate=inf"], ["algo.learning_rate=inf", "(0, 1]"]),
    (
        "set_epochs_huge",
        "train.py",
        ["--set", "algo.num_learning_epochs=1000000000000"],
        ["num_learning_epochs", "[1, 1000]"],
    ),
    (
        "set_mini_batches_too_many",
        "train.py",
        ["--set", "algo.num_mini_batches=1000"],
        ["num_mini_batches=1000", "192 transitions"],
    ),
    (
        "set_quantiles_huge",
        "train.py",
        ["--algo", "firl", "--set", "algo.num_quantiles=100000000"],
        ["num_quantiles", "[1, 10000]"],
    ),
    ("set_layer_huge", "train.py", ["--set", "algo.hidden_dims=[100000000]"], ["hidden_dims", "[1, 100000]"]),
    ("resume_missing", "train.py", ["--resume", "{missing}"], ["no_such_model.pt", "does not exist"]),
    ("resume_truncated", "train.py", ["--resume", "{truncated}"], ["truncated.pt", "truncated or corrupt"]),
    ("resume_garbage", "train.py", ["--resume", "{garbage}"], ["garbage.pt", "truncated or corrupt"]),
    ("resume_empty", "train.py", ["--resume", "{empty}"], ["empty.pt", "truncated or corrupt"]),
    (
        "resume_bad_opcode",
        "train.py",
        ["--resume", "{bad_opcode}"],
        ["bad_opcode.pt", "truncated or corrupt", "not a pickle"],
    ),
    (
        "resume_not_a_dict",
        "train.py",
        ["--resume", "{not_a_dict}"],
        ["not_a_dict.pt", "not an rsl-rl/legged_firl checkpoint"],
    ),
    (
        "resume_foreign_task",
        "train.py",
        ["--task", "flat", "--resume", "{foreign_task}"],
        ["task='ramp_climb'", "'flat'"],
    ),
    (
        "resume_foreign_obs",
        "train.py",
        ["--resume", "{foreign_obs}"],
        ["foreign_obs.pt", "obs_dims", "'actor': 51", "48"],
    ),
    ("resume_other_algo", "train.py", ["--algo", "firl", "--resume", "{good}"], ["algo='ppo'", "'firl'"]),
    (
        "resume_malicious",
        "train.py",
        ["--resume", "{malicious}"],
        ["malicious.pt", "refused", "would call io.open", "tensors"],
    ),
    ("play_missing", "play.py", ["--checkpoint", "{missing}"], ["no_such_model.pt", "does not exist"]),
    ("play_truncated", "play.py", ["--checkpoint", "{truncated}"], ["truncated.pt", "truncated or corrupt"]),
    ("play_garbage", "play.py", ["--checkpoint", "{garbage}"], ["garbage.pt", "truncated or corrupt"]),
    ("play_foreign_obs", "play.py", ["--checkpoint", "{foreign_obs}"], ["obs_dims", "'actor': 51", "48"]),
    (
        "play_misfit_weights",
        "play.py",
        ["--checkpoint", "{misfit_weights}"],
        ["misfit_weights.pt", "does not fit", "size mismatch"],
    ),
    (
        "play_plain_rsl_rl",
        "play.py",
        ["--checkpoint", "{plain_rsl_rl}"],
        ["plain_rsl_rl.pt", "not written by legged_firl"],
    ),
    (
        "play_malicious",
        "play.py",
        ["--checkpoint", "{malicious}"],
        ["malicious.pt", "refused", "would call io.open", "tensors"],
    ),
    ("play_episodes_zero", "play.py", ["--checkpoint", "{good}", "--episodes", "0"], ["--episodes 0", "[1, 10000000]"]),
    (
        "play_episodes_oversized",
        "play.py",
        ["--checkpoint", "{good}", "--episodes", "100000000"],
        ["--episodes", "[1, 10000000]"],
    ),
    ("play_num_envs_zero", "play.py", ["--checkpoint", "{good}", "--num-envs", "0"], ["--num-envs 0", "[1, 1048576]"]),
    ("play_seed_negative", "play.py", ["--checkpoint", "{good}", "--seed", "-1"], ["--seed -1", "[0, 4294967295]"]),
    (
        "play_seed_oversized",
        "play.py",
        ["--checkpoint", "{good}", "--seed", "4294967296"],
        ["--seed 4294967296", "[0, 4294967295]"],
    ),
    ("play_alpha", "play.py", ["--checkpoint", "{good}", "--alpha", "1.5"], ["--alpha 1.5", "(0, 1]"]),
    ("play_step_graph_cpu", "play.py", ["--checkpoint", "{good}", "--step-graph"], ["--step-graph", "CUDA", "'cpu'"]),
    (
        "play_alpha_not_conditioned",
        "play.py",
        ["--checkpoint", "{good}", "--alpha", "0.5"],
        ["alpha=0.5", "not trained alpha-conditioned"],
    ),
    ("play_alpha_nan", "play.py", ["--checkpoint", "{good}", "--alpha", "nan"], ["--alpha nan", "(0, 1]"]),
    (
        "play_eval_row_out_of_range",
        "play.py",
        ["--checkpoint", "{good}", "--set", "eval.row=3"],
        ["eval.row=3", "[-1, 0]"],
    ),
    (
        "play_eval_row_not_int",
        "play.py",
        ["--checkpoint", "{good}", "--set", "eval.row=top"],
        ["eval.row=top", "integer"],
    ),
    (
        "play_friction_scale_text",
        "play.py",
        ["--checkpoint", "{good}", "--set", "eval.friction_scale=abc"],
        ["eval.friction_scale=abc", "(0, 1000]"],
    ),
    (
        "play_action_noise_negative",
        "play.py",
        ["--checkpoint", "{good}", "--set", "eval.action_noise=-1"],
        ["eval.action_noise=-1", "[0, 1000]"],
    ),
    (
        "resume_frozen_terrain",
        "train.py",
        ["--resume", "{good}", "--set", "terrain.num_rows=3"],
        ["terrain.num_rows=3", "cannot change on resume", "fixed on resume"],
    ),
    (
        "resume_other_seed",
        "train.py",
        ["--resume", "{good}", "--seed", "5"],
        ["--seed 5", "cannot change on resume", "seed is 0"],
    ),
    ("benchmark_num_envs_zero", "benchmark.py", ["--num-envs", "64", "0"], ["--num-envs 0", "[1, 1048576]"]),
    ("benchmark_steps_oversized", "benchmark.py", ["--steps", "1000000000"], ["--steps 1000000000", "[1, 100000000]"]),
    (
        "benchmark_profile_steps_negative",
        "benchmark.py",
        ["--profile-steps", "-1"],
        ["--profile-steps -1", "[0, 100000000]"],
    ),
    (
        "benchmark_collision_sets_planar",
        "benchmark.py",
        ["--task", "sloped_hopper_12", "--collision-sets"],
        ["--collision-sets", "'sloped_hopper_12'", "planar"],
    ),
    ("benchmark_train_iterations_zero", "benchmark.py", ["--train-iterations", "0"], ["--train-iterations 0", "[1, "]),
    (
        "sweep_seed_oversized",
        "sweep.py",
        ["--task", "flat", "--algo", "ppo", "--seeds", "1,4294967296", "--dry-run"],
        ["--seeds 4294967296", "[0, 4294967295]"],
    ),
    (
        "sweep_seed_count_huge",
        "sweep.py",
        ["--task", "flat", "--algo", "ppo", "--seeds", "1000000000", "--dry-run"],
        ["--seeds 1000000000", "[1, 10000]"],
    ),
    (
        "sweep_num_envs_oversized",
        "sweep.py",
        ["--task", "flat", "--algo", "ppo", "--num-envs", "2000000", "--dry-run"],
        ["--num-envs 2000000", "[1, 1048576]"],
    ),
    (
        "sweep_parallel_huge",
        "sweep.py",
        ["--task", "flat", "--algo", "ppo", "--parallel", "100000", "--dry-run"],
        ["--parallel 100000", "[1, 1024]"],
    ),
    (
        "play_unknown_eval_key",
        "play.py",
        ["--checkpoint", "{good}", "--set", "eval.gravity=0"],
        ["eval.gravity", "allowed", "eval.row"],
    ),
    ("device_cuda", "train.py", ["--device", "cuda"], ["--device cuda", "no CUDA GPU", "allowed here: cpu"]),
    ("device_unknown", "train.py", ["--device", "tpu"], ["'tpu'", "allowed: cpu, cuda, cuda:I"]),
    ("play_device_cuda", "play.py", ["--checkpoint", "{good}", "--device", "cuda:0"], ["cuda:0", "no CUDA GPU"]),
    (
        "task_file_unknown_key",
        "train.py",
        ["--task", "bad_key"],
        ["bad_key", "unknown key 'reward.speed'", "allowed keys", "progress"],
    ),
    (
        "task_file_wrong_type",
        "train.py",
        ["--task", "bad_type"],
        ["bad_type", "reward.progress", "expected a number", "'fast'"],
    ),
    ("task_file_name_escapes", "train.py", ["--task", "evil_name"], ["evil_name", "'../../evil'"]),
    ("set_unknown_key", "train.py", ["--set", "reward.speed=3"], ["unknown key 'reward.speed'", "allowed keys"]),
    ("set_unknown_table", "train.py", ["--set", "nonsense.x=1"], ["nonsense", "allowed keys"]),
    (
        "set_wrong_type",
        "train.py",
        ["--set", "reward.progress=fast"],
        ["reward.progress", "expected a number", "'fast'"],
    ),
    ("set_not_key_value", "train.py", ["--set", "reward.progress"], ["'reward.progress'", "key=value"]),
    (
        "set_code_is_data",
        "train.py",
        ["--set", "reward.progress=" + INJECTED],
        ["reward.progress", "expected a number", "__import__"],
    ),
    ("set_unknown_algo_key", "train.py", ["--set", "algo.quantiles=7"], ["quantiles"]),
    ("task_path_escapes", "train.py", ["--task", "../../x"], ["'../../x'", "known tasks"]),
    ("task_absolute_path", "train.py", ["--task", "/etc/passwd"], ["'/etc/passwd'", "known tasks"]),
    ("run_dir_holds_a_run", "train.py", ["--run-dir", "{good_dir}"], ["already holds a run", "--resume"]),
    ("curves_not_a_run", "curves.py", ["/nonexistent_run"], ["'/nonexistent_run'", "not a train.py run directory"]),
    ("curves_unknown_tag", "curves.py", ["{good_dir}", "--tags", "No/such_tag"], ["'No/such_tag'", "in no run's"]),
    ("curves_label_count", "curves.py", ["{good_dir}", "--labels", "a,b"], ["--labels has 2", "one per run"]),
    ("curves_out_not_png", "curves.py", ["{good_dir}", "--out", "curves.jpg"], ["--out 'curves.jpg'", ".png"]),
]

DEFAULT_RUN_DIR = {"task_file_name_escapes", "task_path_escapes", "unknown_task"}
"""Rows run without --run-dir: the default runs/TASK/... must not be created (nor anything outside it)."""

_DRIVER = textwrap.dedent(
    """
    import contextlib, importlib.util, io, json, sys
    rows = json.load(open(sys.argv[1]))
    mains = {}
    for script in ("train.py", "play.py", "benchmark.py", "sweep.py", "curves.py"):
        spec = importlib.util.spec_from_file_location(script[:-3] + "_cli", sys.argv[2] + "/" + script)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        mains[script] = module
    results = {}
    for row in rows:
        module, err = mains[row["script"]], io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                module.run_cli(module.main, row["script"], row["argv"])
                code = None
            except SystemExit as exit_:
                code = exit_.code
            except BaseException as err:  # a traceback instead of one line: the row fails, the others still run
                code = f"{type(err).__name__}: {err}"
        results[row["id"]] = {"rc": code, "stderr": err.getvalue()}
    json.dump(results, open(sys.argv[3], "w"))
    """
)


@pytest.fixture(scope="module")
def bad_input_results(files: dict[str, Path], task_site: Path, tmp_path_factory) -> tuple[dict, Path]:
    """Run every row of BAD_INPUTS through the real CLI code in one child interpreter."""
    work = tmp_path_factory.mktemp("bad_inputs")
    subs = {k: str(v) for k, v in files.items()}
    subs["good_dir"] = str(files["good"].parent)
    rows = []
    for row_id, script, argv, _ in BAD_INPUTS:
        argv = [a.format(**subs) for a in argv]
        if script == "train.py":
            # Keep a row that wrongly passes validation short; these flags are valid.
            if "--run-dir" not in argv and row_id not in DEFAULT_RUN_DIR:
                argv += ["--run-dir", str(work / "runs" / row_id)]
            argv += [] if "--num-envs" in argv else ["--num-envs", "8"]
            argv += [] if "--max-iterations" in argv else ["--max-iterations", "1"]
        elif script == "play.py":
            argv += (
                ["--out", str(work / "out" / row_id), "--episodes", "1"]
                if "--episodes" not in argv
                else ["--out", str(work / "out" / row_id)]
            )
        elif script == "curves.py":
            argv += [] if "--out" in argv else ["--out", str(work / "out" / row_id / "curves.png")]
        else:
            argv += ["--out", str(work / "out" / row_id)]
        rows.append({"id": row_id, "script": script, "argv": argv})
    (work / "rows.json").write_text(json.dumps(rows))
    (work / "driver.py").write_text(_DRIVER)
    cwd = work / "cwd"  # where a default runs/TASK/... would go
    cwd.mkdir()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(task_site), str(ROOT)])}
    proc = subprocess.run(
        [sys.executable, str(work / "driver.py"), str(work / "rows.json"), str(SCRIPTS), str(work / "results.json")],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=str(cwd),
        env=env,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads((work / "results.json").read_text()), work


@pytest.mark.parametrize("row_id, script, argv, expected", BAD_INPUTS, ids=[r[0] for r in BAD_INPUTS])
def test_bad_input_is_one_line_exit_2(bad_input_results, files, row_id, script, argv, expected):
    if row_id.endswith(("device_cuda",)) and torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    results, work = bad_input_results
    result = results[row_id]
    lines = _error_lines(result["stderr"])
    assert result["rc"] == 2, result
    assert len(lines) == 1, result["stderr"]
    assert lines[0].startswith(f"{script}: error: "), lines[0]
    for piece in expected:
        assert piece in lines[0], (piece, lines[0])
    assert not (work / "runs" / row_id).exists(), "a half-written run directory was left behind"
    assert not (work / "out" / row_id).exists(), "an evaluation folder was left behind"
    assert not any((work / "cwd").iterdir()), "something was written into the working directory"
    assert {p.name for p in work.iterdir()} <= {"cwd", "runs", "out", "rows.json", "driver.py", "results.json"}
    assert not files["marker"].exists(), "a checkpoint or --set value ran code"


def test_bad_input_rows_exit_2_in_a_fresh_process(files: dict[str, Path], tmp_path: Path):
    """What a shell sees (the table above runs in one interpreter): a malicious checkpoint given to
    train --resume and to play, each in its own process, is one line, exit 2, and runs no code."""
    run = tmp_path / "run"
    procs = [
        subprocess.Popen(
            [sys.executable, str(SCRIPTS / script), *argv],
            cwd=str(ROOT),
            text=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        for script, argv in (
            ("train.py", ["--resume", str(files["malicious"]), "--run-dir", str(run), "--num-envs", "8"]),
            ("play.py", ["--checkpoint", str(files["malicious"]), "--out", str(tmp_path / "eval")]),
        )
    ]
    for proc in procs:
        _, stderr = proc.communicate(timeout=300)
        lines = _error_lines(stderr)
        assert proc.returncode == 2, stderr
        assert len(lines) == 1 and "refused" in lines[0] and "malicious.pt" in lines[0], stderr
    assert not files["marker"].exists()
    assert not run.exists() and not (tmp_path / "eval").exists()


def test_an_error_after_the_env_is_built_is_one_line_on_a_cpu_machine(files: dict[str, Path], tmp_path: Path):
    """warp's CUDA probe prints a "CUDA driver not found" warning on a machine without a driver; on the
    cpu device it is silenced, so an error raised once the worlds exist (here: a checkpoint made for
    other observation sizes) is still the only stderr line of a fresh process."""
    run = tmp_path / "run"
    proc = run_script("train.py", "--resume", str(files["foreign_obs"]), "--run-dir", str(run), "--max-iterations", "1")
    lines = _error_lines(proc.stderr)
    assert proc.returncode == 2 and len(lines) == 1 and "obs_dims" in lines[0], proc.stderr
    assert not run.exists()


def test_set_values_and_task_files_are_data_never_code(tmp_path: Path):
    from legged_firl.envs.task import load_task, split_overrides

    marker = tmp_path / "X"
    text = INJECTED.format(marker=marker)
    task = load_task("flat", split_overrides([f"description={text}"]))
    assert task.description == text  # a string field keeps the text as text
    assert not marker.exists()


# --------------------------------------------------------------------------------------------
# 2. NaN worlds inside a real rsl-rl training iteration.


def _own_flat_env():
    """A flat env of 8 worlds for tests that train on it: after rsl-rl's inference-mode rollout the
    env cannot be reset outside inference mode (see the xfail test below), so the session env is
    left alone."""
    from legged_firl.envs.locomotion_env import LocomotionEnv
    from legged_firl.envs.task import load_task

    return LocomotionEnv(
        load_task("flat", [("randomization.observation_noise", 0.0)]), num_envs=8, device="cpu", seed=0
    )


def test_nan_worlds_reset_during_training_and_never_reach_the_optimiser(tmp_path: Path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from legged_firl.rl.presets import make_train_cfg
    from legged_firl.rl.runner import FirlRunner

    env = _own_flat_env()
    poisoned = [2, 5]
    poison_at = 3  # the 4th env step of the rollout
    seen: dict = {"calls": 0}
    step = env.step

    def poisoning_step(actions):
        if seen["calls"] == poison_at:
            seen["before"] = float(env._nan_resets)
            seen["len_before"] = env.episode_length_buf.clone()
            env.sim.qvel[poisoned, :] = float("nan")
        obs, reward, done, extras = step(actions)
        if seen["calls"] == poison_at:
            seen.update(
                obs={k: v.clone() for k, v in obs.items()},
                reward=reward.clone(),
                done=done.clone(),
                count=float(extras["log"]["Health/nan_resets"]),
                len_after=env.episode_length_buf.clone(),
                qvel=env.sim.qvel.clone(),
            )
        seen["calls"] += 1
        return obs, reward, done, extras

    env.step = poisoning_step
    try:
        runner = FirlRunner(env, make_train_cfg("ppo", num_steps_per_env=8), log_dir=str(tmp_path), device="cpu")
        params_before = [p.detach().clone() for p in runner.alg.actor.parameters()]
        runner.learn(1)
    finally:
        del env.step  # back to the class's method
    assert seen["calls"] == 8
    others = [w for w in range(env.num_envs) if w not in poisoned]
    assert seen["done"][poisoned].all()
    assert not seen["done"][others].any()
    assert (seen["len_after"][poisoned] == 0).all()
    assert torch.equal(seen["len_after"][others], seen["len_before"][others] + 1), "a healthy world was reset"
    assert seen["count"] == seen["before"] + len(poisoned)
    assert torch.isfinite(seen["qvel"]).all()
    assert all(torch.isfinite(v).all() for v in seen["obs"].values()) and torch.isfinite(seen["reward"]).all()
    storage = runner.alg.storage
    assert all(torch.isfinite(v).all() for v in storage.observations.values())
    for name in ("rewards", "values", "returns", "advantages", "actions_log_prob"):
        assert torch.isfinite(getattr(storage, name)).all(), name
    params_after = list(runner.alg.actor.parameters()) + list(runner.alg.critic.parameters())
    assert all(torch.isfinite(p).all() for p in params_after)
    assert any(not torch.equal(a, b) for a, b in zip(params_before, runner.alg.actor.parameters())), "no update ran"
    for state in runner.alg.optimizer.state.values():
        assert all(torch.isfinite(v).all() for v in state.values() if torch.is_tensor(v))
    events = EventAccumulator(str(tmp_path))
    events.Reload()
    logged = events.Scalars("Health/nan_resets")
    assert [e.step for e in logged] == [0] and logged[0].value > seen["before"]


def test_env_can_be_reset_after_training():
    """rsl-rl's rollout runs under inference mode; the env's buffers still reset (and step) outside it."""
    from legged_firl.rl.presets import make_train_cfg
    from legged_firl.rl.runner import FirlRunner

    env = _own_flat_env()
    FirlRunner(env, make_train_cfg("ppo", num_steps_per_env=2), log_dir=None).learn(1)
    assert int(env.episode_length_buf.max()) > 0, "the rollout moved no episode timer (nothing to reset)"
    obs = env.reset()
    assert (env.episode_length_buf == 0).all()
    assert all(torch.isfinite(v).all() for v in obs.values())
    obs, reward, done, _ = env.step(torch.zeros(env.num_envs, env.num_actions))
    assert torch.isfinite(reward).all() and all(torch.isfinite(v).all() for v in obs.values())
    assert ((env.episode_length_buf == 1) | (done > 0)).all()


def test_resume_continues_the_random_streams_instead_of_replaying_them(tmp_path: Path):
    """A resumed run draws what the uninterrupted run would have drawn next (policy sampling and
    mini-batches use torch's generator, randomisation and resets the env's), not iteration 0's draws."""
    from legged_firl.rl.presets import make_train_cfg
    from legged_firl.rl.runner import FirlRunner

    env = _own_flat_env()
    runner = FirlRunner(env, make_train_cfg("ppo", num_steps_per_env=2), log_dir=None)
    runner.learn(1)
    path = tmp_path / "model_0.pt"
    runner.save(str(path))
    next_env, next_torch = torch.rand(6, generator=env.generator), torch.rand(6)

    # What a new process does before loading: seed everything from the run's seed.
    env.generator.manual_seed(0)
    torch.manual_seed(0)
    replayed_env, replayed_torch = torch.rand(6, generator=env.generator), torch.rand(6)
    env.generator.manual_seed(0)
    torch.manual_seed(0)
    resumed = FirlRunner(env, make_train_cfg("ppo", num_steps_per_env=2), log_dir=None)
    resumed.load(str(path))
    assert resumed.current_learning_iteration == 1
    got_env, got_torch = torch.rand(6, generator=env.generator), torch.rand(6)
    assert torch.equal(got_env, next_env) and torch.equal(got_torch, next_torch)
    assert not torch.equal(got_env, replayed_env) and not torch.equal(got_torch, replayed_torch)


# --------------------------------------------------------------------------------------------
# 3. kill -9 and SIGINT: every checkpoint loads, iterations and tensorboard steps continue.


def _checkpoints(run_dir: Path) -> dict[int, Path]:
    return {int(p.stem.split("_")[1]): p for p in run_dir.glob("model_*.pt")} if run_dir.exists() else {}


def _logged_steps(event_files: list[Path], tag: str = "Loss/learning_rate") -> list[int]:
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    return [
        ev.step for f in event_files for ev in EventFileLoader(str(f)).Load() for v in ev.summary.value if v.tag == tag
    ]


def _wait_for(pred, proc: subprocess.Popen, timeout: float = 240.0) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        assert proc.poll() is None, f"train.py ended early (rc {proc.returncode})"
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


ALWAYS_LOGGED = (
    "Loss/learning_rate",
    "Loss/value",
    "Loss/surrogate",
    "Perf/total_fps",
    "Policy/mean_std",
    "Health/nan_resets",
)
"""Scalars rsl-rl writes every iteration (others, e.g. Loss/episode_cost_mean, only when an episode ended)."""


TIMEOUT = "SIGTERM to the process group, then SIGINT"
"""What a train.py under ``timeout ... study.py`` gets when the time is up."""


def test_kill_9_and_sigint_never_lose_a_run(tmp_path: Path):
    """Six sessions on one run dir: SIGKILL right after a checkpoint; again, leaving what a kill during
    a checkpoint write leaves (a partial temporary file, which the next session must delete and never
    load); between checkpoints (a session that saves only at its end, killed once its tensorboard
    events are past the last checkpoint: its events must be superseded); after two checkpoints; then
    SIGINT; then what `timeout` around study.py sends (SIGTERM to the group, SIGINT from the runner).

    Every signal is sent on a file handshake (a new checkpoint on disk, or tensorboard events past
    one), never after a sleep, so where each session stops does not depend on the machine's speed."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = tmp_path / "run"
    stderr_path = tmp_path / "stderr.txt"
    # (new checkpoints to wait for, or None: wait for tensorboard steps instead; signal; save interval;
    # leave a partial checkpoint write behind)
    sessions = [
        (1, signal.SIGKILL, 1, False),
        (1, signal.SIGKILL, 1, True),
        (None, signal.SIGKILL, 1000, False),
        (2, signal.SIGKILL, 1, False),
        (1, signal.SIGINT, 1, False),
        (1, TIMEOUT, 1, False),
    ]
    resumed_from: list[int] = []
    partial: Path | None = None
    for new, sig, save_interval, leave_partial in sessions:
        existing = _checkpoints(run)
        latest = max(existing) if existing else None
        mtimes = {k: p.stat().st_mtime_ns for k, p in existing.items()}
        old_events = set(run.glob("events.out.tfevents.*"))
        argv = [
            sys.executable,
            str(SCRIPTS / "train.py"),
            "--task",
            "flat",
            "--num-envs",
            "8",
            "--max-iterations",
            "60",
            "--save-interval",
            str(save_interval),
            "--run-dir",
            str(run),
        ]
        if latest is not None:
            argv += ["--resume", str(existing[latest])]
            resumed_from.append(latest)
        with open(stderr_path, "w") as err:
            # its own process group, so that the group can be signalled as GNU `timeout` does
            proc = subprocess.Popen(argv, cwd=str(ROOT), stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
        if new is not None:
            _wait_for(lambda: len(_checkpoints(run)) >= len(existing) + new, proc)
        else:
            mine = lambda: sorted(set(run.glob("events.out.tfevents.*")) - old_events)  # noqa: E731
            _wait_for(lambda: max(_logged_steps(mine()), default=-1) >= latest + 2, proc)
        if partial is not None:  # the session started after the partial write has cleaned it up
            assert not partial.exists(), "a partial checkpoint write survived the next session's start"
            partial = None
        if sig == TIMEOUT:
            # `timeout` signals the whole group (study.py and its train.py alike), then study.py's
            # SIGTERM handler sends SIGINT to its children: a train.py gets both, and must save.
            # Sent back to back, the kernel may deliver them in either order; either way it is one
            # stop request (SIGINT escalates only after a SIGINT), so the outcome is the same.
            os.killpg(proc.pid, signal.SIGTERM)
            proc.send_signal(signal.SIGINT)
        else:
            proc.send_signal(sig)
        rc = proc.wait(timeout=120)
        after = _checkpoints(run)
        assert {k: after[k].stat().st_mtime_ns for k in existing} == mtimes, "a resumed run rewrote an old checkpoint"
        if latest is not None and new is not None:
            assert min(set(after) - set(existing)) == latest + 1
        if leave_partial:
            # What a kill during torch.save of the next checkpoint leaves: its temporary file, cut short.
            partial = run / f".model_{max(after) + 1}.pt.killed.tmp"
            partial.write_bytes(after[max(after)].read_bytes()[:4096])
        if sig == signal.SIGKILL:
            assert rc == -signal.SIGKILL
        else:
            lines = _error_lines(stderr_path.read_text())
            assert rc == 130, stderr_path.read_text()[-2000:]
            assert len(lines) == 1 and "interrupted" in lines[0] and "checkpoint saved" in lines[0], lines
            assert max(after) > max(existing), f"{sig} did not save a new checkpoint"

    ckpts = {k: torch.load(p, weights_only=True) for k, p in sorted(_checkpoints(run).items())}
    last = max(ckpts)
    assert sorted(ckpts) == list(range(last + 1)), "gap in checkpoint indices"
    assert all(c["iter"] == k for k, c in ckpts.items())
    # Adam's step count grows by the same number of updates every iteration, across resumes too:
    # a fresh optimiser after a resume would restart it.
    steps = [int(next(iter(c["optimizer_state_dict"]["state"].values()))["step"]) for c in ckpts.values()]
    assert steps[0] > 0 and steps == [steps[0] * (k + 1) for k in ckpts], steps
    for c in ckpts.values():
        rows = c["curriculum"]["rows"]
        assert rows.shape == (8,) and rows.dtype == torch.long
    assert len(resumed_from) == 5 and resumed_from == sorted(resumed_from)

    # Raw event files: every iteration was logged, and the between-checkpoints session's
    # iterations were logged twice (by it and by the session that redid them) ...
    raw = _logged_steps(sorted(run.glob("events.out.tfevents.*")))
    assert set(raw) == set(range(last + 1)), "an iteration's events were lost"
    assert len(raw) > len(set(raw)), "the between-checkpoints kill left no superseded events (nothing tested)"
    # ... and as TensorBoard reads the run dir, each iteration appears once: no gap, no duplicate.
    events = EventAccumulator(str(run), size_guidance={"scalars": 0})
    events.Reload()
    tags = events.Tags()["scalars"]
    for tag in ALWAYS_LOGGED:
        assert [e.step for e in events.Scalars(tag)] == list(range(last + 1)), tag
    for tag in (t for t in tags if not t.endswith("/time")):  # ".../time" tags are stepped by wall seconds
        logged = [e.step for e in events.Scalars(tag)]
        assert logged == sorted(set(logged)) and logged[-1] <= last, (tag, logged)


def test_curriculum_rows_are_restored_on_resume(tmp_path: Path):
    from legged_firl.envs.locomotion_env import LocomotionEnv
    from legged_firl.envs.task import load_task
    from legged_firl.rl.presets import make_train_cfg
    from legged_firl.rl.runner import FirlRunner

    task = load_task("flat", [("terrain.num_rows", 3), ("curriculum.enabled", True)])
    saved_rows = torch.tensor([0, 1, 2, 2, 1, 0, 2, 1])
    env = LocomotionEnv(task, num_envs=8, device="cpu", seed=0)
    runner = FirlRunner(env, make_train_cfg("ppo"), log_dir=None)
    env.rows = saved_rows.clone()
    runner.save(str(tmp_path / "model_0.pt"))
    fresh = LocomotionEnv(task, num_envs=8, device="cpu", seed=0)
    assert not torch.equal(fresh.rows, saved_rows)
    resumed = FirlRunner(fresh, make_train_cfg("ppo"), log_dir=None)
    resumed.load(str(tmp_path / "model_0.pt"))
    assert torch.equal(fresh.rows, saved_rows) and resumed.current_learning_iteration == 1


def test_fresh_worlds_of_a_resume_stand_on_their_restored_rows(tmp_path: Path):
    # a resume that cannot take the saved worlds over (another world count or device type) starts fresh
    # worlds: they must stand on the courses of their restored rows, not on the rows they were spawned on
    from legged_firl.envs.locomotion_env import LocomotionEnv
    from legged_firl.envs.task import load_task
    from legged_firl.rl.presets import make_train_cfg
    from legged_firl.rl.runner import FirlRunner

    task = load_task("flat", [("terrain.num_rows", 3), ("curriculum.enabled", True)])
    env = LocomotionEnv(task, num_envs=8, device="cpu", seed=0)
    runner = FirlRunner(env, make_train_cfg("ppo"), log_dir=None)
    env.rows = torch.full((8,), 2)  # the curriculum moved every world to the top row
    runner.save(str(tmp_path / "model_0.pt"))
    fresh = LocomotionEnv(task, num_envs=4, device="cpu", seed=0)  # another world count: fresh worlds
    assert (fresh.rows < 2).all()  # spawned on rows 0..initial_max_row
    resumed = FirlRunner(fresh, make_train_cfg("ppo"), log_dir=None)
    resumed.load(str(tmp_path / "model_0.pt"))
    assert any("worlds start fresh" in note for note in resumed.resume_notes)
    top_row_goals = torch.as_tensor(fresh.grid.goals[2, :, :2], dtype=torch.float32)  # [columns, 2]
    goal_row = [int(torch.cdist(g[None], top_row_goals).min() < 1e-3) for g in fresh.goal[:, :2].float()]
    assert fresh.rows.tolist() == [2, 2, 2, 2] and goal_row == [1, 1, 1, 1], fresh.goal


def test_resume_with_zero_iterations_saves_nothing(fresh_flat_env, tmp_path: Path):
    """rsl-rl's learn(0) would save the loaded state as model_{K+1}.pt, an iteration never trained
    that a later resume would skip."""
    from legged_firl.rl.presets import make_train_cfg
    from legged_firl.rl.runner import FirlRunner

    runner = FirlRunner(fresh_flat_env, make_train_cfg("ppo", num_steps_per_env=4), log_dir=str(tmp_path))
    runner.save(str(tmp_path / "model_0.pt"))
    resumed = FirlRunner(fresh_flat_env, make_train_cfg("ppo", num_steps_per_env=4), log_dir=str(tmp_path))
    resumed.load(str(tmp_path / "model_0.pt"))
    resumed.learn(0)
    assert sorted(p.name for p in tmp_path.glob("model_*.pt")) == ["model_0.pt"]
    assert oct((tmp_path / "model_0.pt").stat().st_mode & 0o777) == oct(0o644)


# --------------------------------------------------------------------------------------------
# 5. Determinism on CPU.


def _train_in_process(run_dir: Path, seed: int, iterations: int = 3) -> tuple[dict[str, list[float]], dict]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from legged_firl.training import TrainRequest, plan_training, train

    train(
        plan_training(TrainRequest(task="flat", num_envs=8, max_iterations=iterations, seed=seed, run_dir=str(run_dir)))
    )
    events = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    events.Reload()
    losses = {t: [e.value for e in events.Scalars(t)] for t in events.Tags()["scalars"] if t.startswith("Loss/")}
    return losses, torch.load(run_dir / f"model_{iterations - 1}.pt", weights_only=True)


def test_same_seed_same_losses_other_seed_other_losses(tmp_path: Path, monkeypatch):
    from legged_firl.rl.runner import FirlRunner

    # The policy export (jit + onnx, ~10 s a run) is not what this test is about.
    monkeypatch.setattr(FirlRunner, "export_policy_to_jit", lambda *a, **k: None)
    monkeypatch.setattr(FirlRunner, "export_policy_to_onnx", lambda *a, **k: None)
    a, ckpt_a = _train_in_process(tmp_path / "a", seed=3)
    b, ckpt_b = _train_in_process(tmp_path / "b", seed=3)
    c, _ = _train_in_process(tmp_path / "c", seed=4, iterations=1)
    assert all(len(a[tag]) == 3 for tag in ("Loss/surrogate", "Loss/value", "Loss/entropy"))
    assert a == b
    for name, tensor in ckpt_a["actor_state_dict"].items():
        assert torch.equal(tensor, ckpt_b["actor_state_dict"][name]), name
    assert a["Loss/value"][0] != c["Loss/value"][0] and a["Loss/surrogate"][0] != c["Loss/surrogate"][0]
