"""CUDA smoke test (``pytest -m cuda``): the whole stack on a GPU. Skipped where torch sees no GPU.

Stale-stream bugs (torch and warp on unordered streams) give wrong observations and no error, so
the first test compares a captured-graph env against an eager (uncaptured) env stepped with the
same actions from the same seed.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from conftest import run_script

pytestmark = [
    pytest.mark.cuda,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA GPU on this machine"),
]

NUM_ENVS = 256


SIM_STATE = ("qpos", "qvel", "qacc_warmstart", "xfrc_applied", "time")


def _assert_same_step(obs_a, obs_b, done_a, done_b, step: int) -> None:
    """GPU contact physics is not bit-reproducible (atomic sums): a few worlds differ after a step
    (seen: 1-3 of 256, in joint velocities and, through touchdowns, the estimator). A stale stream or
    stale graph input would put every world off, so: at most 5 % of the worlds differ."""
    for group in ("actor", "critic"):
        close = torch.isclose(obs_a[group], obs_b[group], atol=2e-3, rtol=1e-3)
        worlds_off = int((~close).any(dim=-1).sum())
        assert worlds_off <= NUM_ENVS // 20, f"{group}, step {step}: {worlds_off} of {NUM_ENVS} worlds differ"
    assert int((done_a != done_b).sum()) <= NUM_ENVS // 20, f"episode ends differ at step {step}"


def test_graph_launch_observations_equal_eager_steps():
    """Each step starts both envs from the same physics state, so only the step itself is compared.

    GPU contact physics is not bit-reproducible (atomic sums), and contacts amplify last-bit
    differences within a few steps; copying the state each step keeps the comparison to one step.
    """
    from legged_firl.envs.locomotion_env import LocomotionEnv
    from legged_firl.envs.task import load_task

    task = load_task("ramp_climb", [("randomization.observation_noise", 0.0)])
    captured = LocomotionEnv(task, num_envs=NUM_ENVS, device="cuda", seed=3, capture=True)
    eager = LocomotionEnv(task, num_envs=NUM_ENVS, device="cuda", seed=3, capture=False)
    assert captured.sim._graph is not None and eager.sim._graph is None
    gen = torch.Generator(device="cuda").manual_seed(0)
    moved = torch.zeros((), device="cuda")
    for step in range(20):
        for name in SIM_STATE:
            getattr(eager.sim, name).copy_(getattr(captured.sim, name))
        before = captured.sim.qpos.clone()
        actions = 0.5 * torch.randn(NUM_ENVS, captured.num_actions, device="cuda", generator=gen)
        obs_c, _, done_c, _ = captured.step(actions)
        obs_e, _, done_e, _ = eager.step(actions)
        # Read right after the step on torch's stream: a missing wait would show stale values here.
        _assert_same_step(obs_c, obs_e, done_c, done_e, step)
        moved = torch.maximum(moved, (captured.sim.qpos[~done_c] - before[~done_c]).abs().max())
    # A graph that never ran (or ran on stale inputs) would leave the state where it was.
    assert moved > 1e-3
    assert torch.isfinite(captured.sim.qpos).all()


@pytest.mark.parametrize("task_name", ["ramp_climb", "staircase"])
def test_a_replayed_step_graph_agrees_with_the_eager_step(task_name: str):
    """The whole step as one CUDA graph: same observations, rewards and ends as the eager step from
    the same state; state tensors keep their addresses; every replay draws new random numbers and
    counts one step."""
    from legged_firl.envs.locomotion_env import LocomotionEnv
    from legged_firl.envs.task import load_task

    task = load_task(task_name, [("randomization.observation_noise", 0.0)])
    graphed = LocomotionEnv(task, num_envs=NUM_ENVS, device="cuda", seed=3)
    eager = LocomotionEnv(task, num_envs=NUM_ENVS, device="cuda", seed=3)
    graphed.enable_step_graph()
    gen = torch.Generator(device="cuda").manual_seed(0)
    offsets = []
    for step in range(12):
        for name in SIM_STATE:
            getattr(eager.sim, name).copy_(getattr(graphed.sim, name))
        for name in ("episode_length_buf", "rows", "cols", "goal", "start_xy", "prev_goal_dist", "last_actions"):
            setattr(eager, name, getattr(graphed, name).clone())
        actions = 0.5 * torch.randn(NUM_ENVS, graphed.num_actions, device="cuda", generator=gen)
        obs_g, rew_g, done_g, _ = graphed.step(actions)
        obs_e, rew_e, done_e, _ = eager.step(actions)
        _assert_same_step(obs_g, obs_e, done_g, done_e, step)
        assert int((~torch.isclose(rew_g, rew_e, atol=1e-4, rtol=1e-3)).sum()) <= NUM_ENVS // 20, (
            f"rewards, step {step}"
        )
        offsets.append(graphed.generator.get_offset())
        if step == 2:  # the capture (after two eager warm-up steps): from here on nothing may move
            rows = graphed.rows
    assert graphed.step_graph is not None and graphed.step_graph.replays == 10  # two eager warm-up steps
    assert graphed.rows is rows, "a state tensor moved: the graph would read stale memory"
    assert graphed.common_step_counter == 12 and int(graphed.step_count) == 12
    assert all(b > a for a, b in zip(offsets[2:], offsets[3:])), f"replays drew no new random numbers: {offsets}"


def test_train_with_the_step_graph_on_cuda(tmp_path: Path):
    proc = run_script(
        "train.py",
        "--task",
        "ramp_climb",
        "--device",
        "cuda",
        "--num-envs",
        str(NUM_ENVS),
        "--max-iterations",
        "3",
        "--step-graph",
        "--run-dir",
        str(tmp_path / "graph"),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "graph" / "model_2.pt").is_file()


@pytest.mark.parametrize(
    ("algo", "epochs", "extra"),
    [("ppo", 5, {}), ("firl", 1, {}), ("firl", 1, {"cvar_estimator": "rockafellar_uryasev"})],
)
def test_the_graphed_update_agrees_with_the_eager_update_on_cuda(algo: str, epochs: int, extra: dict):
    """algo.update_graph on the card: two iterations (ppo: 20 mini-batch steps per update, 3 eager, the capture,
    then replays, the second update all replays; firl: one epoch, so that its permutation is drawn as the eager
    update draws it; captured once, anew only where the Rockafellar–Uryasev loss reads a moved α) give the eager
    updates' numbers within float32 tolerance, with rsl-rl's adaptive rate and FiRL's annealed KL coefficient.
    The global stream is reseeded before the second iteration, since the eager forward samples actions it never
    uses and would otherwise leave the second rollout other random numbers."""
    import contextlib
    import io

    from rl_fake_env import PointGoalEnv
    from rsl_rl.runners import OnPolicyRunner

    from legged_firl.rl.presets import make_train_cfg

    runs = {}
    for graphed in (False, True):
        torch.manual_seed(0)
        env = PointGoalEnv(num_envs=64, max_episode_length=6, seed=0, device="cuda")
        settings = {"hidden_dims": [32, 32], "schedule": "adaptive", "update_graph": graphed, **extra}
        cfg = make_train_cfg(algo, {**settings, "num_learning_epochs": epochs}, num_steps_per_env=8)
        with contextlib.redirect_stdout(io.StringIO()):
            runner = OnPolicyRunner(env, cfg, log_dir=None, device="cuda")
            if hasattr(runner.alg, "plan_iterations"):
                runner.alg.plan_iterations(2)  # the KL anneal and soft-risk α move between the two updates
            runner.learn(1)
            first_graph = runner.alg._static.graph if graphed else None
            torch.manual_seed(1)
            runner.learn(1)
        runs[graphed] = runner
    static = runs[True].alg._static
    assert static.graph is not None
    if not extra:  # nothing the step reads as a number moved: the second update replays the first one's graph
        assert static.graph is first_graph
    for name in ("actor", "critic"):
        for a, b in zip(getattr(runs[False].alg, name).parameters(), getattr(runs[True].alg, name).parameters()):
            assert torch.allclose(a, b, rtol=1e-3, atol=1e-4), name
    assert runs[True].alg.learning_rate == pytest.approx(runs[False].alg.learning_rate, rel=1e-4)


@pytest.mark.parametrize("graph_flag", ["--step-graph", "--rollout-graph"])
def test_train_with_the_graphed_update_on_cuda(graph_flag: str, tmp_path: Path):
    """Four iterations: the rollout graph's first rollout is eager, its second captures, its third replays."""
    proc = run_script(
        "train.py", "--task", "ramp_climb", "--device", "cuda", "--num-envs", str(NUM_ENVS), "--max-iterations", "4",
        graph_flag, "--set", "algo.update_graph=true", "--run-dir", str(tmp_path / "graphs"),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "graphs" / "model_3.pt").is_file()


@pytest.mark.parametrize(("algo", "update_graph"), [("ppo", False), ("ppo", True), ("firl", True)])
def test_the_rollout_graph_agrees_with_the_eager_rollout_on_cuda(algo: str, update_graph: bool):
    """Three iterations with each rollout step as one graph (the first rollout eager, the second captured, the
    third all replays) give the eager loop's parameters within float32 tolerance: the replays draw the random
    numbers the eager steps draw, write the storage at the captured indices and keep the normaliser current."""
    import contextlib
    import io

    from rl_fake_env import PointGoalEnv

    from legged_firl.rl.presets import make_train_cfg
    from legged_firl.rl.runner import FirlRunner

    runs = {}
    for graphed in (False, True):
        torch.manual_seed(0)
        env = PointGoalEnv(num_envs=64, max_episode_length=6, seed=0, device="cuda")
        cfg = make_train_cfg(algo, {"hidden_dims": [32, 32], "update_graph": update_graph}, num_steps_per_env=8)
        with contextlib.redirect_stdout(io.StringIO()):
            runner = FirlRunner(env, cfg, log_dir=None, device="cuda")
            if graphed:
                runner.enable_rollout_graph()
            runner.learn(3)
        runs[graphed] = runner
    graph = runs[True].rollout_graph
    assert graph is not None and graph.rollouts == 3 and graph.replays == 16
    for name in ("actor", "critic"):
        for a, b in zip(getattr(runs[False].alg, name).parameters(), getattr(runs[True].alg, name).parameters()):
            assert torch.allclose(a, b, rtol=1e-3, atol=1e-4), name


def test_play_with_the_step_graph_on_cuda(tmp_path: Path):
    run_dir = tmp_path / "run"
    proc = run_script(
        "train.py", "--task", "ramp_climb", "--device", "cuda", "--num-envs", str(NUM_ENVS), "--max-iterations", "1",
        "--run-dir", str(run_dir),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    reports = []
    for flags in ([], ["--step-graph"]):
        out = tmp_path / f"eval{len(flags)}"
        proc = run_script(
            "play.py", "--checkpoint", str(run_dir / "model_0.pt"), "--device", "cuda", "--episodes", "8",
            "--num-envs", "8", "--out", str(out), *flags,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr[-3000:]
        reports.append(json.loads((out / "metrics.json").read_text()))
    eager, graphed = reports
    assert graphed["episodes"] == eager["episodes"] == 8
    # CUDA's contact and solver kernels use atomics, so the two agree in what happened, not bit for bit
    for key in ("success_rate", "fall_rate", "timeout_rate"):
        assert graphed[key] == pytest.approx(eager[key], abs=0.26), key


def test_train_resume_play_export_on_cuda(tmp_path: Path):
    for algo in ("ppo", "firl"):
        run_dir = tmp_path / algo
        proc = run_script(
            "train.py",
            "--task",
            "ramp_climb",
            "--algo",
            algo,
            "--device",
            "cuda",
            "--num-envs",
            str(NUM_ENVS),
            "--max-iterations",
            "2",
            "--run-dir",
            str(run_dir),
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert (run_dir / "model_1.pt").is_file()
        assert (run_dir / "exported" / "policy.onnx").stat().st_size > 1000
        proc = run_script(
            "train.py",
            "--device",
            "cuda",
            "--num-envs",
            str(NUM_ENVS),
            "--max-iterations",
            "1",
            "--resume",
            str(run_dir / "model_1.pt"),
            "--run-dir",
            str(run_dir),
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert torch.load(run_dir / "model_2.pt", weights_only=True)["iter"] == 2
        out = tmp_path / f"{algo}_eval"
        proc = run_script(
            "play.py",
            "--checkpoint",
            str(run_dir / "model_2.pt"),
            "--device",
            "cuda",
            "--episodes",
            "4",
            "--out",
            str(out),
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["episodes"] == 4
        assert metrics["success_rate"] + metrics["fall_rate"] + metrics["timeout_rate"] == pytest.approx(1.0)


def test_the_rollout_graphs_policy_sample_is_captured_and_replays_torchs_draws_on_cuda():
    """torch's own ``Normal.sample`` cannot be captured (``torch.normal(loc, scale)`` reads ``scale >= 0`` back
    first: the rollout graph's first capture failed there on an H100); within ``sampling_without_host_read`` the
    sample captures, and each replay draws what torch's eager samples draw from the same seed, bit for bit."""
    from legged_firl.rl.rollout_graph import sampling_without_host_read

    loc = torch.randn(64, 12, device="cuda")  # [num_envs, num_actions]
    scale = torch.rand(12, device="cuda").add(0.1).expand(64, 12)  # rsl-rl's std, expanded over the worlds
    normal = torch.distributions.Normal(loc, scale)
    torch.cuda.manual_seed(3)
    expected = [normal.sample(), normal.sample()]
    torch.cuda.synchronize()
    graph = torch.cuda.CUDAGraph()
    torch.cuda.manual_seed(3)
    with sampling_without_host_read(), torch.cuda.graph(graph):
        drawn = normal.sample()
    replays = []
    for _ in expected:
        graph.replay()
        replays.append(drawn.clone())
    assert all(torch.equal(a, b) for a, b in zip(replays, expected, strict=True))
