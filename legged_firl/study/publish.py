"""``study.py report`` without ``--results``: every published table of the study, from its spec.

The spec (``docs/results/study.toml``, :data:`SPEC_FILE`) lists

- ``[[report]]``: a study report (:func:`legged_firl.study.report.write_report`) of some results folders,
  pooled, into ``docs/results/<out>/``;
- ``[[compare]]``: a comparison of run folders named by glob patterns (``{condition}`` stands for each
  condition), e.g. a sweep of one ``--set`` key across several results folders, into
  ``docs/results/<out>/<condition>/`` (``per_seed = [metric, ...]`` lists those columns seed by seed too,
  with the lowest and highest seed, for a rule that reads a worst seed);
- ``[[rule]]``: an ablation's choice fixed before its runs (the arm with the highest worst seed), into
  ``docs/results/<out>/rule.md`` (:mod:`legged_firl.study.rules`);
- ``[[budget]]``: a task's training budget found by PPO's budget-finding runs, into
  ``docs/results/<out>/budget.md`` (:mod:`legged_firl.study.budget`);
- ``[[claim]]``: the paper's claims and the rule each is judged by (:mod:`legged_firl.study.claims`).

Everything is read from the committed run summaries. The Markdown and CSV tables it writes are
committed; so are the figures ``docs/`` cites (``.gitignore`` lets those through), the others are
ignored. The claim → verdict table and the claim checks go to ``docs/results/claims.md`` and into
docs/RESULTS.md between ``<!-- generated: NAME -->`` and ``<!-- end generated -->`` (:func:`fill_blocks`),
so the hand-written prose around them stays and the tables are never typed.
"""

from __future__ import annotations

import glob
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from legged_firl.atomic import write_text_atomic
from legged_firl.errors import InputError
from legged_firl.eval.compare import compare_runs
from legged_firl.study.budget import BUDGET_FILE, BUDGET_KEYS, budget_markdown, load_curves
from legged_firl.study.claims import apply_families, checks_table, evaluate_claim, readme_table, verdict_table
from legged_firl.study.layout import CONDITIONS
from legged_firl.study.report import write_report, write_tables
from legged_firl.study.rules import RULE_FILE, RULE_KEYS, load_arms, rule_markdown

SPEC_FILE = Path("docs") / "results" / "study.toml"
"""The spec, relative to the project root."""
OUT_DIR = Path("docs") / "results"
RESULTS_DOC = Path("docs") / "RESULTS.md"
README = Path("README.md")
"""Its ``readme_verdicts`` block is the short verdict table."""
DOCS_WITH_BLOCKS = (RESULTS_DOC, README)
CLAIMS_FILE = "claims.md"
"""The claim tables' own file under :data:`OUT_DIR`."""
_BLOCK = re.compile(r"(<!-- generated: ([A-Za-z0-9_.-]+) -->\n)(.*?)(<!-- end generated -->)", re.DOTALL)
_KEYS = {
    "report": {"out", "results"},
    "compare": {"out", "runs", "metrics", "sweep", "baseline", "extra", "per_seed"},
    "rule": set(RULE_KEYS),
    "budget": set(BUDGET_KEYS),
}


def load_spec(path: Path) -> dict[str, Any]:
    """The spec, with unknown keys of ``[[report]]`` / ``[[compare]]`` refused."""
    try:
        spec = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as error:
        raise InputError(f"{path}: {error}") from None
    for kind, allowed in _KEYS.items():
        for entry in spec.get(kind, []):
            if unknown := set(entry) - allowed:
                raise InputError(f"{path}: [[{kind}]] {sorted(unknown)}: allowed: {', '.join(sorted(allowed))}")
    return spec


def _compare(root: Path, out: Path, entry: Mapping[str, Any], figures: bool) -> None:
    """One ``[[compare]]``: per condition, the runs its patterns match, compared into ``out/<condition>``."""
    for condition in CONDITIONS:
        dirs = sorted(
            {Path(p) for pattern in entry["runs"] for p in glob.glob(str(root / pattern.format(condition=condition)))}
        )
        if not dirs:
            continue
        metrics = list(entry["metrics"]) + list(entry.get("extra", {}).get(condition, []))
        comparison = compare_runs(
            dirs,
            metrics=metrics,
            baseline=entry.get("baseline") or None,
            sweep=entry.get("sweep") or None,
            per_seed=entry.get("per_seed", ()),
        )
        write_tables(out / condition, comparison, figures)


def regenerate(root: Path, out: Path, figures: bool = True) -> dict[str, str]:
    """Write every table of the spec under ``out`` from the summaries under ``root``; the generated blocks."""
    spec = load_spec(root / SPEC_FILE)
    for entry in spec.get("report", []):
        out_dir, home = out / entry["out"], root / OUT_DIR / entry["out"]
        write_report([root / path for path in entry["results"]], out_dir, figures, published_as=home)
    for entry in spec.get("compare", []):
        _compare(root, out / entry["out"], entry, figures)
    for entry in spec.get("rule", []):
        write_text_atomic(out / entry["out"] / RULE_FILE, rule_markdown(entry, load_arms(root, entry)))
    for entry in spec.get("budget", []):
        write_text_atomic(out / entry["out"] / BUDGET_FILE, budget_markdown(entry, load_curves(root, entry)))
    results = apply_families([evaluate_claim(root, claim) for claim in spec.get("claim", [])])
    blocks = {
        "verdicts": verdict_table(results),
        "checks": checks_table(results),
        "readme_verdicts": readme_table(results),
    }
    text = "# The paper's claims (generated by `python scripts/study.py report` from docs/results/study.toml)\n\n"
    text += blocks["verdicts"] + "\n## The checks behind each verdict\n\n" + blocks["checks"]
    # the evidence links are relative to docs/; claims.md lives in docs/results/
    text = re.sub(r"\]\((?!https?:)(results/)?", lambda m: "](" if m.group(1) else "](../", text)
    write_text_atomic(out / CLAIMS_FILE, text)
    return blocks


def fill_blocks(text: str, blocks: Mapping[str, str]) -> str:
    """``text`` with every ``<!-- generated: NAME -->`` block's body replaced by ``blocks[NAME]``."""
    names = [match.group(2) for match in _BLOCK.finditer(text)]
    if unknown := sorted(set(names) - set(blocks)):
        raise InputError(f"generated blocks {unknown} are not made by the report; made: {', '.join(sorted(blocks))}")
    return _BLOCK.sub(lambda m: m.group(1) + blocks[m.group(2)] + m.group(4), text)


def publish(root: Path, figures: bool = True) -> str:
    """Regenerate ``docs/results/`` and the generated blocks of docs/RESULTS.md and the README in place; the verdict table."""
    blocks = regenerate(root, root / OUT_DIR, figures)
    for name in DOCS_WITH_BLOCKS:
        doc = root / name
        write_text_atomic(doc, fill_blocks(doc.read_text(encoding="utf-8"), blocks))
    return blocks["verdicts"]
