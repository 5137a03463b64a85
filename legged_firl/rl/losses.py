"""Loss terms and return targets shared by our rsl-rl algorithms (pure tensor functions).

Rollout tensors follow rsl-rl's storage layout: time first, ``[T, N, ...]`` with ``T`` steps per
env and ``N`` envs; ``dones[t] = 1`` when the episode ended at step ``t`` (termination or time-out).
"""

from __future__ import annotations

import torch

DEFAULT_CRITIC_LAMBDA = 0.95
"""λ of a distributional critic's TD(λ) atom targets: GAE's λ, as PPO's scalar critic learns GAE-λ
returns (0 is the paper's one-step target)."""


def quantile_midpoints(num_quantiles: int, device: torch.device | str = "cpu") -> torch.Tensor:
    """Quantile levels ``τ_i = (2i − 1)/2N``, ``i = 1..N`` (N = 50 gives 0.01, 0.03, ..., 0.99). Shape ``[N]``."""
    return (2.0 * torch.arange(1, num_quantiles + 1, device=device, dtype=torch.float32) - 1.0) / (2.0 * num_quantiles)


QUANTILE_LOSS_CHUNK_ELEMENTS = 2**19
"""On the CPU the pairwise ``[B, K, K']`` differences are formed this many elements at a time (about
2 MB of float32, so a chunk stays in cache; with the analytic gradient, loss and gradient take a
quarter of autograd's time at B = 3072, K = 50 on a 2-core Xeon). On a GPU the whole batch is one
chunk: there the extra kernel launches would cost more."""


def quantile_huber_loss(
    quantiles: torch.Tensor, targets: torch.Tensor, taus: torch.Tensor, kappa: float = 1.0
) -> torch.Tensor:
    """QR-DQN quantile Huber loss (Dabney et al. 2018), averaged over the batch.

    ``quantiles`` ``[B, K]`` are the predictions θ_i at levels ``taus`` ``[K]``; ``targets`` ``[B, K']``
    are target atoms (treated as constants). For every pair (i, j) with ``u = T_j − θ_i``:
    ``ρ_τ(u) = |τ_i − 1[u < 0]| · H_κ(u)/κ`` with the Huber function ``H_κ``; the loss sums over ``i``
    and averages over ``j`` and the batch, as in QR-DQN.

    The gradient with respect to ``quantiles`` is formed with the loss, in the same pass over the
    pairs (:class:`_QuantileHuber`), instead of by autograd through the ``[B, K, K']`` graph: the
    critic update of FiRL / qr_ac spent most of its time in that backward pass.
    """
    return _QuantileHuber.apply(quantiles, targets.detach(), taus.detach(), float(kappa))


class _QuantileHuber(torch.autograd.Function):
    """:func:`quantile_huber_loss` with its analytic gradient ``∂/∂θ_i = −(1/(κK'B))·Σ_j w_ij·clip(u_ij, ±κ)``."""

    @staticmethod
    def forward(ctx, quantiles: torch.Tensor, targets: torch.Tensor, taus: torch.Tensor, kappa: float) -> torch.Tensor:  # type: ignore[override]
        """The loss (a scalar); the gradient per atom ``[B, K]`` is kept for :meth:`backward`."""
        num_rows, num_atoms = quantiles.shape
        num_targets = targets.shape[1]
        quantiles, targets = quantiles.detach(), targets.to(quantiles.dtype)
        above = taus.to(quantiles.dtype)[None, :, None]  # [1, K, 1]: weight of a target above θ_i
        below = 1.0 - above  # weight of a target below θ_i
        pairs_per_row = num_atoms * num_targets
        chunk = num_rows if quantiles.is_cuda else max(1, QUANTILE_LOSS_CHUNK_ELEMENTS // pairs_per_row)
        grad = torch.empty_like(quantiles)  # [B, K]
        total = quantiles.new_zeros(())
        for start in range(0, num_rows, chunk):
            rows = slice(start, start + chunk)
            u = targets[rows, None, :] - quantiles[rows, :, None]  # [b, K, K']
            clipped = u.clamp(-kappa, kappa)  # H'_κ(u)
            weighted_clip = torch.where(u < 0, below, above) * clipped
            grad[rows] = weighted_clip.sum(dim=2)
            # H_κ(u) = c·(u − c/2) with c = clip(u, ±κ): ½u² inside, κ(|u| − κ/2) outside.
            total = total + (weighted_clip * (u - 0.5 * clipped)).sum()
        scale = 1.0 / (kappa * num_targets * num_rows)
        ctx.save_for_backward(grad.mul_(-scale))
        return total * scale

    @staticmethod
    def backward(ctx, grad_output: torch.Tensor) -> tuple[torch.Tensor, None, None, None]:  # type: ignore[override]
        """Chain rule with the gradient stored by :meth:`forward`; targets, levels and κ get none."""
        (grad,) = ctx.saved_tensors
        return grad_output * grad, None, None, None


def lambda_returns(
    rewards: torch.Tensor, next_values: torch.Tensor, dones: torch.Tensor, gamma: float, lam: float
) -> torch.Tensor:
    """TD(λ) returns ``G_t = r_t + γ(1 − d_t)·((1 − λ)·V_{t+1} + λ·G_{t+1})``, bootstrapped at the end.

    ``rewards`` ``[T, N, 1]`` or ``[T, N, K]``, ``next_values`` ``[T, N, K]`` (the value or the K
    quantile atoms of ``x_{t+1}``; row ``T-1`` is the last observation's), ``dones`` ``[T, N, 1]``.
    ``G − V`` with a scalar value is exactly rsl-rl's GAE(λ) advantage, so this one recursion gives
    both PPO's advantages and (per atom) the distributional λ-returns. Per atom the recursion mixes
    quantile functions (comonotone), which is the standard cheap approximation of the λ-mixture of
    distributions; at ``λ = 0`` it is the exact one-step target ``r + γ(1 − d)·z(x')``.
    """
    not_done = 1.0 - dones.float()  # [T, N, 1]
    returns = torch.empty_like(next_values + rewards)  # [T, N, K]
    following = next_values[-1]  # [N, K]: G_T := V_T so that G_{T-1} is the plain one-step target
    for step in reversed(range(rewards.shape[0])):
        mixed = (1.0 - lam) * next_values[step] + lam * following
        returns[step] = rewards[step] + gamma * not_done[step] * mixed
        following = returns[step]
    return returns


def quantile_rewards(
    rewards: torch.Tensor,
    values: torch.Tensor,
    quantiles: torch.Tensor,
    time_outs: torch.Tensor,
    gamma: float,
) -> torch.Tensor:
    """Per-atom rewards with rsl-rl's time-out bootstrap moved from the scalar value to the atoms.

    rsl-rl's ``process_env_step`` adds ``γ·V_α(x_t)`` to the stored reward on time-outs, because the
    true last state before the reset is not returned by a ``VecEnv``. For the distributional target
    we replace that scalar by the atoms of the same state: ``r + γ·z_j(x_t)``. Why the current
    state: ``x_{t+1}`` before the reset is lost, ``x_t`` is one control step away (the same
    approximation rsl-rl makes), and since CVaR is translation-equivariant and positively
    homogeneous, ``CVaR_α(r + γ z(x_t)) = r + γ V_α(x_t)`` for the quantile estimator, so the atom
    bootstrap and the scalar one that GAE sees agree.

    ``rewards`` ``[T, N, 1]`` as stored by rsl-rl (bootstrap included), ``values`` ``[T, N, 1]``
    (the ``V_α`` that was added), ``quantiles`` ``[T, N, K]`` of ``x_t``, ``time_outs`` ``[T, N, 1]``.
    Returns ``[T, N, K]``.
    """
    return rewards + gamma * time_outs.float() * (quantiles - values)


def normalize_advantages(advantages: torch.Tensor) -> torch.Tensor:
    """Zero-mean, unit-std advantages over the whole batch (rsl-rl's convention, 1e-8 guard)."""
    return (advantages - advantages.mean()) / (advantages.std() + 1e-8)


def kl_coef(env_steps: float, start: float, anneal_steps: float) -> float:
    """β_KL annealed linearly from ``start`` to 0 over ``anneal_steps`` env steps (App. D, M), then 0."""
    if anneal_steps <= 0:
        return 0.0
    return start * max(0.0, 1.0 - env_steps / anneal_steps)


def clipped_surrogate(
    log_prob: torch.Tensor, old_log_prob: torch.Tensor, advantages: torch.Tensor, clip: float
) -> torch.Tensor:
    """PPO's clipped surrogate loss (to minimise): ``−E[min(ρA, clip(ρ, 1±ε)A)]``. Inputs ``[B]`` or ``[B, 1]``."""
    ratio = torch.exp(log_prob.reshape(-1) - old_log_prob.reshape(-1))  # [B]
    advantages = advantages.reshape(-1)  # [B]
    clipped = torch.clamp(ratio, 1.0 - clip, 1.0 + clip)
    return torch.max(-advantages * ratio, -advantages * clipped).mean()


def clipped_value_loss(
    values: torch.Tensor, old_values: torch.Tensor, returns: torch.Tensor, clip: float, use_clipping: bool
) -> torch.Tensor:
    """rsl-rl's squared value loss, optionally clipped around the rollout's values. Inputs ``[B, 1]``."""
    if not use_clipping:
        return (returns - values).pow(2).mean()
    value_clipped = old_values + (values - old_values).clamp(-clip, clip)
    return torch.max((values - returns).pow(2), (value_clipped - returns).pow(2)).mean()
