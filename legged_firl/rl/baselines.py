"""Baselines of the paper (App. C, K, M) as rsl-rl algorithms, each a small PPO subclass.

All of them log the episode yardstick-cost tails (:mod:`legged_firl.rl.tails`). ``ppo`` and
``ppo_finsler`` are :class:`PPOWithTails` (rsl-rl's PPO unchanged), ``qr_ac`` is
:class:`~legged_firl.rl.firl_ac.FiRLAC` without the KL penalty (see :mod:`legged_firl.rl.presets`).
"""

from __future__ import annotations

import torch
from rsl_rl.algorithms import PPO
from rsl_rl.models import MLPModel
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict

from legged_firl.errors import ConfigError
from legged_firl.rl.cvar import DEFAULT_ALPHA, tail_rank
from legged_firl.rl.episode_cvar import EpisodeBudget
from legged_firl.rl.exploration import StdBoundsMixin
from legged_firl.rl.losses import normalize_advantages
from legged_firl.rl.presets import min_cap_value
from legged_firl.rl.soft_risk import DEFAULT_SOFT_RISK_FRACTION, SoftRiskMixin
from legged_firl.rl.stepwise_ppo import LossTerms, StepwisePPO, record_extra
from legged_firl.rl.tails import EpisodeCostTailsMixin
from legged_firl.rl.update_graph import StepwiseUpdateGraphMixin, UpdateGraphMixin

METRIC_SCALE_KEY = "metric_scale"
"""``extras`` key of the per-env positive metric scale ``[N]`` read by :class:`RiemannianPPO`."""


class PPOWithTails(EpisodeCostTailsMixin, StdBoundsMixin, UpdateGraphMixin, PPO):
    """rsl-rl's PPO, unchanged except that it also logs the episode yardstick-cost tails."""


class CVaRPPO(SoftRiskMixin, EpisodeCostTailsMixin, StdBoundsMixin, StepwiseUpdateGraphMixin, StepwisePPO):
    """CVaR-PPO by return capping: Mead et al., "Return Capping: Sample-Efficient CVaR Policy Gradient
    Optimisation" (ICML 2025): plain PPO on episode returns capped at ``C``, ``C`` tracking VaR_α.

    With ``G_t = Σ_{k≤t} r_k`` the episode's (undiscounted) return after step ``t``, PPO sees the reward
    ``r̃_t = min(G_t, C) − min(G_{t−1}, C)``, so an episode's rewards sum to ``min(G_T, C)`` and
    ``E[min(G, C)] = α·CVaR_α + (1 − α)·C`` at ``C = VaR_α``: the gradient only pushes on the lower
    tail. Per env the algorithm carries the headroom ``h_t = C − G_{t−1}`` (:attr:`_budget`, an
    :class:`~legged_firl.rl.episode_cvar.EpisodeBudget` with ``ν = C`` and γ = 1, saved with the
    rollout state), so ``r̃_t = min(r_t, h_t) − min(0, h_t)``. After every rollout the cap moves toward
    ``q̂_α``, the ``⌈α·M⌉``-th smallest return of the ``M`` episodes that ended in it:
    ``C ← max(C + cap_step·(q̂_α − C), C_M)`` (``cap_step`` 0.2, the paper's), starting at ``C = C_M``: the
    minimum cap ``C_M`` (``min_cap``, 0 by default: the authors' code starts its cap at 0 and floors it at
    ``minimum_return_cap``) keeps the gradient from vanishing while every finished episode is a failure,
    which would otherwise pull ``C`` down to a failure's return, so that a policy that merely stops failing
    collects all the capped return there is. Every running episode's headroom moves with ``C``. With
    ``min_cap = None`` there is no floor and ``C = q̂_α`` the first time; until an episode has ended there
    is then no cap. At
    ``α = 1`` none is applied (rsl-rl's PPO on the raw rewards). The α is the soft risk schedule's
    (:mod:`legged_firl.rl.soft_risk`). Departures: ``C`` moves between rollouts while an episode runs
    (its rewards then sum to ``min(G_T, C)`` only up to the moves); the critic does not see ``G_t``;
    rsl-rl's time-out bootstrap is added to the capped reward.
    """

    alpha: float
    """Target risk level α of the cap (0.1, matched to FiRL)."""

    cap_step: float
    """Step size of the cap's move toward the α-quantile of finished episode returns."""

    min_cap: float | None
    """The minimum cap ``C_M`` the cap never falls below (None: no floor)."""

    return_cap: torch.Tensor
    """The cap ``C`` ``[]`` (saved in checkpoints)."""

    cap_ready: torch.Tensor
    """``[]`` bool: True once an episode has ended and ``C`` was set from returns (saved in checkpoints)."""

    def __init__(
        self,
        actor: MLPModel,
        critic: MLPModel,
        storage: RolloutStorage,
        alpha: float = DEFAULT_ALPHA,
        cap_step: float = 0.2,
        min_cap: float | str | None = 0.0,
        soft_risk_fraction: float = DEFAULT_SOFT_RISK_FRACTION,
        soft_risk_delay: float = 0.0,
        **ppo_kwargs: object,
    ) -> None:
        """Stepwise PPO (no KL penalty) plus the cap, its schedule and the per-env headroom."""
        super().__init__(actor, critic, storage, **ppo_kwargs)
        self.alpha = float(alpha)  # validated by presets.resolve_settings
        if not 0.0 < cap_step <= 1.0:
            raise ConfigError(f"algo.cap_step={cap_step} is not allowed; must be in (0, 1]")
        self.cap_step = float(cap_step)
        self.min_cap = min_cap_value(min_cap)
        self._init_soft_risk(soft_risk_fraction, soft_risk_delay)
        num_steps, num_envs = storage.num_transitions_per_env, storage.num_envs
        self.return_cap = torch.full((), self.min_cap or 0.0, device=self.device)
        self.cap_ready = torch.full((), self.min_cap is not None, dtype=torch.bool, device=self.device)
        self._budget = EpisodeBudget(num_envs, self.device)  # headroom h = C − G_{t−1} of each env's next step
        self._ended_return = torch.zeros(num_steps, num_envs, device=self.device)  # [T, N] G_T where an episode ended
        self._ended = torch.zeros(num_steps, num_envs, dtype=torch.bool, device=self.device)  # [T, N]

    def rollout_key(self) -> tuple:
        """What a rollout step reads as a Python value (a rollout graph captures anew when it changes): whether
        the cap applies (α < 1)."""
        base = getattr(super(), "rollout_key", None)
        return (*(base() if base is not None else ()), self.current_alpha < 1.0)

    def process_env_step(
        self, obs: TensorDict, rewards: torch.Tensor, dones: torch.Tensor, extras: dict[str, torch.Tensor]
    ) -> None:
        """Record the capped reward ``min(r, h) − min(0, h)`` instead of ``r`` and advance the headroom."""
        raw = rewards.reshape(-1)  # [N]
        headroom = torch.where(self._budget.fresh, self.return_cap, self._budget.budget)  # [N]
        capped = torch.minimum(raw, headroom) - headroom.clamp(max=0.0)  # [N]
        if self.current_alpha < 1.0:
            rewards = torch.where(self.cap_ready, capped, raw).reshape(rewards.shape)
        after = headroom - raw  # [N] C − G_t
        ended = dones.reshape(-1).bool()  # [N]
        step = self.storage.step
        self._ended[step] = ended
        self._ended_return[step] = self.return_cap - after
        self._budget.budget.copy_(after)
        self._budget.fresh.copy_(ended)
        super().process_env_step(obs, rewards, dones, extras)

    def compute_returns(self, obs: TensorDict) -> None:
        """rsl-rl's GAE on the capped rewards, then the cap's move for the next rollout."""
        super().compute_returns(obs)
        self._move_cap()

    def _move_cap(self) -> None:
        """``C ← C + cap_step·(q̂_α − C)`` from this rollout's finished episodes, without a host sync."""
        count = self._ended.sum()  # [] episodes that ended
        returns = torch.where(self._ended, self._ended_return, torch.inf).reshape(-1)  # [T * N]
        rank = tail_rank(self.current_alpha, count)  # [] ⌈α·M⌉
        quantile = torch.sort(returns).values[rank - 1]  # [] (inf when nothing ended; not used then)
        moved = torch.where(self.cap_ready, self.return_cap + self.cap_step * (quantile - self.return_cap), quantile)
        if self.min_cap is not None:
            moved = moved.clamp(min=self.min_cap)
        new_cap = torch.where(count > 0, moved, self.return_cap)
        self._budget.budget.add_(new_cap - self.return_cap)  # running episodes keep G, so h = C − G moves with C
        self.return_cap.copy_(new_cap)
        self.cap_ready.logical_or_(count > 0)

    def update(self) -> dict[str, float]:
        """Stepwise PPO's update; also logs the cap ``C`` (0 until the first episode ended)."""
        loss_dict = super().update()
        loss_dict["return_cap"] = self.return_cap.item()
        return loss_dict

    def save(self) -> dict:
        """The checkpoint dict plus the cap (the per-env headroom travels with the rollout state)."""
        saved = super().save()
        saved["return_cap"] = self.return_cap.clone()
        saved["return_cap_ready"] = self.cap_ready.clone()
        return saved

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        """The base load; the cap continues where it was when the iteration counter is loaded."""
        load_iteration = super().load(loaded_dict, load_cfg, strict)
        if (load_cfg is None or load_cfg.get("iteration")) and "return_cap" in loaded_dict:
            self.return_cap.copy_(loaded_dict["return_cap"])
            self.cap_ready.copy_(loaded_dict["return_cap_ready"])
        return load_iteration


class RiemannianPPO(EpisodeCostTailsMixin, StdBoundsMixin, UpdateGraphMixin, PPO):
    """ "Riemannian PPO" here is rsl-rl's PPO with each advantage multiplied by a per-transition weight.

    Exactly: after rsl-rl's GAE, ``A_t ← A_t · w_t`` and the batch is renormalised, where
    ``w_t = extras["metric_scale"]`` ``[N]`` from the env (1 when absent, which is rsl-rl's PPO). The
    locomotion env sends ``w_t = 1/(1 + v_tᵀ M v_t)`` with ``v_t`` the base velocity the step
    produced and ``M = diag(cost.metric_diag)``: an action-dependent down-weighting of fast
    transitions. This is not a natural gradient and no Riemannian geometry of the policy or state
    space is used; it is the cheap surrogate of App. K's "advantages scaled by a state metric".
    The reward cost is the isotropic one and there is no risk term.
    """

    def __init__(self, actor: MLPModel, critic: MLPModel, storage: RolloutStorage, **ppo_kwargs: object) -> None:
        """rsl-rl's PPO plus a ``[T, N, 1]`` buffer of metric scales."""
        super().__init__(actor, critic, storage, **ppo_kwargs)
        self._metric_scale = torch.ones(storage.num_transitions_per_env, storage.num_envs, 1, device=self.device)

    def process_env_step(
        self, obs: TensorDict, rewards: torch.Tensor, dones: torch.Tensor, extras: dict[str, torch.Tensor]
    ) -> None:
        """Store this transition's metric scale (1 if the env gives none), then record the step."""
        record_extra(self._metric_scale, self.storage.step, extras, METRIC_SCALE_KEY, 1.0)
        super().process_env_step(obs, rewards, dones, extras)

    def compute_returns(self, obs: TensorDict) -> None:
        """rsl-rl's GAE, then scale each advantage by its transition's metric and renormalise."""
        super().compute_returns(obs)
        st = self.storage
        scaled = st.advantages * self._metric_scale  # [T, N, 1]
        st.advantages.copy_(scaled if self.normalize_advantage_per_mini_batch else normalize_advantages(scaled))


class QRL(EpisodeCostTailsMixin, StdBoundsMixin, StepwisePPO):
    """PPO (stepwise, no KL penalty) whose value loss adds ``λ△ = 0.1`` times a one-sided multi-step TD bound.

    Exactly: for ``triangle_samples`` random pairs ``t < s`` of one env's rollout with no episode
    end in between, the penalty is the mean of ``max(0, R_{t:s} + γ^{s−t}·V(x_s) − V(x_t))`` over valid
    pairs, with ``R_{t:s} = Σ_{u=t}^{s−1} γ^{u−t} r_u`` the sampled return between them; gradients
    flow into both ``V(x_t)`` and ``V(x_s)``. Read as costs ``d(x, g) = −V(x)``, it penalises
    violations of ``d(x_t, g) ≤ d(x_t → x_s) + γ^{s−t} d(x_s, g)``, the triangle inequality with
    the sampled path cost as the middle leg. That is all it is: a one-sided n-step TD bound that
    biases V upward (toward the best sampled segment), added to rsl-rl's value loss. It is not
    QRL's quasimetric critic (no pairwise distance network, no Lagrangian, no goal conditioning).
    The reward cost is the isotropic one.
    """

    triangle_coef: float
    """λ△, the weight of the penalty in the critic loss."""

    triangle_samples: int
    """Number of (t, s, env) pairs drawn per mini-batch."""

    def __init__(
        self,
        actor: MLPModel,
        critic: MLPModel,
        storage: RolloutStorage,
        triangle_coef: float = 0.1,
        triangle_samples: int = 256,
        **ppo_kwargs: object,
    ) -> None:
        """Stepwise PPO (no KL penalty) plus the triangle penalty settings."""
        super().__init__(actor, critic, storage, **ppo_kwargs)
        if triangle_coef < 0.0 or triangle_samples < 1:
            raise ConfigError(
                f"algo.triangle_coef={triangle_coef}, algo.triangle_samples={triangle_samples} are not allowed; "
                "need triangle_coef >= 0 and triangle_samples >= 1"
            )
        self.triangle_coef = float(triangle_coef)
        self.triangle_samples = int(triangle_samples)
        num_steps, num_envs = storage.num_transitions_per_env, storage.num_envs
        self._reward_prefix = torch.zeros(num_steps + 1, num_envs, device=self.device)  # [T+1, N] Σ_{u<t} γ^u r_u
        self._done_prefix = torch.zeros(num_steps + 1, num_envs, device=self.device)  # [T+1, N] Σ_{u<t} d_u

    def compute_returns(self, obs: TensorDict) -> None:
        """rsl-rl's GAE, plus prefix sums that give any segment's discounted return in O(1)."""
        super().compute_returns(obs)
        st = self.storage
        discounts = self.gamma ** torch.arange(st.num_transitions_per_env, device=self.device)  # [T]
        self._reward_prefix[1:] = torch.cumsum(st.rewards[..., 0] * discounts[:, None], dim=0)
        self._done_prefix[1:] = torch.cumsum(st.dones[..., 0].float(), dim=0)

    def triangle_penalty(self) -> torch.Tensor:
        """Mean violation of ``V(x_t) ≥ R_{t:s} + γ^{s−t}V(x_s)`` over random valid pairs of the rollout."""
        st = self.storage
        shape = (self.triangle_samples,)
        a = torch.randint(0, st.num_transitions_per_env, shape, device=self.device)
        b = torch.randint(0, st.num_transitions_per_env, shape, device=self.device)
        env = torch.randint(0, st.num_envs, shape, device=self.device)
        first, last = torch.minimum(a, b), torch.maximum(a, b)  # [M]
        gap = last - first
        valid = (gap > 0) & (self._done_prefix[last, env] == self._done_prefix[first, env])  # [M]
        segment = (self._reward_prefix[last, env] - self._reward_prefix[first, env]) / self.gamma**first  # [M]
        v_first = self.critic(st.observations[first, env]).reshape(-1)  # [M]
        v_last = self.critic(st.observations[last, env]).reshape(-1)  # [M]
        violation = torch.relu(segment + self.gamma**gap * v_last - v_first)  # [M]
        return (violation * valid).sum() / valid.sum().clamp(min=1)

    def _critic_loss(self, batch: RolloutStorage.Batch, extra: dict[str, torch.Tensor]) -> LossTerms:
        """rsl-rl's value loss + λ△ · triangle penalty."""
        value_terms = super()._critic_loss(batch, extra)
        penalty = self.triangle_penalty()
        return LossTerms(value_terms.total + self.triangle_coef * penalty, {**value_terms.logs, "triangle": penalty})
