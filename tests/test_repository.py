"""The repository as a product: a short README whose two set-up commands are the ones CI runs, docs whose relative
links all reach a committed file, and a tree that stands alone (a licence, no pointers outside it)."""

from __future__ import annotations

import re
import shlex
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README_LIMIT = 10_000
"""The README stays short (counted in UTF-8 bytes, the stricter count: ₀, –, × take 2-3 each); detail lives in docs/."""
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _tracked(pattern: str = "") -> list[str]:
    """Files git tracks (matching ``pattern``), relative to the root; skips where this is no git checkout."""
    listed = subprocess.run(
        ["git", "-C", str(ROOT), "ls-files", "-z", *([pattern] if pattern else [])], capture_output=True, check=False
    )
    if listed.returncode != 0:
        pytest.skip("not a git checkout: which files are committed cannot be read")
    return [name for name in listed.stdout.decode().split("\0") if name]


def _setup_commands(readme: str) -> list[str]:
    """The README's indented command lines that build a fresh environment."""
    return [line.strip() for line in readme.splitlines() if line.startswith("    python3 -m venv")]


def _installed(steps: list[list[str]]) -> list[list[str]]:
    """What each ``pip install`` step installs, in order (its words after ``install``, quiet flags aside)."""
    return [[w for w in step[step.index("install") + 1 :] if w != "-q"] for step in steps if "install" in step]


def test_the_readme_is_short_and_its_two_set_up_commands_are_what_ci_runs():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    size = len(readme.encode("utf-8"))
    assert size <= README_LIMIT, f"README.md has {size} bytes, more than {README_LIMIT}"
    install_and_train, install_and_test = _setup_commands(readme)  # exactly two
    assert install_and_train.endswith("scripts/train.py")  # the main job: training on the CPU default
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    ci_lines = [line.strip() for line in ci.splitlines() if not line.lstrip().startswith("#")]
    (ci_pytest,) = [line for line in ci_lines if " -m pytest " in line]
    readme_steps = [shlex.split(step) for step in install_and_test.split("&&")]
    assert shlex.split(ci_pytest) == readme_steps[-1], "the README's test command is not the one .ci/run runs"
    ci_steps = [shlex.split(line) for line in ci_lines if " pip install " in line and "--upgrade" not in line]
    assert _installed(readme_steps) == _installed(ci_steps), "the README installs something other than CI does"


def test_every_relative_link_in_the_docs_reaches_a_committed_file():
    """A link a reader follows on a clean checkout; figures the report draws but git does not keep are named,
    not linked (legged_firl.study.report.figure_ref)."""
    tracked = set(_tracked())
    dead = []
    for doc in _tracked("*.md"):
        text = (ROOT / doc).read_text(encoding="utf-8")
        for target in LINK.findall(text):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue
            path = (ROOT / doc).parent / target.split("#")[0]
            if path.is_dir():
                continue
            rel = path.resolve().relative_to(ROOT).as_posix() if path.resolve().is_relative_to(ROOT) else None
            if rel not in tracked:
                dead.append(f"{doc}: ({target})")
    assert not dead, f"{len(dead)} dead links, first ones: {dead[:5]}"


def test_the_repository_stands_alone():
    """A licence, and no committed file that points at notes outside the repository (they cite the paper by
    title instead)."""
    assert (ROOT / "LICENSE").is_file()
    outside = ["../" + "shared", "DESIGN" + ".md", "STYLE" + ".md", "GPU" + ".md"]
    this = Path(__file__).resolve().relative_to(ROOT).as_posix()
    found = []
    for name in _tracked():
        path = ROOT / name
        if name == this or not path.is_file() or path.stat().st_size > 2_000_000:
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue  # binary (figures, compressed summaries)
        found += [f"{name}: {word}" for word in outside if word in text]
    assert not found, found
