"""Exact CVaR of a discrete cost distribution (worst alpha probability mass, fractional atom included)."""

from __future__ import annotations

import numpy as np


def discrete_cvar(values: np.ndarray, probs: np.ndarray, alpha: float) -> np.ndarray:
    """CVaR_alpha over the last axis: the mean of the highest-cost alpha mass. [..., K] -> [...]

    Uses Rockafellar-Uryasev, CVaR_alpha(Z) = min_t t + E[(Z - t)_+] / alpha, whose minimum over t
    is attained at an atom of Z (the VaR), so minimising over the K atom values is exact and
    splits the atom that straddles alpha. For small K the K x K pairwise form is about 3x faster
    than sorting. alpha = 1 gives the expectation, alpha -> 0 the worst atom with positive mass.
    ``probs`` broadcasts against ``values`` and sums to 1 over the last axis.
    """
    p = np.broadcast_to(probs, values.shape)  # [..., K]
    excess = np.maximum(values[..., None, :] - values[..., :, None], 0.0)  # [..., t=K, K]: (z_k - t_j)_+
    tail = np.einsum("...jk,...k->...j", excess, p)  # [..., K]
    return (values + tail / alpha).min(axis=-1)
