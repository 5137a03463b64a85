"""The goal-reaching env skeleton both envs subclass, and the protocol training and evaluation read.

:meth:`GoalReachingEnv.step` is the whole order of a step, in one method:

actions → physics → state → cost (charged and yardstick) → outcomes (goal, falls, time-out) →
reward terms → :class:`StepRecord` → episode statistics → end-of-step bookkeeping → logs →
masked reset of finished worlds → observations.

A subclass fills in the hooks (how actions become controls, what the state holds, how far the
goal is, which terms it declares, how a world resets). Nothing in the step synchronises with the
host: no ``.item()``, ``.cpu()`` or Python loop over worlds; finished worlds are reset under a mask.
"""

from __future__ import annotations

from abc import abstractmethod
from typing import Any, Protocol, runtime_checkable

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from legged_firl.config import to_dict
from legged_firl.cost import COST_KINDS, CostConfig, CostInputs, step_cost
from legged_firl.envs.common import episode_state, load_episode_state
from legged_firl.envs.episode_stats import EpisodeAverages
from legged_firl.envs.records import CourseMap, StepOutcome, StepRecord
from legged_firl.envs.terms import (
    FALL_REASONS,
    FallTerm,
    ObsTerm,
    RewardTerm,
    RewardTerms,
    State,
    falls,
    noise_half_widths,
    observe,
)
from legged_firl.errors import ConfigError, InputError
from legged_firl.sim import SimWorld
from legged_firl.sim.step_graph import StepGraph

__all__ = ["FALL_REASONS", "CourseMap", "EvalEnv", "GoalReachingEnv", "StepOutcome", "StepRecord"]


@runtime_checkable
class EvalEnv(Protocol):
    """What ``training.py`` and ``eval/evaluate.py`` read of an env (both envs satisfy it)."""

    num_envs: int
    num_actions: int
    dt: float
    max_episode_length: int
    device: str
    sim: SimWorld
    goal: torch.Tensor  # [N, 3]
    start_xy: torch.Tensor  # [N, 2]
    last_record: StepRecord | None
    records_estimator_support: bool
    num_rows: int
    default_eval_row: int
    effort_limit_nm: float | None
    task: Any
    cost_kind: str
    reward_terms: dict[str, RewardTerm]
    keeps_reward_terms: bool
    last_reward_terms: dict[str, torch.Tensor]

    def get_observations(self) -> TensorDict: ...
    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]: ...
    def enable_step_graph(self, emulate: bool = False) -> None: ...
    def set_rows(self, rows: torch.Tensor, pin: bool = True) -> None: ...
    def robot_mass_kg(self) -> torch.Tensor: ...
    def base_mass_kg(self) -> float: ...
    def difficulty(self, row: int) -> tuple[str, float]: ...
    def course_map(self, row: int) -> CourseMap: ...


class GoalReachingEnv(VecEnv):
    """Batched goal-reaching episodes in mujoco-warp worlds, an rsl-rl ``VecEnv``; subclasses fill in the hooks."""

    reward_terms: dict[str, RewardTerm] = {}
    """Name -> :class:`~legged_firl.envs.terms.RewardTerm`, summed in this order."""
    fall_terms: tuple[FallTerm, ...] = ()
    """Ways to fall, lowest priority first (a later term's reason wins)."""
    actor_terms: dict[str, ObsTerm] = {}
    """Blocks of the actor observation (the critic sees them noise-free first)."""
    critic_terms: dict[str, ObsTerm] = {}
    """Privileged blocks the critic adds."""
    actor_noise: bool = False
    """Draw uniform noise on the actor blocks (half-widths from the terms, times :meth:`_noise_level`)."""
    episode_values: tuple[str, ...] = ("success", "fall")
    """Per-episode quantities averaged over recently finished episodes (see :meth:`_episode_values`)."""
    log_cost_share: bool = False
    """Log ``Reward/cost_share``: |cost term| / |progress term| of the step (the calibration's target)."""
    keeps_reward_terms: bool = False
    """Keep each reward term of the last step per world in ``last_reward_terms`` (the calibration reads it)."""

    sim: SimWorld
    dt: float
    max_episode_length: int
    num_actions: int
    num_rows: int = 1
    default_eval_row: int = 0
    effort_limit_nm: float | None = None
    """Actuator torque limit (N·m) where the actuators have one (evaluation's torque saturation)."""

    def _setup_common(self, task: Any, num_envs: int | None, device: str, seed: int, cost_kind: str) -> None:
        """Check ``cost_kind``; set ``task``, ``cfg``, ``num_envs``, ``device``, the seeded ``generator``
        (every random draw of the env) and the two cost configs: the one charged in the reward and
        the Finsler yardstick every algorithm is scored by."""
        if cost_kind not in COST_KINDS:
            raise ConfigError(f"cost kind {cost_kind!r} is not allowed; allowed: {', '.join(COST_KINDS)}")
        self.task = task
        self.cfg = to_dict(task)
        self.num_envs = int(num_envs or task.num_envs)
        self.device = device
        self.cost_kind = cost_kind
        self.generator = torch.Generator(device=device)
        self.generator.manual_seed(seed)
        self.set_yardstick_cost(task.cost)
        self._reward_cost_cfg = CostConfig(**{**to_dict(task.cost), "kind": cost_kind})
        self.common_step_counter = 0
        self.step_count = torch.zeros((), dtype=torch.long, device=device)
        """``common_step_counter`` on the device, for what a step computes from it (a graph cannot read Python)."""
        self.step_graph: StepGraph | None = None  # set by enable_step_graph

    def set_yardstick_cost(self, cost: CostConfig) -> None:
        """Score every step with ``cost``'s weights as a Finsler cost (default: the task's own cost).

        train.py and play.py give the task file's cost (:func:`legged_firl.envs.task.yardstick_cost`), so a
        run trained with other ``cost.*`` weights is still measured with the one ruler."""
        self._yardstick_cost_cfg = CostConfig(**{**to_dict(cost), "kind": "finsler"})

    @property
    def yardstick_cost_config(self) -> CostConfig:
        """The Finsler cost the yardstick is measured with."""
        return self._yardstick_cost_cfg

    def _setup_episode_buffers(self) -> None:
        """Buffers every goal-reaching env keeps per world, and its reward terms."""
        n, dev = self.num_envs, self.device
        self.episode_length_buf = torch.zeros(n, dtype=torch.long, device=dev)
        self.actions = torch.zeros(n, self.num_actions, device=dev)
        self.rows = torch.zeros(n, dtype=torch.long, device=dev)
        self.goal = torch.zeros(n, 3, device=dev)
        self.start_xy = torch.zeros(n, 2, device=dev)
        self.prev_goal_dist = torch.zeros(n, device=dev)
        self._nan_resets = torch.zeros((), device=dev)
        self._episode_avg = EpisodeAverages(self.episode_values, dev)
        self._noise_widths: torch.Tensor | None = None
        self.last_record: StepRecord | None = None
        self.records_estimator_support = False
        """Evaluation sets this: records then also say where the estimator's footholds lie on one plane."""
        self.rows_pinned = False  # set_rows(pin=True): no curriculum moves, no new draws on reset
        self.last_reward_terms: dict[str, torch.Tensor] = {}
        """Each reward term of the last step per world [N] (after the weights), while ``keeps_reward_terms``."""
        self.rewards = RewardTerms(self.reward_terms, self, self.task.reward)

    # ------------------------------------------------------------------------------ VecEnv API
    def get_observations(self) -> TensorDict:
        """Observations of the current state (groups ``actor`` and ``critic``)."""
        return self._obs

    def reset(self) -> TensorDict:
        """Reset every world (new draws; the legged env also draws new difficulty rows, unless pinned)."""
        self._choose_rows()
        self.reset_worlds(torch.ones(self.num_envs, dtype=torch.bool, device=self.device))
        return self._obs

    @property
    def state(self) -> State:
        """The state dict the observations were made from (after the last step's resets), for terms and tools."""
        return self._state

    EPISODE_STATE: tuple[str, ...] = ()
    """Attributes :meth:`state_dict` saves besides the simulator, reward-term memory, averages, observations, generator."""

    def state_dict(self) -> dict:
        """Everything a resumed run needs to continue these worlds bit for bit."""
        return {**episode_state(self, self.EPISODE_STATE), "reward_terms": self.rewards.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        """Continue from a :meth:`state_dict` of an env of the same task and world count (``InputError`` otherwise)."""
        load_episode_state(self, state, self.EPISODE_STATE)
        self.rewards.load_state_dict(state.get("reward_terms", {}))
        self.step_count.fill_(self.common_step_counter)

    def reset_worlds(self, mask: torch.Tensor) -> None:
        """Reset the worlds in ``mask`` [N] bool (others untouched) and observe again."""
        self._reset_worlds(mask)
        self._refresh()

    def set_rows(self, rows: torch.Tensor, pin: bool = True) -> None:
        """Put every world on rows [N] and reset them all; ``pin`` (evaluation) keeps every episode on them."""
        self.rows = rows.to(self.device).long().clamp(0, self.num_rows - 1)
        self.rows_pinned = pin
        self.reset_worlds(torch.ones(self.num_envs, dtype=torch.bool, device=self.device))

    def enable_step_graph(self, emulate: bool = False) -> None:
        """From now on replay each step as one CUDA graph (physics and torch work; see StepGraph);
        ``emulate``: on any device, check each step against the graph's rules instead."""
        if not emulate and not str(self.device).startswith("cuda"):
            raise InputError(f"a step graph needs a CUDA device; this env is on {self.device}")
        self.step_graph = StepGraph(self, self._step, emulate=emulate)

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """Apply ``actions`` [N, J] for one control interval; auto-reset finished worlds."""
        return self._step(actions) if self.step_graph is None else self.step_graph(actions)

    def _step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        self._apply_actions(actions)
        self._before_physics()
        self.sim.step()
        self.episode_length_buf = self.episode_length_buf + 1
        self.common_step_counter += 1
        self.step_count += 1

        s = self._read_state()
        cost_inputs = self._sense(s)
        reward_cost, cost_terms = step_cost(self._reward_cost_cfg, cost_inputs)
        # The yardstick is one ruler for every policy: the true terrain normal, not the policy's
        # own estimate; where the cost sees an estimate, the estimated-normal figure is kept beside it.
        yardstick, _ = step_cost(self._yardstick_cost_cfg, cost_inputs)
        yardstick_est: torch.Tensor | None = None
        true_inputs = self._true_cost_inputs(s, cost_inputs)
        if true_inputs is not None:
            yardstick_est = yardstick
            yardstick, _ = step_cost(self._yardstick_cost_cfg, true_inputs)
        out = self._outcomes(s)
        s.update(goal_dist=out.goal_dist, success=out.success, fall=out.fall, cost=reward_cost)

        reward, reward_terms = self.rewards.compute(self, s)
        if self.keeps_reward_terms:
            self.last_reward_terms = reward_terms  # per world [N]: the calibration measures them
        # A world that blew up gets no reward and no bootstrap: its numbers mean nothing.
        reward = torch.where(out.healthy, reward, torch.zeros_like(reward))
        yardstick = torch.where(out.healthy, yardstick * self.dt, torch.zeros_like(yardstick))
        if yardstick_est is not None:
            yardstick_est = torch.where(out.healthy, yardstick_est * self.dt, torch.zeros_like(yardstick_est))
        self._after_reward(s)
        self.last_record = self._record(s, out, yardstick, yardstick_est)
        self._nan_resets += (~out.healthy).sum()
        self._episode_avg.update(out.done, self._episode_values(s, out))
        self.prev_goal_dist = torch.where(out.healthy, out.goal_dist, self.prev_goal_dist)
        self._end_step(s, out)
        log = self._log(s, cost_terms, reward_cost, yardstick, reward_terms, yardstick_est)

        self._reset_worlds(out.done)
        self._refresh()
        extras = {
            "time_outs": out.time_out,
            "log": log,
            "yardstick_cost": yardstick,
            "metric_scale": self._metric_scale(cost_inputs),
        }
        return self._obs, reward, out.done, extras

    # ------------------------------------------------------------------------- shared steps
    def _outcomes(self, s: State) -> StepOutcome:
        """Success, falls (by the fall terms), time-out and non-finite worlds of this step."""
        healthy = s["finite"]
        goal_dist = self._goal_distance(s)
        success = self._reached(goal_dist)
        fall, reason = falls(self.fall_terms, self, s)
        fall = fall & ~success & healthy
        success = success & healthy
        time_out = (self.episode_length_buf >= self.max_episode_length) & ~success & ~fall
        done = success | fall | time_out | ~healthy
        reason = torch.where(fall, reason, torch.full_like(reason, -1))
        return StepOutcome(goal_dist, success, fall, reason, time_out, healthy, done)

    def _record(
        self, s: State, out: StepOutcome, yardstick: torch.Tensor, yardstick_est: torch.Tensor | None = None
    ) -> StepRecord:
        kinematics = {k: torch.nan_to_num(v) for k, v in self._record_kinematics(s, out).items()}
        return StepRecord(
            **kinematics,
            yardstick_cost=yardstick,
            yardstick_cost_estimated_normal=yardstick_est,
            done=out.done,
            success=out.success,
            fall=out.fall,
            time_out=out.time_out,
            fall_reason=out.fall_reason,
        )

    def _log(
        self,
        s: State,
        cost_terms: dict[str, torch.Tensor],
        reward_cost: torch.Tensor,
        yardstick: torch.Tensor,
        reward_terms: dict[str, torch.Tensor],
        yardstick_est: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """Scalar tensors for tensorboard; episode figures are averages over about the last 100 episodes."""
        log = {f"Cost/{k}": v.mean() for k, v in cost_terms.items()}
        log["Cost/total"] = reward_cost.mean()
        log["Cost/yardstick"] = yardstick.mean()
        if yardstick_est is not None:
            log["Cost/yardstick_estimated_normal"] = yardstick_est.mean()
        log.update({f"Reward/{k}": v.mean() for k, v in reward_terms.items()})
        if self.log_cost_share:
            # Realised share of the cost term in the progress term (the calibration's target: reward.cost_share).
            progress = reward_terms["progress"].abs().mean().clamp(min=1e-9)
            log["Reward/cost_share"] = reward_terms["cost"].abs().mean() / progress
        episodes = self._episode_avg.averages()
        log["Episode/success_rate"] = episodes["success"]
        log["Episode/fall_rate"] = episodes["fall"]
        log.update(self._extra_log(s, episodes))
        log["Health/nan_resets"] = self._nan_resets.clone()
        log["Health/constraint_overflows"] = self.sim.constraint_overflows.clone()
        log["Health/contact_overflows"] = self.sim.contact_overflows.clone()
        return log

    def _refresh(self) -> None:
        """Read the state and observe it (after any reset)."""
        self._state = self._read_state()
        self._obs = self._observations(self._state)

    def _observations(self, s: State) -> TensorDict:
        """``actor``: the actor blocks (+ noise); ``critic``: the same blocks noise-free, then the privileged ones."""
        blocks = observe(self.actor_terms, self, s)
        base = torch.nan_to_num(torch.cat(blocks, dim=-1), nan=0.0, posinf=0.0, neginf=0.0)
        actor = base
        if self.actor_noise:
            if self._noise_widths is None:
                self._noise_widths = noise_half_widths(self.actor_terms, blocks).to(self.device)
            widths = self._noise_widths * self._noise_level()
            actor = base + widths * (2.0 * torch.rand(base.shape, device=self.device, generator=self.generator) - 1.0)
        critic = torch.cat([base, *observe(self.critic_terms, self, s)], dim=-1)
        critic = torch.nan_to_num(critic, nan=0.0, posinf=0.0, neginf=0.0)
        return TensorDict({"actor": actor, "critic": critic}, batch_size=[self.num_envs], device=self.device)

    def _episode_values(self, s: State, out: StepOutcome) -> dict[str, torch.Tensor]:
        """Per-world values of the quantities in :attr:`episode_values` for the episodes ending now."""
        return {"success": out.success.float(), "fall": out.fall.float()}

    # ----------------------------------------------------------------------------- hooks
    def _choose_rows(self) -> None:
        """Draw difficulty rows before a full reset (one-row courses keep row 0)."""

    @abstractmethod
    def _apply_actions(self, actions: torch.Tensor) -> None:
        """Implemented by each env."""

    def _before_physics(self) -> None:
        """Forces and kicks applied before this interval's physics (pushes, wind)."""

    @abstractmethod
    def _read_state(self) -> State:
        """Implemented by each env."""

    @abstractmethod
    def _sense(self, s: State) -> CostInputs:
        """Add what the cost and terms need beyond the raw state to ``s``; return the cost inputs."""

    def _true_cost_inputs(self, s: State, cost_inputs: CostInputs) -> CostInputs | None:
        """The cost inputs with the true terrain normal for the yardstick; None where ``cost_inputs``
        already have it (the yardstick then has no estimated-normal twin)."""
        return None

    @abstractmethod
    def _goal_distance(self, s: State) -> torch.Tensor:
        """Implemented by each env."""

    @abstractmethod
    def _reached(self, goal_dist: torch.Tensor) -> torch.Tensor:
        """Implemented by each env."""

    def _after_reward(self, s: State) -> None:
        """Bookkeeping between the reward and the record (e.g. per-episode integrals)."""

    @abstractmethod
    def _record_kinematics(self, s: State, out: StepOutcome) -> dict[str, torch.Tensor]:
        """The StepRecord fields besides the outcomes (NaN replaced by the caller)."""

    def _end_step(self, s: State, out: StepOutcome) -> None:
        """Bookkeeping before the reset (last actions, curriculum rows)."""

    def _extra_log(self, s: State, episodes: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {}

    @abstractmethod
    def _metric_scale(self, cost_inputs: CostInputs) -> torch.Tensor:
        """Implemented by each env."""

    def _noise_level(self) -> float:
        return 1.0

    @abstractmethod
    def _reset_worlds(self, mask: torch.Tensor) -> None:
        """Implemented by each env."""
