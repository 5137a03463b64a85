"""Quantile Huber loss, distributional targets on a hand-built rollout, KL schedule, α = 1 reduction."""

from __future__ import annotations

import contextlib
import io

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from rl_fake_env import PointGoalEnv, single_torch_thread  # noqa: F401 (autouse fixture)
from rsl_rl.algorithms import PPO
from rsl_rl.runners import OnPolicyRunner

from legged_firl.rl import losses
from legged_firl.rl.firl_ac import FiRLAC
from legged_firl.rl.losses import kl_coef, lambda_returns, quantile_huber_loss, quantile_midpoints, quantile_rewards
from legged_firl.rl.presets import make_train_cfg


def test_quantile_midpoints() -> None:
    taus = quantile_midpoints(50)
    assert taus[0].item() == pytest.approx(0.01) and taus[-1].item() == pytest.approx(0.99)
    assert torch.allclose(taus[1:] - taus[:-1], torch.full((49,), 0.02))


def test_quantile_huber_loss_by_hand() -> None:
    pred = torch.tensor([[0.0, 1.0]], requires_grad=True)
    target = torch.tensor([[0.5, 3.0]])
    taus = torch.tensor([0.25, 0.75])
    # u_ij = T_j − θ_i; θ0: (0.5, 3) → 0.25·(0.125, 2.5); θ1: (−0.5, 2) → (0.25·0.125, 0.75·1.5)
    expected = (0.25 * 0.125 + 0.25 * 2.5) / 2 + (0.25 * 0.125 + 0.75 * 1.5) / 2
    loss = quantile_huber_loss(pred, target, taus, kappa=1.0)
    assert loss.item() == pytest.approx(expected)
    loss.backward()
    assert pred.grad is not None and torch.all(pred.grad < 0)  # both atoms pushed up toward the targets


def autograd_quantile_huber(
    quantiles: torch.Tensor, targets: torch.Tensor, taus: torch.Tensor, kappa: float
) -> torch.Tensor:
    """The loss written pair by pair from its definition, differentiated by autograd (the reference)."""
    u = targets[:, None, :] - quantiles[:, :, None]  # [B, K, K']
    huber = torch.where(u.abs() <= kappa, 0.5 * u**2, kappa * (u.abs() - 0.5 * kappa))
    weight = (taus[None, :, None] - (u < 0).to(u.dtype)).abs()
    return (weight * huber / kappa).mean(dim=2).sum(dim=1).mean()


@settings(max_examples=40, deadline=None)
@given(
    rows=st.integers(1, 40),
    atoms=st.integers(1, 12),
    targets=st.integers(1, 12),
    kappa=st.sampled_from([0.01, 0.03, 0.3, 1.0, 5.0]),
    chunk_elements=st.sampled_from([1, 7, 100, 2**19]),
    seed=st.integers(0, 2**16),
)
def test_quantile_huber_loss_and_gradient_match_autograd_of_the_definition(
    rows: int, atoms: int, targets: int, kappa: float, chunk_elements: int, seed: int
) -> None:
    """The fused loss (analytic gradient, pairs formed in row chunks) equals the definition's loss and
    autograd gradient, for any chunking; the targets get no gradient."""
    gen = torch.Generator().manual_seed(seed)
    theta = (torch.randn(rows, atoms, generator=gen, dtype=torch.float64) * 2).requires_grad_()
    target = torch.randn(rows, targets, generator=gen, dtype=torch.float64).requires_grad_()
    taus = torch.rand(atoms, generator=gen, dtype=torch.float64)
    expected = autograd_quantile_huber(theta, target.detach(), taus, kappa)
    (expected_grad,) = torch.autograd.grad(expected, theta)
    saved = losses.QUANTILE_LOSS_CHUNK_ELEMENTS
    losses.QUANTILE_LOSS_CHUNK_ELEMENTS = chunk_elements
    try:
        loss = quantile_huber_loss(theta, target, taus, kappa)
    finally:
        losses.QUANTILE_LOSS_CHUNK_ELEMENTS = saved
    (3.0 * loss).backward()
    torch.testing.assert_close(loss.detach(), expected.detach(), rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(theta.grad, 3.0 * expected_grad, rtol=1e-10, atol=1e-12)
    assert target.grad is None


def test_quantile_huber_minimiser_is_the_quantile() -> None:
    gen = torch.Generator().manual_seed(0)
    samples = torch.randn(1, 4000, generator=gen)
    taus = torch.tensor([0.1, 0.5, 0.9])
    theta = torch.zeros(1, 3, requires_grad=True)
    opt = torch.optim.Adam([theta], lr=0.05)
    for _ in range(400):
        opt.zero_grad()
        quantile_huber_loss(theta, samples, taus, kappa=0.01).backward()
        opt.step()
    assert torch.allclose(theta.detach()[0], torch.tensor([-1.2816, 0.0, 1.2816]), atol=0.08)


# Hand-built 3-step rollout, one env, K = 2 atoms, γ = 0.5; a time-out at step 1.
GAMMA = 0.5
ATOMS = torch.tensor([[[0.0, 2.0]], [[1.0, 3.0]], [[4.0, 6.0]]])  # [T=3, N=1, K=2] z(x_t)
LAST_ATOMS = torch.tensor([[10.0, 20.0]])  # [N, K] z(x_3)
VALUES = torch.tensor([[[0.0]], [[1.0]], [[4.0]]])  # V_α(x_t) at α = 0.5: the lower atom
RAW_REWARDS = torch.tensor([[[1.0]], [[2.0]], [[3.0]]])
DONES = torch.tensor([[[0]], [[1]], [[0]]], dtype=torch.uint8)
TIME_OUTS = torch.tensor([[[0.0]], [[1.0]], [[0.0]]])
STORED_REWARDS = RAW_REWARDS + GAMMA * TIME_OUTS * VALUES  # what rsl-rl's process_env_step stores


def _targets(lam: float) -> torch.Tensor:
    rewards = quantile_rewards(STORED_REWARDS, VALUES, ATOMS, TIME_OUTS, GAMMA)
    next_atoms = torch.cat([ATOMS[1:], LAST_ATOMS[None]])
    return lambda_returns(rewards, next_atoms, DONES, GAMMA, lam)


def test_one_step_distributional_targets_by_hand() -> None:
    expected = torch.tensor([[[1.5, 2.5]], [[2.5, 3.5]], [[8.0, 13.0]]])
    # t0: 1 + 0.5·z(x1); t1 (time-out): 2 + 0.5·z(x1) — the current state's atoms; t2: 3 + 0.5·z(x3)
    assert torch.allclose(_targets(0.0), expected)


def test_lambda_one_targets_by_hand() -> None:
    expected = torch.tensor([[[2.25, 2.75]], [[2.5, 3.5]], [[8.0, 13.0]]])
    assert torch.allclose(_targets(1.0), expected)


def test_scalar_lambda_returns_match_rsl_rl_gae() -> None:
    next_values = torch.cat([VALUES[1:], torch.tensor([[[10.0]]])])
    returns = lambda_returns(STORED_REWARDS, next_values, DONES, GAMMA, 0.95)
    # rsl-rl's recursion written out for this rollout
    adv, expected = 0.0, torch.zeros_like(VALUES)
    for t in reversed(range(3)):
        not_done = 1.0 - DONES[t].float()
        delta = STORED_REWARDS[t] + not_done * GAMMA * next_values[t] - VALUES[t]
        adv = delta + not_done * GAMMA * 0.95 * adv
        expected[t] = adv + VALUES[t]
    assert torch.allclose(returns, expected)


def test_kl_schedule_values() -> None:
    assert kl_coef(0, 0.1, 3e5) == pytest.approx(0.1)
    assert kl_coef(1.5e5, 0.1, 3e5) == pytest.approx(0.05)
    assert kl_coef(3e5, 0.1, 3e5) == 0.0
    assert kl_coef(6e5, 0.1, 3e5) == 0.0


def _rollout(runner: OnPolicyRunner) -> object:
    obs = runner.env.get_observations()
    with torch.inference_mode():
        for _ in range(runner.cfg["num_steps_per_env"]):
            actions = runner.alg.act(obs)
            obs, rewards, dones, extras = runner.env.step(actions)
            runner.alg.process_env_step(obs, rewards, dones, extras)
    return obs


def test_alpha_one_firl_targets_are_risk_neutral() -> None:
    env = PointGoalEnv(num_envs=6, max_episode_length=4, seed=3)
    # The one-step atom targets (λ = 0) are checked in closed form below; TD(λ) ones by hand above.
    cfg = make_train_cfg("firl", {"alpha": 1.0, "hidden_dims": [16], "critic_lambda": 0.0}, num_steps_per_env=5)
    with contextlib.redirect_stdout(io.StringIO()):
        runner = OnPolicyRunner(env, cfg, log_dir=None)
    alg: FiRLAC = runner.alg  # type: ignore[assignment]
    obs = _rollout(runner)
    st = alg.storage
    with torch.inference_mode():
        alg.compute_returns(obs)
        firl_returns, firl_adv = st.returns.clone(), st.advantages.clone()
        targets = alg._rollout_extras()["target_quantiles"].clone()
        atoms = alg.critic.quantiles(st.observations.flatten(0, 1)).reshape(5, 6, -1)  # [T, N, K]
        last_atoms = alg.critic.quantiles(obs)
        # α = 1: the critic's value is the mean of its atoms, the risk-neutral value.
        assert torch.allclose(st.values, atoms.mean(dim=-1, keepdim=True), atol=1e-5)
        PPO.compute_returns(alg, obs)  # rsl-rl's own GAE on the same values
    assert torch.allclose(firl_returns, st.returns, atol=1e-5)
    assert torch.allclose(firl_adv, st.advantages, atol=1e-4)
    assert st.dones.any() and alg._time_outs.any()  # the rollout exercised both kinds of ends
    next_atoms = torch.cat([atoms[1:], last_atoms[None]])
    not_done = 1.0 - st.dones.float()
    raw = st.rewards - alg.gamma * alg._time_outs * st.values
    expected = raw + alg.gamma * not_done * next_atoms + alg.gamma * alg._time_outs * atoms
    assert torch.allclose(targets, expected, atol=1e-5)


def test_small_kappa_removes_the_tail_bias_of_the_quantile_huber_loss() -> None:
    """κ = 1 pulls the lowest atom of N(0, 3²) toward the mean; the default κ does not (kappa_bias's table,
    here with 10 atoms and a short fit so it runs in seconds)."""
    from legged_firl.rl.kappa_bias import DEFAULT_HUBER_KAPPA, SIGMA, fit_atoms

    wide = fit_atoms(1.0, num_quantiles=10, steps=600, batch=512)[0].item()  # τ_1 = 0.05
    narrow = fit_atoms(DEFAULT_HUBER_KAPPA, num_quantiles=10, steps=600, batch=512)[0].item()
    truth_05 = SIGMA * torch.distributions.Normal(0.0, 1.0).icdf(torch.tensor(0.05)).item()  # -4.935
    assert wide - truth_05 > 0.2
    assert abs(narrow - truth_05) < 0.1
