"""A task's training budget, found by PPO's runs and generated from their committed summaries (``[[budget]]``).

The second round's rule (docs/study-plan.md "Budget per task"): the iteration count at which PPO first reaches
``threshold`` of one eval-row metric, the largest over the seeds, times ``margin``, rounded up to whole
iterations; the same budget for every method on the task. A run's evaluated checkpoints
(``checkpoints/itN/``: ``model_N.pt``, which has trained N + 1 iterations) and its final checkpoint (``eval/``)
are read in order of iterations, and a seed's first crossing is the first of them at or above the threshold, so
it is known only to the checkpoints' spacing. Spec, in docs/results/study.toml::

    [[budget]]
    out = "ramp_climb_budget"                    # docs/results/<out>/budget.md
    task = "ramp_climb"
    results = ["results/ramp_climb_budget"]
    method = "ppo"
    seeds = [0, 1, 2]
    metric = "success_rate"                      # a number of each evaluation's metrics.json
    threshold = 0.9
    margin = 1.25

No budget is written while a seed's run is missing or has not crossed; the table says which. A budget run is of
the task file's own settings (a run trained with ``--set`` is refused). ``study.py run --env-steps budget`` trains
each task for its budget (:func:`task_budget`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from legged_firl.errors import InputError
from legged_firl.eval.compare import read_json
from legged_firl.study.layout import CHECKPOINTS_DIR, DONE_FILE, pooled_runs
from legged_firl.study.stats import read_metric

BUDGET_FILE = "budget.md"
BUDGET_KEYS = frozenset({"out", "task", "results", "method", "seeds", "metric", "threshold", "margin"})


@dataclass(frozen=True)
class Curve:
    """One seed's evaluated checkpoints: (iterations trained, the metric), in order."""

    seed: int
    points: tuple[tuple[int, float], ...]
    steps_per_iteration: int
    card: str
    commit: str

    def first_crossing(self, threshold: float) -> int | None:
        return next((iterations for iterations, value in self.points if value >= threshold), None)


def _budget_runs(root: Path, spec: Mapping[str, Any]) -> list[tuple[int, Path]]:
    """The result folders of ``spec``'s budget runs that are there, as (seed, folder), seed order."""
    if unknown := set(spec) - BUDGET_KEYS:
        raise InputError(f"[[budget]] {sorted(unknown)}: allowed: {', '.join(sorted(BUDGET_KEYS))}")
    runs = []
    for (task, method, seed_name), run in sorted(
        pooled_runs([root / path for path in spec["results"]], allow_empty=True).items()
    ):
        seed = int(seed_name.removeprefix("seed"))
        if (task, method) == (spec["task"], spec["method"]) and seed in spec["seeds"]:
            runs.append((seed, run))
    return sorted(runs)


def load_curves(root: Path, spec: Mapping[str, Any]) -> dict[int, Curve]:
    """The budget runs of ``spec`` that are there, by seed (a seed not run is absent)."""
    curves = {}
    for seed, run in _budget_runs(root, spec):
        done = read_json(run / DONE_FILE)
        if sets := done.get("extra_sets"):
            raise InputError(f"{run}: trained with --set {sets}; allowed: a budget run of the task's own settings")
        points = [(int(done["iterations"]), read_metric(run, f"eval.{spec['metric']}"))]
        for iteration in done.get("checkpoint_evals", {}):
            points.append((int(iteration) + 1, read_metric(run, f"{CHECKPOINTS_DIR}/it{iteration}.{spec['metric']}")))
        steps, iterations = int(done["env_steps"]), int(done["iterations"])
        if steps % iterations:
            raise InputError(f"{run / DONE_FILE}: {steps} env steps are not whole iterations of {iterations}")
        curves[seed] = Curve(
            seed, tuple(sorted(points)), steps // iterations, done.get("card", ""), done.get("commit", "")
        )
    return curves


def budget_iterations(curves: Mapping[int, Curve], spec: Mapping[str, Any]) -> int | None:
    """⌈margin × the largest first crossing⌉ iterations; None while a seed is missing or has not crossed."""
    crossings = [curves[seed].first_crossing(spec["threshold"]) if seed in curves else None for seed in spec["seeds"]]
    if any(crossing is None for crossing in crossings):
        return None
    steps = {curve.steps_per_iteration for curve in curves.values()}
    if len(steps) != 1:
        raise InputError(f"[[budget]] {spec['out']!r}: its runs differ in env steps per iteration {sorted(steps)}")
    # The product is rounded to 12 digits first, so that 1.25 × 4 is 5, not the 5.000000000000001 of float arithmetic.
    return math.ceil(round(spec["margin"] * max(c for c in crossings if c is not None), 12))


def budget_markdown(spec: Mapping[str, Any], curves: Mapping[int, Curve]) -> str:
    """Each seed's evaluated checkpoints and first crossing, and the budget, as Markdown."""
    threshold = spec["threshold"]
    lines = [
        f"# The `{spec['task']}` budget",
        "",
        f"{spec['method']}'s `{spec['metric']}` at the eval row per evaluated checkpoint (iterations trained), seeds "
        f"{', '.join(map(str, spec['seeds']))}; the budget is {spec['margin']:g} × the largest first crossing of "
        f"{threshold:g}, rounded up to whole iterations (generated by `python scripts/study.py report` from the "
        "committed summaries).",
        "",
        "| seed | evaluated checkpoints: iterations → value | first crossing | card, commit |",
        "|---|---|---|---|",
    ]
    for seed in spec["seeds"]:
        curve = curves.get(seed)
        if curve is None:
            lines.append(f"| {seed} | not run | – | – |")
            continue
        points = ", ".join(f"{iterations} → {value:.4g}" for iterations, value in curve.points)
        crossing = curve.first_crossing(threshold)
        first = "not reached" if crossing is None else f"{crossing} iterations"
        lines.append(f"| {seed} | {points} | {first} | {curve.card or '–'}, {curve.commit or '–'} |")
    lines.append("")
    iterations = budget_iterations(curves, spec)
    if iterations is None:
        lacking = [
            str(seed) for seed in spec["seeds"] if seed not in curves or curves[seed].first_crossing(threshold) is None
        ]
        lines.append(
            f"**No budget yet**: seed{'s' if len(lacking) > 1 else ''} {', '.join(lacking)} not run or not crossed."
        )
    else:
        steps = _env_steps(curves, iterations)
        lines.append(f"**Budget: {iterations} iterations = {steps:,} env steps** for every method on `{spec['task']}`.")
    return "\n".join(lines) + "\n"


def budget_env_steps(curves: Mapping[int, Curve], spec: Mapping[str, Any]) -> int | None:
    """The budget in env steps (its iterations at the budget runs' env steps per iteration); None while not found."""
    iterations = budget_iterations(curves, spec)
    return None if iterations is None else _env_steps(curves, iterations)


def _env_steps(curves: Mapping[int, Curve], iterations: int) -> int:
    return iterations * next(iter(curves.values())).steps_per_iteration  # one rate: budget_iterations checks it


def _task_spec(root: Path, task: str) -> Mapping[str, Any]:
    from legged_firl.study.publish import SPEC_FILE, load_spec  # publish imports this module

    specs = [spec for spec in load_spec(root / SPEC_FILE).get("budget", []) if spec["task"] == task]
    if not specs:
        raise InputError(f"{task!r} has no [[budget]] in {SPEC_FILE}")
    return specs[0]


def task_budget(root: Path, task: str) -> int:
    """``task``'s budget in env steps, from its ``[[budget]]`` in the study's spec (``study.py run --env-steps budget``)."""
    spec = _task_spec(root, task)
    steps = budget_env_steps(load_curves(root, spec), spec)
    if steps is None:
        raise InputError(
            f"{task!r} has no budget yet (docs/results/{spec['out']}/{BUDGET_FILE} says which seeds it lacks)"
        )
    return steps


def budget_task_config(root: Path, task: str) -> dict[str, Any]:
    """The task settings ``task``'s budget runs trained with (train.py's ``config.json`` ``task``), which every
    comparison run at that budget must share (docs/study-plan.md: the tasks are held fixed)."""
    spec = _task_spec(root, task)
    configs = [read_json(run / "config.json").get("task") for _, run in _budget_runs(root, spec)]
    if not configs:
        raise InputError(f"{task!r}'s budget runs are not there ({', '.join(spec['results'])})")
    if any(config != configs[0] for config in configs):
        raise InputError(f"{task!r}'s budget runs differ in their task settings; allowed: runs of one task file")
    return configs[0]
