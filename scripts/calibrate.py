#!/usr/bin/env python
"""Set a task's ``reward.cost_weight`` from a warm-up rollout: ``python scripts/calibrate.py --task ramp_climb``.

Prints what was measured and the ``cost_weight`` line (with this command as its comment); ``--write``
puts that line into the task's TOML file. See :mod:`legged_firl.calibration`.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence

from legged_firl.eval.cli import OneLineArgumentParser, run_cli


def main(argv: Sequence[str] | None = None) -> int:
    """Parse arguments and run the calibration."""
    parser = OneLineArgumentParser(prog="calibrate.py", description=__doc__)
    parser.add_argument("--task", required=True)
    parser.add_argument("--steps", type=int, default=200, help="control steps of the warm-up rollout")
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu", help="cpu | cuda | cuda:I")
    parser.add_argument("--checkpoint", default=None, help="warm-up policy (default: untrained N(0, 1) actions)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="task override")
    parser.add_argument("--write", action="store_true", help="rewrite the task file's cost_weight line")
    args = parser.parse_args(argv)

    from legged_firl.calibration import calibrate, toml_line, write_weight
    from legged_firl.envs.task import split_overrides
    from legged_firl.sim import resolve_device

    cal = calibrate(
        args.task,
        steps=args.steps,
        num_envs=args.num_envs,
        seed=args.seed,
        device=resolve_device(args.device),
        checkpoint=args.checkpoint,
        overrides=split_overrides(args.set),
    )
    print(json.dumps(dataclasses.asdict(cal)))
    print(toml_line(cal))
    if args.write:
        print(f"wrote {write_weight(cal)}")
    return 0


if __name__ == "__main__":
    run_cli(main, "calibrate.py")
