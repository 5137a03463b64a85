"""Every algorithm trains with the real rsl-rl OnPolicyRunner on the fake env, logs, saves and loads."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import pytest
import torch
from rl_fake_env import GoalOrStayEnv, PointGoalEnv, single_torch_thread  # noqa: F401 (autouse fixture)
from rsl_rl.runners import OnPolicyRunner

from legged_firl.errors import ConfigError
from legged_firl.rl.alpha import RISK_ALPHA_GROUP, add_alpha_obs, set_deploy_alpha
from legged_firl.rl.cvar import cvar_from_quantiles, cvar_of_costs
from legged_firl.rl.presets import ALGORITHMS, allowed_keys, cost_kind, help_text, make_train_cfg

SMALL = {"hidden_dims": [16, 16]}
STEPS = 8

OWN_TERMS = {
    "ppo": {"value", "surrogate", "entropy"},
    "ppo_finsler": {"value", "surrogate", "entropy"},
    "cvar_ppo": {"value", "surrogate", "kl", "kl_coef", "entropy", "return_cap", "alpha"},
    "riemannian_ppo": {"value", "surrogate", "entropy"},
    "qrl": {"value", "triangle", "surrogate", "kl", "entropy"},
    "firl": {"value", "surrogate", "kl", "kl_coef", "entropy", "alpha"},
    "anf": {"value", "surrogate", "kl", "kl_coef", "entropy", "alpha"},
    "qr_ac": {"value", "surrogate", "kl", "kl_coef", "entropy", "alpha"},
}
TAIL_TERMS = {"episode_cost_mean", "episode_cost_cvar10"}


def _runner(algo: str, overrides: dict, log_dir: Path | None, seed: int = 0) -> OnPolicyRunner:
    torch.manual_seed(seed)
    env = PointGoalEnv(num_envs=16, max_episode_length=6, seed=seed)
    cfg = make_train_cfg(algo, {**SMALL, **overrides}, num_steps_per_env=STEPS)
    with contextlib.redirect_stdout(io.StringIO()):
        return OnPolicyRunner(env, cfg, log_dir=None if log_dir is None else str(log_dir))


def _record_updates(runner: OnPolicyRunner) -> list[dict[str, float]]:
    records: list[dict[str, float]] = []
    update = runner.alg.update

    def recording_update() -> dict[str, float]:
        loss_dict = update()
        records.append(loss_dict)
        return loss_dict

    runner.alg.update = recording_update  # type: ignore[method-assign]
    return records


CASES = [(algo, {}) for algo in ALGORITHMS] + [
    ("firl", {"cvar_estimator": "rockafellar_uryasev"}),
    ("firl", {"cvar_estimator": "batch", "risk_mode": "distorted_gae"}),
]


@pytest.mark.parametrize(("algo", "overrides"), CASES, ids=[f"{a}-{o.get('cvar_estimator', '')}" for a, o in CASES])
def test_trains_logs_saves_and_loads(algo: str, overrides: dict, tmp_path: Path) -> None:
    runner = _runner(algo, overrides, tmp_path)
    records = _record_updates(runner)
    with contextlib.redirect_stdout(io.StringIO()):
        runner.learn(2)
    assert len(records) == 2
    expected = set(OWN_TERMS[algo]) | TAIL_TERMS
    if overrides.get("cvar_estimator") == "rockafellar_uryasev":
        expected.add("var_head")
    for loss_dict in records:
        assert expected <= set(loss_dict), f"missing {expected - set(loss_dict)}"
        assert all(torch.isfinite(torch.tensor(v)) for v in loss_dict.values()), loss_dict
    params = [*runner.alg.actor.parameters(), *runner.alg.critic.parameters()]
    assert all(torch.isfinite(p).all() for p in params)
    assert any(tmp_path.glob("events.out.tfevents*"))

    path = tmp_path / "model_test.pt"
    runner.save(str(path))
    fresh = _runner(algo, overrides, None, seed=1)
    before = {k: v.clone() for k, v in fresh.alg.actor.state_dict().items()}
    fresh.load(str(path))
    for key, value in runner.alg.actor.state_dict().items():
        assert torch.equal(fresh.alg.actor.state_dict()[key], value)
    for key, value in runner.alg.critic.state_dict().items():
        assert torch.equal(fresh.alg.critic.state_dict()[key], value)
    assert any(not torch.equal(before[k], v) for k, v in runner.alg.actor.state_dict().items())
    assert fresh.current_learning_iteration == runner.current_learning_iteration
    if hasattr(runner.alg, "env_steps"):
        assert fresh.alg.env_steps == runner.alg.env_steps == 2 * 16 * STEPS


def test_episode_cost_tails_match_a_manual_count(tmp_path: Path) -> None:
    runner = _runner("ppo", {}, tmp_path)
    records = _record_updates(runner)
    env = runner.env
    step = env.step
    seen: list[tuple[torch.Tensor, torch.Tensor]] = []

    def recording_step(actions: torch.Tensor):  # type: ignore[no-untyped-def]
        out = step(actions)
        seen.append((out[3]["yardstick_cost"].clone(), out[2].clone()))
        return out

    env.step = recording_step  # type: ignore[method-assign]
    with contextlib.redirect_stdout(io.StringIO()):
        runner.learn(1)
    running = torch.zeros(env.num_envs)
    finished: list[float] = []
    for cost, done in seen:
        running += cost
        finished += running[done].tolist()
        running[done] = 0.0
    assert finished, "the fake env must end episodes within one iteration"
    costs = torch.tensor(finished)
    assert records[0]["episode_cost_mean"] == pytest.approx(costs.mean().item(), rel=1e-5)
    assert records[0]["episode_cost_cvar10"] == pytest.approx(cvar_of_costs(costs, 0.1).item(), rel=1e-5)


def test_no_finished_episode_reports_no_tail(tmp_path: Path) -> None:
    runner = _runner("ppo", {}, tmp_path)
    runner.env.max_episode_length = 10_000
    runner.env.step = _no_ends(runner.env.step)  # type: ignore[method-assign]
    records = _record_updates(runner)
    with contextlib.redirect_stdout(io.StringIO()):
        runner.learn(1)
    assert not TAIL_TERMS & set(records[0])


def _no_ends(step):  # type: ignore[no-untyped-def]
    def step_without_ends(actions: torch.Tensor):  # type: ignore[no-untyped-def]
        obs, rewards, dones, extras = step(actions)
        return obs, rewards, torch.zeros_like(dones), {**extras, "time_outs": torch.zeros_like(dones)}

    return step_without_ends


def test_riemannian_ppo_scales_advantages_by_metric(tmp_path: Path) -> None:
    runner = _runner("riemannian_ppo", {}, None)
    alg = runner.alg
    obs = runner.env.get_observations()
    with torch.inference_mode():
        for _ in range(STEPS):
            obs, rewards, dones, extras = runner.env.step(alg.act(obs))
            extras = {**extras, "metric_scale": torch.where(torch.arange(16) < 8, 1.0, 0.0)}
            alg.process_env_step(obs, rewards, dones, extras)
        alg.compute_returns(obs)
    advantages = alg.storage.advantages[..., 0]  # [T, N]
    # Zero metric on envs 8..15: their scaled advantages all collapse to one normalised value.
    assert torch.allclose(advantages[:, 8:], advantages[0, 8].expand(STEPS, 8), atol=1e-5)
    assert advantages[:, :8].std() > 0.1


def test_alpha_conditioned_training_and_deploy(tmp_path: Path) -> None:
    runner = _runner("firl", {"alpha_range": [0.05, 0.5]}, tmp_path)
    with contextlib.redirect_stdout(io.StringIO()):
        runner.learn(2)
    alg = runner.alg
    stored_alpha = alg.storage.observations[RISK_ALPHA_GROUP]  # [T, N, 1]
    assert stored_alpha.min() >= 0.05 and stored_alpha.max() <= 0.5 and stored_alpha.std() > 0
    assert RISK_ALPHA_GROUP in runner.cfg["obs_groups"]["actor"]
    assert RISK_ALPHA_GROUP in runner.cfg["obs_groups"]["critic"]

    env_obs = runner.env.get_observations()
    alphas = torch.linspace(0.05, 0.5, 16)
    with torch.inference_mode():
        conditioned = add_alpha_obs(env_obs, alphas)
        # The critic's CVaR uses each env's α.
        expected = cvar_from_quantiles(alg.critic.quantiles(conditioned), alphas)
        assert torch.allclose(alg.critic(conditioned)[:, 0], expected, atol=1e-6)

    # Play-style: a reloaded policy, α chosen at deployment, env obs without the α group.
    path = tmp_path / "model.pt"
    runner.save(str(path))
    player = _runner("firl", {"alpha_range": [0.05, 0.5]}, None, seed=4)
    player.load(str(path))
    policy = player.get_inference_policy()
    with torch.inference_mode():
        set_deploy_alpha(policy, 0.3)
        implicit = policy(env_obs)
        explicit = policy(add_alpha_obs(env_obs, 0.3))
        set_deploy_alpha(player.alg, 0.05)
        cautious = policy(env_obs)
    assert torch.equal(implicit, explicit)
    assert not torch.allclose(implicit, cautious)
    with pytest.raises(ConfigError, match="trained for alpha in"):
        set_deploy_alpha(policy, 0.9)
    with pytest.raises(ConfigError, match="must be in"):
        set_deploy_alpha(policy, 0.0)
    with pytest.raises(ConfigError, match="not trained alpha-conditioned"):
        set_deploy_alpha(_runner("firl", {}, None).get_inference_policy(), 0.1)


def test_presets_shape_and_matched_networks() -> None:
    cfgs = {algo: make_train_cfg(algo) for algo in ALGORITHMS}
    for algo, cfg in cfgs.items():
        assert cfg["actor"]["hidden_dims"] == cfg["critic"]["hidden_dims"] == [256, 128, 64]
        assert cfg["actor"]["activation"] == "elu" and cfg["actor"]["obs_normalization"] is True
        assert cfg["algorithm"]["learning_rate"] == 3e-4 and cfg["algorithm"]["num_learning_epochs"] == 5
        assert cfg["obs_groups"] == {"actor": ["actor"], "critic": ["critic"]}
        assert cfg["num_steps_per_env"] == 24 and cfg["save_interval"] == 50
        assert cost_kind(algo) in ("isotropic", "finsler", "anf")
    assert cfgs["firl"]["critic"]["class_name"].endswith(":QuantileCritic")
    assert cfgs["ppo"]["critic"]["class_name"] == "rsl_rl.models:MLPModel"
    assert cfgs["qr_ac"]["algorithm"]["kl_coef_start"] == 0.0
    assert cfgs["firl"]["algorithm"]["kl_coef_start"] == 0.1
    assert (cost_kind("firl"), cost_kind("anf"), cost_kind("ppo")) == ("finsler", "anf", "isotropic")
    assert make_train_cfg("firl", {"algo.alpha": 0.2})["algorithm"]["alpha"] == 0.2
    for algo in ("firl", "anf", "qr_ac"):  # TD(λ) atom targets and soft risk by default, both switchable
        assert cfgs[algo]["algorithm"]["critic_lambda"] == 0.95
        assert make_train_cfg(algo, {"critic_lambda": 0.0})["algorithm"]["critic_lambda"] == 0.0
    for algo in ("firl", "anf", "qr_ac", "cvar_ppo"):
        assert cfgs[algo]["algorithm"]["soft_risk_fraction"] == 0.8
    assert all(cfg["algorithm"]["max_std"] is None for cfg in cfgs.values())
    assert cfgs["ppo"]["algorithm"]["entropy_coef"] == 0.01 and "soft_risk_fraction" not in cfgs["ppo"]["algorithm"]
    assert all(f"{algo}:" in help_text() for algo in ALGORITHMS)


def test_config_errors() -> None:
    with pytest.raises(ConfigError, match=r"^algo\.alpha=1\.5 is not allowed; must be in \(0, 1\]$"):
        make_train_cfg("firl", {"alpha": 1.5})
    with pytest.raises(ConfigError, match="unknown key 'algo.bogus'.*alpha"):
        make_train_cfg("firl", {"bogus": 1})
    with pytest.raises(ConfigError, match="unknown key 'algo.alpha'"):
        make_train_cfg("ppo", {"alpha": 0.1})  # ppo has no risk level
    with pytest.raises(ConfigError, match="unknown algorithm 'sac'; allowed: firl, ppo"):
        make_train_cfg("sac")
    with pytest.raises(ConfigError, match="unknown algorithm"):
        cost_kind("sac")
    with pytest.raises(ConfigError, match="cvar_estimator"):
        make_train_cfg("firl", {"cvar_estimator": "median"})
    with pytest.raises(ConfigError, match="alpha_range"):
        make_train_cfg("firl", {"alpha_range": [0.5, 0.1]})
    with pytest.raises(ConfigError, match="learning_rate"):
        make_train_cfg("ppo", {"learning_rate": "fast"})
    with pytest.raises(ConfigError, match=r"algo.soft_risk_fraction=1.5 is not allowed; must be in \[0, 1\]"):
        make_train_cfg("cvar_ppo", {"soft_risk_fraction": 1.5})
    with pytest.raises(ConfigError, match=r"algo.soft_risk_delay=0.8 is not allowed; must be below .*=0.8"):
        make_train_cfg("firl", {"soft_risk_delay": 0.8})
    with pytest.raises(ConfigError, match=r"algo.soft_risk_delay=-0.1 is not allowed; must be in \[0, 1\]"):
        make_train_cfg("cvar_ppo", {"soft_risk_delay": -0.1})
    with pytest.raises(ConfigError, match=r"algo.cap_step=0.0 is not allowed; must be in \(0, 1\]"):
        make_train_cfg("cvar_ppo", {"cap_step": 0})
    assert "triangle_coef" in allowed_keys("qrl") and "alpha" not in allowed_keys("ppo")


def test_kl_anneal_is_a_fraction_of_the_planned_run() -> None:
    """β_KL 0.1 → 0 over kl_anneal_fraction of the iterations FirlRunner.learn was asked for."""
    from legged_firl.rl.runner import FirlRunner

    torch.manual_seed(0)
    env = PointGoalEnv(num_envs=16, max_episode_length=6, seed=0)
    cfg = make_train_cfg("firl", {**SMALL, "num_quantiles": 10, "kl_anneal_fraction": 0.25}, num_steps_per_env=STEPS)
    with contextlib.redirect_stdout(io.StringIO()):
        runner = FirlRunner(env, cfg, log_dir=None)
        records = _record_updates(runner)
        runner.learn(8)
    assert [r["kl_coef"] for r in records] == pytest.approx([0.1, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ConfigError, match=r"algo.kl_anneal_fraction=0.0 is not allowed; must be in \(0, 1\]"):
        make_train_cfg("firl", {"kl_anneal_fraction": 0})


def _trap_runner(algo: str, log_dir: Path, seed: int = 0, overrides: dict | None = None):  # type: ignore[no-untyped-def]
    from legged_firl.rl.runner import FirlRunner

    torch.manual_seed(seed)
    atoms = {"num_quantiles": 10} if algo == "firl" else {}
    cfg = make_train_cfg(algo, {**SMALL, **atoms, **(overrides or {})}, num_steps_per_env=STEPS)
    with contextlib.redirect_stdout(io.StringIO()):
        return FirlRunner(GoalOrStayEnv(num_envs=16), cfg, log_dir=str(log_dir))


def _assert_same(a: object, b: object, where: str) -> None:
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), where
        for key in a:
            _assert_same(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{where}[{i}]")
    else:
        assert a == b, (where, a, b)


@pytest.mark.parametrize("algo", ["cvar_ppo", "firl"])
def test_resume_continues_the_cap_and_the_soft_risk_schedule(
    algo: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """4 iterations vs 2 + resume for 2: the same weights, optimiser, cap, per-env headroom and α at
    every iteration (α: 1 → 0.1 over 80 % of the planned 4 iterations: 1, 0.719, 0.438, 0.156)."""
    from legged_firl.rl.runner import FirlRunner, TrainingStopped

    whole = _trap_runner(algo, tmp_path / "whole")
    whole_records = _record_updates(whole)
    with contextlib.redirect_stdout(io.StringIO()):
        whole.learn(4)
    iteration_logged = FirlRunner.iteration_logged

    def stop_after_iteration_1(self: FirlRunner, it: int) -> None:
        if it == 1:
            self.stop_requested = True
        iteration_logged(self, it)

    monkeypatch.setattr(FirlRunner, "iteration_logged", stop_after_iteration_1)
    split = _trap_runner(algo, tmp_path / "split")
    split_records = _record_updates(split)
    with contextlib.redirect_stdout(io.StringIO()), pytest.raises(TrainingStopped):
        split.learn(4)
    split.save(str(tmp_path / "model_1.pt"))
    monkeypatch.undo()
    resumed = _trap_runner(algo, tmp_path / "resumed", seed=5)
    resumed_records = _record_updates(resumed)
    resumed.load(str(tmp_path / "model_1.pt"))
    with contextlib.redirect_stdout(io.StringIO()):
        resumed.learn(2)

    alphas = [r["alpha"] for r in whole_records]
    anneal_steps = 0.8 * 4 * 16 * STEPS
    assert alphas == pytest.approx([1.0 - 0.9 * k * 16 * STEPS / anneal_steps for k in range(4)])
    assert [r["alpha"] for r in split_records + resumed_records] == alphas
    _assert_same(whole.alg.save(), resumed.alg.save(), "alg")
    _assert_same(whole.alg._budget.budget, resumed.alg._budget.budget, "budget")
    _assert_same(whole.alg._budget.fresh, resumed.alg._budget.fresh, "fresh")
    if algo == "cvar_ppo":
        assert bool(resumed.alg.cap_ready) and whole_records[-1]["return_cap"] == resumed_records[-1]["return_cap"]


def _capped_rollout(alpha: float, cap: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One rollout of cvar_ppo with the cap fixed at ``cap``: raw rewards, dones, stored rewards ``[T, N]``."""
    torch.manual_seed(0)
    env = GoalOrStayEnv(num_envs=8, goal_distance=1.5, horizon=3)
    cfg = make_train_cfg("cvar_ppo", {**SMALL, "alpha": alpha}, num_steps_per_env=STEPS)
    with contextlib.redirect_stdout(io.StringIO()):
        runner = OnPolicyRunner(env, cfg, log_dir=None)
    alg = runner.alg
    alg.return_cap.fill_(cap)
    alg.cap_ready.fill_(True)
    raw, dones = [], []
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(STEPS):
            obs, rewards, done, extras = env.step(alg.act(obs))
            alg.process_env_step(obs, rewards, done, extras)
            raw.append(rewards)
            dones.append(done)
    return torch.stack(raw), torch.stack(dones), alg.storage.rewards[..., 0].clone()


def test_return_capping_pays_each_episode_min_of_its_return_and_the_cap() -> None:
    """Σ_t r̃_t over an episode = min(Σ_t r_t, C); at α = 1 the rewards are the env's."""
    cap = 0.5
    raw, dones, capped = _capped_rollout(0.1, cap)
    finished = 0
    for env in range(raw.shape[1]):
        start = 0
        for t in range(raw.shape[0]):
            if dones[t, env]:
                episode = slice(start, t + 1)
                torch.testing.assert_close(capped[episode, env].sum(), raw[episode, env].sum().clamp(max=cap))
                start, finished = t + 1, finished + 1
    assert finished >= 8 and (capped != raw).any()
    raw, _, stored = _capped_rollout(1.0, cap)
    torch.testing.assert_close(stored, raw)


def _moved_cap(min_cap: float | str, returns: float) -> tuple[float, bool, float]:
    """cvar_ppo's cap before any episode ended (and whether it applies), then after one rollout in which
    every episode ended with ``returns``."""
    alg = _runner("cvar_ppo", {"min_cap": min_cap}, None).alg
    before, ready = float(alg.return_cap), bool(alg.cap_ready)
    alg._ended.fill_(True)
    alg._ended_return.fill_(returns)
    alg._move_cap()
    return before, ready, float(alg.return_cap)


def test_the_cap_starts_at_its_minimum_and_never_falls_below_it() -> None:
    """Mead et al.'s C_M: C starts at C_M and C ← max(C + 0.2·(q̂ − C), C_M); with no floor C = q̂ first."""
    assert _moved_cap(0.0, -5.0) == (0.0, True, 0.0)  # every episode failed: the cap stays at the floor
    assert _moved_cap(-2.0, -5.0) == (-2.0, True, -2.0)
    assert _moved_cap(-2.0, 5.0) == pytest.approx((-2.0, True, -2.0 + 0.2 * 7.0))  # and rises toward q̂
    assert _moved_cap("none", -5.0) == (0.0, False, -5.0)  # no floor: no cap until an episode ends, then q̂
    with pytest.raises(ConfigError, match=r"algo.min_cap='x' is not allowed; allowed: a finite number, or none"):
        make_train_cfg("cvar_ppo", {"min_cap": "x"})


@pytest.mark.parametrize("algo", ["ppo", "firl", "cvar_ppo"])
def test_max_std_caps_the_action_std_of_every_algorithm(algo: str) -> None:
    runner = _runner(algo, {"max_std": 0.3, "entropy_coef": 1.0}, None)
    with contextlib.redirect_stdout(io.StringIO()):
        runner.learn(2)
    std = runner.alg.get_policy().distribution.std_param
    assert float(std.detach().max()) == pytest.approx(0.3)  # the bonus of 1.0 pushed it up against the ceiling
    free = _runner(algo, {"entropy_coef": 1.0}, None)
    with contextlib.redirect_stdout(io.StringIO()):
        free.learn(2)
    assert float(free.alg.get_policy().distribution.std_param.detach().min()) > 0.3
    with pytest.raises(ConfigError, match=r"algo.max_std=0(\.0)? is not allowed; must be > 0"):
        make_train_cfg(algo, {"max_std": 0})


@pytest.mark.parametrize("algo", ["ppo", "firl"])
def test_min_std_keeps_the_action_std_up(algo: str) -> None:
    runner = _runner(algo, {"init_std": 0.2, "min_std": 0.3, "entropy_coef": 0.0}, None)
    with contextlib.redirect_stdout(io.StringIO()):
        runner.learn(2)
    assert float(runner.alg.get_policy().distribution.std_param.detach().min()) == pytest.approx(0.3)
    free = _runner(algo, {"init_std": 0.2, "entropy_coef": 0.0}, None)
    with contextlib.redirect_stdout(io.StringIO()):
        free.learn(2)
    assert float(free.alg.get_policy().distribution.std_param.detach().max()) < 0.3  # Adam moves it < 0.05 here
    with pytest.raises(ConfigError, match=r"algo.min_std=0.6 is not allowed; must be at most algo.max_std=0.5"):
        make_train_cfg(algo, {"min_std": 0.6, "max_std": 0.5})
    with pytest.raises(ConfigError, match=r"algo.min_std=-1(\.0)? is not allowed; must be > 0"):
        make_train_cfg(algo, {"min_std": -1})


def test_compile_mode_compiles_actor_and_critic_and_trains() -> None:
    """rsl-rl's torch_compile_mode through algo.compile_mode (on the CPU: inductor, about half a minute)."""
    assert make_train_cfg("ppo")["torch_compile_mode"] is None
    assert make_train_cfg("ppo", {"compile_mode": "none"})["torch_compile_mode"] is None
    runner = _runner("ppo", {"compile_mode": "default"}, None)
    assert isinstance(runner.alg.actor, torch._dynamo.eval_frame.OptimizedModule)
    assert isinstance(runner.alg.critic, torch._dynamo.eval_frame.OptimizedModule)
    with contextlib.redirect_stdout(io.StringIO()):
        runner.learn(2)
    assert all(torch.isfinite(p).all() for p in runner.alg.get_policy().parameters())
    with pytest.raises(
        ConfigError, match=r"algo.compile_mode='reduce-overhead' is not allowed; allowed: none, default"
    ):
        make_train_cfg("ppo", {"compile_mode": "reduce-overhead"})


def test_soft_risk_delay_holds_alpha_at_one_then_moves_linearly() -> None:
    from legged_firl.rl.soft_risk import soft_risk_alpha

    # ν·S = 80, δ·S = 40: α = 1 up to 40 env steps, then linear to the target at 80, the target after
    assert [soft_risk_alpha(0.1, s, 80.0, 40.0) for s in (0.0, 40.0, 60.0, 80.0, 100.0)] == pytest.approx(
        [1.0, 1.0, 0.55, 0.1, 0.1]
    )
    # without a delay it is Greenberg et al.'s schedule
    assert soft_risk_alpha(0.1, 20.0, 80.0) == pytest.approx(1.0 - 0.9 * 0.25)
    assert make_train_cfg("cvar_ppo", {"soft_risk_delay": 0.4})["algorithm"]["soft_risk_delay"] == 0.4
    assert make_train_cfg("firl")["algorithm"]["soft_risk_delay"] == 0.0
