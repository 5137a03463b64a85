"""Configuration of the step cost: which cost (isotropic, Finsler, ANF), its form and its weights."""

from __future__ import annotations

from dataclasses import dataclass, field

from legged_firl.errors import ConfigError
from legged_firl.validation import check_number

COST_KINDS = ("isotropic", "finsler", "anf")
"""Allowed values of ``CostConfig.kind``."""

ENERGY_FORMS = ("sqrt_quadratic", "squared_speed")
"""Allowed values of ``CostConfig.energy_form``: the 1-homogeneous eq. 1 and the paper's eq. 11/12."""


@dataclass(kw_only=True)
class CostConfig:
    """Weights and shape of the per-step cost rate (cost per second; the env multiplies by dt).

    ``kind="finsler"`` is the paper's eq. 4 metric (energy + uphill drift + lateral) plus two state
    features outside the metric (impact, curvature). ``kind="anf"`` is eq. 9, ``kind="isotropic"``
    the symmetric baseline ``isotropic_w * ||v||``. Impact is added to every kind so baselines pay
    for the same contact spikes; curvature belongs to the Finsler cost only (App. J.1 (iii)).
    Setting a weight to 0 is how the Table 7 ablations are expressed (``w_drift=0`` or ``eta=0``
    is "beta = 0", ``w_energy=0`` is "without speed", ``w_curvature=0`` "without curvature").
    """

    kind: str = "finsler"
    """Which cost: one of ``COST_KINDS``."""
    energy_form: str = "sqrt_quadratic"
    """``sqrt_quadratic``: sqrt(v^T M v), 1-homogeneous (eq. 1, the Finsler one).
    ``squared_speed``: ||v||^2 as eq. 11/12 write it; NOT 1-homogeneous, so with it F is no Finsler metric."""
    w_energy: float = 1.0
    """w_e in eq. 4."""
    w_drift: float = 1.0
    """w_d in eq. 4 (uphill drift)."""
    w_lateral: float = 1.0
    """w_f in eq. 4 (lateral friction)."""
    w_impact: float = 0.2
    """Weight of the impact feature (max foot normal force / impact_scale_n). 0.2 makes a spike of
    ~1.5 body weights cost about what climbing a 20 deg ramp at 1 m/s adds (beta(20 deg) = 0.34),
    the calibration App. D.1 describes."""
    w_curvature: float = 0.1
    """Weight of |yaw rate| (rad/s): turning 90 deg costs ~0.16, a sixth of walking one metre."""
    eta: float = 1.0
    """Uphill scaling: beta(x) = eta * max(0, sin theta(x)) (App. J.2)."""
    lam: float = 0.5
    """lambda of eq. 3: a 1 m/s side-step costs half of a 1 m/s forward step in the energy term (App. M)."""
    metric_diag: list[float] = field(default_factory=lambda: [1.0, 1.0, 2.0])
    """Diagonal of M (world x, y, z) in eq. 1; heavier on vertical motion, which works against gravity."""
    friction_floor: float = 0.05
    """Lower bound on mu before the 1/mu scaling of the lateral term, so mu -> 0 cannot give inf."""
    support_threshold_m: float = 0.5
    """Support width below which lateral motion is raised by ``narrow_support_gain`` (a beam);
    0.5 m is about the stance width of ANYmal-C, so the gain applies where not all feet fit side by side."""
    narrow_support_gain: float = 4.0
    """Factor on the lateral term on narrow support: side-stepping on a beam costs 4x that on a platform."""
    impact_scale_n: float = 500.0
    """Force that maps to an impact feature of 1: about ANYmal-C's weight (52 kg * 9.81)."""
    anf_w1: float = 1.0
    """w1 of eq. 9 (speed)."""
    anf_w2: float = 1.0
    """w2 of eq. 9 (uphill indicator, cost per second while moving uphill); equal to w1 as FiRL's weights are."""
    isotropic_w: float = 1.0
    """Weight of the isotropic baseline w * ||v||."""
    anf_min_slope_deg: float = 2.0
    """ANF's uphill indicator fires only where the slope fed to the cost exceeds this: without it
    the estimator's ~0.3 deg noise on flat ground makes "uphill" true half the time (doubling ANF's
    cost at 0.5 m/s). Slopes below 2 deg are within what the estimator cannot resolve on a gait."""
    failure_cost: float = 50.0
    """M of Def. F.1: yardstick cost added to an episode that ends in a fall (play.py's ruler).
    50 is about twice the Finsler cost of a whole 20 s episode at 1 m/s up a 15 deg ramp
    (~1.41/s x 20 s = 28), so a fall always costs more than any episode that does not fall."""

    def validate(self) -> None:
        """Raise ``ConfigError`` naming the first bad value and what is allowed."""
        if self.kind not in COST_KINDS:
            raise ConfigError(f"cost.kind={self.kind!r} is not allowed; allowed: {', '.join(COST_KINDS)}")
        if self.energy_form not in ENERGY_FORMS:
            raise ConfigError(
                f"cost.energy_form={self.energy_form!r} is not allowed; allowed: {', '.join(ENERGY_FORMS)}"
            )
        non_negative = (
            "w_energy",
            "w_drift",
            "w_lateral",
            "w_impact",
            "w_curvature",
            "eta",
            "lam",
            "support_threshold_m",
            "anf_w1",
            "anf_w2",
            "isotropic_w",
            "anf_min_slope_deg",
            "failure_cost",
        )
        for name in non_negative:
            check_number(f"cost.{name}", getattr(self, name), lower=0.0, strict=False)
        for name in ("friction_floor", "impact_scale_n"):
            check_number(f"cost.{name}", getattr(self, name), lower=0.0, strict=True)
        check_number("cost.narrow_support_gain", self.narrow_support_gain, lower=1.0, strict=False)
        if len(self.metric_diag) != 3:
            raise ConfigError(
                f"cost.metric_diag={self.metric_diag!r} is not allowed; must be 3 numbers > 0 (world x, y, z)"
            )
        for i, value in enumerate(self.metric_diag):
            check_number(f"cost.metric_diag[{i}]", value, lower=0.0, strict=True)
