"""The rules a whole env step must keep to be replayed as one CUDA graph (legged_firl.sim.step_graph),
checked on the CPU: the capture's reconciliation on small objects, and on the real envs in
tests/test_env_regression.py (an emulated graph step gives the eager rollout bit for bit) and, for the tasks
with the actor's height scan, at the end of this file."""

from __future__ import annotations

import pytest
import torch

from legged_firl.sim.step_graph import GraphUnsafe, StepGraph, _Reconciler, snapshot


class Toy:
    """A stand-in env: a counter, a rebound tensor, an in-place tensor, a dict of state."""

    def __init__(self) -> None:
        self.common_step_counter = 0
        self.pos = torch.zeros(3)
        self.total = torch.zeros(())
        self.memory = {"last": torch.zeros(3)}
        self.rate = 0.5

    def step(self, actions: torch.Tensor) -> torch.Tensor:
        self.common_step_counter += 1
        self.memory["last"] = self.pos.clone()
        self.pos = self.pos + actions
        self.total += actions.sum()
        return self.pos * self.rate


def _reconciled(env: Toy, change) -> None:
    before = snapshot(env)
    change(env)
    _Reconciler(before).node(before, env, "env")


def test_rebound_state_is_copied_back_into_the_tensors_the_step_started_with():
    env = Toy()
    graph = StepGraph(env, env.step, warmup=1, emulate=True)
    outs = [graph(torch.ones(3))]  # the warm-up step is eager: it may rebind
    pos, last, total = env.pos, env.memory["last"], env.total
    outs += [graph(torch.ones(3) * k) for k in (2.0, 3.0)]
    assert env.pos is pos and env.memory["last"] is last and env.total is total
    assert env.pos.tolist() == [6.0] * 3 and env.memory["last"].tolist() == [3.0] * 3
    assert float(env.total) == 18.0 and env.common_step_counter == 3
    assert [o.tolist()[0] for o in outs] == [0.5, 1.5, 3.0]


def test_a_tensor_rebound_outside_the_step_is_put_back_before_the_next_one():
    env = Toy()
    graph = StepGraph(env, env.step, warmup=0, emulate=True)
    graph(torch.ones(3))
    pos = env.pos
    env.pos = torch.full((3,), 10.0)  # e.g. a reset or a loaded checkpoint
    graph(torch.ones(3))
    assert env.pos is pos and env.pos.tolist() == [11.0] * 3
    env.pos = torch.zeros(4)
    with pytest.raises(GraphUnsafe, match=r"env\.pos was replaced outside the step by \(4,\)"):
        graph(torch.ones(3))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda e: setattr(e, "pos", torch.zeros(4)), r"env\.pos: a \(3,\) torch.float32 tensor became \(4,\)"),
        (lambda e: setattr(e, "pos", torch.zeros(3, dtype=torch.int64)), r"became \(3,\) torch.int64"),
        (lambda e: setattr(e, "rate", 0.25), r"env\.rate: 0.5 became 0.25 inside the step"),
        (lambda e: setattr(e, "extra", torch.zeros(1)), r"env: the step added \['extra'\]"),
        (lambda e: setattr(e, "pos", e.memory["last"]), r"env\.pos: the step moved another attribute's tensor"),
        (lambda e: setattr(e, "pos", e.total.expand(3)), r"env\.pos: the step keeps a view of state memory"),
        (lambda e: e.memory.update(other=torch.zeros(1)), r"env\.memory: the step added \['other'\]"),
    ],
)
def test_what_a_graph_cannot_replay_is_refused_with_its_place(change, message):
    with pytest.raises(GraphUnsafe, match=message):
        _reconciled(Toy(), change)


def test_one_tensor_shared_by_two_attributes_cannot_take_two_values():
    env = Toy()
    env.alias = env.pos
    with pytest.raises(GraphUnsafe, match="one tensor would take two different values"):
        _reconciled(env, lambda e: (setattr(e, "pos", torch.ones(3)), setattr(e, "alias", torch.full((3,), 2.0))))


def test_the_counter_may_change_and_nan_stays_itself():
    env = Toy()
    env.rate = float("nan")
    _reconciled(env, lambda e: setattr(e, "common_step_counter", 7))
    assert env.common_step_counter == 7


def test_the_host_traffic_guard_sees_host_data_and_read_backs():
    from host_traffic import HostTraffic

    x = torch.ones(4)
    traffic = HostTraffic()
    with traffic:
        x * torch.as_tensor([1.0, 2.0, 3.0, 4.0])  # host data: a copy to the device on a GPU
        float(x.sum())  # a read-back: a sync
        x[:, None][x > 0]  # a data-dependent shape
        x[0] = 0.0  # a Python scalar is filled on the device: fine
    ops = sorted(op for op, _ in traffic.hits)
    assert ops == ["_local_scalar_dense", "index", "lift_fresh"]


def test_the_cuda_only_plane_solver_makes_no_host_traffic():
    # the foothold estimator takes this closed form only on CUDA, so the CPU regression run never passes it
    from host_traffic import HostTraffic

    from legged_firl.estimation.geometry import smallest_eigenpair_sym3

    a = torch.randn(16, 3, 3, generator=torch.Generator().manual_seed(0))
    traffic = HostTraffic()
    with traffic:
        smallest_eigenpair_sym3(a @ a.transpose(1, 2))
    assert not traffic.hits, dict(traffic.hits)


@pytest.mark.parametrize("task_name", ["staircase", "platform_beam"])
def test_the_scan_tasks_step_replays_as_a_graph_bit_for_bit(task_name: str):
    # the env regression's tasks are blind; these two add the actor's height scan (and, on the stairs, the
    # scan-plane estimator), which --step-graph must replay too: an emulated graph step gives the eager step
    # bit for bit through falls and resets, and reads nothing back from the device
    from host_traffic import HostTraffic

    from legged_firl.envs.locomotion_env import LocomotionEnv
    from legged_firl.envs.task import load_task

    task = load_task(task_name, [])
    eager = LocomotionEnv(task, num_envs=8, device="cpu", seed=3)
    graphed = LocomotionEnv(task, num_envs=8, device="cpu", seed=3)
    graphed.enable_step_graph(emulate=True)
    gen = torch.Generator().manual_seed(0)
    resets = 0
    with torch.inference_mode():  # as in training
        for step in range(80):
            actions = 2.0 * torch.randn(8, eager.num_actions, generator=gen)
            obs_e, rew_e, done_e, _ = eager.step(actions)
            obs_g, rew_g, done_g, _ = graphed.step(actions)
            for group in ("actor", "critic"):
                assert torch.equal(obs_e[group], obs_g[group]), f"{group} observations, step {step}"
            assert torch.equal(rew_e, rew_g) and torch.equal(done_e, done_g), f"step {step}"
            resets += int(done_e.sum())
        traffic = HostTraffic()
        with traffic:
            graphed.step(torch.ones(8, graphed.num_actions))
    assert resets > 0, "the rollout never reset a world"
    assert not traffic.hits, f"{task_name}: host traffic in the step: {dict(traffic.hits)}"


def test_an_evaluation_rollout_under_the_step_graph_gives_the_eager_episodes():
    # play.py --step-graph: the evaluation reads the step's records (torques, base path, costs, the estimator's
    # support, the reward terms) after each step; under the graph's rules those are the tensors the replay writes
    # into, so the episodes and returns must equal the eager rollout's bit for bit (here emulated on the CPU)
    import numpy as np

    from legged_firl.envs.locomotion_env import LocomotionEnv
    from legged_firl.envs.task import load_task
    from legged_firl.eval.evaluate import _rollout

    task = load_task("platform_beam", [])
    envs = [LocomotionEnv(task, num_envs=6, device="cpu", seed=5) for _ in range(2)]
    envs[1].enable_step_graph(emulate=True)
    weights = torch.randn(
        envs[0].get_observations()["actor"].shape[-1], envs[0].num_actions, generator=torch.Generator().manual_seed(1)
    )

    def policy(obs):  # deterministic in the observations: both rollouts act alike while they agree
        return (obs["actor"] @ weights).clamp(-3.0, 3.0)

    results = []
    for env in envs:
        env.set_rows(torch.full((6,), 6, dtype=torch.long))
        results.append(_rollout(env, policy, episodes=6, action_noise=0.0))
    (eager, _, returns_e), (graphed, _, returns_g) = results
    assert len(eager) == len(graphed) == 6
    assert np.array_equal(returns_e, returns_g)
    for a, b in zip(eager, graphed):
        assert (a.outcome, a.fall_reason, a.final_goal_distance_m) == (
            b.outcome,
            b.fall_reason,
            b.final_goal_distance_m,
        )
        for name in ("torque", "base_pos", "foot_force", "cost", "estimator_error_deg", "estimator_one_plane"):
            assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=name != "estimator_one_plane"), name
    assert {r.outcome for r in eager} != {"timeout"}, "no episode ended early: the test saw no reset"
