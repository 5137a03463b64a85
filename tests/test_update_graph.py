"""algo.update_graph: rsl-rl's PPO update with every step on the device (graphed on CUDA) gives rsl-rl's numbers."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import pytest
import torch
from host_traffic import HostTraffic
from rl_fake_env import PointGoalEnv, single_torch_thread  # noqa: F401 (autouse fixture)
from rsl_rl.runners import OnPolicyRunner

from legged_firl.errors import ConfigError
from legged_firl.rl.presets import make_train_cfg


def _runner(overrides: dict, algo: str = "ppo", seed: int = 0) -> OnPolicyRunner:
    torch.manual_seed(seed)
    env = PointGoalEnv(num_envs=16, max_episode_length=6, seed=seed)
    cfg = make_train_cfg(algo, {"hidden_dims": [16, 16], **overrides}, num_steps_per_env=8)
    with contextlib.redirect_stdout(io.StringIO()):
        return OnPolicyRunner(env, cfg, log_dir=None)


def _learn(runner: OnPolicyRunner, iterations: int) -> None:
    with contextlib.redirect_stdout(io.StringIO()):
        runner.learn(iterations)


def _learn_reseeded(runner: OnPolicyRunner, iterations: int) -> None:
    """``iterations`` iterations, planned as the whole run, the global stream reseeded before each after the
    first: rsl-rl's forward in its update samples actions it never uses, the device update does not, so without
    the reseed the next rollout of the two would draw other random numbers."""
    if hasattr(runner.alg, "plan_iterations"):
        runner.alg.plan_iterations(iterations)  # the KL anneal and soft-risk α move between these updates
    for it in range(iterations):
        if it:
            torch.manual_seed(it)
        _learn(runner, 1)


def _eager_and_graphed(settings: dict, algo: str, iterations: int = 2) -> tuple[OnPolicyRunner, OnPolicyRunner]:
    """Rollouts and updates, eager and with the update graph, from one seed (built, then learnt, one at a time:
    the runner is seeded when built); asserts that their parameters and rates agree after them."""
    eager = _runner(settings, algo)
    _learn_reseeded(eager, iterations)
    graphed = _runner({**settings, "update_graph": True}, algo)
    _learn_reseeded(graphed, iterations)
    for name in ("actor", "critic"):
        for (key, a), b in zip(getattr(eager.alg, name).named_parameters(), getattr(graphed.alg, name).parameters()):
            assert torch.allclose(a, b, rtol=1e-4, atol=1e-6), f"{name}.{key}"
    assert graphed.alg.learning_rate == pytest.approx(eager.alg.learning_rate, rel=1e-5)
    return eager, graphed


@pytest.mark.parametrize(
    ("algo", "desired_kl"), [("ppo", None), ("ppo", 0.01), ("ppo", 1e-7), ("riemannian_ppo", 0.01)]
)
def test_the_device_update_gives_rsl_rls_numbers(algo: str, desired_kl: float | None) -> None:
    """Two rollouts and updates from one seed (20 mini-batch steps each): parameters and rate as rsl-rl's (None:
    the fixed rate; else rsl-rl's adaptive schedule; 1e-7: every step's KL is above twice it, so the rate shrinks
    to its floor)."""
    schedule = {} if desired_kl is None else {"schedule": "adaptive", "desired_kl": desired_kl}
    eager, _ = _eager_and_graphed(schedule, algo)
    if desired_kl is None:
        assert eager.alg.learning_rate == pytest.approx(3e-4)
    elif desired_kl < 1e-3:
        assert eager.alg.learning_rate == pytest.approx(1e-5)  # every step's KL was above 2x: the floor
    else:
        assert eager.alg.learning_rate != pytest.approx(3e-4)  # the rule moved it
    with pytest.raises(AssertionError):  # the comparison can fail: another seed's run is not the same
        other = _runner({**schedule, "update_graph": True}, algo, seed=1)
        _learn_reseeded(other, 2)
        assert all(
            torch.allclose(a, b, rtol=1e-4, atol=1e-6)
            for a, b in zip(eager.alg.actor.parameters(), other.alg.actor.parameters())
        )


STEPWISE = [
    ("firl", {}),
    ("firl", {"cvar_estimator": "rockafellar_uryasev"}),
    ("firl", {"schedule": "adaptive", "desired_kl": 1e-7}),
    ("qr_ac", {}),
    ("cvar_ppo", {}),
]


@pytest.mark.parametrize(("algo", "overrides"), STEPWISE, ids=[f"{a}-{sorted(o)}" for a, o in STEPWISE])
def test_the_device_update_gives_the_stepwise_algorithms_numbers(algo: str, overrides: dict) -> None:
    """Two rollouts, each with one epoch of four mini-batch steps, from one seed: the algorithm's own updates,
    with the KL coefficient and soft-risk α moved between them. (One epoch: ``StepwisePPO`` draws each epoch's
    permutation after the previous epoch's unused action samples.)"""
    eager, graphed = _eager_and_graphed({"num_learning_epochs": 1, **overrides}, algo)
    assert graphed.alg.env_steps == eager.alg.env_steps > 0
    _learn(graphed, 2)  # more updates: the per-update state (KL coefficient, soft-risk α) moves on
    assert all(torch.isfinite(p).all() for p in graphed.alg.actor.parameters())


def _mean_action_return(runner: OnPolicyRunner, steps: int = 40) -> float:
    """Summed reward of the mean actions over ``steps`` steps of a fresh env (its own seed)."""
    env = PointGoalEnv(num_envs=64, max_episode_length=6, seed=7)
    obs, total = env.get_observations(), 0.0
    policy = runner.get_inference_policy()
    for _ in range(steps):
        with torch.inference_mode():
            obs, rewards, _, _ = env.step(policy(obs))
        total += float(rewards.sum())
    return total / 64


def test_the_device_update_keeps_training() -> None:
    """Over 40 updates (their rollouts drawn from another random stream than rsl-rl's) the device update
    learns the point walk as rsl-rl's does: the mean action's return rises well above the untrained one."""
    untrained = _mean_action_return(_runner({}))
    learned = {}
    for graphed in (False, True):
        runner = _runner({"update_graph": graphed})
        _learn(runner, 40)
        learned[graphed] = _mean_action_return(runner)
    assert learned[False] > untrained + 1.0, (untrained, learned)  # the bar is one rsl-rl's update clears
    assert learned[True] > untrained + 1.0 and learned[True] > 0.8 * learned[False], (untrained, learned)


@pytest.mark.parametrize(("algo", "overrides"), [("ppo", {"schedule": "adaptive"}), ("firl", {}), ("cvar_ppo", {})])
def test_the_device_step_reads_nothing_back_and_draws_nothing(algo: str, overrides: dict) -> None:
    """What a CUDA capture refuses, found on the CPU: a read-back (``.item()``, a boolean mask), host data made into
    a tensor, or a random draw (the eager forward's action sample was one) inside the mini-batch step."""
    runner = _runner({**overrides, "update_graph": True}, algo)
    _learn(runner, 1)  # builds the static buffers; the storage keeps the rollout's data
    alg, draws = runner.alg, HostTraffic()
    with draws:
        alg.optimizer.zero_grad(set_to_none=True)
        alg._step(alg._static)
    # Adam on the CPU reads its tensor rate back (``capturable``, which does not, is CUDA only)
    hits = {key: n for key, n in draws.hits.items() if "self.optimizer.step()" not in key[1]}
    assert not hits, hits
    assert not draws.random, draws.random


def test_the_normaliser_statistics_stay_where_the_graph_reads_them() -> None:
    runner = _runner({"update_graph": True})
    _learn(runner, 1)
    kept = runner.alg._static.buffers["actor.obs_normalizer._std"]
    before = kept.clone()
    _learn(runner, 1)
    normalizer = runner.alg.actor.obs_normalizer
    assert normalizer._std is kept  # rsl-rl rebinds _std = sqrt(_var); the update copies it back in place
    assert torch.equal(kept, torch.sqrt(normalizer._var)) and not torch.equal(kept, before)


def test_checkpoints_cross_between_device_and_eager_updates(tmp_path: Path) -> None:
    graphed = _runner({"update_graph": True, "schedule": "adaptive", "desired_kl": 1e-7})
    _learn(graphed, 1)
    graphed.save(str(tmp_path / "graphed.pt"))
    eager = _runner({})
    eager.load(str(tmp_path / "graphed.pt"))
    assert isinstance(eager.alg.optimizer.param_groups[0]["lr"], float)
    _learn(eager, 1)  # an eager run resumes a device-update checkpoint
    again = _runner({"update_graph": True, "schedule": "adaptive"})
    again.load(str(tmp_path / "graphed.pt"))
    rate = again.alg.optimizer.param_groups[0]["lr"]
    assert isinstance(rate, torch.Tensor) and float(rate) == pytest.approx(1e-5)  # the loaded rate, on the device
    assert again.alg.learning_rate == pytest.approx(1e-5)
    _learn(again, 1)


def test_the_update_graph_refuses_what_it_cannot_run() -> None:
    with pytest.raises(ConfigError, match=r"algo.update_graph=true is not allowed for qrl; allowed for: .*firl"):
        make_train_cfg("qrl", {"update_graph": True})
    with pytest.raises(ConfigError, match=r"algo.update_graph=true is not allowed with algo.compile_mode='default'"):
        make_train_cfg("ppo", {"update_graph": True, "compile_mode": "default"})
    with pytest.raises(ConfigError, match=r"algo.update_graph: expected true or false, got 'yes'"):
        make_train_cfg("ppo", {"update_graph": "yes"})
    assert "update_graph" not in make_train_cfg("qrl")["algorithm"]  # a class without it never sees the key


@pytest.mark.parametrize(
    ("overrides", "moves"),
    [
        ({}, False),
        ({"cvar_estimator": "rockafellar_uryasev"}, True),
        ({"cvar_estimator": "rockafellar_uryasev", "alpha_range": [0.1, 1.0]}, False),
    ],
)
def test_the_stepwise_graph_is_recaptured_only_where_its_loss_reads_a_moved_number(overrides: dict, moves: bool):
    """On CUDA the captured step holds the Python numbers it read: the key of those numbers follows the soft-risk
    α exactly where the loss reads α as a number (Rockafellar–Uryasev without α among the critic's inputs); the
    quantile loss reads none, so its graph is captured once."""
    runner = _runner({"update_graph": True, "num_learning_epochs": 1, **overrides}, "firl")
    runner.alg.plan_iterations(4)
    keys, alphas = [], []
    for _ in range(3):
        keys.append(runner.alg._step_key())
        alphas.append(runner.alg.current_alpha)
        _learn(runner, 1)
    assert len(set(alphas)) == 3, alphas  # the premise: α moved before every update
    assert len(set(keys)) == 3 if moves else keys == [(), (), ()], keys
