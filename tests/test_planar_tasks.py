"""The paper's MuJoCo tasks (App. K, L.1, L.2): planar Hopper / Walker2d / HalfCheetah on slopes and in wind.

Every hopper env here shares one compiled model's kernels (gravity and wind are data, not code),
so only the first build pays for warp's compile; Walker2d and HalfCheetah compile in their
one-iteration trainings.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from legged_firl.config import from_dict, to_dict
from legged_firl.cost import beta
from legged_firl.envs.base import FALL_REASONS, EvalEnv, StepRecord
from legged_firl.envs.kinds import config_class
from legged_firl.envs.planar_env import PlanarEnv, build_planar_model, slope_gravity
from legged_firl.envs.planar_task import PlanarTaskConfig
from legged_firl.envs.task import load_task
from legged_firl.errors import ConfigError, InputError

PLANAR_TASKS = ("sloped_hopper_12", "sloped_walker2d_5", "sloped_halfcheetah_5", "hopper_wind", "hopper_gust")
N = 4


def _env(name: str, overrides: list[tuple[str, object]] | None = None) -> PlanarEnv:
    return PlanarEnv(load_task(name, overrides), num_envs=N, device="cpu", seed=0)


@pytest.fixture(scope="module")
def hopper_slope() -> PlanarEnv:
    """SlopedHopper-12°."""
    return _env("sloped_hopper_12")


@pytest.fixture(scope="module")
def hopper_level() -> PlanarEnv:
    """The 0° control: hopper_wind with the wind off."""
    return _env("hopper_wind", [("wind.force_n", 0.0)])


@pytest.fixture(scope="module")
def hopper_lateral() -> PlanarEnv:
    """hopper_wind as shipped: the paper's constant +y 50 N."""
    return _env("hopper_wind")


@pytest.fixture(scope="module")
def hopper_headwind() -> PlanarEnv:
    """hopper_gust's −x 50 N blowing all the time, for a clean with/without comparison."""
    return _env("hopper_gust", [("wind.gust_mean_interval_s", 0.0)])


def _reset(env: PlanarEnv, seed: int = 3) -> None:
    env.generator.manual_seed(seed)
    env.reset()


def _rollout_qpos(env: PlanarEnv, steps: int) -> torch.Tensor:
    """qpos after each of ``steps`` zero-action env steps from a seeded reset. [steps, N, nq]"""
    _reset(env)
    out = []
    for _ in range(steps):
        env.step(torch.zeros(env.num_envs, env.num_actions))
        out.append(env.sim.qpos.clone())
    return torch.stack(out)


# ------------------------------------------------------------------------------------ registry
@pytest.mark.parametrize("name", PLANAR_TASKS)
def test_task_loads_and_round_trips(name: str):
    task = load_task(name)
    assert isinstance(task, PlanarTaskConfig) and task.env == "planar"
    # play.py rebuilds the task from the checkpoint's plain dict
    assert from_dict(config_class(task.env), to_dict(task), "") == task
    gravity = build_planar_model(task).opt.gravity
    assert gravity == pytest.approx(slope_gravity(task.slope_deg), abs=1e-9)


def test_slope_gravity_pulls_toward_minus_x():
    g = slope_gravity(12.0)
    assert g[0] == pytest.approx(-9.81 * math.sin(math.radians(12.0)))
    assert g[2] == pytest.approx(-9.81 * math.cos(math.radians(12.0)))
    assert g[0] < 0 and g[1] == 0.0


def test_bad_values_are_config_errors():
    with pytest.raises(ConfigError, match="model"):
        load_task("sloped_hopper_12", [("model", "ant")])
    with pytest.raises(ConfigError, match="angle_range_rad"):
        load_task("sloped_hopper_12", [("healthy.angle_range_rad", [0.2, -0.2])])
    with pytest.raises(ConfigError, match="wind.direction"):
        load_task("hopper_wind", [("wind.direction", [0.0, 0.0, 0.0])])
    with pytest.raises(ConfigError, match="unknown key"):
        load_task("hopper_wind", [("wind.speed", 3.0)])


# ------------------------------------------------------------------------------- train / play
@pytest.mark.slow
@pytest.mark.parametrize("name", ["sloped_hopper_12", "sloped_walker2d_5", "sloped_halfcheetah_5", "hopper_wind"])
def test_task_trains_one_iteration(name: str, tmp_path: Path):
    """train.py's and play.py's own code paths in this interpreter (a fresh one per task would add
    ~8 s of imports each; their CLIs are tested in test_train_play.py)."""
    from legged_firl.eval.evaluate import PlayRequest, play
    from legged_firl.training import TrainRequest, plan_training, train

    run_dir = train(plan_training(TrainRequest(task=name, num_envs=8, max_iterations=1, run_dir=str(tmp_path / "run"))))
    assert (run_dir / "model_0.pt").is_file()
    config = json.loads((run_dir / "config.json").read_text())
    assert config["task"]["env"] == "planar" and config["task"]["name"] == name
    if name == "sloped_hopper_12":  # play.py reads the same env protocol as the legged tasks

        def two_episodes(checkpoint: Path, folder: str, *overrides: str) -> dict:
            out = str(tmp_path / folder)
            return play(
                PlayRequest(checkpoint=str(checkpoint), episodes=2, out=out, num_envs=2, overrides=[*overrides])
            )

        out = tmp_path / "eval"
        metrics = two_episodes(run_dir / "model_0.pt", "eval", "eval.added_mass_frac=0.1")
        assert metrics == json.loads((out / "metrics.json").read_text())
        assert metrics["episodes"] == 2 and metrics["evaluation"]["difficulty"] == 12.0
        assert 0.3 < metrics["evaluation"]["added_base_mass_kg"] < 0.45  # 10 % of the 3.7-kg torso
        assert math.isfinite(metrics["energy_per_m"]) and metrics["cvar_impact_force"] >= 0.0
        # App. K's energy ∫‖u‖² dt is reported beside the mechanical energy.
        control = metrics["control_energy"]
        assert control["mean"] > 0.0 and control["cvar"] >= control["mean"]
        assert metrics["evaluation"]["policy"] == "mean"
        # The policy as it trained: actions sampled from its Gaussian (init_std 0.5), other episodes.
        sampled = two_episodes(run_dir / "model_0.pt", "sampled", "eval.added_mass_frac=0.1", "eval.stochastic=true")
        assert sampled["evaluation"]["policy"] == "stochastic"
        assert (tmp_path / "sampled" / "episodes.csv").read_text() != (out / "episodes.csv").read_text()
        returns = sampled["training_return"]
        assert returns["cost_kind"] == "isotropic" and returns["cvar"] <= returns["mean"]  # trained with --algo ppo
        # One ruler: the same policy, recorded as trained with cost.eta=0 (an η sweep's point), is
        # scored with the task file's cost (η = 1) and so gets the same yardstick figures.
        ckpt = torch.load(run_dir / "model_0.pt", map_location="cpu", weights_only=False)
        assert ckpt["infos"]["task_config"]["cost"]["eta"] == 1.0
        ckpt["infos"]["task_config"]["cost"]["eta"] = 0.0
        torch.save(ckpt, tmp_path / "eta0.pt")
        scored = [
            two_episodes(path, f"ruler{i}") for i, path in enumerate((run_dir / "model_0.pt", tmp_path / "eta0.pt"))
        ]
        assert [m["yardstick"] for m in scored] == [{"source": "task file", "cost": scored[0]["yardstick"]["cost"]}] * 2
        assert scored[1]["yardstick"]["cost"]["eta"] == 1.0 and scored[1]["yardstick"]["cost"]["kind"] == "finsler"
        assert scored[1]["cvar_cost"] == scored[0]["cvar_cost"] and scored[1]["mean_cost"] == scored[0]["mean_cost"]
        # An evaluation-time cost.* override changes the ruler itself.
        moved = two_episodes(run_dir / "model_0.pt", "ruler_eta2", "cost.eta=2.0")
        assert moved["yardstick"]["cost"]["eta"] == 2.0


# ------------------------------------------------------------------------------------ physics
def test_unactuated_hopper_slides_downhill(hopper_slope: PlanarEnv, hopper_level: PlanarEnv):
    """Zero controls, no terminations: on 12° the torso moves toward −x, on level ground it stays put."""
    drift = {}
    for env in (hopper_slope, hopper_level):
        _reset(env)
        x0 = env.sim.qpos[:, env.root_qpos["x"]].clone()
        env.sim.ctrl.zero_()
        velocities = []
        for _ in range(40):  # 0.32 s, before the torso reaches the floor
            env.sim.step()
            velocities.append(env.sim.qvel[:, env.root_dof["x"]].clone())
        drift[env.task.slope_deg] = (env.sim.qpos[:, env.root_qpos["x"]] - x0, torch.stack(velocities))
    dx_slope, v_slope = drift[12.0]
    dx_level, v_level = drift[0.0]
    assert (dx_slope < -0.05).all(), dx_slope
    assert (v_slope[-1] < -0.2).all(), v_slope[-1]
    assert (dx_level.abs() < 0.2 * dx_slope.abs()).all(), (dx_level, dx_slope)


def test_finsler_cost_in_the_physical_frame(hopper_slope: PlanarEnv, hopper_level: PlanarEnv):
    """Airborne hoppers moving up and down the slope: the yardstick is eq. 4 in the gravity-aligned frame.

    With the slope-frame velocity (vx, vz): v_world = (c·vx − s·vz, 0, s·vx + c·vz), energy
    sqrt(v_world^T diag(1, 1, 2) v_world) and uphill drift β(θ)·max(0, vx), as vx is the speed along
    the uphill direction; no lateral, impact or curvature terms in the air.
    """
    for env in (hopper_slope, hopper_level):
        _reset(env)
        n = env.num_envs
        qpos = env.sim.qpos0.expand(n, -1).clone()
        qpos[:, env.root_qpos["z"]] = 1.5  # airborne: no impact feature
        qvel = torch.zeros_like(env.sim.qvel)
        qvel[:, env.root_dof["x"]] = torch.tensor([1.0, -1.0, 0.5, 0.0])
        qvel[:, env.root_dof["z"]] = torch.tensor([0.0, 0.0, 0.5, -0.5])
        env.sim.reset_worlds(torch.ones(n, dtype=torch.bool), qpos, qvel)
        _, _, done, extras = env.step(torch.zeros(n, env.num_actions))
        assert not done.any()
        theta = math.radians(env.task.slope_deg)
        c, s = math.cos(theta), math.sin(theta)
        vx, vz = env.sim.qvel[:, env.root_dof["x"]], env.sim.qvel[:, env.root_dof["z"]]
        wx, wz = c * vx - s * vz, s * vx + c * vz
        energy = torch.sqrt(wx**2 + 2.0 * wz**2)
        drift = beta(torch.tensor(theta), 1.0) * vx.clamp(min=0.0)
        assert torch.allclose(extras["yardstick_cost"], (energy + drift) * env.dt, rtol=1e-4), env.task.slope_deg
        if env.task.slope_deg > 0:  # the same speed costs more up the slope than down it
            assert float(extras["yardstick_cost"][0]) > float(extras["yardstick_cost"][1])


# --------------------------------------------------------------------------------------- wind
def test_wind_shows_in_applied_forces(hopper_lateral: PlanarEnv, hopper_headwind: PlanarEnv):
    for env, expected in ((hopper_lateral, [0.0, 50.0, 0.0]), (hopper_headwind, [-50.0, 0.0, 0.0])):
        _reset(env)
        env.step(torch.zeros(env.num_envs, env.num_actions))
        applied = env.sim.xfrc_applied[:, env.torso_body]  # [N, 6]
        live = env.episode_length_buf > 0  # worlds just reset have their forces cleared until the next step
        assert torch.allclose(applied[live, :3], torch.tensor(expected).expand(int(live.sum()), 3), atol=1e-4)
        assert (applied[:, 3:] == 0).all()
        others = torch.cat(
            [env.sim.xfrc_applied[:, : env.torso_body], env.sim.xfrc_applied[:, env.torso_body + 1 :]], 1
        )
        assert (others == 0).all()


def test_lateral_wind_is_a_no_op_and_headwind_is_not(
    hopper_level: PlanarEnv, hopper_lateral: PlanarEnv, hopper_headwind: PlanarEnv
):
    steps = 60
    calm = _rollout_qpos(hopper_level, steps)
    lateral = _rollout_qpos(hopper_lateral, steps)
    assert torch.allclose(calm, lateral, atol=1e-6), (calm - lateral).abs().max()
    assert (hopper_lateral.episode_length_buf == steps).all()  # the unactuated hopper stands, wind or not
    headwind = _rollout_qpos(hopper_headwind, steps)
    # 50 N against 15.8 kg (0.32 g) tips the unactuated hopper over backwards within ~0.15 s
    pushed_back = (headwind - calm)[:, :, hopper_level.root_qpos["x"]].min(dim=0).values
    assert (pushed_back < -0.08).all(), pushed_back
    assert (hopper_headwind.episode_length_buf < steps).all()  # it fell and restarted


@pytest.mark.slow
def test_gusts_come_and_go():
    """hopper_gust's wind blows in 1 s gusts after calms of 2 s on average (terminations off to watch it)."""
    never_fall = [
        ("healthy.z_range_m", [-math.inf, math.inf]),
        ("healthy.angle_range_rad", [-math.inf, math.inf]),
        ("healthy.state_range", [-math.inf, math.inf]),
        ("episode_steps", 10**6),
    ]
    env = _env("hopper_gust", never_fall)
    active, forces = [], []
    for _ in range(1000):  # 8 s
        env.step(torch.zeros(N, env.num_actions))
        active.append(env.wind_active.clone())
        forces.append(env.sim.xfrc_applied[:, env.torso_body, 0].clone())
    active_t, forces_t = torch.stack(active), torch.stack(forces)  # [T, N]
    assert (env.episode_length_buf == 1000).all()
    assert torch.allclose(forces_t, torch.where(active_t, -50.0, 0.0), atol=1e-4)
    assert 0.15 < float(active_t.float().mean()) < 0.55  # expected 1 / (2 + 1)
    gust_steps = round(env.task.wind.gust_duration_s / env.dt)
    for world in range(N):
        flags = active_t[:, world].tolist()
        runs, length = [], 0
        for flag in flags + [False]:
            if flag:
                length += 1
            elif length:
                runs.append(length)
                length = 0
        complete = runs[:-1] if flags[-1] else runs
        assert complete and all(abs(r - gust_steps) <= 1 for r in complete), runs


# -------------------------------------------------------------------------------- VecEnv protocol
def test_protocol_attributes(hopper_level: PlanarEnv):
    env = hopper_level
    _reset(env)
    assert (env.num_envs, env.num_actions, env.max_episode_length) == (N, 3, 1000)
    assert env.dt == pytest.approx(0.008)
    assert env.cfg == to_dict(env.task)
    obs = env.get_observations()
    assert obs["actor"].shape == (N, 5 + 6 + 3) and obs["critic"].shape[-1] > obs["actor"].shape[-1]
    assert isinstance(env, EvalEnv)
    assert env.num_rows == 1 and env.default_eval_row == 0 and env.difficulty(0) == ("slope_deg", 0.0)
    course = env.course_map(0)
    assert course.heights_m.ndim == 2 and course.goal_xy == (8.0, 0.0)
    x0, x1, _, _ = course.extent
    assert x0 < 0.0 < 8.0 < x1
    assert env.robot_mass_kg() == pytest.approx(torch.full((N,), 15.82), abs=0.01)
    assert env.goal.shape == (N, 3) and env.start_xy.shape == (N, 2)
    env.set_rows(torch.zeros(N, dtype=torch.long))
    assert (env.episode_length_buf == 0).all()


def test_step_outcomes_and_masked_reset(hopper_level: PlanarEnv):
    """World 0 too low (height), 1 tilted (orientation), 2 past the goal (success), 3 on its last step (time-out)."""
    env = hopper_level
    _reset(env)
    n = env.num_envs
    qpos = env.sim.qpos.clone()
    qpos[0, env.root_qpos["z"]] = 0.5
    qpos[1, env.root_qpos["angle"]] = 0.5
    qpos[2, env.root_qpos["x"]] = 9.0
    env.sim.reset_worlds(torch.ones(n, dtype=torch.bool), qpos, torch.zeros_like(env.sim.qvel))
    env.prev_goal_dist[2] = env.goal[2, 0] - 9.0  # teleported: no progress reward for the jump
    env.episode_length_buf[3] = env.max_episode_length - 1
    obs, rew, done, extras = env.step(torch.full((n, env.num_actions), 0.5))

    rec = env.last_record
    assert isinstance(rec, StepRecord)
    assert done.dtype == torch.bool and rew.shape == (n,) and rew.dtype == torch.float32
    assert done.tolist() == [True, True, True, True]
    assert rec.fall.tolist() == [True, True, False, False] and rec.success.tolist() == [False, False, True, False]
    assert extras["time_outs"].tolist() == [False, False, False, True]
    assert rec.fall_reason[0] == FALL_REASONS.index("height") and rec.fall_reason[1] == FALL_REASONS.index(
        "orientation"
    )
    assert (rec.fall_reason[2:] == -1).all()
    assert float(rew[2]) > env.task.reward.success_bonus and float(rew[0]) < -env.task.reward.fall_penalty + 5
    assert (env.episode_length_buf == 0).all()  # every world finished, every world reset
    assert rec.torque.shape == (n, 3) and rec.joint_vel.shape == (n, 3) and rec.foot_force.shape == (n, 1)
    assert rec.base_pos.shape == (n, 3) and rec.roll_pitch_yaw.shape == (n, 3)
    assert (rec.estimator_error_deg == 0).all() and rec.goal_distance.shape == (n,)
    assert torch.allclose(rec.torque, 0.5 * 200.0 * torch.ones(n, 3))  # motor: gear 200 × ctrl
    assert extras["yardstick_cost"].shape == (n,) and (extras["yardstick_cost"] >= 0).all()
    assert ((extras["metric_scale"] > 0) & (extras["metric_scale"] <= 1)).all()
    log = extras["log"]
    assert all(v.ndim == 0 for v in log.values())
    assert float(log["Energy/control_sq"]) > 0.0 and float(log["Energy/mech_power"]) > 0.0

    # Masked reset: only the world that falls restarts; the others keep counting.
    qpos = env.sim.qpos.clone()
    qpos[0, env.root_qpos["z"]] = 0.5
    env.sim.reset_worlds(torch.tensor([True, False, False, False]), qpos, env.sim.qvel.clone())
    _, _, done, _ = env.step(torch.zeros(n, env.num_actions))
    assert done.tolist() == [True, False, False, False]
    assert env.episode_length_buf.tolist() == [0, 1, 1, 1]


def test_episode_energy_integrals(hopper_level: PlanarEnv):
    env = hopper_level
    _reset(env)
    u = torch.tensor([0.3, -0.2, 0.1])
    steps = 5
    for _ in range(steps):
        env.step(u.expand(N, 3))
    alive = env.episode_length_buf == steps
    assert alive.any()
    expected = steps * env.dt * float(u.square().sum())
    assert torch.allclose(env.episode_control_sq[alive], torch.tensor(expected), rtol=1e-5)
    assert (env.episode_mech_energy_j[alive] > 0).all()


def test_reset_is_seeded_and_small(hopper_level: PlanarEnv):
    env = hopper_level
    states = []
    for seed in (7, 7, 8):
        _reset(env, seed)
        states.append(env.sim.qpos.clone())
    assert torch.equal(states[0], states[1]) and not torch.equal(states[0], states[2])
    noise = (states[0] - env.sim.qpos0).abs()
    assert (noise <= env.task.reset_noise_scale + 1e-7).all() and (noise > 0).any()


def test_env_state_round_trip_continues_bit_for_bit():
    """A second env loaded with the first's state_dict continues exactly: gust timers, randomisation
    draws, episode sums, observations and the generator included (what a resumed run relies on)."""
    task = load_task("hopper_gust")
    first, second = PlanarEnv(task, num_envs=N, device="cpu", seed=0), PlanarEnv(task, num_envs=N, device="cpu", seed=9)
    actions = torch.rand(60, N, first.num_actions, generator=torch.Generator().manual_seed(1)) * 2 - 1
    for a in actions[:30]:
        first.step(a)
    second.load_state_dict(first.state_dict())
    assert torch.equal(second.get_observations()["actor"], first.get_observations()["actor"])
    for a in actions[30:]:
        obs_a, rew_a, done_a, _ = first.step(a)
        obs_b, rew_b, done_b, _ = second.step(a)
        assert (
            torch.equal(obs_a["critic"], obs_b["critic"]) and torch.equal(rew_a, rew_b) and torch.equal(done_a, done_b)
        )
    assert torch.equal(first.gust_left_s, second.gust_left_s)


def test_added_mass_fraction_loads_the_torso_at_reset(hopper_slope: PlanarEnv):
    from legged_firl.eval.evaluate import load_base_mass_fraction

    torso = hopper_slope.torso_body
    nominal = float(hopper_slope.sim.body_mass[0, torso])
    before = list(hopper_slope.task.randomization.added_base_mass_kg)
    try:
        added = load_base_mass_fraction(hopper_slope, hopper_slope.task, 0.1)
        assert added == pytest.approx(
            0.1 * hopper_slope.base_mass_kg()
        ) and hopper_slope.base_mass_kg() == pytest.approx(nominal)
        hopper_slope.set_rows(torch.zeros(hopper_slope.num_envs, dtype=torch.long))
        assert torch.allclose(hopper_slope.sim.body_mass[:, torso], torch.tensor(1.1 * nominal))
    finally:
        hopper_slope.task.randomization.added_base_mass_kg = before
        hopper_slope.set_rows(torch.zeros(hopper_slope.num_envs, dtype=torch.long))


@pytest.mark.parametrize("cost_kind", ["finsler", "isotropic"])
def test_evaluation_returns_are_the_rewards_the_learner_sees(cost_kind: str):
    """play.py's episode returns are the sums of env.step's rewards per episode, in its episode
    order; the Finsler-cost return equals them where the reward charges the Finsler cost (the planar
    cost sees the true slope, as the yardstick does) and differs where it charges another."""
    from legged_firl.eval.evaluate import _rollout

    env = PlanarEnv(
        load_task("sloped_hopper_12", [("episode_steps", 160)]), num_envs=N, device="cpu", seed=3, cost_kind=cost_kind
    )
    seen: list[torch.Tensor] = []
    ended: list[torch.Tensor] = []
    step = env.step

    def recording_step(actions: torch.Tensor):
        out = step(actions)
        seen.append(out[1].clone())
        ended.append(out[2].clone())
        return out

    env.step = recording_step  # type: ignore[method-assign]
    episodes = 6
    records, _, returns = _rollout(env, lambda obs: torch.tanh(obs["actor"][:, :3]), episodes, action_noise=0.0)
    per_world: list[list[float]] = [[] for _ in range(N)]
    running = torch.zeros(N)
    for reward, done in zip(seen, ended):
        running += reward
        for w in torch.nonzero(done).flatten().tolist():
            per_world[w].append(float(running[w]))
            running[w] = 0.0
    quota = math.ceil(episodes / N)
    expected = [r for world in per_world for r in world[:quota]][:episodes]
    assert len(records) == returns.shape[0] == episodes
    assert returns[:, 0] == pytest.approx(expected, rel=1e-5, abs=1e-3)
    if cost_kind == "finsler":
        assert returns[:, 1] == pytest.approx(returns[:, 0], rel=1e-6, abs=1e-4)
    else:
        assert abs(returns[:, 1] - returns[:, 0]).max() > 1e-2


def test_the_yardstick_is_the_task_files_cost_whatever_the_run_trained_with():
    from legged_firl.envs.task import yardstick_cost

    trained = load_task("sloped_hopper_12", [("cost.eta", 0.0), ("cost.w_lateral", 3.0)])
    ruler, source = yardstick_cost(trained)
    assert source == "task file" and to_dict(ruler) == to_dict(load_task("sloped_hopper_12").cost)
    assert (ruler.eta, trained.cost.eta) == (1.0, 0.0)
    # Evaluation-time cost.* overrides move the ruler; other keys do not touch it.
    ruler, _ = yardstick_cost(trained, [("cost.eta", 0.5), ("slope_deg", 15.0), ("eval.row", 0)])
    assert ruler.eta == 0.5 and ruler.w_lateral == load_task("sloped_hopper_12").cost.w_lateral
    # A task no longer in the registry keeps the checkpoint's own cost, and says so.
    gone = from_dict(PlanarTaskConfig, {**to_dict(trained), "name": "retired_hopper"}, "")
    ruler, source = yardstick_cost(gone)
    assert source == "checkpoint" and ruler.eta == 0.0


def test_stochastic_evaluation_takes_true_or_false():
    from legged_firl.eval.evaluate import _perturbed_task

    hopper = to_dict(load_task("sloped_hopper_12"))
    assert _perturbed_task(hopper, [("eval.stochastic", True)])[1]["stochastic"] is True
    with pytest.raises(ConfigError, match=r"eval.stochastic='yes' is not allowed; allowed: true, false"):
        _perturbed_task(hopper, [("eval.stochastic", "yes")])


def test_added_mass_in_kg_and_as_a_fraction_is_refused():
    from legged_firl.eval.evaluate import _perturbed_task

    hopper = to_dict(load_task("sloped_hopper_12"))
    with pytest.raises(ConfigError, match="give one of them"):
        _perturbed_task(hopper, [("eval.added_mass_kg", 1.0), ("eval.added_mass_frac", 0.1)])
    with pytest.raises(
        InputError, match=r"eval.added_mass_frac=-1.0 is not allowed; allowed: a number in \[-0.9, 10\]"
    ):
        _perturbed_task(hopper, [("eval.added_mass_frac", -1.0)])
