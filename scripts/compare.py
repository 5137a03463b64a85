"""Compare evaluated runs over seeds: Markdown and CSV tables with 95% CIs, and a Pareto plot.

    python scripts/compare.py RUN_DIR... [--baseline ppo] [--out DIR] [--metrics k1,k2] [--sweep algo.alpha]
        [--per-seed k1,k2]

Each RUN_DIR holds play.py's metrics.json (or eval/metrics.json) with a "run" field
{"task", "algo", "seed"}; see legged_firl.eval.compare for the format and the statistics. With
--sweep KEY (a --set key), each metric is also plotted against the runs' value of KEY, read from
their config.json (sweep_<metric>.png, one line per method, every seed a dot; sweep.csv per seed);
--sweep iteration plots the evaluations of each run's checkpoints against their training iteration.
"""

from __future__ import annotations

from collections.abc import Sequence

from legged_firl.eval.cli import OneLineArgumentParser, run_cli
from legged_firl.eval.compare import compare_runs, write_comparison


def build_parser() -> OneLineArgumentParser:
    """The command line of this script."""
    parser = OneLineArgumentParser(prog="compare.py", description=__doc__.splitlines()[0])
    parser.add_argument(
        "run_dirs", nargs="+", metavar="RUN_DIR", help="run directories (metrics.json or eval/metrics.json)"
    )
    parser.add_argument("--baseline", default=None, help="algorithm (or 'algo [variant]') to normalise to, per task")
    parser.add_argument("--out", default="compare", help="output folder for compare.md, compare.csv, pareto.png")
    parser.add_argument("--metrics", default=None, help="comma-separated metric keys (default: the paper's set)")
    parser.add_argument(
        "--sweep",
        default=None,
        metavar="KEY",
        help="a --set key (algo.alpha, cost.eta) to plot each metric against, or 'iteration' (the checkpoints)",
    )
    parser.add_argument(
        "--per-seed", default="", metavar="K1,K2", help="metrics also listed seed by seed, lowest and highest"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Write and print the comparison; returns the exit status."""
    args = build_parser().parse_args(argv)
    metrics = [key for key in args.metrics.split(",") if key] if args.metrics is not None else None
    per_seed = [key for key in args.per_seed.split(",") if key]
    comparison = compare_runs(
        args.run_dirs, metrics=metrics, baseline=args.baseline, sweep=args.sweep, per_seed=per_seed
    )
    print(write_comparison(args.out, comparison), end="")
    return 0


if __name__ == "__main__":
    run_cli(main, "compare.py")
