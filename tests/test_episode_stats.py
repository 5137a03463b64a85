"""Episode-weighted moving averages logged as Episode/success_rate and Episode/fall_rate."""

from __future__ import annotations

import pytest
import torch

from legged_firl.envs.episode_stats import EPISODE_WEIGHT, EpisodeAverages


def test_first_episodes_are_reported_at_their_own_value_and_empty_steps_change_nothing():
    avg = EpisodeAverages(("success",), "cpu")
    assert float(avg.averages()["success"]) == 0.0
    done = torch.tensor([True, True, False, False])
    avg.update(done, {"success": torch.tensor([1.0, 0.0, 1.0, 1.0])})  # worlds 2, 3 are still running
    assert float(avg.averages()["success"]) == pytest.approx(0.5)
    avg.update(torch.zeros(4, dtype=torch.bool), {"success": torch.ones(4)})
    assert float(avg.averages()["success"]) == pytest.approx(0.5)


def test_a_step_with_n_episodes_counts_as_n_single_episode_steps():
    batched, single = EpisodeAverages(("x",), "cpu"), EpisodeAverages(("x",), "cpu")
    batched.update(torch.tensor([True, False]), {"x": torch.tensor([0.2, 9.0])})
    single.update(torch.tensor([True]), {"x": torch.tensor([0.2])})
    for _ in range(3):
        batched.update(torch.ones(3, dtype=torch.bool), {"x": torch.ones(3)})
        for _ in range(3):
            single.update(torch.tensor([True]), {"x": torch.tensor([1.0])})
    assert float(batched.averages()["x"]) == pytest.approx(float(single.averages()["x"]), rel=1e-5)


def test_the_rate_follows_a_change_that_a_count_since_the_start_hides():
    avg = EpisodeAverages(("success",), "cpu")
    gen = torch.Generator().manual_seed(0)
    for _ in range(200):  # 2000 episodes that succeed 90% of the time
        avg.update(torch.ones(10, dtype=torch.bool), {"success": (torch.rand(10, generator=gen) < 0.9).float()})
    assert float(avg.averages()["success"]) == pytest.approx(0.9, abs=0.1)
    episodes_to_forget = int(3 / EPISODE_WEIGHT)  # e^-3: 5% of the old rate left
    for _ in range(episodes_to_forget // 10):
        avg.update(torch.ones(10, dtype=torch.bool), {"success": torch.zeros(10)})
    assert float(avg.averages()["success"]) < 0.06  # a count since the start would still say 0.9·2000/2300 = 0.78
