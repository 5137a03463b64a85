"""Tabular CVaR-Finsler value iteration that checks the paper's theory (Thm. 4.1, Prop. E.1/F.2, Cor. F.3).

Names are imported lazily (PEP 562) so ``scripts/theory.py`` can validate its arguments through
``legged_firl.theory.params`` without first paying for the torch import.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "bellman": "legged_firl.theory.bellman",
    "value_iteration": "legged_firl.theory.bellman",
    "run_theory": "legged_firl.theory.checks",
    "triangle_violations": "legged_firl.theory.checks",
    "discrete_cvar": "legged_firl.theory.cvar",
    "GridConfig": "legged_firl.theory.mdp",
    "GridMDP": "legged_firl.theory.mdp",
    "build_grid": "legged_firl.theory.mdp",
    "validate_run_args": "legged_firl.theory.params",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    """Import an exported name on first use."""
    if name not in _EXPORTS:
        raise AttributeError(f"module 'legged_firl.theory' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
