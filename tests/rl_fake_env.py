"""A cheap stochastic torch VecEnv for the rl tests: point masses walking to a goal with random slips.

Follows ``rsl_rl.env.VecEnv``: ``get_observations()`` / ``step()`` return a TensorDict with groups
``"actor"`` (goal vector, velocity) and ``"critic"`` (plus the slip probability, privileged);
extras carry ``time_outs``, ``log``, ``yardstick_cost`` (an asymmetric per-step cost: speed plus
an "uphill" +y penalty) and ``metric_scale``. Episodes end on reaching the goal, on a random
"fall" (likelier when fast), or at the time limit (a time-out).
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import torch
from tensordict import TensorDict

from rsl_rl.env import VecEnv


class PointGoalEnv(VecEnv):
    """``num_envs`` 2-D point masses; action = commanded velocity; slips scale it randomly."""

    def __init__(self, num_envs: int = 16, max_episode_length: int = 10, seed: int = 0, device: str = "cpu") -> None:
        """Seeded, so a test run is reproducible."""
        self.num_envs = num_envs
        self.num_actions = 2
        self.max_episode_length = max_episode_length
        self.device = device
        self.cfg = {"name": "point_goal"}
        self.dt = 0.1
        self.generator = torch.Generator(device=device).manual_seed(seed)
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long, device=device)
        self.pos = torch.zeros(num_envs, 2, device=device)  # [N, 2]
        self.vel = torch.zeros(num_envs, 2, device=device)  # [N, 2]
        self.goal = torch.zeros(num_envs, 2, device=device)  # [N, 2]
        self.slip_prob = torch.zeros(num_envs, 1, device=device)  # [N, 1]
        self._reset(torch.ones(num_envs, dtype=torch.bool, device=device))

    def _rand(self, *shape: int) -> torch.Tensor:
        return torch.rand(*shape, generator=self.generator, device=self.device)

    def _reset(self, mask: torch.Tensor) -> None:
        # Functional updates only: the runner steps inside torch.inference_mode and tests step
        # outside it, and in-place writes to an inference tensor outside that mode would fail.
        n, rows = self.num_envs, mask[:, None]
        self.pos = torch.where(rows, (self._rand(n, 2) - 0.5) * 0.2, self.pos)
        goal = torch.tensor([1.0, 0.5], device=self.device) + 0.1 * self._rand(n, 2)
        self.goal = torch.where(rows, goal, self.goal)
        self.vel = torch.where(rows, torch.zeros_like(self.vel), self.vel)
        self.slip_prob = torch.where(rows, 0.3 * self._rand(n, 1), self.slip_prob)
        self.episode_length_buf = torch.where(mask, torch.zeros_like(self.episode_length_buf), self.episode_length_buf)

    def get_observations(self) -> TensorDict:
        """Current observations (no step)."""
        actor = torch.cat([self.goal - self.pos, self.vel], dim=-1)  # [N, 4]
        critic = torch.cat([actor, self.slip_prob], dim=-1)  # [N, 5]
        return TensorDict({"actor": actor, "critic": critic}, batch_size=[self.num_envs], device=self.device)

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """Move, score, end and reset finished episodes."""
        command = actions.clamp(-2.0, 2.0)  # [N, 2]
        slipped = self._rand(self.num_envs, 1) < self.slip_prob  # [N, 1]
        self.vel = torch.where(slipped, command * self._rand(self.num_envs, 1), command)
        before = (self.goal - self.pos).norm(dim=-1)
        self.pos = self.pos + self.vel * self.dt
        after = (self.goal - self.pos).norm(dim=-1)
        speed = self.vel.norm(dim=-1)  # [N]
        yardstick = (speed + 0.5 * self.vel[:, 1].clamp(min=0.0)) * self.dt  # [N]
        self.episode_length_buf = self.episode_length_buf + 1
        reached = after < 0.15
        fell = self._rand(self.num_envs) < 0.02 * speed
        time_outs = self.episode_length_buf >= self.max_episode_length
        dones = reached | fell | time_outs
        rewards = (before - after) - 0.1 * yardstick + 1.0 * reached.float() - 1.0 * fell.float()
        extras = {
            "time_outs": time_outs & ~(reached | fell),
            "log": {"/fake/speed": speed.mean()},
            "yardstick_cost": yardstick,
            "metric_scale": 1.0 / (1.0 + speed),
        }
        self._reset(dones)
        return self.get_observations(), rewards, dones, extras


@pytest.fixture(autouse=True, scope="module")
def single_torch_thread() -> Iterator[None]:
    """Run a test module on one torch thread: its tensors are tiny, and thread fan-out on a shared
    2-core machine only costs time. Import it into a test module to enable it there."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
