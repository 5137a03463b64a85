"""FiRL-AC: the Finsler actor–critic with a CVaR critic (paper §4, Alg. 1, eq. 10, App. D, K, M).

The Finsler part is the reward (the env subtracts the Finsler cost); this algorithm is the CVaR
part. Per iteration:

1. targets (:meth:`FiRLAC.compute_returns`): for the quantile critic the distributional targets
   ``r + γ(1 − d)·z(x')`` per atom, as TD(``critic_lambda``) returns (default λ = 0.95, GAE's λ;
   0 is the paper's one-step target), with rsl-rl's time-out bootstrap moved onto the atoms; then
   the actor's advantages, by :attr:`FiRLAC.risk_mode`:

   - ``episode_cvar`` (default): the episode-level CVaR_α policy gradient of
     :mod:`legged_firl.rl.episode_cvar` (Rockafellar–Uryasev / Tamar et al. 2015, with the budget
     ``c_t = (ν − P_t)/γ^t`` carried along each episode and ``ν`` the critic's VaR_α at its start):
     advantage ``E_j[min(G_t^{(j)} − c_t, 0)] − E_j[min(z_j(x_t) − c_t, 0)]``.
   - ``distorted_gae``: GAE(λ) on the risk value ``V_α`` (the distributional-PPO heuristic of
     Schneider et al. 2024). Within the λ window this is the gradient of the expected λ-return,
     so it is risk-neutral there: ``V_α`` only enters as baseline and (1 − λ)-weighted bootstrap,
     and a risk in the transition itself is never seen (tests/test_risky_vs_safe.py).

   Both are normalised over the batch.
2. actor loss: PPO clipped surrogate (ε = 0.2) + β_KL·KL(π_old‖π), β_KL 0.1 → 0 linearly over
   ``kl_anneal_fraction`` (0.1) of the planned run, − entropy bonus (:class:`StepwisePPO`).
3. critic loss: quantile Huber (κ = 0.03, :mod:`legged_firl.rl.kappa_bias`) on the atoms, plus the VaR head's RU loss for the
   ``rockafellar_uryasev`` estimator; for ``batch`` (eq. 10 literally) a squared loss on
   ``y = r + γ(1 − d)·ρ̂_α[V(x')]`` with ρ̂ the bottom-α mean over the batch's next states
   (``batch`` works only with ``distorted_gae``: the episode mode needs atoms).
4. optimizer step with rsl-rl's multi-GPU gradient reduction.

The α all of this uses is :attr:`~legged_firl.rl.soft_risk.SoftRiskMixin.current_alpha`: by default
it moves from 1 to ``alpha`` over the first ``soft_risk_fraction`` (0.8) of the planned run
(:mod:`legged_firl.rl.soft_risk`). With ``alpha = 1`` both modes give the risk-neutral GAE advantage
exactly (the quantile estimator's ``V_α`` is then the mean of the atoms) and this is a risk-neutral
distributional PPO; so is every iteration whose scheduled α is still 1.
"""

from __future__ import annotations

from typing import Literal

import torch
from rsl_rl.algorithms import PPO
from rsl_rl.env import VecEnv
from rsl_rl.models import MLPModel
from rsl_rl.storage import RolloutStorage
from rsl_rl.utils import resolve_class
from tensordict import TensorDict

from legged_firl.errors import ConfigError
from legged_firl.rl.alpha import RISK_ALPHA_GROUP, RiskAlphaMixin, add_risk_alpha_group
from legged_firl.rl.cvar import DEFAULT_ALPHA, batch_cvar, rockafellar_uryasev
from legged_firl.rl.episode_cvar import EpisodeBudget, episode_cvar_advantages, value_at_risk_from_quantiles
from legged_firl.rl.exploration import StdBoundsMixin
from legged_firl.rl.kappa_bias import DEFAULT_HUBER_KAPPA
from legged_firl.rl.losses import (
    DEFAULT_CRITIC_LAMBDA,
    clipped_value_loss,
    lambda_returns,
    normalize_advantages,
    quantile_huber_loss,
    quantile_rewards,
)
from legged_firl.rl.quantile_critic import QuantileCritic
from legged_firl.rl.soft_risk import DEFAULT_SOFT_RISK_FRACTION, SoftRiskMixin
from legged_firl.rl.stepwise_ppo import LossTerms, StepwisePPO, record_extra
from legged_firl.rl.tails import EpisodeCostTailsMixin
from legged_firl.rl.update_graph import StepwiseUpdateGraphMixin

CVaREstimator = Literal["quantile", "rockafellar_uryasev", "batch"]
"""How ``ρ̂_α`` is estimated: from the critic's quantiles, by RU with a VaR head, or over the batch (eq. 10)."""

CVAR_ESTIMATORS: tuple[str, ...] = ("quantile", "rockafellar_uryasev", "batch")

RiskMode = Literal["episode_cvar", "distorted_gae"]
"""How the actor's advantage carries the risk: the episode-level CVaR policy gradient
(:mod:`legged_firl.rl.episode_cvar`) or GAE(λ) on ``V_α`` (risk-neutral inside the λ window)."""

RISK_MODES: tuple[str, ...] = ("episode_cvar", "distorted_gae")

DEFAULT_RISK_MODE: RiskMode = "episode_cvar"
"""FiRL's default: the mode that passes the risky-vs-safe test (tests/test_risky_vs_safe.py)."""

DEFAULT_NUM_QUANTILES = 50


class FiRLAC(
    SoftRiskMixin, RiskAlphaMixin, EpisodeCostTailsMixin, StdBoundsMixin, StepwiseUpdateGraphMixin, StepwisePPO
):
    """Finsler actor–critic: PPO-style actor on CVaR advantages, quantile (or batch-CVaR) critic."""

    alpha: float
    """Target risk level α ∈ (0, 1] of the CVaR objective (per-env α overrides it when ``alpha_range`` is
    set); the level in use is :attr:`current_alpha` (the soft risk schedule)."""

    cvar_estimator: CVaREstimator
    """Estimator of ``ρ̂_α`` (see :data:`CVaREstimator`)."""

    huber_kappa: float
    """κ of the quantile Huber loss."""

    critic_lambda: float
    """λ of the critic's TD(λ) targets (default 0.95); 0 is the paper's one-step target."""

    risk_mode: RiskMode
    """How the actor's advantage carries the risk (see :data:`RiskMode`)."""

    def __init__(
        self,
        actor: MLPModel,
        critic: MLPModel,
        storage: RolloutStorage,
        alpha: float = DEFAULT_ALPHA,
        cvar_estimator: CVaREstimator = "quantile",
        kl_coef_start: float = 0.1,
        kl_anneal_fraction: float = 0.1,
        num_quantiles: int = DEFAULT_NUM_QUANTILES,
        huber_kappa: float = DEFAULT_HUBER_KAPPA,
        critic_lambda: float = DEFAULT_CRITIC_LAMBDA,
        alpha_range: list[float] | None = None,
        risk_mode: RiskMode = DEFAULT_RISK_MODE,
        soft_risk_fraction: float = DEFAULT_SOFT_RISK_FRACTION,
        soft_risk_delay: float = 0.0,
        **ppo_kwargs: object,
    ) -> None:
        """Build the algorithm; the critic must match the estimator (see :meth:`construct_algorithm`)."""
        super().__init__(
            actor, critic, storage, kl_coef_start=kl_coef_start, kl_anneal_fraction=kl_anneal_fraction, **ppo_kwargs
        )
        self.alpha = float(alpha)  # validated by presets.resolve_settings
        if cvar_estimator not in CVAR_ESTIMATORS:
            raise ConfigError(
                f"algo.cvar_estimator={cvar_estimator!r} is not allowed; allowed: {', '.join(CVAR_ESTIMATORS)}"
            )
        self.cvar_estimator = cvar_estimator
        if risk_mode not in RISK_MODES:
            raise ConfigError(f"algo.risk_mode={risk_mode!r} is not allowed; allowed: {', '.join(RISK_MODES)}")
        if risk_mode == "episode_cvar" and cvar_estimator == "batch":
            raise ConfigError(
                "algo.risk_mode='episode_cvar' is not allowed with algo.cvar_estimator='batch' (it needs the "
                "quantile atoms); use risk_mode='distorted_gae' or cvar_estimator 'quantile' / 'rockafellar_uryasev'"
            )
        self.risk_mode = risk_mode
        self._budget = EpisodeBudget(storage.num_envs, self.device)
        self._check_critic(critic, num_quantiles)
        if huber_kappa <= 0.0:
            raise ConfigError(f"algo.huber_kappa={huber_kappa} is not allowed; must be > 0")
        if not 0.0 <= critic_lambda <= 1.0:
            raise ConfigError(f"algo.critic_lambda={critic_lambda} is not allowed; must be in [0, 1]")
        self.huber_kappa = float(huber_kappa)
        self.critic_lambda = float(critic_lambda)
        self._time_outs = torch.zeros(storage.num_transitions_per_env, storage.num_envs, 1, device=self.device)
        self._target_quantiles: torch.Tensor | None = None  # [T, N, K], set by compute_returns
        self._init_soft_risk(soft_risk_fraction, soft_risk_delay)
        self._init_risk_alpha(alpha_range, self.alpha)

    def _check_critic(self, critic: MLPModel, num_quantiles: int) -> None:
        """The quantile estimators need a matching QuantileCritic; ``batch`` needs a scalar critic."""
        if self.cvar_estimator == "batch":
            if isinstance(critic, QuantileCritic):
                raise ConfigError("algo.cvar_estimator='batch' needs a scalar critic (rsl_rl.models:MLPModel)")
            return
        if not isinstance(critic, QuantileCritic):
            raise ConfigError(
                f"algo.cvar_estimator={self.cvar_estimator!r} needs critic class legged_firl.rl.quantile_critic:QuantileCritic"
            )
        if critic.num_quantiles != num_quantiles or critic.cvar_estimator != self.cvar_estimator:
            raise ConfigError(
                f"critic has {critic.num_quantiles} quantiles / estimator {critic.cvar_estimator!r}, "
                f"algorithm asks {num_quantiles} / {self.cvar_estimator!r}; build with FiRLAC.construct_algorithm"
            )
        critic.alpha = self.alpha

    def _apply_alpha(self, alpha: float) -> None:
        """The quantile critic computes ``V_α`` at the scheduled level (its copy of α)."""
        if isinstance(self.critic, QuantileCritic):
            self.critic.alpha = alpha

    @staticmethod
    def construct_algorithm(obs: TensorDict, env: VecEnv, cfg: dict, device: str) -> PPO:
        """rsl-rl's construction, after passing the critic its quantile settings and adding the α group.

        The algorithm section is the one source of truth: ``num_quantiles``, ``alpha`` and
        ``cvar_estimator`` are copied into ``cfg["critic"]`` for a :class:`QuantileCritic`, and with
        ``alpha_range`` the ``"risk_alpha"`` group is added to the observations and obs sets.
        """
        alg_cfg = cfg["algorithm"]
        alpha = float(alg_cfg.get("alpha", DEFAULT_ALPHA))
        estimator = alg_cfg.get("cvar_estimator", "quantile")
        critic_class, _ = resolve_class(cfg["critic"])
        if estimator != "batch" and isinstance(critic_class, type) and issubclass(critic_class, QuantileCritic):
            cfg["critic"] = {
                **cfg["critic"],
                "num_quantiles": alg_cfg.get("num_quantiles", DEFAULT_NUM_QUANTILES),
                "alpha": alpha,
                "cvar_estimator": estimator,
            }
        if alg_cfg.get("alpha_range") is not None:
            obs = add_risk_alpha_group(obs, cfg, alpha)
        return PPO.construct_algorithm(obs, env, cfg, device)

    def process_env_step(
        self, obs: TensorDict, rewards: torch.Tensor, dones: torch.Tensor, extras: dict[str, torch.Tensor]
    ) -> None:
        """Remember which ends were time-outs (the atom bootstrap needs them), then record the step."""
        record_extra(self._time_outs, self.storage.step, extras, "time_outs", 0.0)
        super().process_env_step(obs, rewards, dones, extras)

    # ---- step 1: targets ------------------------------------------------------------------------

    def compute_returns(self, obs: TensorDict) -> None:
        """The critic's targets and the actor's (normalised) advantages of the :attr:`risk_mode`."""
        st = self.storage
        obs = self._with_alpha(obs)
        last_values = self.critic(obs).detach()  # [N, 1]
        next_values = torch.cat([st.values[1:], last_values[None]])  # [T, N, 1]
        if self.cvar_estimator == "batch":
            next_values = self._batch_bootstrap(next_values)
            st.returns.copy_(lambda_returns(st.rewards, next_values, st.dones, self.gamma, self.critic_lambda))
        else:
            head, next_atoms, atom_rewards = self._rollout_atoms(obs)
            atoms = head[..., : self.critic.num_quantiles]  # [T, N, K]
            self._target_quantiles = lambda_returns(atom_rewards, next_atoms, st.dones, self.gamma, self.critic_lambda)
        gae_returns = lambda_returns(st.rewards, next_values, st.dones, self.gamma, self.lam)  # [T, N, 1]
        if self.cvar_estimator != "batch":
            st.returns.copy_(gae_returns)  # logged/kept for rsl-rl; the critic learns the atoms
        if self.risk_mode == "episode_cvar":
            atom_returns = lambda_returns(atom_rewards, next_atoms, st.dones, self.gamma, self.lam)  # [T, N, K]
            advantages = self._episode_cvar_advantages(head, atoms, atom_returns)
        else:
            advantages = gae_returns - st.values
        st.advantages.copy_(advantages if self.normalize_advantage_per_mini_batch else normalize_advantages(advantages))

    def _batch_bootstrap(self, next_values: torch.Tensor) -> torch.Tensor:
        """Eq. 10's ``ρ̂_α[V(x')]``: bottom-α mean of all next-state values of the batch, ``[T, N, 1]``."""
        if RISK_ALPHA_GROUP in self.storage.observations.keys():
            return batch_cvar(next_values, self.storage.observations[RISK_ALPHA_GROUP])
        return batch_cvar(next_values, self.current_alpha).expand_as(next_values)

    def _rollout_atoms(self, last_obs: TensorDict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Critic heads ``[T, N, K(+1)]`` of the rollout's states, next-state atoms and per-atom rewards ``[T, N, K]``."""
        st = self.storage
        num_steps, num_envs = st.num_transitions_per_env, st.num_envs
        # The critic has not changed during the rollout (no update, no normalizer step), so one
        # batched pass gives exactly the atoms it had at act() time.
        head = self.critic.head(st.observations.flatten(0, 1)).reshape(num_steps, num_envs, -1)  # [T, N, K(+1)]
        atoms = head[..., : self.critic.num_quantiles]  # [T, N, K]
        last_atoms = self.critic.quantiles(last_obs)  # [N, K]
        next_atoms = torch.cat([atoms[1:], last_atoms[None]])  # [T, N, K]
        rewards = quantile_rewards(st.rewards, st.values, atoms, self._time_outs, self.gamma)  # [T, N, K]
        return head, next_atoms, rewards

    def _episode_cvar_advantages(
        self, head: torch.Tensor, atoms: torch.Tensor, atom_returns: torch.Tensor
    ) -> torch.Tensor:
        """:func:`~legged_firl.rl.episode_cvar.episode_cvar_advantages` with ν = the critic's VaR at episode start."""
        st = self.storage
        num_steps, num_envs, num_atoms = atoms.shape
        if RISK_ALPHA_GROUP in st.observations.keys():
            alpha_per_step = st.observations[RISK_ALPHA_GROUP].reshape(-1)  # [T * N]
            alpha: float | torch.Tensor = alpha_per_step
            risk_neutral: torch.Tensor | bool = (alpha_per_step >= 1.0).reshape(num_steps, num_envs, 1)
        else:
            alpha, risk_neutral = self.current_alpha, self.current_alpha >= 1.0
        if self.cvar_estimator == "rockafellar_uryasev":
            start_var = head[..., num_atoms]  # [T, N]: the VaR head ν(x)
        else:
            start_var = value_at_risk_from_quantiles(atoms.reshape(-1, num_atoms), alpha).reshape(num_steps, num_envs)
        budgets = self._budget.roll(start_var, st.rewards, st.dones, self.gamma)  # [T, N]
        return episode_cvar_advantages(atom_returns, atoms, budgets, risk_neutral)

    def _rollout_extras(self) -> dict[str, torch.Tensor]:
        """The distributional targets travel with the mini-batches."""
        if self._target_quantiles is None:
            return {}
        return {"target_quantiles": self._target_quantiles}

    # ---- step 3: critic loss (steps 2 and 4 are StepwisePPO's) ------------------------------------

    def _critic_loss(self, batch: RolloutStorage.Batch, extra: dict[str, torch.Tensor]) -> LossTerms:
        """Quantile Huber loss on the atoms (+ RU VaR-head loss), or eq. 10's squared loss for ``batch``."""
        if self.cvar_estimator == "batch":
            values = self.critic(batch.observations)
            loss = clipped_value_loss(values, batch.values, batch.returns, self.clip_param, self.use_clipped_value_loss)  # type: ignore[arg-type]
            return LossTerms(loss, {"value": loss})
        critic: QuantileCritic = self.critic  # type: ignore[assignment]
        head = critic.head(batch.observations)  # [B, K(+1)]
        atoms = head[:, : critic.num_quantiles]  # [B, K]
        loss = quantile_huber_loss(atoms, extra["target_quantiles"], critic.taus, self.huber_kappa)
        logs = {"value": loss}
        if self.cvar_estimator == "rockafellar_uryasev":
            # Maximising RU over ν alone (atoms held fixed) is the α-pinball loss: ν → VaR_α.
            nu = head[:, critic.num_quantiles]  # [B]
            var_loss = -rockafellar_uryasev(atoms.detach(), nu, critic.risk_level(batch.observations)).mean()
            logs["var_head"] = var_loss
            loss = loss + var_loss
        return LossTerms(loss, logs)
