"""Algorithm presets: the rsl-rl ``OnPolicyRunner`` train configs that scripts/train.py uses.

Every algorithm gets the same networks (actor and critic ``[256, 128, 64]``, ELU, observation
normalisation), the same optimiser settings and the same update budget, so that runs differ only
in objective and reward cost. Defaults follow the paper's App. K/M where it gives a value (Adam
3e-4 with a fixed rate, γ = 0.99, GAE λ = 0.95, clip ε = 0.2, α = 0.1, 50 quantiles, β_KL 0.1 → 0
over the first 10 % of the planned iterations, λ△ = 0.1), soft risk over the first 80 % and TD(0.95)
atom targets for the CVaR methods (docs/method.md) and rsl-rl's legged defaults where the paper's single-env MuJoCo
numbers do not transfer to thousands of parallel envs (5 epochs × 4 mini-batches instead of 10
epochs of 256-transition batches; entropy 0.01).

``overrides`` are the user's ``--set algo.KEY=VALUE`` pairs with ``KEY`` stripped of ``algo.``;
each algorithm accepts the keys of its settings dataclass below and nothing else.

Each algorithm is one :class:`Algorithm` record in :data:`REGISTRY` (class, settings dataclass,
reward cost, defaults, one-line summary); ``--algo``'s choices and help text, the cost the env
charges and the settings validation all derive from it. Adding an algorithm is one record; adding
a setting is one field (with its check in ``validate``) of a settings dataclass.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

from legged_firl.config import from_dict
from legged_firl.errors import ConfigError
from legged_firl.rl.cvar import DEFAULT_ALPHA
from legged_firl.rl.kappa_bias import DEFAULT_HUBER_KAPPA
from legged_firl.rl.losses import DEFAULT_CRITIC_LAMBDA
from legged_firl.rl.soft_risk import DEFAULT_SOFT_RISK_FRACTION
from legged_firl.validation import check_alpha, check_at_least, check_positive, check_unit

CostKind = Literal["isotropic", "finsler", "anf"]

_MLP_MODEL = "rsl_rl.models:MLPModel"
_RISK_MODEL = "legged_firl.rl.alpha:RiskConditionedMLPModel"
_QUANTILE_CRITIC = "legged_firl.rl.quantile_critic:QuantileCritic"
_GAUSSIAN = "rsl_rl.modules.distribution:GaussianDistribution"

_NETWORK_KEYS = ("hidden_dims", "activation", "init_std", "obs_normalization", "compile_mode")
"""Settings that go to the actor/critic sections (``compile_mode``: the runner's) instead of the algorithm section."""
COMPILE_MODES = (None, "none", "default", "max-autotune-no-cudagraphs")
"""``algo.compile_mode`` values: rsl-rl's ``torch_compile_mode`` without the CUDA-graph modes it refuses."""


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
    init_std: float = 0.5
    """Initial action standard deviation of the Gaussian policy (same for all algorithms). At 1.0 the
    README's CPU job (flat, 128 worlds, 300 iterations) learnt to move by its action noise: 77-92 %
    stochastic success, 0-0.5 % deterministic; at 0.5, 96 % deterministic."""
    obs_normalization: bool = True
    """Empirical observation normalisation in actor and critic."""
    max_std: float | None = None
    """Exploration rule shared by every algorithm: the action std is projected to at most this after
    every update (:mod:`legged_firl.rl.exploration`; ``init_std`` keeps it at or below its start).
    None (the default): no ceiling, rsl-rl's behaviour."""
    min_std: float | None = None
    """The same rule's floor: the action std is projected to at least this after every update. None
    (the default): no floor."""
    update_graph: bool = False
    """The update with every mini-batch step on the device and, on CUDA, one graph replay per step
    (:mod:`legged_firl.rl.update_graph`; every algorithm but ``qrl``). The same formulas and order; the
    numbers differ by the float32 rounding of the learning rate and the unused action sample. Off by default."""
    compile_mode: str | None = None
    """``torch.compile`` mode for actor and critic (rsl-rl's ``torch_compile_mode``: ``default`` or
    ``max-autotune-no-cudagraphs``); it changes speed, not what is computed. None (the default): eager."""

    def validate(self) -> None:
        """Reject values rsl-rl would accept but that make no sense."""
        for name in ("learning_rate", "desired_kl", "clip_param", "max_grad_norm", "init_std"):
            check_positive(f"algo.{name}", getattr(self, name))
        for name in ("max_std", "min_std"):
            if getattr(self, name) is not None:
                check_positive(f"algo.{name}", getattr(self, name))
        if self.max_std is not None and self.min_std is not None and self.min_std > self.max_std:
            raise ConfigError(
                f"algo.min_std={self.min_std!r} is not allowed; must be at most algo.max_std={self.max_std!r}"
            )
        check_unit("algo.gamma", self.gamma, low_open=True)
        check_unit("algo.lam", self.lam, low_open=False)
        for name in ("entropy_coef", "value_loss_coef"):
            check_at_least(f"algo.{name}", getattr(self, name), 0)
        for name in ("num_learning_epochs", "num_mini_batches"):
            check_at_least(f"algo.{name}", getattr(self, name), 1)
        if self.update_graph and self.compile_mode not in (None, "none"):
            raise ConfigError(f"algo.update_graph=true is not allowed with algo.compile_mode={self.compile_mode!r}")
        if self.compile_mode not in COMPILE_MODES:
            allowed = ", ".join(str(m) for m in COMPILE_MODES[1:])
            raise ConfigError(f"algo.compile_mode={self.compile_mode!r} is not allowed; allowed: {allowed}")
        if not self.hidden_dims or any(d < 1 for d in self.hidden_dims):
            raise ConfigError(f"algo.hidden_dims={self.hidden_dims!r} is not allowed; need positive layer sizes")


def check_delay(delay: object, fraction: float) -> None:
    """``algo.soft_risk_delay`` in ``[0, algo.soft_risk_fraction)`` (0 also where the schedule is off)."""
    check_unit("algo.soft_risk_delay", delay, low_open=False)
    if delay and not float(delay) < fraction:  # type: ignore[arg-type]
        raise ConfigError(
            f"algo.soft_risk_delay={delay!r} is not allowed; must be below algo.soft_risk_fraction={fraction!r}"
        )


def min_cap_value(value: object) -> float | None:
    """``algo.min_cap`` as the algorithm takes it: a finite number, or None for ``None`` / ``"none"`` (no floor)."""
    if value is None or value == "none":
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"algo.min_cap={value!r} is not allowed; allowed: a finite number, or none (no floor)")
    return float(value)


@dataclasses.dataclass(kw_only=True)
class CVaRPPOSettings(PPOSettings):
    """``cvar_ppo``: return capping (episode returns capped at a moving α-quantile)."""

    alpha: float = DEFAULT_ALPHA
    """Target risk level of the cap."""
    cap_step: float = 0.2
    """Step of the cap toward the α-quantile of finished episode returns per rollout (Mead et al.'s 0.2)."""
    min_cap: float | str | None = 0.0
    """Mead et al.'s minimum cap C_M: the cap starts there and never falls below it (None or "none": no floor)."""
    soft_risk_fraction: float = DEFAULT_SOFT_RISK_FRACTION
    """Fraction of the planned run over which α moves from 1 to ``alpha`` (0: off)."""
    soft_risk_delay: float = 0.0
    """Fraction of the planned run held at α = 1 before it moves (0: from the first iteration)."""

    def validate(self) -> None:
        """Common checks plus α, the cap step in (0, 1] and the schedule's fraction in [0, 1]."""
        super().validate()
        check_alpha(self.alpha, "algo.alpha")
        check_unit("algo.cap_step", self.cap_step, low_open=True)
        min_cap_value(self.min_cap)
        check_unit("algo.soft_risk_fraction", self.soft_risk_fraction, low_open=False)
        check_delay(self.soft_risk_delay, self.soft_risk_fraction)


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
        check_at_least("algo.triangle_coef", self.triangle_coef, 0)
        check_at_least("algo.triangle_samples", self.triangle_samples, 1)


@dataclasses.dataclass(kw_only=True)
class FiRLSettings(PPOSettings):
    """``firl``, ``anf``, ``qr_ac``: FiRL-AC (``qr_ac`` defaults to no KL penalty)."""

    alpha: float = DEFAULT_ALPHA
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
    critic_lambda: float = DEFAULT_CRITIC_LAMBDA
    """TD(λ) of the critic's atom targets (0.95, GAE's λ; 0: the paper's one-step target)."""
    soft_risk_fraction: float = DEFAULT_SOFT_RISK_FRACTION
    """Fraction of the planned run over which α moves from 1 to ``alpha`` (Greenberg et al.'s soft risk,
    0.8; 0: off, the target from the first iteration)."""
    soft_risk_delay: float = 0.0
    """Fraction of the planned run held at α = 1 before it moves (0: Greenberg et al.'s schedule)."""
    alpha_range: list[float] | None = None
    """``[lo, hi]``: train an α-conditioned policy with α ~ U[lo, hi] per episode (beyond the paper)."""
    risk_mode: Literal["episode_cvar", "distorted_gae"] = "episode_cvar"
    """Actor advantage: the episode-level CVaR policy gradient, or GAE on ``V_α`` (see FiRLAC)."""

    def validate(self) -> None:
        """Common checks plus the CVaR and quantile settings."""
        super().validate()
        check_alpha(self.alpha, "algo.alpha")
        check_at_least("algo.kl_coef_start", self.kl_coef_start, 0)
        check_unit("algo.kl_anneal_fraction", self.kl_anneal_fraction, low_open=True)
        check_positive("algo.huber_kappa", self.huber_kappa)
        check_unit("algo.critic_lambda", self.critic_lambda, low_open=False)
        check_unit("algo.soft_risk_fraction", self.soft_risk_fraction, low_open=False)
        check_delay(self.soft_risk_delay, self.soft_risk_fraction)
        check_at_least("algo.num_quantiles", self.num_quantiles, 1)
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
class Algorithm:
    """One ``--algo`` choice: what rsl-rl builds, which settings it takes, which cost the env charges."""

    class_name: str
    """``"module:Class"`` of the rsl-rl algorithm."""
    settings: type[PPOSettings]
    """Settings dataclass: its fields are the ``--set algo.KEY`` keys this algorithm accepts."""
    cost_kind: CostKind
    """Reward cost the env charges (``isotropic``, ``finsler`` or ``anf``)."""
    summary: str
    """One line for ``--algo``'s help and the docs."""
    defaults: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Settings that differ from the dataclass defaults for this algorithm."""


_FIRL_AC = "legged_firl.rl.firl_ac:FiRLAC"
_PPO_WITH_TAILS = "legged_firl.rl.baselines:PPOWithTails"
_GRAPHABLE_UPDATE = (
    _PPO_WITH_TAILS,
    "legged_firl.rl.baselines:RiemannianPPO",
    _FIRL_AC,
    "legged_firl.rl.baselines:CVaRPPO",
)
"""The algorithms whose update ``algo.update_graph`` can run on the device (not ``qrl``: its loss draws samples)."""

REGISTRY: dict[str, Algorithm] = {
    "firl": Algorithm(_FIRL_AC, FiRLSettings, "finsler", "FiRL-AC: CVaR quantile critic + Finsler cost"),
    "ppo": Algorithm(_PPO_WITH_TAILS, PPOSettings, "isotropic", "PPO, isotropic cost"),
    "cvar_ppo": Algorithm(
        "legged_firl.rl.baselines:CVaRPPO", CVaRPPOSettings, "isotropic", "PPO on episode returns capped at VaR_α"
    ),
    "qr_ac": Algorithm(
        _FIRL_AC, FiRLSettings, "isotropic", "quantile critic, CVaR, isotropic cost", {"kl_coef_start": 0.0}
    ),
    "ppo_finsler": Algorithm(_PPO_WITH_TAILS, PPOSettings, "finsler", "PPO, Finsler cost"),
    "anf": Algorithm(_FIRL_AC, FiRLSettings, "anf", "FiRL-AC with the ANF cost (eq. 9)"),
    "riemannian_ppo": Algorithm(
        "legged_firl.rl.baselines:RiemannianPPO", PPOSettings, "isotropic", "advantages scaled by M(x)"
    ),
    "qrl": Algorithm(
        "legged_firl.rl.baselines:QRL", QRLSettings, "isotropic", "value loss + triangle-inequality penalty"
    ),
}
"""Every algorithm ``--algo`` accepts, by name."""

ALGORITHMS: tuple[str, ...] = tuple(REGISTRY)
"""Algorithm names accepted by ``--algo``."""


def check_algo(algo: object) -> Algorithm:
    """The record of ``algo``, or ``ConfigError`` naming the known ones."""
    if algo not in REGISTRY:
        raise ConfigError(f"unknown algorithm {algo!r}; allowed: {', '.join(ALGORITHMS)}")
    return REGISTRY[algo]  # type: ignore[index]


def help_text() -> str:
    """``--algo``'s help: every name with its summary."""
    return "; ".join(f"{name}: {a.summary}" for name, a in REGISTRY.items())


def cost_kind(algo: str) -> CostKind:
    """The reward cost the env must use for ``algo``: ``isotropic``, ``finsler`` or ``anf``."""
    return check_algo(algo).cost_kind


def allowed_keys(algo: str) -> tuple[str, ...]:
    """The ``--set algo.KEY`` keys that ``algo`` accepts, sorted."""
    return tuple(sorted(f.name for f in dataclasses.fields(check_algo(algo).settings)))


def resolve_settings(algo: str, overrides: dict[str, object] | None = None) -> PPOSettings:
    """Validated settings of ``algo`` with the user's overrides (``ConfigError`` names a bad key/value)."""
    preset = check_algo(algo)
    values = dict(preset.defaults)
    for key, value in (overrides or {}).items():
        values[key.removeprefix("algo.")] = value
    return from_dict(preset.settings, values, where="algo")


def setting_value(task_config: dict[str, Any], algo: str, key: str) -> Any:
    """The value a run had for the ``--set`` key ``key``, default or overridden; None where it has none.

    ``task_config`` is the run's resolved task (config.json's ``task``, a checkpoint's
    ``task_config``): an ``algo.KEY`` is the algorithm's setting with the task's ``algo`` overrides
    on top, any other key the task's dotted value (``cost.eta``, ``reward.cost_weight``).
    """
    if key.startswith("algo."):
        return dataclasses.asdict(resolve_settings(algo, task_config.get("algo") or {})).get(key[len("algo.") :])
    node: Any = task_config
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


NUM_STEPS_PER_ENV = 24
"""Env steps per world and iteration (rsl-rl's ``num_steps_per_env``) of every training config."""


def make_train_cfg(
    algo: str, overrides: dict[str, object] | None = None, num_steps_per_env: int = NUM_STEPS_PER_ENV
) -> dict:
    """A full rsl-rl ``OnPolicyRunner`` train config for ``algo`` (a fresh dict; rsl-rl mutates it)."""
    if isinstance(num_steps_per_env, bool) or not isinstance(num_steps_per_env, int) or num_steps_per_env < 1:
        raise ConfigError(f"num_steps_per_env={num_steps_per_env!r} is not allowed; must be an integer >= 1")
    preset = check_algo(algo)
    settings = resolve_settings(algo, overrides)
    algorithm = {k: v for k, v in dataclasses.asdict(settings).items() if k not in _NETWORK_KEYS}
    if algorithm.pop("update_graph"):  # only the classes that take it see the key
        if preset.class_name not in _GRAPHABLE_UPDATE:
            allowed = ", ".join(name for name, a in REGISTRY.items() if a.class_name in _GRAPHABLE_UPDATE)
            raise ConfigError(f"algo.update_graph=true is not allowed for {algo}; allowed for: {allowed}")
        algorithm["update_graph"] = True
    if algorithm.get("alpha_range", ...) is None:
        del algorithm["alpha_range"]
    network = {
        "hidden_dims": list(settings.hidden_dims),
        "activation": settings.activation,
        "obs_normalization": settings.obs_normalization,
    }
    firl = settings if isinstance(settings, FiRLSettings) else None
    conditioned = firl is not None and firl.alpha_range is not None
    quantile_critic = firl is not None and firl.cvar_estimator != "batch"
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
        "torch_compile_mode": None if settings.compile_mode == "none" else settings.compile_mode,
    }
