"""The terrain-normal estimator on real simulated contacts: an open-loop trot in place on each terrain.

No trained policy is needed: every world's robot is put on a chosen spot of the terrain and
steps in place with a scripted diagonal trot (joint-position targets). Its feet land on the real
heightfield in mujoco-warp, the env's estimator sees the stance feet exactly as during training,
and its normal is compared with the terrain's true normal under the base. This measures the
estimator, not a gait: the trot shuffles, it does not walk to a goal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from legged_firl.envs.locomotion_env import LocomotionEnv
from legged_firl.estimation import angular_error_deg

TROT_HZ = 1.6
"""Gait frequency of the scripted trot (steps per second per leg pair)."""


@dataclass
class EstimatorWalkResult:
    """Angular error of the estimate against the terrain's true normal under the base."""

    task: str
    row: int
    difficulty: float
    mean_deg: float
    p95_deg: float
    samples: int
    uniform_mean_deg: float
    """The same over the samples where the terrain under all feet and the base is one plane
    (:meth:`GroundTruth.on_one_plane`): the error of the fit itself, without the ambiguity of
    footholds that straddle a kink (ramp foot, stair nosing, beam edge)."""
    uniform_p95_deg: float
    uniform_samples: int


def trot_targets(env: LocomotionEnv, t: float) -> torch.Tensor:
    """Joint targets [J] of a diagonal trot at time ``t``: LF+RH and RF+LH alternate swing phases."""
    phase_a = math.sin(2.0 * math.pi * TROT_HZ * t)
    offsets = []
    for leg in env.recipe.legs:
        phase = phase_a if leg in ("LF", "RH") else -phase_a
        lift = max(0.0, phase)
        # Legs bend the same way at the hip and knee ("X" configuration): front and hind mirror.
        sign = 1.0 if leg.endswith("F") else -1.0
        offsets += [0.0, sign * 0.35 * lift, -sign * 0.7 * lift]
    return env.default_joint_pos + torch.tensor(offsets, device=env.device)


def measure_estimator(
    env: LocomotionEnv, spots_local: list[tuple[float, float]], seconds: float = 6.0, warmup_s: float = 1.5
) -> list[EstimatorWalkResult]:
    """Trot in place at tile-local ``spots_local`` of column 0 on every terrain row; error per row.

    Worlds are spread over rows (world i on row ``i % num_rows``) and spots; the estimator's error
    is sampled every control step after ``warmup_s`` while the robot is upright.
    """
    n, grid = env.num_envs, env.grid
    rows = torch.arange(n, device=env.device) % grid.num_rows
    spots = torch.tensor(spots_local, dtype=torch.float32, device=env.device)[
        (torch.arange(n) // grid.num_rows) % len(spots_local)
    ]
    origins = torch.tensor(
        [grid.tile_origin(int(r), 0) for r in range(grid.num_rows)], dtype=torch.float32, device=env.device
    )
    xy = origins[rows] + spots  # [N, 2]
    qpos = env.sim.qpos0.expand(n, -1).clone()
    qpos[:, 0:2] = xy
    qpos[:, 2] = env.ground.height(xy) + env.recipe.base_height_m
    env.sim.reset_worlds(torch.ones(n, dtype=torch.bool, device=env.device), qpos, torch.zeros_like(env.sim.qvel))
    env.sim.xfrc_applied.zero_()
    env.estimator.reset(torch.ones(n, dtype=torch.bool, device=env.device))

    errors: list[torch.Tensor] = []
    upright: list[torch.Tensor] = []
    uniform: list[torch.Tensor] = []
    steps = int(seconds / env.dt)
    for k in range(steps):
        env.sim.ctrl[:, env._act_idx] = trot_targets(env, k * env.dt)
        env.sim.step()
        state = env._read_state()
        env._sense(state)  # the task's estimator (footholds, contact normals or the scan plane) takes this step
        if k * env.dt >= warmup_s:
            base = env.ground.query(state["base_pos"][:, :2])
            truth = base["normal"]
            errors.append(angular_error_deg(env.estimator.normal, truth))
            upright.append((state["gravity_b"][:, 2] < -0.8) & state["finite"])
            uniform.append(env.ground.on_one_plane(state["base_pos"][:, :2], base, state["foot_pos"][:, :, :2]))
    err = torch.stack(errors).cpu().numpy()  # [T, N]
    ok = torch.stack(upright).cpu().numpy()
    flat_support = torch.stack(uniform).cpu().numpy()
    results = []
    for r in range(grid.num_rows):
        cols = (rows == r).cpu().numpy()
        values = err[:, cols][ok[:, cols]]
        if values.size == 0:
            continue
        on_plane = err[:, cols][ok[:, cols] & flat_support[:, cols]]
        results.append(
            EstimatorWalkResult(
                task=env.task.name,
                row=r,
                difficulty=float(grid.difficulty[r]),
                mean_deg=float(values.mean()),
                p95_deg=float(np.percentile(values, 95)),
                samples=int(values.size),
                uniform_mean_deg=float(on_plane.mean()) if on_plane.size else float("nan"),
                uniform_p95_deg=float(np.percentile(on_plane, 95)) if on_plane.size else float("nan"),
                uniform_samples=int(on_plane.size),
            )
        )
    return results


def main() -> None:
    """``python -m legged_firl.eval.estimator_walk TASK [WORLDS] [KEY=VALUE ...]``: print the error
    per terrain row (KEY=VALUE overrides the task, e.g. ``estimator.mode=contact_normal``)."""
    import sys

    from legged_firl.envs.task import load_task, split_overrides

    task = sys.argv[1] if len(sys.argv) > 1 else "ramp_climb"
    worlds = int(sys.argv[2]) if len(sys.argv) > 2 else 20
    overrides = split_overrides(["terrain.num_cols=1", *sys.argv[3:]])
    env = LocomotionEnv(load_task(task, overrides), num_envs=worlds, device="cpu")
    spots = SPOTS[task]
    print(
        f"{'task':>14} {'row':>4} {'difficulty':>10} {'mean_deg':>9} {'p95_deg':>8} {'samples':>8}"
        f" {'1plane_mean':>11} {'1plane_p95':>10} {'1plane_n':>8}"
    )
    for r in measure_estimator(env, spots):
        print(
            f"{r.task:>14} {r.row:>4} {r.difficulty:>10.3f} {r.mean_deg:>9.2f} {r.p95_deg:>8.2f} {r.samples:>8}"
            f" {r.uniform_mean_deg:>11.2f} {r.uniform_p95_deg:>10.2f} {r.uniform_samples:>8}"
        )


SPOTS: dict[str, list[tuple[float, float]]] = {
    "ramp_climb": [(3.0, 3.0), (3.25, 4.0), (3.5, 5.0), (3.0, 4.5)],  # on the ramp face
    "staircase": [(3.2, 4.0), (3.6, 3.5), (4.0, 4.5), (3.4, 4.2)],  # on the steps
    "platform_beam": [(3.5, 5.0), (3.0, 5.0), (4.0, 5.0), (3.5, 5.0)],  # on the beam
    "flat": [(2.0, 4.0), (3.0, 3.0), (4.0, 5.0), (2.5, 4.5)],
}
"""Tile-local spots (m) where the robots trot, per task."""

if __name__ == "__main__":
    main()
