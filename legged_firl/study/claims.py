"""The paper's claims judged from the committed run summaries: a verdict per claim, by a rule fixed in a spec.

A claim (``[[claim]]`` in the study's spec, see :mod:`legged_firl.study.publish`) names groups of
finished runs (results folders, task, method, optional seeds and ``--set`` variant), **checks** on them
and, optionally, **gates**. Each check compares one number per run, ``CONDITION.KEY`` of its
``metrics.json``:

- ``a`` against ``b`` (``better = "higher" | "lower"``): the difference of the group means with its 95 %
  Welch CI; *for* where the CI lies on the paper's side of 0, *against* where it lies on the other side;
- ``a`` against ``b`` with ``better = "not_lower" | "not_higher"`` (the claim presumes the method is not
  worse, e.g. still reaches the goal): *against* where the CI lies on the worse side, *for* otherwise;
- ``a`` against the paper's own number (``paper_value``): the group mean's 95 % Student-t CI; *against*
  where all of it is worse than the paper's number, *for* where none of it is;
- a test fixed before its runs (``test = {...}``, :func:`legged_firl.study.stats.group_test`): *for*
  where its primary p is below ``alpha``, unclear otherwise (a test that does not confirm refutes nothing).
  ``min_kept = K`` makes it *not testable* (unclear) where either group has fewer than K runs satisfying its
  ``given`` (e.g. energy per metre among the runs that cross: K = 3).

A test may name a ``family``: the raw p-values of every test in one family (across claims) are Holm-
adjusted (:func:`legged_firl.eval.stats.holm`) before they are compared with ``alpha``, so several primary
hypotheses share one family-wise error rate; a member that is not testable counts as p = 1, so the
correction is over every hypothesis the plan fixed. A claim may name the ``plan`` it was fixed in (a file in the
repository, e.g. ``docs/study-plan.md``): every run it rests on must record that file's sha256 in its
``run.json`` (``study.py run --plan``), else the verdict is **inconclusive** — a run made under another plan,
or none, cannot confirm what the plan fixed — and git must show the plan committed before every one of those
runs' summaries (:mod:`legged_firl.study.provenance`), since a hash proves which text, not when.

With ``at_budget = true`` every run must have trained its task's generated budget (``[[budget]]``,
:mod:`legged_firl.study.budget`) with the budget runs' task settings, else the verdict is inconclusive: the plan
holds the tasks fixed and gives every method the same budget.

A claim whose groups have no finished run yet (a results folder not made) is **inconclusive**, its family
tests counting as p = 1. ``readme = true`` puts a claim into the README's short table (:func:`readme_table`).

A gate says when the claim can be tested at all (``ppo``'s success above 0 for a claim about the
energy of a crossing): a failed gate makes the verdict **inconclusive**. Otherwise any *against* makes it
**does not hold**, all *for* **holds**, and anything else **inconclusive**.
"""

from __future__ import annotations

import hashlib
import math
import operator
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats as scipy_stats

from legged_firl.errors import InputError
from legged_firl.eval.compare import read_json
from legged_firl.eval.stats import holm
from legged_firl.study.layout import DONE_FILE, pooled_runs, variant_name
from legged_firl.study.provenance import plan_order_problem
from legged_firl.study.stats import group_test, parse_group, read_metric

VERDICTS: tuple[str, ...] = ("holds", "does not hold", "inconclusive")
BETTER: tuple[str, ...] = ("higher", "lower", "not_lower", "not_higher")
_GATE_OPS: dict[str, Callable[[float, float], bool]] = {">": operator.gt, ">=": operator.ge, "<": operator.lt}


@dataclass(frozen=True)
class Group:
    """Finished runs of one method: one value per run (seed order)."""

    name: str
    seeds: tuple[int, ...]
    values: tuple[float, ...]
    env_steps: tuple[int, ...]


@dataclass(frozen=True)
class CheckResult:
    """One check of a claim: what was compared, the numbers, and for / against / unclear."""

    text: str
    ours: str
    ci: str
    outcome: str
    p_value: float | None = None
    """A fixed-before test's raw p (None for the other checks)."""
    alpha: float = 0.05
    family: str = ""
    """Tests of one family are Holm-adjusted together (:func:`apply_families`)."""


@dataclass(frozen=True)
class ClaimResult:
    """A claim's verdict and the checks (and gates) it rests on."""

    claim: Mapping[str, Any]
    verdict: str
    reason: str
    checks: tuple[CheckResult, ...]
    budget: str
    failed: tuple[str, ...] = ()
    """Why the claim cannot be tested (failed gates, runs not made under its plan); empty where it can."""


def _fmt(value: float) -> str:
    return "–" if not math.isfinite(value) else f"{value:.3g}"


def _groups(claim: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
    groups = claim.get("groups")
    if not isinstance(groups, dict) or not groups:
        raise InputError(f"claim {claim.get('id')!r}: needs [claim.groups] of NAME = {{results, method}}")
    return groups


def _group_runs(root: Path, claim: Mapping[str, Any], name: str) -> tuple[Mapping[str, Any], list[tuple[int, Path]]]:
    """Group ``name``'s spec and its finished runs as (seed, result folder), seed order."""
    spec = _groups(claim).get(name)
    if spec is None:
        raise InputError(f"claim {claim['id']!r}: group {name!r} is not defined; defined: {', '.join(claim['groups'])}")
    runs = pooled_runs([root / path for path in spec["results"]], allow_empty=True)  # a folder not made yet: none
    wanted = spec.get("seeds")
    variant = spec.get("variant", "")
    chosen: list[tuple[int, Path]] = []
    for (task, method, seed_name), path in sorted(runs.items()):
        seed = int(seed_name.removeprefix("seed"))
        if task != claim["task"] or method != spec["method"] or (wanted is not None and seed not in wanted):
            continue
        if variant_name(read_json(path / DONE_FILE).get("extra_sets") or []) != variant:
            continue
        chosen.append((seed, path))
    chosen.sort()
    return spec, chosen


def load_group(root: Path, claim: Mapping[str, Any], name: str, metric: str) -> Group:
    """The runs of group ``name`` of ``claim`` and their ``metric`` (``CONDITION.KEY``)."""
    spec, chosen = _group_runs(root, claim, name)
    return Group(
        name=spec.get("label", spec["method"]),
        seeds=tuple(seed for seed, _ in chosen),
        values=tuple(read_metric(path, metric) for _, path in chosen),
        env_steps=tuple(int(read_json(path / DONE_FILE)["env_steps"]) for _, path in chosen),
    )


def mean_ci(values: Sequence[float]) -> tuple[float, float, float]:
    """Mean and 95 % Student-t CI (NaN bounds for one value)."""
    array = np.asarray(values, dtype=np.float64)
    mean = float(array.mean())
    if array.size < 2:
        return mean, math.nan, math.nan
    half = float(scipy_stats.t.ppf(0.975, array.size - 1) * array.std(ddof=1) / math.sqrt(array.size))
    return mean, mean - half, mean + half


def welch_difference(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    """``mean(a) − mean(b)`` and its 95 % Welch CI (NaN bounds where a group has one value)."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    difference = float(x.mean() - y.mean())
    if x.size < 2 or y.size < 2:
        return difference, math.nan, math.nan
    va, vb = x.var(ddof=1) / x.size, y.var(ddof=1) / y.size
    if va + vb == 0.0:
        return difference, difference, difference
    df = (va + vb) ** 2 / (va**2 / (x.size - 1) + vb**2 / (y.size - 1))
    half = float(scipy_stats.t.ppf(0.975, df) * math.sqrt(va + vb))
    return difference, difference - half, difference + half


def _outcome(better: str, low: float, high: float, paper: bool = False) -> str:
    """for / against / unclear of the CI ``[low, high]`` of (ours − reference), in the paper's direction.

    ``higher`` / ``lower``: for where the whole CI is better (``paper``: at least as good as the paper's
    number), against where it is all worse. ``not_lower`` / ``not_higher``: against where all worse, else for."""
    if not (math.isfinite(low) and math.isfinite(high)):
        return "unclear"
    sign = 1.0 if better in ("higher", "not_lower") else -1.0
    low, high = sorted((sign * low, sign * high))
    if high < 0.0:
        return "against"
    if better in ("not_lower", "not_higher"):
        return "for"
    return "for" if low > 0.0 or (paper and low >= 0.0) else "unclear"


def _seeds(group: Group) -> str:
    return f"{group.name} ({len(group.values)} seeds)"


def run_check(root: Path, claim: Mapping[str, Any], check: Mapping[str, Any]) -> CheckResult:
    """Evaluate one ``[[claim.check]]``."""
    if "test" in check:
        return _run_test(root, claim, check)
    metric = check["metric"]
    better = check.get("better", "")
    if better not in BETTER:
        raise InputError(f"claim {claim['id']!r}: better {better!r} is not allowed; allowed: {', '.join(BETTER)}")
    a = load_group(root, claim, check["a"], metric)
    if "paper_value" in check:
        paper = float(check["paper_value"])
        mean, low, high = mean_ci(a.values)
        outcome = _outcome(better, low - paper, high - paper, paper=True)
        text = f"`{metric}` of {_seeds(a)} vs the paper's {_fmt(paper)} ({better})"
        ours = f"{a.name} {_fmt(mean)} vs paper {_fmt(paper)}"
        return CheckResult(text, ours, f"[{_fmt(low)}, {_fmt(high)}]", outcome)
    b = load_group(root, claim, check["b"], metric)
    difference, low, high = welch_difference(a.values, b.values)
    outcome = _outcome(better, low, high)
    text = f"`{metric}`: {_seeds(a)} − {_seeds(b)} ({better.replace('_', ' ')})"
    ours = f"{a.name} {_fmt(float(np.mean(a.values)))} vs {b.name} {_fmt(float(np.mean(b.values)))}"
    return CheckResult(text, ours, f"{_fmt(difference)} [{_fmt(low)}, {_fmt(high)}]", outcome)


def _run_test(root: Path, claim: Mapping[str, Any], check: Mapping[str, Any]) -> CheckResult:
    spec = check["test"]
    result = group_test(
        [root / path for path in spec["results"]],
        claim["task"],
        spec["a"],
        spec["b"],
        spec["metric"],
        spec.get("given", ""),
        spec.get("alternative", "greater"),
    )
    alpha = float(spec.get("alpha", 0.05))
    min_kept = spec.get("min_kept", 1)
    if not isinstance(min_kept, int) or isinstance(min_kept, bool) or min_kept < 1:
        raise InputError(f"claim {claim['id']!r}: test min_kept {min_kept!r} is not allowed; must be an integer >= 1")
    kept_a = sum(r.given for r in result.group_a)
    kept_b = sum(r.given for r in result.group_b)
    given = f" given `{result.given}`" if result.given else ""
    sign = {"greater": ">", "less": "<"}.get(spec.get("alternative", "greater"), "≠")
    text = f"fixed-before test: `{result.metric}`{given}, {' + '.join(spec['a'])} {sign} {' + '.join(spec['b'])}"
    family = str(spec.get("family", ""))
    if result.primary is None or min(kept_a, kept_b) < min_kept:
        # A hypothesis fixed in a family stays one of its members when it cannot be tested: it counts as p = 1,
        # so Holm still corrects over every hypothesis the plan named (not over the testable ones alone).
        short = f" (fewer than {min_kept})" if min_kept > 1 else ""
        return CheckResult(
            text,
            f"kept {kept_a} vs {kept_b}{short}: not testable",
            "–",
            "unclear",
            1.0 if family else None,
            alpha,
            family,
        )
    p = result.primary.p_value
    ours = f"kept {kept_a}/{len(result.group_a)} vs {kept_b}/{len(result.group_b)}, p = {p:.3f}"
    ci = f"one-sided exact, α = {alpha:g}" + (f", Holm over family {family!r}" if family else "")
    return CheckResult(text, ours, ci, "for" if p < alpha else "unclear", p, alpha, family)


def _claim_runs(root: Path, claim: Mapping[str, Any]) -> list[Path]:
    """Every result folder the claim's groups and tests read."""
    runs = {path for name in claim.get("groups", {}) for _, path in _group_runs(root, claim, name)[1]}
    for check in claim.get("check", []):
        if "test" in check:
            spec = check["test"]
            methods = {method for method, _ in parse_group([*spec["a"], *spec["b"]])}
            pooled = pooled_runs([root / path for path in spec["results"]])
            runs |= {path for (task, method, _), path in pooled.items() if task == claim["task"] and method in methods}
    return sorted(runs)


def _plan_problem(root: Path, claim: Mapping[str, Any]) -> str | None:
    """None where every run of the claim records the sha256 of the claim's ``plan``; else why not."""
    plan = claim.get("plan")
    if not plan:
        return None
    path = root / plan
    if not path.is_file():
        return f"its plan {plan} is not in the tree"
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    runs = _claim_runs(root, claim)
    off = [run for run in runs if read_json(run / DONE_FILE).get("plan_sha256") != digest]
    if not off:
        return plan_order_problem(root, plan, [run / DONE_FILE for run in runs])
    named = ", ".join(run.relative_to(root).as_posix() for run in off[:3]) + (" …" if len(off) > 3 else "")
    return f"{len(off)} run(s) not made under {plan} (sha256 {digest[:12]}): {named}"


def _budget_problem(root: Path, claim: Mapping[str, Any]) -> str | None:
    """With ``at_budget = true``: None where every run of the claim trained its task's generated budget with the
    task settings of the budget runs; else why not (:mod:`legged_firl.study.budget`)."""
    if not claim.get("at_budget"):
        return None
    from legged_firl.study.budget import budget_task_config, task_budget

    try:
        steps, config = task_budget(root, claim["task"]), budget_task_config(root, claim["task"])
    except InputError as error:
        return f"no budget to hold its runs to: {error}"
    runs = _claim_runs(root, claim)
    off = [run for run in runs if read_json(run / DONE_FILE).get("env_steps") != steps]
    moved = [run for run in runs if read_json(run / "config.json").get("task") != config]
    for what, bad in (
        (f"not trained for the budget, {steps:,} env steps", off),
        ("not of the budget runs' task settings", moved),
    ):
        if bad:
            named = ", ".join(run.relative_to(root).as_posix() for run in bad[:3]) + (" …" if len(bad) > 3 else "")
            return f"{len(bad)} run(s) {what}: {named}"
    return None


def _gate(root: Path, claim: Mapping[str, Any], gate: Mapping[str, Any]) -> str | None:
    """None where ``gate`` passes; else why the claim cannot be tested."""
    group = load_group(root, claim, gate["group"], gate["metric"])
    op = gate.get("op", ">")
    if op not in _GATE_OPS:
        raise InputError(f"claim {claim['id']!r}: gate op {op!r} is not allowed; allowed: {', '.join(_GATE_OPS)}")
    mean = float(np.mean(group.values))
    if _GATE_OPS[op](mean, float(gate["value"])):
        return None
    return f"{gate.get('why', 'not testable')}: {group.name}'s `{gate['metric']}` is {_fmt(mean)}"


def _not_run(check: Mapping[str, Any]) -> CheckResult:
    """A check whose runs are not made yet: unclear, and p = 1 in its family (the plan fixed it)."""
    spec = check.get("test", check)
    family = str(spec.get("family", "")) if "test" in check else ""
    alpha = float(spec.get("alpha", 0.05))
    return CheckResult(f"`{spec['metric']}`", "no runs yet", "–", "unclear", 1.0 if family else None, alpha, family)


def evaluate_claim(root: Path, claim: Mapping[str, Any]) -> ClaimResult:
    """The verdict of one claim by the module's rule; inconclusive while a group has no finished run."""
    if not claim.get("check"):
        raise InputError(f"claim {claim['id']!r}: needs at least one [[claim.check]]")
    if not isinstance(claim.get("readme", False), bool):
        raise InputError(f"claim {claim['id']!r}: readme {claim['readme']!r} is not allowed; must be true or false")
    empty = [name for name in claim.get("groups", {}) if not _group_runs(root, claim, name)[1]]
    if empty:
        where = sorted({path for name in empty for path in _groups(claim)[name]["results"]})
        missing = f"no finished run yet of {', '.join(empty)} in {', '.join(where)}"
        checks = tuple(_not_run(check) for check in claim["check"])
        return ClaimResult(claim, "inconclusive", missing, checks, claim.get("budget", "not run yet"), (missing,))
    checks = tuple(run_check(root, claim, check) for check in claim["check"])
    failed = [why for gate in claim.get("gate", []) if (why := _gate(root, claim, gate)) is not None]
    if (problem := _plan_problem(root, claim)) is not None:
        failed.append(problem)
    if (problem := _budget_problem(root, claim)) is not None:
        failed.append(problem)
    verdict, reason = _verdict(checks, failed)
    first = claim["check"][0]
    if "test" in first and ("budget" in claim or not claim.get("groups")):  # a test may pool beyond the groups
        budget = str(claim.get("budget", ""))
    else:
        spec = first.get("test", first)
        group = load_group(root, claim, first.get("a", next(iter(_groups(claim)))), spec["metric"])
        steps = sorted(set(group.env_steps))
        budget = f"{', '.join(f'{s / 1e6:.3g}M' for s in steps)} env steps, {len(group.values)} seeds"
    return ClaimResult(claim, verdict, reason, checks, budget, tuple(failed))


def _verdict(checks: Sequence[CheckResult], failed: Sequence[str]) -> tuple[str, str]:
    """The module's rule: a failed gate → inconclusive; any against → does not hold; all for → holds."""
    outcomes = [check.outcome for check in checks]
    if failed:
        return "inconclusive", "; ".join(failed)
    if "against" in outcomes:
        return "does not hold", "a check is against the claim"
    if all(outcome == "for" for outcome in outcomes):
        return "holds", "every check is for the claim"
    return "inconclusive", "no check is against it, not every check is for it"


def apply_families(results: Sequence[ClaimResult]) -> list[ClaimResult]:
    """``results`` with every family's tests Holm-adjusted: each test's outcome is *for* where its adjusted
    p is below its ``alpha``, and the claims' verdicts follow again from the rule."""
    members: dict[str, list[tuple[int, int]]] = {}
    for i, result in enumerate(results):
        for j, check in enumerate(result.checks):
            if check.family and check.p_value is not None:
                members.setdefault(check.family, []).append((i, j))
    checks = [list(result.checks) for result in results]
    for where in members.values():
        adjusted = holm([checks[i][j].p_value or 0.0 for i, j in where])
        for (i, j), p in zip(where, adjusted):
            check = checks[i][j]
            ours = f"{check.ours}, Holm p = {p:.3f} ({len(where)} tests)"
            checks[i][j] = replace(check, ours=ours, outcome="for" if p < check.alpha else "unclear")
    out = []
    for result, new_checks in zip(results, checks):
        verdict, reason = _verdict(new_checks, result.failed)
        out.append(replace(result, checks=tuple(new_checks), verdict=verdict, reason=reason))
    return out


def verdict_table(results: Sequence[ClaimResult]) -> str:
    """The claim → verdict table (Markdown): one row per claim, its first check's numbers."""
    lines = [
        "| claim | paper | ours | 95 % CI | budget | verdict | evidence |",
        "|---|---|---|---|---|---|---|",
    ]
    for result in results:
        claim, first = result.claim, result.checks[0]
        evidence = claim.get("evidence", "")
        label = Path(evidence).parent.as_posix().removeprefix("results/").removeprefix("results").strip(".")
        link = f"[{label or evidence}]({evidence})" if evidence else "–"
        lines.append(
            f"| {claim['claim']} | {claim['paper']} | {first.ours} | {first.ci} | {result.budget} |"
            f" **{result.verdict}** | {link} |"
        )
    return "\n".join(lines) + "\n"


def readme_table(results: Sequence[ClaimResult]) -> str:
    """The claim → verdict table in short (Markdown) for the README: the claims marked ``readme = true``, each
    with its verdict, budget and evidence link (docs/RESULTS.md has them all)."""
    lines = ["| paper claim | verdict | budget | evidence |", "|---|---|---|---|"]
    for result in (result for result in results if result.claim.get("readme")):
        claim = result.claim
        evidence = claim.get("evidence", "")
        link = f"[→](docs/{evidence})" if evidence else "–"
        lines.append(f"| {claim['claim']} | **{result.verdict}** | {result.budget} | {link} |")
    return "\n".join(lines) + "\n"


def checks_table(results: Sequence[ClaimResult]) -> str:
    """Every check (and failed gate) of every claim (Markdown)."""
    lines = ["| claim | check | ours | difference or CI | outcome |", "|---|---|---|---|---|"]
    for result in results:
        for check in result.checks:
            lines.append(f"| {result.claim['id']} | {check.text} | {check.ours} | {check.ci} | {check.outcome} |")
        if result.verdict == "inconclusive" and "check" not in result.reason:
            lines.append(f"| {result.claim['id']} | gate | {result.reason} | – | not testable |")
    return "\n".join(lines) + "\n"
