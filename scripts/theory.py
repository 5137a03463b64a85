"""Check the paper's theory on a tabular slope: writes DIR/theory.json and DIR/value_levels.png.

python scripts/theory.py --out DIR [--gamma 0.95] [--alpha 0.1] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from legged_firl.errors import LeggedFirlError
from legged_firl.theory.params import validate_run_args


class _Parser(argparse.ArgumentParser):
    """argparse that reports bad input as one line on stderr and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"theory.py: {message}\n")
        raise SystemExit(2)


def main(argv: list[str] | None = None) -> int:
    """Parse arguments, run the checks, write the outputs; return the exit code."""
    parser = _Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="output directory (created)")
    parser.add_argument("--gamma", type=float, default=0.95, help="discount for the contraction checks, in (0, 1)")
    parser.add_argument("--alpha", type=float, default=0.1, help="CVaR level, above the slip probability 0.05")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random value-function pairs")
    args = parser.parse_args(argv)
    try:
        validate_run_args(
            args.gamma, args.alpha, seed=args.seed
        )  # before the torch import, so bad input fails in a blink
        from legged_firl.theory.checks import run_theory
        from legged_firl.theory.plot import plot_value_levels

        report, grids = run_theory(gamma=args.gamma, alpha=args.alpha, seed=args.seed)
        try:
            args.out.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise LeggedFirlError(f"--out {str(args.out)!r}: cannot create directory ({err.strerror})") from None
        (args.out / "theory.json").write_text(json.dumps(report, indent=2) + "\n")
        suffix = f"alpha={args.alpha:g}, gamma={args.gamma:g}, goal = top centre"
        plot_value_levels(
            grids,
            {
                "_value_grid": "Finsler, uniform 15 deg",
                "_value_grid_varying": "Finsler, slope 0 -> 30 deg",
                "_value_grid_anf": "ANF (eq. 9), uniform 15 deg",
            },
            args.out / "value_levels.png",
            f"CVaR-Finsler value levels ({suffix})",
        )
    except LeggedFirlError as err:
        sys.stderr.write(f"theory.py: {err}\n")
        return 2
    keys = (
        "contraction_ratio_max",
        "fixed_point_unique",
        "alpha_monotone",
        "triangle_violations_value_finsler",
        "triangle_violations_value_anf",
        "step_violations_finsler",
        "step_violations_anf",
        "d_bottom_top",
        "d_top_bottom",
    )
    print(json.dumps({k: report[k] for k in keys}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
