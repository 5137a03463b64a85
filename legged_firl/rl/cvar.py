"""CVaR estimators for returns (paper §3.1, §4, App. D).

Returns are rewards, so the risk-averse tail is the LOWER one:
``CVaR_α(Z) = (1/α)·∫₀^α q_Z(u) du`` (the mean of the worst α fraction); ``α = 1`` is the mean.
Costs are the upper tail: ``CVaR_α(C) = -CVaR_α(-C)`` (see :func:`cvar_of_costs`).

Each estimator is one function whose docstring states its bias. ``α`` given as a float is checked
(``ConfigError`` outside ``(0, 1]``); a per-row ``α`` tensor is not checked, because that would need
a host synchronisation inside the rollout: callers draw such tensors from a validated range.
"""

from __future__ import annotations

import math

import torch

from legged_firl.validation import check_alpha

DEFAULT_ALPHA = 0.1
"""The CVaR level α every algorithm and critic defaults to (App. K/M)."""

Alpha = float | torch.Tensor
"""A risk level: one float for all rows, or a tensor ``[N]`` / ``[N, 1]`` with one level per row."""

_CEIL_SLACK = 1e-6
"""Slack subtracted before ``ceil(α·K)`` so that float32 ``0.1·50 = 5.0000001`` still counts 5 atoms."""


def _alpha_rows(alpha: Alpha, rows: int, like: torch.Tensor) -> torch.Tensor:
    """Broadcast ``alpha`` to one level per row, shape ``[rows]``."""
    if isinstance(alpha, torch.Tensor):
        return alpha.reshape(-1).to(like).expand(rows)
    return torch.full((rows,), check_alpha(alpha), dtype=like.dtype, device=like.device)


def tail_count(alpha: Alpha, num_atoms: int) -> int | torch.Tensor:
    """Number of atoms ``⌈α·K⌉`` (at least 1) that the quantile estimator averages."""
    if isinstance(alpha, torch.Tensor):
        return torch.ceil(alpha * num_atoms - _CEIL_SLACK).clamp(1, num_atoms).long()
    return max(1, min(num_atoms, math.ceil(check_alpha(alpha) * num_atoms - _CEIL_SLACK)))


def tail_rank(alpha: float, count: torch.Tensor) -> torch.Tensor:
    """``⌈α·M⌉`` (at least 1) for a sample count ``M`` held in a tensor ``[]``, without a host sync."""
    return torch.ceil(check_alpha(alpha) * count - _CEIL_SLACK).clamp(min=1).long()


def cvar_from_quantiles(quantiles: torch.Tensor, alpha: Alpha) -> torch.Tensor:
    """Lower-tail CVaR from ``K`` equally weighted atoms: the mean of the lowest ``⌈α·K⌉`` of them.

    ``quantiles`` is ``[N, K]`` (a quantile critic's outputs at ``τ_i = (2i-1)/2K``, or ``K`` samples
    per row); the atoms are sorted first, so crossing quantile outputs do not change the meaning.
    ``alpha`` is a float or one level per row (``[N]`` or ``[N, 1]``). Returns ``[N]``.

    Bias: this is the exact CVaR at level ``α' = ⌈αK⌉/K ≥ α`` of the ``K``-atom distribution, so it
    is biased UP (less pessimistic) when ``αK`` is not an integer. With midpoint quantiles of a
    continuous law it is additionally biased up by the midpoint rule in the tail: the atom at
    ``τ_1 = 1/2K`` stands for all mass below ``1/K`` (for a standard normal at ``α = 0.1``, ``K = 50``:
    -1.734 instead of -1.755). From i.i.d. samples it is the usual consistent plug-in estimator,
    biased up by ``O(1/K)``. Differentiable (through the sort).
    """
    num_rows, num_atoms = quantiles.shape
    atoms = torch.sort(quantiles, dim=-1).values  # [N, K]
    if not isinstance(alpha, torch.Tensor):
        return atoms[:, : tail_count(alpha, num_atoms)].mean(dim=-1)
    counts = tail_count(_alpha_rows(alpha, num_rows, quantiles), num_atoms)  # [N]
    in_tail = torch.arange(num_atoms, device=quantiles.device)[None, :] < counts[:, None]  # [N, K]
    return (atoms * in_tail).sum(dim=-1) / counts.to(quantiles.dtype)


def rockafellar_uryasev(samples: torch.Tensor, nu: torch.Tensor, alpha: Alpha) -> torch.Tensor:
    """Rockafellar–Uryasev objective in reward form: ``ν − E[(ν − Z)₊]/α`` per row.

    ``samples`` is ``[N, M]`` (``M`` draws or quantile atoms of ``Z`` per row), ``nu`` is ``[N]`` or
    ``[N, 1]`` (a VaR head ``ν(x)``), ``alpha`` a float or ``[N]``. Returns ``[N]``.

    ``CVaR_α(Z) = max_ν (ν − E[(ν − Z)₊]/α)``, attained at ``ν = VaR_α(Z)``. Bias: for any other
    ``ν`` the objective is LOWER than the CVaR (a conservative estimate), so a VaR head that has not
    converged under-estimates; at the maximiser it is the exact CVaR of the empirical law of the
    ``M`` samples (fractional tail weights, no ``⌈αM⌉`` rounding). Maximising it over ``ν`` is the
    α-pinball (quantile) loss, which is how the VaR head is trained.
    """
    nu = nu.reshape(-1)  # [N]
    alpha_rows = _alpha_rows(alpha, samples.shape[0], samples)  # [N]
    shortfall = torch.relu(nu[:, None] - samples).mean(dim=-1)  # [N]
    return nu - shortfall / alpha_rows


def rockafellar_uryasev_cost(samples: torch.Tensor, nu: torch.Tensor, alpha: Alpha) -> torch.Tensor:
    """Rockafellar–Uryasev objective in cost form: ``ν + E[(C − ν)₊]/α`` per row (upper tail).

    ``CVaR_α(C) = min_ν (ν + E[(C − ν)₊]/α)``; equals ``-rockafellar_uryasev(-C, -ν, α)``. Bias: for a
    non-minimising ``ν`` it is HIGHER than the cost CVaR (again conservative).
    """
    nu = nu.reshape(-1)  # [N]
    alpha_rows = _alpha_rows(alpha, samples.shape[0], samples)  # [N]
    excess = torch.relu(samples - nu[:, None]).mean(dim=-1)  # [N]
    return nu + excess / alpha_rows


def batch_cvar(values: torch.Tensor, alpha: Alpha) -> torch.Tensor:
    """The paper's eq. 10 read literally: the mean of the bottom ``⌈α·B⌉`` of a batch of values.

    ``values`` is any shape with ``B`` elements (next-state values ``V_α(x_{i+1})`` of the whole
    batch). With a float ``alpha`` it returns one scalar for the batch; with a per-element ``alpha``
    (same number of elements) it returns, for each element, the bottom-``α_i`` mean of the whole
    batch, shaped like ``values``.

    Bias: it MIXES STATES. The batch is a sample of next states from many different current states,
    so the result is the CVaR of the state-visitation mixture, not ``CVaR_α[V(x') | x]``: every
    target gets the same pessimistic bootstrap, which drops the dependence on ``x_{i+1}`` and is far
    too low for good states (two states with deterministic values 0 and 10 both get 0 at
    ``α = 0.5``). Kept for fidelity to the paper; prefer the quantile estimator.
    """
    flat = values.reshape(-1)  # [B]
    atoms = torch.sort(flat).values  # [B]
    if not isinstance(alpha, torch.Tensor):
        return atoms[: tail_count(alpha, flat.numel())].mean()
    counts = tail_count(alpha.reshape(-1).to(flat), flat.numel())  # [B]
    prefix = torch.cat([atoms.new_zeros(1), torch.cumsum(atoms, dim=0)])  # [B + 1]
    return (prefix[counts] / counts.to(flat.dtype)).reshape(values.shape)


def cvar_of_costs(costs: torch.Tensor, alpha: float) -> torch.Tensor:
    """Upper-tail CVaR of cost samples ``[M]``: the mean of the highest ``⌈α·M⌉`` (the task yardstick).

    Same rounding bias as :func:`cvar_from_quantiles` (level ``⌈αM⌉/M ≥ α``, so biased DOWN for
    costs when ``αM`` is not an integer).
    """
    return -cvar_from_quantiles(-costs.reshape(1, -1), alpha)[0]
