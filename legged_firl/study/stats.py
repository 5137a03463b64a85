"""A test between two groups of study runs, fixed on the command line (``scripts/study.py test``).

A group is a list of ``METHOD[:SEEDS]`` (``firl:7-10``, ``qr_ac``: every finished seed). Each run
contributes one value, ``METRIC`` = ``CONDITION.KEY[.SUBKEY]`` read from
``RESULTS/<task>/<method>/seed<S>/<CONDITION>/metrics.json`` (``perturbed.success_rate``,
``eval.speed_mps.mean``). ``GIVEN`` (``eval.success_rate>=0.9``), when set, keeps only the runs
that satisfy it: the primary test is then conditional on it (e.g. robustness among the policies that
reach the goal). Reported beside it, never in its place: how many runs of each group satisfy
``GIVEN`` (Fisher's exact test) and the test of ``METRIC`` over all runs.

The runs named must all be finished and share one budget (env steps and worlds), so a test is
never a mix of budgets, and a seed that has not finished is an error rather than silently absent
— a test fixed before its runs is only confirmatory when it uses every run it named.
"""

from __future__ import annotations

import json
import operator
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from legged_firl.errors import InputError
from legged_firl.eval.compare import flatten_metrics, read_json
from legged_firl.eval.stats import ExactResult, fisher_exact, mann_whitney
from legged_firl.study.layout import DONE_FILE, pooled_runs
from legged_firl.study.sweep import parse_seeds

COMPARISONS: dict[str, Callable[[float, float], bool]] = {
    ">=": operator.ge,
    "<=": operator.le,
    ">": operator.gt,
    "<": operator.lt,
}
"""Operators a ``GIVEN`` condition may use."""
_GIVEN = re.compile(r"^\s*([A-Za-z0-9_.]+)\s*(>=|<=|>|<)\s*([-+0-9.eE]+)\s*$")


@dataclass(frozen=True)
class RunValue:
    """One run's value of the tested metric, and whether it satisfies the condition."""

    method: str
    seed: int
    value: float
    given: bool
    """True where the run satisfies ``GIVEN`` (or no condition is set)."""


@dataclass(frozen=True)
class GroupTest:
    """The primary test and what is reported beside it."""

    task: str
    metric: str
    given: str
    alternative: str
    group_a: list[RunValue]
    group_b: list[RunValue]
    primary: ExactResult | None
    """Mann–Whitney of ``metric`` among the runs satisfying ``given``; None where a group has none."""
    passing: ExactResult | None
    """Fisher's test of how many runs satisfy ``given`` (None without a condition)."""
    unconditional: ExactResult | None
    """Mann–Whitney of ``metric`` over all runs (None without a condition: it is the primary)."""

    def to_json(self) -> str:
        """The whole test as JSON (values, decisions, p-values)."""
        return json.dumps(asdict(self), indent=2) + "\n"


def parse_group(specs: Sequence[str]) -> list[tuple[str, tuple[int, ...] | None]]:
    """``["firl:7-10", "qr_ac"]`` → ``[("firl", (7, 8, 9, 10)), ("qr_ac", None)]`` (None: every seed).

    SEEDS are seeds and ranges (``7-10``, ``0,4``); a lone number is that one seed, not a count."""
    if not specs:
        raise InputError("a group needs at least one METHOD[:SEEDS], e.g. --a firl:7-10 --a qr_ac:7-10")
    group: list[tuple[str, tuple[int, ...] | None]] = []
    for spec in specs:
        method, _, seeds = spec.partition(":")
        if not re.fullmatch(r"[A-Za-z0-9_]+", method):
            raise InputError(f"group member {spec!r}: allowed: METHOD or METHOD:SEEDS, e.g. firl:7-10 or qr_ac:0,4")
        if re.fullmatch(r"\d+", seeds):
            seeds = f"{seeds}-{seeds}"  # one seed, where run --seeds would read a count
        group.append((method, parse_seeds(seeds) if seeds else None))
    return group


def parse_given(text: str) -> tuple[str, str, float] | None:
    """``"eval.success_rate>=0.9"`` → ``("eval.success_rate", ">=", 0.9)``; ``""`` → None."""
    if not text.strip():
        return None
    match = _GIVEN.match(text)
    if match is None:
        raise InputError(f"--given {text!r}: allowed: CONDITION.KEY OP NUMBER with OP one of >=, <=, >, <")
    try:
        threshold = float(match.group(3))
    except ValueError:
        raise InputError(f"--given {text!r}: {match.group(3)!r} is not a number") from None
    return match.group(1), match.group(2), threshold


def read_metric(run: Path, metric: str) -> float:
    """``metric`` (``CONDITION.KEY[.SUBKEY]``) of the run folder ``run``."""
    condition, _, key = metric.partition(".")
    if not key:
        raise InputError(f"metric {metric!r}: allowed: CONDITION.KEY[.SUBKEY], e.g. perturbed.success_rate")
    path = run / condition / "metrics.json"
    if not path.is_file():
        raise InputError(f"{path}: not found; the run was not evaluated under condition {condition!r}")
    numbers = flatten_metrics(read_json(path))
    if key not in numbers:
        raise InputError(f"{path}: has no {key!r} number (metric {metric!r})")
    return numbers[key]


def _members(
    runs: dict[tuple[str, str, str], Path], task: str, group: list[tuple[str, tuple[int, ...] | None]]
) -> list[tuple[str, int, Path]]:
    members: list[tuple[str, int, Path]] = []
    for method, seeds in group:
        finished = sorted(int(seed[4:]) for (t, m, seed) in runs if t == task and m == method)
        wanted = finished if seeds is None else list(seeds)
        missing = [seed for seed in wanted if seed not in finished]
        if not finished:
            raise InputError(f"{task}/{method}: no finished run in the results folders given")
        if missing:
            raise InputError(f"{task}/{method}: seeds {missing} not finished; finished: {finished}")
        members += [(method, seed, runs[(task, method, f"seed{seed}")]) for seed in wanted]
    return members


def _budget(run: Path) -> tuple[int, int]:
    info = read_json(run / DONE_FILE)
    return int(info["env_steps"]), int(info["num_envs"])


def group_test(
    results_roots: Sequence[str | os.PathLike[str]],
    task: str,
    group_a: Sequence[str],
    group_b: Sequence[str],
    metric: str,
    given: str = "",
    alternative: str = "greater",
) -> GroupTest:
    """Test whether group A's runs have larger (``greater``) ``metric`` than group B's; see the module."""
    runs = pooled_runs(results_roots)
    condition = parse_given(given)
    members_a = _members(runs, task, parse_group(group_a))
    members_b = _members(runs, task, parse_group(group_b))
    overlap = {(m, s) for m, s, _ in members_a} & {(m, s) for m, s, _ in members_b}
    if overlap:
        raise InputError(f"runs {sorted(overlap)} are in both groups; allowed: each run in one group")
    budgets = {_budget(path): (m, s) for m, s, path in [*members_a, *members_b]}
    if len(budgets) > 1:
        described = ", ".join(
            f"{steps:,} env steps × {worlds} worlds ({m} seed {s})" for (steps, worlds), (m, s) in budgets.items()
        )
        raise InputError(f"the runs have different budgets: {described}; allowed: one budget per test")

    def values(members: list[tuple[str, int, Path]]) -> list[RunValue]:
        out = []
        for method, seed, path in members:
            passes = True
            if condition is not None:
                name, op, threshold = condition
                passes = COMPARISONS[op](read_metric(path, name), threshold)
            out.append(RunValue(method, seed, read_metric(path, metric), passes))
        return out

    a, b = values(members_a), values(members_b)
    kept_a, kept_b = [r.value for r in a if r.given], [r.value for r in b if r.given]
    primary = mann_whitney(kept_a, kept_b, alternative) if kept_a and kept_b else None
    passing = unconditional = None
    if condition is not None:
        passing = fisher_exact(len(kept_a), len(a), len(kept_b), len(b), alternative)
        unconditional = mann_whitney([r.value for r in a], [r.value for r in b], alternative)
    return GroupTest(task, metric, given.strip(), alternative, a, b, primary, passing, unconditional)


def describe(test: GroupTest) -> str:
    """The test as Markdown: the runs, their values, the primary p-value and what is beside it."""
    direction = {"greater": ">", "less": "<", "two-sided": "≠"}[test.alternative]
    lines = [f"# {test.task}: `{test.metric}`, A {direction} B ({test.alternative}, exact tests)", ""]
    if test.given:
        lines += [f"Primary test among the runs with `{test.given}`.", ""]
    lines += ["| group | method | seed | value | kept |", "|---|---|---|---|---|"]
    for name, group in (("A", test.group_a), ("B", test.group_b)):
        lines += [f"| {name} | {r.method} | {r.seed} | {r.value:.4g} | {'yes' if r.given else 'no'} |" for r in group]
    kept_a, kept_b = sum(r.given for r in test.group_a), sum(r.given for r in test.group_b)
    lines.append("")
    if test.primary is None:
        lines.append(f"Primary: not testable — a group has no run kept (A {kept_a}, B {kept_b}).")
    else:
        lines.append(
            f"Primary: Mann–Whitney U = {test.primary.statistic:g} of {kept_a * kept_b} (n = {kept_a} vs {kept_b}),"
            f" p = {test.primary.p_value:.4f}"
        )
    if test.passing is not None and test.unconditional is not None:
        lines.append(
            f"Beside it: `{test.given}` holds for A {kept_a}/{len(test.group_a)} vs B {kept_b}/{len(test.group_b)}"
            f" (Fisher p = {test.passing.p_value:.4f}); `{test.metric}` over all runs: U ="
            f" {test.unconditional.statistic:g} of {len(test.group_a) * len(test.group_b)},"
            f" p = {test.unconditional.p_value:.4f}"
        )
    return "\n".join(lines) + "\n"
