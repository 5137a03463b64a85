"""How many contacts and constraint rows a world needs, per terrain row: the data for ``nconmax`` / ``njmax``.

``python -m legged_firl.eval.contact_load TASK [--worlds N] [--steps S] [--action-std A] [--set K=V ...]``
drives the task's env (curriculum off: worlds on every row) with Gaussian joint-position actions
of std ``A`` — an untrained policy, which stumbles, kicks and falls, the heaviest contact load
training sees — and records, after every control step, each world's contact count and its
constraint rows (``nefc``, of the last physics substep). It prints per row the p99 and the
maximum of both, separately for worlds that stay upright and for worlds that end the step fallen
(a fallen world is reset, so what it drops matters less), and how often each exceeded the limits
the env allocates. Device-independent: the counts are the same on the CPU and the GPU.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np
import torch
import warp as wp

from legged_firl.envs.locomotion_env import LocomotionEnv


@dataclass
class RowLoad:
    """Contacts and constraint rows per world on one terrain row (control steps × worlds samples)."""

    row: int
    difficulty: float
    samples: int
    contacts_p99: float
    contacts_max: int
    nefc_p99: float
    nefc_max: int
    fallen_contacts_max: int
    fallen_nefc_max: int
    over_nconmax: int
    """Upright samples with more contacts than the per-world share ``nconmax``."""
    over_njmax: int
    """Upright samples with more constraint rows than ``njmax`` (rows dropped in a live world)."""


def contacts_per_world(env: LocomotionEnv) -> torch.Tensor:
    """[N] contacts each world has after the last physics substep."""
    worldid = wp.to_torch(env.sim.data.contact.worldid).long()  # [naconmax]; the first nacon are live
    live = torch.arange(worldid.numel(), device=worldid.device) < env.sim.nacon  # no host sync
    return torch.bincount(worldid.clamp(0, env.num_envs - 1), weights=live.float(), minlength=env.num_envs).long()


def measure_load(env: LocomotionEnv, steps: int, action_std: float, seed: int = 0) -> list[RowLoad]:
    """Drive ``env`` ``steps`` control steps with N(0, action_std²) actions; loads per row."""
    gen = torch.Generator(device=env.device).manual_seed(seed)
    contacts, nefc, rows, fallen = [], [], [], []
    for _ in range(steps):
        rows.append(env.rows.clone())
        actions = action_std * torch.randn(env.num_envs, env.num_actions, device=env.device, generator=gen)
        _, _, dones, extras = env.step(actions)
        contacts.append(contacts_per_world(env))
        nefc.append(env.sim.nefc.clone())
        fallen.append(dones.bool() & ~extras["time_outs"].bool())
    c = torch.stack(contacts).cpu().numpy()
    e = torch.stack(nefc).cpu().numpy()
    r = torch.stack(rows).cpu().numpy()
    f = torch.stack(fallen).cpu().numpy()
    out = []
    for row in range(env.num_rows):
        live = (r == row) & ~f
        dead = (r == row) & f
        if not live.any():
            continue
        out.append(
            RowLoad(
                row=row,
                difficulty=float(env.grid.difficulty[row]),
                samples=int(live.sum()),
                contacts_p99=float(np.percentile(c[live], 99)),
                contacts_max=int(c[live].max()),
                nefc_p99=float(np.percentile(e[live], 99)),
                nefc_max=int(e[live].max()),
                fallen_contacts_max=int(c[dead].max()) if dead.any() else 0,
                fallen_nefc_max=int(e[dead].max()) if dead.any() else 0,
                over_nconmax=int((c[live] > env.task.physics.nconmax).sum()),
                over_njmax=int((e[live] > env.task.physics.njmax).sum()),
            )
        )
    return out


def diagnostic_parser(prog: str, description: str, action_std: float) -> argparse.ArgumentParser:
    """The arguments the per-world load diagnostics share: task, worlds, control steps, action std, --set."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("task")
    parser.add_argument("--worlds", type=int, default=64)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--action-std", type=float, default=action_std)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    return parser


def diagnostic_env(args: argparse.Namespace) -> LocomotionEnv:
    """The task's env on the CPU with the curriculum off (worlds on every row) and ``--set`` applied."""
    from legged_firl.envs.task import load_task, split_overrides

    task = load_task(args.task, split_overrides(["curriculum.enabled=false", *args.set]))
    return LocomotionEnv(task, num_envs=args.worlds, device="cpu")


def main(argv: list[str] | None = None) -> None:
    """Print the per-row table."""
    parser = diagnostic_parser("python -m legged_firl.eval.contact_load", __doc__.split("\n")[0], action_std=1.0)
    args = parser.parse_args(argv)
    env = diagnostic_env(args)
    task = env.task
    print(
        f"{args.task}: {args.worlds} worlds x {args.steps} control steps, actions N(0, {args.action_std}^2);"
        f" limits nconmax {task.physics.nconmax} (per-world share), njmax {task.physics.njmax}"
    )
    print(
        f"{'row':>4} {'difficulty':>10} {'samples':>8} {'con p99':>8} {'con max':>8} {'nefc p99':>9} {'nefc max':>9}"
        f" {'fallen con':>10} {'fallen nefc':>11} {'>nconmax':>9} {'>njmax':>7}"
    )
    for x in measure_load(env, args.steps, args.action_std):
        print(
            f"{x.row:>4} {x.difficulty:>10.3f} {x.samples:>8} {x.contacts_p99:>8.1f} {x.contacts_max:>8}"
            f" {x.nefc_p99:>9.1f} {x.nefc_max:>9} {x.fallen_contacts_max:>10} {x.fallen_nefc_max:>11}"
            f" {x.over_nconmax:>9} {x.over_njmax:>7}"
        )


if __name__ == "__main__":
    main()
