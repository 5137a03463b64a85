"""Evaluation metrics of goal-reaching episodes (pure numpy), and the ``metrics.json`` report.

One :class:`~legged_firl.eval.episode.EpisodeRecord` holds what a deterministic rollout logged at every control step
``t = 0 … T−1`` (step length ``dt``). Definitions, per episode:

- **energy** ``E = Σ_t Σ_j |τ_tj · q̇_tj| · dt`` (J): mechanical joint power, absolute so that
  negative work (braking) is paid for too, integrated with the rectangle rule over control steps.
- **progress** ``p = start_goal_distance_m − final_goal_distance_m`` (m); negative when the robot
  ended farther from the goal than it started.
- **distance** ``d = Σ_t ‖xy_{t+1} − xy_t‖`` (m): path length of the base in the horizontal plane.
- **energy_per_m** ``E / max(p, ε_p)`` with ``ε_p`` = :data:`PROGRESS_EPS_M`.
- **cost_of_transport** ``E / (m·g·max(d, ε_d))`` with ``ε_d`` = :data:`DISTANCE_EPS_M`.
- **episode cost** ``J = Σ_t c_t + M·1[fall]`` (the paper's Def. F.1). ``cost[t]`` is the Finsler
  yardstick cost *charged for step t*, already integrated over the step (``c_t = F(x_t, v_t)·dt``
  plus the impact term, computed with the TRUE terrain normal for every policy), so no ``dt`` is
  applied here; ``M`` is the task's ``cost.failure_cost`` (:func:`aggregate`'s ``failure_cost``).
  ``J_est = Σ_t c_t^est`` is the same sum with the estimator's normal and no failure term
  (the figure as it was before the yardstick used the true normal), where recorded.
- **peak impact force**: the largest foot normal contact force of the episode (N).
- **max pitch / max roll**: the largest ``|pitch|`` / ``|roll|`` of the episode (deg).

Over a set of ``n`` episodes (:func:`aggregate`):

- ``success_rate``, ``fall_rate``, ``timeout_rate``: fractions of episodes with that outcome.
- ``energy_per_m = Σ_i E_i / max(Σ_i max(p_i, 0), ε_p)``: energy spent per metre gained toward the
  goal over the whole evaluation. A ratio of sums rather than a mean of ratios, so an episode
  that stalls (zero progress) charges its energy without producing an unbounded ratio, and an
  evaluation with no progress at all gives a large but finite value (never NaN).
- ``cost_of_transport = Σ_i E_i / max(Σ_i m_i·g_i·d_i, mean_i(m_i·g_i)·ε_d)``, the same way
  (masses may differ per episode under added-mass randomisation).
- ``mean_cost``: mean of ``J_i``.
- ``cvar_cost``: CVaR of the cost at level ``alpha``: the mean of the worst (highest) ``⌈α·n⌉``
  episode costs ``J_i`` (:func:`upper_tail_cvar`). ``alpha = 0.1`` by default.
- ``failure_cost``: the ``M`` used.
- ``cost_per_m = Σ_i J_i / max(Σ_i max(p_i, 0), ε_p)``: cost per metre gained toward the goal (a
  ratio of sums, as ``energy_per_m``), so standing still is no longer cheap.
- ``cvar_cost_success``: ``cvar_cost`` over the successful episodes only (``null`` if none).
- ``mean_cost_timeout_charged``, ``cvar_cost_timeout_charged``: mean and CVaR of
  ``J_i + M·1[time-out]``, i.e. ``M`` charged for every episode that does not reach the goal, so a
  policy that stands still until the time limit is no cheaper than one that falls (the paper's
  Def. F.1 charges failure states only; both figures are reported, side by side).
- ``mean_cost_estimated_normal``, ``cvar_cost_estimated_normal``: mean and CVaR of ``J_est``
  (present only when every episode recorded it).
- ``cvar_impact_force``, ``cvar_max_pitch``, ``cvar_max_roll``: the same tail mean over each
  episode's peak impact force (N), max ``|pitch|`` and max ``|roll|`` (deg).
- ``torque_p95``: 95th percentile (linear interpolation) of ``|τ|`` over all steps, joints and
  episodes (N·m).
- ``estimator_error_deg``: ``{"mean", "p95"}`` of the terrain-normal estimator's angular error
  over all steps of all episodes; where the records say where the terrain under all feet and the
  base was one plane, also ``one_plane`` and ``one_plane_sloped`` (one plane with a true slope of
  at least :data:`SLOPED_DEG`, e.g. on the ramp's face): ``{"mean", "p95", "share"}`` over those
  steps (``share``: their fraction of all steps; mean and p95 ``null`` if there are none). The
  all-step figure includes the lag while the feet straddle a kink, which no foothold plane avoids.
- ``speed_mps``: ``{"mean", "p95"}`` of the base's horizontal speed ``‖xy_{t+1} − xy_t‖ / dt`` over
  all steps of all episodes (an episode ends on reaching the goal, so no step is spent standing at it).
- ``torque_saturation``: share of control steps, over all episodes, in which any joint's ``|τ|``
  is at the effort limit (within :data:`SATURATION_TOL`); present when the records carry the limit.
- ``failures``: number of falls per reason, every reason in :data:`FALL_REASONS` present.
- ``route`` (where every record has tile-frame coordinates): which way the robot went, from the
  start→goal line of each episode. Per episode, ``max_abs_lateral_m`` is the largest distance of the
  base from that line and ``heading_abs_deg`` the path-length-weighted mean of the absolute angle
  between the horizontal motion and the line (0 = straight at the goal; a diagonal ascent of a ramp
  reads tens of degrees). Reported: ``max_abs_lateral_m`` ``{"mean", "p95"}``, ``heading_abs_deg``
  (mean over episodes) and ``off_line_share``, the fraction of episodes that left the line by more
  than :data:`ROUTE_OFF_LINE_M` (on platform_beam: the detour instead of the beam).
- ``stance_width_m`` (quadrupeds, where the records carry the feet): ``{"front", "hind"}``, the median
  over episodes of each episode's median left-right distance (m) across the start→goal line between
  the two feet of the pair, over the steps both stand (a gait's track width: on a beam, compare it
  with the beam's width).

Every value is a finite float or int (or null where stated), so the report is strict JSON.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from legged_firl.atomic import write_text_atomic
from legged_firl.envs.terms import FALL_REASONS
from legged_firl.errors import InputError
from legged_firl.eval.episode import EpisodeRecord

SATURATION_TOL = 1e-3
"""A joint counts as saturated when ``|τ| ≥ (1 − SATURATION_TOL)·effort_limit`` (MuJoCo clips at the limit)."""

PROGRESS_EPS_M: float = 0.01
"""Floor (m) of the progress in ``energy_per_m``: 1 cm, below any meaningful advance to a goal."""

DISTANCE_EPS_M: float = 0.01
"""Floor (m) of the path length in ``cost_of_transport``."""

ROUTE_OFF_LINE_M: float = 1.0
"""An episode whose base left its start→goal line by more than this (m) took another route (the
detour of platform_beam lies >= 2.5 m off the beam's line; a straight ramp ascent sways < 0.5 m)."""

ROUTE_MIN_STEP_M: float = 1e-4
"""Horizontal moves shorter than this (m) per control step carry no heading (standing still)."""

DEFAULT_ALPHA: float = 0.1
"""CVaR level of the report (the worst 10% of episodes), as in the paper."""

EPISODE_COLUMNS: tuple[str, ...] = (
    "outcome",
    "fall_reason",
    "steps",
    "duration_s",
    "energy_j",
    "distance_m",
    "start_goal_distance_m",
    "final_goal_distance_m",
    "progress_m",
    "energy_per_m",
    "cost_of_transport",
    "cost",
    "peak_impact_force_n",
    "max_abs_pitch_deg",
    "max_abs_roll_deg",
    "torque_p95_nm",
    "estimator_error_deg_mean",
    "mass_kg",
    "max_abs_lateral_m",
    "heading_abs_deg",
    "front_stance_width_m",
    "hind_stance_width_m",
)
"""Keys of :func:`summarize_episode`, in ``episodes.csv`` column order (after ``episode``); the
route and stance columns are ``""`` for a record without tile-frame coordinates or feet."""

STANCE_PAIRS: dict[str, tuple[int, int]] = {"front": (0, 1), "hind": (2, 3)}
"""Left and right foot of each pair in a quadruped's leg order (LF, RF, LH, RH)."""


def episode_energy_j(rec: EpisodeRecord) -> float:
    """Mechanical energy ``Σ_t Σ_j |τ_tj · q̇_tj| · dt`` of the episode (J)."""
    return float(np.sum(np.abs(rec.torque * rec.joint_vel)) * rec.dt)


def path_length_m(base_pos: np.ndarray) -> float:
    """Horizontal path length ``Σ_t ‖xy_{t+1} − xy_t‖`` of ``[T, ≥2]`` positions (m)."""
    xy = np.asarray(base_pos, dtype=np.float64)[:, :2]
    return float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))


def tail_count(n: int, alpha: float) -> int:
    """Number of samples in the worst ``alpha`` fraction of ``n``: ``⌈α·n⌉``, at least 1.

    The product is rounded to 9 digits first because ``0.07·100`` is ``7.000000000000001`` in
    floating point and a bare ceiling would take 8 samples instead of 7.
    """
    if not (0.0 < alpha <= 1.0):
        raise InputError(f"alpha: {alpha!r} is not allowed; allowed: 0 < alpha <= 1")
    if n < 1:
        raise InputError(f"tail of {n} samples: at least one sample is needed")
    return max(1, math.ceil(round(alpha * n, 9)))


def upper_tail_cvar(values: np.ndarray | list[float], alpha: float = DEFAULT_ALPHA) -> float:
    """CVaR of a cost at level ``alpha``: the mean of the ``⌈α·n⌉`` largest ``values``.

    Costs are bad when high, so the tail is the upper one; ``alpha = 1`` gives the mean.
    """
    array = np.asarray(values, dtype=np.float64).ravel()
    k = tail_count(array.size, alpha)
    return float(np.mean(np.sort(array)[-k:]))


def summarize_episode(rec: EpisodeRecord) -> dict[str, float | int | str]:
    """One row of ``episodes.csv``: the per-episode metrics of the module docstring.

    Keys are :data:`EPISODE_COLUMNS`; ``fall_reason`` is ``""`` when the episode did not fall.
    """
    energy = episode_energy_j(rec)
    distance = path_length_m(rec.base_pos)
    progress = rec.start_goal_distance_m - rec.final_goal_distance_m
    return {
        "outcome": rec.outcome,
        "fall_reason": rec.fall_reason or "",
        "steps": rec.steps,
        "duration_s": rec.steps * rec.dt,
        "energy_j": energy,
        "distance_m": distance,
        "start_goal_distance_m": rec.start_goal_distance_m,
        "final_goal_distance_m": rec.final_goal_distance_m,
        "progress_m": progress,
        "energy_per_m": energy / max(progress, PROGRESS_EPS_M),
        "cost_of_transport": energy / (rec.mass_kg * rec.gravity * max(distance, DISTANCE_EPS_M)),
        "cost": float(np.sum(rec.cost)),
        "peak_impact_force_n": float(np.max(rec.foot_force)),
        "max_abs_pitch_deg": float(np.degrees(np.max(np.abs(rec.pitch)))),
        "max_abs_roll_deg": float(np.degrees(np.max(np.abs(rec.roll)))),
        "torque_p95_nm": float(np.percentile(np.abs(rec.torque), 95.0)),
        "estimator_error_deg_mean": float(np.mean(rec.estimator_error_deg)),
        "mass_kg": rec.mass_kg,
        **route_of_episode(rec),
        **stance_of_episode(rec),
    }


def stance_of_episode(rec: EpisodeRecord) -> dict[str, float | str]:
    """Median left-right distance across the course line (m) of the front and of the hind feet over the steps
    both feet of the pair stand; ``""`` without four recorded feet or where the pair never stood together."""
    out: dict[str, float | str] = {f"{pair}_stance_width_m": "" for pair in STANCE_PAIRS}
    if rec.foot_lateral is None or rec.foot_contact is None or rec.foot_lateral.shape[1] != 4:
        return out
    for pair, (left, right) in STANCE_PAIRS.items():
        both = rec.foot_contact[:, left] & rec.foot_contact[:, right]
        if both.any():
            width = np.abs(rec.foot_lateral[both, left] - rec.foot_lateral[both, right])
            out[f"{pair}_stance_width_m"] = float(np.median(width))
    return out


def route_of_episode(rec: EpisodeRecord) -> dict[str, float | str]:
    """``max_abs_lateral_m`` and ``heading_abs_deg`` of one episode (module docstring); ``""`` without coordinates."""
    if rec.lateral is None or rec.progress is None:
        return {"max_abs_lateral_m": "", "heading_abs_deg": ""}
    d_lat, d_prog = np.diff(rec.lateral), np.diff(rec.progress)  # [T-1] moves in the tile frame
    length = np.hypot(d_lat, d_prog)  # [T-1]
    moving = length > ROUTE_MIN_STEP_M
    heading = np.degrees(np.abs(np.arctan2(d_lat[moving], d_prog[moving])))  # 0 toward the goal, 180 away
    weights = length[moving]
    mean_heading = float(np.sum(heading * weights) / np.sum(weights)) if weights.size else 0.0
    return {"max_abs_lateral_m": float(np.max(np.abs(rec.lateral))), "heading_abs_deg": mean_heading}


def aggregate(records: list[EpisodeRecord], alpha: float = DEFAULT_ALPHA, failure_cost: float = 0.0) -> dict[str, Any]:
    """The evaluation's metrics over ``records`` (definitions in the module docstring).

    ``failure_cost`` is ``M``, added to the episode cost of every fall. Keys: ``episodes``, ``alpha``,
    ``success_rate``, ``fall_rate``, ``timeout_rate``, ``energy_per_m``, ``cost_of_transport``,
    ``mean_cost``, ``cvar_cost``, ``failure_cost``, ``cost_per_m``, ``cvar_cost_success``,
    ``mean_cost_timeout_charged``, ``cvar_cost_timeout_charged``, (``route``),
    (``mean_cost_estimated_normal``, ``cvar_cost_estimated_normal``), ``cvar_impact_force``,
    ``torque_p95``, ``cvar_max_pitch``, ``cvar_max_roll``, ``estimator_error_deg``
    (``{"mean", "p95"}``), ``failures`` (``{reason: count}``), and the means ``energy_j_mean``,
    ``distance_m_mean``, ``progress_m_mean``, ``duration_s_mean``.
    """
    if not records:
        raise InputError("records: no episodes to aggregate; at least one is needed")
    tail_count(len(records), alpha)  # validates alpha before any work
    if (
        isinstance(failure_cost, bool)
        or not isinstance(failure_cost, (int, float))
        or not (math.isfinite(failure_cost) and failure_cost >= 0.0)
    ):
        raise InputError(f"failure_cost={failure_cost!r} is not allowed; must be a finite number >= 0")
    rows = [summarize_episode(rec) for rec in records]
    n = len(rows)

    def column(key: str) -> np.ndarray:
        return np.array([row[key] for row in rows], dtype=np.float64)

    energy = column("energy_j")
    progress = column("progress_m")
    distance = column("distance_m")
    weight = np.array([rec.mass_kg * rec.gravity for rec in records])  # [n] m·g (N)
    outcomes = [rec.outcome for rec in records]
    all_error = np.concatenate([rec.estimator_error_deg for rec in records])
    speeds = np.concatenate([horizontal_speeds_mps(rec) for rec in records])
    report_speed = (
        {"mean": float(np.mean(speeds)), "p95": float(np.percentile(speeds, 95.0))}
        if speeds.size
        else {"mean": 0.0, "p95": 0.0}
    )
    extra: dict[str, Any] = {"speed_mps": report_speed}
    if all(rec.effort_limit_nm is not None for rec in records):
        saturated = sum(
            int(np.sum(np.any(np.abs(rec.torque) >= (1.0 - SATURATION_TOL) * float(rec.effort_limit_nm), axis=1)))  # type: ignore[arg-type, misc]
            for rec in records
        )
        extra["torque_saturation"] = saturated / sum(rec.steps for rec in records)
    fell = np.array([outcome == "fall" for outcome in outcomes])  # [n]
    cost = column("cost") + failure_cost * fell  # [n] J_i = Σ_t c_t + M·1[fall]
    timed_out = np.array([outcome == "timeout" for outcome in outcomes])  # [n]
    cost_charged = cost + failure_cost * timed_out  # [n] J_i + M·1[time-out]
    if all(rec.lateral is not None for rec in records):
        lateral = column("max_abs_lateral_m")
        extra["route"] = {
            "max_abs_lateral_m": {"mean": float(lateral.mean()), "p95": float(np.percentile(lateral, 95.0))},
            "heading_abs_deg": float(np.mean(column("heading_abs_deg"))),
            "off_line_share": float(np.mean(lateral > ROUTE_OFF_LINE_M)),
        }
    for pair in STANCE_PAIRS:  # median over the episodes that have a width
        widths = [float(row[f"{pair}_stance_width_m"]) for row in rows if row[f"{pair}_stance_width_m"] != ""]
        if widths:
            extra.setdefault("stance_width_m", {})[pair] = float(np.median(widths))
    succeeded = np.array([outcome == "success" for outcome in outcomes])  # [n]
    metrics = {
        "episodes": n,
        "alpha": float(alpha),
        "success_rate": outcomes.count("success") / n,
        "fall_rate": outcomes.count("fall") / n,
        "timeout_rate": outcomes.count("timeout") / n,
        "energy_per_m": float(energy.sum() / max(np.maximum(progress, 0.0).sum(), PROGRESS_EPS_M)),
        "cost_of_transport": float(
            energy.sum() / max(float(np.sum(weight * distance)), weight.mean() * DISTANCE_EPS_M)
        ),
        "mean_cost": float(np.mean(cost)),
        "cvar_cost": upper_tail_cvar(cost, alpha),
        "failure_cost": float(failure_cost),
        "cost_per_m": float(cost.sum() / max(np.maximum(progress, 0.0).sum(), PROGRESS_EPS_M)),
        "cvar_cost_success": upper_tail_cvar(cost[succeeded], alpha) if succeeded.any() else None,
        "mean_cost_timeout_charged": float(np.mean(cost_charged)),
        "cvar_cost_timeout_charged": upper_tail_cvar(cost_charged, alpha),
        "cvar_impact_force": upper_tail_cvar(column("peak_impact_force_n"), alpha),
        "torque_p95": float(np.percentile(np.concatenate([np.abs(rec.torque).ravel() for rec in records]), 95.0)),
        "cvar_max_pitch": upper_tail_cvar(column("max_abs_pitch_deg"), alpha),
        "cvar_max_roll": upper_tail_cvar(column("max_abs_roll_deg"), alpha),
        "estimator_error_deg": {
            "mean": float(np.mean(all_error)),
            "p95": float(np.percentile(all_error, 95.0)),
            **_estimator_support_errors(records),
        },
        "failures": {reason: sum(rec.fall_reason == reason for rec in records) for reason in FALL_REASONS},
        "energy_j_mean": float(energy.mean()),
        "distance_m_mean": float(distance.mean()),
        "progress_m_mean": float(progress.mean()),
        "duration_s_mean": float(np.mean(column("duration_s"))),
        **extra,
    }
    estimates = [rec.cost_estimated_normal for rec in records if rec.cost_estimated_normal is not None]
    if len(estimates) == len(records):
        estimated = np.array([float(np.sum(e)) for e in estimates])  # [n]
        metrics["mean_cost_estimated_normal"] = float(np.mean(estimated))
        metrics["cvar_cost_estimated_normal"] = upper_tail_cvar(estimated, alpha)
    return metrics


SLOPED_DEG = 2.0
"""Smallest true slope (deg) of a ``one_plane_sloped`` estimator sample (the cost's ``anf_min_slope_deg``)."""


def _estimator_support_errors(records: list[EpisodeRecord]) -> dict[str, dict[str, float | None]]:
    """``one_plane`` and ``one_plane_sloped`` error summaries, or nothing if a record lacks the flags."""
    if not records or any(rec.estimator_one_plane is None for rec in records):
        return {}
    error = np.concatenate([rec.estimator_error_deg for rec in records])
    one_plane = np.concatenate([rec.estimator_one_plane for rec in records])  # type: ignore[misc]
    sloped = one_plane & (np.concatenate([rec.true_slope_deg for rec in records]) >= SLOPED_DEG)  # type: ignore[misc]

    def summary(mask: np.ndarray) -> dict[str, float | None]:
        if not mask.any():
            return {"mean": None, "p95": None, "share": 0.0}
        chosen = error[mask]
        return {"mean": float(chosen.mean()), "p95": float(np.percentile(chosen, 95.0)), "share": float(mask.mean())}

    return {"one_plane": summary(one_plane), "one_plane_sloped": summary(sloped)}


def horizontal_speeds_mps(rec: EpisodeRecord) -> np.ndarray:
    """``[T−1]`` base speeds in the horizontal plane between consecutive control steps (m/s)."""
    return np.linalg.norm(np.diff(rec.base_pos[:, :2], axis=0), axis=1) / rec.dt


def episodes_csv(records: list[EpisodeRecord]) -> str:
    """``episodes.csv`` text: a header ``episode,`` + :data:`EPISODE_COLUMNS`, one row per episode."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=("episode", *EPISODE_COLUMNS), lineterminator="\n")
    writer.writeheader()
    for index, rec in enumerate(records):
        writer.writerow({"episode": index, **summarize_episode(rec)})
    return buffer.getvalue()


def write_report(
    out_dir: str | os.PathLike[str],
    records: list[EpisodeRecord],
    extra: dict[str, Any],
    alpha: float = DEFAULT_ALPHA,
    failure_cost: float = 0.0,
) -> dict[str, Any]:
    """Write ``out_dir/metrics.json`` and ``out_dir/episodes.csv`` atomically; return the metrics.

    ``metrics.json`` is :func:`aggregate` merged with ``extra`` (play.py puts the ``"run"`` field
    there: ``{"task", "algo", "seed", ...}``, which :mod:`legged_firl.eval.compare` reads). A key of
    ``extra`` that would overwrite a metric, or a value that is not strict JSON (NaN, infinity,
    an unserialisable object), raises :class:`~legged_firl.errors.InputError`.
    """
    metrics = aggregate(records, alpha, failure_cost)
    clashes = sorted(set(metrics) & set(extra))
    if clashes:
        raise InputError(f"extra: keys {clashes} would overwrite metrics; use other names")
    metrics.update(extra)
    try:
        text = json.dumps(metrics, indent=2, allow_nan=False) + "\n"
    except (TypeError, ValueError) as err:
        raise InputError(f"extra: not strict JSON ({err})") from err
    out = Path(out_dir)
    # metrics.json last: its presence is what marks an evaluation as finished (sweep, compare).
    write_text_atomic(out / "episodes.csv", episodes_csv(records))
    write_text_atomic(out / "metrics.json", text)
    return metrics
