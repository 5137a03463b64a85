"""Run parameters of the theory check and their validation (no heavy imports, so a CLI fails fast)."""

from __future__ import annotations

import math

from legged_firl.errors import InputError
from legged_firl.ranges import check_seed

DEFAULT_SLIP_PROB = 0.05
"""Probability that a move slips downhill; CVaR levels must exceed it (see ``validate_run_args``)."""


def validate_run_args(gamma: float, alpha: float, slip_prob: float = DEFAULT_SLIP_PROB, seed: int = 0) -> None:
    """Raise ``InputError`` unless 0 < gamma < 1, slip_prob < alpha <= 1 and ``seed`` is a NumPy seed.

    At or below the slip probability the worst-alpha tail of an uphill move holds only slips, which
    never gain height, so uphill goals are unreachable under the risk measure (d = inf).
    """
    if not (isinstance(gamma, float) and math.isfinite(gamma) and 0.0 < gamma < 1.0):
        raise InputError(f"--gamma {gamma!r} is not allowed; must be in (0, 1) for the contraction check")
    if not (isinstance(alpha, float) and math.isfinite(alpha) and slip_prob < alpha <= 1.0):
        raise InputError(
            f"--alpha {alpha!r} is not allowed; must be in ({slip_prob:g}, 1]: at or below the slip probability "
            "the worst-alpha tail holds only slips and uphill goals become unreachable (d = inf)"
        )
    check_seed("--seed", seed)
