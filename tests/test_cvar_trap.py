"""The CVaR trap ("blindness to success", Greenberg et al., "Efficient Risk-Averse Reinforcement
Learning", NeurIPS 2022): the soft risk schedule is what gets FiRL out of it.

:class:`~rl_fake_env.GoalOrStayEnv`: climbing to the goal returns 9.65 with certainty (the CVaR-optimal
policy), staying put 0, and the initial policy (zero mean, the presets' std 0.5) arrives in fewer than
α = 0.1 of its episodes, so its worst 10 % are climbs that did not arrive and the plain CVaR_0.1
gradient teaches it to stay. FiRL is trained from its preset with :class:`~legged_firl.rl.runner.FirlRunner`
(which tells the algorithm the run's length, as train.py does): with its defaults (soft risk over
80 % of the run, TD(0.95) atom targets) it must arrive in ≥ 90 % of evaluation episodes; without the
soft risk schedule and with the old one-step targets (the control) it must not arrive at all, which is
what shows the MDP is a trap. 64 envs × 24 steps, 40 iterations, [16, 16] networks and 20 atoms (for
speed). The actor's output layer starts at zero so that the premise (arrival < α) holds for every
seed rather than by the luck of the initialisation.
"""

from __future__ import annotations

import contextlib
import io

import pytest
import torch
from rl_fake_env import GoalOrStayEnv, single_torch_thread  # noqa: F401 (autouse fixture)

from legged_firl.rl.cvar import DEFAULT_ALPHA
from legged_firl.rl.presets import make_train_cfg
from legged_firl.rl.runner import FirlRunner

ITERATIONS = 40
SMALL = {"hidden_dims": [16, 16], "num_quantiles": 20}
OLD_DEFAULTS = {"soft_risk_fraction": 0.0, "critic_lambda": 0.0}


def _zero_mean_runner(overrides: dict, seed: int) -> FirlRunner:
    """FiRL's runner on the trap env, its policy's mean output set to 0 everywhere."""
    torch.manual_seed(seed)
    cfg = make_train_cfg("firl", {**SMALL, **overrides}, num_steps_per_env=24)
    with contextlib.redirect_stdout(io.StringIO()):
        runner = FirlRunner(GoalOrStayEnv(num_envs=64), cfg, log_dir=None)
    output_layer = [m for m in runner.alg.actor.mlp.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        output_layer.weight.zero_()
        output_layer.bias.zero_()
    return runner


def _arrival(runner: FirlRunner, stochastic: bool, episodes: int = 200) -> float:
    actor = runner.alg.actor
    return GoalOrStayEnv(num_envs=episodes).arrival_share(lambda obs: actor(obs, stochastic_output=stochastic))


@pytest.fixture(scope="module")
def trained() -> dict[str, float]:
    """Deterministic arrival share after training, with the defaults and with the control settings."""
    shares = {}
    for name, overrides in (("defaults", {}), ("control", OLD_DEFAULTS)):
        runner = _zero_mean_runner(overrides, seed=0)
        with contextlib.redirect_stdout(io.StringIO()):
            runner.learn(ITERATIONS)
        shares[name] = _arrival(runner, stochastic=False)
    return shares


def test_the_initial_policy_arrives_in_fewer_than_alpha_of_its_episodes() -> None:
    share = _arrival(_zero_mean_runner({}, seed=0), stochastic=True, episodes=2000)
    assert 0.02 < share < DEFAULT_ALPHA, share  # rare, but there is something to find


def test_firl_with_its_defaults_escapes_the_trap(trained: dict[str, float]) -> None:
    assert trained["defaults"] >= 0.9, trained


def test_without_soft_risk_firl_stays_put(trained: dict[str, float]) -> None:
    assert trained["control"] <= 0.05, trained
