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
from legged_firl.rl.cvar import DEFAULT_ALPHA, tail_count
from legged_firl.rl.losses import normalize_advantages
from legged_firl.rl.stepwise_ppo import LossTerms, StepwisePPO, record_extra
from legged_firl.rl.tails import EpisodeCostTailsMixin

METRIC_SCALE_KEY = "metric_scale"
"""``extras`` key of the per-env positive metric scale ``[N]`` read by :class:`RiemannianPPO`."""


class PPOWithTails(EpisodeCostTailsMixin, PPO):
    """rsl-rl's PPO, unchanged except that it also logs the episode yardstick-cost tails."""


class CVaRPPO(EpisodeCostTailsMixin, PPO):
    """CVaR-PPO by return capping (App. K's stable variant, after Tamar et al. 2012).

    After rsl-rl's GAE, every λ-return ``R_t`` is capped at the batch α-quantile ``ν`` (the
    ``⌈α·B⌉``-th smallest of the ``B = T·N`` returns): ``R̃_t = min(R_t, ν)``. The critic learns
    ``R̃`` and the advantages ``R̃ − V`` are renormalised. ``E[min(R, ν)] = α·CVaR_α + (1 − α)·ν`` at
    ``ν = VaR_α``, so the gradient only pushes on the lower tail. Note the "returns" are per-state
    λ-returns of the rollout window, not whole-episode returns (episodes span iterations).
    """

    alpha: float
    """Risk level of the cap (0.1, matched to FiRL)."""

    def __init__(
        self,
        actor: MLPModel,
        critic: MLPModel,
        storage: RolloutStorage,
        alpha: float = DEFAULT_ALPHA,
        **ppo_kwargs: object,
    ) -> None:
        """rsl-rl's PPO plus the cap level α."""
        super().__init__(actor, critic, storage, **ppo_kwargs)
        self.alpha = float(alpha)  # validated by presets.resolve_settings
        self._return_cap = torch.zeros((), device=self.device)

    def compute_returns(self, obs: TensorDict) -> None:
        """rsl-rl's GAE, then cap the returns at their batch α-quantile and redo the advantages."""
        super().compute_returns(obs)
        st = self.storage
        flat = st.returns.reshape(-1)  # [T * N]
        cap = flat.kthvalue(tail_count(self.alpha, flat.numel())).values  # [] batch VaR_α
        self._return_cap.copy_(cap)
        st.returns.copy_(torch.minimum(st.returns, cap))
        advantages = st.returns - st.values
        st.advantages.copy_(advantages if self.normalize_advantage_per_mini_batch else normalize_advantages(advantages))

    def update(self) -> dict[str, float]:
        """rsl-rl's update; also logs the return cap ν."""
        loss_dict = super().update()
        loss_dict["return_cap"] = self._return_cap.item()
        return loss_dict


class RiemannianPPO(EpisodeCostTailsMixin, PPO):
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


class QRL(EpisodeCostTailsMixin, StepwisePPO):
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
