"""Project errors. The CLIs turn these into one line on stderr and exit code 2."""

from __future__ import annotations


class LeggedFirlError(Exception):
    """Base class of every error a user can cause with bad input."""


class ConfigError(LeggedFirlError):
    """A task, terrain, algorithm or robot configuration is invalid (bad key, type or value)."""


class InputError(LeggedFirlError):
    """A command-line argument or file given by the user is invalid (missing, corrupt, out of range)."""
