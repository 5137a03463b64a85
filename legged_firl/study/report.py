"""Tables and figures of the study's finished runs (``scripts/study.py report``).

Per task and evaluation condition (``RESULTS/<task>/<method>/seed<S>/<condition>/metrics.json``):
``OUT/<task>/<condition>/raw/`` and ``.../vs_ppo/`` hold :mod:`legged_firl.eval.compare`'s
``compare.md``, ``compare.csv`` and ``pareto.png`` (raw, and normalised to PPO where PPO has runs),
and ``.../route/`` the route table (:data:`ROUTE_METRICS`, where play.py reported them);
per task, ``OUT/<task>/curves.png`` plots success rate and the per-step yardstick cost against env
steps, mean over seeds with the min-max band, and where runs have checkpoint evaluations
(``study.py run --checkpoints``), ``OUT/<task>/checkpoints/`` holds the evaluated learning curve:
:data:`CHECKPOINT_METRICS` per checkpoint iteration, the final checkpoint's eval condition last
(``compare.md``, ``sweep.csv``, ``sweep_<metric>.png``); ``OUT/<task>/runs.md`` and ``runs.csv`` list every
run on one row (success / falls per condition and checkpoint). ``OUT/README.md`` gathers the tables and the runs'
budgets; its text is returned. Several results folders report as one (a study continued in
another folder, e.g. the baselines of a longer budget next to the run they are compared with).

Everything is read from the runs' committed summaries (:mod:`legged_firl.study.layout`), never from
their raw files, so the same summaries give the same tables byte for byte. ``figures=False`` writes
the tables only (the figures are the same data drawn; a test regenerates the tables quickly).
"""

from __future__ import annotations

import csv
import io
import json
import os
import subprocess
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from legged_firl.atomic import write_text_atomic
from legged_firl.eval.compare import (
    ITERATION,
    Comparison,
    compare_runs,
    flatten_metrics,
    load_run,
    read_json,
    sweep_csv,
    to_csv,
    to_markdown,
    write_comparison,
)
from legged_firl.eval.curves import overlay_png, panels_with_data
from legged_firl.study.layout import (
    CHECKPOINT_CONDITION,
    CHECKPOINTS_DIR,
    CONDITIONS,
    CURVE_PANELS,
    DONE_FILE,
    HARDER,
    HARDER_SLOPE_DEG,
    SCALARS_FILE,
    STEPS_PER_ENV,
    pooled_runs,
    variant_name,
)

REPORT_METRICS: tuple[str, ...] = (
    "success_rate",
    "fall_rate",
    "timeout_rate",
    "energy_per_m",
    "cost_per_m",
    "cvar_cost",
    "cvar_cost_timeout_charged",
    "cvar_impact_force",
    "torque_p95",
    "speed_mps.mean",
    "training_return.finsler_cost_mean",
    "training_return.finsler_cost_cvar",
)
"""Table columns: the issue's set plus time-outs, cost per metre, the CVaR cost with time-outs
charged M as well, speed (a policy that stands still has a low episode cost but a high cost
per metre), and the mean and CVaR₀.₁ of the episode return with the Finsler cost (higher is better:
the objectives of PPO and of the CVaR methods, on one reward; reports before it have no column)."""
ROUTE_METRICS: tuple[str, ...] = ("route.off_line_share", "route.max_abs_lateral_m.mean", "route.heading_abs_deg")
"""Columns of the route table (play.py's ``route``: share of episodes more than 1 m off the
start→goal line, mean largest excursion from it, mean heading of the motion to it)."""
CHECKPOINT_METRICS: tuple[str, ...] = (
    "success_rate",
    "fall_rate",
    "timeout_rate",
    "cvar_cost",
    "energy_per_m",
    "speed_mps.mean",
    "progress_m_mean",
)
"""Columns (and ``sweep_<metric>.png`` figures) of the evaluated learning curve, where reported."""


def _read_curve(path: Path) -> dict[str, np.ndarray]:
    with open(path, encoding="utf-8", newline="") as handle:
        rows = list(csv.DictReader(handle))
    columns: dict[str, np.ndarray] = {}
    for key in rows[0] if rows else []:
        columns[key] = np.array([float(row[key]) if row[key] != "" else np.nan for row in rows])
    return columns


def _curves_by_method(runs: Sequence[Path]) -> dict[str, list[tuple[np.ndarray, dict[str, np.ndarray]]]]:
    """Per method, each run's (env steps, scalars) from its summary's :data:`SCALARS_FILE`."""
    by_method: dict[str, list[tuple[np.ndarray, dict[str, np.ndarray]]]] = {}
    for run in runs:
        info = read_json(run / DONE_FILE)
        scalars = run / SCALARS_FILE
        if not scalars.is_file():
            continue
        curve = _read_curve(scalars)
        if "iteration" not in curve:
            continue
        steps = (curve["iteration"] + 1) * info["num_envs"] * STEPS_PER_ENV
        by_method.setdefault(info["method"], []).append((steps, curve))
    return by_method


def write_tables(out_dir: Path, comparison: Comparison, figures: bool = True) -> str:
    """compare.py's files for ``comparison`` under ``out_dir``: with ``figures``, its PNGs too; the Markdown."""
    if figures:
        return write_comparison(out_dir, comparison)
    markdown = to_markdown(comparison)
    write_text_atomic(out_dir / "compare.md", markdown)
    write_text_atomic(out_dir / "compare.csv", to_csv(comparison))
    if comparison.sweep is not None:
        write_text_atomic(out_dir / "sweep.csv", sweep_csv(comparison))
    return markdown


def write_report(
    results_root: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    figures: bool = True,
    published_as: str | os.PathLike[str] | None = None,
) -> str:
    """Write every table and figure of the finished runs under ``out_dir``; return ``OUT/README.md``'s text.

    ``results_root`` is one results folder or several, pooled (a run of one task, method and seed
    in two of them is refused). ``published_as``: the folder these tables stand for where ``out_dir`` is a
    scratch copy (a check that regenerates them); whether git keeps a figure is read there (:func:`figure_ref`)."""
    roots = [results_root] if isinstance(results_root, (str, os.PathLike)) else list(results_root)
    runs = list(pooled_runs(roots).values())
    out = Path(out_dir)
    home = Path(published_as) if published_as is not None else out
    lines = [
        "# Study tables (generated by `python scripts/study.py report`)",
        "",
        "Mean ± 95 % CI over seeds (Student t; `–` with one seed). The yardstick cost is the same ruler",
        "for every method: true terrain normals and the failure cost M per fall (`cvar_cost`, the",
        "paper's Def. F.1); `cvar_cost_timeout_charged` charges M for every time-out as well.",
        "",
        "## Runs",
        "",
        "| task | method | seeds | env steps per run | worlds | card | commit |",
        "|---|---|---|---|---|---|---|",
    ]
    infos = [read_json(run / DONE_FILE) for run in runs]
    groups: dict[tuple[str, str], list[dict]] = {}
    for info in infos:
        groups.setdefault((info["task"], info["method"]), []).append(info)
    for (task, method), members in sorted(groups.items()):
        seeds = ", ".join(str(m["seed"]) for m in sorted(members, key=lambda m: m["seed"]))
        budgets = ", ".join(sorted({f"{m['env_steps']:,}" for m in members}))
        worlds = ", ".join(sorted({str(m["num_envs"]) for m in members}))
        cards = ", ".join(sorted({m.get("card", "") for m in members}))
        commits = ", ".join(sorted({m.get("commit", "") for m in members}))
        lines.append(f"| {task} | {method} | {seeds} | {budgets} | {worlds} | {cards} | {commits} |")
    for task in sorted({info["task"] for info in infos}):
        task_runs = [run for run, info in zip(runs, infos) if info["task"] == task]
        differing = differing_task_settings(task_runs)
        if differing:
            lines += ["", f"**{task}: the runs' task settings differ** (not one env for every method):", ""]
            lines += [f"- `{key}`: {values}" for key, values in differing.items()]
        by_method = _curves_by_method(task_runs)  # the training curves of the task's runs, read once
        if panels_with_data(by_method, CURVE_PANELS):
            if figures:
                overlay_png(out / task / "curves.png", by_method, CURVE_PANELS)
            lines += ["", f"Training curves: {figure_ref(home, f'{task}/curves.png')}"]
        lines += _checkpoint_curves(task, task_runs, out, figures, home)
        lines += _per_run_table(task, task_runs, out)
        for condition in CONDITIONS:
            dirs = [run / condition for run in task_runs if (run / condition / "metrics.json").is_file()]
            if not dirs:
                continue
            specs = " ".join(CONDITIONS[condition]) or "the task's eval row"
            if HARDER in CONDITIONS[condition]:
                rest = " ".join(spec for spec in CONDITIONS[condition] if spec != HARDER)
                specs = f"the eval row + 1; a planar slope {HARDER_SLOPE_DEG:g}° steeper" + (
                    f"; {rest}" if rest else ""
                )
            lines += ["", f"## {task}: {condition} ({specs})", ""]
            available = _available_metrics(dirs)
            metrics = [key for key in REPORT_METRICS if key in available]
            raw = compare_runs(dirs, metrics=metrics)
            write_tables(out / task / condition / "raw", raw, figures)
            lines += [to_markdown(raw).rstrip(), ""]
            methods = {read_json(d.parent / DONE_FILE)["method"] for d in dirs}
            if "ppo" in methods and len(methods) > 1:
                normalised = compare_runs(dirs, metrics=metrics, baseline="ppo")
                write_tables(out / task / condition / "vs_ppo", normalised, figures)
                lines += [to_markdown(normalised).rstrip(), ""]
                lines.append(f"Pareto plot: {figure_ref(home, f'{task}/{condition}/vs_ppo/pareto.png')}")
            route_metrics = [key for key in ROUTE_METRICS if key in available]
            if route_metrics:
                route = compare_runs(dirs, metrics=route_metrics)
                write_tables(out / task / condition / "route", route, figures)
                lines += ["Route (which way the robots went):", "", to_markdown(route).rstrip(), ""]
    text = "\n".join(lines) + "\n"
    write_text_atomic(out / "README.md", text)
    return text


def figure_ref(out: Path, rel: str) -> str:
    """A report README's reference to its figure ``out/rel``: a link where git keeps the figure (or ``out`` is in
    no git work tree), else its path in code and where it comes from, so that no link in a clean checkout is dead
    (the figures the docs do not cite stay out of git: .gitignore)."""
    figure = Path(out) / rel
    base = figure.parent
    while not base.is_dir() and base != base.parent:  # a folder not made yet: ask git from the nearest one that is
        base = base.parent
    try:
        ignored = subprocess.run(
            ["git", "-C", str(base), "check-ignore", "-q", str(figure.relative_to(base))],
            capture_output=True,
            check=False,
        ).returncode
    except FileNotFoundError:  # no git: nothing can ignore it
        ignored = 1
    if ignored == 0:
        return f"`{rel}` (drawn by `python scripts/study.py report`, not kept in git)"
    return f"[{rel}]({rel})"


def _checkpoint_curves(task: str, runs: Sequence[Path], out: Path, figures: bool, home: Path) -> list[str]:
    """The evaluated learning curve of ``task`` under ``OUT/<task>/checkpoints/``: each run's checkpoint
    evaluations and, last, its final checkpoint's (the eval condition); README lines, [] without any."""
    with_curve = [run for run in runs if any((run / CHECKPOINTS_DIR).glob("it*/metrics.json"))]
    if not with_curve:
        return []
    dirs = [path.parent for run in with_curve for path in sorted((run / CHECKPOINTS_DIR).glob("it*/metrics.json"))]
    dirs += [
        run / CHECKPOINT_CONDITION for run in with_curve if (run / CHECKPOINT_CONDITION / "metrics.json").is_file()
    ]
    available = _available_metrics(dirs)
    comparison = compare_runs(dirs, metrics=[k for k in CHECKPOINT_METRICS if k in available], sweep=ITERATION)
    write_tables(out / task / CHECKPOINTS_DIR, comparison, figures)
    figure = f"{task}/{CHECKPOINTS_DIR}/sweep_success_rate.png"
    return [
        "",
        f"## {task}: evaluated learning curves ({CHECKPOINT_CONDITION} condition per checkpoint)",
        "",
        to_markdown(comparison).rstrip(),
        "",
        f"Figures: {figure_ref(home, figure)} and the other `sweep_<metric>.png` beside it.",
    ]


def _fraction(value: float | None, spec: str = ".3g") -> str:
    """``value`` formatted with ``spec``, or "–" where the run has no such number."""
    return "–" if value is None else format(value, spec)


def _success_falls(metrics: dict[str, float] | None) -> str:
    if metrics is None:
        return "–"
    return f"{_fraction(metrics.get('success_rate'))} / {_fraction(metrics.get('fall_rate'))}"


def _per_run_table(task: str, runs: Sequence[Path], out: Path) -> list[str]:
    """Every run of ``task`` on one row (``OUT/<task>/runs.md`` and ``runs.csv``): success / falls per
    condition, the eval row's time-outs, speed and mean progress (a time-out that stood and one that ran
    out of time a stride short of the goal read alike as a rate), its CVaR₀.₁ cost with every failure charged
    and its share of steps at the torque limit, the sampled-action return's CVaR (the objective
    check, where a run was evaluated with its sampled actions) and success / falls at each evaluated
    checkpoint; README lines."""
    conditions = [c for c in CONDITIONS if any((run / c / "metrics.json").is_file() for run in runs)]
    iterations = sorted(
        {
            int(p.parent.name.removeprefix("it"))
            for run in runs
            for p in (run / CHECKPOINTS_DIR).glob("it*/metrics.json")
        }
    )
    infos = [read_json(run / DONE_FILE) for run in runs]
    variants = [variant_name(info.get("extra_sets") or []) for info in infos]
    listed = sorted(zip(runs, infos, variants), key=lambda item: (item[1]["method"], item[2], item[1]["seed"]))
    header = ["method", *(["variant"] if any(variants) else []), "seed"]
    header += [f"{c}: success / falls" for c in conditions]
    sampled = "stochastic" in conditions
    header += [
        "eval: time-outs",
        "eval: speed (m/s)",
        "eval: progress (m)",
        "eval: CVaR₀.₁ cost, failures charged",
        "eval: torque at limit (% of steps)",
        *(["stochastic: return CVaR₀.₁, Finsler cost"] if sampled else []),
    ]
    header += [f"it{n}: success / falls" for n in iterations]
    rows: list[list[str]] = []
    for run, info, variant in listed:
        metrics = {
            name: flatten_metrics(read_json(run / name / "metrics.json"))
            for name in [*conditions, *(f"{CHECKPOINTS_DIR}/it{n}" for n in iterations)]
            if (run / name / "metrics.json").is_file()
        }
        evaluated = metrics.get("eval", {})
        objective = metrics.get("stochastic", {}).get("training_return.finsler_cost_cvar")
        row = [str(info["method"]), *([variant] if any(variants) else []), str(info["seed"])]
        row += [_success_falls(metrics.get(c)) for c in conditions]
        row += [_fraction(evaluated.get("timeout_rate")), _fraction(evaluated.get("speed_mps.mean"), ".2f")]
        row += [_fraction(evaluated.get("progress_m_mean"), ".2f")]
        row += [_fraction(evaluated.get("cvar_cost_timeout_charged"), ".2f")]
        saturation = evaluated.get("torque_saturation")
        row += [_fraction(None if saturation is None else 100 * saturation, ".2f")]
        row += [_fraction(objective, ".3g")] if sampled else []
        row += [_success_falls(metrics.get(f"{CHECKPOINTS_DIR}/it{n}")) for n in iterations]
        rows.append(row)
    table = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    table += ["| " + " | ".join(row) + " |" for row in rows]
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows([header, *rows])
    write_text_atomic(out / task / "runs.csv", buffer.getvalue())
    write_text_atomic(out / task / "runs.md", "\n".join(table) + "\n")
    return ["", f"## {task}: every run ({len(rows)}; deterministic policy unless the condition says)", "", *table]


IGNORED_TASK_KEYS: frozenset[str] = frozenset({"num_envs"})
"""Task-config keys allowed to differ between the runs of one task."""


def _flatten(data: object, prefix: str = "") -> dict[str, str]:
    if isinstance(data, dict):
        flat: dict[str, str] = {}
        for key, value in data.items():
            flat.update(_flatten(value, f"{prefix}{key}."))
        return flat
    return {prefix.rstrip("."): json.dumps(data, sort_keys=True)}


def differing_task_settings(runs: Sequence[Path]) -> dict[str, str]:
    """Task-config keys (from each run's ``config.json``) whose values differ between ``runs``:
    key -> ``value (method/seed, ...); value (...)``. Empty when every run had the same env."""
    values: dict[str, dict[str, list[str]]] = {}
    for run in runs:
        config_path = run / "config.json"
        if not config_path.is_file():
            continue
        task = json.loads(config_path.read_text(encoding="utf-8")).get("task", {})
        who = f"{run.parent.name}/{run.name}"
        for key, value in _flatten(task).items():
            values.setdefault(key, {}).setdefault(value, []).append(who)
    counted = sum((run / "config.json").is_file() for run in runs)
    differing = {}
    for key, by_value in sorted(values.items()):
        if key in IGNORED_TASK_KEYS:
            continue
        if len(by_value) > 1 or sum(len(w) for w in by_value.values()) != counted:
            differing[key] = "; ".join(f"{value} ({', '.join(who)})" for value, who in sorted(by_value.items()))
    return differing


def _available_metrics(dirs: Sequence[Path]) -> set[str]:
    keys: set[str] | None = None
    for directory in dirs:
        found = set(load_run(directory).metrics)
        keys = found if keys is None else keys & found
    return keys or set()
