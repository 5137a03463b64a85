"""The reproduction study (issue 16): methods × tasks × seeds at a fixed env-step budget, evaluated
under fixed conditions, each finished run leaving a small result folder in the repository.

A run is ``train.py --task T --algo M --seed S --num-envs N --max-iterations K`` in a work folder
(checkpoints stay out of git), then ``play.py`` once per :data:`CONDITIONS` entry with the same
evaluation seed for every method. What is kept, under ``RESULTS/<task>/<method>/seed<S>/``:

- ``<condition>/metrics.json``: play.py's report (so :mod:`legged_firl.eval.compare` reads it),
  its ``episodes.csv`` (one row per episode; kept gzip-compressed as ``episodes.csv.gz``) and its
  ``visitation.png`` (the routes taken); for a study with ``--set``, ``sweep_point.json`` naming them as the variant,
  so compare.py keeps e.g. ``firl [algo.alpha=1.0]`` apart from ``firl``;
- ``config.json``: the resolved task and training configuration train.py wrote;
- ``scalars.csv``: the tensorboard scalars of :data:`CURVE_TAGS` per iteration;
- ``run.json``, written last: task, method, seed, worlds, iterations, env steps, wall times,
  device and versions. A run with ``run.json`` is done and skipped, so an interrupted study
  resumes where it stopped; a done run that lacks a condition added to :data:`CONDITIONS` since is
  evaluated under it from its final checkpoint, if the work folder still has it (``run.json``'s
  ``added_conditions`` says where and when). A run without one goes on from its work folder's last checkpoint
  when that folder was started for the same plan (``study_plan.json``: task, method, seed, worlds,
  iterations, ``--set``s), training only the iterations still missing and skipping evaluations
  already written; ``run.json`` lists the iterations it went on from. Otherwise it starts again
  from scratch. A done run trained on another budget (env steps or worlds) is reported as failed
  rather than mixed into the study;
- ``checkpoints/it<N>/metrics.json`` (``study.py run --checkpoints N,...``): the checkpoint of
  iteration N evaluated under the ``eval`` condition — with the final one, an evaluated learning
  curve (``study.py report`` draws it). A study evaluates only its final checkpoint otherwise, and
  on some tasks the final one is not the best (risk-neutral runs can drift into a fast gait that
  falls). ``run.json``'s ``checkpoint_evals`` says where and when each was made; a done run gets
  the ones it lacks, from its work folder's checkpoints.

``K = ceil(env_steps / (N · steps_per_env))``, so every method trains on the same env steps.
Runs go ``parallel`` at a time as separate processes: the GPU env step is launch-bound (issue 12:
~1000 small kernels per step), so processes side by side fill the card better than one alone.
"""

from __future__ import annotations

import csv
import glob
import gzip
import io
import json
import math
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

from legged_firl import ranges
from legged_firl.atomic import atomic_path, write_text_atomic
from legged_firl.errors import InputError
from legged_firl.eval._children import run_logged, stop_children_on_sigterm
from legged_firl.eval.compare import SWEEP_POINT_FILE
from legged_firl.eval.sweep import _CHECKPOINT, last_checkpoint
from legged_firl.rl.presets import NUM_STEPS_PER_ENV
from legged_firl.versions import package_versions

CONDITIONS: dict[str, tuple[str, ...]] = {
    "eval": (),
    "harder": ("eval.row=+1",),
    # App. J.3's magnitudes, all at once: action noise 0.1 (its "up to 10 %"), friction −20 %, +10 % base mass
    "perturbed": ("eval.action_noise=0.1", "eval.friction_scale=0.8", "eval.added_mass_frac=0.1"),
    # The policy as it trained (actions sampled): the return distribution its objective shaped
    "stochastic": ("eval.stochastic=true",),
}
"""Evaluation conditions: play.py ``--set`` overrides. ``eval.row=+1`` stands for one step harder
(:func:`harder_override`): the task's eval row + 1 (its last row where the eval row is the last), or,
for a planar task on a slope (one row), the slope :data:`HARDER_SLOPE_DEG` steeper. ``stochastic``
is the eval course with sampled actions: its ``training_return`` (mean and CVaR₀.₁ of the episode
return, one Finsler-cost reward for every method) says whether a CVaR method's policy is better on
its own objective than PPO's, i.e. whether what it converged to is the objective's or the optimiser's doing."""
HARDER_SLOPE_DEG = 3.0
"""How much steeper a planar slope task's "harder" evaluation is: the paper tests its 12° Hopper on 15° (App. M)."""
CURVE_TAGS: tuple[str, ...] = (
    "Episode/success_rate",
    "Episode/fall_rate",
    "Train/mean_reward",
    "Cost/yardstick",
    "Loss/episode_cost_mean",
    "Loss/episode_cost_cvar10",
    "Curriculum/mean_row",
    "Estimator/error_deg",
    "Perf/total_fps",
)
"""Tensorboard scalars kept per run for the training curves (those a run logs)."""
KEPT_FILES: tuple[str, ...] = ("episodes.csv", "visitation.png")
"""play.py's outputs kept per condition beside metrics.json (tens of kB each): the per-episode rows
(so later figures can be computed without the checkpoint) and the route heatmap the report links.
A ``.csv`` among them is kept gzip-compressed, as ``<name>.gz`` (see :func:`_keep_file`).
``trajectories.png`` stays in the work folder: the tracked tree travels with every device call
(64 MiB in all), and at 124 runs its copies were 12.6 of the tree's 60.5 MB."""
DONE_FILE = "run.json"
PLAN_FILE = "study_plan.json"
"""Written into a run's work folder when it starts: the plan a later call may resume it under."""
STAGES: tuple[str, ...] = ("all", "train", "eval")
"""``study.py run --stage``: train and evaluate, train only, or evaluate only (see :func:`execute_run`)."""
TRAINED_ON_FILE = "trained_on.json"
"""Device, card, commit and wall time of the call that trained (last) — the run's evaluations may be made later,
elsewhere (``run.json``'s ``eval_device`` / ``eval_card``), e.g. on a CPU from a GPU run's checkpoint."""
RESUMES_FILE = "resumes.txt"
"""One line per resume of a run's training: the iteration it went on from (``run.json`` lists them)."""
STEPS_PER_ENV = NUM_STEPS_PER_ENV
"""rsl-rl's ``num_steps_per_env`` of every preset (the budget's iteration count uses it)."""
CHECKPOINTS_DIR = "checkpoints"
"""Result (and work) sub-folder of the checkpoint evaluations: ``checkpoints/it<N>/``."""
CHECKPOINT_CONDITION = "eval"
"""The condition a ``--checkpoints`` evaluation is made under (the learning curve's points are the eval row's)."""


@dataclass(frozen=True)
class StudyRun:
    """One (task, method, seed) of the study."""

    task: str
    method: str
    seed: int
    num_envs: int
    iterations: int
    work_dir: Path
    result_dir: Path
    device: str
    episodes: int
    extra_sets: tuple[str, ...] = field(default=())
    checkpoints: tuple[int, ...] = field(default=())
    """Iterations whose checkpoints are evaluated as well (under :data:`CHECKPOINT_CONDITION`)."""
    conditions: tuple[str, ...] = field(default=tuple(CONDITIONS))
    """The :data:`CONDITIONS` this call evaluates (``study.py run --conditions``): a run evaluated under
    some is done with those, and a later call with the others adds them (``run.json`` lists what is there)."""

    @property
    def env_steps(self) -> int:
        """Env steps the run trains on."""
        return self.iterations * self.num_envs * STEPS_PER_ENV

    @property
    def train_dir(self) -> Path:
        """train.py's run folder (checkpoints, tensorboard events, config.json)."""
        return self.work_dir / "train"

    @property
    def name(self) -> str:
        """``task/method/seedS``."""
        return f"{self.task}/{self.method}/seed{self.seed}"


@dataclass(frozen=True)
class StudyOutcome:
    """How one run ended: ``ok``, ``trained`` (``--stage train``), ``skipped`` (done before) or ``failed``."""

    run: StudyRun
    status: str
    message: str


def iterations_for(env_steps: int, num_envs: int) -> int:
    """Learning iterations that cover ``env_steps`` with ``num_envs`` worlds (rounded up)."""
    return math.ceil(env_steps / (num_envs * STEPS_PER_ENV))


def plan_study(
    *,
    tasks: Sequence[str],
    methods: Sequence[str],
    seeds: Sequence[int],
    env_steps: int,
    num_envs: int,
    work_root: str | os.PathLike[str],
    results_root: str | os.PathLike[str],
    device: str,
    episodes: int,
    extra_sets: Sequence[str] = (),
    checkpoints: Sequence[int] = (),
    conditions: Sequence[str] = tuple(CONDITIONS),
) -> list[StudyRun]:
    """Every (task, method, seed), task-major then seed then method (so a cut-short study has whole seeds).

    ``checkpoints``: iterations ``0 … K-2`` (K = the plan's iterations; K-1 is the final checkpoint,
    which every condition evaluates anyway) whose checkpoints are evaluated too. ``conditions``: the
    :data:`CONDITIONS` evaluated now (all by default; the others can be added by a later call)."""
    from legged_firl.envs.task import list_tasks
    from legged_firl.rl.presets import ALGORITHMS

    ranges.check_int("--env-steps", env_steps, 1, 10**13)
    ranges.check_int("--num-envs", num_envs, 1, ranges.MAX_WORLDS)
    ranges.check_int("--episodes", episodes, 1, ranges.MAX_EPISODES)
    known_tasks = list_tasks()
    for task in tasks:
        if task not in known_tasks:
            raise InputError(f"--tasks: {task!r} is not a task; allowed: {', '.join(known_tasks)}")
    for method in methods:
        if method not in ALGORITHMS:
            raise InputError(f"--methods: {method!r} is not an algorithm; allowed: {', '.join(ALGORITHMS)}")
    if not tasks or not methods or not seeds:
        raise InputError("--tasks, --methods and --seeds each need at least one value")
    for condition in conditions:
        if condition not in CONDITIONS:
            raise InputError(f"--conditions: {condition!r} is not a condition; allowed: {', '.join(CONDITIONS)}")
    if not conditions:
        raise InputError(f"--conditions needs at least one of: {', '.join(CONDITIONS)}")
    iterations = iterations_for(env_steps, num_envs)
    ranges.check_int("--env-steps / (--num-envs · 24)", iterations, 1, ranges.MAX_ITERATIONS)
    for checkpoint in checkpoints:
        if not 0 <= checkpoint < iterations - 1:
            allowed = f"iterations 0..{iterations - 2} of this plan's {iterations}" if iterations > 1 else "none"
            raise InputError(
                f"--checkpoints {checkpoint}: allowed: {allowed}"
                f" (iteration {iterations - 1} is the final checkpoint, evaluated anyway)"
            )
    return [
        StudyRun(
            task=task,
            method=method,
            seed=seed,
            num_envs=num_envs,
            iterations=iterations,
            work_dir=Path(work_root) / task / method / f"seed{seed}",
            result_dir=Path(results_root) / task / method / f"seed{seed}",
            device=device,
            episodes=episodes,
            extra_sets=tuple(extra_sets),
            checkpoints=tuple(sorted(set(checkpoints))),
            conditions=tuple(c for c in CONDITIONS if c in conditions),
        )
        for task in tasks
        for seed in seeds
        for method in methods
    ]


def train_argv(
    run: StudyRun,
    scripts_dir: Path,
    python: str = sys.executable,
    resume: Path | None = None,
    iterations: int | None = None,
) -> list[str]:
    """train.py's command line for ``run``; with ``resume``, the ``iterations`` still to train from it."""
    argv = [
        python, str(scripts_dir / "train.py"),
        "--task", run.task, "--algo", run.method, "--seed", str(run.seed),
        "--num-envs", str(run.num_envs),
        "--max-iterations", str(run.iterations if iterations is None else iterations),
        "--device", run.device, "--run-dir", str(run.train_dir),
    ]  # fmt: skip
    if resume is not None:
        argv += ["--resume", str(resume)]
    for spec in run.extra_sets:
        argv += ["--set", spec]
    return argv


def play_argv(
    run: StudyRun,
    checkpoint: Path,
    condition: str,
    harder: str | None,
    scripts_dir: Path,
    python: str = sys.executable,
    out: Path | None = None,
) -> list[str]:
    """play.py's command line for ``condition`` (the same evaluation seed, 1, for every method).

    ``harder`` is :func:`harder_override`'s ``KEY=VALUE`` for the "harder" condition; None (a task
    with nothing harder to set) evaluates that condition on the eval course itself. ``out``: play.py's
    output folder (default: the work folder's ``eval/<condition>``).
    """
    out = run.work_dir / "eval" / condition if out is None else out
    argv = [
        python, str(scripts_dir / "play.py"), "--checkpoint", str(checkpoint),
        "--episodes", str(run.episodes), "--num-envs", str(min(run.episodes, 256)),
        "--device", run.device, "--seed", "1", "--out", str(out),
    ]  # fmt: skip
    for spec in CONDITIONS[condition]:
        if spec == "eval.row=+1":
            if harder is None:
                continue
            spec = harder
        argv += ["--set", spec]
    return argv


def curve_csv(run_dir: Path, tags: Sequence[str] = CURVE_TAGS) -> str:
    """``iteration,<tag>...`` rows of the run's tensorboard scalars (empty cells where a tag is missing)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    series: dict[str, dict[int, float]] = {}
    for path in sorted(glob.glob(str(run_dir / "events.out.tfevents.*"))):
        events = EventAccumulator(path, size_guidance={"scalars": 0})
        events.Reload()
        for tag in tags:
            if tag in events.Tags()["scalars"]:
                series.setdefault(tag, {}).update({e.step: e.value for e in events.Scalars(tag)})
    kept = [tag for tag in tags if tag in series]
    steps = sorted({step for tag in kept for step in series[tag]})
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["iteration", *kept])
    for step in steps:
        writer.writerow([step, *(series[tag].get(step, "") for tag in kept)])
    return buffer.getvalue()


def _plan_of(run: StudyRun) -> dict[str, object]:
    """What a work folder must have been started with for :func:`resumable_checkpoint` to continue it."""
    return {
        "task": run.task,
        "method": run.method,
        "seed": run.seed,
        "num_envs": run.num_envs,
        "iterations": run.iterations,
        "extra_sets": list(run.extra_sets),
    }


def checkpoint_iteration(path: Path) -> int:
    """``N`` of ``model_N.pt`` (iterations ``0 … N`` are in it)."""
    match = _CHECKPOINT.fullmatch(path.name)
    if match is None:
        raise InputError(f"{str(path)!r} is not a model_<iteration>.pt checkpoint")
    return int(match.group(1))


def resumable_checkpoint(run: StudyRun) -> Path | None:
    """The work folder's last checkpoint, if the folder was started for this very plan and the
    checkpoint is within its budget; else None (the run starts again from scratch)."""
    plan_file = run.work_dir / PLAN_FILE
    if not plan_file.is_file():
        return None
    try:
        plan = json.loads(plan_file.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    checkpoint = last_checkpoint(run.train_dir)
    if plan != _plan_of(run) or checkpoint is None or checkpoint_iteration(checkpoint) >= run.iterations:
        return None
    return checkpoint


def planned_training(run: StudyRun, scripts_dir: Path) -> tuple[str, list[str]]:
    """What ``study.py run`` would do with ``run`` now, for ``--dry-run``: a state and the train.py
    command line (empty where nothing is left to train)."""
    if (run.result_dir / DONE_FILE).is_file():
        missing = [c for c in run.conditions if not (run.result_dir / c / "metrics.json").is_file()]
        todo = [f"under {', '.join(missing)}"] if missing else []
        if lacking := missing_checkpoint_evals(run):
            todo.append(f"checkpoints {', '.join(map(str, lacking))}")
        return ("done" if not todo else f"done; to evaluate {' and '.join(todo)}"), []
    checkpoint = resumable_checkpoint(run)
    argv = _training_argv(run, checkpoint, scripts_dir)
    if checkpoint is None:
        return "to do", argv
    if not argv:
        return "trained; to evaluate", []
    return f"resumes after iteration {checkpoint_iteration(checkpoint)}", argv


def _training_argv(run: StudyRun, checkpoint: Path | None, scripts_dir: Path) -> list[str]:
    """train.py's command line from :func:`resumable_checkpoint`'s answer: a fresh run for None, the
    rest of the budget from ``checkpoint``, or nothing where it is the final one."""
    if checkpoint is None:
        return train_argv(run, scripts_dir)
    remaining = run.iterations - 1 - checkpoint_iteration(checkpoint)
    return train_argv(run, scripts_dir, resume=checkpoint, iterations=remaining) if remaining > 0 else []


def harder_override(config_path: Path) -> str | None:
    """The "harder" condition's play.py override, from train.py's config.json.

    A task with terrain rows: ``eval.row=`` its eval row + 1 (the last row stays the last). A planar
    task on a slope: ``slope_deg=`` :data:`HARDER_SLOPE_DEG` steeper (in the slope's own sign). None
    for a task with neither (a planar task on the flat, e.g. the wind tasks).
    """
    task = json.loads(config_path.read_text(encoding="utf-8"))["task"]
    if "curriculum" in task and "num_rows" in task.get("terrain", {}):
        last = int(task["terrain"]["num_rows"]) - 1
        row = int(task["curriculum"]["eval_row"])
        return f"eval.row={min((last if row < 0 else row) + 1, last)}"
    slope = float(task.get("slope_deg", 0.0))
    if slope == 0.0:
        return None
    return f"slope_deg={math.copysign(abs(slope) + HARDER_SLOPE_DEG, slope):g}"


def execute_run(run: StudyRun, scripts_dir: Path, environment: dict[str, str], stage: str = "all") -> StudyOutcome:
    """Train, evaluate under every condition, and write the result folder (``run.json`` last).

    ``stage`` (:data:`STAGES`): ``train`` stops at the final checkpoint (outcome ``trained``);
    ``eval`` trains nothing — a run without its final checkpoint fails — and evaluates on
    ``run.device`` (so a GPU's checkpoints can be evaluated on a CPU, where time is not lent).
    """
    if stage not in STAGES:
        raise InputError(f"--stage {stage!r} is not allowed; allowed: {', '.join(STAGES)}")
    done_file = run.result_dir / DONE_FILE
    if done_file.is_file():
        before = json.loads(done_file.read_text(encoding="utf-8"))
        if (before.get("env_steps"), before.get("num_envs")) != (run.env_steps, run.num_envs):
            return StudyOutcome(
                run,
                "failed",
                f"{done_file} was trained for {before.get('env_steps')} env steps at {before.get('num_envs')} worlds; "
                f"this plan asks {run.env_steps} at {run.num_envs}: use another --results folder or the same budget",
            )
        missing = [c for c in run.conditions if not (run.result_dir / c / "metrics.json").is_file()]
        if stage == "train" or not (missing or missing_checkpoint_evals(run)):
            return StudyOutcome(run, "skipped", f"done before: {done_file}")
        added = _add_conditions(run, before, missing, scripts_dir, environment) if missing else None
        if added is not None and added.status == "failed":
            return added
        curve = _add_checkpoint_evals(run, scripts_dir, environment)
        if added is None or curve is None:
            return added or curve or StudyOutcome(run, "skipped", f"done before: {done_file}")
        if curve.status == "failed":
            return curve
        status = "ok" if "ok" in (added.status, curve.status) else "skipped"
        return StudyOutcome(run, status, f"{added.message}; {curve.message}")
    start = time.monotonic()
    checkpoint = resumable_checkpoint(run)
    if stage == "eval" and (checkpoint is None or checkpoint_iteration(checkpoint) != run.iterations - 1):
        final = run.train_dir / f"model_{run.iterations - 1}.pt"
        return StudyOutcome(run, "failed", f"{final} (this plan's final checkpoint) is not there: train it first")
    if checkpoint is None:
        if run.work_dir.exists():
            shutil.rmtree(run.work_dir)  # another plan's work, or nothing saved yet: start again
        run.work_dir.mkdir(parents=True)
        write_text_atomic(run.work_dir / PLAN_FILE, json.dumps(_plan_of(run), indent=2) + "\n")
    argv = _training_argv(run, checkpoint, scripts_dir)
    if checkpoint is not None and argv:
        with open(run.work_dir / RESUMES_FILE, "a", encoding="utf-8") as handle:
            handle.write(f"{checkpoint_iteration(checkpoint) + 1}\n")
    if argv:
        shutil.rmtree(run.work_dir / "eval", ignore_errors=True)  # evaluations of an earlier checkpoint
        log = run.work_dir / f"train{'' if checkpoint is None else '_resumed'}.log"
        commit = head_commit()  # what the child imports: the tree may move on while a long study runs
        code = run_logged(argv, log)
        # Written after every training segment, cut off or not: a resumed run's wall time is their sum.
        trained_file = run.work_dir / TRAINED_ON_FILE
        before = json.loads(trained_file.read_text(encoding="utf-8")) if trained_file.is_file() else {}
        trained_on = {
            "device": run.device,
            "card": environment.get("card", ""),
            "commit": commit,
            "train_wall_s": round(before.get("train_wall_s", 0.0) + time.monotonic() - start, 1),
        }
        write_text_atomic(trained_file, json.dumps(trained_on) + "\n")
        if code != 0:
            return StudyOutcome(run, "failed", f"train.py exited with {code}; see {log}")
    checkpoint = last_checkpoint(run.train_dir)
    if checkpoint is None:
        return StudyOutcome(run, "failed", f"train.py wrote no model_*.pt in {run.train_dir}")
    if checkpoint_iteration(checkpoint) != run.iterations - 1:
        return StudyOutcome(run, "failed", f"{checkpoint} is not iteration {run.iterations - 1}; see {run.work_dir}")
    if stage == "train":
        return StudyOutcome(run, "trained", str(checkpoint))
    if (failure := _evaluate(run, checkpoint, list(run.conditions), scripts_dir)) is not None:
        return failure
    if run.result_dir.exists():
        shutil.rmtree(run.result_dir)
    for condition in run.conditions:
        _keep_condition(run, condition)
    shutil.copyfile(run.train_dir / "config.json", run.result_dir / "config.json")
    write_text_atomic(run.result_dir / "scalars.csv", curve_csv(run.train_dir))
    trained_file = run.work_dir / TRAINED_ON_FILE
    trained = json.loads(trained_file.read_text(encoding="utf-8")) if trained_file.is_file() else {}
    evaluated = {"device": run.device, "card": environment.get("card", "")}
    resumes_file = run.work_dir / RESUMES_FILE
    resumed = [int(line) for line in resumes_file.read_text(encoding="utf-8").split()] if resumes_file.is_file() else []
    done = {
        "task": run.task,
        "method": run.method,
        "seed": run.seed,
        "num_envs": run.num_envs,
        "iterations": run.iterations,
        "env_steps": run.env_steps,
        "extra_sets": list(run.extra_sets),
        "checkpoint": checkpoint.name,
        "resumed_at_iterations": resumed,
        "train_wall_s": trained.get("train_wall_s"),
        "total_wall_s": round(time.monotonic() - start, 1),
        "device": trained.get("device", run.device),
        "card": trained.get("card", environment.get("card", "")),
        "eval_device": evaluated["device"],
        "eval_card": evaluated["card"],
        "versions": environment.get("versions", ""),
        "commit": trained.get("commit", environment.get("commit", "")),
        "conditions": {name: list(specs) for name, specs in CONDITIONS.items() if name in run.conditions},
    }
    write_text_atomic(run.result_dir / DONE_FILE, json.dumps(done, indent=2) + "\n")
    return _add_checkpoint_evals(run, scripts_dir, environment) or StudyOutcome(run, "ok", str(run.result_dir))


def _evaluate(run: StudyRun, checkpoint: Path, conditions: list[str], scripts_dir: Path) -> StudyOutcome | None:
    """play.py for each of ``conditions`` not yet in the work folder; the failure, or None."""
    harder = harder_override(run.train_dir / "config.json")
    for condition in conditions:
        if (run.work_dir / "eval" / condition / "metrics.json").is_file():
            continue  # evaluated by an earlier call (metrics.json is written last), from this final checkpoint
        argv = play_argv(run, checkpoint, condition, harder, scripts_dir)
        if (code := run_logged(argv, run.work_dir / f"play_{condition}.log")) != 0:
            return StudyOutcome(run, "failed", f"play.py ({condition}) exited with {code}; see {run.work_dir}")
    return None


def _keep_condition(run: StudyRun, condition: str) -> None:
    """Copy one condition's report and :data:`KEPT_FILES` from the work folder into the result folder."""
    _keep_evaluation(run, run.work_dir / "eval" / condition, run.result_dir / condition, KEPT_FILES)


def _keep_file(source: Path, target: Path) -> None:
    """Copy ``source`` to ``target`` atomically; a ``.csv`` goes to ``target.gz``, gzip-compressed.

    Result folders live in git, and the tree travels to the device machine with every call (64 MiB
    in all, the wheels included): the per-episode rows are most of a hopper run's result bytes and
    compress about fivefold. The header carries no file name or time, so equal rows give equal bytes.
    """
    if source.suffix != ".csv":
        with atomic_path(target) as tmp:
            shutil.copyfile(source, tmp)
        return
    with atomic_path(target.with_name(target.name + ".gz")) as tmp, open(tmp, "wb") as raw:
        with gzip.GzipFile(filename="", mode="wb", fileobj=raw, compresslevel=9, mtime=0) as packed:
            packed.write(source.read_bytes())
    target.unlink(missing_ok=True)  # an uncompressed copy kept before this rule


def variant_name(extra_sets: Sequence[str]) -> str:
    """A ``--set`` study's variant as compare.py and the report name it ("" for the defaults)."""
    return ",".join(sorted(extra_sets))


def _keep_evaluation(run: StudyRun, source: Path, target: Path, files: Sequence[str] = ()) -> None:
    """Copy play.py's metrics.json (and ``files``, where written) from ``source`` to ``target``."""
    write_text_atomic(target / "metrics.json", (source / "metrics.json").read_text(encoding="utf-8"))
    for name in files:
        if (source / name).is_file():
            _keep_file(source / name, target / name)
    if run.extra_sets:  # compare.py then tells a --set study's runs from the defaults' (e.g. an α sweep)
        variant = {"variant": variant_name(run.extra_sets)}
        write_text_atomic(target / SWEEP_POINT_FILE, json.dumps(variant) + "\n")


def _add_conditions(
    run: StudyRun, done: dict, missing: list[str], scripts_dir: Path, environment: dict[str, str]
) -> StudyOutcome:
    """Evaluate a finished run under the :data:`CONDITIONS` added since it finished, from its final
    checkpoint (still in the work folder), and record them in its ``run.json``."""
    checkpoint = run.train_dir / str(done.get("checkpoint", ""))
    if not checkpoint.is_file():
        return StudyOutcome(
            run, "skipped", f"done before; not evaluated under {', '.join(missing)}: {checkpoint} is not there"
        )
    commit = head_commit()
    if (failure := _evaluate(run, checkpoint, missing, scripts_dir)) is not None:
        return failure
    for condition in missing:
        _keep_condition(run, condition)
    done["conditions"] = {  # the conditions the result folder holds, a later call's additions among them
        name: list(CONDITIONS[name]) if name in missing else done.get("conditions", {}).get(name, list(specs))
        for name, specs in CONDITIONS.items()
        if name in missing or (run.result_dir / name / "metrics.json").is_file()
    }
    added = done.setdefault("added_conditions", {})
    for condition in missing:
        added[condition] = {
            "device": run.device,
            "card": environment.get("card", ""),
            "commit": commit,
        }
    write_text_atomic(run.result_dir / DONE_FILE, json.dumps(done, indent=2) + "\n")
    return StudyOutcome(run, "ok", f"{run.result_dir}: added {', '.join(missing)}")


def missing_checkpoint_evals(run: StudyRun) -> list[int]:
    """The iterations of ``run.checkpoints`` without a kept evaluation in the result folder."""
    return [n for n in run.checkpoints if not (run.result_dir / CHECKPOINTS_DIR / f"it{n}" / "metrics.json").is_file()]


def _add_checkpoint_evals(run: StudyRun, scripts_dir: Path, environment: dict[str, str]) -> StudyOutcome | None:
    """Evaluate the checkpoints of :func:`missing_checkpoint_evals` (of a done run) under
    :data:`CHECKPOINT_CONDITION`, keep each in ``checkpoints/it<N>/`` and record it in ``run.json``.

    None where nothing was missing; ``skipped`` where the work folder's checkpoints are gone (the
    result folder is complete but for them); ``failed`` where a checkpoint was never saved
    (``--checkpoints`` not a multiple of train.py's save interval) or play.py failed."""
    missing = missing_checkpoint_evals(run)
    if not missing:
        return None
    if not run.train_dir.is_dir():
        return StudyOutcome(
            run, "skipped", f"done before; checkpoints {', '.join(map(str, missing))} not evaluated: no {run.train_dir}"
        )
    saved = sorted(checkpoint_iteration(path) for path in run.train_dir.glob("model_*.pt"))
    unsaved = [n for n in missing if n not in saved]
    if unsaved:
        return StudyOutcome(
            run,
            "failed",
            f"--checkpoints {','.join(map(str, unsaved))}: not saved in {run.train_dir}; saved: {', '.join(map(str, saved))}",
        )
    commit = head_commit()
    harder = harder_override(run.train_dir / "config.json")
    done_file = run.result_dir / DONE_FILE
    for iteration in missing:
        work = run.work_dir / "eval" / CHECKPOINTS_DIR / f"it{iteration}"
        if not (work / "metrics.json").is_file():  # an earlier call's evaluation of this very file is kept
            checkpoint = run.train_dir / f"model_{iteration}.pt"
            argv = play_argv(run, checkpoint, CHECKPOINT_CONDITION, harder, scripts_dir, out=work)
            if (code := run_logged(argv, run.work_dir / f"play_it{iteration}.log")) != 0:
                return StudyOutcome(
                    run, "failed", f"play.py (checkpoint {iteration}) exited with {code}; see {run.work_dir}"
                )
        _keep_evaluation(run, work, run.result_dir / CHECKPOINTS_DIR / f"it{iteration}")
        # run.json after each one: a call cut off between them keeps what it evaluated
        done = json.loads(done_file.read_text(encoding="utf-8"))
        done.setdefault("checkpoint_evals", {})[str(iteration)] = {
            "condition": CHECKPOINT_CONDITION,
            "device": run.device,
            "card": environment.get("card", ""),
            "commit": commit,
        }
        write_text_atomic(done_file, json.dumps(done, indent=2) + "\n")
    return StudyOutcome(run, "ok", f"{run.result_dir}: checkpoints {', '.join(map(str, missing))} evaluated")


def describe_environment(device: str) -> dict[str, str]:
    """Card name, package versions and the git commit, for every run.json."""
    import torch

    card = torch.cuda.get_device_name(0) if device.startswith("cuda") and torch.cuda.is_available() else "cpu"
    versions = [f"{name} {version}" for name, version in package_versions().items()]
    return {"card": card, "versions": ", ".join(versions), "commit": head_commit()}


def head_commit() -> str:
    """The checked-out commit now (short hash; "" outside a git work tree or without git).

    Read when each train.py / play.py child starts, not once per study: a child imports the code
    on disk at its start, and a study of many runs can outlive several commits."""
    try:
        found = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    except OSError:
        return ""
    return found.stdout.strip() if found.returncode == 0 else ""


def execute_study(
    runs: Sequence[StudyRun], scripts_dir: Path, parallel: int = 1, stage: str = "all"
) -> list[StudyOutcome]:
    """Every run (its ``stage``), ``parallel`` at a time; a failure is reported on stderr as it happens
    and the rest go on."""
    if parallel < 1:
        raise InputError(f"--parallel {parallel}: allowed: an integer ≥ 1")
    if stage not in STAGES:
        raise InputError(f"--stage {stage!r} is not allowed; allowed: {', '.join(STAGES)}")
    environment = describe_environment(runs[0].device) if runs else {}
    stop_children_on_sigterm()
    outcomes: dict[str, StudyOutcome] = {}
    with ThreadPoolExecutor(max_workers=parallel) as pool:
        futures = [pool.submit(execute_run, run, scripts_dir, environment, stage) for run in runs]
        for future in as_completed(futures):
            outcome = future.result()
            outcomes[outcome.run.name] = outcome
            print(f"study: {outcome.run.name}: {outcome.status} ({outcome.message})", file=sys.stderr, flush=True)
    return [outcomes[run.name] for run in runs]


def finished_runs(results_root: str | os.PathLike[str]) -> list[Path]:
    """Result folders with a ``run.json``, sorted."""
    return sorted(path.parent for path in Path(results_root).glob(f"*/*/seed*/{DONE_FILE}"))


def pooled_runs(results_roots: Sequence[str | os.PathLike[str]]) -> dict[tuple[str, str, str], Path]:
    """The finished runs of several results folders as one: ``(task, method, "seed<S>")`` → folder.

    A run of one task, method and seed in two of the folders is refused; so is a pool without runs."""
    found: dict[tuple[str, str, str], Path] = {}
    for root in results_roots:
        for run in finished_runs(root):
            identity = (run.parent.parent.name, run.parent.name, run.name)
            if identity in found:
                raise InputError(
                    f"{run}: the same task/method/seed as {found[identity]}; give each run in one folder only"
                )
            found[identity] = run
    if not found:
        named = ", ".join(str(root) for root in results_roots)
        raise InputError(f"{named}: no finished study run (no */*/seed*/{DONE_FILE}); run `study.py run` first")
    return found
