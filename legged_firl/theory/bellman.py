"""The CVaR-Finsler Bellman operator of Def. F.1 and value iteration, batched over value functions."""

from __future__ import annotations

import numpy as np

from legged_firl.theory.cvar import discrete_cvar
from legged_firl.theory.mdp import GridMDP


def bellman(
    mdp: GridMDP, cost: np.ndarray, values: np.ndarray, terminal: np.ndarray, alpha: float, gamma: float
) -> np.ndarray:
    """(T V)(x) = min_a CVaR_alpha(c(x, a, X') + gamma V(X')) for a batch of V [B, S] -> [B, S].

    ``terminal`` [B, S] bool marks absorbing zero-cost states (goal, fall) of each batch row: there
    T V = gamma V, their zero-cost self-loop, so T stays a map on all bounded V (for gamma = 1 the
    caller pins them to 0 instead, the stochastic-shortest-path convention).
    """
    z = cost[None] + gamma * values[:, mdp.next_state]  # [B, S, A, K]
    q = discrete_cvar(z, mdp.prob[None], alpha)  # [B, S, A]
    q = np.where(mdp.valid[None], q, np.inf)
    return np.where(terminal, gamma * values, q.min(axis=-1))


def value_iteration(
    mdp: GridMDP,
    cost: np.ndarray,
    terminal: np.ndarray,
    alpha: float,
    gamma: float,
    start: np.ndarray | None = None,
    tol: float = 1e-10,
    max_iter: int = 100_000,
) -> tuple[np.ndarray, int, float]:
    """Iterate T from ``start`` (zeros) until the sup-norm change is below ``tol``; (V [B, S], iterations, last change).

    With gamma = 1 (stochastic shortest path) terminal states are pinned to 0 and the iteration
    from 0 increases monotonically to the optimal cost-to-go, which is finite when every state
    can reach a terminal state under the alpha-distorted transitions.
    """
    v = np.zeros(terminal.shape) if start is None else start.astype(float).copy()
    change = np.inf
    for it in range(1, max_iter + 1):
        new = bellman(mdp, cost, v, terminal, alpha, gamma)
        if gamma == 1.0:
            new = np.where(terminal, 0.0, new)
        change = float(np.max(np.abs(new - v)))
        v = new
        if change < tol:
            return v, it, change
    return v, max_iter, change
