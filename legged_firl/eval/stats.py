"""Exact small-sample tests for comparing methods over seeds (``scripts/study.py test``).

A study has a handful of seeds per method, so large-sample approximations are out of place:
both tests here are exact under their null hypothesis.

- :func:`mann_whitney` — the Mann–Whitney U test on two samples, with its exact permutation
  distribution (every split of the pooled values into groups of the two sizes equally likely),
  ties given mid-ranks. The null distribution is counted by dynamic programming over the
  doubled mid-ranks, so it is exact with ties and fast for any study's size.
- :func:`fisher_exact` — Fisher's exact test on a 2×2 table (how many runs of each group pass a
  condition), from the hypergeometric distribution.
- :func:`holm` — Holm's step-down adjustment of a family of p-values (several primary hypotheses
  tested at one family-wise level).

``alternative="greater"`` tests whether group A tends to be larger (for Fisher: passes more
often); ``"less"`` the opposite; ``"two-sided"`` doubles the smaller tail (capped at 1).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from legged_firl.errors import InputError

ALTERNATIVES: tuple[str, ...] = ("greater", "less", "two-sided")
"""Allowed ``alternative`` values."""


@dataclass(frozen=True)
class ExactResult:
    """A test's statistic and exact p-value."""

    statistic: float
    """Mann–Whitney: U of group A (pairs with A above B, ties counted ½); Fisher: A's passing count."""
    p_value: float
    """Exact p-value for the chosen alternative."""
    alternative: str
    """``greater``, ``less`` or ``two-sided``."""


def _check_alternative(alternative: str) -> None:
    if alternative not in ALTERNATIVES:
        raise InputError(f"alternative {alternative!r} is not allowed; allowed: {', '.join(ALTERNATIVES)}")


def _tails(lower: float, upper: float, alternative: str) -> float:
    """p-value from P(T ≤ t) and P(T ≥ t) for the alternative."""
    if alternative == "greater":
        return min(1.0, upper)
    if alternative == "less":
        return min(1.0, lower)
    return min(1.0, 2.0 * min(lower, upper))


def mid_ranks(values: Sequence[float]) -> np.ndarray:
    """Ranks 1..n of ``values``, tied values sharing the mean of their ranks."""
    data = np.asarray(values, dtype=float)  # [n]
    order = np.argsort(data, kind="stable")
    ranks = np.empty(len(data))  # [n]
    position = 0
    while position < len(data):
        end = position
        while end + 1 < len(data) and data[order[end + 1]] == data[order[position]]:
            end += 1
        ranks[order[position : end + 1]] = (position + end) / 2.0 + 1.0
        position = end + 1
    return ranks


def mann_whitney(a: Sequence[float], b: Sequence[float], alternative: str = "greater") -> ExactResult:
    """Exact Mann–Whitney U test of samples ``a`` and ``b`` (each non-empty)."""
    _check_alternative(alternative)
    if not a or not b:
        raise InputError(f"Mann–Whitney needs both samples non-empty; got {len(a)} and {len(b)} values")
    values = [*a, *b]
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"Mann–Whitney needs finite values; got {values}")
    n_a = len(a)
    doubled = np.rint(2.0 * mid_ranks(values)).astype(int)  # [n]; mid-ranks are halves
    # counts[k, s]: the number of k-element subsets of the items seen so far whose doubled ranks sum to s.
    total = int(doubled.sum())
    counts = np.zeros((n_a + 1, total + 1))  # [n_a + 1, total + 1]
    counts[0, 0] = 1.0
    for rank in doubled:
        counts[1:, rank:] += counts[:-1, : total + 1 - rank].copy()
    distribution = counts[n_a] / counts[n_a].sum()  # [total + 1]: P(doubled rank sum of A = s)
    observed = int(doubled[:n_a].sum())
    lower, upper = float(distribution[: observed + 1].sum()), float(distribution[observed:].sum())
    u_statistic = observed / 2.0 - n_a * (n_a + 1) / 2.0
    return ExactResult(u_statistic, _tails(lower, upper, alternative), alternative)


def fisher_exact(passed_a: int, n_a: int, passed_b: int, n_b: int, alternative: str = "greater") -> ExactResult:
    """Fisher's exact test: ``passed_a`` of ``n_a`` runs of A pass, ``passed_b`` of ``n_b`` of B."""
    _check_alternative(alternative)
    for passed, n, name in ((passed_a, n_a, "A"), (passed_b, n_b, "B")):
        if n < 1 or not 0 <= passed <= n:
            raise InputError(
                f"Fisher's test: group {name} has {passed} passing of {n}; allowed: 0 ≤ passing ≤ n, n ≥ 1"
            )
    passing, n = passed_a + passed_b, n_a + n_b
    # P(A's passing count = k) when the passing runs fall on the groups at random.
    low, high = max(0, passing - n_b), min(passing, n_a)
    probability = {
        k: math.comb(n_a, k) * math.comb(n_b, passing - k) / math.comb(n, passing) for k in range(low, high + 1)
    }
    lower = sum(p for k, p in probability.items() if k <= passed_a)
    upper = sum(p for k, p in probability.items() if k >= passed_a)
    return ExactResult(float(passed_a), _tails(lower, upper, alternative), alternative)


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm-adjusted p-values, in the order given: the k-th smallest of m is multiplied by m − k + 1,
    made non-decreasing in that order and capped at 1. Rejecting where the adjusted p is below α keeps
    the family-wise error rate at α (Holm, 1979)."""
    values = [float(p) for p in p_values]
    if any(not 0.0 <= p <= 1.0 for p in values):
        raise InputError(f"Holm's adjustment: p-values {values}; allowed: each in [0, 1]")
    m = len(values)
    adjusted = [0.0] * m
    running = 0.0
    for k, i in enumerate(sorted(range(m), key=lambda j: values[j])):
        running = max(running, min(1.0, (m - k) * values[i]))
        adjusted[i] = running
    return adjusted
