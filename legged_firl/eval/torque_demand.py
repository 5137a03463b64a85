"""How hard simple action sources push the PD actuators past their effort limit.

The over-torque termination (``termination.max_torque_ratio``) ends an episode when a joint's PD
torque demand exceeds a multiple of the effort limit. This module measures the demand ratio,
max over joints of |demand| / limit per control step, for four action sources — zero actions
(standing), Gaussian actions of std 0.5 and 1.0 (what an untrained rsl-rl policy samples with
``init_noise_std`` 0.5 / 1.0) and the scripted trot of :mod:`legged_firl.eval.estimator_walk` —
so a threshold can be chosen that a sane gait never reaches. Terminations by over-torque are
switched off while measuring; the other falls stay on and fallen worlds are reset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from legged_firl.envs.locomotion_env import LocomotionEnv
from legged_firl.errors import InputError
from legged_firl.eval.estimator_walk import trot_targets

SOURCES = ("zero", "gaussian_0.5", "gaussian_1.0", "trot")
THRESHOLDS = (1.5, 2.0, 3.0)


@dataclass
class DemandStats:
    """Distribution of the per-step demand ratio over all worlds and steps of one action source."""

    source: str
    steps: int
    p50: float
    p99: float
    p999: float
    max: float
    above: dict[float, float]
    """Fraction of steps whose ratio exceeds each threshold."""
    falls: int


def _actions(env: LocomotionEnv, source: str, t: int, generator: torch.Generator) -> torch.Tensor:
    shape = (env.num_envs, env.num_actions)
    if source == "zero":
        return torch.zeros(shape, device=env.device)
    if source.startswith("gaussian_"):
        std = float(source.split("_")[1])
        return std * torch.randn(shape, generator=generator, device=env.device)
    offsets = trot_targets(env, t * env.dt) - env.default_joint_pos
    return (offsets / env.recipe.actuator.action_scale).expand(shape)


def measure_demand(env: LocomotionEnv, source: str, steps: int = 500, seed: int = 1) -> DemandStats:
    """Run ``steps`` control steps of ``source`` from a reset and collect the demand ratio."""
    if source not in SOURCES:
        raise InputError(f"source={source!r} is not allowed; choose one of {', '.join(SOURCES)}")
    generator = torch.Generator(device=env.device).manual_seed(seed)
    saved = env.task.termination.max_torque_ratio
    env.task.termination.max_torque_ratio = 0.0
    ratios, falls = [], 0
    try:
        env.reset()
        for t in range(steps):
            env.step(_actions(env, source, t, generator))
            rec = env.last_record
            assert rec is not None  # set by every step
            falls += int(rec.fall.sum())
            # env._state is after the reset of finished worlds; keep only worlds that ran on.
            ratios.append(env.torque_demand_ratio(env._state)[~rec.done].cpu())
    finally:
        env.task.termination.max_torque_ratio = saved
    r = torch.cat(ratios).numpy()
    return DemandStats(
        source=source,
        steps=int(r.size),
        p50=float(np.percentile(r, 50)),
        p99=float(np.percentile(r, 99)),
        p999=float(np.percentile(r, 99.9)),
        max=float(r.max()),
        above={k: float((r > k).mean()) for k in THRESHOLDS},
        falls=falls,
    )


def main() -> None:
    """``python -m legged_firl.eval.torque_demand [TASK] [WORLDS]``: print the table."""
    import sys

    from legged_firl.envs.task import load_task

    task = sys.argv[1] if len(sys.argv) > 1 else "ramp_climb"
    worlds = int(sys.argv[2]) if len(sys.argv) > 2 else 64
    env = LocomotionEnv(load_task(task), num_envs=worlds, device="cpu", seed=0)
    cols = " ".join(f"{'>' + str(k) + 'x':>8}" for k in THRESHOLDS)
    print(f"{'source':>13} {'steps':>7} {'p50':>6} {'p99':>6} {'p99.9':>6} {'max':>6} {cols} {'falls':>6}")
    for source in SOURCES:
        s = measure_demand(env, source)
        above = " ".join(f"{s.above[k]:>8.4f}" for k in THRESHOLDS)
        print(
            f"{s.source:>13} {s.steps:>7} {s.p50:>6.2f} {s.p99:>6.2f} {s.p999:>6.2f} {s.max:>6.2f} {above} {s.falls:>6}"
        )


if __name__ == "__main__":
    main()
