"""Training orchestration behind ``scripts/train.py``: validate everything, then build env + runner and learn.

Every user input is validated before the run directory is created, so bad input never leaves a
half-written run behind.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import random
import re
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from legged_firl.config import to_dict
from legged_firl.envs.kinds import make_env
from legged_firl.envs.locomotion_env import LocomotionEnv
from legged_firl.envs.task import TaskConfig, load_task, split_overrides
from legged_firl.errors import InputError
from legged_firl.rl import presets
from legged_firl.eval._atomic import write_text_atomic
from legged_firl.rl.runner import FirlRunner, TrainingStopped, safe_torch_load
from legged_firl.sim import resolve_device

DEFAULT_TASK = "flat"
DEFAULT_CPU_NUM_ENVS = 128
DEFAULT_CPU_ITERATIONS = 300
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
    seed: int = 0
    run_dir: str | None = None
    resume: str | None = None
    overrides: list[str] = field(default_factory=list)
    distributed: bool = False
    save_interval: int | None = None
    time_limit_min: float | None = None
    """Stop after the first iteration that ends this many minutes into learning (None: no limit)."""


@dataclass
class TrainPlan:
    """A validated request: everything needed to start, nothing created yet."""

    task: TaskConfig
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


def plan_training(req: TrainRequest) -> TrainPlan:
    """Validate a request; raises ConfigError / InputError (exit 2) and creates nothing."""
    pairs = split_overrides(req.overrides)
    if req.resume is not None and (req.task is None or req.algo is None):
        infos = safe_torch_load(Path(req.resume), map_location="cpu").get("infos") or {}
        req = dataclasses.replace(
            req, task=req.task or infos.get("task", DEFAULT_TASK), algo=req.algo or infos.get("algo", "ppo")
        )
    req = dataclasses.replace(req, task=req.task or DEFAULT_TASK, algo=req.algo or "ppo")
    task = load_task(req.task, pairs)
    if req.algo not in presets.ALGORITHMS:
        from legged_firl.errors import ConfigError

        raise ConfigError(f"unknown --algo {req.algo!r}; allowed: {', '.join(presets.ALGORITHMS)}")
    algo_overrides = dict(task.algo)
    train_cfg = presets.make_train_cfg(req.algo, algo_overrides)
    if req.save_interval is not None:
        if req.save_interval < 1:
            raise InputError(f"--save-interval {req.save_interval} is not allowed; must be >= 1")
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
    num_envs = req.num_envs if req.num_envs is not None else (DEFAULT_CPU_NUM_ENVS if on_cpu else task.num_envs)
    if num_envs <= 0:
        raise InputError(f"--num-envs {num_envs} is not allowed; must be > 0")
    max_iterations = req.max_iterations if req.max_iterations is not None else (DEFAULT_CPU_ITERATIONS if on_cpu else 1500)
    if max_iterations < 0:
        raise InputError(f"--max-iterations {max_iterations} is not allowed; must be >= 0")

    time_limit_s = None
    if req.time_limit_min is not None:
        if not (math.isfinite(req.time_limit_min) and req.time_limit_min > 0):
            raise InputError(f"--time-limit-min {req.time_limit_min} is not allowed; must be a number of minutes > 0")
        time_limit_s = 60.0 * req.time_limit_min

    resume = None
    if req.resume is not None:
        resume = Path(req.resume)
        loaded = safe_torch_load(resume, map_location="cpu")
        infos = loaded.get("infos") or {}
        for key, mine in (("task", task.name), ("algo", req.algo)):
            if key in infos and infos[key] != mine:
                raise InputError(f"--resume {str(resume)!r} was made for {key}={infos[key]!r}, not {mine!r}")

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
    )


def seed_everything(seed: int) -> None:
    """Seed Python, NumPy and torch (CPU and CUDA)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def build_env(task: TaskConfig, algo: str, num_envs: int, device: str, seed: int) -> LocomotionEnv:
    """The env for ``task`` with the reward cost ``algo`` asks for."""
    return make_env(task, num_envs=num_envs, device=device, seed=seed, cost_kind=presets.cost_kind(algo))


def run_info(plan: TrainPlan, env: LocomotionEnv) -> dict[str, Any]:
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
    }


def train(plan: TrainPlan) -> Path:
    """Run the plan: writes config, events, atomic ``model_*.pt`` and the exported policy into the run dir.

    The run dir is created only once the env is built and a ``--resume`` checkpoint has been
    checked against it, so a checkpoint of another observation size leaves nothing behind.
    A SIGINT stops at the end of the current iteration and saves ``model_<that iteration>.pt``
    (:class:`TrainingStopped`, a ``KeyboardInterrupt``, carries its path); a second SIGINT stops
    at once without a new checkpoint (the last periodic one stays valid).
    """
    seed_everything(plan.seed)
    env = build_env(plan.task, plan.algo, plan.num_envs, plan.device, plan.seed)
    write = plan.rank == 0
    runner = FirlRunner(env, plan.train_cfg, log_dir=str(plan.run_dir) if write else None, device=plan.device)
    runner.run_info = run_info(plan, env)
    runner.time_limit_s = plan.time_limit_s
    if plan.resume is not None:
        runner.load(str(plan.resume))
    if write:
        plan.run_dir.mkdir(parents=True, exist_ok=True)
        # A kill -9 during a checkpoint write leaves its temporary file; it is never loadable.
        for stale in plan.run_dir.glob(".model_*.pt.*.tmp"):
            stale.unlink(missing_ok=True)
        resolved = {"task": to_dict(plan.task), "algo": plan.algo, "train_cfg": plan.train_cfg, "run": runner.run_info}
        write_text_atomic(plan.run_dir / "config.json", json.dumps(resolved, indent=2, default=str))

    def on_sigint(signum, frame):  # noqa: ARG001
        if runner.stop_requested:
            raise KeyboardInterrupt
        runner.stop_requested = True

    previous = signal.signal(signal.SIGINT, on_sigint)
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
        signal.signal(signal.SIGINT, previous)
    if write:
        export_dir = plan.run_dir / "exported"
        runner.export_policy_to_jit(str(export_dir), "policy.pt")
        runner.export_policy_to_onnx(str(export_dir), "policy.onnx")
    return plan.run_dir
