"""benchmark.py ``--policy``: the worlds walked by a trained policy before the timings.

The env is the checkpoint's own task (so its actor's observations fit); its mean action drives the worlds for
:data:`POLICY_STEPS` env steps, and its actions at the state reached are the timed steps' targets, so the
physics timed is that of robots walking as trained rather than of random targets' falling robots.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from legged_firl.envs.task import task_from_data
from legged_firl.errors import InputError
from legged_firl.eval.evaluate import inference_policy
from legged_firl.rl.runner import safe_torch_load

POLICY_STEPS = 100
"""Env steps a ``--policy`` drives the worlds before the timings (2 s of a 20-ms control step)."""


def policy_run(checkpoint: str, task: str, algo: str, overrides: list[str]) -> tuple[Any, dict[str, Any]]:
    """The checkpoint's task (its own resolved config) and run record, checked against the benchmark's request."""
    infos = safe_torch_load(checkpoint, map_location="cpu").get("infos") or {}
    if "task_config" not in infos:
        raise InputError(f"--policy {checkpoint!r}: no run record; allowed: a checkpoint legged_firl's train.py wrote")
    if (infos.get("task"), infos.get("algo")) != (task, algo):
        raise InputError(
            f"--policy {checkpoint!r} is a {infos.get('algo')} policy of {infos.get('task')!r}; "
            f"allowed: one of --task {task} --algo {algo}"
        )
    if overrides:
        raise InputError("--set with --policy is not allowed: the env is the checkpoint's own task")
    return task_from_data(infos["task"], infos["task_config"]), infos


def checkpoint_policy(env: Any, infos: dict[str, Any], checkpoint: str, device: str) -> Callable[[Any], torch.Tensor]:
    """The checkpoint's mean action on ``env`` (building it resets ``env``'s worlds)."""
    return inference_policy(env, infos, Path(checkpoint), device)


def walk_with_policy(env: Any, policy: Callable[[Any], torch.Tensor]) -> torch.Tensor:
    """Drive ``env`` with ``policy`` for :data:`POLICY_STEPS` steps; its actions at the state reached."""
    obs = env.get_observations()
    for _ in range(POLICY_STEPS):
        with torch.inference_mode():
            actions = policy(obs)
        obs, _, _, _ = env.step(actions)
    with torch.inference_mode():
        actions = policy(obs)
    return actions.clone()  # a normal tensor, outside inference mode
