#!/usr/bin/env python
"""Evaluate a checkpoint headless: ``python scripts/play.py --checkpoint runs/.../model_24.pt --episodes 100``.

Writes OUT/metrics.json, OUT/episodes.csv and PNG plots (default OUT: the checkpoint's folder/eval).
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Sequence

if "--video" in sys.argv and "MUJOCO_GL" not in os.environ:
    # Headless offscreen rendering; must be chosen before mujoco is first imported.
    os.environ["MUJOCO_GL"] = "egl"

from legged_firl.eval.cli import OneLineArgumentParser, run_cli  # noqa: E402


def main(argv: Sequence[str] | None = None) -> int:
    """Parse arguments and run the evaluation."""
    parser = OneLineArgumentParser(prog="play.py", description=__doc__)
    parser.add_argument("--checkpoint", required=True, help="model_*.pt written by train.py")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--out", default=None, help="output folder (default: CHECKPOINT_DIR/eval)")
    parser.add_argument("--device", default="cpu", help="cpu | cuda | cuda:I")
    parser.add_argument("--num-envs", type=int, default=None, help="parallel worlds (default: min(episodes, 32))")
    parser.add_argument("--alpha", type=float, default=None, help="risk level for an alpha-conditioned policy")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="evaluation-only override: a task field (randomization.*, terrain.*) or eval.action_noise / eval.row /"
        " eval.friction_scale / eval.added_mass_kg / eval.added_mass_frac / eval.stochastic (sample actions as in"
        " training)",
    )
    parser.add_argument(
        "--step-graph", action="store_true", help="replay each env step as one CUDA graph (CUDA only, as in train.py)"
    )
    parser.add_argument("--video", action="store_true", help="render 2 episodes of world 0 to OUT/episodes.gif (EGL)")
    parser.add_argument(
        "--rows",
        type=int,
        nargs="+",
        default=None,
        metavar="ROW",
        help="evaluate each of these terrain rows (OUT/row<R>/ each) and write OUT/rows.json with per-row success",
    )
    args = parser.parse_args(argv)

    from legged_firl.eval.evaluate import PlayRequest, play, play_rows

    req = PlayRequest(
        checkpoint=args.checkpoint,
        episodes=args.episodes,
        out=args.out,
        device=args.device,
        num_envs=args.num_envs,
        alpha=args.alpha,
        overrides=args.set,
        seed=args.seed,
        video=args.video,
        step_graph=args.step_graph,
    )
    if args.rows is not None:
        for line in play_rows(req, args.rows)["lines"]:
            print(line)
        return 0
    report = play(req)
    keys = ("episodes", "success_rate", "fall_rate", "timeout_rate", "mean_cost", "cvar_cost", "energy_per_m")
    print(json.dumps({k: report[k] for k in keys}))
    return 0


if __name__ == "__main__":
    run_cli(main, "play.py")
