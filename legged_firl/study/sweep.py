"""Hyper-parameter sweeps: a cartesian grid of ``--set`` overrides × seeds, trained and evaluated.

Planning is pure (:func:`plan_sweep` turns the grid into :class:`SweepRun` s with their names and
command lines), so it is tested without a simulator. Execution (:func:`execute_sweep`) runs, per
point, ``train.py --task T --algo A --seed S --run-dir OUT/<name> --set k=v ...`` and then
``play.py --checkpoint <last model_*.pt> --out OUT/<name>/eval`` as subprocesses, with their
output in ``OUT/<name>/train.log`` and ``play.log``. A point whose ``eval/metrics.json`` already
exists is skipped, so an interrupted sweep resumes where it stopped. Each run dir also gets
``sweep_point.json`` (task, algo, seed, variant, overrides) so that
:mod:`legged_firl.eval.compare` keeps grid points apart while pooling seeds.

Limitation: a grid value cannot contain a comma (the separator), so list-valued overrides cannot
be swept.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import re
import shlex
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from legged_firl import ranges
from legged_firl.atomic import write_text_atomic
from legged_firl.errors import InputError
from legged_firl.eval.compare import SWEEP_POINT_FILE
from legged_firl.study.children import run_logged, stop_children_on_sigterm

_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")
_UNSAFE = re.compile(r"[^A-Za-z0-9._+-]+")
CHECKPOINT_NAME = re.compile(r"model_(\d+)\.pt")
"""A checkpoint file train.py saves: ``model_<iteration>.pt``."""
MAX_NAME_CHARS = 160
"""Longer run names are shortened with a hash (file names are limited to 255 bytes)."""
CHECKPOINT_PLACEHOLDER = "model_<LAST>.pt"
"""Stands for the newest checkpoint in a dry run, which cannot know it."""


@dataclass(frozen=True)
class GridAxis:
    """One ``--grid key=v1,v2,...``: a config key and the values it takes (TOML literals, as text)."""

    key: str
    values: tuple[str, ...]


@dataclass(frozen=True)
class SweepRun:
    """One (grid point, seed): where it runs and the command lines that train and evaluate it."""

    name: str
    """Filesystem-safe, unique within the sweep; the run dir's name."""
    task: str
    algo: str
    seed: int
    overrides: tuple[tuple[str, str], ...]
    """The swept ``(key, value)`` pairs of this point, in grid order."""
    run_dir: Path
    train_argv: tuple[str, ...]
    play_prefix: tuple[str, ...]
    """``play.py`` command line before ``--checkpoint`` (interpreter, script)."""
    play_options: tuple[str, ...]
    """``play.py`` options after ``--checkpoint CKPT``."""

    @property
    def variant(self) -> str:
        """The point as ``k=v,k=v`` (``""`` for an empty grid), the label compare groups by."""
        return ",".join(f"{key}={value}" for key, value in self.overrides)

    @property
    def eval_dir(self) -> Path:
        """Where play.py writes this run's report."""
        return self.run_dir / "eval"

    def play_argv(self, checkpoint: str | os.PathLike[str]) -> list[str]:
        """The play.py command line for ``checkpoint``."""
        return [*self.play_prefix, "--checkpoint", str(checkpoint), *self.play_options]


@dataclass(frozen=True)
class RunOutcome:
    """How one run of :func:`execute_sweep` ended."""

    run: SweepRun
    status: str
    """``"ok"``, ``"skipped"`` (evaluated before) or ``"failed"``."""
    message: str
    seconds: float


def parse_override(spec: str, option: str = "--set") -> tuple[str, str]:
    """Split ``key=value`` and check the key is a dotted identifier."""
    key, sep, value = spec.partition("=")
    key = key.strip()
    if not sep or not _KEY.fullmatch(key) or not value.strip():
        raise InputError(f"{option} {spec!r}: allowed: key=value with a dotted key such as algo.alpha=0.1")
    return key, value.strip()


def parse_grid(spec: str) -> GridAxis:
    """Parse ``--grid key=v1,v2,...`` into a :class:`GridAxis` (values non-empty and distinct)."""
    key, values_text = parse_override(spec, "--grid")
    values = tuple(value.strip() for value in values_text.split(","))
    if any(not value for value in values) or len(set(values)) != len(values):
        raise InputError(f"--grid {spec!r}: allowed: distinct, non-empty comma-separated values")
    return GridAxis(key, values)


def swept_key(grid: Sequence[GridAxis]) -> str | None:
    """The key a one-axis grid of numbers sweeps (its comparison plots each metric against it); else None."""
    if len(grid) != 1:
        return None
    try:
        for value in grid[0].values:
            float(value)
    except ValueError:
        return None
    return grid[0].key


MAX_SWEEP_SEEDS = 10_000
"""Largest seed count ``--seeds N`` accepts (one train + play run per seed and grid point)."""


def parse_seeds(spec: str) -> tuple[int, ...]:
    """``"3"`` → seeds 0, 1, 2 (a count); ``"0,4,7"`` → exactly those (a list); ``"1-2"`` or ``"4-4"``
    → the seeds of that inclusive range (how one seed other than 0 is named); ranges and seeds mix
    (``"0,3-5"``). All ≥ 0 and distinct."""
    allowed = "allowed: a count N ≥ 1, or seeds ≥ 0 and ranges A-B (A ≤ B) separated by commas: 0,4,7 or 1-2 or 3-3"
    parts = [part.strip() for part in spec.split(",")]
    if not all(re.fullmatch(r"\d+(-\d+)?", part) for part in parts):
        raise InputError(f"--seeds {spec!r}: {allowed}")
    if len(parts) == 1 and "-" not in parts[0]:
        return tuple(range(ranges.check_int("--seeds", int(parts[0]), 1, MAX_SWEEP_SEEDS)))
    numbers: list[int] = []
    for part in parts:
        low, _, high = part.partition("-")
        first, last = int(low), int(high or low)
        if first > last:
            raise InputError(f"--seeds {spec!r}: range {part!r} runs backwards; {allowed}")
        for number in (first, last):
            ranges.check_seed("--seeds", number)
        if last - first >= MAX_SWEEP_SEEDS:
            raise InputError(f"--seeds {spec!r}: range {part!r} holds more than {MAX_SWEEP_SEEDS} seeds")
        numbers.extend(range(first, last + 1))
    if len(set(numbers)) != len(numbers):
        raise InputError(f"--seeds {spec!r}: allowed: distinct seeds")
    return tuple(numbers)


def safe_name_part(text: str) -> str:
    """``text`` with every run of characters outside ``[A-Za-z0-9._+-]`` replaced by ``_``."""
    return _UNSAFE.sub("_", text)


def _run_name(task: str, algo: str, overrides: Sequence[tuple[str, str]], seed: int) -> str:
    parts = [task, algo, *(f"{key}-{value}" for key, value in overrides), f"seed{seed}"]
    name = "__".join(safe_name_part(part) for part in parts)
    if name[0] in ".-":  # a leading dot hides the folder, a leading dash reads as an option
        name = "_" + name
    if len(name) > MAX_NAME_CHARS:
        digest = hashlib.sha1(name.encode()).hexdigest()[:10]
        name = f"{name[: MAX_NAME_CHARS - 12]}__{digest}"
    return name


def _options(*pairs: tuple[str, object]) -> tuple[str, ...]:
    """``--flag value`` for each pair whose value is not None (None leaves the script's default)."""
    return tuple(itertools.chain.from_iterable((flag, str(value)) for flag, value in pairs if value is not None))


def plan_sweep(
    *,
    task: str,
    algo: str,
    grid: Sequence[GridAxis],
    seeds: Sequence[int],
    out_dir: str | os.PathLike[str],
    scripts_dir: str | os.PathLike[str],
    fixed: Sequence[tuple[str, str]] = (),
    num_envs: int | None = None,
    max_iterations: int | None = None,
    device: str | None = None,
    episodes: int | None = None,
    python: str = sys.executable,
) -> list[SweepRun]:
    """All (grid point × seed) runs in grid-major, seed-minor order.

    ``fixed`` overrides go to every run and are not part of the names; a key may not be both
    fixed and swept, nor swept twice. ``num_envs`` and ``max_iterations`` go to train.py,
    ``episodes`` to play.py, ``device`` to both; None leaves the script's default.
    """
    if not seeds:
        raise InputError("--seeds: none given; allowed: a count N ≥ 1 or a list of seeds")
    keys = [axis.key for axis in grid] + [key for key, _ in fixed]
    repeated = sorted({key for key in keys if keys.count(key) > 1})
    if repeated:
        raise InputError(f"--grid/--set: key(s) {', '.join(repeated)} given more than once; allowed: each key once")
    limits = (
        ("--num-envs", num_envs, ranges.MAX_WORLDS),
        ("--max-iterations", max_iterations, ranges.MAX_ITERATIONS),
        ("--episodes", episodes, ranges.MAX_EPISODES),
    )
    for name, value, high in limits:
        if value is not None:
            ranges.check_int(name, value, 1, high)
    out = Path(out_dir)
    scripts = Path(scripts_dir)
    train_options = _options(("--num-envs", num_envs), ("--max-iterations", max_iterations), ("--device", device))
    play_options = _options(("--episodes", episodes), ("--device", device))
    runs: list[SweepRun] = []
    names: dict[str, tuple[tuple[str, str], ...]] = {}
    for point in itertools.product(*[[(axis.key, value) for value in axis.values] for axis in grid]):
        for seed in seeds:
            name = _run_name(task, algo, point, seed)
            if name in names:
                raise InputError(
                    f"--grid: points {names[name]} and {point} both give run name {name!r}; "
                    "allowed: values that differ in [A-Za-z0-9._+-]"
                )
            names[name] = point
            run_dir = out / name
            train_argv = (
                python,
                str(scripts / "train.py"),
                "--task", task,
                "--algo", algo,
                "--seed", str(seed),
                "--run-dir", str(run_dir),
                *train_options,
                *itertools.chain.from_iterable(("--set", f"{key}={value}") for key, value in (*fixed, *point)),
            )  # fmt: skip
            runs.append(
                SweepRun(
                    name=name,
                    task=task,
                    algo=algo,
                    seed=int(seed),
                    overrides=tuple(point),
                    run_dir=run_dir,
                    train_argv=train_argv,
                    play_prefix=(python, str(scripts / "play.py")),
                    play_options=("--out", str(run_dir / "eval"), *play_options),
                )
            )
    return runs


def dry_run_lines(runs: Sequence[SweepRun]) -> list[str]:
    """Shell lines of the sweep: per run a ``# name`` comment, the train and the play command."""
    lines = []
    for run in runs:
        lines.append(f"# {run.name}")
        lines.append(shlex.join(run.train_argv))
        lines.append(shlex.join(run.play_argv(run.run_dir / CHECKPOINT_PLACEHOLDER)))
    return lines


def last_checkpoint(run_dir: str | os.PathLike[str]) -> Path | None:
    """The ``model_<iteration>.pt`` with the highest iteration below ``run_dir`` (not in ``eval/``)."""
    root = Path(run_dir)
    found = [
        (int(match.group(1)), path)
        for path in root.rglob("model_*.pt")
        if (match := CHECKPOINT_NAME.fullmatch(path.name)) and (root / "eval") not in path.parents
    ]
    return max(found)[1] if found else None


def execute_run(run: SweepRun) -> RunOutcome:
    """Train then evaluate one run; never raises for a failing subprocess (the outcome says so)."""
    start = time.monotonic()

    def outcome(status: str, message: str) -> RunOutcome:
        return RunOutcome(run, status, message, time.monotonic() - start)

    if (run.eval_dir / "metrics.json").is_file():
        return outcome("skipped", f"already evaluated: {run.eval_dir / 'metrics.json'}")
    run.run_dir.mkdir(parents=True, exist_ok=True)
    point = {"task": run.task, "algo": run.algo, "seed": run.seed, "variant": run.variant,
             "overrides": dict(run.overrides)}  # fmt: skip
    write_text_atomic(run.run_dir / SWEEP_POINT_FILE, json.dumps(point, indent=2) + "\n")
    if (code := run_logged(run.train_argv, run.run_dir / "train.log")) != 0:
        return outcome("failed", f"train.py exited with {code}; see {run.run_dir / 'train.log'}")
    checkpoint = last_checkpoint(run.run_dir)
    if checkpoint is None:
        return outcome("failed", f"train.py wrote no model_*.pt in {run.run_dir}")
    if (code := run_logged(run.play_argv(checkpoint), run.run_dir / "play.log")) != 0:
        return outcome("failed", f"play.py exited with {code}; see {run.run_dir / 'play.log'}")
    if not (run.eval_dir / "metrics.json").is_file():
        return outcome("failed", f"play.py wrote no {run.eval_dir / 'metrics.json'}")
    return outcome("ok", str(run.eval_dir / "metrics.json"))


def execute_sweep(runs: Sequence[SweepRun], parallel: int = 1) -> list[RunOutcome]:
    """Run every :class:`SweepRun`, ``parallel`` at a time; outcomes come back in plan order.

    A progress bar shows on a terminal only; each failure is reported as one stderr line as it
    happens, and the sweep goes on with the other runs.
    """
    if parallel < 1:
        raise InputError(f"--parallel {parallel}: allowed: an integer ≥ 1")
    stop_children_on_sigterm()
    outcomes: dict[str, RunOutcome] = {}
    with (
        ThreadPoolExecutor(max_workers=parallel) as pool,
        tqdm(total=len(runs), desc="sweep", unit="run", disable=not sys.stderr.isatty()) as bar,
    ):
        futures = [pool.submit(execute_run, run) for run in runs]
        for future in as_completed(futures):
            result = future.result()
            outcomes[result.run.name] = result
            if result.status == "failed":
                tqdm.write(f"sweep: {result.run.name}: {result.message}", file=sys.stderr)
            bar.update(1)
    return [outcomes[run.name] for run in runs]
