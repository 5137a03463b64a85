"""The rollout as one graph per step (legged_firl.rl.rollout_graph), checked on the CPU: emulated (every step eager,
then held to the rules a replay needs), a training on the real ``flat`` env gives rsl-rl's loop bit for bit, and
what a replay could not repeat is refused with its place. The CUDA capture itself is tested in tests/test_cuda.py."""

from __future__ import annotations

import contextlib
import dataclasses
import io
from pathlib import Path

import pytest
import torch
from rl_fake_env import PointGoalEnv, single_torch_thread  # noqa: F401 (autouse fixture)

from legged_firl.rl.presets import make_train_cfg
from legged_firl.rl.runner import FirlRunner
from legged_firl.sim.step_graph import GraphUnsafe


def _scalars(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
    """Every logged scalar but the timings."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    events.Reload()
    return {
        tag: [(e.step, e.value) for e in events.Scalars(tag)]
        for tag in events.Tags()["scalars"]
        if not tag.startswith("Perf/")
    }


@pytest.mark.parametrize(("algo", "update_graph"), [("ppo", False), ("firl", False), ("ppo", True), ("firl", True)])
def test_an_emulated_rollout_graph_trains_as_rsl_rls_loop_bit_for_bit(
    algo: str, update_graph: bool, tmp_path: Path, monkeypatch
):
    """``flat``, 8 worlds, 3 iterations through ``training.train``: with the rollout graph emulated (the loop this
    module runs, each step checked as a capture checks it) the checkpoint and every logged scalar are rsl-rl's;
    also with ``algo.update_graph`` (the device-side update on the CPU), as on a card the two run together."""
    from legged_firl.training import TrainRequest, plan_training, train

    monkeypatch.setattr(FirlRunner, "export_policy_to_jit", lambda *a, **k: None)
    monkeypatch.setattr(FirlRunner, "export_policy_to_onnx", lambda *a, **k: None)
    checkpoints, scalars = {}, {}
    for graphed in (False, True):
        run_dir = tmp_path / ("graph" if graphed else "eager")
        overrides = ["algo.update_graph=true"] if update_graph else []
        request = TrainRequest(
            task="flat", algo=algo, num_envs=8, seed=3, max_iterations=3, run_dir=str(run_dir), overrides=overrides
        )
        plan = plan_training(request)
        with contextlib.redirect_stdout(io.StringIO()):
            train(dataclasses.replace(plan, rollout_graph=graphed))  # on the CPU: emulated
        checkpoints[graphed] = torch.load(run_dir / "model_2.pt", weights_only=True)
        scalars[graphed] = _scalars(run_dir)
    for key in ("actor_state_dict", "critic_state_dict", "env_state", "rollout_state"):
        a, b = checkpoints[False][key], checkpoints[True][key]
        assert set(a) == set(b), key
        for name in a:
            if isinstance(a[name], torch.Tensor):
                assert torch.equal(a[name], b[name]), f"{key}.{name}"
    assert scalars[False] == scalars[True]
    assert {"Loss/value", "Cost/total", "Episode/success_rate"} <= set(scalars[True])  # the env's log, via copies
    start = torch.load(tmp_path / "eager" / "model_0.pt", weights_only=True)["actor_state_dict"]
    assert any(not torch.equal(start[k], v) for k, v in checkpoints[True]["actor_state_dict"].items())


def _runner(algo: str = "ppo") -> FirlRunner:
    torch.manual_seed(0)
    env = PointGoalEnv(num_envs=16, max_episode_length=6, seed=0)
    cfg = make_train_cfg(algo, {"hidden_dims": [16, 16]}, num_steps_per_env=8)
    with contextlib.redirect_stdout(io.StringIO()):
        runner = FirlRunner(env, cfg, log_dir=None)
    runner.enable_rollout_graph(emulate=True)
    return runner


def _learn(runner: FirlRunner, iterations: int) -> None:
    with contextlib.redirect_stdout(io.StringIO()):
        runner.learn(iterations)


@pytest.mark.parametrize("algo", ["cvar_ppo", "qr_ac", "ppo_finsler", "riemannian_ppo"])
def test_the_other_algorithms_keep_the_rules(algo: str):
    """Four emulated rollouts (three of them checked) of each algorithm not trained above raise nothing."""
    runner = _runner(algo)
    _learn(runner, 4)
    assert runner.rollout_graph is not None and runner.rollout_graph.rollouts == 4


def test_a_step_that_rebinds_an_algorithm_tensor_is_refused_with_its_name():
    runner = _runner()
    _learn(runner, 1)  # the first rollout is eager: it may do anything
    process = runner.alg.process_env_step

    def rebinding(obs, rewards, dones, extras):
        process(obs, rewards, dones, extras)
        runner.alg.last_rewards = rewards.clone()  # a new tensor each step: a replay would write the first

    runner.alg.last_rewards = torch.zeros(16)
    runner.alg.process_env_step = rebinding
    with pytest.raises(GraphUnsafe, match=r"alg\.last_rewards: the rollout step rebinds this tensor"):
        _learn(runner, 1)


def test_a_python_number_that_depends_on_more_than_the_index_is_refused():
    runner = _runner()
    process = runner.alg.process_env_step

    def counting(obs, rewards, dones, extras):
        process(obs, rewards, dones, extras)
        runner.alg.steps_seen += 1  # grows across rollouts: a replay would set each step's first value again

    runner.alg.steps_seen = 0
    runner.alg.process_env_step = counting
    _learn(runner, 2)  # eager, then the first checked rollout (it records what each index moved)
    with pytest.raises(
        GraphUnsafe, match=r"alg: step 0 moved \{.*'steps_seen': 16\} -> \{.*'steps_seen': 17\}, its capture moved"
    ):
        _learn(runner, 1)


def test_a_step_that_rebinds_a_normaliser_buffer_is_refused():
    """rsl-rl updates its normaliser in the update; a step that did it in the rollout would rebind ``_std``,
    and a replay would write the tensor its capture allocated while the module reads another."""
    runner = _runner()
    process = runner.alg.process_env_step

    def normalising(obs, rewards, dones, extras):
        process(obs, rewards, dones, extras)
        runner.alg.actor.update_normalization(obs)

    runner.alg.process_env_step = normalising
    _learn(runner, 1)  # eager: nothing is checked
    with pytest.raises(GraphUnsafe, match=r"alg\.actor\.obs_normalizer\._std: the rollout step rebinds this buffer"):
        _learn(runner, 1)


def test_the_write_cursor_moves_with_the_index_and_the_normaliser_is_read_where_the_graphs_read_it():
    """The storage's cursor is a number a replay sets (0 → 8 per rollout, as rsl-rl's loop moves it), and a
    normaliser buffer the update rebinds is copied back into the tensor the first rollout recorded."""
    runner = _runner()
    _learn(runner, 2)  # each update ends with rsl-rl's normaliser update, which rebinds its ``_std``
    graph = runner.rollout_graph
    assert graph is not None
    kept = dict(graph._buffers)
    actor = runner.alg.actor
    assert kept and not all(b is kept[f"actor.{n}"] for n, b in actor.named_buffers())
    obs = graph.collect(runner.env.get_observations())
    assert all(b is kept[f"actor.{n}"] for n, b in actor.named_buffers())
    assert runner.alg.storage.step == 8 and obs is graph._obs
    runner.alg.storage.clear()  # what the update ends with (and the episode tails' cursor with it)
    runner.alg._tail_step = 0
    name, buffer = next((n, b) for n, b in actor.named_buffers() if b.is_floating_point())
    path, _, leaf = name.rpartition(".")
    owner = actor.get_submodule(path) if path else actor
    setattr(owner, leaf, buffer + 1.0)
    expected = buffer + 1.0
    graph.collect(obs)
    assert getattr(owner, leaf) is kept[f"actor.{name}"] and torch.equal(getattr(owner, leaf), expected)


def test_recurrent_models_are_refused():
    torch.manual_seed(0)
    env = PointGoalEnv(num_envs=4, seed=0)
    cfg = make_train_cfg("ppo", {"hidden_dims": [8]}, num_steps_per_env=4)
    cfg["actor"]["class_name"] = "RNNModel"
    cfg["actor"]["rnn_hidden_dim"] = 8
    with contextlib.redirect_stdout(io.StringIO()):
        runner = FirlRunner(env, cfg, log_dir=None)
    from legged_firl.errors import ConfigError

    with pytest.raises(ConfigError, match="not allowed with recurrent models"):
        runner.enable_rollout_graph(emulate=True)


@pytest.mark.parametrize("algo", ["ppo", "firl", "cvar_ppo", "qr_ac", "ppo_finsler", "riemannian_ppo", "anf", "qrl"])
def test_the_rollout_bookkeeping_reads_nothing_back(algo: str, tmp_path: Path):
    """A capture on a card fails at the first ``.item()``, ``bool(t)``, boolean-mask index or host-made tensor:
    around the env step (tested on its own in tests/test_step_graph.py), the act, the storage writes, the
    algorithm's extras and the logger's sums do none of them, with the logger writing."""
    from host_traffic import HostTraffic

    torch.manual_seed(0)
    env = PointGoalEnv(num_envs=16, max_episode_length=6, seed=0)
    cfg = make_train_cfg(algo, {"hidden_dims": [16, 16]}, num_steps_per_env=8)
    with contextlib.redirect_stdout(io.StringIO()):
        runner = FirlRunner(env, cfg, log_dir=str(tmp_path))
    runner.enable_rollout_graph(emulate=True)
    _learn(runner, 1)  # the eager first rollout (lazy allocations) and an update
    graph = runner.rollout_graph
    assert graph is not None and runner.logger.writer is not None
    traffic = HostTraffic()
    with traffic:
        graph.collect(runner.env.get_observations())
    ours = {key: n for key, n in traffic.hits.items() if "self._env_step(" not in key[1]}
    assert not ours, ours
    assert graph.rollouts == 2


def test_the_policy_sample_reads_nothing_back_and_draws_torchs_numbers():
    """``Normal.sample`` calls ``torch.normal(loc, scale)``, which reads ``scale.min() >= 0`` back first (a CUDA
    capture on an H100 failed there); within ``sampling_without_host_read`` the same generator gives the same
    actions bit for bit, nothing is read back, and ``Normal.sample`` is torch's again afterwards."""
    from host_traffic import HostTraffic

    from legged_firl.rl.rollout_graph import sampling_without_host_read

    original = torch.distributions.Normal.sample
    loc = torch.randn(37, 12)
    for scale in (torch.rand(12).add(0.1).expand(37, 12), torch.rand(37, 12).add(0.1)):
        normal = torch.distributions.Normal(loc, scale)
        torch.manual_seed(5)
        expected = normal.sample()
        with HostTraffic() as torch_traffic:
            normal.sample()
        torch.manual_seed(5)
        with sampling_without_host_read(), HostTraffic() as traffic:
            drawn = normal.sample()
        assert torch.equal(drawn, expected)
        assert not drawn.requires_grad
        assert torch_traffic.hits and not traffic.hits  # the detector sees torch's read, and none of ours
    assert torch.distributions.Normal.sample is original
