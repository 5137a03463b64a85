"""Where the declarative data lives: tasks/, terrains/ and assets/.

In a clone they are the folders at the repository root; in an installed wheel they ship as the
packages ``legged_firl._tasks``, ``legged_firl._terrains`` and ``legged_firl._assets``.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

_KINDS = {"tasks": "legged_firl._tasks", "terrains": "legged_firl._terrains", "assets": "legged_firl._assets"}


def data_dir(kind: str) -> Path:
    """Return the folder holding the ``kind`` files (``tasks``, ``terrains`` or ``assets``)."""
    if kind not in _KINDS:
        raise ValueError(f"unknown data kind {kind!r}; allowed: {sorted(_KINDS)}")
    clone_dir = Path(__file__).resolve().parents[1] / kind
    if clone_dir.is_dir():
        return clone_dir
    spec = importlib.util.find_spec(_KINDS[kind])
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError(f"legged_firl data folder {kind!r} not found (neither {clone_dir} nor {_KINDS[kind]})")
    return Path(list(spec.submodule_search_locations)[0])
