"""Was a plan committed before the runs that claim to test it? Read from git, since a run cannot say.

A run records the sha256 of the plan it was trained under (``study.py run --plan``), so a summary made on a
machine without the repository's history (a GPU copy of the tree) still names the text it was made under. That
proves which text, not when: a plan written after the runs, to fit them, would carry the same hash. The order is
in git: the commit that last changed the plan must be an ancestor of (and not the same as) the commit that first
added each run's summary. A summary not committed yet is newer than every commit, so it passes; a plan with
changes not yet committed does not, nor does a checkout without the history to tell (not a git work tree, a
shallow clone).
"""

from __future__ import annotations

import subprocess
from collections.abc import Sequence
from pathlib import Path


def _git(root: Path, *args: str) -> subprocess.CompletedProcess[str]:
    """``git -C root ARGS`` with its output captured (never raises for git's own exit code)."""
    return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, check=False)


def _history_problem(root: Path) -> str | None:
    """None where ``root`` is inside a git work tree with its full history; else why the order cannot be read."""
    try:
        inside = _git(root, "rev-parse", "--is-inside-work-tree")
    except FileNotFoundError:
        return "git is not installed"
    if inside.returncode != 0 or inside.stdout.strip() != "true":
        return f"{root} is not a git work tree"
    if _git(root, "rev-parse", "--is-shallow-repository").stdout.strip() == "true":
        return "the clone is shallow (fetch its full history: git fetch --unshallow)"
    return None


def first_added(root: Path, paths: Sequence[Path]) -> dict[Path, str]:
    """The commit that first added each of ``paths`` (absolute, under ``root``); paths never committed are left out.

    One ``git log`` over all of them, newest first, so the last commit seen for a path is its oldest addition."""
    if not paths:
        return {}
    top = Path(_git(root, "rev-parse", "--show-toplevel").stdout.strip()).resolve()
    wanted = {path.resolve().relative_to(top).as_posix(): path for path in paths}
    log = _git(root, "log", "--diff-filter=A", "--format=@%H", "--name-only", "--", *wanted)
    added: dict[Path, str] = {}
    commit = ""
    for line in log.stdout.splitlines():
        if line.startswith("@"):
            commit = line[1:]
        elif line in wanted:
            added[wanted[line]] = commit
    return added


def plan_order_problem(root: Path, plan: str, summaries: Sequence[Path]) -> str | None:
    """None where the commit that last changed ``plan`` (a path under ``root``) precedes the commit that first
    added every one of ``summaries``; else why not, in one line."""
    if (problem := _history_problem(root)) is not None:
        return f"cannot tell whether {plan} was committed before its runs: {problem}"
    if _git(root, "ls-files", "--error-unmatch", "--", plan).returncode != 0:
        return f"its plan {plan} is not committed"
    if _git(root, "diff", "--quiet", "HEAD", "--", plan).returncode != 0:
        return f"its plan {plan} has changes that are not committed"
    plan_commit = _git(root, "log", "-1", "--format=%H", "--", plan).stdout.strip()
    early = []
    for summary, commit in sorted(first_added(root, summaries).items()):
        ancestor = _git(root, "merge-base", "--is-ancestor", plan_commit, commit).returncode == 0
        if commit == plan_commit or not ancestor:
            early.append(summary)
    if not early:
        return None
    named = ", ".join(path.relative_to(root).as_posix() for path in early[:3]) + (" …" if len(early) > 3 else "")
    return f"{len(early)} run summary(ies) committed before or with {plan} ({plan_commit[:7]}): {named}"
