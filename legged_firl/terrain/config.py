"""Terrain configuration: the user-facing ``TerrainConfig`` and the recipe files in ``terrains/``.

A recipe file ``terrains/<recipe>.toml`` holds the tile size, the difficulty range over rows, the
variant jitter over columns, the start and goal placement (tile-local) and a ``[params]`` table
specific to the recipe. ``TerrainConfig.params`` overrides entries of that file:

- a bare key (``ramp_length_m``) overrides ``[params]``;
- a top-level key (``tile_size_m``, ``border_m``, ``variant_jitter``) overrides that key;
- a dotted key (``difficulty.hardest``, ``start.x_m``, ``goal.radius_m``) overrides a sub-table entry.

Everything is validated: an unknown key or a wrong type raises ``ConfigError``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from legged_firl.config import from_dict, load_toml
from legged_firl.errors import ConfigError
from legged_firl.paths import data_dir
from legged_firl.terrain.builders import BUILDERS

RECIPES: tuple[str, ...] = tuple(BUILDERS)
"""Names of the terrain recipes; each has a builder and a file ``terrains/<name>.toml``."""

MIN_RESOLUTION_M = 0.01
MAX_RESOLUTION_M = 0.05


@dataclass(kw_only=True)
class TerrainConfig:
    """What terrain a task wants: a recipe, a grid size and overrides of the recipe's parameters."""

    recipe: str = "flat"
    """One of ``RECIPES``."""
    num_rows: int = 1
    """Difficulty levels (rows); row values are evenly spaced over the recipe's difficulty range."""
    num_cols: int = 1
    """Variants per difficulty (columns); column 0 is the nominal recipe, others are jittered."""
    resolution_m: float = 0.05
    """Heightfield cell size (m); between 0.01 and 0.05."""
    params: dict[str, Any] = field(default_factory=dict)
    """Overrides of the recipe file (see the module docstring for the key forms)."""
    seed: int = 0
    """Seeds the variant jitter and the rough terrain's bumps; same config, same grid."""

    def validate(self) -> None:
        """Raise ``ConfigError`` naming the first bad value and what is allowed."""
        if self.recipe not in RECIPES:
            raise ConfigError(f"terrain.recipe: {self.recipe!r} is not a recipe; allowed: {', '.join(RECIPES)}")
        for name in ("num_rows", "num_cols"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= 64:
                raise ConfigError(f"terrain.{name}: {value!r} is not allowed; allowed: an integer in 1..64")
        if not MIN_RESOLUTION_M <= self.resolution_m <= MAX_RESOLUTION_M:
            raise ConfigError(
                f"terrain.resolution_m: {self.resolution_m!r} is not allowed; "
                f"allowed: {MIN_RESOLUTION_M} to {MAX_RESOLUTION_M} m"
            )
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ConfigError(f"terrain.seed: {self.seed!r} is not allowed; allowed: an integer >= 0")

    def __post_init__(self) -> None:
        self.validate()


def terrain_config(data: dict[str, Any], where: str = "terrain") -> TerrainConfig:
    """Build a ``TerrainConfig`` from a TOML table (e.g. a task file's ``[terrain]``), validated."""
    return from_dict(TerrainConfig, data, where)


@dataclass(kw_only=True)
class DifficultySpec:
    """The recipe's difficulty axis: row ``r`` of ``R`` gets ``easiest + (hardest - easiest) * r / (R - 1)``.

    The value may grow (ramp angle, step height) or shrink (beam width) with difficulty. ``rows`` replaces the
    even spacing by one value per row (e.g. rows closer together near a task's eval row).
    """

    name: str
    """What the value is, with its unit (``ramp_angle_deg``, ``step_height_m``, ``beam_width_m``)."""
    easiest: float
    """Value of row 0."""
    hardest: float
    """Value of the last row."""
    rows: list[float] | None = None
    """One value per row, easiest first, moving strictly the way ``easiest`` → ``hardest`` does (then those two
    are not used); None: evenly spaced."""

    def validate(self) -> None:
        """Raise ``ConfigError`` for a negative value or ``rows`` that do not move from easiest to hardest."""
        for name in ("easiest", "hardest"):
            if getattr(self, name) < 0:
                raise ConfigError(f"difficulty.{name}: {getattr(self, name)!r} is not allowed; allowed: >= 0")
        if self.rows is None:
            return
        sign = 1.0 if self.hardest >= self.easiest else -1.0
        steps = [sign * (b - a) for a, b in zip(self.rows, self.rows[1:])]
        if not self.rows or min(self.rows) < 0 or any(step <= 0 for step in steps):
            way = "rising" if sign > 0 else "falling"
            raise ConfigError(
                f"difficulty.rows: {self.rows!r} is not allowed; allowed: values >= 0, strictly {way} from the easiest row"
            )


@dataclass(kw_only=True)
class StartSpec:
    """Where a robot starts, tile-local (m), and which way it faces (deg, 0 = +x)."""

    x_m: float
    y_m: float
    yaw_deg: float = 0.0


@dataclass(kw_only=True)
class GoalSpec:
    """The goal disc, tile-local (m)."""

    x_m: float
    y_m: float
    radius_m: float = 0.5

    def validate(self) -> None:
        """Raise ``ConfigError`` for a non-positive radius."""
        if self.radius_m <= 0:
            raise ConfigError(f"goal.radius_m: {self.radius_m!r} is not allowed; allowed: > 0")


@dataclass(kw_only=True)
class RecipeSpec:
    """A parsed recipe file with the task's overrides applied (recipe parameters still a dict)."""

    tile_size_m: tuple[float, float]
    """(sx, sy) of one tile (m)."""
    border_m: float = 1.0
    """Flat margin at height 0 around the whole grid (m); at least 1 m so robots at the edge stay on."""
    variant_jitter: float = 0.1
    """Columns > 0 scale the recipe's lengths/widths by a seeded factor in [1 - j, 1 + j]."""
    difficulty: DifficultySpec
    start: StartSpec
    goal: GoalSpec
    params: dict[str, Any] = field(default_factory=dict)
    """Recipe-specific parameters, validated by the recipe's own dataclass in ``builders``."""

    def validate(self) -> None:
        """Raise ``ConfigError`` for a bad tile size, border or jitter, or a start/goal off the tile."""
        sx, sy = self.tile_size_m
        if not (1.0 <= sx <= 100.0 and 1.0 <= sy <= 100.0):
            raise ConfigError(f"tile_size_m: {list(self.tile_size_m)!r} is not allowed; allowed: 1 to 100 m each")
        if self.border_m < 1.0:
            raise ConfigError(f"border_m: {self.border_m!r} is not allowed; allowed: >= 1.0 m")
        if not 0.0 <= self.variant_jitter < 0.5:
            raise ConfigError(f"variant_jitter: {self.variant_jitter!r} is not allowed; allowed: 0 <= j < 0.5")
        for name, x, y in (("start", self.start.x_m, self.start.y_m), ("goal", self.goal.x_m, self.goal.y_m)):
            if not (0.0 <= x <= sx and 0.0 <= y <= sy):
                raise ConfigError(
                    f"{name}: ({x!r}, {y!r}) is outside the tile; allowed: 0 <= x <= {sx}, 0 <= y <= {sy}"
                )


_TOP_LEVEL_KEYS = ("tile_size_m", "border_m", "variant_jitter")
_TABLES = ("difficulty", "start", "goal")


def recipe_path(recipe: str) -> Path:
    """Path of ``terrains/<recipe>.toml``."""
    return data_dir("terrains") / f"{recipe}.toml"


def _flat_params(params: dict[str, Any]) -> dict[str, Any]:
    """``terrain.params`` with tables written out as dotted keys: ``--set terrain.params.difficulty.easiest=0.8``
    (a ``difficulty`` table, as ``--set`` splits at every dot) means the task file's ``"difficulty.easiest"``."""
    flat: dict[str, Any] = {}
    for key, value in params.items():
        if isinstance(value, dict):
            flat.update({f"{key}.{sub}": v for sub, v in value.items()})
        else:
            flat[key] = value
    return flat


def load_recipe(cfg: TerrainConfig) -> RecipeSpec:
    """Read ``terrains/<cfg.recipe>.toml``, apply ``cfg.params`` and validate the result."""
    cfg.validate()
    path = recipe_path(cfg.recipe)
    if not path.is_file():
        raise ConfigError(f"terrain.recipe: {cfg.recipe!r} has no recipe file {path}")
    raw = copy.deepcopy(load_toml(path))
    raw.setdefault("params", {})
    for key, value in _flat_params(cfg.params).items():
        if "." in key:
            table, _, sub = key.partition(".")
            if table not in _TABLES or "." in sub:
                raise ConfigError(
                    f"terrain.params: {key!r} is not allowed; dotted keys address one of: {', '.join(_TABLES)}"
                )
            raw.setdefault(table, {})[sub] = value
        elif key in _TOP_LEVEL_KEYS:
            raw[key] = value
        else:
            raw["params"][key] = value
    return from_dict(RecipeSpec, raw, where=f"terrains/{cfg.recipe}.toml")


def difficulty_values(spec: DifficultySpec, num_rows: int) -> list[float]:
    """Difficulty value per row: ``spec.rows``, or from ``easiest`` (row 0) to ``hardest`` (last row) evenly;
    ``easiest`` for one row."""
    if spec.rows is not None:
        if len(spec.rows) != num_rows:
            raise ConfigError(
                f"difficulty.rows: {len(spec.rows)} values for terrain.num_rows={num_rows}; allowed: one value per row"
                " (set terrain.params.difficulty.rows with terrain.num_rows)"
            )
        return [float(v) for v in spec.rows]
    if num_rows == 1:
        return [spec.easiest]
    return [spec.easiest + (spec.hardest - spec.easiest) * r / (num_rows - 1) for r in range(num_rows)]
