"""Sweep hyper-parameters over seeds: train and evaluate every grid point, then compare.

    python scripts/sweep.py --task T --algo A --grid algo.alpha=0.05,0.1,0.2,0.5,1.0
        [--grid cost.eta=0,0.5,1,2] [--seeds 3] [--num-envs N] [--max-iterations K]
        [--device D] [--episodes E] [--set k=v ...] [--out DIR] [--dry-run] [--parallel P]

Runs train.py and play.py (next to this script) as subprocesses, one point × seed at a time
(--parallel P runs P at once, for a GPU machine), skips points evaluated before, and writes
DIR/compare.md, compare.csv and pareto.png over all finished runs. Exit 1 if any run failed.
"""

from __future__ import annotations

import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from legged_firl.eval.cli import OneLineArgumentParser, run_cli
from legged_firl.eval.compare import compare_runs, write_comparison
from legged_firl.study.sweep import (
    dry_run_lines,
    execute_sweep,
    parse_grid,
    parse_override,
    parse_seeds,
    plan_sweep,
    swept_key,
)

SCRIPTS_DIR = Path(__file__).resolve().parent


def build_parser() -> OneLineArgumentParser:
    """The command line of this script."""
    parser = OneLineArgumentParser(prog="sweep.py", description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True, help="task name (as train.py --task)")
    parser.add_argument("--algo", required=True, help="algorithm (as train.py --algo)")
    parser.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...", help="a swept config key")
    parser.add_argument(
        "--seeds",
        default="3",
        help="a count N (seeds 0..N-1), or a list of seeds and ranges: 0,4,7 or 1-2 or 3-3 (default 3)",
    )
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a fixed override for all runs")
    parser.add_argument("--num-envs", type=int, default=None, help="train.py --num-envs")
    parser.add_argument("--max-iterations", type=int, default=None, help="train.py --max-iterations")
    parser.add_argument("--episodes", type=int, default=None, help="play.py --episodes")
    parser.add_argument("--device", default=None, help="train.py/play.py --device (cpu, cuda, cuda:I)")
    parser.add_argument("--out", default=None, help="sweep folder (default runs/sweeps/TASK_ALGO)")
    parser.add_argument("--parallel", type=int, default=1, help="runs at once (default 1)")
    parser.add_argument("--dry-run", action="store_true", help="print the commands and exit")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Plan, run and compare the sweep; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not 1 <= args.parallel <= 1024:
        parser.error(f"--parallel {args.parallel} is not allowed; allowed: an integer in [1, 1024]")
    out = Path(args.out) if args.out is not None else Path("runs") / "sweeps" / f"{args.task}_{args.algo}"
    grid = [parse_grid(spec) for spec in args.grid]
    runs = plan_sweep(
        task=args.task,
        algo=args.algo,
        grid=grid,
        seeds=parse_seeds(args.seeds),
        out_dir=out,
        scripts_dir=SCRIPTS_DIR,
        fixed=[parse_override(spec) for spec in args.set],
        num_envs=args.num_envs,
        max_iterations=args.max_iterations,
        device=args.device,
        episodes=args.episodes,
    )
    if args.dry_run:
        print("\n".join(dry_run_lines(runs)))
        compare_cmd = [sys.executable, str(SCRIPTS_DIR / "compare.py"), *(str(run.run_dir) for run in runs)]
        key = swept_key(grid)
        compare_cmd += ["--out", str(out), *(["--sweep", key] if key is not None else [])]
        print(f"# then, over the finished runs\n{shlex.join(compare_cmd)}")
        return 0
    outcomes = execute_sweep(runs, parallel=args.parallel)
    finished = [outcome.run.run_dir for outcome in outcomes if outcome.status in ("ok", "skipped")]
    failed = [outcome for outcome in outcomes if outcome.status == "failed"]
    if finished:
        print(write_comparison(out, compare_runs(finished, sweep=swept_key(grid))), end="")
    print(
        f"sweep: {len(finished)} of {len(runs)} runs evaluated, {len(failed)} failed; results in {out}", file=sys.stderr
    )
    return 1 if failed or not finished else 0


if __name__ == "__main__":
    run_cli(main, "sweep.py")
