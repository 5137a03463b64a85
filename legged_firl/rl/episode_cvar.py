"""Episode-level CVaR policy gradient: Rockafellar–Uryasev with the budget carried along the episode.

The objective is ``CVaR_α`` of the discounted episode return ``R = Σ_t γ^t r_t`` given the start
state (lower tail: returns are rewards). By Rockafellar–Uryasev,
``CVaR_α(R) = max_ν ν + E[min(R − ν, 0)]/α``, and at the maximiser ``ν* = VaR_α(R)`` the envelope
theorem gives ``∇_θ CVaR_α = (1/α)·∇_θ E[min(R − ν*, 0)]`` with ``ν*`` held fixed: this is the
CVaR policy gradient of Tamar, Glassner & Mannor (2015, "Optimizing the CVaR via sampling"),
whose likelihood-ratio estimator weights whole trajectories by ``min(R − ν, 0)``. To give it
per-step credit without waiting for whole episodes (they span many rollouts), we use the
augmented-state form of Bäuerle & Ott (2011) / Chow & Ghavamzadeh (2014): with the past return
``P_t = Σ_{k<t} γ^k r_k`` and the budget ``c_t = (ν − P_t)/γ^t``, the objective's share that
step ``t`` can still change is ``γ^t·E[min(G_t − c_t, 0)]`` (``G_t`` the return from ``t``), and the
budget follows ``c_{t+1} = (c_t − r_t)/γ``. The policy does not observe ``c_t``; the estimator is
still the gradient of the (budget-free) policy's CVaR, because the budget only enters the weights.

What is computed per transition (:func:`episode_cvar_advantages`):

- ``ν`` per episode, fixed when it starts: the critic's ``VaR_α`` of the start state (the
  ``⌈αK⌉``-th smallest quantile atom, or the VaR head ``ν(x_0)`` of the Rockafellar–Uryasev
  critic), i.e. ``ν* = VaR_α(R | x_0)`` as far as the critic is right.
- target ``U_t = (1/K)·Σ_j min(G_t^{(j)} − c_t, 0)`` with ``G_t^{(j)}`` the per-atom λ-returns of
  the rollout (sampled rewards, bootstrapped on the critic's atoms ``z_j``), and baseline
  ``b_t = (1/K)·Σ_j min(z_j(x_t) − c_t, 0)``; the advantage is ``U_t − b_t``.

Because the ``min`` is applied to each sampled return before averaging, a risky transition's bad
outcomes lower its advantage even when its mean is high, which GAE on ``V_α``
(``distorted_gae``) cannot do. Approximations: the ``γ^t`` weight of the exact gradient is
dropped (as PPO drops it); per-atom λ-returns mix quantile functions comonotonically (exact at
``λ = 0`` or when the rollout reaches the episode end); ``ν`` comes from the critic, not from
completed episodes; an episode already running when training (or a resume) starts gets its
budget from the VaR of the first state seen. ``α = 1`` rows get the plain risk-neutral advantage
``mean_j G_t^{(j)} − mean_j z_j(x_t)`` (the RU cap at ``ν = +∞``).
"""

from __future__ import annotations

import torch

from legged_firl.rl.cvar import Alpha, tail_count

BUDGET_LIMIT = 1e6
"""``|c_t|`` is clamped here: ``c_t`` grows like ``γ^{-t}``, and beyond any return scale the
``min`` is already constant (whole-tail or no-tail), so clamping changes nothing but avoids inf."""


def value_at_risk_from_quantiles(quantiles: torch.Tensor, alpha: Alpha) -> torch.Tensor:
    """Lower-tail ``VaR_α`` from ``K`` atoms ``[N, K]``: the ``⌈α·K⌉``-th smallest atom per row, ``[N]``.

    This is the upper edge of the atoms that :func:`~legged_firl.rl.cvar.cvar_from_quantiles`
    averages, so ``E[min(Z − VaR, 0)]/α + VaR`` over the atoms reproduces that CVaR exactly.
    """
    num_rows, num_atoms = quantiles.shape
    atoms = torch.sort(quantiles, dim=-1).values  # [N, K]
    if not isinstance(alpha, torch.Tensor):
        return atoms[:, tail_count(alpha, num_atoms) - 1]
    counts = tail_count(alpha.reshape(-1).to(quantiles).expand(num_rows), num_atoms)  # [N]
    assert isinstance(counts, torch.Tensor)  # a tensor α gives a tensor of counts
    return atoms.gather(-1, (counts - 1)[:, None])[:, 0]


class EpisodeBudget:
    """The per-env Rockafellar–Uryasev budget ``c_t``, carried from one rollout to the next."""

    budget: torch.Tensor
    """``[N]`` budget of each env's next step (valid where ``fresh`` is False)."""

    fresh: torch.Tensor
    """``[N]`` True where the next step starts a new episode (its budget is the start state's VaR)."""

    def __init__(self, num_envs: int, device: torch.device | str) -> None:
        """Every env starts fresh (its first state seen sets the budget)."""
        self.budget = torch.zeros(num_envs, device=device)
        self.fresh = torch.ones(num_envs, dtype=torch.bool, device=device)

    def roll(self, start_var: torch.Tensor, rewards: torch.Tensor, dones: torch.Tensor, gamma: float) -> torch.Tensor:
        """Budgets ``c_t`` ``[T, N]`` of a rollout; updates the carried state to the step after it.

        ``start_var`` ``[T, N]`` is the VaR of each step's state (used where an episode starts),
        ``rewards`` and ``dones`` ``[T, N, 1]`` as rsl-rl stores them.
        """
        budgets = torch.empty_like(start_var)  # [T, N]
        c, fresh = self.budget.clone(), self.fresh.clone()
        for step in range(start_var.shape[0]):
            c = torch.where(fresh, start_var[step], c)
            budgets[step] = c
            c = ((c - rewards[step, :, 0]) / gamma).clamp(-BUDGET_LIMIT, BUDGET_LIMIT)
            fresh = dones[step, :, 0].bool()
        self.budget.copy_(c)
        self.fresh.copy_(fresh)
        return budgets


def episode_cvar_advantages(
    atom_returns: torch.Tensor, atoms: torch.Tensor, budgets: torch.Tensor, risk_neutral: torch.Tensor | bool
) -> torch.Tensor:
    """Advantages ``U_t − b_t`` ``[T, N, 1]`` of the budgeted objective ``E[min(G_t − c_t, 0)]``.

    ``atom_returns`` ``[T, N, K]`` are the per-atom λ-returns ``G_t^{(j)}``, ``atoms`` ``[T, N, K]``
    the critic's atoms of ``x_t``, ``budgets`` ``[T, N]`` the ``c_t`` of :meth:`EpisodeBudget.roll`.
    ``risk_neutral`` (a bool, or ``[T, N, 1]``: rows with ``α = 1``) selects the uncapped advantage.
    """
    c = budgets[..., None]  # [T, N, 1]
    target = (atom_returns - c).clamp(max=0.0).mean(dim=-1, keepdim=True)  # [T, N, 1]
    baseline = (atoms - c).clamp(max=0.0).mean(dim=-1, keepdim=True)  # [T, N, 1]
    neutral = atom_returns.mean(dim=-1, keepdim=True) - atoms.mean(dim=-1, keepdim=True)  # [T, N, 1]
    if isinstance(risk_neutral, bool):
        return neutral if risk_neutral else target - baseline
    return torch.where(risk_neutral, neutral, target - baseline)
