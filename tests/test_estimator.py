"""Terrain-normal estimator against a known ramp plane: scripted trotting, noise, airborne hold, reset."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from legged_firl.errors import ConfigError, InputError
from legged_firl.estimation import TerrainNormalEstimator, angular_error_deg, uphill_and_slope
from legged_firl.estimation.geometry import smallest_eigenpair_sym3

SLOPE_DEG = 15.0
OFFSETS = torch.tensor([[0.35, 0.2], [0.35, -0.2], [-0.35, 0.2], [-0.35, -0.2]])  # [F, 2] base-frame feet (LF RF LH RH)
PAIRS = torch.tensor([[True, False, False, True], [False, True, True, False]])  # trot diagonals


class Ramp:
    """The plane z = tan(theta) * (x cos(phi) + y sin(phi)) for one uphill azimuth phi per world."""

    def __init__(self, azimuth_rad: torch.Tensor, slope_deg: float = SLOPE_DEG) -> None:
        self.az, self.th = azimuth_rad, math.radians(slope_deg)
        c, s, st, ct = torch.cos(azimuth_rad), torch.sin(azimuth_rad), math.sin(self.th), math.cos(self.th)
        self.normal = torch.stack([-c * st, -s * st, torch.full_like(c, ct)], dim=-1)  # [N, 3]
        self.uphill = torch.stack([c * ct, s * ct, torch.full_like(c, st)], dim=-1)  # [N, 3]

    def height(self, xy: torch.Tensor) -> torch.Tensor:  # xy [N, F, 2] -> [N, F]
        along = xy[..., 0] * torch.cos(self.az)[:, None] + xy[..., 1] * torch.sin(self.az)[:, None]
        return math.tan(self.th) * along


def trot(ramp: Ramp, heading: torch.Tensor, steps: int, noise_m: float, seed: int = 0):
    """Yield (measured foot positions [N, F, 3], contact [N, F]) of a 0.5 m/s trot, 0.5 s period, dt 0.02 s."""
    gen = torch.Generator().manual_seed(seed)
    n = heading.shape[0]
    rot = torch.stack(
        [
            torch.stack([torch.cos(heading), -torch.sin(heading)], -1),
            torch.stack([torch.sin(heading), torch.cos(heading)], -1),
        ],
        -2,
    )  # [N, 2, 2]
    fwd = torch.stack([torch.cos(heading), torch.sin(heading)], -1)  # [N, 2]
    start = torch.rand(n, 2, generator=gen) * 4.0 - 2.0  # [N, 2]
    dt, half_period, speed = 0.02, 12, 0.5
    planted = torch.zeros(n, 4, 2)
    for t in range(steps):
        base = start + fwd * speed * dt * t  # [N, 2]
        phase = (t // half_period) % 2
        contact = PAIRS[phase].expand(n, 4).clone()
        if t % half_period == 0:  # touchdown of the new stance pair, a quarter stride ahead
            target = base[:, None, :] + torch.einsum("nij,fj->nfi", rot, OFFSETS) + fwd[:, None, :] * 0.075
            planted = torch.where(contact[..., None], target, planted)
        swing_xy = base[:, None, :] + torch.einsum("nij,fj->nfi", rot, OFFSETS)
        xy = torch.where(contact[..., None], planted, swing_xy)
        z = ramp.height(xy) + torch.where(contact, 0.0, 0.08)
        pos = torch.cat([xy, z[..., None]], dim=-1)
        yield pos + noise_m * torch.randn(pos.shape, generator=gen), contact


def run_trot(
    noise_m: float, steps: int = 150, n: int = 32, **kw: float
) -> tuple[TerrainNormalEstimator, Ramp, list[torch.Tensor]]:
    gen = torch.Generator().manual_seed(1)
    ramp = Ramp(torch.rand(n, generator=gen) * 2 * math.pi)
    heading = torch.rand(n, generator=gen) * 2 * math.pi
    est = TerrainNormalEstimator(n, 4, "cpu", **kw)
    errors = []
    for pos, contact in trot(ramp, heading, steps, noise_m):
        out = est.update(pos, contact)
        errors.append(angular_error_deg(out.normal, ramp.normal))
    return est, ramp, errors


def test_noiseless_trot_on_15deg_ramp_below_1deg() -> None:
    _, ramp, errors = run_trot(0.0)
    settled = torch.stack(errors[50:])  # after two gait cycles
    assert float(settled.max()) < 1.0
    assert float(errors[0].min()) > 10.0  # the first stance pair alone cannot give a plane: still flat


def test_noisy_trot_on_15deg_ramp_below_3deg() -> None:
    _, _, errors = run_trot(0.01)
    settled = torch.stack(errors[50:])
    assert float(settled.quantile(0.99)) < 3.0
    assert float(settled.mean()) < 1.5


def test_uphill_direction_slope_and_beta() -> None:
    est, ramp, _ = run_trot(0.0)
    uphill, slope = uphill_and_slope(est.normal)
    assert float(angular_error_deg(uphill, ramp.uphill).max()) < 1.0
    assert torch.allclose(torch.rad2deg(slope), torch.full_like(slope, SLOPE_DEG), atol=1.0)
    out = est.update(torch.zeros(32, 4, 3), torch.zeros(32, 4, dtype=torch.bool))
    assert torch.allclose(out.beta, torch.full_like(out.beta, math.sin(math.radians(SLOPE_DEG))), atol=0.02)


def test_airborne_holds_the_estimate() -> None:
    est, _, _ = run_trot(0.0)
    before = est.normal.clone()
    for _ in range(10):  # flight phase: feet anywhere, no contact
        out = est.update(torch.randn(32, 4, 3), torch.zeros(32, 4, dtype=torch.bool))
    assert torch.equal(out.normal, before)


def test_reset_clears_only_masked_worlds() -> None:
    est, ramp, _ = run_trot(0.0)
    before = est.normal.clone()
    mask = torch.zeros(32, dtype=torch.bool)
    mask[:5] = True
    est.reset(mask)
    assert torch.equal(est.normal[:5], torch.tensor([[0.0, 0.0, 1.0]]).expand(5, 3))
    assert torch.equal(est.normal[5:], before[5:])
    # the reset worlds need fresh footholds: a single stance pair is too few
    pos = torch.zeros(32, 4, 3)
    contact = torch.tensor([[True, False, False, True]]).expand(32, 4)
    out = est.update(pos, contact)
    assert torch.equal(out.normal[:5], torch.tensor([[0.0, 0.0, 1.0]]).expand(5, 3))


def test_collinear_footholds_hold_previous_estimate() -> None:
    est = TerrainNormalEstimator(2, 4, "cpu")
    th = math.radians(SLOPE_DEG)
    for step in range(12):  # all feet touch down on one line up the ramp (e.g. a beam): plane undefined
        x = torch.tensor([0.0, 0.3, 0.6, 0.9]) + 0.1 * step
        pos = torch.stack([x, torch.zeros(4), math.tan(th) * x], dim=-1).expand(2, 4, 3).clone()
        contact = torch.full((2, 4), step % 2 == 0)
        out = est.update(pos, contact)
        assert torch.isfinite(out.normal).all()
    assert torch.equal(out.normal, torch.tensor([[0.0, 0.0, 1.0]]).expand(2, 3))


def test_contact_normal_mode() -> None:
    n = 8
    ramp = Ramp(torch.linspace(0.0, 3.0, n))
    est = TerrainNormalEstimator(n, 4, "cpu", mode="contact_normal", smoothing=0.5)
    gen = torch.Generator().manual_seed(3)
    for step in range(30):
        normals = ramp.normal[:, None, :] + 0.02 * torch.randn(n, 4, 3, generator=gen)
        normals = -normals if step % 3 == 0 else normals  # the simulator's sign convention must not matter
        out = est.update(torch.zeros(n, 4, 3), PAIRS[step % 2].expand(n, 4), normals)
    assert float(angular_error_deg(out.normal, ramp.normal).max()) < 2.0
    with pytest.raises(InputError, match="contact_normal"):
        est.update(torch.zeros(n, 4, 3), torch.ones(n, 4, dtype=torch.bool))


def test_bad_arguments() -> None:
    with pytest.raises(ConfigError, match="estimator.mode='lidar' is not allowed; allowed: footholds, contact_normal"):
        TerrainNormalEstimator(4, 4, "cpu", mode="lidar")
    with pytest.raises(ConfigError, match="smoothing"):
        TerrainNormalEstimator(4, 4, "cpu", smoothing=1.0)
    with pytest.raises(InputError, match="expected"):
        TerrainNormalEstimator(4, 4, "cpu").update(torch.zeros(4, 3, 3), torch.zeros(4, 3, dtype=torch.bool))


def test_angular_error_small_angles_exact() -> None:
    a = torch.tensor([[0.0, 0.0, 1.0]])
    b = torch.tensor([[math.sin(1e-4), 0.0, math.cos(1e-4)]])
    assert float(angular_error_deg(a, b)[0]) == pytest.approx(math.degrees(1e-4), rel=1e-3)


@settings(max_examples=200, deadline=None)
@given(
    points=arrays(
        np.float64, (7, 3), elements=st.integers(-10_000, 10_000).map(lambda mm10: mm10 * 1e-4)
    ),  # metres, 0.1 mm grid
    flatten=st.floats(0.0, 1.0),
)
def test_closed_form_eigenpair_matches_eigh(points, flatten):
    """The sync-free solver the estimator uses on CUDA agrees with LAPACK's eigh (CPU) on plane fits."""
    pts = torch.as_tensor(points)
    pts[:, 2] *= flatten  # from a full cloud down to exactly coplanar footholds
    offsets = pts - pts.mean(dim=0)
    cov = (offsets.T @ offsets / len(pts))[None]  # [1, 3, 3]
    evals, vec = smallest_eigenpair_sym3(cov)
    ref_vals, ref_vecs = torch.linalg.eigh(cov)
    scale = float(ref_vals.abs().max()) + 1e-12
    assert torch.allclose(
        evals, ref_vals, atol=1e-7 * scale + 1e-12
    )  # trigonometric roots: ~sqrt(eps) at a double root
    gap = float(ref_vals[0, 1] - ref_vals[0, 0])
    if gap > 1e-3 * scale:  # eigenvector defined only up to the plane when the two smallest coincide
        alignment = (vec[0] @ ref_vecs[0, :, 0]).abs()
        assert alignment > 1.0 - 1e-6
    assert torch.allclose(torch.linalg.vector_norm(vec, dim=-1), torch.ones(1, dtype=vec.dtype))
    assert torch.allclose(cov[0] @ vec[0], evals[0, 0] * vec[0], atol=1e-7 * scale + 1e-12)


def _ramp_after_flat_touchdowns(est: TerrainNormalEstimator, ramp_touchdowns: int) -> torch.Tensor:
    """Trot-like touchdowns: 8 on flat ground, then ``ramp_touchdowns`` on a 15° ramp (one foot each)."""
    slope = math.tan(math.radians(SLOPE_DEG))
    feet = torch.tensor([[0.4, 0.15], [0.4, -0.15], [-0.4, 0.15], [-0.4, -0.15]])  # [F, 2]
    order = [0, 3, 1, 2]  # a trot's diagonal pairs, one touchdown per update
    out = None
    for k in range(8 + ramp_touchdowns):
        foot = order[k % 4]
        xy = feet.clone()
        xy[:, 0] += 0.1 * (k // 4) + (1.5 if k >= 8 else 0.0)  # onto the ramp, which starts at x = 1.0
        z = torch.where(xy[:, 0] > 1.0, (xy[:, 0] - 1.0) * slope, torch.zeros(4))
        pos = torch.cat([xy, z[:, None]], dim=1)[None]  # [1, F, 3]
        contact = torch.zeros(1, 4, dtype=torch.bool)
        contact[0, foot] = True
        est.update(pos, torch.zeros(1, 4, dtype=torch.bool))  # lift-off, so the next contact is a touchdown
        out = est.update(pos, contact)
    assert out is not None
    return out.normal


def test_kink_switches_to_the_recent_footholds() -> None:
    """Onto a ramp from flat ground: after four ramp touchdowns the stored footholds straddle the
    kink; the recent fit has the ramp's normal and replaces the flat estimate unfiltered (default
    smoothing 0.5), while a single fit over all eight lags between the planes even unsmoothed."""
    ramp_normal = torch.tensor([[-math.sin(math.radians(SLOPE_DEG)), 0.0, math.cos(math.radians(SLOPE_DEG))]])
    adaptive = _ramp_after_flat_touchdowns(TerrainNormalEstimator(1, 4, "cpu"), 4)
    single = _ramp_after_flat_touchdowns(TerrainNormalEstimator(1, 4, "cpu", smoothing=0.0, plane_tol_m=1.0), 4)
    assert float(angular_error_deg(adaptive, ramp_normal)) < 0.1
    assert float(angular_error_deg(single, ramp_normal)) > 3.0


def test_recent_and_plane_tolerance_are_checked() -> None:
    with pytest.raises(ConfigError, match="estimator.recent=9"):
        TerrainNormalEstimator(4, 4, "cpu", recent=9)
    with pytest.raises(ConfigError, match="estimator.plane_tol_m=0"):
        TerrainNormalEstimator(4, 4, "cpu", plane_tol_m=0)
