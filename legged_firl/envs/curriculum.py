"""Terrain curriculum: promote a world's difficulty row on success, demote on a fall (or on too little progress)."""

from __future__ import annotations

import torch


def update_rows(
    rows: torch.Tensor, success: torch.Tensor, fall: torch.Tensor, num_rows: int, generator: torch.Generator
) -> torch.Tensor:
    """New difficulty rows [N] after episodes ended with ``success`` / ``fall`` ([N] bool).

    A success moves up one row, a fall down one (not below 0); a world promoted past the top row
    goes to a uniformly random row, so the top does not collect every world (legged_gym's rule).
    Worlds that did neither keep their row.
    """
    moved = rows + success.long() - fall.long()
    moved = moved.clamp(min=0)
    random_rows = torch.randint(0, num_rows, rows.shape, device=rows.device, generator=generator)
    return torch.where(moved >= num_rows, random_rows, moved)


def demotions(
    fall: torch.Tensor, time_out: torch.Tensor, covered_m: torch.Tensor, course_m: torch.Tensor, fraction: float
) -> torch.Tensor:
    """[N] bool: the episodes ending now that demote their world: every fall, and (``fraction`` > 0) a
    time-out that covered less than ``fraction`` of its start-goal distance ``course_m``."""
    if fraction <= 0:
        return fall
    return fall | (time_out & (covered_m < fraction * course_m))
