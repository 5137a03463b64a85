"""What every legged_firl env sets up the same way, whatever it simulates."""

from __future__ import annotations

from typing import Any

import torch

from legged_firl.config import to_dict
from legged_firl.cost import COST_KINDS, CostConfig
from legged_firl.errors import ConfigError


def setup_common(env: Any, task: Any, num_envs: int | None, device: str, seed: int, cost_kind: str) -> None:
    """Check ``cost_kind`` and set the attributes both envs share: ``task``, ``cfg``, ``num_envs``,
    ``device``, ``cost_kind``, the seeded ``generator`` (every random draw of the env), and the
    two cost configs — the one charged in the reward and the Finsler yardstick every algorithm is
    scored by."""
    if cost_kind not in COST_KINDS:
        raise ConfigError(f"cost kind {cost_kind!r} is not allowed; allowed: {', '.join(COST_KINDS)}")
    env.task = task
    env.cfg = to_dict(task)
    env.num_envs = int(num_envs or task.num_envs)
    env.device = device
    env.cost_kind = cost_kind
    env.generator = torch.Generator(device=device)
    env.generator.manual_seed(seed)
    env._yardstick_cost_cfg = CostConfig(**{**to_dict(task.cost), "kind": "finsler"})
    env._reward_cost_cfg = CostConfig(**{**to_dict(task.cost), "kind": cost_kind})
