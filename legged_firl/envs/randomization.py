"""Per-episode domain randomisation draws, seeded and batched over worlds."""

from __future__ import annotations

from collections.abc import Sequence

import torch


def uniform(low: float, high: float, shape: tuple[int, ...], generator: torch.Generator, device: str) -> torch.Tensor:
    """Draws from U[low, high) of the given shape on ``device``."""
    return low + (high - low) * torch.rand(shape, generator=generator, device=device)


def uniform_in(
    low_high: Sequence[float], shape: tuple[int, ...], generator: torch.Generator, device: str
) -> torch.Tensor:
    """Draws from U[low, high) for a task file's ``[low, high]`` range."""
    return uniform(low_high[0], low_high[1], shape, generator, device)


def random_sign(shape: tuple[int, ...], generator: torch.Generator, device: str) -> torch.Tensor:
    """±1 with equal probability."""
    return torch.randint(0, 2, shape, generator=generator, device=device).float() * 2.0 - 1.0
