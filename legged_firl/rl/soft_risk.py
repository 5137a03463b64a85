"""Soft risk: the CVaR level of the objective moves from 1 to the target over the first part of the run.

Greenberg, Chow, Ghavamzadeh & Mannor, "Efficient Risk-Averse Reinforcement Learning" (NeurIPS 2022,
§4, "soft risk scheduling"): a CVaR policy gradient that starts at its target α only ever looks at the
worst α of the episodes, and while a rare success lies outside that tail the gradient is blind to it
("blindness to success"); it can then settle on the safest way to fail. Starting risk-neutral and
tightening the level lets the policy find the successes first and then make them safe:

    α_k = 1 − (1 − α)·clip((s_k − δ·S) / ((ν − δ)·S), 0, 1)

with ``s_k`` the env steps collected before iteration ``k``, ``S`` those of the whole planned run,
``ν = soft_risk_fraction`` (the paper's 0.8; 0 switches the schedule off) and ``δ = soft_risk_delay``
(default 0, the paper's schedule): the share of the run held risk-neutral (α = 1) before the level
starts to move, so that a method whose objective ignores episodes above its α-quantile (return
capping caps exactly those) sees the first arrivals before it becomes risk-averse. It reuses the step counter
and the planned length of β_KL's anneal (:class:`~legged_firl.rl.stepwise_ppo.StepwisePPO`): the
counter is in the checkpoint and the plan is re-made by ``FirlRunner.learn``, so a resumed run has
the same α at every iteration as one that never stopped. Under a bare rsl-rl runner nobody tells the
algorithm the run's length and α is the target from the first iteration.
"""

from __future__ import annotations

from legged_firl.errors import ConfigError
from legged_firl.rl.stepwise_ppo import StepwisePPO

DEFAULT_SOFT_RISK_FRACTION = 0.8
"""ν of Greenberg et al. (2022): α reaches the target after 80 % of the planned run."""


def soft_risk_alpha(target: float, env_steps: float, anneal_steps: float, delay_steps: float = 0.0) -> float:
    """``1 − (1 − target)·clip((env_steps − delay_steps)/(anneal_steps − delay_steps), 0, 1)``: exactly 1
    up to ``delay_steps``, exactly ``target`` at and after ``anneal_steps``; ``anneal_steps <= 0`` is no
    schedule (``target`` throughout)."""
    if anneal_steps <= 0.0 or env_steps >= anneal_steps:
        return target
    if env_steps <= delay_steps:
        return 1.0
    return 1.0 - (1.0 - target) * ((env_steps - delay_steps) / (anneal_steps - delay_steps))


class SoftRiskMixin(StepwisePPO):
    """The α an algorithm's objective uses this iteration (:attr:`current_alpha`), on :func:`soft_risk_alpha`.

    Put it first in the bases, set :attr:`alpha` (the target) and call :meth:`_init_soft_risk` in
    ``__init__``; the algorithm reads :attr:`current_alpha` (or :meth:`scheduled_alpha` for per-env
    levels) and :meth:`_apply_alpha` hands a new level to parts that keep their own copy (a critic).
    The α used by an iteration is logged as ``Loss/alpha``.
    """

    alpha: float
    """Target risk level α ∈ (0, 1] of the CVaR objective."""

    soft_risk_fraction: float
    """ν: fraction of the planned run over which α moves from 1 to :attr:`alpha` (0: off)."""

    current_alpha: float
    """The α of the coming rollout and update."""

    soft_risk_delay: float
    """δ: fraction of the planned run held at α = 1 before the level moves (0: the paper's schedule)."""

    def _init_soft_risk(self, soft_risk_fraction: float, soft_risk_delay: float = 0.0) -> None:
        """Validate ν and δ and set the first iteration's α (the target until a plan is told)."""
        if not 0.0 <= soft_risk_fraction <= 1.0:
            raise ConfigError(f"algo.soft_risk_fraction={soft_risk_fraction} is not allowed; must be in [0, 1]")
        if not 0.0 <= soft_risk_delay < max(soft_risk_fraction, 1e-12):
            raise ConfigError(
                f"algo.soft_risk_delay={soft_risk_delay} is not allowed; must be in [0, algo.soft_risk_fraction"
                f"={soft_risk_fraction})"
            )
        self.soft_risk_fraction = float(soft_risk_fraction)
        self.soft_risk_delay = float(soft_risk_delay)
        self._refresh_alpha()

    def scheduled_alpha(self, target: float) -> float:
        """``target`` moved along the schedule to the current iteration (``target`` when no plan is known)."""
        if self.planned_env_steps is None:
            return target
        planned = self.planned_env_steps
        return soft_risk_alpha(
            target, self.env_steps, self.soft_risk_fraction * planned, self.soft_risk_delay * planned
        )

    def _apply_alpha(self, alpha: float) -> None:
        """Hand a new :attr:`current_alpha` to whatever keeps its own copy (nothing here)."""

    def _refresh_alpha(self) -> None:
        self.current_alpha = self.scheduled_alpha(self.alpha)
        self._apply_alpha(self.current_alpha)

    def plan_iterations(self, total_iterations: int) -> None:
        """Tell the schedules the run's length, then recompute α for the coming iteration."""
        super().plan_iterations(total_iterations)
        self._refresh_alpha()

    def update(self) -> dict[str, float]:
        """The update at this iteration's α; then α for the next iteration (logged: the one used)."""
        used = self.current_alpha
        loss_dict = super().update()
        self._refresh_alpha()
        loss_dict["alpha"] = used
        return loss_dict

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        """The base load (which restores the step counter), then α at the restored step."""
        load_iteration = super().load(loaded_dict, load_cfg, strict)
        self._refresh_alpha()
        return load_iteration
