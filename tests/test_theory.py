"""Theory check: exact discrete CVaR, the Bellman contraction, fixed point, alpha-monotonicity,
triangle inequalities and the script's outputs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from legged_firl.cost import CostConfig
from legged_firl.theory import GridConfig, build_grid, discrete_cvar, triangle_violations
from legged_firl.theory.mdp import anf_step_cost, finsler_step_cost

ROOT = Path(__file__).resolve().parents[1]
GAMMA = 0.9


@settings(max_examples=150, deadline=None)
@given(values=st.lists(st.floats(-100, 100), min_size=1, max_size=6), data=st.data())
def test_discrete_cvar_matches_expanded_samples(values: list[float], data: st.DataObject) -> None:
    """With probabilities in multiples of 1/20, CVaR_{j/20} is the mean of the j largest of 20 samples."""
    counts = data.draw(
        st.lists(st.integers(0, 20), min_size=len(values), max_size=len(values)).filter(lambda c: sum(c) > 0)
    )
    total = sum(counts)
    samples = np.sort(np.repeat(values, counts))[::-1]
    j = data.draw(st.integers(1, total))
    got = discrete_cvar(np.array(values), np.array(counts) / total, j / total)
    assert got == pytest.approx(samples[:j].mean(), rel=1e-9, abs=1e-9)


def test_discrete_cvar_limits_and_fractional_atom() -> None:
    v, p = np.array([0.0, 10.0]), np.array([0.9, 0.1])
    assert discrete_cvar(v, p, 1.0) == pytest.approx(1.0)  # expectation
    assert discrete_cvar(v, p, 0.05) == pytest.approx(10.0)  # inside the worst atom
    assert discrete_cvar(v, p, 0.2) == pytest.approx(5.0)  # half the worst atom's tail, half a 0
    assert discrete_cvar(np.array([3.0, 7.0, 1.0]), np.array([0.0, 0.0, 1.0]), 0.1) == pytest.approx(1.0)


def test_triangle_counter_finds_a_planted_violation() -> None:
    d = np.array([[0.0, 1.0, 5.0], [9.0, 0.0, 1.0], [9.0, 9.0, 0.0]])
    count, excess = triangle_violations(d)
    assert count == 1 and excess == pytest.approx(3.0)


def test_step_costs_finsler_homogeneous_anf_not() -> None:
    mdp = build_grid(GridConfig())
    inp = mdp.terrain(np.array([mdp.cell(2, 2)] * 2))
    import torch

    d = torch.tensor([[0.0, 1.0, 0.27], [0.0, 2.0, 0.54]], dtype=torch.float64)
    fins = finsler_step_cost(CostConfig(), 1.0)(inp, d)
    assert float(fins[1]) == pytest.approx(2.0 * float(fins[0]))
    # walked at a different speed, the Finsler cost of a move is the same; ANF's is not
    assert torch.allclose(finsler_step_cost(CostConfig(), 0.5)(inp, d), fins)
    assert not torch.allclose(anf_step_cost(CostConfig(), 0.5)(inp, d), anf_step_cost(CostConfig(), 1.0)(inp, d))


@pytest.fixture(scope="module")
def theory_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("theory")
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts" / "theory.py"),
            "--out",
            str(out),
            "--gamma",
            str(GAMMA),
            "--alpha",
            "0.2",
            "--seed",
            "3",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads((out / "theory.json").read_text()), out


def test_contraction_fixed_point_alpha_monotone(theory_run: tuple[dict, Path]) -> None:
    report, _ = theory_run
    assert report["gamma"] == GAMMA and report["alpha"] == 0.2
    for variant in (report, report["varying_slope"]):
        assert variant["contraction_ratio_max"] <= GAMMA + 1e-9
        assert variant["contraction_ratio_max"] > GAMMA - 1e-6  # constant shifts attain gamma
        assert variant["contraction_ratio_max_anf"] <= GAMMA + 1e-9
        assert variant["fixed_point_unique"] is True and variant["fixed_point_max_spread"] < 1e-6
        assert variant["alpha_monotone"] is True
        values = variant["value_bottom_by_alpha"]
        assert all(a >= b - 1e-9 for a, b in zip(values, values[1:]))
        assert values[0] > values[-1]  # risk aversion costs something here


def test_triangle_inequalities_and_asymmetry(theory_run: tuple[dict, Path]) -> None:
    report, _ = theory_run
    assert report["triangle_violations_value"] == report["triangle_violations_value_finsler"] == 0
    assert report["triangle_violations_value_anf"] == 0  # tabular value-level triangle holds for any cost >= 0
    assert report["triangle_triples_checked"] == 81**3
    assert report["step_violations_finsler"] == 0  # uniform slope: the metric is subadditive
    assert all(v == 0 for v in report["step_violations_finsler_by_eta"].values())
    assert report["step_violations_anf_by_w2"]["4.0"] > 0  # eq. 9 admits cheaper detours
    assert report["d_bottom_top"] > report["d_top_bottom"] > 0
    assert report["asymmetric_pairs_finsler"] > 0
    assert "notes" in report


def test_png_written(theory_run: tuple[dict, Path]) -> None:
    _, out = theory_run
    png = (out / "value_levels.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


@pytest.mark.parametrize(
    "args", [["--gamma", "1.0"], ["--alpha", "0.01"], ["--alpha", "x"], [], ["--seed", "-1"], ["--seed", "4294967296"]]
)
def test_bad_cli_input_one_line_exit_2(args: list[str], tmp_path: Path) -> None:
    out = [] if not args else ["--out", str(tmp_path)]
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "theory.py"), *out, *args], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and proc.stderr.startswith("theory.py: ")
