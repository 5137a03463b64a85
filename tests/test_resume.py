"""Resume: a resumed run is the same run — config, schedules and env state carried.

Cost control: three short in-process CPU runs of FiRL on ``flat`` (8 worlds, 24 steps per
iteration; the policy export is skipped) are shared by the module: one of 4 iterations, one planned
for 4 that is stopped after 2 (as a SIGINT does, at an iteration boundary), and its resume for the
remaining 2 with nothing but the checkpoint and the iteration count on the command line. The
split run is planned for 4 because β_KL anneals over a fraction of the planned run (iteration at
start + ``--max-iterations``): a run planned for 2 anneals faster, by design.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch

from legged_firl.errors import InputError

OVERRIDES = ["algo.learning_rate=0.001", "algo.kl_anneal_fraction=0.5", "reward.shaping_anneal_steps=3000"]
COMMON = {"task": "flat", "algo": "firl", "num_envs": 8, "seed": 7, "overrides": OVERRIDES}
STEPS_PER_ITERATION = 24  # make_train_cfg's num_steps_per_env


def _scalars(run_dir: Path, tag: str) -> list[tuple[int, float]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    events.Reload()
    return [(e.step, e.value) for e in events.Scalars(tag)]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Any]:
    from legged_firl.rl.runner import FirlRunner, TrainingStopped
    from legged_firl.training import TrainRequest, plan_training, train

    iteration_logged = FirlRunner.iteration_logged

    def stop_after_iteration_1(self, it: int) -> None:
        if it == 1:
            self.stop_requested = True  # what train.py's SIGINT handler sets
        iteration_logged(self, it)

    base = tmp_path_factory.mktemp("resume")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(FirlRunner, "export_policy_to_jit", lambda *a, **k: None)
        mp.setattr(FirlRunner, "export_policy_to_onnx", lambda *a, **k: None)
        train(plan_training(TrainRequest(**COMMON, max_iterations=4, run_dir=str(base / "whole"))))
        with mp.context() as stop_mp:
            stop_mp.setattr(FirlRunner, "iteration_logged", stop_after_iteration_1)
            with pytest.raises(TrainingStopped):
                train(plan_training(TrainRequest(**COMMON, max_iterations=4, run_dir=str(base / "split"))))
        # What a user types after a kill -9: the checkpoint and how many more iterations, nothing else.
        resumed = plan_training(TrainRequest(resume=str(base / "split" / "model_1.pt"), max_iterations=2))
        train(resumed)
    return {"base": base, "resumed_plan": resumed}


def _assert_same(a: Any, b: Any, where: str = "") -> None:
    """Exactly equal, recursively: tensors by torch.equal (dtype and shape included)."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), (where, sorted(a), sorted(b))
        for key in a:
            _assert_same(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{where}[{i}]")
    else:
        assert a == b, (where, a, b)


def test_resumed_run_equals_the_uninterrupted_run_bit_for_bit(runs):
    """Weights, optimiser, algorithm counters, every tensor of env state and the random streams of
    "train 4" and "train 2, resume to 4" are identical on the CPU."""
    whole = torch.load(runs["base"] / "whole" / "model_3.pt", weights_only=True)
    split = torch.load(runs["base"] / "split" / "model_3.pt", weights_only=True)
    assert whole["iter"] == split["iter"] == 3
    for key in (
        "actor_state_dict",
        "critic_state_dict",
        "optimizer_state_dict",
        "env_steps",
        "env_state",
        "rollout_state",
        "rng",
        "curriculum",
    ):
        _assert_same(whole[key], split[key], key)
    # Not vacuous: the weights moved during the resumed iterations.
    mid = torch.load(runs["base"] / "split" / "model_1.pt", weights_only=True)
    assert any(not torch.equal(mid["actor_state_dict"][k], v) for k, v in split["actor_state_dict"].items())
    assert _scalars(runs["base"] / "whole", "Loss/value") == _scalars(runs["base"] / "split", "Loss/value")


def test_overrides_survive_a_resume(runs):
    plan = runs["resumed_plan"]
    assert plan.changed_on_resume == {}
    assert (plan.algo, plan.seed, plan.num_envs, plan.task.name) == ("firl", 7, 8, "flat")
    assert plan.task.reward.shaping_anneal_steps == 3000
    assert plan.train_cfg["algorithm"]["learning_rate"] == 0.001
    assert plan.train_cfg["algorithm"]["kl_anneal_fraction"] == 0.5
    final = torch.load(runs["base"] / "split" / "model_3.pt", weights_only=True)
    assert final["optimizer_state_dict"]["param_groups"][0]["lr"] == 0.001
    assert final["infos"]["task_config"]["reward"]["shaping_anneal_steps"] == 3000
    assert final["infos"]["train_cfg"]["algorithm"]["learning_rate"] == 0.001


def test_schedules_continue_across_a_resume(runs):
    """The shaping anneal's env-step counter and β_KL's env steps carry on; a restarted schedule
    would log β_KL = 0.1 again at the first resumed iteration."""
    from legged_firl.rl.losses import kl_coef

    final = torch.load(runs["base"] / "split" / "model_3.pt", weights_only=True)
    assert final["env_state"]["common_step_counter"] == 4 * STEPS_PER_ITERATION
    assert final["env_steps"] == 4 * STEPS_PER_ITERATION * 8
    logged = _scalars(runs["base"] / "split", "Loss/kl_coef")
    assert [step for step, _ in logged] == [0, 1, 2, 3]
    assert logged == _scalars(runs["base"] / "whole", "Loss/kl_coef")
    anneal_steps = 0.5 * 4 * STEPS_PER_ITERATION * 8  # kl_anneal_fraction of the planned 4 iterations
    assert logged[1][1] == pytest.approx(kl_coef(1 * STEPS_PER_ITERATION * 8, 0.1, anneal_steps)) == pytest.approx(0.05)
    assert logged[3][1] == 0.0


def test_a_new_set_on_resume_is_applied_and_announced(runs, tmp_path):
    from legged_firl.rl.runner import FirlRunner
    from legged_firl.training import TrainRequest, plan_training, resume_notice, train

    ckpt = str(runs["base"] / "split" / "model_1.pt")
    plan = plan_training(
        TrainRequest(
            resume=ckpt,
            max_iterations=1,
            run_dir=str(tmp_path / "run"),
            overrides=["algo.learning_rate=0.002", "reward.progress=3.0", "reward.shaping_anneal_steps=3000"],
        )
    )
    assert plan.changed_on_resume == {"algo.learning_rate": (0.001, 0.002), "reward.progress": (2.0, 3.0)}
    assert resume_notice(plan) == "changed on resume: algo.learning_rate 0.001 -> 0.002, reward.progress 2.0 -> 3.0"
    assert plan.task.reward.shaping_anneal_steps == 3000 and plan.task.reward.progress == 3.0
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(FirlRunner, "export_policy_to_jit", lambda *a, **k: None)
        mp.setattr(FirlRunner, "export_policy_to_onnx", lambda *a, **k: None)
        train(plan)
    saved = torch.load(tmp_path / "run" / "model_2.pt", weights_only=True)
    # The loaded optimiser brought 0.001; the new setting replaced it.
    assert saved["optimizer_state_dict"]["param_groups"][0]["lr"] == 0.002

    other_count = plan_training(TrainRequest(resume=ckpt, num_envs=16, max_iterations=1))
    assert other_count.changed_on_resume == {"num_envs": (8, 16)}
    assert "worlds start fresh" in resume_notice(other_count)


@pytest.mark.parametrize(
    "override",
    [
        "terrain.num_rows=3",
        "robot='anymal_b'",
        "physics.timestep_s=0.002",
        "control_decimation=3",
        "estimator.history=5",
        "algo.hidden_dims=[32, 32]",
        "algo.num_quantiles=20",
        "algo.alpha_range=[0.1, 0.5]",
    ],
)
def test_settings_that_cannot_change_mid_run_are_refused(runs, override):
    from legged_firl.training import TrainRequest, plan_training

    with pytest.raises(InputError, match=r"cannot change on resume.*fixed on resume: name, env, robot"):
        plan_training(TrainRequest(resume=str(runs["base"] / "split" / "model_1.pt"), overrides=[override]))


def test_the_seed_cannot_change_on_resume(runs):
    from legged_firl.training import TrainRequest, plan_training

    with pytest.raises(InputError, match="--seed 8 cannot change on resume; the run's seed is 7"):
        plan_training(TrainRequest(resume=str(runs["base"] / "split" / "model_1.pt"), seed=8))


def test_resume_with_another_world_count_starts_fresh_worlds_and_says_so(runs, tmp_path, capsys):
    from legged_firl.rl.runner import FirlRunner
    from legged_firl.training import TrainRequest, plan_training, train

    plan = plan_training(
        TrainRequest(
            resume=str(runs["base"] / "split" / "model_1.pt"),
            num_envs=4,
            max_iterations=1,
            run_dir=str(tmp_path / "run"),
        )
    )
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(FirlRunner, "export_policy_to_jit", lambda *a, **k: None)
        mp.setattr(FirlRunner, "export_policy_to_onnx", lambda *a, **k: None)
        train(plan)
    assert "resume: num_envs 8 -> 4: worlds start fresh" in capsys.readouterr().out
    saved = torch.load(tmp_path / "run" / "model_2.pt", weights_only=True)
    assert saved["env_state"]["episode_length_buf"].shape == (4,) and saved["infos"]["num_envs"] == 4


def test_a_checkpoint_from_another_device_type_resumes_with_fresh_worlds_and_streams(runs, tmp_path, capsys):
    # a CUDA run's checkpoint continued on the CPU: its env state and the env generator's state (16 bytes on
    # CUDA, 5056 on the CPU) cannot be taken over, so the run goes on from fresh worlds and says so
    from legged_firl.rl.runner import FirlRunner
    from legged_firl.training import TrainRequest, plan_training, train

    saved = torch.load(runs["base"] / "split" / "model_1.pt", weights_only=True)
    saved["env_state"]["device_type"] = "cuda"
    saved["rng"]["env"] = torch.zeros(16, dtype=torch.uint8)  # what a CUDA generator's get_state() returns
    saved.pop("torch_cuda", None)
    cuda_like = tmp_path / "model_1.pt"
    torch.save(saved, cuda_like)
    plan = plan_training(TrainRequest(resume=str(cuda_like), max_iterations=1, run_dir=str(tmp_path / "run")))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(FirlRunner, "export_policy_to_jit", lambda *a, **k: None)
        mp.setattr(FirlRunner, "export_policy_to_onnx", lambda *a, **k: None)
        train(plan)
    out = capsys.readouterr().out
    assert "resume: another device type: worlds start fresh" in out
    assert "resume: the env's random stream was saved on another device type: it starts anew" in out
    assert torch.load(tmp_path / "run" / "model_2.pt", weights_only=True)["iter"] == 2
