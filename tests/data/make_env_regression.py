"""Generate ``env_regression.json`` (per-step digests of fixed rollouts of three envs on CPU) and its trajectory.

The reference pins what the envs compute, bit for bit, for a fixed seed, a few worlds and a fixed
action sequence: observations (``actor`` and ``critic``), rewards (the total and each named term),
dones and time-outs, the episode outcomes of ``env.last_record`` (success, fall, fall reason),
the cost extras and the other logged scalars. Short episodes, pushes, a goal close to the start
and large actions put successes, falls, time-outs and masked resets inside the recorded steps.

Each quantity is stored as the sha256 (first 8 hex digits) of its float32 / int64 / bool bytes
per step (one space-separated string per quantity, step 1 first), keyed by task, then by group (``observations``, ``rewards``, ``outcomes``, ``extras``,
``logs``), then by name. Rewards are keyed apart from everything else so that a change meant to
touch the reward alone regenerates only that group:

    python tests/data/make_env_regression.py --groups rewards

When regenerating is legitimate: only for an intentional change of what an env computes — a new
or re-weighted reward term (e.g. the shared task reward: ``--groups rewards``), a new observation
channel (``--groups observations``), a changed termination — and the commit says which. Never to
make a refactor pass: a refactor must reproduce the reference as it is. Regenerating on another
torch, warp or mujoco version may also change the digests; the reference was made with those
pinned in pyproject.toml, on CPU.

The same code gives other bits on another kind of CPU: torch picks its CPU kernels by what the
processor offers (``torch.backends.cpu.get_cpu_capability()``: the AVX2 and AVX-512 kernels sum
in other orders), and CI's machines are not all of one kind (measured 2026-12-17: an AMD EPYC
with AVX2 differs from the Intel Xeon reference from step 4 of ``flat``, at an unchanged commit).
So the file keeps one reference per kind of machine, keyed by :func:`machine_label`; the test wants
a bit-for-bit match with this kind's reference, and on a kind with none compares the first
:data:`TRAJECTORY_STEPS` steps (actor observations, rewards, dones) with ``env_regression_trajectory.npz``
within a tolerance. Measured 2026-12-23 on the AMD EPYC (AVX2) reference machine, largest
``|a − b| / (1 + |b|)`` against that trajectory over its 6 steps: torch's portable kernels
(``ATEN_CPU_CAPABILITY=default``: another summation order, as on another kind of CPU) 1.7e-6 on ``flat`` (1.3e-6 at its former 5-ms step),
3.4e-5 on ``ramp_climb`` and 0 on ``sloped_hopper_12`` (bit-identical); past the 6 steps ``flat``'s reward
deviates by 1.5e-4 at step 7 and 4.5e-2 at step 12, and a success turns into a time-out at step 21. A
physics step 2 % longer: 0.29 on ``flat`` at 5 ms (0.11 at its 10 ms since 590ef27), 0.10 on ``ramp_climb``. The trajectory is written with the digests of an
intentional change (``--groups``) or when it is missing; another kind's recording keeps it. Run here with no ``--groups`` on a kind
not recorded yet, at a commit whose test passes on a recorded kind, it adds that kind's
reference beside the others. An intentional change (``--groups``) drops the other kinds'
references, which it makes stale: record them again on those machines.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
REFERENCE = Path(__file__).with_name("env_regression.json")
TRAJECTORY = Path(__file__).with_name("env_regression_trajectory.npz")
TRAJECTORY_STEPS = 6
"""Steps of the stored trajectory: past them, these wild actions (pushes, falls) turn a last-bit difference of
another kind of CPU into visibly different numbers (measured below), which no tolerance tells from a bug."""
GROUPS = ("observations", "rewards", "outcomes", "extras", "logs")
NUM_WORLDS = 4
STEPS = 60

CASES: dict[str, dict[str, Any]] = {
    # Goal 0.6 m ahead (radius 0.5: some worlds succeed at once), 0.5 s episodes, pushes every 0.2 s.
    "flat": {
        "overrides": [
            ("terrain.params", {"goal.x_m": 1.6}),
            ("episode_length_s", 0.5),
            ("randomization.push_interval_s", 0.2),
        ],
        "action_scale": [0.0, 0.5, 2.0, 6.0],
    },
    # Curriculum rows, the hfield, over-torque falls (ratio 3) and 1 s episodes.
    "ramp_climb": {
        "overrides": [("episode_length_s", 1.0), ("randomization.push_interval_s", 0.3)],
        "action_scale": [0.0, 1.0, 3.0, 10.0],
    },
    # Planar: 20-step horizon, goal 2 cm up the slope, gusts of tailwind, friction and mass draws.
    "sloped_hopper_12": {
        "overrides": [
            ("episode_steps", 20),
            ("goal_distance_m", 0.02),
            ("wind.force_n", 100.0),
            ("wind.direction", [1.0, 0.0, 0.0]),
            ("wind.gust_mean_interval_s", 0.05),
            ("wind.gust_duration_s", 0.04),
            ("randomization.friction_range", [0.8, 1.2]),
            ("randomization.added_base_mass_kg", [-0.5, 0.5]),
        ],
        "action_scale": [0.0, 0.3, 1.0, 3.0],
    },
}


def digest(t: torch.Tensor) -> str:
    """First 8 hex digits of the sha256 of ``t``'s bytes (float tensors as float32)."""
    t = t.detach().cpu().contiguous()
    if t.is_floating_point():
        t = t.to(torch.float32)
    return hashlib.sha256(t.numpy().tobytes()).hexdigest()[:8]


def make_env(name: str):
    """The case's env: ``NUM_WORLDS`` CPU worlds, seed 0, Finsler reward cost."""
    from legged_firl.envs.kinds import make_env as make
    from legged_firl.envs.task import load_task

    return make(
        load_task(name, CASES[name]["overrides"]), num_envs=NUM_WORLDS, device="cpu", seed=0, cost_kind="finsler"
    )


def _step_digests(obs, reward, done, extras, record) -> dict[str, dict[str, str]]:
    log = extras["log"]
    return {
        "observations": {k: digest(v) for k, v in obs.items()},
        "rewards": {"reward": digest(reward), **{k: digest(v) for k, v in log.items() if k.startswith("Reward/")}},
        "outcomes": {
            "done": digest(done),
            "time_outs": digest(extras["time_outs"]),
            "success": digest(record.success),
            "fall": digest(record.fall),
            "time_out": digest(record.time_out),
            "fall_reason": digest(record.fall_reason),
        },
        "extras": {"yardstick_cost": digest(extras["yardstick_cost"]), "metric_scale": digest(extras["metric_scale"])},
        "logs": {k: digest(v) for k, v in log.items() if not k.startswith("Reward/")},
    }


def rollout(
    env, name: str, steps: int = STEPS
) -> tuple[dict[str, dict[str, list[str]]], dict[str, int], dict[str, np.ndarray]]:
    """Digests per group, name and step of the case's fixed rollout from ``env.reset()``, outcome counts,
    and the trajectory in numbers (:func:`trajectory_arrays`).

    Step 0 holds the observations after reset; the other groups start at step 1.
    """
    scale = torch.tensor(CASES[name]["action_scale"])[:, None]  # [N, 1]
    actions_gen = torch.Generator().manual_seed(1234)
    obs = env.reset()
    out: dict[str, dict[str, list[str]]] = {g: {} for g in GROUPS}
    for k, v in obs.items():
        out["observations"].setdefault(k, []).append(digest(v))
    actor, rewards, dones = [obs["actor"].clone()], [], []
    counts = {"success": 0, "fall": 0, "time_out": 0, "resets": 0}
    for _ in range(steps):
        actions = scale * torch.randn(env.num_envs, env.num_actions, generator=actions_gen)
        obs, reward, done, extras = env.step(actions)
        record = env.last_record
        for group, values in _step_digests(obs, reward, done, extras, record).items():
            for key, value in values.items():
                out[group].setdefault(key, []).append(value)
        actor.append(obs["actor"].clone())
        rewards.append(reward.clone())
        dones.append(done.clone())
        counts["success"] += int(record.success.sum())
        counts["fall"] += int(record.fall.sum())
        counts["time_out"] += int(record.time_out.sum())
        counts["resets"] += int(done.sum())
    return out, counts, trajectory_arrays(name, actor, rewards, dones)


def trajectory_arrays(
    name: str, actor: list[torch.Tensor], rewards: list[torch.Tensor], dones: list[torch.Tensor]
) -> dict[str, np.ndarray]:
    """The first :data:`TRAJECTORY_STEPS` steps in numbers: ``NAME/actor`` [steps + 1, N, obs] float32 (from
    step 0, the reset), ``NAME/reward`` [steps, N] float32 and ``NAME/done`` [steps, N] bool (from step 1).
    What a kind of CPU without a reference of its own is compared with, with a tolerance."""
    return {
        f"{name}/actor": torch.stack(actor[: TRAJECTORY_STEPS + 1]).numpy().astype(np.float32),
        f"{name}/reward": torch.stack(rewards[:TRAJECTORY_STEPS]).numpy().astype(np.float32),
        f"{name}/done": torch.stack(dones[:TRAJECTORY_STEPS]).numpy().astype(bool),
    }


def machine_label() -> str:
    """The kind of CPU a reference belongs to: the processor's model name and torch's CPU kernels."""
    model = "unknown CPU"
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    return f"{model}, torch {torch.backends.cpu.get_cpu_capability()}"


def main(argv: list[str] | None = None) -> int:
    """Record this machine's reference (all groups, or only ``--groups``, keeping the others as they are)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--groups", nargs="+", choices=GROUPS, default=None)
    args = parser.parse_args(argv)
    references = json.loads(REFERENCE.read_text()) if REFERENCE.exists() else {}
    label = machine_label()
    if args.groups is not None and label not in references:
        print(f"no reference of {label!r} yet: record it whole first (without --groups)", file=sys.stderr)
        return 2
    if args.groups is not None:  # an intentional change: the other kinds' references are stale now
        for other in [k for k in references if k != label]:
            print(f"dropped the reference of {other!r}: record it again on such a machine")
            del references[other]
    reference = references.setdefault(label, {})
    trajectories: dict[str, np.ndarray] = {}
    for name in CASES:
        digests, counts, trajectory = rollout(make_env(name), name)
        trajectories.update(trajectory)
        entry = reference.setdefault(name, {})
        for group in args.groups or GROUPS:
            entry[group] = {k: " ".join(v) for k, v in digests[group].items()}
        entry["counts"] = counts
        print(f"{name}: {counts}")
    REFERENCE.write_text(json.dumps(references, indent=1, sort_keys=True) + "\n")
    print(f"wrote {REFERENCE} ({label!r})")
    if args.groups is not None or not TRAJECTORY.exists():  # another kind's recording keeps the stored one
        np.savez_compressed(TRAJECTORY, **trajectories)
        print(f"wrote {TRAJECTORY} ({label!r})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
