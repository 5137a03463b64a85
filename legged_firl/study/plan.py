"""Planning a reproduction study: methods × tasks × seeds at one env-step budget, and what each run still needs.

A run is ``train.py --task T --algo M --seed S --num-envs N --max-iterations K`` in a work folder
(``runs/study/<task>/<method>/seed<S>/``: checkpoints, event files, logs), then ``play.py`` once per
:data:`~legged_firl.study.layout.CONDITIONS` entry with the same evaluation seed for every method, in
the same call that trained it (the raw files do not outlive the machine they were made on).
``K = ceil(env_steps / (N · steps_per_env))``, so every method trains on the same env steps.

What a later call does with a run is decided from its result folder's summary
(:mod:`legged_firl.study.layout`) and its work folder: a run with ``run.json`` is done and skipped;
a done run lacking a condition or checkpoint evaluation asked for gets it from its final checkpoint
(if the work folder still has it); a run without ``run.json`` goes on from its work folder's last
checkpoint when that folder was started for the same plan (``study_plan.json``), else starts again.
"""

from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from legged_firl import ranges
from legged_firl.errors import InputError
from legged_firl.study.layout import (
    CHECKPOINTS_DIR,
    CONDITIONS,
    DONE_FILE,
    HARDER,
    HARDER_SLOPE_DEG,
    STEPS_PER_ENV,
)
from legged_firl.study.sweep import CHECKPOINT_NAME, last_checkpoint

PLAN_FILE = "study_plan.json"
"""Written into a run's work folder when it starts: the plan a later call may resume it under."""
STAGES: tuple[str, ...] = ("all", "train", "eval")
"""``study.py run --stage``: train and evaluate (the default: one call does both, so the raw files are
made where the checkpoints are), train only, or evaluate only (see :func:`legged_firl.study.runner.execute_run`)."""
TRAINED_ON_FILE = "trained_on.json"
"""Device, card, commit and wall time of the call that trained (last), in the work folder."""
RESUMES_FILE = "resumes.txt"
"""One line per resume of a run's training: the iteration it went on from (``run.json`` lists them)."""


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
    step_graph: bool = False
    """Train and evaluate with ``--step-graph`` (CUDA: the whole env step replayed as one graph)."""
    rollout_graph: bool = False
    """Train with ``--rollout-graph`` (CUDA: each rollout step, policy and env, replayed as one graph)."""
    update_graph: bool = False
    """Train with ``--set algo.update_graph=true`` (the PPO update as one graph). A speed option like the two
    above, so not in ``extra_sets``: a run trained with it is no ``--set`` variant of the defaults."""

    @property
    def train_graphs(self) -> list[str]:
        """The graphs training uses (``step``, ``rollout``, ``update``), for the run's ``run.json``."""
        return [
            name
            for name, on in (("step", self.step_graph), ("rollout", self.rollout_graph), ("update", self.update_graph))
            if on
        ]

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
    step_graph: bool = False,
    rollout_graph: bool = False,
    update_graph: bool = False,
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
    for flag, on in (("--step-graph", step_graph), ("--rollout-graph", rollout_graph)):
        if on and not device.startswith("cuda"):
            raise InputError(f"{flag} with --device {device!r} is not allowed; it needs cuda or cuda:I")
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
            step_graph=step_graph,
            rollout_graph=rollout_graph,
            update_graph=update_graph,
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
    if run.step_graph:
        argv.append("--step-graph")
    if run.rollout_graph:
        argv.append("--rollout-graph")
    if run.update_graph:
        argv += ["--set", "algo.update_graph=true"]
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
    if run.step_graph:
        argv.append("--step-graph")
    for spec in CONDITIONS[condition]:
        if spec == HARDER:
            if harder is None:
                continue
            spec = harder
        argv += ["--set", spec]
    return argv


def plan_of(run: StudyRun) -> dict[str, object]:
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
    match = CHECKPOINT_NAME.fullmatch(path.name)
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
    if plan != plan_of(run) or checkpoint is None or checkpoint_iteration(checkpoint) >= run.iterations:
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
    argv = training_argv(run, checkpoint, scripts_dir)
    if checkpoint is None:
        return "to do", argv
    if not argv:
        return "trained; to evaluate", []
    return f"resumes after iteration {checkpoint_iteration(checkpoint)}", argv


def training_argv(run: StudyRun, checkpoint: Path | None, scripts_dir: Path) -> list[str]:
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


def missing_checkpoint_evals(run: StudyRun) -> list[int]:
    """The iterations of ``run.checkpoints`` without a kept evaluation in the result folder."""
    return [n for n in run.checkpoints if not (run.result_dir / CHECKPOINTS_DIR / f"it{n}" / "metrics.json").is_file()]
