"""Discounted returns of sketched episodes under a task's reward: which behaviour the reward prefers.

``python -m legged_firl.eval.route_returns --task platform_beam [--speed 0.8] [--set reward.KEY=VALUE]``
prints, for the task's course (row 0's geometry, column 0), the return of standing until the time-out,
of walking the straight route to the goal, of walking it and falling at the beam's entry or half way,
and (on platform_beam) of the detour, each at a constant speed: the per-step progress reward, the
undiscounted and the discounted (PPO's γ) return from the start, and the fall probability at which
setting out is worth no more than standing. On platform_beam a second table starts where a policy
that has walked to the beam decides: 0.3 m before its entry, setting out against standing there.
Only the task reward's progress, success and fall terms enter: the cost and regulariser terms depend
on the gait (they are logged per step as ``Reward/*`` in training), and the goal-heading shaping is
annealed away.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from legged_firl.envs.task import TaskConfig, load_task, split_overrides
from legged_firl.errors import ConfigError
from legged_firl.rl.presets import PPOSettings
from legged_firl.terrain.builders import recipe_params
from legged_firl.terrain.config import load_recipe


@dataclass(frozen=True)
class Sketch:
    """An episode as a path walked at constant speed, ending in ``end`` (success, fall or time-out)."""

    name: str
    path: tuple[tuple[float, float], ...]
    """Tile-local waypoints (m), the start first; the robot stands still after the last one."""
    end: str
    """``success`` (bonus on arrival), ``fall`` (penalty on reaching the last waypoint) or ``timeout``."""


def step_positions(path: Sequence[tuple[float, float]], speed_mps: float, dt: float) -> np.ndarray:
    """[T + 1, 2] positions every control step of a walk along ``path`` at ``speed_mps`` (the last: its end)."""
    pts = np.asarray(path, dtype=np.float64)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    total = float(seg.sum())
    if total == 0.0:
        return pts[:1]
    s = np.append(np.arange(0.0, total, speed_mps * dt), total)  # arc length at each step
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    return np.stack([np.interp(s, cum, pts[:, k]) for k in (0, 1)], axis=1)


def sketch_return(
    sketch: Sketch, goal: tuple[float, float], task: TaskConfig, gamma: float, dt: float, speed_mps: float
) -> dict[str, float]:
    """Undiscounted and discounted return of ``sketch`` from its start, and its length in steps."""
    rw = task.reward
    pos = step_positions(sketch.path, speed_mps, dt)
    dist = np.linalg.norm(pos - np.asarray(goal), axis=1)
    progress = dist[:-1] - dist[1:]  # [T] metres of approach per step
    if rw.target_speed_mps > 0:
        progress = np.minimum(progress, rw.target_speed_mps * dt)
    rewards = rw.progress * progress
    steps = len(rewards)
    horizon = int(math.ceil(task.episode_length_s / dt))
    if steps > horizon:  # the time limit comes first: no bonus, no penalty
        rewards, steps, end = rewards[:horizon], horizon, "timeout"
    else:
        end = sketch.end
    terminal = {"success": rw.success_bonus, "fall": -rw.fall_penalty, "timeout": 0.0}[end]
    discount = gamma ** np.arange(steps)
    return {
        "steps": steps,
        "undiscounted": float(rewards.sum() + terminal),
        "discounted": float((discount * rewards).sum() + gamma ** max(steps - 1, 0) * terminal),
    }


def sketches(task: TaskConfig) -> tuple[tuple[float, float], list[Sketch]]:
    """The goal and the sketched episodes of ``task``'s course (tile-local, row 0, column 0)."""
    spec = load_recipe(task.terrain)
    start, goal = (spec.start.x_m, spec.start.y_m), (spec.goal.x_m, spec.goal.y_m)
    out = [
        Sketch("stand until the time-out", (start,), "timeout"),
        Sketch("straight to the goal", (start, goal), "success"),
    ]
    if task.terrain.recipe == "platform_beam":
        p = recipe_params("platform_beam", spec.params)
        entry, exit_ = p.rim_m + p.platform_length_m, p.rim_m + p.platform_length_m + p.gap_length_m
        y = start[1]
        out.append(Sketch("walk to the beam's entry, stand there", (start, (entry - 0.3, y)), "timeout"))
        out.append(Sketch("beam: fall at its entry (0.3 m on)", (start, (entry + 0.3, y)), "fall"))
        out.append(Sketch("beam: fall half way", (start, ((entry + exit_) / 2, y)), "fall"))
        lane = p.rim_m + p.detour_width_m / 2
        out.append(Sketch("detour bridge", (start, (entry, lane), (exit_, lane), goal), "success"))
    elif task.terrain.recipe in ("staircase", "ramp"):
        out.append(Sketch("fall half way", (start, ((start[0] + goal[0]) / 2, start[1])), "fall"))
    return goal, out


def entry_sketches(task: TaskConfig) -> tuple[tuple[float, float], list[Sketch]]:
    """platform_beam's decision at the beam: the goal and the sketches from 0.3 m before its entry."""
    spec = load_recipe(task.terrain)
    p = recipe_params("platform_beam", spec.params)
    entry, exit_ = p.rim_m + p.platform_length_m, p.rim_m + p.platform_length_m + p.gap_length_m
    goal, y = (spec.goal.x_m, spec.goal.y_m), spec.start.y_m
    at = (entry - 0.3, y)
    return goal, [
        Sketch("stand at the entry until the time-out", (at,), "timeout"),
        Sketch("from the entry over the beam to the goal", (at, goal), "success"),
        Sketch("from the entry: fall 0.3 m on", (at, (entry + 0.3, y)), "fall"),
        Sketch("from the entry: fall half way", (at, ((entry + exit_) / 2, y)), "fall"),
    ]


def table(
    task: TaskConfig, speed_mps: float, gamma: float | None = None, from_entry: bool = False
) -> list[dict[str, Any]]:
    """One row per sketch: name, steps, returns, and the break-even fall probability of each fall sketch
    (``from_entry``: platform_beam's sketches from the beam's entry, :func:`entry_sketches`)."""
    gamma = PPOSettings().gamma if gamma is None else gamma
    dt = task.physics.timestep_s * task.control_decimation
    goal, found = entry_sketches(task) if from_entry else sketches(task)
    rows: list[dict[str, Any]] = [
        {"sketch": s.name, **sketch_return(s, goal, task, gamma, dt, speed_mps)} for s in found
    ]
    arrive = rows[1]["discounted"]
    for row, sketch in zip(rows, found):
        if sketch.end == "fall":
            # setting out (arrive with 1 - p, fall with p) is worth standing's 0 where p = V_arrive / (V_arrive - V_fall)
            # (a fall worth no less than standing: setting out is better at any p, shown as inf)
            fall = row["discounted"]
            row["break_even_fall_p"] = float(arrive / (arrive - fall)) if fall < 0 else math.inf
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    """Print the table for ``--task``."""
    parser = argparse.ArgumentParser(prog="python -m legged_firl.eval.route_returns", description=__doc__)
    parser.add_argument("--task", default="platform_beam")
    parser.add_argument("--speed", type=float, default=None, help="walking speed (m/s; default: the reward's target)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a task field")
    args = parser.parse_args(argv)
    try:
        task = load_task(args.task, split_overrides(args.set))
    except ConfigError as err:
        print(f"route_returns: error: {err}", file=sys.stderr)
        return 2
    speed = args.speed or task.reward.target_speed_mps or 0.8
    dt = task.physics.timestep_s * task.control_decimation
    rw = task.reward
    print(
        f"{task.name}: dt {dt:.3f} s, gamma {PPOSettings().gamma} (horizon ~{dt / (1 - PPOSettings().gamma):.1f} s), "
        f"{speed} m/s: progress {rw.progress * min(speed, rw.target_speed_mps or speed) * dt:.4f} a step, "
        f"success +{rw.success_bonus}, fall -{rw.fall_penalty}, time-out 0, episode {task.episode_length_s} s"
    )
    for from_entry in (False, True) if task.terrain.recipe == "platform_beam" else (False,):
        print(f"{'sketch':<42} {'steps':>6} {'return':>8} {'discounted':>11} {'break-even P(fall)':>19}")
        for row in table(task, speed, from_entry=from_entry):
            p = f"{row['break_even_fall_p']:.2f}" if "break_even_fall_p" in row else ""
            p = "any" if p == "inf" else p
            print(
                f"{row['sketch']:<42} {row['steps']:>6} {row['undiscounted']:>8.2f} {row['discounted']:>11.2f} {p:>19}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
