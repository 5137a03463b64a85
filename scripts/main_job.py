#!/usr/bin/env python
"""Train the main job for several seeds and tabulate the evaluations: ``python scripts/main_job.py --seeds 0 1 2 3 4``.

Writes OUT/seed<S>/ (each seed's run and its eval/), OUT/main_job.json and OUT/main_job.md.
"""

from __future__ import annotations

from collections.abc import Sequence

from legged_firl.eval.cli import OneLineArgumentParser, run_cli


def main(argv: Sequence[str] | None = None) -> int:
    """Parse arguments, then train, evaluate and tabulate every seed."""
    parser = OneLineArgumentParser(prog="main_job.py", description=__doc__)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="default: 0 1 2 3 4")
    parser.add_argument("--iterations", type=int, default=None, help="learning iterations per seed (default: 300)")
    parser.add_argument("--episodes", type=int, default=200, help="evaluation episodes per seed (default: 200)")
    parser.add_argument("--out", default="runs/main_job", help="output folder (default: runs/main_job)")
    args = parser.parse_args(argv)

    from legged_firl.main_job import MainJobRequest, run_main_job

    run_main_job(MainJobRequest(seeds=args.seeds, iterations=args.iterations, episodes=args.episodes, out=args.out))
    print(f"table written to {args.out}/main_job.md and {args.out}/main_job.json")
    return 0


if __name__ == "__main__":
    run_cli(main, "main_job.py")
