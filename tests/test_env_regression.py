"""Bit-identical env behaviour on CPU: fixed rollouts of flat, ramp_climb and sloped_hopper_12
against the digests in ``tests/data/env_regression.json``, one reference per kind of CPU (torch's
kernels differ between them); see ``tests/data/make_env_regression.py`` for what is recorded and
when regenerating it is legitimate."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

_GENERATOR = Path(__file__).with_name("data") / "make_env_regression.py"
_spec = importlib.util.spec_from_file_location("make_env_regression", _GENERATOR)
regression = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(regression)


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


@pytest.mark.parametrize("name", list(regression.CASES))
def test_rollout_matches_the_reference_bit_for_bit(name: str):
    references = json.loads(regression.REFERENCE.read_text())  # one per kind of CPU (see the generator)
    assert references, "no reference recorded"
    digests, counts = regression.rollout(regression.make_env(name), name)
    # The rollout must reach what the reference is for: resets after successes, falls and time-outs.
    assert counts["resets"] > 0 and counts["fall"] > 0 and counts["time_out"] > 0
    problems = {label: _problems(reference[name], digests) for label, reference in references.items()}
    assert any(not p for p in problems.values()), (
        f"{name} matches no recorded machine's reference bit for bit (this machine: {regression.machine_label()!r};"
        f" counts now {counts}): {problems}"
    )
