"""An ablation's choice, fixed before its runs, generated from the committed summaries (``[[rule]]``).

The rule it applies is the exploration ablations' (docs/experiments.md): among the arms listed, the one with the
highest **worst-seed** value of one metric over every listed method and seed; ties go to the arm listed first
(list them in the tie-break order fixed with the rule). Spec, in docs/results/study.toml::

    [[rule]]
    out = "stairs_exploration_ablation"          # docs/results/<out>/rule.md
    task = "staircase"
    metric = "eval.success_rate"                 # CONDITION.KEY of each run's summary
    methods = ["ppo", "firl"]
    seeds = [0, 1, 2]
    screen = "ppo 0"                             # optional: an arm whose screen run scores 0 is dropped
    arms = [
      { name = "(b) entropy bonus 0.01", variant = "algo.entropy_coef=0.01", results = ["results/stairs_explore_b"],
        not_kept = ["ppo 0"] },
      ...
    ]

An arm's runs are its results folders' runs of the task with those methods and seeds; ``variant`` is the arm's
``--set`` list as the study names it (sorted, comma-separated; "" for the defaults), and a run of another is refused.
``not_kept`` names runs that were made but whose files were not kept: they are left out of the worst seed and
said so beside the choice. A worst seed can only fall as seeds are added, so an arm below a complete arm's worst
seed (or level with it and listed after it) can no longer be chosen, whatever its missing runs give; the choice
is made once every arm that can still be chosen has all its runs (kept or named as not kept), and the table says
which runs each arm lacks and whether it can still be chosen. With ``screen`` (one "METHOD SEED" of the rule's),
an arm whose screen run scores 0 is dropped, as the ablations' screens fix: it cannot be chosen and its other
runs are not asked for; if the screen drops every arm, none is chosen and the task is unsolved at that budget.
With ``floor`` (the metric's lowest value, 0 for a success rate) an arm whose worst kept seed is at the floor
can no longer rise above it, so an arm listed before it that the screen can no longer drop beats it whatever
either's missing runs give; and once a single arm that the screen can no longer drop is left, it is chosen.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from legged_firl.errors import InputError
from legged_firl.eval.compare import read_json
from legged_firl.study.layout import DONE_FILE, pooled_runs, variant_name
from legged_firl.study.stats import read_metric

RULE_FILE = "rule.md"
RULE_KEYS = frozenset({"out", "task", "metric", "methods", "seeds", "arms", "title", "screen", "floor"})
ARM_KEYS = frozenset({"name", "variant", "results", "not_kept"})


@dataclass(frozen=True)
class Arm:
    """One arm's runs under a rule."""

    name: str
    variant: str
    values: dict[tuple[str, int], float]
    """(method, seed) → the metric, for the kept runs."""
    not_kept: tuple[tuple[str, int], ...]
    missing: tuple[tuple[str, int], ...]
    """Runs the rule asks for that are neither kept nor named as not kept (none once the arm is dropped)."""
    dropped: bool = False
    """Its screen run scored 0."""
    settled: bool = True
    """The screen can no longer drop it (its screen run is in or not kept, or the rule has no screen)."""

    @property
    def worst(self) -> float:
        return min(self.values.values()) if self.values else math.nan


def _pair(text: str, rule: Mapping[str, Any], key: str) -> tuple[str, int]:
    method, _, seed = str(text).partition(" ")
    if method not in rule["methods"] or not seed.isdigit() or int(seed) not in rule["seeds"]:
        raise InputError(f"[[rule]] {rule['out']!r}: {key} {text!r}; allowed: 'METHOD SEED' of the rule's")
    return method, int(seed)


def load_arms(root: Path, rule: Mapping[str, Any]) -> list[Arm]:
    """Every arm of ``rule`` with its runs' metric (see the module docstring)."""
    arms = []  # the rule's own keys are checked with the spec (publish.load_spec)
    screen = _pair(rule["screen"], rule, "screen") if "screen" in rule else None
    for spec in rule["arms"]:
        if unknown := set(spec) - ARM_KEYS:
            raise InputError(f"[[rule]] {rule['out']!r} arm {sorted(unknown)}: allowed: {', '.join(sorted(ARM_KEYS))}")
        declared = str(spec.get("variant", ""))
        runs = pooled_runs([root / path for path in spec["results"]], allow_empty=True)  # not run yet: "not run"
        values: dict[tuple[str, int], float] = {}
        for (task, method, seed_name), path in sorted(runs.items()):
            seed = int(seed_name.removeprefix("seed"))
            if task != rule["task"] or method not in rule["methods"] or seed not in rule["seeds"]:
                continue
            variant = variant_name(read_json(path / DONE_FILE).get("extra_sets") or [])
            if variant != declared:
                raise InputError(
                    f"[[rule]] {rule['out']!r} arm {spec['name']!r}: {path} is of variant {variant!r}, "
                    f"the arm's is {declared!r}; allowed: runs of the arm's own --set list"
                )
            values[(method, seed)] = read_metric(path, rule["metric"])
        not_kept = tuple(_pair(text, rule, "not_kept") for text in spec.get("not_kept", []))
        if kept_twice := sorted(set(not_kept) & set(values)):
            raise InputError(f"[[rule]] {rule['out']!r} arm {spec['name']!r}: {kept_twice} kept and named not kept")
        wanted = [(method, seed) for method in rule["methods"] for seed in rule["seeds"]]
        dropped = screen is not None and values.get(screen, math.inf) <= 0.0
        missing = () if dropped else tuple(pair for pair in wanted if pair not in values and pair not in not_kept)
        settled = not dropped and (screen is None or screen in values or screen in not_kept)
        arms.append(Arm(spec["name"], declared, values, not_kept, missing, dropped, settled))
    return arms


def choice(arms: Sequence[Arm], floor: float | None = None) -> tuple[Arm | None, dict[str, bool]]:
    """The arm chosen (None while an arm that can still be chosen lacks runs) and, per arm, whether it can be."""
    complete = [(index, arm) for index, arm in enumerate(arms) if not arm.missing and arm.values and not arm.dropped]
    open_ = {}
    for index, arm in enumerate(arms):
        at_floor = floor is not None and bool(arm.values) and arm.worst <= floor
        beaten = (
            arm.dropped
            or any(
                other.worst > arm.worst or (other.worst == arm.worst and at < index)
                for at, other in complete
                if at != index
            )
            or (at_floor and any(other.settled for other in arms[:index]))  # it can at best tie, and ties go first
        )
        open_[arm.name] = not beaten
    left = [arm for arm in arms if open_[arm.name]]
    if len(left) == 1 and left[0].settled:
        return left[0], open_  # the only arm that can still be chosen, whatever its missing runs give
    if not left or any(arm.missing or not arm.values for arm in left):
        return None, open_  # an arm that could still win lacks runs, or the screen dropped every arm
    # Every arm left is complete, and exactly one of them is beaten by none (a strict order with list-position ties).
    return next(arm for arm in arms if open_[arm.name]), open_


def _floored(arms: Sequence[Arm], open_: Mapping[str, bool], floor: float | None) -> bool:
    """Whether an arm is out because its worst seed is at the metric's ``floor`` (not dropped, not open)."""
    return floor is not None and any(
        arm.values and arm.worst <= floor and not arm.dropped and not open_[arm.name] for arm in arms
    )


def _pct(value: float) -> str:
    return "–" if not math.isfinite(value) else f"{value:.4g}"


def rule_markdown(rule: Mapping[str, Any], arms: Sequence[Arm]) -> str:
    """The rule's table and its choice, as Markdown."""
    floor = rule.get("floor")
    if floor is not None and (isinstance(floor, bool) or not isinstance(floor, (int, float))):
        raise InputError(f"[[rule]] {rule['out']!r}: floor {floor!r} is not allowed; must be a number")
    chosen, open_ = choice(arms, floor)
    methods, seeds = rule["methods"], rule["seeds"]
    lines = [
        f"# {rule.get('title', rule['out'])}",
        "",
        f"`{rule['task']}`, `{rule['metric']}` of each run; the rule: the arm with the highest worst seed over "
        f"{', '.join(methods)} × seeds {', '.join(map(str, seeds))}, ties to the arm listed first "
        "(generated by `python scripts/study.py report` from the committed summaries).",
        "",
        "| arm | variant | "
        + " | ".join(f"{m} {s}" for m in methods for s in seeds)
        + " | worst kept seed | can be chosen |",
        "|" + "---|" * (4 + len(methods) * len(seeds)),
    ]
    for arm in arms:
        cells = []
        for pair in [(m, s) for m in methods for s in seeds]:
            if pair in arm.values:
                cells.append(_pct(arm.values[pair]))
            else:
                cells.append("not kept" if pair in arm.not_kept else "not run")
        status = "dropped at the screen" if arm.dropped else "yes" if open_[arm.name] else "no"
        lines.append(
            f"| {arm.name} | `{arm.variant or 'defaults'}` | "
            + " | ".join(cells)
            + f" | {_pct(arm.worst)} | {status} |"
        )
    lines.append("")
    if chosen is None and all(arm.dropped for arm in arms):
        lines.append(f"**None chosen**: the screen ({rule['screen']}) dropped every arm; unsolved at this budget.")
    elif chosen is None:
        lacking = "; ".join(
            f"{arm.name} lacks {', '.join(f'{m} {s}' for m, s in arm.missing)}"
            if arm.missing
            else f"{arm.name} has no kept run"
            for arm in arms
            if (arm.missing or not arm.values) and open_[arm.name]  # the runs that could still change the choice
        )
        lines.append(f"**Not chosen yet**: {lacking}.")
    else:
        note = sum(len(arm.not_kept) for arm in arms)
        caveat = f" (over the kept runs; {note} run{'s' if note != 1 else ''} not kept)" if note else ""
        early = [arm.name for arm in arms if arm.missing]
        if early:
            caveat += (
                f"; decided before {', '.join(early)} had all {'its' if len(early) == 1 else 'their'} runs: "
                "a worst seed can only fall as seeds are added"
                + (f", and none below the metric's floor {floor:g}" if _floored(arms, open_, floor) else "")
            )
        lines.append(
            f"**Chosen: {chosen.name}** (`{chosen.variant or 'defaults'}`), worst seed {_pct(chosen.worst)}{caveat}."
        )
    return "\n".join(lines) + "\n"
