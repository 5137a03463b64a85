#!/usr/bin/env python
"""Overlay the training curves of train.py runs against env steps: one PNG panel per tensorboard tag, and a CSV.

    python scripts/curves.py RUN_DIR... --out curves.png [--labels eager,graph,...] [--tags Episode/success_rate,...]

Runs given the same label are one line (their mean) with a band from their lowest to their highest value, e.g.
several seeds of one setting; without --labels each run is its own line, named by its directory.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from legged_firl.eval.cli import OneLineArgumentParser, run_cli


def build_parser() -> OneLineArgumentParser:
    """The command line of this script."""
    from legged_firl.eval.curves import DEFAULT_TAGS

    parser = OneLineArgumentParser(prog="curves.py", description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="train.py run directories (config.json, events)")
    parser.add_argument("--out", required=True, help="the PNG to write (the CSV goes beside it)")
    parser.add_argument("--labels", default=None, help="comma-separated, one per RUN_DIR (equal labels share a line)")
    parser.add_argument("--tags", default=",".join(DEFAULT_TAGS), help="comma-separated tensorboard scalar tags")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Read the runs, write the figure and the CSV; returns the exit status."""
    from legged_firl.errors import InputError
    from legged_firl.eval.curves import read_runs, write_curves

    args = build_parser().parse_args(argv)
    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise InputError(f"--out {args.out!r} is not allowed; must name a .png file")
    tags = [t for t in args.tags.split(",") if t]
    if not tags:
        raise InputError(f"--tags {args.tags!r} is not allowed; give at least one tensorboard tag")
    labels = None if args.labels is None else args.labels.split(",")
    grouped = read_runs([Path(d) for d in args.run_dirs], labels, tags)
    for path in write_curves(out, grouped, tags):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    run_cli(main, "curves.py")
