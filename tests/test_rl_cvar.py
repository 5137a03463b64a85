"""CVaR estimators against closed forms (lower tail of returns; upper tail of costs)."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from legged_firl.errors import ConfigError
from legged_firl.rl.cvar import (
    batch_cvar,
    check_alpha,
    cvar_from_quantiles,
    cvar_of_costs,
    rockafellar_uryasev,
    rockafellar_uryasev_cost,
)
from legged_firl.rl.losses import quantile_midpoints

ALPHAS = (0.05, 0.1, 0.3, 0.6, 1.0)


def gaussian_cvar(mu: float, sigma: float, alpha: float) -> float:
    """Lower-tail CVaR of N(mu, sigma²)."""
    if alpha == 1.0:
        return mu
    return mu - sigma * stats.norm.pdf(stats.norm.ppf(alpha)) / alpha


def exponential_cvar(rate: float, alpha: float) -> float:
    """Lower-tail CVaR of Exp(rate): (1/α)∫₀^α −ln(1−u)/rate du."""
    if alpha == 1.0:
        return 1.0 / rate
    return (1.0 + (1.0 - alpha) * math.log(1.0 - alpha) / alpha) / rate


DISCRETE_VALUES = torch.tensor([0.0, 1.0, 5.0])
DISCRETE_PROBS = torch.tensor([0.2, 0.3, 0.5])


def discrete_cvar(alpha: float) -> float:
    """(1/α)·∫₀^α q(u) du for the law {0: 0.2, 1: 0.3, 5: 0.5}."""
    total, left, mass = 0.0, alpha, 0.0
    for value, prob in zip(DISCRETE_VALUES.tolist(), DISCRETE_PROBS.tolist()):
        take = min(prob, left)
        total += take * value
        left -= take
        mass += take
    return total / alpha


def discrete_quantiles(taus: torch.Tensor) -> torch.Tensor:
    cdf = torch.cumsum(DISCRETE_PROBS, 0)
    return DISCRETE_VALUES[torch.searchsorted(cdf, taus)]


@pytest.mark.parametrize("alpha", ALPHAS)
def test_gaussian_from_exact_quantiles_converges_and_bias_is_upward(alpha: float) -> None:
    fine = torch.from_numpy(stats.norm.ppf(quantile_midpoints(4000).double().numpy())).float()[None]  # [1, 4000]
    assert cvar_from_quantiles(fine, alpha).item() == pytest.approx(gaussian_cvar(0.0, 1.0, alpha), abs=2e-3)
    coarse = torch.from_numpy(stats.norm.ppf(quantile_midpoints(50).double().numpy())).float()[None]  # [1, 50]
    estimate = cvar_from_quantiles(coarse, alpha).item()
    exact = gaussian_cvar(0.0, 1.0, alpha)
    assert estimate >= exact - 1e-6  # the documented direction of the midpoint bias
    assert estimate - exact <= 0.12  # at α = 0.05, ⌈2.5⌉ = 3 atoms: level 0.06 plus the midpoint error


def test_documented_gaussian_number() -> None:
    coarse = torch.from_numpy(stats.norm.ppf(quantile_midpoints(50).double().numpy())).float()[None]
    assert cvar_from_quantiles(coarse, 0.1).item() == pytest.approx(-1.734, abs=1e-3)


@pytest.mark.parametrize("alpha", ALPHAS)
def test_gaussian_and_exponential_from_samples(alpha: float) -> None:
    gen = torch.Generator().manual_seed(1)
    normal = 2.0 + 3.0 * torch.randn(1, 200_000, generator=gen)
    assert cvar_from_quantiles(normal, alpha).item() == pytest.approx(gaussian_cvar(2.0, 3.0, alpha), abs=0.06)
    expo = torch.empty(1, 200_000).exponential_(2.0, generator=gen)
    assert cvar_from_quantiles(expo, alpha).item() == pytest.approx(exponential_cvar(2.0, alpha), abs=0.01)


@pytest.mark.parametrize("alpha", (0.1, 0.3, 0.6, 1.0))
def test_discrete_exact_from_quantiles(alpha: float) -> None:
    atoms = discrete_quantiles(quantile_midpoints(50))[None]  # [1, 50]; αK integral → exact
    assert cvar_from_quantiles(atoms, alpha).item() == pytest.approx(discrete_cvar(alpha), abs=1e-5)


def test_alpha_one_is_the_mean_and_per_row_alpha_matches_scalar() -> None:
    q = torch.randn(7, 50)
    assert torch.allclose(cvar_from_quantiles(q, 1.0), q.mean(dim=1), atol=1e-6)
    alphas = torch.tensor([0.02, 0.1, 0.25, 0.5, 0.77, 0.9, 1.0])
    per_row = cvar_from_quantiles(q, alphas[:, None])
    expected = torch.stack([cvar_from_quantiles(q[i : i + 1], float(a))[0] for i, a in enumerate(alphas)])
    assert torch.allclose(per_row, expected, atol=1e-6)


def test_crossing_quantiles_are_sorted_first() -> None:
    assert cvar_from_quantiles(torch.tensor([[5.0, 0.0, 1.0, 2.0]]), 0.25).item() == 0.0


@pytest.mark.slow
@pytest.mark.parametrize("alpha", ALPHAS)
def test_rockafellar_uryasev_maximum_is_cvar(alpha: float) -> None:
    gen = torch.Generator().manual_seed(2)
    samples = torch.randn(1, 100_000, generator=gen)  # [1, M]
    grid = torch.linspace(-4.0, 6.0, 4001)  # VaR_1 is the sample maximum
    objective = torch.stack([rockafellar_uryasev(samples, nu.reshape(1), alpha)[0] for nu in grid])
    best = objective.max().item()
    assert best == pytest.approx(gaussian_cvar(0.0, 1.0, alpha), abs=0.03)
    # At the empirical VaR it equals the sample CVaR; elsewhere it is lower (conservative bias).
    var = torch.quantile(samples[0], alpha)
    at_var = rockafellar_uryasev(samples, var.reshape(1), alpha).item()
    assert at_var == pytest.approx(cvar_from_quantiles(samples, alpha).item(), abs=1e-3)
    assert rockafellar_uryasev(samples, (var - 0.5).reshape(1), alpha).item() < at_var


@pytest.mark.parametrize("alpha", (0.1, 0.5))
def test_rockafellar_uryasev_cost_form_is_the_mirror(alpha: float) -> None:
    costs = torch.rand(3, 1000)
    nu = torch.rand(3)
    assert torch.allclose(rockafellar_uryasev_cost(costs, nu, alpha), -rockafellar_uryasev(-costs, -nu, alpha))
    grid = torch.linspace(0.0, 1.0, 1001)
    best = min(rockafellar_uryasev_cost(costs[:1], g.reshape(1), alpha).item() for g in grid)
    assert best == pytest.approx(cvar_of_costs(costs[0], alpha).item(), abs=2e-3)


def test_batch_estimator_mixes_states() -> None:
    # Two states with deterministic next values 0 and 10: the true per-state CVaRs are 0 and 10,
    # eq. 10 taken literally gives every state the batch's lower tail, 0.
    values = torch.tensor([0.0, 0.0, 10.0, 10.0])
    assert batch_cvar(values, 0.5).item() == 0.0
    assert batch_cvar(values, 1.0).item() == 5.0
    per_row = batch_cvar(values, torch.tensor([0.5, 0.5, 0.5, 1.0]))
    assert per_row.tolist() == [0.0, 0.0, 0.0, 5.0]


def test_cost_cvar_is_upper_tail() -> None:
    costs = torch.arange(1.0, 11.0)  # 1..10
    assert cvar_of_costs(costs, 0.1).item() == 10.0
    assert cvar_of_costs(costs, 0.3).item() == pytest.approx(9.0)


@pytest.mark.parametrize("bad", (0.0, -0.1, 1.5, float("nan"), True, "0.1"))
def test_bad_alpha_raises_config_error(bad: object) -> None:
    with pytest.raises(ConfigError, match="must be in \\(0, 1\\]"):
        check_alpha(bad)  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        cvar_from_quantiles(torch.zeros(1, 4), bad)  # type: ignore[arg-type]


@settings(max_examples=40, deadline=None)
@given(
    values=st.lists(st.floats(-100, 100, allow_nan=False), min_size=2, max_size=60),
    a=st.floats(0.01, 1.0),
    b=st.floats(0.01, 1.0),
    shift=st.floats(-10, 10),
    scale=st.floats(0.1, 10),
)
def test_quantile_cvar_properties(values: list[float], a: float, b: float, shift: float, scale: float) -> None:
    q = torch.tensor([values], dtype=torch.float64)
    lo, hi = min(a, b), max(a, b)
    # Monotone in α, bounded by min and mean, translation-equivariant and positively homogeneous.
    assert cvar_from_quantiles(q, lo).item() <= cvar_from_quantiles(q, hi).item() + 1e-9
    assert q.min().item() - 1e-9 <= cvar_from_quantiles(q, lo).item() <= q.mean().item() + 1e-9
    moved = cvar_from_quantiles(scale * q + shift, lo).item()
    assert moved == pytest.approx(scale * cvar_from_quantiles(q, lo).item() + shift, abs=1e-6)
