"""Versions of the packages this project pins, for benchmark and study reports."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

PINNED_PACKAGES: tuple[str, ...] = ("torch", "warp-lang", "mujoco", "mujoco-warp", "rsl-rl-lib")


def package_versions() -> dict[str, str]:
    """Installed version of each of :data:`PINNED_PACKAGES` (``"?"`` where one is not installed)."""
    found = {}
    for name in PINNED_PACKAGES:
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            found[name] = "?"
    return found
