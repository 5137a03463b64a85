"""Training-time tails of the task's yardstick cost (paper Fig. 10), shared by every algorithm.

The env puts the per-step Finsler cost of every env in ``extras["yardstick_cost"]`` ``[N]`` (always
the finsler kind with the TRUE terrain normal, whatever cost the reward uses and whatever the
estimator says), so all algorithms are measured with one ruler. Unlike play.py's episode cost,
these training-time tails carry no failure cost M.
Costs are accumulated per env in tensors during the rollout (no host synchronisation); at
``update()`` the episodes that ended in this iteration are collected and their mean and upper-tail
CVaR_0.1 are added to the loss dict, which rsl-rl logs as ``Loss/episode_cost_mean`` and
``Loss/episode_cost_cvar10``. Iterations in which no episode ended, or envs that never send the
key, add no entry (nothing is reported rather than a NaN or a fake 0). An episode that started
before training (or before a resume) is counted with only the part seen. With several GPUs each
rank reports its own episodes and rsl-rl logs rank 0's.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from legged_firl.rl.cvar import cvar_of_costs

YARDSTICK_KEY = "yardstick_cost"
"""``extras`` key of the per-step yardstick (Finsler) cost ``[N]``."""

TAIL_ALPHA = 0.1
"""Risk level of the logged cost tail (the paper's CVaR_0.1)."""


class EpisodeCostTailsMixin:
    """Mixin for rsl-rl PPO subclasses: log mean and CVaR_0.1 of the episode yardstick cost.

    Put it before the PPO class in the bases; it only wraps ``process_env_step`` and ``update``.
    """

    def __init__(self, *args: object, **kwargs: object) -> None:
        """Construct the algorithm, then allocate the per-env accumulators (outside inference mode)."""
        super().__init__(*args, **kwargs)  # type: ignore[call-arg]
        num_steps = self.storage.num_transitions_per_env  # type: ignore[attr-defined]
        num_envs = self.storage.num_envs  # type: ignore[attr-defined]
        device = self.device  # type: ignore[attr-defined]
        self._episode_cost = torch.zeros(num_envs, device=device)  # [N] running sum of the current episode
        self._ended_cost = torch.zeros(num_steps, num_envs, device=device)  # [T, N] sum at the step it ended
        self._ended = torch.zeros(num_steps, num_envs, dtype=torch.bool, device=device)  # [T, N]
        self._tail_step = 0
        self._saw_yardstick = False

    def process_env_step(
        self, obs: TensorDict, rewards: torch.Tensor, dones: torch.Tensor, extras: dict[str, torch.Tensor]
    ) -> None:
        """Record the step as the base algorithm does, then accumulate the yardstick cost."""
        super().process_env_step(obs, rewards, dones, extras)  # type: ignore[misc]
        ended = dones.reshape(-1).to(self._ended.device).bool()  # [N]
        if YARDSTICK_KEY in extras:
            self._saw_yardstick = True
            self._episode_cost += extras[YARDSTICK_KEY].reshape(-1).to(self._episode_cost)
        self._ended[self._tail_step] = ended
        self._ended_cost[self._tail_step] = self._episode_cost
        self._episode_cost.masked_fill_(ended, 0.0)
        self._tail_step += 1

    def episode_cost_stats(self) -> dict[str, float]:
        """Mean and CVaR_0.1 of the costs of episodes that ended since the last update (may be empty)."""
        steps = self._tail_step
        costs = self._ended_cost[:steps][self._ended[:steps]]  # [episodes]
        if not self._saw_yardstick or costs.numel() == 0:
            return {}
        return {
            "episode_cost_mean": costs.mean().item(),
            "episode_cost_cvar10": cvar_of_costs(costs, TAIL_ALPHA).item(),
        }

    def update(self) -> dict[str, float]:
        """Run the base algorithm's update and add the episode-cost tail statistics to its loss dict."""
        loss_dict = super().update()  # type: ignore[misc]
        loss_dict.update(self.episode_cost_stats())
        self._tail_step = 0
        return loss_dict
