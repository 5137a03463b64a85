"""How many solver iterations a world needs, and what a lower cap costs in accuracy: the data for ``physics.iterations``.

``python -m legged_firl.eval.solver_load TASK [--worlds N] [--steps S] [--every K] [--caps 2 4 6 10] [--set K=V ...]``
drives the task's env (curriculum off: worlds on every row) with Gaussian joint-position actions of
std ``--action-std`` and, every ``K`` control steps, solves the same instant again with each cap:
``mjw.forward`` from the env's own state (positions, velocities, targets and the solver's warm start)
with ``opt.iterations`` set to the cap, against a reference solve at ``--reference`` iterations
(line search 50). Per cap it prints the share of world-instants the reference solve needed no more
iterations for (it converged to the model's tolerance within the cap), and the error of the capped
solve's accelerations against the reference: the base's linear acceleration in m/s² (p50, p99, max)
and the joints' in rad/s². Upright worlds only (a world that has fallen is reset). The counts do not
depend on the device; the speed a cap buys does, and is what ``scripts/benchmark.py --set
physics.iterations=K`` measures.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp

from legged_firl.envs.locomotion_env import LocomotionEnv
from legged_firl.eval.contact_load import diagnostic_env, diagnostic_parser

REFERENCE_LS_ITERATIONS = 50


@dataclass
class CapAccuracy:
    """One cap's agreement with the reference solve over the sampled upright world-instants."""

    cap: int
    samples: int
    converged_share: float
    """Share of samples whose reference solve took at most ``cap`` iterations."""
    base_acc_err_p50: float
    base_acc_err_p99: float
    base_acc_err_max: float
    """|Δ base linear acceleration| against the reference, m/s²."""
    joint_acc_err_p99: float
    """max over joints of |Δ joint acceleration|, rad/s², p99 over samples."""
    base_acc_ref_p99: float
    """|base linear acceleration| of the reference solve, m/s², p99: the scale of the errors."""
    joint_acc_ref_p99: float
    """max over joints of |joint acceleration| of the reference solve, rad/s², p99."""


def _solve(env: LocomotionEnv, iterations: int, ls_iterations: int) -> tuple[torch.Tensor, torch.Tensor]:
    """qacc [N, nv] and solver iterations [N] of one ``mjw.forward`` at the env's current state."""
    sim = env.sim
    opt = dataclasses.replace(sim.model.opt, iterations=iterations, ls_iterations=ls_iterations)
    model = dataclasses.replace(sim.model, opt=opt)
    with wp.ScopedDevice(sim.wp_device):
        mjw.forward(model, sim.data)
        wp.synchronize()
    return wp.to_torch(sim.data.qacc).clone(), wp.to_torch(sim.data.solver_niter).clone()


def measure_caps(
    env: LocomotionEnv,
    steps: int,
    every: int,
    caps: list[int],
    reference: int,
    action_std: float,
    seed: int = 0,
) -> list[CapAccuracy]:
    """Drive ``env`` for ``steps`` control steps; every ``every`` steps compare each cap's solve with the reference's."""
    gen = torch.Generator(device=env.device).manual_seed(seed)
    ls = env.task.physics.ls_iterations
    ref_niter: list[torch.Tensor] = []
    ref_scale: list[tuple[torch.Tensor, torch.Tensor]] = []
    errors: dict[int, list[tuple[torch.Tensor, torch.Tensor]]] = {cap: [] for cap in caps}
    warmstart = env.sim.qacc_warmstart
    for step in range(steps):
        actions = action_std * torch.randn(env.num_envs, env.num_actions, device=env.device, generator=gen)
        _, _, dones, extras = env.step(actions)
        if (step + 1) % every:
            continue
        upright = ~(dones.bool() & ~extras["time_outs"].bool())
        kept_warmstart = warmstart.clone()
        qacc_ref, niter = _solve(env, reference, REFERENCE_LS_ITERATIONS)
        ref_niter.append(niter[upright])
        ref_scale.append((qacc_ref[upright, 0:3].norm(dim=-1), qacc_ref[upright, 6:].abs().amax(dim=-1)))
        for cap in caps:
            qacc, _ = _solve(env, cap, ls)
            diff = (qacc - qacc_ref)[upright]
            errors[cap].append((diff[:, 0:3].norm(dim=-1), diff[:, 6:].abs().amax(dim=-1)))
        warmstart.copy_(kept_warmstart)  # forward leaves it alone; this makes sure the rollout goes on unchanged
    needed = torch.cat(ref_niter).cpu().numpy()
    base_ref = torch.cat([b for b, _ in ref_scale]).cpu().numpy()
    joint_ref = torch.cat([j for _, j in ref_scale]).cpu().numpy()
    out = []
    for cap in caps:
        base = torch.cat([b for b, _ in errors[cap]]).cpu().numpy()
        joint = torch.cat([j for _, j in errors[cap]]).cpu().numpy()
        out.append(
            CapAccuracy(
                cap=cap,
                samples=int(needed.size),
                converged_share=float((needed <= cap).mean()),
                base_acc_err_p50=float(np.percentile(base, 50)),
                base_acc_err_p99=float(np.percentile(base, 99)),
                base_acc_err_max=float(base.max()),
                joint_acc_err_p99=float(np.percentile(joint, 99)),
                base_acc_ref_p99=float(np.percentile(base_ref, 99)),
                joint_acc_ref_p99=float(np.percentile(joint_ref, 99)),
            )
        )
    return out


def main(argv: list[str] | None = None) -> None:
    """Print the per-cap table."""
    parser = diagnostic_parser("python -m legged_firl.eval.solver_load", __doc__.split("\n")[0], action_std=0.5)
    parser.add_argument("--every", type=int, default=10, help="compare the caps every K control steps")
    parser.add_argument("--caps", type=int, nargs="+", default=[2, 4, 6, 10])
    parser.add_argument("--reference", type=int, default=100, help="iterations of the reference solve")
    args = parser.parse_args(argv)
    bad = [c for c in args.caps if c < 1] + ([args.reference] if args.reference < max(args.caps) else [])
    if bad or args.every < 1:
        parser.error(f"--caps must be >= 1, --reference >= every cap and --every >= 1 (got {bad or args.every})")
    env = diagnostic_env(args)
    task = env.task
    print(
        f"{args.task}: {args.worlds} worlds x {args.steps} control steps, actions N(0, {args.action_std}^2), caps"
        f" compared every {args.every} steps against {args.reference} iterations; the task runs"
        f" {task.physics.iterations} (line search {task.physics.ls_iterations})"
    )
    rows = measure_caps(env, args.steps, args.every, args.caps, args.reference, args.action_std)
    print(
        f"reference scale (p99): base acceleration {rows[0].base_acc_ref_p99:.2f} m/s²,"
        f" largest joint acceleration {rows[0].joint_acc_ref_p99:.1f} rad/s²"
    )
    print(
        f"{'cap':>4} {'samples':>8} {'converged':>10} {'base err p50':>13} {'p99':>8} {'max':>8} {'joint err p99':>14}"
    )
    for x in rows:
        print(
            f"{x.cap:>4} {x.samples:>8} {100 * x.converged_share:>9.1f}% {x.base_acc_err_p50:>13.4f}"
            f" {x.base_acc_err_p99:>8.3f} {x.base_acc_err_max:>8.3f} {x.joint_acc_err_p99:>14.2f}"
        )


if __name__ == "__main__":
    main()
