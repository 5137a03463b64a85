"""The checks every config section uses: each raises ``ConfigError`` naming the value and what is allowed.

``where`` is the dotted name the user wrote (``reward.progress``, ``algo.alpha``), so the message
reads ``WHERE=VALUE is not allowed; must be …`` wherever the value came from (task file, ``--set``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from legged_firl.errors import ConfigError


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def check_number(where: str, value: object, *, lower: float = 0.0, strict: bool = False) -> float:
    """``value`` as a float if it is a finite real number ``>= lower`` (``> lower`` if ``strict``)."""
    ok = _is_number(value) and math.isfinite(value)  # type: ignore[arg-type]
    ok = ok and (value > lower if strict else value >= lower)  # type: ignore[operator]
    if not ok:
        bound = f"> {lower:g}" if strict else f">= {lower:g}"
        raise ConfigError(f"{where}={value!r} is not allowed; must be a finite number {bound}")
    return float(value)  # type: ignore[arg-type]


def check_positive(where: str, value: object) -> None:
    """``value > 0`` (inf allowed: a learning rate or a clip range has no upper bound)."""
    if not (_is_number(value) and value > 0):  # type: ignore[operator]
        raise ConfigError(f"{where}={value!r} is not allowed; must be > 0")


def check_at_least(where: str, value: object, minimum: float) -> None:
    """``value >= minimum`` (counts, sizes, weights)."""
    if not (_is_number(value) and value >= minimum):  # type: ignore[operator]
        raise ConfigError(f"{where}={value!r} is not allowed; must be >= {minimum:g}")


def check_unit(where: str, value: object, *, low_open: bool) -> None:
    """``value`` in ``(0, 1]`` (``low_open``) or ``[0, 1]``."""
    ok = _is_number(value) and ((0.0 < value <= 1.0) if low_open else (0.0 <= value <= 1.0))  # type: ignore[operator]
    if not ok:
        raise ConfigError(f"{where}={value!r} is not allowed; must be in {'(0, 1]' if low_open else '[0, 1]'}")


def check_alpha(alpha: object, where: str = "alpha") -> float:
    """A CVaR level α: ``alpha`` as a float, or ``ConfigError`` naming ``where`` unless it is in ``(0, 1]``."""
    check_unit(where, alpha, low_open=True)
    return float(alpha)  # type: ignore[arg-type]


def check_range(where: str, lo_hi: Sequence[float], lower: float | None = None) -> None:
    """A finite ``[low, high]`` with ``low <= high`` (and ``low >= lower`` if given)."""
    if len(lo_hi) != 2 or not all(math.isfinite(v) for v in lo_hi) or lo_hi[0] > lo_hi[1]:
        raise ConfigError(f"{where}={list(lo_hi)} is not allowed; must be [low, high] with low <= high")
    if lower is not None and lo_hi[0] < lower:
        raise ConfigError(f"{where}={list(lo_hi)} is not allowed; values must be >= {lower}")


def check_interval(where: str, value: Sequence[float] | None, *, strict: bool = True) -> None:
    """``[low, high]`` with ``low < high`` (``<=`` unless ``strict``), infinities allowed; None passes."""
    if value is None:
        return
    if len(value) != 2 or any(math.isnan(v) for v in value) or not (value[0] < value[1] or not strict):
        raise ConfigError(f"{where}={value} is not allowed; must be [low, high] with low < high (inf allowed)")
