#!/usr/bin/env python
"""Train a policy: ``python scripts/train.py --task ramp_climb --algo firl`` (no options: a short CPU run on ``flat``)."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from legged_firl.eval.cli import OneLineArgumentParser, run_cli
from legged_firl.rl import presets


def main(argv: Sequence[str] | None = None) -> int:
    """Parse arguments, validate them all, then train."""
    parser = OneLineArgumentParser(prog="train.py", description=__doc__)
    parser.add_argument(
        "--task", default=None, help="task name (see --list-tasks); default: flat, or the --resume checkpoint's"
    )
    parser.add_argument(
        "--algo",
        default=None,
        help=f"{' | '.join(presets.ALGORITHMS)} (default: ppo, or the --resume checkpoint's) -- {presets.help_text()}",
    )
    parser.add_argument(
        "--num-envs",
        type=int,
        default=None,
        help="parallel worlds, 1 to 2**20 (default: 128 on CPU, the task's on GPU, or the --resume checkpoint's)",
    )
    parser.add_argument(
        "--max-iterations",
        type=int,
        default=None,
        help="learning iterations, 0 to 10**9; with --resume, how many more (default: 300 on CPU, 1500 on GPU)",
    )
    parser.add_argument("--device", default="cpu", help="cpu | cuda | cuda:I")
    parser.add_argument(
        "--seed", type=int, default=None, help="0 to 2**32-1 (default: 0, or the --resume checkpoint's)"
    )
    parser.add_argument("--run-dir", default=None, help="output folder (default: runs/TASK/ALGO_sSEED_TIME)")
    parser.add_argument(
        "--resume",
        default=None,
        help="checkpoint to continue from: its task, settings, seed and worlds; --set on top (see training.FROZEN_ON_RESUME)",
    )
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a task or algo field")
    parser.add_argument("--save-interval", type=int, default=None, help="iterations between checkpoints")
    parser.add_argument(
        "--time-limit-min",
        type=float,
        default=None,
        metavar="MIN",
        help="wall-clock budget of learning in minutes (env build and kernel compile not counted): the first"
        " iteration that ends past it is the last, then the run ends normally (checkpoint, export)",
    )
    parser.add_argument(
        "--progress-every",
        type=int,
        default=None,
        metavar="N",
        help="print one progress line every N iterations (and after the first and last); default: about 30 a run",
    )
    parser.add_argument(
        "--full-summary", action="store_true", help="also print rsl-rl's per-iteration summary (some 40 lines each)"
    )
    parser.add_argument(
        "--step-graph",
        action="store_true",
        help="replay each env step (physics, observations, reward, resets) as one CUDA graph (cuda only)",
    )
    parser.add_argument(
        "--rollout-graph",
        action="store_true",
        help="replay each rollout step (the policy's action, the env step, the storage writes) as one CUDA graph "
        "per step index (cuda only)",
    )
    parser.add_argument(
        "--distributed", action="store_true", help="multi-GPU through torchrun (one cuda:LOCAL_RANK per rank)"
    )
    parser.add_argument("--list-tasks", action="store_true", help="print the known tasks and exit")
    args = parser.parse_args(argv)

    from legged_firl.envs.task import list_tasks

    if args.list_tasks:
        print("\n".join(list_tasks()))
        return 0
    from legged_firl.training import TrainRequest, final_checkpoint, plan_training, play_command, resume_notice, train

    plan = plan_training(
        TrainRequest(
            task=args.task,
            algo=args.algo,
            num_envs=args.num_envs,
            max_iterations=args.max_iterations,
            device=args.device,
            seed=args.seed,
            run_dir=args.run_dir,
            resume=args.resume,
            overrides=args.set,
            distributed=args.distributed,
            save_interval=args.save_interval,
            time_limit_min=args.time_limit_min,
            progress_every=args.progress_every,
            full_summary=args.full_summary,
            step_graph=args.step_graph,
            rollout_graph=args.rollout_graph,
        )
    )
    notice = resume_notice(plan)
    if notice is not None:
        print(notice)
    from legged_firl.rl.runner import TrainingStopped

    try:
        run_dir = train(plan)
    except TrainingStopped as stop:
        print(
            f"train.py: interrupted after iteration {stop.iteration}; checkpoint saved to {stop.checkpoint}",
            file=sys.stderr,
        )
        return 130
    except KeyboardInterrupt:
        print("train.py: interrupted; stopped without a new checkpoint", file=sys.stderr)
        return 130
    print(f"run written to {run_dir}")
    checkpoint = final_checkpoint(run_dir) if plan.rank == 0 else None
    if checkpoint is not None:
        print(f"final checkpoint: {checkpoint}")
        print(f"evaluate it with: {play_command(checkpoint)}")
    return 0


if __name__ == "__main__":
    run_cli(main, "train.py")
