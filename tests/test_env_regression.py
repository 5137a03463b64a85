"""Env regression on CPU: fixed rollouts of flat, ramp_climb and sloped_hopper_12 (see
``tests/data/make_env_regression.py`` for what is recorded and when regenerating it is legitimate).

Three checks per case, on one env build:

- on this machine, bit for bit: the rollout replayed from the env's saved state (what a checkpoint
  carries) gives the same digests at every step, and so does the rollout with each step reconciled as
  a replayed CUDA graph step would be (``enable_step_graph(emulate=True)``);
- against the record, bit for bit where this kind of CPU has a reference of its own in
  ``tests/data/env_regression.json`` (torch's kernels differ between kinds of CPU, so another kind
  differs in the last bits without anything being wrong);
- on a kind of CPU with no reference of its own, within :data:`TOLERANCE` of the trajectory stored in
  ``tests/data/env_regression_trajectory.npz`` (its first ``TRAJECTORY_STEPS`` steps); a failure names
  the largest deviation and where it is.

``test_a_changed_timestep_is_caught_by_the_tolerance`` shows that the tolerance still catches a change
of the physics.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from host_traffic import HostTraffic

from legged_firl.envs.task import load_task

_GENERATOR = Path(__file__).with_name("data") / "make_env_regression.py"
_spec = importlib.util.spec_from_file_location("make_env_regression", _GENERATOR)
regression = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(regression)

TOLERANCE = 1e-3
"""Largest allowed ``|got − stored| / (1 + |stored|)`` of an actor observation or reward: 30 times what
torch's portable kernels (another summation order) gave, and far below a 2 % longer physics step
(measured: the generator's docstring)."""


def _first_difference(expected: dict[str, str], got: dict[str, list[str]]) -> str | None:
    for key in sorted(set(expected) | set(got)):
        if key not in got or key not in expected:
            return f"{key!r}: {'missing' if key not in got else 'not in the reference'}"
        want, have = expected[key].split(), got[key]
        for step, (a, b) in enumerate(zip(want, have)):
            if a != b:
                return f"{key!r} first differs at step {step}"
        if len(want) != len(have):
            return f"{key!r}: {len(have)} steps recorded, reference has {len(want)}"
    return None


def _problems(reference: dict, digests: dict[str, dict[str, list[str]]]) -> dict[str, str]:
    problems = {}
    for group in regression.GROUPS:
        diff = _first_difference(reference[group], digests[group])
        if diff is not None:
            problems[group] = diff
    return problems


def largest_deviation(stored: dict[str, np.ndarray], got: dict[str, np.ndarray], name: str) -> tuple[float, str]:
    """The largest ``|got − stored| / (1 + |stored|)`` over the case's stored actor observations (from step 0)
    and rewards (from step 1), and where it is; a done flag that differs counts as infinite."""
    flips = np.argwhere(stored[f"{name}/done"] != got[f"{name}/done"])  # [k, 2]: step - 1, world
    if len(flips):
        return float("inf"), f"done flag at step {int(flips[0][0]) + 1}, world {int(flips[0][1])}"
    worst, where = 0.0, "nowhere"
    for quantity, first_step in (("actor", 0), ("reward", 1)):
        want, have = stored[f"{name}/{quantity}"], got[f"{name}/{quantity}"]
        deviation = np.abs(have - want) / (1.0 + np.abs(want))
        index = np.unravel_index(int(np.argmax(deviation)), deviation.shape)
        if deviation[index] > worst:
            worst = float(deviation[index])
            channel = f", channel {int(index[2])}" if len(index) > 2 else ""
            where = f"{quantity} at step {int(index[0]) + first_step}, world {int(index[1])}{channel}"
    return worst, where


@pytest.mark.parametrize("name", list(regression.CASES))
def test_rollout_replays_bit_for_bit_and_matches_the_reference(name: str):
    references = json.loads(regression.REFERENCE.read_text())  # one per kind of CPU (see the generator)
    assert references, "no reference recorded"
    env = regression.make_env(name)
    saved = env.state_dict()
    digests, counts, trajectory = regression.rollout(env, name)
    # The rollout must reach what the reference is for: resets after successes, falls and time-outs.
    assert counts["resets"] > 0 and counts["fall"] > 0 and counts["time_out"] > 0

    env.load_state_dict(saved)
    replayed, _, _ = regression.rollout(env, name)
    expected = {g: {k: " ".join(v) for k, v in d.items()} for g, d in digests.items()}
    assert _problems(expected, replayed) == {}

    # The same rollout with each step reconciled as a captured CUDA graph step would be (state tensors
    # written back in place, nothing a replay could not repeat): bit for bit the eager digests.
    env.load_state_dict(saved)
    env.enable_step_graph(emulate=True)
    try:
        graphed, _, _ = regression.rollout(env, name)
    finally:
        env.step_graph = None
    assert _problems(expected, graphed) == {}
    # ... and a step neither makes tensors from host data nor reads values back (on a GPU: copies and
    # syncs each step, and a graph capture that fails)
    traffic = HostTraffic()
    with torch.inference_mode(), traffic:  # as in training (the graph steps made inference tensors)
        for scale in (0.5, 3.0):
            env.step(scale * torch.ones(env.num_envs, env.num_actions))
    assert not traffic.hits, f"{name}: host traffic in the step: {dict(traffic.hits)}"

    label = regression.machine_label()
    problems = {kind: _problems(reference[name], digests) for kind, reference in references.items()}
    if any(not p for p in problems.values()):
        return
    assert label not in references, (
        f"{name} no longer matches this kind of CPU's reference bit for bit ({label!r}; counts now {counts}):"
        f" {problems[label]}"
    )
    with np.load(regression.TRAJECTORY) as stored:
        worst, where = largest_deviation(dict(stored), trajectory, name)
    assert worst <= TOLERANCE, (
        f"{name}: this kind of CPU ({label!r}) has no reference of its own, and its rollout deviates from the"
        f" stored trajectory by {worst:.3g} (tolerance {TOLERANCE}) at {where}"
    )


@pytest.mark.slow
def test_a_changed_timestep_is_caught_by_the_tolerance(monkeypatch):
    """A 2 % longer physics step (the same code otherwise) must deviate beyond the tolerance."""
    changed = {**regression.CASES["flat"]}
    timestep = load_task("flat").physics.timestep_s
    changed["overrides"] = [*changed["overrides"], ("physics.timestep_s", 1.02 * timestep)]
    monkeypatch.setitem(regression.CASES, "flat", changed)
    _, _, trajectory = regression.rollout(regression.make_env("flat"), "flat")
    with np.load(regression.TRAJECTORY) as stored:
        worst, where = largest_deviation(dict(stored), trajectory, "flat")
    assert worst > 10 * TOLERANCE, f"a changed timestep deviates by only {worst:.3g} (at {where})"
