"""The per-step cost the environment charges: the configured kind, split into named weighted terms."""

from __future__ import annotations

import torch
from torch import Tensor

from legged_firl.cost import terms
from legged_firl.cost.anf import anf_cost
from legged_firl.cost.config import CostConfig
from legged_firl.cost.finsler import energy
from legged_firl.cost.inputs import CostInputs

TERM_NAMES = ("energy", "drift", "lateral", "impact", "curvature")
"""Keys of the term dict ``step_cost`` returns, the same for every kind so logs line up."""


def step_cost(cfg: CostConfig, inp: CostInputs) -> tuple[Tensor, dict[str, Tensor]]:
    """Cost rate at ``inp.v_world``: total [N] and each weighted term [N] (zeros where a kind lacks a term).

    - ``finsler``: energy, drift, lateral (the metric) + impact + curvature.
    - ``anf``: "energy" = w1 ||v||, "drift" = w2 1[uphill] (eq. 9) + impact.
    - ``isotropic``: "energy" = w ||v|| + impact.
    """
    v = inp.v_world  # [N, 3]
    zero = torch.zeros_like(v[..., 0])  # [N]
    impact = cfg.w_impact * terms.impact(cfg, inp)
    if cfg.kind == "finsler":
        parts = {
            "energy": cfg.w_energy * energy(cfg, v),
            "drift": cfg.w_drift * terms.uphill_drift(v, inp.uphill_dir, inp.slope_rad, cfg.eta),
            "lateral": cfg.w_lateral * terms.lateral_friction(cfg, v, inp),
            "impact": impact,
            "curvature": cfg.w_curvature * terms.curvature(inp),
        }
    elif cfg.kind == "anf":
        speed_part, uphill_part = anf_cost(cfg, inp, v)
        parts = {"energy": speed_part, "drift": uphill_part, "lateral": zero, "impact": impact, "curvature": zero}
    else:  # "isotropic"; CostConfig.validate() has rejected anything else
        parts = {
            "energy": cfg.isotropic_w * terms.speed(v),
            "drift": zero,
            "lateral": zero,
            "impact": impact,
            "curvature": zero,
        }
    total = parts["energy"] + parts["drift"] + parts["lateral"] + parts["impact"] + parts["curvature"]
    return total, parts
