"""Multi-seed comparison of evaluated runs: mean ± 95% CI tables (Markdown, CSV), a Pareto plot, sweeps.

Runs (read by :mod:`legged_firl.eval.runs`, where the report format is described) are grouped by
(task, algo, variant) and every metric is summarised over seeds as ``mean ± t₀.₉₇₅(n−1)·s/√n``
(``s`` the sample standard deviation); with one seed the CI is NaN, shown as ``–``. With a
baseline algorithm, every metric except rates and counts (:data:`RAW_METRICS`, which are already
on a common scale) is also divided, per task, by the baseline's mean, as the paper reports it; the
CI divides the same way (the baseline mean is treated as a constant). A baseline mean of zero
makes that metric's normalised value NaN (``–``).

With ``sweep`` (a ``--set`` key such as ``algo.alpha`` or ``cost.eta``), each run's value of that
setting is read from train.py's ``config.json`` (:func:`~legged_firl.eval.runs.swept_value`), so
the runs trained with the default count as the default's point. Each method (task, algo) becomes
one line over the values, drawn per metric as ``sweep_<metric>.png`` (raw values: mean ± 95% CI
and every seed) and written out per seed in ``sweep.csv``; two groups of one method at the same
value are refused (a grid over two settings: compare one slice at a time). ``sweep="iteration"``
sweeps the checkpoint instead: the value is the report's ``run.iteration``, and the evaluations of
one run's checkpoints become the groups ``algo [iteration=N]`` — an evaluated learning curve.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from legged_firl.atomic import write_text_atomic
from legged_firl.errors import InputError
from legged_firl.eval.plots import ParetoPoint, SweepPoint, pareto_png, sweep_png
from legged_firl.eval.runs import (
    ITERATION,
    SWEEP_POINT_FILE,
    RunResult,
    flatten_metrics,
    load_run,
    read_json,
    swept_value,
)

__all__ = [
    # defined in legged_firl.eval.runs, importable from here too (the study reads runs through this module)
    "ITERATION",
    "SWEEP_POINT_FILE",
    "RunResult",
    "flatten_metrics",
    "load_run",
    "read_json",
    # comparing them
    "DEFAULT_METRICS",
    "RAW_METRICS",
    "PARETO_AXES",
    "MetricStat",
    "GroupSummary",
    "Comparison",
    "mean_ci95",
    "compare_runs",
    "to_markdown",
    "to_csv",
    "pareto_points",
    "sweep_csv",
    "sweep_lines",
    "write_comparison",
]

DEFAULT_METRICS: tuple[str, ...] = (
    "success_rate",
    "fall_rate",
    "energy_per_m",
    "cost_of_transport",
    "mean_cost",
    "cvar_cost",
    "cvar_impact_force",
    "torque_p95",
    "cvar_max_pitch",
    "cvar_max_roll",
    "estimator_error_deg.mean",
)
"""Columns of the table when ``metrics`` is not given."""

RAW_METRICS: frozenset[str] = frozenset({"episodes", "alpha", "success_rate", "fall_rate", "timeout_rate"})
"""Metrics never normalised to the baseline (besides every ``failures.*`` count and ``route.*`` figure)."""

PARETO_AXES: tuple[str, str] = ("energy_per_m", "cvar_cost")
"""Metrics on the Pareto plot's x and y axes."""


@dataclass(frozen=True)
class MetricStat:
    """Mean and 95% CI half-width of one metric over ``n`` seeds."""

    mean: float
    ci95: float
    """NaN when ``n < 2``."""
    n: int


@dataclass(frozen=True)
class GroupSummary:
    """All seeds of one method on one task."""

    task: str
    algo: str
    variant: str
    label: str
    seeds: tuple[int, ...]
    stats: dict[str, MetricStat]
    """Raw statistics of every metric present in the group's runs."""
    normalised: dict[str, MetricStat] | None
    """Statistics divided by the task's baseline mean (``RAW_METRICS`` unchanged); None without baseline."""
    per_seed: dict[str, tuple[float, ...]] = dataclasses.field(default_factory=dict)
    """Each metric of each seed, in the order of ``seeds`` (NaN where a report lacks it)."""
    sweep_value: float | None = None
    """The swept setting's value of these runs; None when the comparison is not a sweep."""


@dataclass(frozen=True)
class Comparison:
    """The result of :func:`compare_runs`."""

    metrics: tuple[str, ...]
    """Table columns."""
    baseline: str | None
    groups: tuple[GroupSummary, ...]
    """Sorted by task, then label (a sweep's: by task, algo, then value)."""
    sweep: str | None = None
    """The swept ``--set`` key; None for a plain comparison."""
    per_seed: tuple[str, ...] = ()
    """Metrics (among ``metrics``) also tabulated seed by seed, with their lowest and highest seed."""


def mean_ci95(values: Sequence[float]) -> MetricStat:
    """Mean ± ``t.ppf(0.975, n−1)·s/√n`` of ``values`` (Student t, sample std); CI NaN for one value."""
    array = np.asarray(values, dtype=np.float64)
    n = int(array.size)
    if n == 0:
        return MetricStat(math.nan, math.nan, 0)
    if n == 1:
        return MetricStat(float(array[0]), math.nan, 1)
    half_width = stats.t.ppf(0.975, n - 1) * np.std(array, ddof=1) / math.sqrt(n)
    return MetricStat(float(array.mean()), float(half_width), n)


def _check_one_ruler(runs: list[RunResult]) -> None:
    """Runs of one task must have been scored with one yardstick cost (reports that name theirs)."""
    first: dict[str, RunResult] = {}
    for run in runs:
        if run.yardstick is None:
            continue
        other = first.setdefault(run.task, run)
        theirs = other.yardstick or {}
        if theirs != run.yardstick:
            differ = sorted(
                key for key in theirs.keys() | run.yardstick.keys() if theirs.get(key) != run.yardstick.get(key)
            )
            raise InputError(
                f"{run.path}: scored with another yardstick cost than {other.path} (differs in "
                f"{', '.join(differ) or 'keys'}); evaluate every run of task {run.task!r} with the same cost.* settings"
            )


def _summarise(runs: list[RunResult]) -> dict[str, MetricStat]:
    keys = sorted({key for run in runs for key in run.metrics})
    return {key: mean_ci95([run.metrics[key] for run in runs if key in run.metrics]) for key in keys}


def _normalise(summary: dict[str, MetricStat], reference: dict[str, MetricStat]) -> dict[str, MetricStat]:
    result: dict[str, MetricStat] = {}
    for key, stat in summary.items():
        if key in RAW_METRICS or key.startswith(("failures.", "route.")):
            result[key] = stat
            continue
        ref = reference.get(key)
        if ref is None or not math.isfinite(ref.mean) or ref.mean == 0.0:
            result[key] = MetricStat(math.nan, math.nan, stat.n)
        else:
            result[key] = MetricStat(stat.mean / ref.mean, stat.ci95 / abs(ref.mean), stat.n)
    return result


def _resolve_baseline(
    baseline: str, groups: dict[tuple[str, str, str], list[RunResult]]
) -> dict[str, tuple[str, str, str]]:
    """Map each task to the group key of its baseline (an algo name, or a label ``algo [variant]``)."""
    allowed = sorted({runs[0].label for runs in groups.values()} | {key[1] for key in groups})
    if baseline not in allowed:
        raise InputError(f"--baseline {baseline!r} is not a method of these runs; allowed: {', '.join(allowed)}")
    by_task: dict[str, tuple[str, str, str]] = {}
    for task in sorted({key[0] for key in groups}):
        exact = [key for key, runs in groups.items() if key[0] == task and runs[0].label == baseline]
        matches = exact or [key for key in groups if key[0] == task and key[1] == baseline]
        if not matches:
            raise InputError(f"--baseline {baseline!r} has no runs on task {task!r}; give runs of it for every task")
        if len(matches) > 1:
            labels = ", ".join(repr(groups[key][0].label) for key in matches)
            raise InputError(f"--baseline {baseline!r} is ambiguous on task {task!r}; allowed: one of {labels}")
        by_task[task] = matches[0]
    return by_task


def _sweep_values(key: str, groups: dict[tuple[str, str, str], list[RunResult]]) -> dict[tuple[str, str, str], float]:
    """Each group's value of the swept ``key``: one per group, and one group per (task, algo) and value."""
    values: dict[tuple[str, str, str], float] = {}
    taken: dict[tuple[str, str, float], str] = {}
    for group_key, runs in groups.items():
        found = {run.path: swept_value(run, key) for run in runs}
        if len(set(found.values())) > 1:
            listed = ", ".join(f"{path}: {value:g}" for path, value in found.items())
            raise InputError(
                f"--sweep {key}: the seeds of {runs[0].label!r} differ ({listed}); allowed: one value a method"
            )
        value = next(iter(found.values()))
        other = taken.setdefault((group_key[0], group_key[1], value), runs[0].label)
        if other != runs[0].label:
            raise InputError(
                f"--sweep {key}: {other!r} and {runs[0].label!r} on task {group_key[0]!r} both have {key}={value:g}; "
                "allowed: one group per value (a grid over two settings: compare one slice at a time)"
            )
        values[group_key] = value
    return values


def compare_runs(
    run_dirs: Sequence[str | os.PathLike[str]],
    metrics: Sequence[str] | None = None,
    baseline: str | None = None,
    sweep: str | None = None,
    per_seed: Sequence[str] = (),
) -> Comparison:
    """Load ``run_dirs``, group them by (task, algo, variant) and summarise every metric over seeds.

    With ``sweep``, each group also gets its value of that ``--set`` key (module docstring); ``per_seed``
    names columns the Markdown also lists seed by seed, lowest and highest (a rule that reads a worst seed).
    Raises :class:`~legged_firl.errors.InputError` for a directory without a report, a report
    without a valid ``"run"`` field, the same (task, algo, variant, seed) twice, a metric in no
    report, a baseline that is not one of the runs' methods, or a swept setting that cannot be read.
    """
    if not run_dirs:
        raise InputError("RUN_DIRS: none given; allowed: one or more run directories")
    runs = [load_run(run_dir) for run_dir in run_dirs]
    _check_one_ruler(runs)
    if sweep == ITERATION:  # each checkpoint its own group, its seeds pooled
        runs = [
            dataclasses.replace(
                run, variant=",".join(filter(None, [run.variant, f"{ITERATION}={swept_value(run, sweep):g}"]))
            )
            for run in runs
        ]
    groups: dict[tuple[str, str, str], list[RunResult]] = {}
    seen: dict[tuple[str, str, str, int], Path] = {}
    for run in runs:
        identity = (run.task, run.algo, run.variant, run.seed)
        if identity in seen:
            raise InputError(
                f"{run.path}: same task/algo/variant/seed {identity} as {seen[identity]}; give each run once"
            )
        seen[identity] = run.path
        groups.setdefault((run.task, run.algo, run.variant), []).append(run)
    available = sorted({key for run in runs for key in run.metrics})
    if metrics is None:
        columns = tuple(key for key in DEFAULT_METRICS if key in available)
    else:
        if not metrics:
            raise InputError(f"--metrics: empty; allowed: comma-separated keys among {', '.join(available)}")
        unknown = [key for key in metrics if key not in available]
        if unknown:
            raise InputError(f"--metrics {','.join(unknown)}: not in the reports; allowed: {', '.join(available)}")
        columns = tuple(metrics)
    if unlisted := [key for key in per_seed if key not in columns]:
        raise InputError(f"per_seed {','.join(unlisted)}: not a table column; allowed: {', '.join(columns)}")
    summaries = {key: _summarise(group) for key, group in groups.items()}
    baseline_of_task = _resolve_baseline(baseline, groups) if baseline is not None else {}
    swept = _sweep_values(sweep, groups) if sweep is not None else {}
    if sweep is not None:
        order = sorted(groups, key=lambda k: (k[0], k[1], swept[k]))
    else:
        order = sorted(groups, key=lambda k: (k[0], groups[k][0].label))
    result = []
    for key in order:
        group = sorted(groups[key], key=lambda run: run.seed)
        normalised = _normalise(summaries[key], summaries[baseline_of_task[key[0]]]) if baseline is not None else None
        result.append(
            GroupSummary(
                task=key[0],
                algo=key[1],
                variant=key[2],
                label=group[0].label,
                seeds=tuple(run.seed for run in group),
                stats=summaries[key],
                normalised=normalised,
                per_seed={name: tuple(run.metrics.get(name, math.nan) for run in group) for name in columns},
                sweep_value=swept.get(key),
            )
        )
    return Comparison(metrics=columns, baseline=baseline, groups=tuple(result), sweep=sweep, per_seed=tuple(per_seed))


def _shown(group: GroupSummary) -> dict[str, MetricStat]:
    return group.normalised if group.normalised is not None else group.stats


def _fmt(value: float) -> str:
    return "–" if not math.isfinite(value) else f"{value:.4g}"


def to_markdown(comparison: Comparison) -> str:
    """The table as GitHub Markdown: one row per (task, method), cells ``mean ± ci95``."""
    lines = []
    if comparison.baseline is not None:
        lines.append(
            f"Values normalised per task to the mean of `{comparison.baseline}` (rates unnormalised); "
            "mean ± 95% CI over seeds (Student t)."
        )
    else:
        lines.append("Mean ± 95% CI over seeds (Student t); – where undefined (one seed).")
    lines.append("")
    swept = [comparison.sweep] if comparison.sweep is not None else []
    lines.append("| task | method | seeds | " + " | ".join([*swept, *comparison.metrics]) + " |")
    lines.append("|" + "---|" * (3 + len(swept) + len(comparison.metrics)))
    for group in comparison.groups:
        shown = _shown(group)
        cells = [f"{group.sweep_value:g}"] if group.sweep_value is not None else []
        for key in comparison.metrics:
            stat = shown.get(key, MetricStat(math.nan, math.nan, 0))
            cells.append(f"{_fmt(stat.mean)} ± {_fmt(stat.ci95)}")
        lines.append(f"| {group.task} | {group.label} | {len(group.seeds)} | " + " | ".join(cells) + " |")
    if comparison.per_seed:
        lines += ["", "Seed by seed (raw values), with the lowest and highest seed:", ""]
        lines += ["| task | method | metric | seed: value | lowest | highest |", "|---|---|---|---|---|---|"]
        for group in comparison.groups:
            for key in comparison.per_seed:
                values = group.per_seed[key]
                listed = ", ".join(f"{seed}: {_fmt(value)}" for seed, value in zip(group.seeds, values, strict=True))
                finite = [value for value in values if math.isfinite(value)]
                low, high = (_fmt(min(finite)), _fmt(max(finite))) if finite else ("–", "–")
                lines.append(f"| {group.task} | {group.label} | {key} | {listed} | {low} | {high} |")
    return "\n".join(lines) + "\n"


def to_csv(comparison: Comparison) -> str:
    """The table as CSV: ``task, algo, variant, n_seeds, seeds`` then ``<m>_mean, <m>_ci95`` per metric
    and, with a baseline, ``<m>_norm_mean, <m>_norm_ci95``; an undefined value is an empty cell."""
    header = ["task", "algo", "variant", "n_seeds", "seeds"]
    for key in comparison.metrics:
        header += [f"{key}_mean", f"{key}_ci95"]
    if comparison.baseline is not None:
        for key in comparison.metrics:
            header += [f"{key}_norm_mean", f"{key}_norm_ci95"]
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    missing = MetricStat(math.nan, math.nan, 0)
    for group in comparison.groups:
        row: list[Any] = [group.task, group.algo, group.variant, len(group.seeds), " ".join(map(str, group.seeds))]
        tables = [group.stats] + ([group.normalised] if group.normalised is not None else [])
        for table in tables:
            for key in comparison.metrics:
                stat = table.get(key, missing)
                row += ["" if not math.isfinite(v) else repr(v) for v in (stat.mean, stat.ci95)]
        writer.writerow(row)
    return buffer.getvalue()


def pareto_points(comparison: Comparison) -> list[ParetoPoint]:
    """One :class:`ParetoPoint` per group on :data:`PARETO_AXES` (normalised with a baseline)."""
    points = []
    missing = MetricStat(math.nan, math.nan, 0)
    for group in comparison.groups:
        shown = _shown(group)
        x, y = (shown.get(key, missing) for key in PARETO_AXES)
        points.append(ParetoPoint(f"{group.task} / {group.label}", x.mean, x.ci95, y.mean, y.ci95))
    return points


def sweep_csv(comparison: Comparison) -> str:
    """A sweep per seed, one row per (method, value, seed, metric): ``task, algo, label, <key>, seed, metric, value``."""
    if comparison.sweep is None:
        raise InputError("sweep_csv: the comparison is not a sweep; allowed: compare_runs(..., sweep=KEY)")
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["task", "algo", "label", comparison.sweep, "seed", "metric", "value"])
    for group in comparison.groups:
        for metric in comparison.metrics:
            for seed, value in zip(group.seeds, group.per_seed.get(metric, ()), strict=True):
                shown = "" if not math.isfinite(value) else repr(value)
                writer.writerow([group.task, group.algo, group.label, repr(group.sweep_value), seed, metric, shown])
    return buffer.getvalue()


def sweep_lines(comparison: Comparison, metric: str) -> dict[str, list[SweepPoint]]:
    """One line per (task, algo) of a sweep: a :class:`SweepPoint` per value, raw (not normalised)."""
    lines: dict[str, list[SweepPoint]] = {}
    missing = MetricStat(math.nan, math.nan, 0)
    for group in comparison.groups:
        if group.sweep_value is None:
            continue
        stat = group.stats.get(metric, missing)
        seeds = tuple(v for v in group.per_seed.get(metric, ()) if math.isfinite(v))
        point = SweepPoint(group.sweep_value, stat.mean, stat.ci95, seeds)
        lines.setdefault(f"{group.task} / {group.algo}", []).append(point)
    return lines


def write_comparison(out_dir: str | os.PathLike[str], comparison: Comparison) -> str:
    """Write ``compare.md``, ``compare.csv``, (when both axes exist) ``pareto.png`` and, for a sweep,
    ``sweep.csv`` and ``sweep_<metric>.png`` per metric with values; return the Markdown."""
    out = Path(out_dir)
    markdown = to_markdown(comparison)
    write_text_atomic(out / "compare.md", markdown)
    write_text_atomic(out / "compare.csv", to_csv(comparison))
    if comparison.sweep is not None:
        write_text_atomic(out / "sweep.csv", sweep_csv(comparison))
        for metric in comparison.metrics:
            lines = sweep_lines(comparison, metric)
            if any(math.isfinite(p.mean) for points in lines.values() for p in points):
                sweep_png(out / f"sweep_{metric}.png", lines, x_label=comparison.sweep, y_label=metric)
    points = [p for p in pareto_points(comparison) if math.isfinite(p.x) and math.isfinite(p.y)]
    if points:
        suffix = f" / {comparison.baseline}" if comparison.baseline is not None else ""
        pareto_png(
            out / "pareto.png",
            points,
            x_label=f"energy per metre{suffix or ' (J/m)'}",
            y_label=f"CVaR of episode cost{suffix}",
        )
    return markdown
