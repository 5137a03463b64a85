"""What every task declares, whatever its env kind: :class:`TaskBase`, which each kind's task config extends."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from legged_firl.cost import CostConfig


@dataclass(kw_only=True)
class TaskBase:
    """The fields a task file has in every env kind (the kind's own config class adds the rest)."""

    name: str
    env: str
    """Env kind (see :mod:`legged_firl.envs.kinds`); each kind's config class gives its own as the default."""
    description: str = ""
    num_envs: int = 4096
    """Default world count (train.py's --num-envs overrides it)."""
    cost: CostConfig = field(default_factory=CostConfig)
    """The cost's weights and settings (its kind is the algorithm's choice, never the task's)."""
    algo: dict[str, Any] = field(default_factory=dict)
    """Algorithm overrides this task prefers (``--set algo.KEY=VALUE`` wins over them)."""
