"""Env kinds: which config dataclass and which VecEnv class a task file's ``env`` key selects.

``env = "locomotion"`` (the default) is the legged goal-reaching env on heightfield terrain;
other kinds register here by ``"module:Class"`` strings so that importing this module stays cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

from legged_firl.errors import ConfigError

ENV_KINDS: dict[str, tuple[str, str]] = {
    "locomotion": ("legged_firl.envs.task:TaskConfig", "legged_firl.envs.locomotion_env:LocomotionEnv"),
    "planar": ("legged_firl.envs.planar_task:PlanarTaskConfig", "legged_firl.envs.planar_env:PlanarEnv"),
}
"""kind -> (config dataclass, env class)."""


def _resolve(path: str) -> Any:
    module, _, attr = path.partition(":")
    return getattr(importlib.import_module(module), attr)


def check_kind(kind: object) -> str:
    """Return ``kind`` if it is a known env kind, else raise ``ConfigError`` naming the allowed ones."""
    if kind not in ENV_KINDS:
        raise ConfigError(f"env={kind!r} is not allowed; allowed: {', '.join(ENV_KINDS)}")
    return kind  # type: ignore[return-value]


def config_class(kind: str) -> type:
    """The task-config dataclass of ``kind``."""
    return _resolve(ENV_KINDS[check_kind(kind)][0])


def make_env(task: Any, num_envs: int, device: str, seed: int, cost_kind: str, capture: bool = True):
    """Build the VecEnv for ``task`` (its ``env`` field picks the class); ``capture=False``: eager physics."""
    env_class = _resolve(ENV_KINDS[check_kind(getattr(task, "env", "locomotion"))][1])
    return env_class(task, num_envs=num_envs, device=device, seed=seed, cost_kind=cost_kind, capture=capture)
