"""Moving averages over finished episodes, kept on the device (no host sync per step)."""

from __future__ import annotations

import torch

EPISODE_WEIGHT = 0.01
"""Weight of one finished episode in the averages: they cover about the last 100 episodes."""


class EpisodeAverages:
    """Episode-weighted exponential averages of per-episode quantities (success, fall, energy …).

    Each step, the ``n`` episodes that finished move every average toward their batch mean by
    ``1 − (1 − EPISODE_WEIGHT)^n``, so a step with many finished episodes counts for as many
    episodes and a step with none changes nothing. The averages start at 0; dividing by the
    accumulated weight removes that pull (Adam's bias correction), so the first episodes are
    reported at their own value. A rate logged this way follows training, unlike a count since
    the env was built.
    """

    def __init__(self, names: tuple[str, ...], device: torch.device | str) -> None:
        """One average per name, all 0 with no weight yet."""
        self._sum = {k: torch.zeros((), device=device) for k in names}
        self._weight = torch.zeros((), device=device)  # how much of the averages is data, not the 0 start

    def update(self, done: torch.Tensor, values: dict[str, torch.Tensor]) -> None:
        """Fold in the episodes that finished this step: ``done`` [N] bool, ``values[name]`` [N]."""
        n_done = done.sum()
        gain = 1.0 - (1.0 - EPISODE_WEIGHT) ** n_done.float()
        for key, value in values.items():
            batch_mean = (value * done).sum() / n_done.clamp(min=1)
            self._sum[key] = self._sum[key] + gain * (batch_mean - self._sum[key])
        self._weight = self._weight + gain * (1.0 - self._weight)

    def averages(self) -> dict[str, torch.Tensor]:
        """Current bias-corrected averages (0-dim tensors on the device; 0 before any episode ends)."""
        return {k: v / self._weight.clamp(min=1e-6) for k, v in self._sum.items()}

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Copies of the sums and the weight (a resumed run continues the averages)."""
        return {"weight": self._weight.clone(), **{f"sum.{k}": v.clone() for k, v in self._sum.items()}}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restore a :meth:`state_dict` (the averaged names must match)."""
        self._weight = state["weight"].to(self._weight.device).clone()
        self._sum = {k: state[f"sum.{k}"].to(v.device).clone() for k, v in self._sum.items()}
