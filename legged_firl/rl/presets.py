"""Algorithm presets: the rsl-rl ``OnPolicyRunner`` train configs that scripts/train.py uses.

Every algorithm gets the same networks (actor and critic ``[256, 128, 64]``, ELU, observation
normalisation), the same optimiser settings and the same update budget, so that runs differ only
in objective and reward cost. Defaults follow the paper's App. K/M where it gives a value (Adam
3e-4 with a fixed rate, γ = 0.99, GAE λ = 0.95, clip ε = 0.2, α = 0.1, 50 quantiles, β_KL 0.1 → 0
over the first 10 % of the planned iterations, λ△ = 0.1) and rsl-rl's legged defaults where the paper's single-env MuJoCo
numbers do not transfer to thousands of parallel envs (5 epochs × 4 mini-batches instead of 10
epochs of 256-transition batches; entropy 0.01).

``overrides`` are the user's ``--set algo.KEY=VALUE`` pairs with ``KEY`` stripped of ``algo.``;
each algorithm accepts the keys of its settings dataclass below and nothing else.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

from legged_firl.config import from_dict
from legged_firl.errors import ConfigError
from legged_firl.rl.cvar import check_alpha
from legged_firl.rl.kappa_bias import DEFAULT_HUBER_KAPPA

ALGORITHMS: tuple[str, ...] = ("firl", "ppo", "cvar_ppo", "qr_ac", "ppo_finsler", "anf", "riemannian_ppo", "qrl")
"""Algorithm names accepted by ``--algo``."""

CostKind = Literal["isotropic", "finsler", "anf"]

_COST_KIND: dict[str, CostKind] = {
    "firl": "finsler",
    "ppo": "isotropic",
    "cvar_ppo": "isotropic",
    "qr_ac": "isotropic",
    "ppo_finsler": "finsler",
    "anf": "anf",
    "riemannian_ppo": "isotropic",
    "qrl": "isotropic",
}

_MLP_MODEL = "rsl_rl.models:MLPModel"
_RISK_MODEL = "legged_firl.rl.alpha:RiskConditionedMLPModel"
_QUANTILE_CRITIC = "legged_firl.rl.quantile_critic:QuantileCritic"
_GAUSSIAN = "rsl_rl.modules.distribution:GaussianDistribution"

_NETWORK_KEYS = ("hidden_dims", "activation", "init_std", "obs_normalization")
"""Settings that go to the actor/critic sections instead of the algorithm section."""


def _positive(name: str, value: float) -> None:
    if not value > 0:
        raise ConfigError(f"algo.{name}={value!r} is not allowed; must be > 0")


def _unit(name: str, value: float, low_open: bool) -> None:
    ok = (0.0 < value <= 1.0) if low_open else (0.0 <= value <= 1.0)
    if not ok:
        raise ConfigError(f"algo.{name}={value!r} is not allowed; must be in {'(0, 1]' if low_open else '[0, 1]'}")


@dataclasses.dataclass(kw_only=True)
class PPOSettings:
    """Settings every algorithm accepts (``ppo``, ``ppo_finsler``, ``riemannian_ppo`` take only these)."""

    learning_rate: float = 3e-4
    """Adam learning rate (App. K)."""
    schedule: Literal["fixed", "adaptive"] = "fixed"
    """``fixed`` (App. K) or rsl-rl's KL-adaptive rate."""
    desired_kl: float = 0.01
    """Target KL of the adaptive schedule."""
    gamma: float = 0.99
    """Discount γ."""
    lam: float = 0.95
    """GAE λ."""
    clip_param: float = 0.2
    """PPO clip ε (also the value-clip range, as in rsl-rl)."""
    entropy_coef: float = 0.01
    """Entropy bonus weight."""
    value_loss_coef: float = 1.0
    """Weight of the critic loss in the joint loss."""
    num_learning_epochs: int = 5
    """Epochs over each rollout."""
    num_mini_batches: int = 4
    """Mini-batches per epoch."""
    max_grad_norm: float = 1.0
    """Gradient-norm clip of actor and critic."""
    use_clipped_value_loss: bool = True
    """rsl-rl's clipped squared value loss (scalar critics only)."""
    normalize_advantage_per_mini_batch: bool = False
    """Normalise advantages per mini-batch instead of over the rollout."""
    hidden_dims: list[int] = dataclasses.field(default_factory=lambda: [256, 128, 64])
    """Hidden layers of actor and critic (same for all algorithms)."""
    activation: str = "elu"
    """Activation of actor and critic."""
    init_std: float = 1.0
    """Initial action standard deviation of the Gaussian policy."""
    obs_normalization: bool = True
    """Empirical observation normalisation in actor and critic."""

    def validate(self) -> None:
        """Reject values rsl-rl would accept but that make no sense."""
        for name in ("learning_rate", "desired_kl", "clip_param", "max_grad_norm", "init_std"):
            _positive(name, getattr(self, name))
        _unit("gamma", self.gamma, low_open=True)
        _unit("lam", self.lam, low_open=False)
        for name in ("entropy_coef", "value_loss_coef"):
            if getattr(self, name) < 0:
                raise ConfigError(f"algo.{name}={getattr(self, name)!r} is not allowed; must be >= 0")
        for name in ("num_learning_epochs", "num_mini_batches"):
            if getattr(self, name) < 1:
                raise ConfigError(f"algo.{name}={getattr(self, name)!r} is not allowed; must be >= 1")
        if not self.hidden_dims or any(d < 1 for d in self.hidden_dims):
            raise ConfigError(f"algo.hidden_dims={self.hidden_dims!r} is not allowed; need positive layer sizes")


@dataclasses.dataclass(kw_only=True)
class CVaRPPOSettings(PPOSettings):
    """``cvar_ppo``: returns capped at the batch α-quantile."""

    alpha: float = 0.1
    """Risk level of the cap."""

    def validate(self) -> None:
        """Common checks plus α ∈ (0, 1]."""
        super().validate()
        check_alpha(self.alpha, "algo.alpha")


@dataclasses.dataclass(kw_only=True)
class QRLSettings(PPOSettings):
    """``qrl``: value loss plus the triangle-inequality penalty."""

    triangle_coef: float = 0.1
    """λ△ (App. M)."""
    triangle_samples: int = 256
    """State pairs drawn per mini-batch for the penalty."""

    def validate(self) -> None:
        """Common checks plus a non-negative weight and at least one sample."""
        super().validate()
        if self.triangle_coef < 0:
            raise ConfigError(f"algo.triangle_coef={self.triangle_coef!r} is not allowed; must be >= 0")
        if self.triangle_samples < 1:
            raise ConfigError(f"algo.triangle_samples={self.triangle_samples!r} is not allowed; must be >= 1")


@dataclasses.dataclass(kw_only=True)
class FiRLSettings(PPOSettings):
    """``firl``, ``anf``, ``qr_ac``: FiRL-AC (``qr_ac`` defaults to no KL penalty)."""

    alpha: float = 0.1
    """CVaR level α ∈ (0, 1] (1 = risk-neutral)."""
    cvar_estimator: Literal["quantile", "rockafellar_uryasev", "batch"] = "quantile"
    """Estimator of ρ̂_α (``batch`` is eq. 10 literally and uses a scalar critic)."""
    kl_coef_start: float = 0.1
    """Initial β_KL."""
    kl_anneal_fraction: float = 0.1
    """Fraction of the planned iterations over which β_KL decays linearly to 0 (App. D's annealed KL;
    a fixed 3e5 env steps was over by iteration 4 at 4096 envs)."""
    num_quantiles: int = 50
    """Quantile atoms of the critic."""
    huber_kappa: float = DEFAULT_HUBER_KAPPA
    """κ of the quantile Huber loss (0.03: its tail bias is measured in :mod:`legged_firl.rl.kappa_bias`)."""
    critic_lambda: float = 0.0
    """TD(λ) of the critic targets (0: the paper's one-step target)."""
    alpha_range: list[float] | None = None
    """``[lo, hi]``: train an α-conditioned policy with α ~ U[lo, hi] per episode (beyond the paper)."""
    risk_mode: Literal["episode_cvar", "distorted_gae"] = "episode_cvar"
    """Actor advantage: the episode-level CVaR policy gradient, or GAE on ``V_α`` (see FiRLAC)."""

    def validate(self) -> None:
        """Common checks plus the CVaR and quantile settings."""
        super().validate()
        check_alpha(self.alpha, "algo.alpha")
        if self.kl_coef_start < 0:
            raise ConfigError(f"algo.kl_coef_start={self.kl_coef_start!r} is not allowed; must be >= 0")
        _unit("kl_anneal_fraction", self.kl_anneal_fraction, low_open=True)
        _positive("huber_kappa", self.huber_kappa)
        _unit("critic_lambda", self.critic_lambda, low_open=False)
        if self.num_quantiles < 1:
            raise ConfigError(f"algo.num_quantiles={self.num_quantiles!r} is not allowed; must be >= 1")
        if self.alpha_range is not None:
            if len(self.alpha_range) != 2:
                raise ConfigError(f"algo.alpha_range={self.alpha_range!r} is not allowed; expected [lo, hi]")
            lo = check_alpha(self.alpha_range[0], "algo.alpha_range[0]")
            hi = check_alpha(self.alpha_range[1], "algo.alpha_range[1]")
            if lo > hi:
                raise ConfigError(f"algo.alpha_range={self.alpha_range!r} is not allowed; needs lo <= hi")
        if self.risk_mode == "episode_cvar" and self.cvar_estimator == "batch":
            raise ConfigError(
                "algo.risk_mode='episode_cvar' is not allowed with algo.cvar_estimator='batch'; "
                "allowed with 'batch': risk_mode='distorted_gae'"
            )


@dataclasses.dataclass(frozen=True)
class _Preset:
    class_name: str
    settings: type[PPOSettings]
    defaults: dict[str, Any] = dataclasses.field(default_factory=dict)


_PRESETS: dict[str, _Preset] = {
    "firl": _Preset("legged_firl.rl.firl_ac:FiRLAC", FiRLSettings),
    "anf": _Preset("legged_firl.rl.firl_ac:FiRLAC", FiRLSettings),
    "qr_ac": _Preset("legged_firl.rl.firl_ac:FiRLAC", FiRLSettings, {"kl_coef_start": 0.0}),
    "ppo": _Preset("legged_firl.rl.baselines:PPOWithTails", PPOSettings),
    "ppo_finsler": _Preset("legged_firl.rl.baselines:PPOWithTails", PPOSettings),
    "cvar_ppo": _Preset("legged_firl.rl.baselines:CVaRPPO", CVaRPPOSettings),
    "riemannian_ppo": _Preset("legged_firl.rl.baselines:RiemannianPPO", PPOSettings),
    "qrl": _Preset("legged_firl.rl.baselines:QRL", QRLSettings),
}


def _check_algo(algo: str) -> _Preset:
    if algo not in _PRESETS:
        raise ConfigError(f"unknown algorithm {algo!r}; known: {', '.join(ALGORITHMS)}")
    return _PRESETS[algo]


def cost_kind(algo: str) -> CostKind:
    """The reward cost the env must use for ``algo``: ``isotropic``, ``finsler`` or ``anf``."""
    _check_algo(algo)
    return _COST_KIND[algo]


def allowed_keys(algo: str) -> tuple[str, ...]:
    """The ``--set algo.KEY`` keys that ``algo`` accepts, sorted."""
    return tuple(sorted(f.name for f in dataclasses.fields(_check_algo(algo).settings)))


def resolve_settings(algo: str, overrides: dict[str, object] | None = None) -> PPOSettings:
    """Validated settings of ``algo`` with the user's overrides (``ConfigError`` names a bad key/value)."""
    preset = _check_algo(algo)
    values = dict(preset.defaults)
    for key, value in (overrides or {}).items():
        values[key.removeprefix("algo.")] = value
    return from_dict(preset.settings, values, where="algo")


def make_train_cfg(algo: str, overrides: dict[str, object] | None = None, num_steps_per_env: int = 24) -> dict:
    """A full rsl-rl ``OnPolicyRunner`` train config for ``algo`` (a fresh dict; rsl-rl mutates it)."""
    if isinstance(num_steps_per_env, bool) or not isinstance(num_steps_per_env, int) or num_steps_per_env < 1:
        raise ConfigError(f"num_steps_per_env={num_steps_per_env!r} is not allowed; must be an integer >= 1")
    preset = _check_algo(algo)
    settings = resolve_settings(algo, overrides)
    algorithm = {k: v for k, v in dataclasses.asdict(settings).items() if k not in _NETWORK_KEYS}
    if algorithm.get("alpha_range", ...) is None:
        del algorithm["alpha_range"]
    network = {
        "hidden_dims": list(settings.hidden_dims),
        "activation": settings.activation,
        "obs_normalization": settings.obs_normalization,
    }
    is_firl = isinstance(settings, FiRLSettings)
    conditioned = is_firl and settings.alpha_range is not None  # type: ignore[union-attr]
    quantile_critic = is_firl and settings.cvar_estimator != "batch"  # type: ignore[union-attr]
    return {
        "algorithm": {"class_name": preset.class_name, **algorithm},
        "actor": {
            "class_name": _RISK_MODEL if conditioned else _MLP_MODEL,
            **network,
            "distribution_cfg": {"class_name": _GAUSSIAN, "init_std": settings.init_std, "std_type": "scalar"},
        },
        "critic": {"class_name": _QUANTILE_CRITIC if quantile_critic else _MLP_MODEL, **network},
        "obs_groups": {"actor": ["actor"], "critic": ["critic"]},
        "num_steps_per_env": num_steps_per_env,
        "save_interval": 50,
        "logger": "tensorboard",
        "check_for_nan": True,
    }
