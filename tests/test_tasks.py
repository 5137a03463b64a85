"""The paper's three quadruped tasks: robots rest on ramp, step and beam; curriculum; randomisation; training."""

from __future__ import annotations

import pytest
import torch

from legged_firl.envs import curriculum
from legged_firl.envs.locomotion_env import LocomotionEnv
from legged_firl.envs.task import load_task, split_overrides

SMALL = ["terrain.num_rows=2", "terrain.num_cols=1", "randomization.observation_noise=0.0"]


def small(task: str) -> list[str]:
    """SMALL for ``task``: the beam's task file lists one width per row, so two rows need two widths."""
    return SMALL + (["terrain.params.difficulty.rows=[1.0,0.2]"] if task == "platform_beam" else [])


def _settle_at(env: LocomotionEnv, xy: torch.Tensor, seconds: float = 1.5) -> torch.Tensor:
    """Drop every world's robot at ``xy`` [N, 2] in the standing pose; return base height above ground."""
    n = env.num_envs
    qpos = env.sim.qpos0.expand(n, -1).clone()
    qpos[:, 0:2] = xy
    qpos[:, 2] = env.ground.height(xy) + env.recipe.base_height_m
    all_worlds = torch.ones(n, dtype=torch.bool)
    env.sim.reset_worlds(all_worlds, qpos, torch.zeros_like(env.sim.qvel))
    env.sim.xfrc_applied.zero_()
    for _ in range(int(seconds / env.dt)):
        env.sim.ctrl[:, env._act_idx] = env.default_joint_pos
        env.sim.step()
    assert torch.isfinite(env.sim.qpos).all()
    base = env.sim.qpos[:, :3]
    return base[:, 2] - env.ground.height(base[:, :2])


@pytest.mark.parametrize(
    "task, local_xy",
    [
        ("ramp_climb", (3.25, 4.0)),  # middle of the ramp face
        ("staircase", (3.5, 4.0)),  # on the steps
        ("platform_beam", (3.5, 5.0)),  # on the beam, over the drop
    ],
)
def test_robot_comes_to_rest_at_standing_height(task: str, local_xy: tuple[float, float]):
    env = LocomotionEnv(load_task(task, split_overrides(small(task))), num_envs=2, device="cpu", seed=0)
    tile_x0 = env.grid.starts[0, 0, 0] - 1.0 if task != "platform_beam" else env.grid.starts[0, 0, 0] - 1.5
    tile_y0 = env.grid.starts[0, 0, 1] - 4.0 if task != "platform_beam" else env.grid.starts[0, 0, 1] - 5.0
    xy = torch.tensor([[tile_x0 + local_xy[0], tile_y0 + local_xy[1]]]).expand(2, 2).clone()
    ground = env.ground.height(xy)
    if task == "platform_beam":
        assert float(ground[0]) > 0.5, "the drop point must be on the beam"
    clearance = _settle_at(env, xy)
    # Standing ANYmal-C carries its base ~0.5 m above the ground under it.
    assert ((clearance > 0.38) & (clearance < 0.65)).all(), clearance


def test_curriculum_moves_rows():
    gen = torch.Generator().manual_seed(0)
    rows = torch.tensor([0, 2, 4, 4, 0, 3])
    success = torch.tensor([True, False, True, False, False, False])
    fall = torch.tensor([False, True, False, False, True, False])
    new = curriculum.update_rows(rows, success, fall, num_rows=5, generator=gen)
    assert new[0] == 1 and new[1] == 1 and new[3] == 4 and new[4] == 0 and new[5] == 3
    assert 0 <= int(new[2]) < 5  # past the top row: a random row


def test_a_time_out_that_went_less_than_half_way_demotes():
    fall = torch.tensor([True, False, False, False])
    time_out = torch.tensor([False, True, True, False])
    covered = torch.tensor([0.0, 1.0, 3.0, 0.0])
    course = torch.full((4,), 5.0)
    assert curriculum.demotions(fall, time_out, covered, course, 0.5).tolist() == [True, True, False, False]
    assert curriculum.demotions(fall, time_out, covered, course, 0.0).tolist() == [True, False, False, False]


def test_legged_gyms_distance_rule_promotes_and_demotes_by_distance_not_outcome():
    # a fall 4 of 5 m along, a fall 1 m along, a time-out 3 m along, a time-out 1 m along, a success, a world still running
    success = torch.tensor([False, False, False, False, True, False])
    fall = torch.tensor([True, True, False, False, False, False])
    time_out = torch.tensor([False, False, True, True, False, False])
    done = success | fall | time_out
    covered = torch.tensor([4.0, 1.0, 3.0, 1.0, 5.0, 4.5])
    course = torch.full((6,), 5.0)
    down = curriculum.demotions(fall, time_out, covered, course, 0.5, every_fall=False)
    assert down.tolist() == [False, True, False, True, False, False]
    up = curriculum.promotions(success, done, covered, course, 0.5)
    assert up.tolist() == [True, False, True, False, True, False]
    assert curriculum.promotions(success, done, covered, course, 1.0).tolist() == success.tolist()
    rows = torch.full((6,), 2)
    new = curriculum.update_rows(rows, up, down, num_rows=5, generator=torch.Generator().manual_seed(0))
    assert new.tolist() == [3, 1, 3, 1, 3, 2]
    # promotion wins where a setting marks a world both ways (promote above 0.1, demote below 0.5)
    both = curriculum.update_rows(rows, torch.tensor([True] * 6), torch.tensor([True] * 6), 5, torch.Generator())
    assert both.tolist() == [3] * 6


def test_the_env_moves_rows_by_the_distance_rule_when_asked():
    # the env's end-of-step wiring: how far along its course each world ended decides its row
    from legged_firl.envs.base import StepOutcome

    def rows_after(sets: list[tuple[str, object]]) -> list[int]:
        env = LocomotionEnv(load_task("platform_beam", sets), num_envs=4, device="cpu", seed=0)
        env.rows = torch.full((4,), 3)
        course = torch.linalg.norm(env.goal[:, :2] - env.start_xy, dim=-1)
        covered = torch.tensor([0.6, 0.2, 0.7, 0.9])  # a fall, a fall, a time-out, a world still walking
        no = torch.zeros(4, dtype=torch.bool)
        fall, time_out = torch.tensor([True, True, False, False]), torch.tensor([False, False, True, False])
        out = StepOutcome(
            goal_dist=course * (1 - covered), success=no, fall=fall, fall_reason=torch.full((4,), -1),
            time_out=time_out, healthy=~no, done=fall | time_out,
        )  # fmt: skip
        env._end_step(env._read_state(), out)
        return env.rows.tolist()

    assert rows_after([]) == [2, 2, 3, 3]  # the task's rule: every fall demotes, a time-out past half keeps its row
    assert rows_after([("curriculum.every_fall_demotes", False)]) == [3, 2, 3, 3]  # a fall past half keeps its row
    legged_gym = [("curriculum.every_fall_demotes", False), ("curriculum.promote_above_progress", 0.5)]
    assert rows_after(legged_gym) == [4, 2, 4, 3]


def test_an_evaluation_keeps_every_episode_on_its_row():
    # play.py runs several episodes per world when --episodes exceeds --num-envs (its default: 32 worlds): each
    # must run on the row asked for; before the pin, a fall demoted the world and its next episode ran a row lower
    from legged_firl.eval.evaluate import _rollout

    task = load_task("flat", [("terrain.num_rows", 3), ("curriculum.enabled", True)])
    env = LocomotionEnv(task, num_envs=4, device="cpu", seed=0)
    env.set_rows(torch.full((4,), 2))
    gen = torch.Generator().manual_seed(0)
    records, _, _ = _rollout(env, lambda obs: 3.0 * torch.randn(4, env.num_actions, generator=gen), 12, 0.0)
    assert len(records) == 12 and sum(r.outcome == "fall" for r in records) >= 4, [r.outcome for r in records]
    assert env.rows.tolist() == [2, 2, 2, 2]
    env.reset()  # a full reset keeps pinned rows too
    assert env.rows.tolist() == [2, 2, 2, 2]


def test_randomisation_in_range_and_seeded(flat_env: LocomotionEnv):
    env = flat_env
    rc = env.task.randomization
    draws = []
    for seed in (5, 5, 6):
        env.generator.manual_seed(seed)
        env.reset()
        draws.append((env.friction.clone(), env.motor_strength.clone(), env.wind_force.clone()))
        assert ((env.friction >= rc.friction_range[0]) & (env.friction <= rc.friction_range[1])).all()
        lo, hi = rc.motor_strength_range
        assert ((env.motor_strength >= lo) & (env.motor_strength <= hi)).all()
        assert (env.wind_force.norm(dim=-1) <= rc.wind_force_n[1] + 1e-5).all()
        added = env.sim.body_mass[:, env._base_body] - env._base_mass0
        assert ((added >= rc.added_base_mass_kg[0] - 1e-4) & (added <= rc.added_base_mass_kg[1] + 1e-4)).all()
        assert torch.allclose(env.sim.geom_friction[:, env._terrain_geom, 0], env.friction)
    assert all(torch.equal(a, b) for a, b in zip(draws[0], draws[1]))
    assert not torch.equal(draws[0][0], draws[2][0])


@pytest.mark.slow
@pytest.mark.parametrize("task", ["ramp_climb", "staircase", "platform_beam"])
def test_each_task_trains_one_iteration(task: str, tmp_path):
    """train.py's own code path (plan, env, runner, checkpoint) in this interpreter: a fresh one per
    task would add ~8 s of imports each; the CLI around it is tested in test_train_play.py."""
    from legged_firl.training import TrainRequest, plan_training, train

    plan = plan_training(
        TrainRequest(task=task, num_envs=8, max_iterations=1, run_dir=str(tmp_path / task), overrides=small(task))
    )
    run_dir = train(plan)
    checkpoint = torch.load(run_dir / "model_0.pt", weights_only=True)
    assert checkpoint["iter"] == 0 and checkpoint["infos"]["task"] == task


def test_route_returns_of_the_beam_course_follow_from_the_reward():
    from legged_firl.eval.route_returns import table

    task = load_task("platform_beam")
    rows = {r["sketch"]: r for r in table(task, speed_mps=0.8, gamma=0.99)}
    rw = task.reward
    assert rows["stand until the time-out"]["discounted"] == 0.0
    straight = rows["straight to the goal"]
    # 5 m at the capped 0.8 m/s: 2 per metre plus the bonus; 0.016 m a step
    assert straight["undiscounted"] == pytest.approx(rw.progress * 5.0 + rw.success_bonus, abs=1e-6)
    assert straight["steps"] == 313
    per_step = rw.progress * 0.016
    expected = per_step * (1 - 0.99**312) / 0.01 + 0.99**312 * rw.success_bonus  # 312 full steps, a last short one
    assert straight["discounted"] == pytest.approx(expected, abs=0.02)
    half = rows["beam: fall half way"]
    assert half["undiscounted"] == pytest.approx(rw.progress * 2.5 - rw.fall_penalty, abs=1e-6)
    assert 0 < half["break_even_fall_p"] < 1
    # the detour arrives too, but its discounted value is below walking to the beam and standing there
    assert rows["detour bridge"]["undiscounted"] == pytest.approx(straight["undiscounted"], abs=1e-6)
    assert rows["detour bridge"]["discounted"] < rows["walk to the beam's entry, stand there"]["discounted"]


def test_the_decision_at_the_beams_entry_weighs_a_fall_against_standing_there():
    from legged_firl.eval.route_returns import table

    def entry_rows(fall_penalty: float) -> dict[str, dict]:
        task = load_task("platform_beam", [("reward.fall_penalty", fall_penalty)])
        return {r["sketch"]: r for r in table(task, speed_mps=0.8, gamma=0.99, from_entry=True)}

    rows = entry_rows(15.0)
    assert rows["stand at the entry until the time-out"]["discounted"] == 0.0
    cross, near = rows["from the entry over the beam to the goal"], rows["from the entry: fall 0.3 m on"]
    # the crossing from 0.3 m before the entry: the rest of the 5-m course minus what was walked to get there
    from_start = {r["sketch"]: r for r in table(load_task("platform_beam"), speed_mps=0.8, gamma=0.99)}
    walked = from_start["walk to the beam's entry, stand there"]["undiscounted"]
    assert cross["undiscounted"] == pytest.approx(from_start["straight to the goal"]["undiscounted"] - walked, abs=0.05)
    p = near["break_even_fall_p"]
    assert p == pytest.approx(cross["discounted"] / (cross["discounted"] - near["discounted"]))
    # at the break-even the two choices are worth the same; a lighter fall penalty makes setting out pay at more risk
    assert (1 - p) * cross["discounted"] + p * near["discounted"] == pytest.approx(0.0, abs=1e-9)
    assert entry_rows(5.0)["from the entry: fall 0.3 m on"]["break_even_fall_p"] > p
    # at 3 a fall half way along is worth more than standing at the entry: setting out pays at any risk
    assert entry_rows(3.0)["from the entry: fall half way"]["break_even_fall_p"] == float("inf")
