"""PNG plots of an evaluation (visitation, trajectories, cost histogram) and of a comparison (Pareto, sweep).

Figures are built with ``matplotlib.figure.Figure`` and rendered by Agg when saved, so nothing
here touches pyplot or the global backend: importing or calling this module never changes how a
user's own interactive plots behave, and it works headless. Every image is
``FIGSIZE_IN × DPI`` pixels (no tight bounding box, so the size is predictable) and is written
atomically.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure

from legged_firl.atomic import atomic_path
from legged_firl.errors import InputError
from legged_firl.eval.episode import EpisodeRecord
from legged_firl.eval.metrics import path_length_m, tail_count, upper_tail_cvar

FIGSIZE_IN: tuple[float, float] = (6.0, 4.5)
"""Width and height of every figure (inches)."""
DPI: int = 100
"""Resolution: images are 600 × 450 pixels."""

OUTCOME_COLORS: dict[str, str] = {"success": "tab:green", "fall": "tab:red", "timeout": "tab:orange"}
"""Path colour per episode outcome in :func:`trajectories_png`."""

Extent = tuple[float, float, float, float]


@dataclass(frozen=True)
class ParetoPoint:
    """One method in :func:`pareto_png`: a mean and its 95% CI half-width on each axis."""

    label: str
    """Legend text, e.g. ``"ramp_climb / firl"``."""
    x: float
    """Mean on the horizontal axis."""
    x_ci: float
    """95% CI half-width of ``x`` (NaN when unknown, e.g. one seed: no bar is drawn)."""
    y: float
    """Mean on the vertical axis."""
    y_ci: float
    """95% CI half-width of ``y`` (NaN when unknown)."""


def _new_figure() -> Figure:
    return Figure(figsize=FIGSIZE_IN, dpi=DPI)


def _save(fig: Figure, path: str | os.PathLike[str]) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=DPI)


def _check_extent(extent: Sequence[float] | None, name: str) -> Extent | None:
    """Return ``extent`` as ``(x0, x1, y0, y1)`` with finite ``x0 < x1`` and ``y0 < y1``, or None."""
    if extent is None:
        return None
    values = tuple(float(v) for v in extent)
    if len(values) != 4 or not all(np.isfinite(values)) or values[0] >= values[1] or values[2] >= values[3]:
        raise InputError(
            f"{name}: {tuple(extent)!r} is not allowed; allowed: finite (x0, x1, y0, y1) with x0<x1, y0<y1"
        )
    return values  # type: ignore[return-value]


def _data_extent(x: np.ndarray, y: np.ndarray) -> Extent:
    """Bounding box of the points, widened by 0.5 m where it is degenerate (a robot standing still)."""
    bounds = []
    for values in (x, y):
        low, high = float(np.min(values)), float(np.max(values))
        if high - low < 1e-6:
            low, high = low - 0.5, high + 0.5
        bounds += [low, high]
    return bounds[0], bounds[1], bounds[2], bounds[3]


def visitation_png(
    path: str | os.PathLike[str],
    records: Sequence[EpisodeRecord],
    extent: Sequence[float] | None = None,
    bins: int = 40,
) -> None:
    """State-visitation heatmap over tile-frame (lateral, progress) positions (paper Fig. 18).

    Each control step of each episode counts once; the colour is the fraction of all steps spent
    in a cell (log scale, so rarely visited detours stay visible next to the main route).
    ``extent`` = ``(lateral_min, lateral_max, progress_min, progress_max)`` in metres, defaulting
    to the data's bounding box. Episodes without ``lateral``/``progress`` are skipped; if none has
    them, :class:`~legged_firl.errors.InputError` is raised.
    """
    box = _check_extent(extent, "extent")
    usable = [rec for rec in records if rec.lateral is not None and rec.progress is not None]
    if not usable:
        raise InputError("records: none has lateral/progress tile coordinates; the visitation plot needs them")
    lateral = np.concatenate([rec.lateral for rec in usable])  # type: ignore[misc]
    progress = np.concatenate([rec.progress for rec in usable])  # type: ignore[misc]
    box = box or _data_extent(lateral, progress)
    counts, x_edges, y_edges = np.histogram2d(lateral, progress, bins=bins, range=((box[0], box[1]), (box[2], box[3])))
    total = counts.sum()
    fraction = np.ma.masked_equal(counts / total if total > 0 else counts, 0.0)
    fig = _new_figure()
    ax = fig.add_subplot()
    if fraction.count() > 0:
        mesh = ax.pcolormesh(x_edges, y_edges, fraction.T, cmap="viridis", norm=LogNorm())
        fig.colorbar(mesh, ax=ax, label="fraction of steps")
    ax.set_xlim(box[0], box[1])
    ax.set_ylim(box[2], box[3])
    ax.set_xlabel("lateral position (m)")
    ax.set_ylabel("progress along tile (m)")
    ax.set_title(f"state visitation ({len(usable)} episodes)")
    _save(fig, path)


def trajectories_png(
    path: str | os.PathLike[str],
    records: Sequence[EpisodeRecord],
    heightmap: np.ndarray | None = None,
    extent: Sequence[float] | None = None,
    goal_xy: Sequence[float] | None = None,
) -> None:
    """Base xy paths, coloured by outcome, over the terrain's heightmap when one is given.

    ``heightmap`` is a ``[rows, cols]`` array of heights (m), row 0 at ``y0``; ``extent`` =
    ``(x0, x1, y0, y1)`` places it in the world frame and is required with it. Without a heightmap,
    ``extent`` only sets the axis limits. A start is a dot, an end is a circle (success), a cross
    (fall) or a square (timeout); ``goal_xy`` is drawn as a star.
    """
    if not records:
        raise InputError("records: no episodes to draw")
    box = _check_extent(extent, "extent")
    fig = _new_figure()
    ax = fig.add_subplot()
    if heightmap is not None:
        height = np.asarray(heightmap, dtype=np.float64)
        if height.ndim != 2 or min(height.shape) < 1 or not np.all(np.isfinite(height)):
            raise InputError(f"heightmap: shape {list(height.shape)}; allowed: a finite [rows, cols] array")
        if box is None:
            raise InputError("extent: None with a heightmap; allowed: (x0, x1, y0, y1) in metres placing it")
        image = ax.imshow(height, origin="lower", extent=box, cmap="terrain", aspect="equal", interpolation="nearest")
        fig.colorbar(image, ax=ax, label="terrain height (m)")
    end_markers = {"success": "o", "fall": "x", "timeout": "s"}
    labelled: set[str] = set()
    for rec in records:
        xy = rec.base_pos[:, :2]
        color = OUTCOME_COLORS[rec.outcome]
        label = rec.outcome if rec.outcome not in labelled else None
        labelled.add(rec.outcome)
        ax.plot(xy[:, 0], xy[:, 1], color=color, linewidth=1.0, alpha=0.8, label=label)
        ax.plot(xy[0, 0], xy[0, 1], ".", color="black", markersize=3)
        ax.plot(xy[-1, 0], xy[-1, 1], end_markers[rec.outcome], color=color, markersize=5)
    if goal_xy is not None:
        goal = np.asarray(goal_xy, dtype=np.float64)
        if goal.shape != (2,) or not np.all(np.isfinite(goal)):
            raise InputError(f"goal_xy: {goal_xy!r}; allowed: finite (x, y)")
        ax.plot(goal[0], goal[1], "*", color="gold", markeredgecolor="black", markersize=14, label="goal")
    if box is not None:
        ax.set_xlim(box[0], box[1])
        ax.set_ylim(box[2], box[3])
    ax.set_aspect("equal", adjustable="datalim" if box is None else "box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    mean_path = np.mean([path_length_m(rec.base_pos) for rec in records])
    ax.set_title(f"{len(records)} episodes, mean path {mean_path:.2f} m")
    ax.legend(loc="best", fontsize="small")
    _save(fig, path)


def cost_hist_png(
    path: str | os.PathLike[str],
    costs: Sequence[float] | np.ndarray,
    alpha: float = 0.1,
) -> None:
    """Histogram of episode costs ``J`` with the mean, the VaR and the CVaR at ``alpha`` marked.

    VaR is the smallest cost inside the worst ``⌈α·n⌉`` episodes, CVaR their mean
    (:func:`~legged_firl.eval.metrics.upper_tail_cvar`).
    """
    values = np.asarray(costs, dtype=np.float64).ravel()
    if values.size == 0 or not np.all(np.isfinite(values)):
        raise InputError("costs: allowed: a non-empty sequence of finite episode costs")
    k = tail_count(values.size, alpha)
    var = float(np.sort(values)[-k])
    cvar = upper_tail_cvar(values, alpha)
    mean = float(values.mean())
    fig = _new_figure()
    ax = fig.add_subplot()
    ax.hist(values, bins=min(30, max(5, values.size // 2)), color="tab:blue", alpha=0.7)
    ax.axvline(mean, color="black", linestyle="--", label=f"mean {mean:.3g}")
    ax.axvline(var, color="tab:red", linestyle=":", label=f"VaR$_{{{alpha:g}}}$ {var:.3g}")
    ax.axvline(cvar, color="tab:red", linestyle="-", label=f"CVaR$_{{{alpha:g}}}$ {cvar:.3g}")
    ax.set_xlabel("episode cost J")
    ax.set_ylabel("episodes")
    ax.set_title(f"episode cost ({values.size} episodes, worst {k} in the tail)")
    ax.legend(loc="best", fontsize="small")
    _save(fig, path)


def pareto_front(points: Sequence[ParetoPoint]) -> list[ParetoPoint]:
    """The points not dominated by another (lower is better on both axes), sorted by ``x``."""
    front: list[ParetoPoint] = []
    for point in sorted(points, key=lambda p: (p.x, p.y)):
        if not front or point.y < front[-1].y:
            front.append(point)
    return front


def pareto_png(
    path: str | os.PathLike[str],
    table: Sequence[ParetoPoint],
    x_label: str = "energy per metre (J/m)",
    y_label: str = "CVaR$_{0.1}$ of episode cost",
) -> None:
    """Scatter of methods with 95% CI bars on both axes, the Pareto front drawn as a step line.

    Lower is better on both axes (energy per metre vs tail cost by default). Points with a NaN
    mean are left out; a NaN CI draws no bar.
    """
    points = [p for p in table if np.isfinite(p.x) and np.isfinite(p.y)]
    if not points:
        raise InputError("table: no method has finite values on both Pareto axes")
    fig = _new_figure()
    ax = fig.add_subplot()
    for point in points:
        ax.errorbar(
            point.x,
            point.y,
            xerr=point.x_ci if np.isfinite(point.x_ci) else None,
            yerr=point.y_ci if np.isfinite(point.y_ci) else None,
            fmt="o",
            capsize=3,
            label=point.label,
        )
    front = pareto_front(points)
    if len(front) > 1:
        ax.step([p.x for p in front], [p.y for p in front], where="post", color="gray", linestyle="--", linewidth=1)
    ax.set_xlabel(x_label)
    ax.set_ylabel(y_label)
    ax.set_title("Pareto: lower-left is better")
    ax.legend(loc="best", fontsize="small")
    _save(fig, path)


@dataclass(frozen=True)
class SweepPoint:
    """One value of a swept setting in :func:`sweep_png`: the seeds' mean, its 95% CI and each seed."""

    x: float
    """The setting's value."""
    mean: float
    ci: float
    """95% CI half-width of ``mean`` (NaN with one seed: no bar is drawn)."""
    seeds: tuple[float, ...]
    """The metric of each seed, drawn as dots: with three seeds a CI hides whether they agree."""


def sweep_png(
    path: str | os.PathLike[str],
    lines: Mapping[str, Sequence[SweepPoint]],
    x_label: str,
    y_label: str,
) -> None:
    """A metric against a swept setting: per line the means ± 95% CI joined in order of ``x``, and every seed.

    ``lines`` maps a legend label (a method) to its points. The x axis is logarithmic when every
    value is positive and they span a factor of 10 or more (an α sweep), else linear (η from 0).
    Points with a NaN mean are left out; if none is left, :class:`~legged_firl.errors.InputError`.
    """
    kept = {
        label: sorted((p for p in points if np.isfinite(p.x) and np.isfinite(p.mean)), key=lambda p: p.x)
        for label, points in lines.items()
    }
    kept = {label: points for label, points in kept.items() if points}
    if not kept:
        raise InputError("lines: no point has a finite value and mean")
    xs = np.array([p.x for points in kept.values() for p in points])
    fig = _new_figure()
    ax = fig.add_subplot()
    for label, points in kept.items():
        ci = [p.ci if np.isfinite(p.ci) else 0.0 for p in points]
        bars = ax.errorbar([p.x for p in points], [p.mean for p in points], yerr=ci, fmt="o-", capsize=3, label=label)
        seed_x = [p.x for p in points for _ in p.seeds]
        seed_y = [value for p in points for value in p.seeds]
        ax.plot(seed_x, seed_y, "o", color=bars[0].get_color(), markerfacecolor="none", alpha=0.7, markersize=8)
    if np.all(xs > 0) and xs.max() >= 10 * xs.min():
        ax.set_xscale("log")
        ax.minorticks_off()
    ax.set_xticks(sorted(set(xs.tolist())))
    ax.set_xticklabels([f"{x:g}" for x in sorted(set(xs.tolist()))])
    ax.set_xlabel(x_label)
    ax.set_ylabel(y_label)
    ax.set_title("mean ± 95% CI over seeds; circles: each seed")
    ax.legend(loc="best", fontsize="small")
    _save(fig, path)
