"""Quantile (distributional) critic as an rsl-rl model (Finslerian RL §4, App. C, K).

rsl-rl builds every critic with output size 1 and uses ``critic(obs)`` as the value. This model
keeps that contract: ``forward`` returns the scalar ``V_α(x) = CVaR_α`` ``[B, 1]`` computed from its
``N`` quantile outputs, and :meth:`QuantileCritic.quantiles` exposes the atoms ``[B, N]`` for the
distributional loss. With the Rockafellar–Uryasev estimator it has one more output, the VaR head
``ν(x)``, and ``V_α`` is the RU objective at ``ν(x)`` over the atoms.
"""

from __future__ import annotations

from typing import Literal

import torch
from rsl_rl.models import MLPModel
from rsl_rl.modules import HiddenState
from tensordict import TensorDict

from legged_firl.errors import ConfigError
from legged_firl.rl.alpha import RISK_ALPHA_GROUP
from legged_firl.rl.cvar import DEFAULT_ALPHA, check_alpha, cvar_from_quantiles, rockafellar_uryasev
from legged_firl.rl.losses import quantile_midpoints

QuantileEstimator = Literal["quantile", "rockafellar_uryasev"]
"""How the critic turns its atoms into ``V_α``: mean of the lowest ⌈αN⌉ atoms, or RU with a VaR head."""


class QuantileCritic(MLPModel):
    """MLP critic with ``N`` quantile outputs at ``τ_i = (2i − 1)/2N`` whose ``forward`` is ``CVaR_α``."""

    num_quantiles: int
    """Number of quantile atoms ``N`` (50 in the paper)."""

    alpha: float
    """Risk level used when ``"risk_alpha"`` is not one of the critic's observation groups."""

    cvar_estimator: QuantileEstimator
    """``"quantile"`` or ``"rockafellar_uryasev"`` (adds the VaR head output)."""

    taus: torch.Tensor
    """Quantile levels ``[N]``."""

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        hidden_dims: tuple[int, ...] | list[int] = (256, 128, 64),
        activation: str = "elu",
        obs_normalization: bool = False,
        num_quantiles: int = 50,
        alpha: float = DEFAULT_ALPHA,
        cvar_estimator: QuantileEstimator = "quantile",
        distribution_cfg: dict | None = None,
    ) -> None:
        """Build the MLP with ``N`` (+1 for RU) outputs; ``output_dim`` must be rsl-rl's 1 (the scalar CVaR)."""
        if output_dim != 1:
            raise ConfigError(f"QuantileCritic output_dim={output_dim} is not allowed; the scalar CVaR has size 1")
        if distribution_cfg is not None:
            raise ConfigError("critic.distribution_cfg is not allowed for QuantileCritic (it is deterministic)")
        if num_quantiles < 1:
            raise ConfigError(f"algo.num_quantiles={num_quantiles} is not allowed; must be >= 1")
        if cvar_estimator not in ("quantile", "rockafellar_uryasev"):
            raise ConfigError(
                f"QuantileCritic cvar_estimator={cvar_estimator!r} is not allowed; allowed: 'quantile', 'rockafellar_uryasev'"
            )
        head_dim = num_quantiles + (1 if cvar_estimator == "rockafellar_uryasev" else 0)
        super().__init__(obs, obs_groups, obs_set, head_dim, hidden_dims, activation, obs_normalization, None)
        self.num_quantiles = num_quantiles
        self.alpha = check_alpha(alpha, "algo.alpha")
        self.cvar_estimator = cvar_estimator
        self.register_buffer("taus", quantile_midpoints(num_quantiles))

    def head(
        self, obs: TensorDict, masks: torch.Tensor | None = None, hidden_state: HiddenState = None
    ) -> torch.Tensor:
        """Raw MLP outputs ``[B, N]`` or ``[B, N + 1]`` (atoms, then the VaR head)."""
        return super().forward(obs, masks, hidden_state)

    def quantiles(
        self, obs: TensorDict, masks: torch.Tensor | None = None, hidden_state: HiddenState = None
    ) -> torch.Tensor:
        """Quantile atoms ``z_i(x)`` at levels ``taus``, shape ``[B, N]``."""
        return self.head(obs, masks, hidden_state)[..., : self.num_quantiles]

    def var_head(
        self, obs: TensorDict, masks: torch.Tensor | None = None, hidden_state: HiddenState = None
    ) -> torch.Tensor:
        """VaR head ``ν(x)`` ``[B, 1]`` (Rockafellar–Uryasev estimator only)."""
        if self.cvar_estimator != "rockafellar_uryasev":
            raise ConfigError("var_head() needs cvar_estimator='rockafellar_uryasev'")
        return self.head(obs, masks, hidden_state)[..., self.num_quantiles :]

    def risk_level(self, obs: TensorDict) -> float | torch.Tensor:
        """Each row's α ``[B, 1]`` when α is one of the critic's inputs, else the configured float."""
        if RISK_ALPHA_GROUP in self.obs_groups:
            return obs[RISK_ALPHA_GROUP]
        return self.alpha

    def cvar(self, head: torch.Tensor, alpha: float | torch.Tensor) -> torch.Tensor:
        """``V_α`` ``[B, 1]`` from raw head outputs ``[B, N(+1)]`` (the estimator chosen at construction)."""
        atoms = head[..., : self.num_quantiles]  # [B, N]
        if self.cvar_estimator == "rockafellar_uryasev":
            return rockafellar_uryasev(atoms, head[..., self.num_quantiles], alpha).unsqueeze(-1)
        return cvar_from_quantiles(atoms, alpha).unsqueeze(-1)

    def forward(
        self,
        obs: TensorDict,
        masks: torch.Tensor | None = None,
        hidden_state: HiddenState = None,
        stochastic_output: bool = False,
    ) -> torch.Tensor:
        """The scalar risk value ``V_α(x) = CVaR_α[Z(x)]`` ``[B, 1]`` that rsl-rl stores as the value."""
        return self.cvar(self.head(obs, masks, hidden_state), self.risk_level(obs))
