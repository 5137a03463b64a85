"""Step costs: the Finsler metric (eq. 1-4), the ANF cost (eq. 9) and the isotropic baseline."""

from legged_firl.cost.anf import anf_cost
from legged_firl.cost.config import COST_KINDS, ENERGY_FORMS, CostConfig
from legged_firl.cost.finsler import finsler_metric
from legged_firl.cost.inputs import CostInputs
from legged_firl.cost.step import TERM_NAMES, step_cost
from legged_firl.cost.terms import beta

__all__ = [
    "COST_KINDS",
    "ENERGY_FORMS",
    "TERM_NAMES",
    "CostConfig",
    "CostInputs",
    "anf_cost",
    "beta",
    "finsler_metric",
    "step_cost",
]
