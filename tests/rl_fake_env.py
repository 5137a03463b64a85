"""A cheap stochastic torch VecEnv for the rl tests: point masses walking to a goal with random slips.

Follows ``rsl_rl.env.VecEnv``: ``get_observations()`` / ``step()`` return a TensorDict with groups
``"actor"`` (goal vector, velocity) and ``"critic"`` (plus the slip probability, privileged);
extras carry ``time_outs``, ``log``, ``yardstick_cost`` (an asymmetric per-step cost: speed plus
an "uphill" +y penalty) and ``metric_scale``. Episodes end on reaching the goal, on a random
"fall" (likelier when fast), or at the time limit (a time-out).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict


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
        # Made once: a tensor built from a Python list is a host-to-device copy, which a CUDA graph cannot capture.
        self.goal_base = torch.tensor([1.0, 0.5], device=device)
        self._reset(torch.ones(num_envs, dtype=torch.bool, device=device))

    def _rand(self, *shape: int) -> torch.Tensor:
        return torch.rand(*shape, generator=self.generator, device=self.device)

    def _reset(self, mask: torch.Tensor) -> None:
        # Functional updates only: the runner steps inside torch.inference_mode and tests step
        # outside it, and in-place writes to an inference tensor outside that mode would fail.
        n, rows = self.num_envs, mask[:, None]
        self.pos = torch.where(rows, (self._rand(n, 2) - 0.5) * 0.2, self.pos)
        goal = self.goal_base + 0.1 * self._rand(n, 2)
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


class RiskyChoiceEnv(VecEnv):
    """One decision per episode between a risky and a safe action; the risk comes next or later.

    Observation (``"actor"`` = ``"critic"``): ``[at_decision, on_risky_path, on_safe_path,
    steps_left / wait_steps, context]`` with ``context ~ U(-1, 1)`` drawn per episode (it changes
    nothing, so the "states" a choice is made in differ only by it). Action ``[N, 1]``: risky if
    ``> 0``. The outcome is a single reward, ``risky_mean + risky_std·N(0, 1)`` for the risky action
    and ``safe_reward`` for the safe one (defaults 7 ± 4 vs 5: the risky action is better in mean,
    7 vs 5, and worse in CVaR_0.1, 7 − 4·1.755 = −0.02 vs 5). ``risk="next"``: the outcome is the
    reward of the decision step itself, and the episode ends. ``risk="later"``: the decision only
    picks a path (reward 0); ``wait_steps`` steps later, whatever the actions, the path pays its
    outcome and the episode ends. No time-outs.
    """

    def __init__(
        self,
        risk: str,
        num_envs: int = 64,
        wait_steps: int = 3,
        risky_mean: float = 7.0,
        risky_std: float = 4.0,
        safe_reward: float = 5.0,
        seed: int = 0,
        device: str = "cpu",
    ) -> None:
        """Seeded, so a test run is reproducible."""
        if risk not in ("next", "later"):
            raise ValueError(f"risk={risk!r}; allowed: next, later")
        self.risk = risk
        self.num_envs = num_envs
        self.num_actions = 1
        self.wait_steps = wait_steps
        self.max_episode_length = 1 if risk == "next" else wait_steps + 1
        self.device = device
        self.cfg = {"name": f"risky_choice_{risk}"}
        self.risky_mean, self.risky_std, self.safe_reward = risky_mean, risky_std, safe_reward
        self.generator = torch.Generator(device=device).manual_seed(seed)
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long, device=device)
        self.path = torch.zeros(num_envs, dtype=torch.long, device=device)  # [N] 0 deciding, 1 risky, 2 safe
        self.steps_left = torch.zeros(num_envs, device=device)  # [N]
        self.context = torch.zeros(num_envs, device=device)  # [N]
        self._reset(torch.ones(num_envs, dtype=torch.bool, device=device))

    def _reset(self, mask: torch.Tensor) -> None:
        context = 2.0 * torch.rand(self.num_envs, generator=self.generator, device=self.device) - 1.0
        self.context = torch.where(mask, context, self.context)
        self.path = torch.where(mask, torch.zeros_like(self.path), self.path)
        self.steps_left = torch.where(mask, torch.zeros_like(self.steps_left), self.steps_left)
        self.episode_length_buf = torch.where(mask, torch.zeros_like(self.episode_length_buf), self.episode_length_buf)

    def decision_observations(self, num_states: int) -> TensorDict:
        """``num_states`` fresh decision states with contexts spread over ``[-1, 1]``."""
        context = torch.linspace(-1.0, 1.0, num_states, device=self.device)
        obs = torch.stack([torch.ones_like(context), *(torch.zeros_like(context),) * 3, context], dim=-1)
        return TensorDict({"actor": obs, "critic": obs}, batch_size=[num_states], device=self.device)

    def get_observations(self) -> TensorDict:
        """Current observations (no step)."""
        obs = torch.stack(
            [
                (self.path == 0).float(),
                (self.path == 1).float(),
                (self.path == 2).float(),
                self.steps_left / self.wait_steps,
                self.context,
            ],
            dim=-1,
        )  # [N, 5]
        return TensorDict({"actor": obs, "critic": obs}, batch_size=[self.num_envs], device=self.device)

    def _outcome(self, risky: torch.Tensor) -> torch.Tensor:
        noise = torch.randn(self.num_envs, generator=self.generator, device=self.device)
        return torch.where(risky, self.risky_mean + self.risky_std * noise, torch.full_like(noise, self.safe_reward))

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """Decide, wait, pay out; reset finished episodes."""
        deciding = self.path == 0  # [N]
        chose_risky = actions[:, 0] > 0.0  # [N]
        if self.risk == "next":
            rewards = self._outcome(chose_risky)
            dones = torch.ones_like(deciding)
        else:
            paying = ~deciding & (self.steps_left <= 1.0)
            rewards = torch.where(paying, self._outcome(self.path == 1), torch.zeros(self.num_envs, device=self.device))
            dones = paying
            self.steps_left = torch.where(
                deciding, torch.full_like(self.steps_left, self.wait_steps), self.steps_left - 1.0
            )
            self.path = torch.where(deciding, torch.where(chose_risky, 1, 2), self.path)
        self.episode_length_buf = self.episode_length_buf + 1
        extras = {"time_outs": torch.zeros_like(dones), "log": {}}
        self._reset(dones)
        return self.get_observations(), rewards, dones, extras


class GoalOrStayEnv(VecEnv):
    """A walk on a line to a goal ``goal_distance`` up, where every step up costs and only arrival pays.

    Observation (``"actor"`` = ``"critic"``): ``[x / goal_distance, t / horizon]`` (``x`` reads 0 without
    ``observe_position``). Action ``[N, 1]``: the move, clipped to ``[−1, 1]``. Reward per step:
    ``−move_cost·max(move, 0)`` (climbing costs, standing and stepping down are free), plus
    ``goal_reward`` on arriving (``x ≥ goal_distance``), which ends the episode; it also ends (a
    termination: the time is observed) after ``horizon`` steps. Deterministic: all randomness is the
    policy's. Defaults: going straight up (4 steps) returns 10 − 0.35 = 9.65 with certainty, staying
    put 0, so the CVaR-optimal policy goes. A zero-mean policy with std 0.5 arrives in about 7 % of
    its episodes (fewer than α = 0.1), so the worst 10 % are episodes that climbed and did not arrive,
    and the per-episode CVaR_0.1 gradient says: climb less. Staying put is a local optimum of that
    gradient: a small step up costs and arrives nowhere.
    """

    def __init__(
        self,
        num_envs: int = 64,
        goal_distance: float = 3.5,
        horizon: int = 20,
        move_cost: float = 0.1,
        goal_reward: float = 10.0,
        observe_position: bool = True,
        device: str = "cpu",
    ) -> None:
        """All envs start at ``x = 0``; without ``observe_position`` the observed ``x`` is always 0."""
        self.observe_position = observe_position
        self.num_envs = num_envs
        self.num_actions = 1
        self.max_episode_length = horizon
        self.device = device
        self.cfg = {"name": "goal_or_stay"}
        self.goal_distance, self.horizon = goal_distance, horizon
        self.move_cost, self.goal_reward = move_cost, goal_reward
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long, device=device)
        self.x = torch.zeros(num_envs, device=device)  # [N]

    def get_observations(self) -> TensorDict:
        """Current observations (no step)."""
        x = self.x / self.goal_distance if self.observe_position else torch.zeros_like(self.x)
        obs = torch.stack([x, self.episode_length_buf / self.horizon], dim=-1)  # [N, 2]
        return TensorDict({"actor": obs, "critic": obs}, batch_size=[self.num_envs], device=self.device)

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """Move, pay, end and reset (functional updates, as :class:`PointGoalEnv`)."""
        move = actions[:, 0].clamp(-1.0, 1.0)  # [N]
        self.x = self.x + move
        self.episode_length_buf = self.episode_length_buf + 1
        arrived = self.x >= self.goal_distance
        dones = arrived | (self.episode_length_buf >= self.horizon)
        rewards = -self.move_cost * move.clamp(min=0.0) + self.goal_reward * arrived.float()
        extras = {"time_outs": torch.zeros_like(dones), "log": {}, "arrived": arrived}
        self.x = torch.where(dones, torch.zeros_like(self.x), self.x)
        self.episode_length_buf = torch.where(dones, torch.zeros_like(self.episode_length_buf), self.episode_length_buf)
        return self.get_observations(), rewards, dones, extras

    def state_dict(self) -> dict[str, object]:
        """The episode state, as FirlRunner saves an env's (so a resumed run continues these episodes)."""
        return {"episode_length_buf": self.episode_length_buf.clone(), "x": self.x.clone(), "device_type": "cpu"}

    def load_state_dict(self, state: dict) -> None:
        """Continue the episodes of :meth:`state_dict`."""
        self.episode_length_buf = state["episode_length_buf"].clone()
        self.x = state["x"].clone()

    def arrival_share(self, policy: Callable[[TensorDict], torch.Tensor]) -> float:
        """Share of ``num_envs`` fresh episodes, one per env, in which ``policy`` arrives."""
        self.x = torch.zeros_like(self.x)
        self.episode_length_buf = torch.zeros_like(self.episode_length_buf)
        arrived = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        running = torch.ones_like(arrived)
        with torch.no_grad():
            for _ in range(self.horizon):
                _, _, dones, extras = self.step(policy(self.get_observations()))
                arrived |= running & extras["arrived"]
                running &= ~dones
        return arrived.float().mean().item()


@pytest.fixture(autouse=True, scope="module")
def single_torch_thread() -> Iterator[None]:
    """Run a test module on one torch thread: its tensors are tiny, and thread fan-out on a shared
    2-core machine only costs time. Import it into a test module to enable it there."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
