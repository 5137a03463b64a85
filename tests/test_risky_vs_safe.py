"""Risky vs safe: the algorithms' objectives, tested by the choice they learn.

Each case trains an algorithm from its preset with the real rsl-rl ``OnPolicyRunner`` on
:class:`~rl_fake_env.RiskyChoiceEnv` (risky action: reward 7 ± 4, better in mean; safe: 5, better
in CVaR_0.1) and measures the share of decision states in which the deterministic policy takes
the safe action. The risk sits either in the decision's own transition (``next``) or ``wait_steps``
steps later in the episode (``later``). Tiny networks, 64 envs × 8 steps, 20 iterations, 20 atoms
instead of 50 (for speed; 50 gives the same choices). rsl-rl's bare runner tells the algorithm no
run length, so the soft risk schedule is off and α is the target from the first iteration (the
schedule's own test is tests/test_cvar_trap.py). The README's risky-vs-safe table is this test's
``EXPECTED``.
"""

from __future__ import annotations

import contextlib
import io

import pytest
import torch
from rl_fake_env import PointGoalEnv, RiskyChoiceEnv, single_torch_thread  # noqa: F401 (autouse fixture)
from rsl_rl.runners import OnPolicyRunner

from legged_firl.rl.cvar import cvar_from_quantiles, rockafellar_uryasev
from legged_firl.rl.episode_cvar import EpisodeBudget, episode_cvar_advantages, value_at_risk_from_quantiles
from legged_firl.rl.presets import make_train_cfg

SMALL = {"hidden_dims": [16, 16]}
QUANTILES = {"num_quantiles": 20}
ITERATIONS = 20
SAFE_SHARE_NEEDED = 0.9

# (label, algo, overrides, expected choice) - the expected choice holds in both risk cases.
EXPECTED = [
    ("ppo", "ppo", {}, "risky"),
    ("firl (α = 0.1, episode_cvar)", "firl", QUANTILES, "safe"),
    (
        "firl (α = 0.1, rockafellar_uryasev critic)",
        "firl",
        {**QUANTILES, "cvar_estimator": "rockafellar_uryasev"},
        "safe",
    ),
    ("firl (α = 1)", "firl", {**QUANTILES, "alpha": 1.0}, "risky"),
    ("firl (α = 0.1, distorted_gae)", "firl", {**QUANTILES, "risk_mode": "distorted_gae"}, "risky"),
    ("cvar_ppo (α = 0.1)", "cvar_ppo", {}, "safe"),
    ("qr_ac (α = 0.1)", "qr_ac", QUANTILES, "safe"),
]


def safe_share(algo: str, overrides: dict, risk: str, seed: int = 0) -> float:
    """Train ``algo`` on the risky-choice env and return the share of decision states choosing safe."""
    torch.manual_seed(seed)
    env = RiskyChoiceEnv(risk, num_envs=64, seed=seed)
    cfg = make_train_cfg(algo, {**SMALL, **overrides}, num_steps_per_env=8)
    with contextlib.redirect_stdout(io.StringIO()):
        runner = OnPolicyRunner(env, cfg, log_dir=None)
        runner.learn(ITERATIONS)
    with torch.no_grad():
        actions = runner.alg.actor(env.decision_observations(101))[:, 0]  # [101] deterministic (mean) action
    return (actions <= 0.0).float().mean().item()


@pytest.mark.parametrize("risk", ["next", "later"])
@pytest.mark.parametrize(("label", "algo", "overrides", "expected"), EXPECTED, ids=[e[0] for e in EXPECTED])
def test_choice_between_risky_and_safe(label: str, algo: str, overrides: dict, expected: str, risk: str) -> None:
    share = safe_share(algo, overrides, risk)
    chosen = share if expected == "safe" else 1.0 - share
    assert chosen >= SAFE_SHARE_NEEDED, f"{label}, risk {risk}: {expected} in {chosen:.0%} of states"


def test_alpha_one_episode_cvar_is_gae() -> None:
    """With α = 1 the episode-CVaR advantages are exactly distorted_gae's (= risk-neutral GAE)."""
    advantages = []
    for mode in ("episode_cvar", "distorted_gae"):
        torch.manual_seed(3)
        env = PointGoalEnv(num_envs=16, max_episode_length=6, seed=3)
        cfg = make_train_cfg("firl", {**SMALL, **QUANTILES, "alpha": 1.0, "risk_mode": mode}, num_steps_per_env=8)
        with contextlib.redirect_stdout(io.StringIO()):
            runner = OnPolicyRunner(env, cfg, log_dir=None)
            runner.learn(2)
        advantages.append(runner.alg.storage.advantages.clone())
    torch.testing.assert_close(advantages[0], advantages[1], rtol=1e-4, atol=1e-4)


def test_var_and_ru_reproduce_the_quantile_cvar() -> None:
    """RU at ν = VaR from the atoms is the quantile estimator's CVaR (so ν is its maximiser)."""
    atoms = torch.randn(7, 20).sort(dim=-1).values  # [7, 20]
    for alpha in (0.1, 0.25, 1.0):
        nu = value_at_risk_from_quantiles(atoms, alpha)  # [7]
        torch.testing.assert_close(rockafellar_uryasev(atoms, nu, alpha), cvar_from_quantiles(atoms, alpha))
    per_row = torch.tensor([0.1, 0.5, 1.0, 0.05, 0.3, 0.2, 0.7])
    expected = torch.stack([value_at_risk_from_quantiles(atoms[i : i + 1], float(a))[0] for i, a in enumerate(per_row)])
    torch.testing.assert_close(value_at_risk_from_quantiles(atoms, per_row), expected)


def test_budget_follows_the_episode() -> None:
    """c_0 = ν at an episode start, c_{t+1} = (c_t − r_t)/γ, carried across rollouts, reset after a done."""
    budget = EpisodeBudget(num_envs=1, device="cpu")
    gamma = 0.5
    var = torch.tensor([[10.0], [99.0], [99.0], [20.0]])  # [T, 1]
    rewards = torch.tensor([1.0, 2.0, 3.0, 4.0]).reshape(4, 1, 1)
    dones = torch.tensor([0.0, 0.0, 1.0, 0.0]).reshape(4, 1, 1)
    budgets = budget.roll(var, rewards, dones, gamma)
    torch.testing.assert_close(budgets[:, 0], torch.tensor([10.0, 18.0, 32.0, 20.0]))
    follow = budget.roll(torch.full((1, 1), 99.0), rewards[:1], dones[:1], gamma)
    torch.testing.assert_close(follow[:, 0], torch.tensor([32.0]))  # (20 − 4)/0.5, not the new VaR


def test_shortfall_advantage_prefers_the_safe_outcome() -> None:
    """Same mean, more spread below the budget → lower advantage; above the budget the spread is free."""
    atoms = torch.zeros(1, 2, 4)  # [T, N, K]: a baseline of 0 at the budget
    returns = torch.tensor([[[0.0, 0.0, 0.0, 0.0], [-2.0, -1.0, 1.0, 2.0]]])  # safe row, risky row (both mean 0)
    budgets = torch.zeros(1, 2)
    adv = episode_cvar_advantages(returns, atoms, budgets, risk_neutral=False)[0, :, 0]
    assert adv[0] == 0.0 and adv[1] == pytest.approx(-0.75)
    neutral = episode_cvar_advantages(returns, atoms, budgets, risk_neutral=True)[0, :, 0]
    torch.testing.assert_close(neutral, torch.zeros(2))
