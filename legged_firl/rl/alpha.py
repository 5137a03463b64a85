"""α-conditioned policies (beyond the paper): one policy for every risk level in a trained range.

Training (``--set algo.alpha_range=[lo,hi]``): the algorithm draws ``α ~ U[lo, hi]`` per env at every
episode start and adds it to the observation TensorDict it receives from the env as the group
``"risk_alpha"`` ``[N, 1]``; that group is appended to the actor's and the critic's observation sets,
and the quantile critic computes each env's ``CVaR_α`` with that env's α. The env knows nothing of it.
Under the soft risk schedule (:mod:`legged_firl.rl.soft_risk`) both ends of the range move from 1 to
``lo`` and ``hi``, so the policy always sees the level its episode is trained for; an episode keeps
the level drawn at its start.

Deployment (play.py)::

    runner.load(checkpoint)
    policy = runner.get_inference_policy(device)
    set_deploy_alpha(policy, 0.2)          # ConfigError if outside the trained range
    actions = policy(env_obs)              # env_obs has no "risk_alpha": the policy adds its deploy α

or, explicitly and per env, ``policy(add_alpha_obs(env_obs, alpha_per_env))``. A JIT/ONNX export of
such a policy takes the concatenation ``[actor obs, α]`` (α last, as the group is appended last).
"""

from __future__ import annotations

import torch
from rsl_rl.models import MLPModel
from rsl_rl.modules import HiddenState
from rsl_rl.utils import resolve_obs_groups
from tensordict import TensorDict

from legged_firl.errors import ConfigError
from legged_firl.rl.cvar import check_alpha

RISK_ALPHA_GROUP = "risk_alpha"
"""Name of the observation group that carries each env's risk level ``[N, 1]``."""

_RANGE_SLACK = 1e-6
"""Tolerance when comparing a deploy α with the float32 trained range stored in the checkpoint."""


def add_alpha_obs(obs: TensorDict, alpha: float | torch.Tensor) -> TensorDict:
    """Return a shallow copy of ``obs`` with the group ``"risk_alpha"`` ``[N, 1]`` set to ``alpha``.

    ``alpha`` is a float, a one-element tensor, or one level per env (``[N]`` or ``[N, 1]``).
    The env's tensors are shared, not copied.
    """
    num_envs = obs.batch_size[0]
    column = torch.as_tensor(alpha, dtype=torch.float32, device=obs.device).reshape(-1, 1)  # [1 or N, 1]
    out = obs.copy()
    out[RISK_ALPHA_GROUP] = column.expand(num_envs, 1)
    return out


def add_risk_alpha_group(obs: TensorDict, cfg: dict, initial_alpha: float) -> TensorDict:
    """Prepare rsl-rl's model construction for α-conditioning.

    Adds the group to ``obs`` (filled with ``initial_alpha``; only its shape matters here) and appends it
    to the resolved ``cfg["obs_groups"]`` of the actor and the critic (idempotent, so a train cfg
    reused for play does not get it twice). Returns the augmented observations.
    """
    if RISK_ALPHA_GROUP not in obs.keys():
        obs = add_alpha_obs(obs, initial_alpha)
    groups = resolve_obs_groups(obs, cfg["obs_groups"], ["actor", "critic"])
    for obs_set in ("actor", "critic"):
        if RISK_ALPHA_GROUP not in groups[obs_set]:
            groups[obs_set] = [*groups[obs_set], RISK_ALPHA_GROUP]
    cfg["obs_groups"] = groups
    return obs


class RiskConditionedMLPModel(MLPModel):
    """rsl-rl MLP actor that takes α as an input and falls back to a deploy α when obs lack it.

    Identical to :class:`rsl_rl.models.MLPModel` when ``"risk_alpha"`` is not one of its groups.
    """

    deploy_alpha: torch.Tensor
    """Risk level ``[1]`` used when the observations carry no ``"risk_alpha"`` (saved in checkpoints)."""

    trained_alpha_range: torch.Tensor
    """``[lo, hi]`` the policy was trained on (``[0, 1]`` until an algorithm sets it); deploy α must lie in it."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        """Build the MLP exactly as :class:`MLPModel` does (same arguments) and add the α buffers."""
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.register_buffer("deploy_alpha", torch.ones(1))
        self.register_buffer("trained_alpha_range", torch.tensor([0.0, 1.0]))

    def get_latent(
        self, obs: TensorDict, masks: torch.Tensor | None = None, hidden_state: HiddenState = None
    ) -> torch.Tensor:
        """Concatenate the groups as rsl-rl does, first adding the deploy α if the group is missing."""
        if RISK_ALPHA_GROUP in self.obs_groups and RISK_ALPHA_GROUP not in obs.keys():
            obs = add_alpha_obs(obs, self.deploy_alpha)
        return super().get_latent(obs, masks, hidden_state)


def set_deploy_alpha(policy_or_algorithm: object, alpha: float) -> None:
    """Choose the risk level of an α-conditioned policy at deployment, without retraining.

    Accepts the policy (``runner.get_inference_policy()``) or the algorithm (``runner.alg``).
    Raises ``ConfigError`` if α is not in ``(0, 1]``, is outside the trained range, or the policy
    was not trained α-conditioned.
    """
    get_policy = getattr(policy_or_algorithm, "get_policy", None)
    policy = get_policy() if callable(get_policy) else policy_or_algorithm
    conditioned = isinstance(policy, RiskConditionedMLPModel) and RISK_ALPHA_GROUP in policy.obs_groups
    trained = tuple(float(v) for v in policy.trained_alpha_range) if conditioned else None
    alpha = check_deploy_alpha(alpha, trained)
    policy.deploy_alpha.fill_(alpha)  # type: ignore[union-attr]


def check_deploy_alpha(alpha: float, trained_range: tuple[float, float] | list[float] | None) -> float:
    """``alpha`` if a policy trained for α in ``trained_range`` (None: not α-conditioned) can deploy
    at it, else ``ConfigError``; play.py checks this from the checkpoint's config before building anything."""
    if trained_range is None:
        raise ConfigError(
            f"alpha={alpha!r} is not allowed: this policy was not trained alpha-conditioned "
            "(train with --set algo.alpha_range=[lo,hi] for firl, anf or qr_ac)"
        )
    alpha = check_alpha(alpha, "alpha")
    lo, hi = (float(v) for v in trained_range)
    if not lo - _RANGE_SLACK <= alpha <= hi + _RANGE_SLACK:
        raise ConfigError(f"alpha={alpha!r} is not allowed; the policy was trained for alpha in [{lo:g}, {hi:g}]")
    return alpha


class RiskAlphaMixin:
    """Algorithm mixin: per-env α drawn at each episode start and added to every observation it receives.

    Put it first in the bases of a PPO subclass and call :meth:`_init_risk_alpha` at the end of
    ``__init__``; without a range it is inert. It augments what ``act`` and ``process_env_step``
    receive; the algorithm's own ``compute_returns`` must pass its ``obs`` through
    :meth:`_with_alpha` (it overrides rsl-rl's, so a mixin cannot wrap it from above).
    """

    risk_alpha: torch.Tensor | None = None
    """Current risk level of every env ``[N, 1]``, or ``None`` when not α-conditioned."""

    alpha_range: tuple[float, float] | None = None
    """The ``[lo, hi]`` α is drawn from (uniformly), or ``None``."""

    def _init_risk_alpha(self, alpha_range: list[float] | tuple[float, float] | None, default_alpha: float) -> None:
        """Validate the range, check the actor can take α, and draw the first α of every env."""
        if alpha_range is None:
            return
        if len(alpha_range) != 2:
            raise ConfigError(f"algo.alpha_range={list(alpha_range)!r} is not allowed; expected [lo, hi]")
        lo = check_alpha(alpha_range[0], "algo.alpha_range[0]")
        hi = check_alpha(alpha_range[1], "algo.alpha_range[1]")
        if lo > hi:
            raise ConfigError(f"algo.alpha_range={[lo, hi]!r} is not allowed; needs lo <= hi")
        actor = self.get_policy()  # type: ignore[attr-defined]
        if not isinstance(actor, RiskConditionedMLPModel) or RISK_ALPHA_GROUP not in actor.obs_groups:
            raise ConfigError(
                "algo.alpha_range needs the actor class legged_firl.rl.alpha:RiskConditionedMLPModel "
                "(make_train_cfg sets it)"
            )
        self.alpha_range = (lo, hi)
        actor.trained_alpha_range.copy_(torch.tensor([lo, hi]))
        actor.deploy_alpha.fill_(min(max(default_alpha, lo), hi))
        num_envs = self.storage.num_envs  # type: ignore[attr-defined]
        self.risk_alpha = self._draw_alpha(num_envs)  # [N, 1]

    def scheduled_alpha(self, target: float) -> float:
        """A trained level as the objective uses it now: unchanged here; a soft risk schedule
        (:class:`~legged_firl.rl.soft_risk.SoftRiskMixin`, earlier in the bases) moves it from 1."""
        return target

    def rollout_key(self) -> tuple:
        """The Python values a rollout step reads that move between rollouts (a rollout graph captures anew when
        they change): the ends of the range α is drawn from, as the soft risk schedule has moved them."""
        base = getattr(super(), "rollout_key", None)
        own = () if self.alpha_range is None else tuple(self.scheduled_alpha(end) for end in self.alpha_range)
        return (*(base() if base is not None else ()), *own)

    def _draw_alpha(self, num_envs: int) -> torch.Tensor:
        """Fresh levels ``U[lo', hi']``, shape ``[num_envs, 1]``: the range's ends moved by :meth:`scheduled_alpha`."""
        lo, hi = (self.scheduled_alpha(end) for end in self.alpha_range)  # type: ignore[union-attr]
        return lo + (hi - lo) * torch.rand(num_envs, 1, device=self.device)  # type: ignore[attr-defined]

    def _with_alpha(self, obs: TensorDict) -> TensorDict:
        """The env's observations plus each env's current α (unchanged when not α-conditioned)."""
        return obs if self.risk_alpha is None else add_alpha_obs(obs, self.risk_alpha)

    def act(self, obs: TensorDict) -> torch.Tensor:
        """rsl-rl's ``act`` on the α-augmented observations (they are what the storage records)."""
        return super().act(self._with_alpha(obs))  # type: ignore[misc]

    def process_env_step(
        self, obs: TensorDict, rewards: torch.Tensor, dones: torch.Tensor, extras: dict[str, torch.Tensor]
    ) -> None:
        """Record the step, then redraw α for the envs whose episode just ended."""
        super().process_env_step(self._with_alpha(obs), rewards, dones, extras)  # type: ignore[misc]
        if self.risk_alpha is not None:
            fresh = self._draw_alpha(self.risk_alpha.shape[0])  # [N, 1]
            self.risk_alpha.copy_(torch.where(dones.reshape(-1, 1).bool(), fresh, self.risk_alpha))
