"""benchmark.py --profile-iteration: one training iteration profiled, with its waits for the device counted."""

from __future__ import annotations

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
