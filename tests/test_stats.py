"""Exact tests over seeds (legged_firl.eval.stats) and ``study.py test`` on real result folders."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import pytest
from conftest import run_main
from hypothesis import given, settings
from hypothesis import strategies as st

from legged_firl.errors import InputError
from legged_firl.eval.stats import fisher_exact, mann_whitney, mid_ranks
from legged_firl.study import layout as study
from legged_firl.study.stats import group_test


def _u(a: list[float], b: list[float]) -> float:
    return sum((x > y) + 0.5 * (x == y) for x in a for y in b)


def _enumerated_p(a: list[float], b: list[float]) -> tuple[float, float]:
    """P(U ≥ observed) and P(U ≤ observed) over every split of the pooled values (the definition)."""
    pooled, observed = [*a, *b], _u(a, b)
    above = below = total = 0
    for chosen in itertools.combinations(range(len(pooled)), len(a)):
        rest = [v for i, v in enumerate(pooled) if i not in chosen]
        u = _u([pooled[i] for i in chosen], rest)
        above += u >= observed - 1e-9
        below += u <= observed + 1e-9
        total += 1
    return above / total, below / total


values = st.lists(st.sampled_from([0.0, 0.055, 0.5, 0.54, 0.9, 1.0]), min_size=1, max_size=6)


@settings(max_examples=120, deadline=None)
@given(a=values, b=values)
def test_mann_whitney_is_the_enumerated_permutation_p_with_ties(a, b):
    greater, less = _enumerated_p(a, b)
    assert mann_whitney(a, b, "greater").p_value == pytest.approx(greater, abs=1e-12)
    assert mann_whitney(a, b, "less").p_value == pytest.approx(less, abs=1e-12)
    assert mann_whitney(a, b, "two-sided").p_value == pytest.approx(min(1.0, 2 * min(greater, less)), abs=1e-12)
    assert mann_whitney(a, b).statistic == _u(a, b)


def test_mann_whitney_closed_forms():
    # Every A above every B: only one split of C(n, n_a) is as extreme.
    assert mann_whitney([0.92, 1.0, 1.0], [0.0, 0.54]).p_value == pytest.approx(1 / math.comb(5, 3))
    assert mann_whitney([5.0, 6.0, 7.0, 8.0], [1.0, 2.0, 3.0, 4.0]).p_value == pytest.approx(1 / 70)
    # All values tied: every split has the same U, so nothing is evidence.
    assert mann_whitney([1.0, 1.0], [1.0, 1.0, 1.0]).p_value == 1.0
    assert list(mid_ranks([3.0, 1.0, 3.0, 2.0])) == [3.5, 1.0, 3.5, 2.0]


def test_fisher_closed_forms():
    # 3 of 5 vs 1 of 5: [C(4,3)C(6,2) + C(4,4)C(6,1)] / C(10,5) = 66 / 252.
    assert fisher_exact(3, 5, 1, 5).p_value == pytest.approx(66 / 252)
    assert fisher_exact(4, 7, 3, 7).p_value == pytest.approx(0.5)
    assert fisher_exact(1, 5, 3, 5, "less").p_value == pytest.approx(66 / 252)
    assert fisher_exact(2, 2, 0, 2, "two-sided").p_value == pytest.approx(2 / 6)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: mann_whitney([], [1.0]), "both samples non-empty"),
        (lambda: mann_whitney([1.0], [math.nan]), "finite values"),
        (lambda: mann_whitney([1.0], [2.0], "bigger"), "alternative 'bigger' is not allowed"),
        (lambda: fisher_exact(6, 5, 1, 5), "group A has 6 passing of 5"),
    ],
)
def test_bad_input_is_a_clear_error(call, message):
    with pytest.raises(InputError, match=message):
        call()


def _result(
    root: Path, method: str, seed: int, eval_success: float, perturbed_success: float, steps: int = 9216
) -> None:
    run = root / "hop" / method / f"seed{seed}"
    for condition, success in (("eval", eval_success), ("perturbed", perturbed_success)):
        (run / condition).mkdir(parents=True)
        report = {"success_rate": success, "speed_mps": {"mean": 1.0 + seed}}
        (run / condition / "metrics.json").write_text(json.dumps(report))
    info = {"task": "hop", "method": method, "seed": seed, "num_envs": 512, "env_steps": steps}
    (run / study.DONE_FILE).write_text(json.dumps(info))


@pytest.fixture
def results(tmp_path: Path) -> list[Path]:
    cvar, neutral = tmp_path / "cvar", tmp_path / "neutral"
    for seed, (arrive, robust) in enumerate([(1.0, 0.92), (1.0, 1.0), (0.0, 0.0), (0.95, 1.0)]):
        _result(cvar, "firl", seed, arrive, robust)
    for seed, (arrive, robust) in enumerate([(1.0, 0.0), (1.0, 0.54), (0.5, 0.9)]):
        _result(neutral, "ppo", seed, arrive, robust)
    return [cvar, neutral]


def test_group_test_keeps_the_given_runs_and_reports_what_is_beside_it(results: list[Path]):
    test = group_test(results, "hop", ["firl:0-1,3"], ["ppo"], "perturbed.success_rate", "eval.success_rate>=0.9")
    assert [r.seed for r in test.group_a] == [0, 1, 3] and [r.given for r in test.group_b] == [True, True, False]
    assert test.primary is not None and test.primary.p_value == pytest.approx(1 / math.comb(5, 2))
    assert test.passing is not None and test.passing.p_value == pytest.approx(fisher_exact(3, 3, 2, 3).p_value)
    assert test.unconditional is not None
    assert test.unconditional.p_value == pytest.approx(mann_whitney([0.92, 1.0, 1.0], [0.0, 0.54, 0.9]).p_value)
    every_seed = group_test(results, "hop", ["firl"], ["ppo"], "eval.speed_mps.mean")
    assert len(every_seed.group_a) == 4 and every_seed.passing is None


def test_cli_prints_writes_json_and_refuses_missing_seeds(results: list[Path], tmp_path: Path):
    base = ["test", "--results", *map(str, results), "--task", "hop"]
    base += ["--b", "ppo", "--metric", "perturbed.success_rate", "--given", "eval.success_rate >= 0.9"]
    out = tmp_path / "test.json"
    done = run_main("study.py", *base, "--a", "firl:0-1,3", "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert "Primary: Mann–Whitney U = 6 of 6 (n = 3 vs 2), p = 0.1000" in done.stdout
    assert json.loads(out.read_text())["primary"]["p_value"] == pytest.approx(0.1)
    missing = run_main("study.py", *base, "--a", "firl:0-5")
    assert missing.returncode == 2 and len(missing.stderr.strip().splitlines()) == 1
    assert "hop/firl: seeds [4, 5] not finished; finished: [0, 1, 2, 3]" in missing.stderr


def test_a_test_never_mixes_budgets_or_puts_a_run_in_both_groups(results: list[Path]):
    with pytest.raises(InputError, match="in both groups"):
        group_test(results, "hop", ["firl"], ["firl:0"], "perturbed.success_rate")
    _result(results[1], "ppo_finsler", 0, 1.0, 0.5, steps=3 * 9216)
    with pytest.raises(InputError, match="different budgets: 9,216 env steps"):
        group_test(results, "hop", ["firl"], ["ppo", "ppo_finsler"], "perturbed.success_rate")
    with pytest.raises(InputError, match="--given 'eval.success_rate=1'"):
        group_test(results, "hop", ["firl"], ["ppo"], "perturbed.success_rate", "eval.success_rate=1")
    with pytest.raises(InputError, match="hop/qr_ac: no finished run"):
        group_test(results, "hop", ["qr_ac"], ["ppo"], "perturbed.success_rate")
    with pytest.raises(InputError, match="has no 'route'"):
        group_test(results, "hop", ["firl"], ["ppo"], "perturbed.route")


def test_holm_closed_form_and_order():
    from legged_firl.eval.stats import holm

    # sorted 0.01, 0.03, 0.04 → 3·0.01, max(0.03, 2·0.03), max(0.06, 1·0.04); returned in the order given
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.004, 0.5]) == pytest.approx([0.008, 0.5])
    assert holm([0.6, 0.7]) == pytest.approx([1.0, 1.0])  # capped at 1
    assert holm([]) == []
    with pytest.raises(InputError, match="allowed: each in"):
        holm([0.1, 1.5])


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=8))
def test_holm_is_at_least_the_raw_p_keeps_the_order_and_is_bonferroni_at_the_smallest(ps):
    from legged_firl.eval.stats import holm

    adjusted = holm(ps)
    assert all(raw <= adj + 1e-12 and adj <= 1.0 for raw, adj in zip(ps, adjusted))
    for a, b in itertools.combinations(range(len(ps)), 2):
        if ps[a] < ps[b]:
            assert adjusted[a] <= adjusted[b] + 1e-12
    assert min(adjusted) == pytest.approx(min(1.0, len(ps) * min(ps)))
