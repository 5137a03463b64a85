"""Look at a terrain grid: ``python -m legged_firl.terrain --recipe ramp --rows 3 --cols 2 --out DIR``.

Writes ``DIR/terrain.obj`` (or ``--format ply|stl|glb``), ``DIR/heightmap.png`` (heights and support
width, starts and goal discs marked) and ``DIR/heights.npy``. ``--task NAME`` reads the ``[terrain]``
table of ``tasks/NAME.toml``; the other options override it. Bad input: one line on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, NoReturn

from legged_firl.config import load_toml, parse_value
from legged_firl.errors import InputError, LeggedFirlError
from legged_firl.paths import data_dir
from legged_firl.ranges import check_seed
from legged_firl.terrain.config import RECIPES, terrain_config
from legged_firl.terrain.export import MESH_FORMATS, export_grid
from legged_firl.terrain.grid import build_terrain


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        # the project's contract: one line naming the problem, exit 2 (argparse prints usage too)
        self.exit(2, f"{self.prog}: error: {message}\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m legged_firl.terrain", description=__doc__.splitlines()[0])
    p.add_argument("--recipe", help=f"terrain recipe: {', '.join(RECIPES)}")
    p.add_argument("--task", help="read the [terrain] table of tasks/NAME.toml")
    p.add_argument("--rows", type=int, help="difficulty levels")
    p.add_argument("--cols", type=int, help="variants per level")
    p.add_argument("--seed", type=int)
    p.add_argument("--resolution", type=float, help="cell size in m (0.01 to 0.05)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a recipe parameter (e.g. ramp_length_m=3.0, difficulty.hardest=20)",
    )
    p.add_argument("--format", default="obj", help=f"mesh format: {', '.join(MESH_FORMATS)}")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    return p


def _task_terrain(name: str) -> dict[str, Any]:
    tasks = data_dir("tasks")
    path = tasks / f"{name}.toml"
    if not path.is_file():
        available = sorted(f.stem for f in tasks.glob("*.toml"))
        raise InputError(
            f"--task: {name!r} has no file {path}; allowed: {', '.join(available) or '(no task files yet)'}"
        )
    table = load_toml(path).get("terrain")
    if not isinstance(table, dict):
        raise InputError(f"--task: {path} has no [terrain] table")
    return dict(table)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit code."""
    args = _parser().parse_args(argv)
    try:
        data = _task_terrain(args.task) if args.task else {}
        for key, value in (
            ("recipe", args.recipe),
            ("num_rows", args.rows),
            ("num_cols", args.cols),
            ("seed", args.seed),
            ("resolution_m", args.resolution),
        ):
            if value is not None:
                data[key] = value
        if "recipe" not in data:
            raise InputError(f"--recipe: missing; allowed: {', '.join(RECIPES)} (or --task NAME)")
        params = dict(data.get("params", {}))
        for item in args.set:
            key, sep, text = item.partition("=")
            if not sep or not key:
                raise InputError(f"--set: {item!r} is not KEY=VALUE")
            params[key.strip()] = parse_value(text.strip())
        data["params"] = params
        if args.format not in MESH_FORMATS:
            raise InputError(f"--format: {args.format!r} is not allowed; allowed: {', '.join(MESH_FORMATS)}")
        cfg = terrain_config(data)
        check_seed("--seed", cfg.seed)
        grid = build_terrain(cfg, progress=True)
        written = export_grid(grid, args.out, args.format)
    except LeggedFirlError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"error: --out: cannot write {args.out} ({err.strerror})", file=sys.stderr)
        return 2
    ny, nx = grid.heights_m.shape
    print(
        f"{cfg.recipe}: {cfg.num_rows}x{cfg.num_cols} tiles, heightfield {ny}x{nx} at {cfg.resolution_m} m; "
        f"{grid.difficulty_name} per row: {', '.join(f'{v:g}' for v in grid.difficulty)}"
    )
    for path in written:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
