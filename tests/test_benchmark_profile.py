"""benchmark.py --profile-iteration: one training iteration profiled, with its waits for the device counted."""

from __future__ import annotations

import pytest
import torch
from rl_fake_env import PointGoalEnv, single_torch_thread  # noqa: F401 (autouse fixture)

from legged_firl.bench_profile import HOST_READS, profile_iteration
from legged_firl.rl.presets import make_train_cfg


class ReadingEnv(PointGoalEnv):
    """The point-goal env, reading one tensor back as a Python number in every step (as a careless term would)."""

    reads = 0

    def step(self, actions: torch.Tensor):
        ReadingEnv.reads += 1
        if float(self.pos.abs().sum()) < 0:  # never true: the read is the point
            raise AssertionError
        return super().step(actions)


def _cfg() -> dict:
    cfg = make_train_cfg("ppo", {"hidden_dims": [16, 16]}, num_steps_per_env=8)
    cfg["check_for_nan"] = False  # rsl-rl's NaN check reads back every step; benchmark.py turns it off too
    return cfg


def test_the_iteration_profile_counts_the_reads_an_env_step_makes() -> None:
    plain = profile_iteration(PointGoalEnv(num_envs=16, max_episode_length=6), _cfg(), "cpu")
    reads = plain["host_reads"]
    assert set(reads) == set(HOST_READS) and all(isinstance(v, int) for v in reads.values())
    assert "aten::" in plain["by_self_cpu_time"] and plain["by_device_time"] is None and plain["sync_sites"] is None
    ReadingEnv.reads = 0
    reading = profile_iteration(ReadingEnv(num_envs=16, max_episode_length=6), _cfg(), "cpu")
    assert ReadingEnv.reads == 16  # two iterations of 8 steps, the second one profiled
    extra = reading["host_reads"]["aten::_local_scalar_dense"] - reads["aten::_local_scalar_dense"]
    assert extra == 8, (reads, reading["host_reads"])


def test_training_is_timed_as_train_py_trains_with_the_logger_writing(monkeypatch, capsys) -> None:
    """benchmark.py's training figure includes the logger's per-step sums (a writer is open on every step), prints
    none of rsl-rl's summaries, writes no checkpoint and times the asked iterations' updates only."""
    from legged_firl.benchmark import _train
    from legged_firl.rl.logger import FirlLogger
    from legged_firl.rl.runner import FirlRunner

    with_writer = []
    original = FirlLogger.process_env_step

    def spy(self, *args, **kwargs):
        with_writer.append(self.writer is not None)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(FirlLogger, "process_env_step", spy)
    monkeypatch.setattr(FirlRunner, "save", lambda *a, **k: pytest.fail("a checkpoint was written"))
    seconds, update_times = _train(PointGoalEnv(num_envs=16, max_episode_length=6), _cfg(), 2, "cpu")
    assert seconds > 0 and len(update_times) == 2 and all(t > 0 for t in update_times)
    assert len(with_writer) == 8 * (1 + 3) and all(with_writer)  # warm-up + iterations + 1, 8 steps each
    assert "Mean reward" not in capsys.readouterr().out
