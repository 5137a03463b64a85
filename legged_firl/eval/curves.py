"""Training curves of several ``train.py`` runs overlaid, against env steps (``scripts/curves.py``).

A run directory is what ``train.py`` writes: ``config.json`` (its ``run`` field gives the world count and the
steps per iteration, so the x axis is env steps, comparable across world counts) and the tensorboard event
file(s). Runs that share a label are drawn as one line, their mean, with the band between their lowest and
highest value (several seeds of one setting); :func:`overlay_png` is also the study report's ``curves.png``.
"""

from __future__ import annotations

import csv
import io
import json
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from legged_firl.atomic import atomic_path, write_text_atomic
from legged_firl.errors import InputError

DEFAULT_TAGS: tuple[str, ...] = ("Episode/success_rate", "Train/mean_reward")
"""The panels drawn unless others are asked for."""

Curve = tuple[np.ndarray, dict[str, np.ndarray]]
"""(env steps per logged iteration, {tag: values}) of one run."""


def read_run(run_dir: Path, tags: Sequence[str]) -> Curve:
    """The run's ``tags`` against env steps; InputError where ``run_dir`` is not a train.py run with events."""
    from legged_firl.study.layout import read_scalars

    config_path = run_dir / "config.json"
    if not config_path.is_file():
        raise InputError(f"{str(run_dir)!r} is not a train.py run directory: it has no config.json")
    try:
        run = json.loads(config_path.read_text(encoding="utf-8"))["run"]
        per_iteration = int(run["num_envs"]) * int(run["train_cfg"]["num_steps_per_env"])
    except (ValueError, KeyError, TypeError) as err:
        raise InputError(f"{str(config_path)!r} is not train.py's config.json ({err})") from err
    if not any(run_dir.glob("events.out.tfevents.*")):
        raise InputError(f"{str(run_dir)!r} has no tensorboard event file (events.out.tfevents.*)")
    series = read_scalars(run_dir, tags)
    iterations = sorted({it for values in series.values() for it in values})
    columns = {tag: np.array([values.get(it, np.nan) for it in iterations]) for tag, values in series.items()}
    return np.array([(it + 1) * per_iteration for it in iterations], dtype=np.float64), columns


def read_runs(run_dirs: Sequence[Path], labels: Sequence[str] | None, tags: Sequence[str]) -> dict[str, list[Curve]]:
    """Every run's curve, grouped by label (default: the run directory's name)."""
    if labels is not None and len(labels) != len(run_dirs):
        raise InputError(f"--labels has {len(labels)} label(s) for {len(run_dirs)} run(s); give one per run")
    grouped: dict[str, list[Curve]] = {}
    for index, run_dir in enumerate(run_dirs):
        label = labels[index] if labels is not None else run_dir.name
        grouped.setdefault(label, []).append(read_run(run_dir, tags))
    for tag in tags:
        if not any(tag in columns for curves in grouped.values() for _, columns in curves):
            raise InputError(
                f"tag {tag!r} is in no run's events; allowed: a scalar the runs logged, e.g. {DEFAULT_TAGS}"
            )
    return grouped


def panels_with_data(
    grouped: Mapping[str, Sequence[Curve]], panels: Sequence[tuple[str, str]]
) -> list[tuple[str, str]]:
    """The (tag, title) panels that some run logged."""
    return [(tag, title) for tag, title in panels if any(tag in c for rs in grouped.values() for _, c in rs)]


def overlay_png(path: Path, grouped: Mapping[str, Sequence[Curve]], panels: Sequence[tuple[str, str]]) -> bool:
    """One panel per (tag, title), one line per label (mean over its runs, min–max band); False (nothing written)
    where no panel has data."""
    from matplotlib.figure import Figure

    from legged_firl.eval.plots import DPI

    panels = panels_with_data(grouped, panels)
    if not panels:
        return False
    fig = Figure(figsize=(5.0 * len(panels), 3.6), layout="constrained")
    for index, (tag, title) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), index + 1)
        for label, curves in sorted(grouped.items()):
            with_tag = [(steps, columns[tag]) for steps, columns in curves if tag in columns]
            if not with_tag:
                continue
            length = min(len(steps) for steps, _ in with_tag)
            x = with_tag[0][0][:length] / 1e6
            y = np.stack([values[:length] for _, values in with_tag])  # [runs, T]
            with warnings.catch_warnings():  # an iteration no run logged the tag at is a gap, not an error
                warnings.simplefilter("ignore", RuntimeWarning)
                mean, low, high = np.nanmean(y, axis=0), np.nanmin(y, axis=0), np.nanmax(y, axis=0)
            (line,) = ax.plot(x, mean, label=f"{label} (n={len(with_tag)})")
            ax.fill_between(x, low, high, alpha=0.2, color=line.get_color())
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("env steps (M)")
        ax.legend(fontsize=7)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=DPI)
    return True


def curves_csv(grouped: Mapping[str, Sequence[Curve]], tags: Sequence[str]) -> str:
    """``label,run,env_steps,<tag>...`` rows, one per logged iteration of each run."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["label", "run", "env_steps", *tags])
    for label, curves in sorted(grouped.items()):
        for number, (steps, columns) in enumerate(curves):
            for i, step in enumerate(steps):
                cells = [
                    "" if tag not in columns or np.isnan(columns[tag][i]) else f"{columns[tag][i]:.6g}" for tag in tags
                ]
                writer.writerow([label, number, int(step), *cells])
    return buffer.getvalue()


def write_curves(out: Path, grouped: Mapping[str, Sequence[Curve]], tags: Sequence[str]) -> list[Path]:
    """``out`` (PNG) and the same numbers beside it as CSV (``out`` with ``.csv``); the paths written."""
    overlay_png(out, grouped, [(tag, tag) for tag in tags])
    table = out.with_suffix(".csv")
    write_text_atomic(table, curves_csv(grouped, tags))
    return [out, table]
