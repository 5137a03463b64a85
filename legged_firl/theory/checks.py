"""Numerical checks of the paper's theory (Thm. 4.1, Prop. E.1 / F.2, Cor. F.3) on the slope grid."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import torch

from legged_firl.cost import CostConfig
from legged_firl.theory.bellman import bellman, value_iteration
from legged_firl.theory.mdp import (
    MOVES,
    GridConfig,
    GridMDP,
    StepCostFn,
    anf_per_move_cost,
    anf_step_cost,
    build_grid,
    finsler_step_cost,
)
from legged_firl.theory.params import validate_run_args

ALPHA_GRID = (0.02, 0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0)
ANF_W2_SWEEP = (0.5, 1.0, 2.0, 4.0, 8.0)
ETA_SWEEP = (0.5, 1.0, 2.0, 4.0, 8.0)
TRIANGLE_TOL = 1e-6


def goal_terminal(mdp: GridMDP, goals: np.ndarray) -> np.ndarray:
    """[len(goals), S] terminal mask: each row's goal cell and the fall state."""
    term = np.zeros((len(goals), mdp.fail + 1), dtype=bool)
    term[np.arange(len(goals)), goals] = True
    term[:, mdp.fail] = True
    return term


def contraction_ratio_max(
    mdp: GridMDP, cost: np.ndarray, goal: int, alpha: float, gamma: float, rng: np.random.Generator, pairs: int = 1200
) -> float:
    """max ||T V1 - T V2||_inf / ||V1 - V2||_inf over random pairs: independent draws over many
    scales, small perturbations, and constant shifts (which attain gamma exactly)."""
    s = mdp.fail + 1
    third = pairs // 3
    scale = 10.0 ** rng.uniform(-3, 3, size=(pairs, 1))
    v1 = rng.uniform(-1, 1, size=(pairs, s)) * scale
    v2 = np.empty_like(v1)
    v2[:third] = rng.uniform(-1, 1, size=(third, s)) * scale[:third]
    v2[third : 2 * third] = v1[third : 2 * third] + 1e-3 * rng.standard_normal((third, s)) * scale[third : 2 * third]
    v2[2 * third :] = v1[2 * third :] + rng.uniform(-10, 10, size=(pairs - 2 * third, 1))
    term = goal_terminal(mdp, np.full(pairs, goal))
    num = np.abs(bellman(mdp, cost, v1, term, alpha, gamma) - bellman(mdp, cost, v2, term, alpha, gamma)).max(axis=1)
    den = np.abs(v1 - v2).max(axis=1)
    return float((num / den).max())


def fixed_point_spread(
    mdp: GridMDP, cost: np.ndarray, goal: int, alpha: float, gamma: float, rng: np.random.Generator
) -> float:
    """Largest sup-norm distance between the limits of value iteration from very different starts."""
    s = mdp.fail + 1
    starts = np.stack([np.zeros(s), np.full(s, 1e3), np.full(s, -1e3), *rng.uniform(-1e3, 1e3, size=(3, s))])
    term = goal_terminal(mdp, np.full(len(starts), goal))
    v, _, _ = value_iteration(mdp, cost, term, alpha, gamma, start=starts, tol=1e-11)
    return float(np.abs(v - v[0]).max())


def alpha_values(mdp: GridMDP, cost: np.ndarray, goal: int, alphas: list[float], gamma: float) -> np.ndarray:
    """V*_alpha [len(alphas), S] for the goal, discounted."""
    term = goal_terminal(mdp, np.array([goal]))
    return np.stack([value_iteration(mdp, cost, term, a, gamma)[0][0] for a in alphas])


def goal_distances(mdp: GridMDP, cost: np.ndarray, alpha: float, gamma: float) -> tuple[np.ndarray, int, float]:
    """d[x, y] = V*_y(x), the CVaR cost-to-go from cell x to absorbing goal y, [cells, cells]."""
    goals = np.arange(mdp.num_cells)
    v, iters, change = value_iteration(mdp, cost, goal_terminal(mdp, goals), alpha, gamma, tol=1e-11)
    return v[:, : mdp.num_cells].T, iters, change


def triangle_violations(d: np.ndarray, tol: float = TRIANGLE_TOL) -> tuple[int, float]:
    """Count of triples with d(x, z) > d(x, y) + d(y, z) + tol, and the largest excess (<= 0: none)."""
    excess = d[:, None, :] - d[:, :, None] - d[None, :, :]  # [x, y, z] = d(x,z) - d(x,y) - d(y,z)
    return int((excess > tol).sum()), float(excess.max())


def step_violations(mdp: GridMDP, step_cost: StepCostFn, tol: float = 1e-9) -> tuple[int, int]:
    """(moves whose direct cost exceeds some two-move detour through a neighbour, moves checked); no slips."""
    rows, cols = mdp.cfg.rows, mdp.cfg.cols
    legs = [
        (r, c, dr, dc)
        for r in range(rows)
        for c in range(cols)
        for dr, dc in MOVES
        if 0 <= r + dr < rows and 0 <= c + dc < cols
    ]
    starts = np.array([mdp.cell(r, c) for r, c, _, _ in legs])
    disp = np.array(
        [(dc * mdp.cfg.cell_m, dr * mdp.cfg.cell_m, mdp.heights_m[r + dr] - mdp.heights_m[r]) for r, _, dr, dc in legs]
    )
    values = step_cost(mdp.terrain(starts), torch.as_tensor(disp, dtype=torch.float64)).numpy()
    cost = {(r, c, dr, dc): float(v) for (r, c, dr, dc), v in zip(legs, values)}
    violations = 0
    for (r, c, dr, dc), direct in cost.items():
        best = math.inf
        for ar, ac in MOVES:
            br, bc = dr - ar, dc - ac  # second leg so that both legs end at the same target
            if (ar, ac) == (dr, dc) or max(abs(br), abs(bc)) != 1 or (r + ar, c + ac, br, bc) not in cost:
                continue
            if (r, c, ar, ac) in cost:
                best = min(best, cost[(r, c, ar, ac)] + cost[(r + ar, c + ac, br, bc)])
        violations += int(direct > best + tol)
    return violations, len(cost)


def check_variant(
    grid: GridConfig, cost_cfg: CostConfig, alpha: float, gamma: float, seed: int, discounted_triangle: bool = True
) -> dict:
    """All checks on one slope profile; keys as in theory.json.

    The discounted triangle check is optional because it doubles the run time.
    """
    rng = np.random.default_rng(seed)
    mdp = build_grid(grid)
    speed = grid.nominal_speed_mps
    fins = mdp.costs(finsler_step_cost(cost_cfg, speed))
    anf = mdp.costs(anf_step_cost(cost_cfg, speed))
    mid = grid.cols // 2
    bottom, top = mdp.cell(0, mid), mdp.cell(grid.rows - 1, mid)
    alphas = sorted({*ALPHA_GRID, alpha})
    v_alpha = alpha_values(mdp, fins, top, alphas, gamma)
    d_f, it_f, ch_f = goal_distances(mdp, fins, alpha, 1.0)
    d_a, it_a, ch_a = goal_distances(mdp, anf, alpha, 1.0)
    tri_f, exc_f = triangle_violations(d_f)
    tri_a, exc_a = triangle_violations(d_a)
    discounted: dict[str, int] = {}
    if discounted_triangle:
        for name, table in (("finsler", fins), ("anf", anf)):
            d_gamma, _, _ = goal_distances(mdp, table, alpha, gamma)
            discounted[f"triangle_violations_value_discounted_{name}"] = triangle_violations(d_gamma)[0]
    step_f, moves = step_violations(mdp, finsler_step_cost(cost_cfg, speed))
    step_a, _ = step_violations(mdp, anf_step_cost(cost_cfg, speed))
    step_a_move, _ = step_violations(mdp, anf_per_move_cost(cost_cfg))
    # how the answer depends on the weights, so a zero is not mistaken for a property of one setting
    by_w2 = {
        str(w2): step_violations(mdp, anf_step_cost(replace(cost_cfg, anf_w2=w2), speed))[0] for w2 in ANF_W2_SWEEP
    }
    by_eta = {
        str(eta): step_violations(mdp, finsler_step_cost(replace(cost_cfg, eta=eta), speed))[0] for eta in ETA_SWEEP
    }
    value_top_goal = v_alpha[alphas.index(alpha)][: mdp.num_cells].reshape(grid.rows, grid.cols)
    value_top_goal_anf = alpha_values(mdp, anf, top, [alpha], gamma)[0][: mdp.num_cells].reshape(grid.rows, grid.cols)
    return {
        "contraction_ratio_max": contraction_ratio_max(mdp, fins, top, alpha, gamma, rng),
        "contraction_ratio_max_anf": contraction_ratio_max(mdp, anf, top, alpha, gamma, rng),
        "fixed_point_max_spread": fixed_point_spread(mdp, fins, top, alpha, gamma, rng),
        "alpha_grid": alphas,
        "alpha_monotone": bool(np.all(v_alpha[:-1] >= v_alpha[1:] - 1e-8)),
        "value_bottom_by_alpha": [float(v[bottom]) for v in v_alpha],
        "triangle_violations_value_finsler": tri_f,
        "triangle_violations_value_anf": tri_a,
        "triangle_max_excess_finsler": exc_f,
        "triangle_max_excess_anf": exc_a,
        **discounted,
        "triangle_triples_checked": int(mdp.num_cells**3),
        "asymmetric_pairs_finsler": int((np.abs(d_f - d_f.T) > 1e-6).sum() // 2),
        "ssp_iterations": [it_f, it_a],
        "ssp_last_change": max(ch_f, ch_a),
        "step_violations_finsler": step_f,
        "step_violations_anf": step_a,
        "step_violations_anf_per_move_charge": step_a_move,
        "step_moves_checked": moves,
        "step_violations_anf_by_w2": by_w2,
        "step_violations_finsler_by_eta": by_eta,
        "d_bottom_top": float(d_f[bottom, top]),
        "d_top_bottom": float(d_f[top, bottom]),
        "d_bottom_top_anf": float(d_a[bottom, top]),
        "d_top_bottom_anf": float(d_a[top, bottom]),
        "_value_grid": value_top_goal,
        "_value_grid_anf": value_top_goal_anf,
    }


NOTES = [
    "Operator: (T V)(x) = min_a CVaR_alpha(c(x,a,X') + gamma V(X')) (Def. F.1), exact discrete CVaR "
    "(worst alpha mass, fractional atom). Goal and fall states are absorbing with zero cost.",
    "contraction_ratio_max, fixed_point_*, alpha_monotone: discounted (gamma), goal = top-centre cell.",
    "triangle_violations_value(_finsler/_anf): d(x,y) = V*_y(x) with absorbing goal y, gamma = 1 "
    "(undiscounted stochastic shortest path, the meaningful cost-to-go), over all cells^3 triples, "
    "tolerance 1e-6. The *_discounted_* keys (uniform slope only) repeat it with gamma.",
    "step_violations_*: deterministic moves (no slip) whose direct cost exceeds a two-move detour "
    "through a neighbour; move cost = integral of the cost rate walked at nominal_speed_mps "
    "(for the 1-homogeneous Finsler metric this equals F(x, displacement)). "
    "step_violations_anf_per_move_charge applies eq. 9 to the displacement itself (indicator once per move). "
    "*_by_w2 / *_by_eta repeat the count with other anf_w2 / eta.",
    "Step costs come from legged_firl.cost (finsler_metric / anf_cost) with the CostConfig defaults, "
    "metric evaluated at the terrain of each move's start cell; the robot faces uphill, so cross-slope "
    "motion pays the lateral term.",
    "The value-level triangle inequality holds for ANY non-negative step cost in a tabular MDP: 'go to y, "
    "then follow the policy for z' is a policy for z, and by monotonicity and translation invariance of "
    "the nested CVaR its cost is <= d(x,y) + d(y,z). So zero value-level violations do not separate "
    "Finsler from ANF; the step-level counts do.",
]


def run_theory(gamma: float = 0.95, alpha: float = 0.1, seed: int = 0) -> tuple[dict, dict[str, np.ndarray]]:
    """Run every check on the uniform and varying slopes; (theory.json dict, value grids for the plot)."""
    uniform = GridConfig()
    validate_run_args(gamma, alpha, uniform.slip_prob)
    cost_cfg = CostConfig()
    result_u = check_variant(uniform, cost_cfg, alpha, gamma, seed)
    result_v = check_variant(GridConfig(profile="varying"), cost_cfg, alpha, gamma, seed, discounted_triangle=False)
    grids = {k: result.pop(k) for result, k in ((result_u, "_value_grid"), (result_u, "_value_grid_anf"))}
    grids["_value_grid_varying"] = result_v.pop("_value_grid")
    result_v.pop("_value_grid_anf")
    report = {
        "gamma": gamma,
        "alpha": alpha,
        "seed": seed,
        "grid": {
            "rows": uniform.rows,
            "cols": uniform.cols,
            "cell_m": uniform.cell_m,
            "uniform_slope_deg": uniform.slope_deg,
            "varying_slope_deg": [0.0, uniform.max_slope_deg],
            "slip_prob": uniform.slip_prob,
            "failure_penalty": uniform.failure_penalty,
            "nominal_speed_mps": uniform.nominal_speed_mps,
        },
        "cost": {
            "energy_form": cost_cfg.energy_form,
            "metric_diag": cost_cfg.metric_diag,
            "eta": cost_cfg.eta,
            "lam": cost_cfg.lam,
            "anf_w1": cost_cfg.anf_w1,
            "anf_w2": cost_cfg.anf_w2,
        },
        **result_u,
        "fixed_point_unique": result_u["fixed_point_max_spread"] < 1e-6,
        "triangle_violations_value": result_u["triangle_violations_value_finsler"],
        "varying_slope": {**result_v, "fixed_point_unique": result_v["fixed_point_max_spread"] < 1e-6},
        "notes": NOTES,
    }
    return report, grids
