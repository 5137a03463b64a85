"""What the actor's height scan sees of the beam, row by row: can a policy tell one beam width from the next?

``python -m legged_firl.eval.scan_width [--task platform_beam] [--set KEY=VALUE ...]`` places a robot on the
middle of each row's beam (column 0, facing the course, the task's own scan grid) at lateral offsets from
-10 to +10 cm in 1-cm steps, and counts the scan points of the scan's row under the base that read the beam's
top (within 5 cm of its height on the centre line). It prints, per row, the beam width and how many offsets gave
each count. Two rows whose counts coincide at most offsets look alike to the actor at the beam's middle; the
heightfield's bilinear surface (``terrain.resolution_m`` cells) narrows each beam's readable top a little.
Geometry only: no env, no physics, no policy.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from legged_firl.envs.task import TaskConfig, load_task, split_overrides
from legged_firl.errors import ConfigError
from legged_firl.estimation import scan_grid, scan_world_xy
from legged_firl.terrain import GroundTruth, build_terrain

OFFSETS_M = tuple(round(0.01 * k, 2) for k in range(-10, 11))
"""Lateral offsets of the base from the beam's centre line (m)."""
ALONG_M = 2.5
"""Distance from the row's start to the probe, along the course: the beam spans about 1-4 m of it."""
TOP_TOL_M = 0.05
"""A scan point reads the beam's top if its height is within this of the top's height on the centre line."""


@dataclass(frozen=True)
class BeamRow:
    """One row's beam as the scan sees it."""

    row: int
    width_m: float
    counts: list[int]
    """Scan points on the beam's top at each of ``OFFSETS_M``."""


def beam_counts(task: TaskConfig) -> list[BeamRow]:
    """Per row of ``task``'s course, the scan's view of its beam (module docstring)."""
    if task.terrain.recipe != "platform_beam":
        raise ConfigError(f"task {task.name!r} has terrain {task.terrain.recipe!r}; needs platform_beam")
    grid = build_terrain(task.terrain)
    ground = GroundTruth(grid)
    obs = task.observations
    points = scan_grid(obs.scan_size_m, obs.scan_spacing_m, obs.scan_offset_m)  # [S, 2] yaw frame
    xs = points[:, 0]
    under = (xs - xs[xs.abs().argmin()]).abs() < 1e-6  # [S] the scan's row nearest the base
    rows = []
    for r in range(grid.num_rows):
        sx, sy, _, yaw = (float(v) for v in grid.starts[r, 0])
        ahead = np.array([math.cos(yaw), math.sin(yaw)])
        left = np.array([-math.sin(yaw), math.cos(yaw)])
        centre = np.array([sx, sy]) + ALONG_M * ahead
        top = ground.height(torch.tensor(centre, dtype=torch.float32)[None])[0]  # the beam's top on its centre line
        bases = torch.tensor(centre + np.outer(OFFSETS_M, left), dtype=torch.float32)  # [O, 2]
        xy = scan_world_xy(points, bases, torch.full((len(OFFSETS_M),), yaw))  # [O, S, 2]
        heights = ground.height(xy.reshape(-1, 2)).reshape(len(OFFSETS_M), -1)  # [O, S]
        counts = (heights[:, under] > top - TOP_TOL_M).sum(dim=1).tolist()
        rows.append(BeamRow(r, float(grid.difficulty[r]), counts))
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    """Print the table for ``--task``."""
    parser = argparse.ArgumentParser(prog="python -m legged_firl.eval.scan_width", description=__doc__)
    parser.add_argument("--task", default="platform_beam")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a task field")
    args = parser.parse_args(argv)
    try:
        task = load_task(args.task, split_overrides(args.set))
        rows = beam_counts(task)
    except ConfigError as err:
        print(f"scan_width: error: {err}", file=sys.stderr)
        return 2
    obs = task.observations
    print(
        f"{task.name}: scan {obs.scan_size_m} m at {obs.scan_spacing_m} m, the scan row under the base; "
        f"{len(OFFSETS_M)} lateral offsets {OFFSETS_M[0]:+.2f}..{OFFSETS_M[-1]:+.2f} m, {ALONG_M} m along the course"
    )
    print(f"{'row':>3} {'beam (m)':>8}  points on the beam's top: offsets with that count")
    for row in rows:
        hist = Counter(row.counts)
        spread = ", ".join(f"{n}: {hist[n]}" for n in sorted(hist, reverse=True))
        print(f"{row.row:>3} {row.width_m:>8.2f}  {spread}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
