"""The Asymmetric Non-Finsler (ANF) cost of eq. 9, the geometric ablation's step penalty."""

from __future__ import annotations

import math

from torch import Tensor

from legged_firl.cost import terms
from legged_firl.cost.config import CostConfig
from legged_firl.cost.inputs import CostInputs


def anf_cost(cfg: CostConfig, inp: CostInputs, v: Tensor) -> tuple[Tensor, Tensor]:
    """C_ANF(x, v) = w1 ||v|| + w2 1[n . v > 0], returned as its two weighted parts ([N] speed, [N] uphill).

    "Uphill" needs a slope: the indicator is 0 where ``slope_rad`` is at most
    ``cfg.anf_min_slope_deg`` (estimator noise on flat ground is not a slope). The indicator does not scale with v, so C_ANF is not 1-homogeneous and not convex in v; its
    time integral along a path depends on how fast the path is walked, not only on its shape.
    """
    on_slope = (inp.slope_rad > math.radians(cfg.anf_min_slope_deg)).to(v.dtype)  # [N]
    return cfg.anf_w1 * terms.speed(v), cfg.anf_w2 * terms.uphill_indicator(v, inp.uphill_dir) * on_slope
