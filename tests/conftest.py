"""Shared fixtures: one compiled flat-ground env per test session (warp compiles kernels once)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(scope="session")
def flat_env():
    """The ``flat`` task in 8 CPU worlds (no randomisation noise on observations)."""
    from legged_firl.envs.locomotion_env import LocomotionEnv
    from legged_firl.envs.task import load_task

    task = load_task("flat", [("randomization.observation_noise", 0.0)])
    return LocomotionEnv(task, num_envs=8, device="cpu", seed=0)


@pytest.fixture()
def fresh_flat_env(flat_env):
    """The session env, fully reset (tests may leave it in any state)."""
    flat_env.reset()
    return flat_env


def run_script(name: str, *args: str, timeout: float = 900, env: dict | None = None):
    """Run ``scripts/NAME`` with this interpreter; returns the CompletedProcess."""
    import subprocess

    full_env = {**os.environ, **(env or {})}
    return subprocess.run(
        [sys.executable, str(ROOT / "scripts" / name), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=str(ROOT),
        env=full_env,
    )


def run_main(name: str, *args: str):
    """Run ``scripts/NAME``'s ``__main__`` in this interpreter; a CompletedProcess like :func:`run_script`.

    A fresh interpreter costs seconds of imports (torch, warp, scipy, matplotlib) per call on 2 cores:
    for the CLIs' argument handling and one-line errors this one is enough; what a shell sees of a
    few of them (exit status, one stderr line) is checked in fresh processes in test_reliability.py.
    """
    import contextlib
    import io
    import runpy
    import subprocess

    out, err = io.StringIO(), io.StringIO()
    argv = sys.argv
    sys.argv = [name, *args]
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), pytest.raises(SystemExit) as exit_info:
            runpy.run_path(str(ROOT / "scripts" / name), run_name="__main__")
    finally:
        sys.argv = argv
    code = exit_info.value.code
    return subprocess.CompletedProcess(
        [name, *args], code if isinstance(code, int) else 1, out.getvalue(), err.getvalue()
    )
