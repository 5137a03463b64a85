"""The Finsler metric F(x, v) of eq. 4: the part of the cost that Def. 3.1 is about."""

from __future__ import annotations

from torch import Tensor

from legged_firl.cost import terms
from legged_firl.cost.config import CostConfig
from legged_firl.cost.inputs import CostInputs


def energy(cfg: CostConfig, v: Tensor) -> Tensor:
    """The energy term in the form ``cfg.energy_form`` selects (unweighted). [N]"""
    if cfg.energy_form == "squared_speed":
        return terms.energy_squared_speed(v)
    return terms.energy_sqrt_quadratic(v, cfg.metric_diag)


def finsler_metric(cfg: CostConfig, inp: CostInputs, v: Tensor) -> Tensor:
    """F(x, v) = w_e energy + w_d drift + w_f lateral at the states in ``inp`` for velocities ``v`` [N, 3]. [N]

    ``inp.v_world`` is ignored so property tests and the tabular theory check can probe any v at a
    fixed x. With ``energy_form="sqrt_quadratic"`` and w_e > 0 this is a Finsler metric: positive
    for v != 0, 1-homogeneous, subadditive, asymmetric on a slope. With ``squared_speed`` it is not.
    """
    return (
        cfg.w_energy * energy(cfg, v)
        + cfg.w_drift * terms.uphill_drift(v, inp.uphill_dir, inp.slope_rad, cfg.eta)
        + cfg.w_lateral * terms.lateral_friction(cfg, v, inp)
    )
