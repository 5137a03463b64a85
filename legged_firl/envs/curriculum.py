"""Terrain curriculum: promote a world's difficulty row on success, demote on a fall (or on too little progress)."""

from __future__ import annotations

import torch


def update_rows(
    rows: torch.Tensor, success: torch.Tensor, fall: torch.Tensor, num_rows: int, generator: torch.Generator
) -> torch.Tensor:
    """New difficulty rows [N] after episodes ended with ``success`` / ``fall`` ([N] bool).

    ``success`` moves up one row, ``fall`` (the demotions) down one (not below 0; a world marked both
    moves up, as in legged_gym); a world promoted past the top row goes to a uniformly random row, so the
    top does not collect every world (legged_gym's rule). Worlds that did neither keep their row.
    """
    moved = rows + success.long() - (fall & ~success).long()
    moved = moved.clamp(min=0)
    random_rows = torch.randint(0, num_rows, rows.shape, device=rows.device, generator=generator)
    return torch.where(moved >= num_rows, random_rows, moved)


def demotions(
    fall: torch.Tensor,
    time_out: torch.Tensor,
    covered_m: torch.Tensor,
    course_m: torch.Tensor,
    fraction: float,
    every_fall: bool = True,
) -> torch.Tensor:
    """[N] bool: the episodes ending now that demote their world: every fall (``every_fall``), and
    (``fraction`` > 0) a time-out that covered less than ``fraction`` of its start-goal distance
    ``course_m``; without ``every_fall`` a fall demotes by the same distance rule as a time-out."""
    short = covered_m < fraction * course_m
    if every_fall:
        return fall | (time_out & short) if fraction > 0 else fall
    return (fall | time_out) & short


def promotions(
    success: torch.Tensor, done: torch.Tensor, covered_m: torch.Tensor, course_m: torch.Tensor, fraction: float
) -> torch.Tensor:
    """[N] bool: the episodes ending now that promote their world: every success and (``fraction`` < 1)
    any other ending that covered more than ``fraction`` of its course (legged_gym promotes a robot that
    walked more than half its terrain's length, however its episode ended)."""
    if fraction >= 1:
        return success
    return success | (done & (covered_m > fraction * course_m))
