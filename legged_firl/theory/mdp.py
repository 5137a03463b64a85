"""A tabular grid on a slope with stochastic slips, its step costs from the project's cost functions.

Cells are (row, col): ``row`` is the uphill coordinate (height grows with it), ``col`` the lateral
one. Actions are the 8 king moves whose intended target is on the grid. With probability
``1 - slip_prob`` the robot reaches the target; otherwise it slips one row downhill from it, to
the cell below the target or diagonally below-left/right (``slip_prob / 3`` each). A slip past the
bottom row stops on the bottom row (the run-out); a slip past a side edge is a fall: the absorbing
failure state, with ``failure_penalty`` added to that transition's cost.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from legged_firl.cost import CostConfig, CostInputs, anf_cost, finsler_metric
from legged_firl.errors import ConfigError
from legged_firl.theory.params import DEFAULT_SLIP_PROB

MOVES = np.array([(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)])  # [A, 2]
SLIPS = np.array([(-1, -1), (-1, 0), (-1, 1)])  # [3, 2] relative to the intended target
SLOPE_PROFILES = ("uniform", "varying")


@dataclass(kw_only=True)
class GridConfig:
    """Geometry and dynamics of the tabular slope."""

    rows: int = 9
    cols: int = 9
    cell_m: float = 1.0
    profile: str = "uniform"
    """``uniform``: slope ``slope_deg`` everywhere. ``varying``: slope grows linearly with the row
    from 0 deg (bottom) to ``max_slope_deg`` (top)."""
    slope_deg: float = 15.0
    max_slope_deg: float = 30.0
    slip_prob: float = DEFAULT_SLIP_PROB
    failure_penalty: float = 20.0
    nominal_speed_mps: float = 1.0
    """Walking speed used to turn a cost *rate* into the cost of a move: c = rate(x, d / T) * T,
    T = |d| / speed. For a 1-homogeneous F this is F(x, d) at any speed; for ANF it is not."""

    def validate(self) -> None:
        """Raise ``ConfigError`` on values the construction cannot use."""
        if self.profile not in SLOPE_PROFILES:
            raise ConfigError(f"grid.profile={self.profile!r} is not allowed; allowed: {', '.join(SLOPE_PROFILES)}")
        if self.rows < 3 or self.cols < 3:
            raise ConfigError(f"grid: rows={self.rows}, cols={self.cols}; both must be >= 3")
        if not 0.0 <= self.slip_prob < 1.0:
            raise ConfigError(f"grid.slip_prob={self.slip_prob!r} is not allowed; must be in [0, 1)")
        for name in ("cell_m", "nominal_speed_mps"):
            if not getattr(self, name) > 0.0:
                raise ConfigError(f"grid.{name}={getattr(self, name)!r} is not allowed; must be > 0")


StepCostFn = Callable[[CostInputs, torch.Tensor], torch.Tensor]
"""(terrain at the start of each move, displacement [N, 3] in m) -> cost of each move [N]."""


@dataclass
class GridMDP:
    """Transition tables of the slope grid; state ``fail`` (= rows * cols) is the absorbing fall state."""

    cfg: GridConfig
    slopes_rad: np.ndarray  # [rows] slope at each row
    heights_m: np.ndarray  # [rows] terrain height of each row
    next_state: np.ndarray  # [S, A, K] int, K = 1 + 3 outcomes (intended, three slips)
    prob: np.ndarray  # [S, A, K]
    valid: np.ndarray  # [S, A] bool: the intended target is on the grid
    displacement_m: np.ndarray  # [S, A, K, 3] world displacement of each outcome (x lateral, y uphill, z up)
    falls: np.ndarray  # [S, A, K] bool: the outcome is the fall state

    @property
    def num_cells(self) -> int:
        """Number of grid cells (states other than ``fail``)."""
        return self.cfg.rows * self.cfg.cols

    @property
    def fail(self) -> int:
        """Index of the absorbing fall state."""
        return self.num_cells

    def cell(self, row: int, col: int) -> int:
        """State index of cell (row, col)."""
        return row * self.cfg.cols + col

    def terrain(self, states: np.ndarray) -> CostInputs:
        """Cost inputs [N] for robots standing in ``states`` [N] (cells), facing uphill, wide support, mu = 1."""
        rows = states // self.cfg.cols
        theta = torch.as_tensor(self.slopes_rad[rows], dtype=torch.float64)  # [N]
        zero, one = torch.zeros_like(theta), torch.ones_like(theta)
        uphill = torch.stack([zero, torch.cos(theta), torch.sin(theta)], dim=-1)  # [N, 3]
        normal = torch.stack([zero, -torch.sin(theta), torch.cos(theta)], dim=-1)  # [N, 3]
        flat = (theta == 0.0)[:, None]
        return CostInputs(
            v_world=torch.zeros_like(uphill),
            heading_world=uphill.clone(),
            normal=normal,
            slope_rad=theta,
            uphill_dir=torch.where(flat, torch.zeros_like(uphill), uphill),
            friction=one,
            support_width_m=10.0 * one,
            impact_n=zero,
            yaw_rate=zero,
        )

    def costs(self, step_cost: StepCostFn) -> np.ndarray:
        """c(x, a, x') = step_cost(x, x' - x) + failure_penalty * 1[x' = fail], [S, A, K]; zero in the fall state."""
        s, a, k = self.next_state.shape
        start = np.repeat(np.arange(self.num_cells), a * k)  # [cells * A * K]
        disp = torch.as_tensor(self.displacement_m[: self.num_cells].reshape(-1, 3), dtype=torch.float64)
        move = step_cost(self.terrain(start), disp).numpy().reshape(self.num_cells, a, k)
        out = np.zeros((s, a, k))
        out[: self.num_cells] = move + self.cfg.failure_penalty * self.falls[: self.num_cells]
        return out


def build_grid(cfg: GridConfig) -> GridMDP:
    """Construct the transition tables of ``cfg``."""
    cfg.validate()
    rows, cols, cell = cfg.rows, cfg.cols, cfg.cell_m
    if cfg.profile == "uniform":
        slopes = np.full(rows, math.radians(cfg.slope_deg))
    else:
        slopes = np.radians(np.linspace(0.0, cfg.max_slope_deg, rows))
    # height between rows follows the mean slope of the two rows (trapezoid rule)
    heights = np.concatenate([[0.0], np.cumsum(cell * np.tan(0.5 * (slopes[1:] + slopes[:-1])))])
    n_cells, n_act, n_out = rows * cols, len(MOVES), 1 + len(SLIPS)
    fail = n_cells
    nxt = np.full((n_cells + 1, n_act, n_out), fail, dtype=np.int64)
    prob = np.zeros((n_cells + 1, n_act, n_out))
    valid = np.zeros((n_cells + 1, n_act), dtype=bool)
    disp = np.zeros((n_cells + 1, n_act, n_out, 3))
    falls = np.zeros((n_cells + 1, n_act, n_out), dtype=bool)
    for r in range(rows):
        for c in range(cols):
            s = r * cols + c
            for ai, (dr, dc) in enumerate(MOVES):
                tr, tc = r + dr, c + dc
                if not (0 <= tr < rows and 0 <= tc < cols):
                    nxt[s, ai] = s  # never chosen (masked): a self-loop keeps the tables well formed
                    prob[s, ai, 0] = 1.0
                    continue
                valid[s, ai] = True
                outcomes = [(tr, tc, 1.0 - cfg.slip_prob)]
                outcomes += [(max(tr + sr, 0), tc + sc, cfg.slip_prob / len(SLIPS)) for sr, sc in SLIPS]
                for ki, (orow, ocol, p) in enumerate(outcomes):
                    prob[s, ai, ki] = p
                    disp[s, ai, ki] = ((ocol - c) * cell, (orow - r) * cell, heights[orow] - heights[r])
                    if 0 <= ocol < cols:
                        nxt[s, ai, ki] = orow * cols + ocol
                    else:
                        falls[s, ai, ki] = True  # nxt stays ``fail``
    # the fall state: one zero-cost self-loop so every row of the tables is a distribution
    nxt[fail] = fail
    prob[fail, :, 0] = 1.0
    valid[fail, 0] = True
    return GridMDP(
        cfg=cfg,
        slopes_rad=slopes,
        heights_m=heights,
        next_state=nxt,
        prob=prob,
        valid=valid,
        displacement_m=disp,
        falls=falls,
    )


def walked(rate: Callable[[CostInputs, torch.Tensor], torch.Tensor], speed_mps: float) -> StepCostFn:
    """Cost of a move = integral of a cost rate while walking the displacement at ``speed_mps``."""

    def cost(inp: CostInputs, disp: torch.Tensor) -> torch.Tensor:
        length = torch.linalg.vector_norm(disp, dim=-1)  # [N]
        duration = length / speed_mps
        velocity = disp / duration.clamp(min=1e-12)[:, None]
        return torch.where(length > 0.0, rate(inp, velocity) * duration, torch.zeros_like(length))

    return cost


def finsler_step_cost(cfg: CostConfig, speed_mps: float) -> StepCostFn:
    """Move cost from the Finsler metric (equals F(x, d) by 1-homogeneity, for any speed)."""
    return walked(lambda inp, v: finsler_metric(cfg, inp, v), speed_mps)


def anf_step_cost(cfg: CostConfig, speed_mps: float) -> StepCostFn:
    """Move cost from eq. 9 integrated while walking: w1 |d| + w2 (|d| / speed) 1[uphill]."""
    return walked(lambda inp, v: sum(anf_cost(cfg, inp, v)), speed_mps)


def anf_per_move_cost(cfg: CostConfig) -> StepCostFn:
    """Eq. 9 applied to the displacement itself: w1 |d| + w2 1[uphill], the indicator charged once per move."""
    return lambda inp, disp: sum(anf_cost(cfg, inp, disp))
