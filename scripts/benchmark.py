#!/usr/bin/env python
"""Measure bare physics, env and training throughput: ``python scripts/benchmark.py --task ramp_climb --device cuda --num-envs 8192``."""

from __future__ import annotations

import json
from collections.abc import Sequence

from legged_firl.eval.cli import OneLineArgumentParser, run_cli


def main(argv: Sequence[str] | None = None) -> int:
    """Parse arguments, measure, print a table and write JSON."""
    parser = OneLineArgumentParser(prog="benchmark.py", description=__doc__)
    parser.add_argument("--task", default="flat")
    parser.add_argument("--algo", default="ppo")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--num-envs", type=int, nargs="+", default=[64])
    parser.add_argument("--steps", type=int, default=50, help="timed env steps per measurement")
    parser.add_argument("--train-iterations", type=int, default=3)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--eager", action="store_true", help="also time uncaptured (eager) physics")
    parser.add_argument(
        "--step-graph",
        action="store_true",
        help="also time env.step replayed as one CUDA graph, and train with it (cuda only)",
    )
    parser.add_argument(
        "--profile-steps",
        type=int,
        default=0,
        metavar="K",
        help="also profile K env steps (torch.profiler table in the JSON)",
    )
    parser.add_argument(
        "--collision-sets",
        action="store_true",
        help="also time bare physics with the base's, thighs', shanks' terrain collisions off (quadruped tasks)",
    )
    parser.add_argument(
        "--update-graph",
        action="store_true",
        help="also train with algo.update_graph=true (the PPO update on the device; one graph per step on cuda)",
    )
    parser.add_argument(
        "--rollout-graph",
        action="store_true",
        help="also train with each rollout step (action, env step, storage writes) as one CUDA graph (cuda only; "
        "with --update-graph the update's graph too)",
    )
    parser.add_argument(
        "--profile-iteration",
        action="store_true",
        help="also profile one training iteration in the last setting trained (tables and host reads in the JSON)",
    )
    parser.add_argument(
        "--policy",
        default=None,
        metavar="CHECKPOINT",
        help="a train.py checkpoint of --task/--algo: its actor walks the worlds before the timings (their physics"
        " as trained, instead of random targets)",
    )
    parser.add_argument("--out", default=None, help="JSON file to write (default: print only)")
    args = parser.parse_args(argv)
    from legged_firl import ranges

    for count in args.num_envs:
        ranges.check_int("--num-envs", count, 1, ranges.MAX_WORLDS)
    ranges.check_int("--steps", args.steps, 1, ranges.MAX_STEPS)
    ranges.check_int("--train-iterations", args.train_iterations, 1, ranges.MAX_ITERATIONS)
    ranges.check_int("--profile-steps", args.profile_steps, 0, ranges.MAX_STEPS)
    if args.step_graph and args.device == "cpu":
        parser.error("--step-graph needs --device cuda (on cpu the physics is already one graph)")
    if args.rollout_graph and args.device == "cpu":
        parser.error("--rollout-graph needs --device cuda (on cpu there are no graphs to replay)")
    from legged_firl.atomic import atomic_path
    from legged_firl.bench_table import table
    from legged_firl.benchmark import BenchRequest, measure

    done: list[dict] = []

    def write(report: dict) -> None:
        with atomic_path(args.out) as tmp:
            tmp.write_text(json.dumps(report, indent=2))

    def on_row(row: dict) -> None:  # a world count's figures reach --out as soon as they are measured
        done.append(row)
        if args.out:
            write({"task": args.task, "algo": args.algo, "device": args.device, "partial": True, "results": done})

    report = measure(
        BenchRequest(
            task=args.task,
            algo=args.algo,
            device=args.device,
            num_envs=args.num_envs,
            steps=args.steps,
            train_iterations=args.train_iterations,
            overrides=args.set,
            eager=args.eager,
            step_graph=args.step_graph,
            profile_steps=args.profile_steps,
            collision_sets=args.collision_sets,
            update_graph=args.update_graph,
            rollout_graph=args.rollout_graph,
            profile_iteration=args.profile_iteration,
            policy=args.policy,
        ),
        on_row=on_row,
    )
    print(table(report))
    if args.out:
        write(report)
    return 0


if __name__ == "__main__":
    run_cli(main, "benchmark.py")
