"""Allowed ranges of the command-line numbers, checked before anything is built.

Every CLI checks its numeric arguments here first, so an out-of-range number is one ``InputError``
line (exit 2) naming the value and the range, never a traceback from deep inside NumPy, torch or
warp. The upper limits are where a value stops being a run and becomes an allocation failure or a
loop that never ends; they are far beyond any real use.
"""

from __future__ import annotations

import math

from legged_firl.errors import InputError

SEED_MAX = 2**32 - 1
"""Seeds are NumPy's: integers in [0, 2**32 - 1]."""
MAX_WORLDS = 2**20
"""Parallel worlds per process (an H100 runs ~32k of a quadruped; 1M is far past any GPU's memory)."""
MAX_ITERATIONS = 10**9
"""Learning iterations, save intervals."""
MAX_EPISODES = 10**7
"""Evaluation episodes."""
MAX_STEPS = 10**8
"""Timed env steps of a benchmark."""
MAX_MINUTES = 10**7
"""Wall-clock budget of a run (about 19 years)."""


def _shown(flag: str, value: object) -> str:
    """``--seed -1`` for an option, ``terrain.seed=-1`` for a ``--set`` key."""
    return f"{flag} {value}" if flag.startswith("-") else f"{flag}={value}"


def check_int(flag: str, value: object, low: int, high: int) -> int:
    """``value`` if it is an integer in ``[low, high]``, else ``InputError`` naming ``flag``, the value and the range."""
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise InputError(f"{_shown(flag, value)} is not allowed; allowed: an integer in [{low}, {high}]")
    return value


def check_seed(flag: str, value: object) -> int:
    """A seed NumPy, torch and warp all accept."""
    return check_int(flag, value, 0, SEED_MAX)


def check_float(
    flag: str, value: object, low: float, high: float, low_open: bool = False, high_open: bool = False
) -> float:
    """``value`` if it is a finite number in the interval, else ``InputError`` naming the interval
    (``(`` / ``)`` for an open end)."""
    number = float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else math.nan
    above = number > low if low_open else number >= low
    below = number < high if high_open else number <= high
    if not (math.isfinite(number) and above and below):
        interval = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        raise InputError(f"{_shown(flag, value)} is not allowed; allowed: a number in {interval}")
    return number


# (low, high) for integers; (low, high, low_open) for floats. What the config classes' own
# validate() leaves open: the upper ends of counts (allocations, loops) and non-finite floats.
TASK_RANGES: dict[str, tuple] = {
    "num_envs": (1, MAX_WORLDS),
    "control_decimation": (1, 1000),
    "frame_skip": (1, 1000),
    "episode_steps": (1, 10**7),
    "episode_length_s": (0.0, 1e6, True),
    "physics.timestep_s": (0.0, 1.0, True),
    "physics.iterations": (1, 10_000),
    "physics.ls_iterations": (1, 10_000),
    "physics.friction": (0.0, 1e3, False),
    "terrain.seed": (0, SEED_MAX),
    "reward.shaping_anneal_steps": (1, 10**15),
    "estimator.history": (3, 1000),
    "estimator.recent": (3, 1000),
    "estimator.plane_tol_m": (0.0, 1e3, True),
    "curriculum.initial_max_row": (0, 10**6),
    "curriculum.eval_row": (-1, 10**6),
}
"""Ranges of task fields (a key a task kind lacks is skipped)."""

ALGO_RANGES: dict[str, tuple] = {
    "learning_rate": (0.0, 1.0, True),
    "desired_kl": (0.0, 1e3, True),
    "clip_param": (0.0, 1e3, True),
    "entropy_coef": (0.0, 1e6, False),
    "value_loss_coef": (0.0, 1e6, False),
    "max_grad_norm": (0.0, 1e6, True),
    "init_std": (0.0, 1e3, True),
    "num_learning_epochs": (1, 1000),
    "num_mini_batches": (1, 10**6),
    "kl_coef_start": (0.0, 1e6, False),
    "kl_anneal_steps": (0.0, 1e18, True),
    "num_quantiles": (1, 10_000),
    "huber_kappa": (0.0, 1e6, True),
    "triangle_coef": (0.0, 1e6, False),
    "triangle_samples": (1, 10**7),
}
"""Ranges of ``--set algo.KEY`` settings (a key an algorithm lacks is skipped)."""


def _check_entry(flag: str, value: object, spec: tuple) -> None:
    if len(spec) == 2:
        check_int(flag, value, *spec)
    else:
        low, high, low_open = spec
        check_float(flag, value, low, high, low_open=low_open)


def check_task_ranges(task: object) -> None:
    """Check a validated task config against :data:`TASK_RANGES`."""
    for key, spec in TASK_RANGES.items():
        node = task
        for part in key.split("."):
            node = getattr(node, part, None)
        if node is not None:
            _check_entry(key, node, spec)


def check_algo_ranges(settings: object) -> None:
    """Check validated algorithm settings against :data:`ALGO_RANGES` (and the layer sizes)."""
    for name, spec in ALGO_RANGES.items():
        if hasattr(settings, name):
            _check_entry(f"algo.{name}", getattr(settings, name), spec)
    for size in getattr(settings, "hidden_dims", ()):
        check_int("algo.hidden_dims[i]", size, 1, 100_000)
