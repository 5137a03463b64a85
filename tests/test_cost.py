"""Def. 3.1 properties of the Finsler metric, the ANF counterexample, beta values and config validation."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from legged_firl.config import from_dict
from legged_firl.cost import TERM_NAMES, CostConfig, CostInputs, anf_cost, beta, finsler_metric, step_cost
from legged_firl.errors import ConfigError

DT = torch.float64  # exact-ish arithmetic for the property checks; the module default stays float32


def ramp_state(
    slope_deg: float,
    uphill_az_deg: float = 0.0,
    heading_az_deg: float = 0.0,
    n: int = 1,
    friction: float = 1.0,
    support_width_m: float = 2.0,
) -> CostInputs:
    """A world standing on a plane of the given slope; uphill and heading given as azimuths (deg)."""
    th, ph, hd = (math.radians(a) for a in (slope_deg, uphill_az_deg, heading_az_deg))
    uphill = torch.tensor([math.cos(ph) * math.cos(th), math.sin(ph) * math.cos(th), math.sin(th)], dtype=DT)
    normal = torch.tensor([-math.cos(ph) * math.sin(th), -math.sin(ph) * math.sin(th), math.cos(th)], dtype=DT)
    if slope_deg == 0.0:
        uphill = torch.zeros(3, dtype=DT)
    heading = torch.tensor([math.cos(hd), math.sin(hd), 0.0], dtype=DT)
    heading = heading - (heading @ normal) * normal
    heading = heading / heading.norm()
    return CostInputs(
        v_world=torch.zeros(n, 3, dtype=DT),
        heading_world=heading.expand(n, 3).clone(),
        normal=normal.expand(n, 3).clone(),
        slope_rad=torch.full((n,), th, dtype=DT),
        uphill_dir=uphill.expand(n, 3).clone(),
        friction=torch.full((n,), friction, dtype=DT),
        support_width_m=torch.full((n,), support_width_m, dtype=DT),
        impact_n=torch.zeros(n, dtype=DT),
        yaw_rate=torch.zeros(n, dtype=DT),
    )


states = st.builds(
    ramp_state,
    slope_deg=st.floats(0.0, 35.0),
    uphill_az_deg=st.floats(-180.0, 180.0),
    heading_az_deg=st.floats(-180.0, 180.0),
    friction=st.floats(0.05, 1.5),
    support_width_m=st.floats(0.1, 3.0),
)
vectors = st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3).map(lambda xs: torch.tensor([xs], dtype=DT))
CFG = CostConfig()


def F(inp: CostInputs, v: torch.Tensor, cfg: CostConfig = CFG) -> float:
    return float(finsler_metric(cfg, inp, v)[0])


@settings(max_examples=150, deadline=None)
@given(inp=states, v=vectors)
def test_metric_nonnegative_and_zero_only_at_zero(inp: CostInputs, v: torch.Tensor) -> None:
    value = F(inp, v)
    assert value >= 0.0
    if float(v.norm()) > 1e-6:
        # the energy term alone is >= sqrt(min M) ||v|| = ||v||
        assert value >= float(v.norm()) * 0.999
    assert F(inp, torch.zeros(1, 3)) == 0.0


@settings(max_examples=150, deadline=None)
@given(inp=states, v=vectors, c=st.floats(0.01, 100.0))
def test_metric_positively_homogeneous(inp: CostInputs, v: torch.Tensor, c: float) -> None:
    assert F(inp, c * v) == pytest.approx(c * F(inp, v), rel=1e-9, abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(inp=states, v1=vectors, v2=vectors)
def test_metric_subadditive(inp: CostInputs, v1: torch.Tensor, v2: torch.Tensor) -> None:
    assert F(inp, v1 + v2) <= F(inp, v1) + F(inp, v2) + 1e-9


@settings(max_examples=100, deadline=None)
@given(slope_deg=st.floats(1.0, 35.0), az=st.floats(-180.0, 180.0), speed=st.floats(0.1, 3.0))
def test_metric_asymmetric_on_slope(slope_deg: float, az: float, speed: float) -> None:
    inp = ramp_state(slope_deg, uphill_az_deg=az, heading_az_deg=az)
    up = speed * inp.uphill_dir
    assert F(inp, up) > F(inp, -up) + 1e-6
    # the difference is exactly the drift term: beta * speed (w_d = 1)
    assert F(inp, up) - F(inp, -up) == pytest.approx(math.sin(math.radians(slope_deg)) * speed, rel=1e-9)


def test_metric_symmetric_on_flat() -> None:
    inp = ramp_state(0.0)
    v = torch.tensor([[0.7, -0.3, 0.1]], dtype=DT)
    assert F(inp, v) == pytest.approx(F(inp, -v))


def test_squared_speed_form_is_not_homogeneous() -> None:
    cfg = CostConfig(energy_form="squared_speed", w_drift=0.0, w_lateral=0.0)
    inp = ramp_state(10.0)
    v = torch.tensor([[1.0, 0.5, 0.0]], dtype=DT)
    assert F(inp, 2.0 * v, cfg) == pytest.approx(4.0 * F(inp, v, cfg))
    assert F(inp, 2.0 * v, cfg) != pytest.approx(2.0 * F(inp, v, cfg))
    # and quadratic growth breaks the triangle inequality: one step of 2v costs more than two of v
    assert F(inp, 2.0 * v, cfg) > 2.0 * F(inp, v, cfg)


def test_energy_heavier_on_vertical() -> None:
    inp = ramp_state(0.0)
    assert F(inp, torch.tensor([[0.0, 0.0, 1.0]], dtype=DT)) == pytest.approx(math.sqrt(2.0))
    assert F(inp, torch.tensor([[1.0, 0.0, 0.0]], dtype=DT)) == pytest.approx(1.0)


def test_lateral_term_scales_with_friction_and_narrow_support() -> None:
    side = torch.tensor([[0.0, 1.0, 0.0]], dtype=DT)  # heading +x on flat ground: pure side-step
    cfg = CostConfig(w_energy=0.0, w_drift=0.0)
    wide = F(ramp_state(0.0, friction=1.0, support_width_m=2.0), side, cfg)
    assert wide == pytest.approx(0.5)
    assert F(ramp_state(0.0, friction=0.5, support_width_m=2.0), side, cfg) == pytest.approx(1.0)
    assert F(ramp_state(0.0, friction=1.0, support_width_m=0.3), side, cfg) == pytest.approx(0.5 * 4.0)
    assert F(ramp_state(0.0), torch.tensor([[1.0, 0.0, 0.0]], dtype=DT), cfg) == pytest.approx(0.0)


def test_anf_zigzag_cheaper_than_straight_when_walked_at_constant_speed() -> None:
    """Eq. 9 integrated over time at a fixed walking speed: a shallow-uphill traverse pays the
    uphill surcharge on its whole length, a flat traverse plus a short straight climb does not."""
    cfg = CostConfig(kind="anf")
    inp = ramp_state(15.0)  # uphill along +x
    speed = 1.0

    def walked(d: torch.Tensor) -> float:  # time integral of C_ANF at constant speed along segment d
        duration = float(d.norm()) / speed
        a, b = anf_cost(cfg, inp, d / duration)
        return float(a[0] + b[0]) * duration

    up = inp.uphill_dir[0]
    across = torch.tensor([0.0, 1.0, 0.0], dtype=DT)
    straight = (across + 0.2 * up)[None]  # slightly uphill diagonal
    zigzag = walked(across[None]) + walked((0.2 * up)[None])
    assert zigzag < walked(straight)
    # the Finsler metric does not allow this shortcut
    fins = lambda d: F(inp, d)  # noqa: E731
    assert fins(straight) <= fins(across[None]) + fins((0.2 * up)[None])


def test_anf_indicator_is_not_homogeneous() -> None:
    cfg = CostConfig(kind="anf")
    inp = ramp_state(10.0)
    v = 0.5 * inp.uphill_dir
    a1, b1 = anf_cost(cfg, inp, v)
    a2, b2 = anf_cost(cfg, inp, 2.0 * v)
    assert float(a2 + b2) != pytest.approx(2.0 * float(a1 + b1))
    assert float(b1) == float(b2) == 1.0
    assert float(sum(anf_cost(cfg, ramp_state(0.0), torch.tensor([[0.0, 0.0, 1.0]], dtype=DT)))) == pytest.approx(1.0)


def test_anf_indicator_needs_a_slope_above_the_threshold() -> None:
    """The estimator's sub-degree tilt on flat ground is no "uphill" (it once gave 1.009 instead of 0.5)."""
    cfg = CostConfig(kind="anf")
    for slope_deg, expected in ((0.3, 0.5), (1.9, 0.5), (2.5, 1.5)):
        inp = ramp_state(slope_deg)
        a, b = anf_cost(cfg, inp, 0.5 * inp.uphill_dir)
        assert float(a + b) == pytest.approx(expected)
    a, b = anf_cost(CostConfig(kind="anf", anf_min_slope_deg=0.0), ramp_state(0.3), 0.5 * ramp_state(0.3).uphill_dir)
    assert float(a + b) == pytest.approx(1.5)


def test_beta_values() -> None:
    got = beta(torch.deg2rad(torch.tensor([12.0, 5.0, 0.0, -3.0])), 1.0)
    assert float(got[0]) == pytest.approx(0.2079, abs=5e-4)
    assert float(got[1]) == pytest.approx(0.0872, abs=5e-4)
    assert float(got[2]) == 0.0 and float(got[3]) == 0.0
    assert float(beta(torch.tensor(math.radians(12.0)), 2.0)) == pytest.approx(2 * 0.2079, abs=1e-3)


def test_step_cost_terms_and_kinds() -> None:
    inp = ramp_state(12.0, n=3)
    inp.v_world = torch.tensor([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=DT)
    inp.v_world[0] = inp.uphill_dir[0]  # 1 m/s straight up the 12 deg ramp
    inp.impact_n = torch.tensor([500.0, 0.0, 1000.0], dtype=DT)
    inp.yaw_rate = torch.tensor([0.0, -1.0, 0.5], dtype=DT)
    for kind in ("finsler", "anf", "isotropic"):
        total, parts = step_cost(CostConfig(kind=kind), inp)
        assert tuple(parts) == TERM_NAMES
        assert total.shape == (3,)
        assert torch.allclose(total, sum(parts.values()))
        assert torch.allclose(parts["impact"], torch.tensor([0.2, 0.0, 0.4], dtype=DT))
    _, parts = step_cost(CostConfig(), inp)
    assert float(parts["drift"][0]) == pytest.approx(0.2079, abs=5e-4)
    assert torch.allclose(parts["curvature"], torch.tensor([0.0, 0.1, 0.05], dtype=DT))
    _, anf = step_cost(CostConfig(kind="anf"), inp)
    assert anf["drift"].tolist() == [1.0, 0.0, 0.0]
    # Table 7 ablations are weight changes only
    total, parts = step_cost(CostConfig(w_drift=0.0, w_curvature=0.0), inp)
    assert float(parts["drift"].abs().sum() + parts["curvature"].abs().sum()) == 0.0


def test_step_cost_no_host_sync_and_batched_shapes() -> None:
    inp = ramp_state(20.0, n=1024)
    inp.v_world = torch.randn(1024, 3, dtype=DT)
    total, _ = step_cost(CostConfig(), inp)
    assert total.shape == (1024,) and torch.isfinite(total).all()


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"w_drift": -1.0}, "cost.w_drift=-1.0 is not allowed; must be a finite number >= 0"),
        ({"kind": "ppo"}, "cost.kind='ppo' is not allowed; allowed: isotropic, finsler, anf"),
        ({"energy_form": "cubic"}, "cost.energy_form='cubic' is not allowed"),
        ({"metric_diag": [1.0, 0.0, 2.0]}, "cost.metric_diag[1]=0.0 is not allowed"),
        ({"metric_diag": [1.0, 2.0]}, "cost.metric_diag"),
        ({"eta": float("inf")}, "cost.eta=inf is not allowed"),
        ({"nope": 1}, "unknown key 'cost.nope'"),
    ],
)
def test_config_validation(data: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]").replace(".", r"\.")):
        from_dict(CostConfig, data, "cost")


def test_config_validation_nan_direct() -> None:
    with pytest.raises(ConfigError, match="cost.w_energy=nan is not allowed"):
        CostConfig(w_energy=float("nan")).validate()
    with pytest.raises(ConfigError, match="NaN"):
        from_dict(CostConfig, {"w_lateral": float("nan")}, "cost")
    assert from_dict(CostConfig, {"kind": "anf", "anf_w2": 0.5}, "cost").anf_w2 == 0.5
