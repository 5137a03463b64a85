"""How far the quantile Huber loss's κ pulls the tail atoms in: a measurement on a known law.

``python -m legged_firl.rl.kappa_bias`` fits ``N = 50`` free atoms at ``τ_i = (2i − 1)/2N`` to
samples of ``Z ~ N(0, 3²)`` with :func:`~legged_firl.rl.losses.quantile_huber_loss` (Adam, the
same loss the critic uses) for several κ and prints the fitted τ = 0.01 atom, the true quantile
``3·Φ⁻¹(0.01) = −6.979``, and the CVaR_0.1 of the atoms (mean of the lowest 5) against that of
the true midpoint quantiles. Inside ``|u| < κ`` the loss is quadratic, so its minimiser is part
expectile: with a return spread of a few κ the tail atoms move toward the mean and the critic's
CVaR is too optimistic. The critic's default κ (:data:`DEFAULT_HUBER_KAPPA`) is chosen from it.
"""

from __future__ import annotations

import torch

from legged_firl.rl.losses import quantile_huber_loss, quantile_midpoints

DEFAULT_HUBER_KAPPA = 0.03
"""FiRL's κ, chosen from this measurement (``python -m legged_firl.rl.kappa_bias``, seed 0, 3000
Adam steps of 1024 samples; 7.5 min on the shared 2-core CPU machine)::

    N(0, 3^2), 50 atoms: true tau=0.01 quantile -6.979, CVaR_0.1 of true atoms -5.201
     kappa  atom tau=0.01    bias  CVaR_0.1    bias
       1.0         -6.508   0.471    -4.780   0.421
       0.3         -6.818   0.161    -5.062   0.140
       0.1         -6.913   0.066    -5.149   0.052
      0.03         -6.946   0.033    -5.180   0.021
      0.01         -6.956   0.023    -5.189   0.012

κ = 1 (QR-DQN's and the paper's value) leaves the τ = 0.01 atom 0.47 (0.16σ) too high and the
CVaR_0.1 0.42 too optimistic; κ = 0.03 cuts both by >10×, within 0.01 of κ = 0.01 (the remaining
gap is the fit's SGD noise), while keeping a quadratic zone around each atom. The bias scales
with κ/σ, so on returns spread over less than ~1 the κ = 1 bias would be worse still."""

SIGMA = 3.0


def fit_atoms(
    kappa: float, num_quantiles: int = 50, steps: int = 3000, batch: int = 1024, seed: int = 0
) -> torch.Tensor:
    """Atoms ``[N]`` that minimise the quantile Huber loss against N(0, σ²) samples (Adam, lr 0.05 → 0)."""
    generator = torch.Generator().manual_seed(seed)
    taus = quantile_midpoints(num_quantiles)
    atoms = torch.zeros(1, num_quantiles, requires_grad=True)
    optimizer = torch.optim.Adam([atoms], lr=0.05)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: 1.0 - step / steps)
    for _ in range(steps):
        samples = SIGMA * torch.randn(1, batch, generator=generator)  # [1, M] target atoms
        loss = quantile_huber_loss(atoms, samples, taus, kappa)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        schedule.step()
    return atoms.detach()[0].sort().values


def main() -> None:
    """Print the table for κ = 1, 0.3, 0.1, 0.03, 0.01."""
    num_quantiles = 50
    normal = torch.distributions.Normal(0.0, SIGMA)
    true_atoms = normal.icdf(quantile_midpoints(num_quantiles))
    true_low = float(true_atoms[0])
    true_cvar = float(true_atoms[:5].mean())
    print(
        f"N(0, {SIGMA}^2), {num_quantiles} atoms: true tau=0.01 quantile {true_low:.3f}, CVaR_0.1 of true atoms {true_cvar:.3f}"
    )
    print(f"{'kappa':>6} {'atom tau=0.01':>14} {'bias':>7} {'CVaR_0.1':>9} {'bias':>7}")
    for kappa in (1.0, 0.3, 0.1, 0.03, 0.01):
        atoms = fit_atoms(kappa, num_quantiles)
        low, cvar = float(atoms[0]), float(atoms[:5].mean())
        print(f"{kappa:>6} {low:>14.3f} {low - true_low:>7.3f} {cvar:>9.3f} {cvar - true_cvar:>7.3f}")


if __name__ == "__main__":
    main()
