"""Training orchestration behind ``scripts/train.py``: validate everything, then build env + runner and learn.

Every user input is validated before the run directory is created, so bad input never leaves a
half-written run behind.
"""

from __future__ import annotations

import dataclasses
import json
import os
import random
import re
import shlex
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from legged_firl import ranges
from legged_firl.atomic import write_text_atomic
from legged_firl.config import to_dict
from legged_firl.envs.base import EvalEnv
from legged_firl.envs.kinds import make_env
from legged_firl.envs.planar_task import PlanarTaskConfig
from legged_firl.envs.task import TaskConfig, load_task, split_overrides, task_from_data, yardstick_cost
from legged_firl.errors import InputError
from legged_firl.rl import presets
from legged_firl.rl.runner import FirlRunner, TrainingStopped, safe_torch_load
from legged_firl.sim import resolve_device

DEFAULT_TASK = "flat"
DEFAULT_CPU_NUM_ENVS = 128
DEFAULT_CPU_ITERATIONS = 300
PROGRESS_LINES = 30
"""About how many progress lines a run prints when ``--progress-every`` is not given."""
EVAL_EPISODES = 200
"""Episodes of the ``play.py`` command train.py suggests at the end of a run."""
_RUN_NAME_RE = re.compile(r"^[A-Za-z0-9_.-]+$")


@dataclass(kw_only=True)
class TrainRequest:
    """What train.py was asked to do (already parsed from the command line)."""

    task: str | None = None
    """None: the ``--resume`` checkpoint's task, else ``flat``."""
    algo: str | None = None
    """None: the ``--resume`` checkpoint's algorithm, else ``ppo``."""
    num_envs: int | None = None
    max_iterations: int | None = None
    device: str = "cpu"
    seed: int | None = None
    """None: the ``--resume`` checkpoint's seed, else 0."""
    run_dir: str | None = None
    resume: str | None = None
    overrides: list[str] = field(default_factory=list)
    distributed: bool = False
    save_interval: int | None = None
    time_limit_min: float | None = None
    """Stop after the first iteration that ends this many minutes into learning (None: no limit)."""
    progress_every: int | None = None
    """Iterations between two progress lines (None: about :data:`PROGRESS_LINES` lines a run)."""
    full_summary: bool = False
    """Also print rsl-rl's per-iteration summary (some 40 lines an iteration)."""
    step_graph: bool = False
    """Replay each env step as one CUDA graph (CUDA only; the physics alone is one graph either way)."""
    rollout_graph: bool = False
    """Replay each rollout step (action, env step, bookkeeping) as one CUDA graph (CUDA only)."""


@dataclass
class TrainPlan:
    """A validated request: everything needed to start, nothing created yet."""

    task: TaskConfig | PlanarTaskConfig
    algo: str
    train_cfg: dict[str, Any]
    num_envs: int
    max_iterations: int
    device: str
    seed: int
    run_dir: Path
    resume: Path | None
    rank: int
    world_size: int
    time_limit_s: float | None = None
    progress_every: int = 1
    full_summary: bool = False
    step_graph: bool = False
    rollout_graph: bool = False
    changed_on_resume: dict[str, tuple[Any, Any]] = field(default_factory=dict)
    """``key: (old, new)`` for every setting this resumed run changes (see :func:`resume_notice`)."""


FROZEN_ON_RESUME = (
    "name",
    "env",
    "robot",
    "model",
    "terrain",
    "physics",
    "control_decimation",
    "frame_skip",
    "slope_deg",
    "goal_distance_m",
    "estimator.history",
    "algo.hidden_dims",
    "algo.activation",
    "algo.obs_normalization",
    "algo.init_std",
    "algo.num_quantiles",
    "algo.cvar_estimator",
    "algo.alpha_range",
)
"""``--set`` keys (and the tables under them) a resumed run refuses: they rebuild another world (robot,
terrain, physics, control interval, planar model, slope and course), change a saved buffer's shape
(estimator history) or the networks (layers, activation, normalisation, initial std — which a loaded
policy no longer has —, quantile atoms, CVaR estimator, the α input of an α-conditioned policy).
Everything else (rewards, costs, randomisation, schedules, learning rate, ...) may change on resume
and is reported in :attr:`TrainPlan.changed_on_resume`."""


def _frozen(key: str) -> bool:
    return any(key == frozen or key.startswith(frozen + ".") for frozen in FROZEN_ON_RESUME)


def _check_numbers(req: TrainRequest) -> None:
    """Range-check every number of the request (before any file is read or anything built)."""
    if req.seed is not None:
        ranges.check_seed("--seed", req.seed)
    if req.num_envs is not None:
        ranges.check_int("--num-envs", req.num_envs, 1, ranges.MAX_WORLDS)
    if req.max_iterations is not None:
        ranges.check_int("--max-iterations", req.max_iterations, 0, ranges.MAX_ITERATIONS)
    if req.save_interval is not None:
        ranges.check_int("--save-interval", req.save_interval, 1, ranges.MAX_ITERATIONS)
    if req.progress_every is not None:
        ranges.check_int("--progress-every", req.progress_every, 1, ranges.MAX_ITERATIONS)
    if req.time_limit_min is not None:
        ranges.check_float("--time-limit-min", req.time_limit_min, 0.0, ranges.MAX_MINUTES, low_open=True)


def _resume_task(
    req: TrainRequest, infos: dict[str, Any], pairs: list[tuple[str, Any]]
) -> tuple[Any, dict[str, tuple[Any, Any]]]:
    """The checkpoint's resolved task with the new ``--set`` pairs on top, and what they change.

    Refuses (``InputError``) a key of :data:`FROZEN_ON_RESUME` that would change its value."""
    old = infos["task_config"]
    task = task_from_data(req.task, old, pairs)  # unknown keys and bad values fail here, as on a new run
    changed = {}
    for key, value in pairs:
        before = presets.setting_value(old, req.algo, key)
        if before == value:
            continue
        if _frozen(key):
            raise InputError(
                f"--set {key}={value!r} cannot change on resume (the run has {before!r}); fixed on resume: "
                + ", ".join(FROZEN_ON_RESUME)
            )
        changed[key] = (before, value)
    return task, changed


def plan_training(req: TrainRequest) -> TrainPlan:
    """Validate a request; raises ConfigError / InputError (exit 2) and creates nothing.

    With ``--resume`` the task and algorithm settings are the checkpoint's resolved ones (its
    ``--set`` overrides included), the new ``--set`` pairs apply on top, and the seed and world
    count default to the checkpoint's; see :data:`FROZEN_ON_RESUME` for what cannot change."""
    _check_numbers(req)
    pairs = split_overrides(req.overrides)
    infos: dict[str, Any] = {}
    if req.resume is not None:
        infos = safe_torch_load(Path(req.resume), map_location="cpu").get("infos") or {}
        req = dataclasses.replace(
            req, task=req.task or infos.get("task", DEFAULT_TASK), algo=req.algo or infos.get("algo", "ppo")
        )
    req = dataclasses.replace(req, task=req.task or DEFAULT_TASK, algo=req.algo or "ppo")
    presets.check_algo(req.algo)
    for key, mine in (("task", req.task), ("algo", req.algo)):
        if key in infos and infos[key] != mine:
            raise InputError(f"--resume {str(req.resume)!r} was made for {key}={infos[key]!r}, not {mine!r}")
    changed: dict[str, tuple[Any, Any]] = {}
    if "task_config" in infos:
        task, changed = _resume_task(req, infos, pairs)
        if req.seed is not None and "seed" in infos and req.seed != infos["seed"]:
            raise InputError(f"--seed {req.seed} cannot change on resume; the run's seed is {infos['seed']}")
        saved_envs = infos.get("num_envs")
        if req.num_envs is not None and saved_envs is not None and req.num_envs != saved_envs:
            changed["num_envs"] = (saved_envs, req.num_envs)
        req = dataclasses.replace(
            req,
            seed=infos.get("seed", 0) if req.seed is None else req.seed,
            num_envs=saved_envs if req.num_envs is None else req.num_envs,
        )
    else:
        task = load_task(req.task, pairs)
    req = dataclasses.replace(req, seed=0 if req.seed is None else req.seed)
    algo_overrides = dict(task.algo)
    train_cfg = presets.make_train_cfg(req.algo, algo_overrides)
    ranges.check_algo_ranges(presets.resolve_settings(req.algo, algo_overrides))
    if req.save_interval is not None:
        train_cfg["save_interval"] = req.save_interval

    rank, world_size, local_rank = 0, 1, 0
    device = req.device
    if req.distributed:
        world_size = int(os.environ.get("WORLD_SIZE", "1"))
        rank = int(os.environ.get("RANK", "0"))
        local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        if world_size > 1:
            device = f"cuda:{local_rank}"
    device = resolve_device(device)
    # rsl-rl's per-step NaN check is three host syncs per step; the env already resets and counts
    # non-finite worlds and never returns NaN, so on a GPU the check only costs time.
    train_cfg["check_for_nan"] = device == "cpu"

    on_cpu = device == "cpu"
    if req.step_graph and on_cpu:
        raise InputError("--step-graph needs a CUDA device (--device cuda); on cpu the physics is already one graph")
    if req.rollout_graph and on_cpu:
        raise InputError("--rollout-graph needs a CUDA device (--device cuda); on cpu there are no graphs to replay")
    num_envs = req.num_envs if req.num_envs is not None else (DEFAULT_CPU_NUM_ENVS if on_cpu else task.num_envs)
    max_iterations = (
        req.max_iterations if req.max_iterations is not None else (DEFAULT_CPU_ITERATIONS if on_cpu else 1500)
    )
    time_limit_s = None if req.time_limit_min is None else 60.0 * req.time_limit_min
    batch = num_envs * train_cfg["num_steps_per_env"]
    if train_cfg["algorithm"]["num_mini_batches"] > batch:
        raise InputError(
            f"algo.num_mini_batches={train_cfg['algorithm']['num_mini_batches']} is not allowed with {num_envs} worlds;"
            f" allowed: at most the {batch} transitions of a rollout"
        )
    resume = None if req.resume is None else Path(req.resume)

    if req.run_dir is not None:
        run_dir = Path(req.run_dir)
    elif resume is not None:
        run_dir = resume.parent
    else:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        name = f"{req.algo}_s{req.seed}_{stamp}"
        if not _RUN_NAME_RE.match(task.name) or not _RUN_NAME_RE.match(name):
            raise InputError(f"run name {name!r} is not allowed")
        run_dir = Path("runs") / task.name / name
    if run_dir.exists() and any(run_dir.iterdir()) and resume is None:
        if any(run_dir.glob("model_*.pt")):
            raise InputError(f"--run-dir {str(run_dir)!r} already holds a run; use --resume or another directory")
    return TrainPlan(
        task=task,
        algo=req.algo,
        train_cfg=train_cfg,
        num_envs=num_envs,
        max_iterations=max_iterations,
        device=device,
        seed=req.seed + rank,
        run_dir=run_dir,
        resume=resume,
        rank=rank,
        world_size=world_size,
        time_limit_s=time_limit_s,
        progress_every=req.progress_every or max(1, round(max_iterations / PROGRESS_LINES)),
        full_summary=req.full_summary,
        step_graph=req.step_graph,
        rollout_graph=req.rollout_graph,
        changed_on_resume=changed,
    )


def resume_notice(plan: TrainPlan) -> str | None:
    """The one line train.py prints for a resumed run that changes settings (None: nothing changed)."""
    if not plan.changed_on_resume:
        return None
    parts = [f"{key} {old!r} -> {new!r}" for key, (old, new) in plan.changed_on_resume.items()]
    if "num_envs" in plan.changed_on_resume:
        parts.append("with another world count the worlds start fresh, so results differ from an uninterrupted run")
    return "changed on resume: " + ", ".join(parts)


def seed_everything(seed: int) -> None:
    """Seed Python, NumPy and torch (CPU and CUDA)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def build_env(
    task: TaskConfig | PlanarTaskConfig, algo: str, num_envs: int, device: str, seed: int, capture: bool = True
) -> EvalEnv:
    """The env for ``task`` with the reward cost ``algo`` asks for, its yardstick the task file's cost;
    ``capture=False`` steps its physics eagerly (the benchmark's uncaptured figure)."""
    env = make_env(
        task, num_envs=num_envs, device=device, seed=seed, cost_kind=presets.cost_kind(algo), capture=capture
    )
    env.set_yardstick_cost(yardstick_cost(task)[0])
    return env


def run_info(plan: TrainPlan, env: EvalEnv) -> dict[str, Any]:
    """Plain-data metadata stored in every checkpoint (play.py rebuilds the env from it)."""
    obs = env.get_observations()
    return {
        "task": plan.task.name,
        "algo": plan.algo,
        "seed": plan.seed,
        "task_config": to_dict(plan.task),
        "train_cfg": plan.train_cfg,
        "obs_dims": {k: int(v.shape[-1]) for k, v in obs.items()},
        "num_actions": int(env.num_actions),
        "num_envs": int(env.num_envs),
    }


def train(plan: TrainPlan) -> Path:
    """Run the plan: writes config, events, atomic ``model_*.pt`` and the exported policy into the run dir.

    The run dir is created only once the env is built and a ``--resume`` checkpoint has been
    checked against it, so a checkpoint of another observation size leaves nothing behind.
    A SIGINT or SIGTERM stops at the end of the current iteration and saves ``model_<that iteration>.pt``
    (:class:`TrainingStopped`, a ``KeyboardInterrupt``, carries its path); a second SIGINT stops
    at once without a new checkpoint (the last periodic one stays valid). A SIGTERM never does.
    """
    seed_everything(plan.seed)
    env = build_env(plan.task, plan.algo, plan.num_envs, plan.device, plan.seed)
    if plan.step_graph:
        env.enable_step_graph()
    write = plan.rank == 0
    runner = FirlRunner(env, plan.train_cfg, log_dir=str(plan.run_dir) if write else None, device=plan.device)
    runner.run_info = run_info(plan, env)
    if plan.rollout_graph:
        runner.enable_rollout_graph(emulate=not str(plan.device).startswith("cuda"))
    runner.time_limit_s = plan.time_limit_s
    runner.logger.progress_every = plan.progress_every
    runner.logger.full_summary = plan.full_summary
    if plan.resume is not None:
        runner.load(str(plan.resume))
        if "algo.learning_rate" in plan.changed_on_resume:
            # The loaded optimizer brings the saved rate; a new --set algo.learning_rate replaces it.
            runner.alg.learning_rate = float(plan.train_cfg["algorithm"]["learning_rate"])
            for group in runner.alg.optimizer.param_groups:
                group["lr"] = runner.alg.learning_rate
        for note in runner.resume_notes if write else ():
            print(f"resume: {note}")
    if write:
        plan.run_dir.mkdir(parents=True, exist_ok=True)
        # A kill -9 during a checkpoint write leaves its temporary file; it is never loadable.
        for stale in plan.run_dir.glob(".model_*.pt.*.tmp"):
            stale.unlink(missing_ok=True)
        resolved = {
            "task": to_dict(plan.task),
            "algo": plan.algo,
            "train_cfg": plan.train_cfg,
            "run": runner.run_info,
            # Same-seed CPU runs are bit-identical on one kind of CPU (docs/reliability.md); what torch ran with.
            "torch_threads": torch.get_num_threads(),
        }
        write_text_atomic(plan.run_dir / "config.json", json.dumps(resolved, indent=2, default=str))

    received: set[int] = set()

    def on_stop(signum, frame):  # noqa: ARG001
        if signum == signal.SIGINT and signal.SIGINT in received:
            raise KeyboardInterrupt
        received.add(signum)
        runner.stop_requested = True

    # SIGTERM stops like the first SIGINT and never escalates: GNU `timeout` (and a scheduler ending a
    # job) signals the whole process group, so under study.py a train.py gets SIGTERM and, from the
    # runner's handler, SIGINT too; without this the SIGTERM killed it without a checkpoint
    # (measured on the device 2026-12-22: two runs cut at iteration 68 kept only model_50.pt).
    previous = {sig: signal.signal(sig, on_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        runner.learn(plan.max_iterations)
    except TrainingStopped as stop:
        if write:
            path = plan.run_dir / f"model_{stop.iteration}.pt"
            runner.save(str(path))
            stop.checkpoint = str(path)
        if stop.reason != "time_limit":
            raise
        # The time budget ran out: a normal end (final checkpoint saved above, policy exported below).
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if write:
        export_dir = plan.run_dir / "exported"
        runner.export_policy_to_jit(str(export_dir), "policy.pt")
        runner.export_policy_to_onnx(str(export_dir), "policy.onnx")
    return plan.run_dir


def final_checkpoint(run_dir: Path) -> Path | None:
    """The run dir's checkpoint of the highest iteration (None: it holds none)."""
    found = [
        (int(m.group(1)), p) for p in run_dir.glob("model_*.pt") if (m := re.fullmatch(r"model_(\d+)\.pt", p.name))
    ]
    return max(found)[1] if found else None


def play_command(checkpoint: Path, episodes: int = EVAL_EPISODES) -> str:
    """The shell command that evaluates ``checkpoint`` (what train.py prints as the next step)."""
    return f"python scripts/play.py --checkpoint {shlex.quote(str(checkpoint))} --episodes {episodes}"
