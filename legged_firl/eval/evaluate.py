"""Evaluation behind ``scripts/play.py``: episodes of a checkpoint (its mean action, or sampled with
``--set eval.stochastic=true``), metrics, plots.

Each world runs the same number of episodes (``ceil(N / worlds)``) and the first ``N`` finished
ones in world order are kept, so short episodes (falls) are not over-represented.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from legged_firl import ranges
from legged_firl.atomic import write_text_atomic
from legged_firl.config import from_dict, set_path, to_dict
from legged_firl.envs.base import FALL_REASONS, EvalEnv
from legged_firl.envs.kinds import config_class, make_env
from legged_firl.envs.task import check_no_cost_kind, split_overrides, yardstick_cost
from legged_firl.errors import ConfigError, InputError
from legged_firl.eval import metrics as metrics_mod
from legged_firl.eval import plots
from legged_firl.eval.episode import EpisodeRecord
from legged_firl.rl import presets
from legged_firl.rl.alpha import check_deploy_alpha, set_deploy_alpha
from legged_firl.rl.runner import FirlRunner, safe_torch_load
from legged_firl.sim import resolve_device

EVAL_KEYS = (
    "eval.action_noise",
    "eval.row",
    "eval.friction_scale",
    "eval.added_mass_kg",
    "eval.added_mass_frac",
    "eval.stochastic",
)
"""Evaluation-only settings accepted by ``--set`` besides task fields. ``eval.added_mass_frac``
loads the base (planar: torso) with that fraction of its own nominal mass (App. J.3's "+10 % torso
mass" is 0.1), so one setting means the same on a 3.7-kg hopper torso and on a quadruped's base.
``eval.stochastic=true`` samples the actions from the policy's Gaussian, as in training, instead of
taking its mean: the policy whose return distribution the training objectives (mean, CVaR) shape."""


@dataclass(kw_only=True)
class PlayRequest:
    """What play.py was asked to do."""

    checkpoint: str
    episodes: int = 100
    out: str | None = None
    device: str = "cpu"
    num_envs: int | None = None
    alpha: float | None = None
    video: bool = False
    """Render the first ``VIDEO_EPISODES`` episodes of world 0 to ``OUT/episodes.gif``."""
    overrides: list[str] = field(default_factory=list)
    seed: int = 1
    step_graph: bool = False
    """Replay each env step as one CUDA graph (as ``train.py --step-graph``; CUDA only)."""


def _perturbed_task(base: dict[str, Any], pairs: list[tuple[str, Any]]) -> tuple[Any, dict[str, Any]]:
    data = {k: v for k, v in base.items()}
    eval_opts: dict[str, Any] = {}
    for key, value in pairs:
        if key.startswith("eval."):
            if key not in EVAL_KEYS:
                raise ConfigError(f"--set {key}: unknown evaluation key; allowed: {', '.join(EVAL_KEYS)}")
            eval_opts[key[len("eval.") :]] = value
        elif key.startswith("algo."):
            raise ConfigError(f"--set {key}: algorithm settings cannot change at evaluation time")
        elif key == "cost.kind":
            check_no_cost_kind({"kind": value}, "--set")
        else:
            set_path(data, key, value)
    task: Any = from_dict(config_class(data.get("env", "locomotion")), data, "")
    ranges.check_task_ranges(task)
    if "friction_scale" in eval_opts:
        scale = ranges.check_float("eval.friction_scale", eval_opts["friction_scale"], 0.0, 1e3, low_open=True)
        task.randomization.friction_range = [v * scale for v in task.randomization.friction_range]
    if "added_mass_kg" in eval_opts and "added_mass_frac" in eval_opts:
        raise ConfigError("--set eval.added_mass_kg and eval.added_mass_frac: give one of them, not both")
    if "added_mass_kg" in eval_opts:
        mass = ranges.check_float("eval.added_mass_kg", eval_opts["added_mass_kg"], -1e3, 1e3)
        task.randomization.added_base_mass_kg = [mass, mass]
    if "added_mass_frac" in eval_opts:  # applied once the env knows its base's mass (play)
        eval_opts["added_mass_frac"] = ranges.check_float(
            "eval.added_mass_frac", eval_opts["added_mass_frac"], -0.9, 10.0
        )
    if not isinstance(eval_opts.get("stochastic", False), bool):
        raise ConfigError(f"--set eval.stochastic={eval_opts['stochastic']!r} is not allowed; allowed: true, false")
    if "action_noise" in eval_opts:
        eval_opts["action_noise"] = ranges.check_float("eval.action_noise", eval_opts["action_noise"], 0.0, 1e3)
    # The row is checked here, against the task's terrain, so a bad one fails before the env is built.
    num_rows = getattr(getattr(task, "terrain", None), "num_rows", 1)
    row = eval_opts.get("row", task.curriculum.eval_row if hasattr(task, "curriculum") else -1)  # planar: one row
    ranges.check_int("eval.row", row, -1, num_rows - 1)
    eval_opts["row"] = num_rows - 1 if row < 0 else row
    return task, eval_opts


def load_base_mass_fraction(env: EvalEnv, task: Any, fraction: float) -> float:
    """Load ``env``'s base with ``fraction`` of its nominal mass from its next reset on (``task`` is the
    env's own task object, whose randomisation it reads at reset); returns the added kg."""
    added = fraction * env.base_mass_kg()
    task.randomization.added_base_mass_kg = [added, added]
    return added


ROW_COLUMNS = ("success_rate", "timeout_rate", "fall_rate", "cvar_cost_timeout_charged", "energy_per_m")
"""Per-row figures :func:`play_rows` tabulates (besides the difficulty, the route and the estimator's p95 error)."""


def play_rows(req: PlayRequest, rows: list[int]) -> dict[str, Any]:
    """Evaluate ``req`` on each terrain row of ``rows`` (``OUT/row<R>/`` each, ``eval.row`` set per row);
    write ``OUT/rows.json`` with one entry per row and return it, with a printable table under ``lines``."""
    if not rows or len(set(rows)) != len(rows):
        raise ConfigError(f"--rows {rows}: give one or more distinct rows")
    if any(pair.partition("=")[0].strip() == "eval.row" for pair in req.overrides):
        raise ConfigError("--rows and --set eval.row: give one of them, not both")
    if req.video:
        raise ConfigError("--rows and --video: give one of them, not both (render one row with --set eval.row=R)")
    out = Path(req.out) if req.out else Path(req.checkpoint).parent / "eval"
    infos = safe_torch_load(Path(req.checkpoint), map_location="cpu").get("infos") or {}
    if "task_config" in infos:  # every row checked before the first is evaluated: nothing half-written
        for row in rows:
            _perturbed_task(infos["task_config"], split_overrides([*req.overrides, f"eval.row={row}"]))
    entries = []
    for row in rows:
        one = replace(req, out=str(out / f"row{row}"), overrides=[*req.overrides, f"eval.row={row}"])
        report = play(one)
        ev = report["evaluation"]
        entry = {"row": row, ev["difficulty_name"]: ev["difficulty"], **{k: report[k] for k in ROW_COLUMNS}}
        entry["estimator_error_deg_p95"] = report["estimator_error_deg"]["p95"]
        if "route" in report:
            entry["off_line_share"] = report["route"]["off_line_share"]
        entries.append(entry)
    table = {"checkpoint": req.checkpoint, "episodes": req.episodes, "rows": entries}
    write_text_atomic(out / "rows.json", json.dumps(table, indent=2) + "\n")
    name = next(k for k in entries[0] if k not in ("row", *ROW_COLUMNS))
    lines = [f"row  {name:>14}  success  time-outs  falls  off-line  est. p95 (deg)"]
    for e in entries:
        off = f"{100 * e['off_line_share']:7.1f}%" if "off_line_share" in e else "       -"
        lines.append(
            f"{e['row']:>3}  {e[name]:>14.3f}  {100 * e['success_rate']:6.1f}%  {100 * e['timeout_rate']:8.1f}%"
            f"  {100 * e['fall_rate']:4.1f}%  {off}  {e['estimator_error_deg_p95']:14.1f}"
        )
    return {**table, "lines": lines}


def inference_policy(env: EvalEnv, infos: dict[str, Any], ckpt: Path, device: str) -> Any:
    """The checkpoint's actor on ``env`` (``infos``: the checkpoint's run record); a checkpoint made for other
    observation sizes than ``env``'s is refused."""
    train_cfg = dict(infos["train_cfg"])
    # Older checkpoints name kl_anneal_steps (now kl_anneal_fraction); evaluation
    # never uses the KL schedule, so the old key is dropped rather than refused.
    train_cfg["algorithm"] = {k: v for k, v in train_cfg["algorithm"].items() if k != "kl_anneal_steps"}
    runner = FirlRunner(env, train_cfg, log_dir=None, device=device)
    # What this env really has, so a checkpoint made for other observation sizes is refused.
    runner.run_info = {
        "task": infos["task"],
        "algo": infos["algo"],
        "obs_dims": {k: int(v.shape[-1]) for k, v in env.get_observations().items()},
        "num_actions": int(env.num_actions),
    }
    runner.load(str(ckpt), load_cfg={"actor": True, "critic": True})
    return runner.get_inference_policy(device)


def play(req: PlayRequest) -> dict[str, Any]:
    """Run the evaluation; returns the metrics written to ``OUT/metrics.json``."""
    ranges.check_int("--episodes", req.episodes, 1, ranges.MAX_EPISODES)
    if req.num_envs is not None:
        ranges.check_int("--num-envs", req.num_envs, 1, ranges.MAX_WORLDS)
    if req.alpha is not None:
        ranges.check_float("--alpha", req.alpha, 0.0, 1.0, low_open=True)
    ranges.check_seed("--seed", req.seed)
    device = resolve_device(req.device)
    if req.step_graph and not str(device).startswith("cuda"):
        raise InputError(f"--step-graph needs a CUDA device; --device is {device!r}")
    ckpt = Path(req.checkpoint)
    loaded = safe_torch_load(ckpt, map_location="cpu")
    infos = loaded.get("infos") or {}
    for key in ("task", "algo", "task_config", "train_cfg"):
        if key not in infos:
            raise InputError(f"checkpoint {str(ckpt)!r} has no {key!r}: not written by legged_firl's train.py")
    pairs = split_overrides(req.overrides)
    task, eval_opts = _perturbed_task(infos["task_config"], pairs)
    ruler, ruler_source = yardstick_cost(task, pairs)
    algo = infos["algo"]
    if req.alpha is not None:
        check_deploy_alpha(req.alpha, (infos["train_cfg"].get("algorithm") or {}).get("alpha_range"))
    num_envs = req.num_envs or min(req.episodes, 32)
    out = Path(req.out) if req.out else ckpt.parent / "eval"

    torch.manual_seed(req.seed)
    env = make_env(task, num_envs=num_envs, device=device, seed=req.seed, cost_kind=presets.cost_kind(algo))
    env.set_yardstick_cost(ruler)
    policy = inference_policy(env, infos, ckpt, device)
    if req.alpha is not None:
        set_deploy_alpha(policy, req.alpha)
    if "added_mass_frac" in eval_opts:
        eval_opts["added_mass_kg"] = load_base_mass_fraction(env, task, eval_opts["added_mass_frac"])
    row = eval_opts["row"]
    env.set_rows(torch.full((num_envs,), row, dtype=torch.long))
    if req.step_graph:
        env.enable_step_graph()
    recorder, video_note = _video_recorder(env) if req.video else (None, None)
    stochastic = bool(eval_opts.get("stochastic", False))
    act = (lambda obs: policy(obs, stochastic_output=True)) if stochastic else policy
    records, control, returns = _rollout(env, act, req.episodes, float(eval_opts.get("action_noise", 0.0)), recorder)

    out.mkdir(parents=True, exist_ok=True)
    extra = {
        "run": {
            "task": task.name,
            "algo": algo,
            "seed": int(infos.get("seed", 0)),
            "checkpoint": str(ckpt),
            "iteration": int(loaded.get("iter", -1)),
        },
        "evaluation": {
            "row": row,
            "difficulty": env.difficulty(row)[1],
            "difficulty_name": env.difficulty(row)[0],
            "overrides": list(req.overrides),
            "added_base_mass_kg": float(task.randomization.added_base_mass_kg[1])
            if "added_mass_kg" in eval_opts
            else None,
            "alpha": req.alpha,
            "policy": "stochastic" if stochastic else "mean",
            "num_envs": num_envs,
            "device": device,
        },
        "training_return": training_return_summary(env, returns),
        # The ruler of cvar_cost and the other yardstick figures (the same for every run of a task).
        "yardstick": {"source": ruler_source, "cost": to_dict(env.yardstick_cost_config)},
    }
    summary = control_energy_summary(control)
    if summary is not None:
        # Planar torque-controlled models: App. K's ∫‖u‖² dt beside the mechanical energy.
        extra["control_energy"] = summary
    if recorder is not None and recorder.frames:
        extra["evaluation"]["video"] = str(recorder.save(out / "episodes.gif"))
        recorder.close()
    elif video_note is not None:
        extra["evaluation"]["video"] = None
        print(f"play.py: --video skipped: {video_note}", file=sys.stderr)
    report = metrics_mod.write_report(out, records, extra, failure_cost=ruler.failure_cost)
    _plots(out, env, records, row)
    return report


VIDEO_EPISODES = 2
"""Episodes of world 0 that ``--video`` renders."""
VIDEO_EVERY = 2
"""Render every this many control steps (50 Hz control -> a 25 fps GIF)."""


def _video_recorder(env):
    """A recorder for world 0, or (None, reason) where no OpenGL context can be made."""
    from legged_firl.eval.video import VideoRecorder, VideoUnavailable

    try:
        return VideoRecorder(env.sim.mj_model, fps=1.0 / (env.dt * VIDEO_EVERY)), None
    except VideoUnavailable as err:
        return None, str(err)


def _rollout(
    env: EvalEnv, policy, episodes: int, action_noise: float, recorder=None
) -> tuple[list, list[float], np.ndarray]:
    """Episodes of ``policy``: their records, ∫‖u‖² dt per episode (where defined) and the returns
    ``[episodes, 2]`` of :func:`_step_returns` (own reward, Finsler-cost reward)."""
    n = env.num_envs
    quota = math.ceil(episodes / n)
    per_world: list[list[EpisodeRecord]] = [[] for _ in range(n)]
    per_world_control: list[list[float]] = [[] for _ in range(n)]  # ∫‖u‖² dt per episode, where defined
    per_world_returns: list[list[np.ndarray]] = [[] for _ in range(n)]
    episode_returns = np.zeros((n, 2))
    env.keeps_reward_terms = True  # the returns are summed from the weighted terms
    buffers: list[dict[str, list]] = [_empty_buffer() for _ in range(n)]
    episode = _episode_setup(env)  # each world's start, goal, course length and mass, on the host
    env.records_estimator_support = True
    obs = env.get_observations()
    effort_limit = env.effort_limit_nm  # None for the planar models' motors

    limit = env.max_episode_length * (quota + 1) + 10
    for step in range(limit):
        if all(len(r) >= quota for r in per_world):
            break
        if recorder is not None and len(per_world[0]) < VIDEO_EPISODES and step % VIDEO_EVERY == 0:
            recorder.add(env.sim.qpos[0].cpu().numpy())
        with torch.inference_mode():
            actions = policy(obs)
        if action_noise > 0:
            # Std as a fraction of one action unit: the actuator's normalised range for the planar
            # models, ``action_scale`` rad of joint-position target for the quadruped.
            actions = actions + action_noise * torch.randn_like(actions)
        obs, _, done, _ = env.step(actions)
        rec = env.last_record
        assert rec is not None  # set by every step
        episode_returns += _step_returns(env, rec.yardstick_cost)
        # host copies of the step's records (the estimator-support pair comes together, while evaluating)
        arrays = {key: _host(value) for key, name in RECORDED.items() if (value := getattr(rec, name)) is not None}
        dist = _host(rec.goal_distance)
        success, fall, reason = _host(rec.success), _host(rec.fall), _host(rec.fall_reason)
        done_np = _host(done)
        for w in range(n):
            if len(per_world[w]) >= quota:
                continue
            buf = buffers[w]
            for key, value in arrays.items():
                buf[key].append(value[w])
            axis = episode["goal"][w] - episode["start"][w]
            axis = axis / max(float(np.linalg.norm(axis)), 1e-6)
            rel = arrays["base_pos"][w][:2] - episode["start"][w]
            buf["progress"].append(float(rel @ axis))
            buf["lateral"].append(float(rel[0] * -axis[1] + rel[1] * axis[0]))
            if "foot_xy" in arrays:  # each foot's offset from the start→goal line
                feet = arrays["foot_xy"][w] - episode["start"][w]  # [F, 2]
                buf["foot_lateral"].append(feet[:, 0] * -axis[1] + feet[:, 1] * axis[0])
            if done_np[w]:
                outcome = "success" if success[w] else ("fall" if fall[w] else "timeout")
                per_world[w].append(
                    EpisodeRecord(
                        dt=env.dt,
                        torque=np.stack(buf["torque"]),
                        joint_vel=np.stack(buf["joint_vel"]),
                        base_pos=np.stack(buf["base_pos"]),
                        roll=np.stack(buf["rpy"])[:, 0],
                        pitch=np.stack(buf["rpy"])[:, 1],
                        foot_force=np.stack(buf["foot_force"]),
                        cost=np.asarray(buf["cost"]),
                        estimator_error_deg=np.asarray(buf["est"]),
                        start_goal_distance_m=float(episode["course"][w]),
                        final_goal_distance_m=float(dist[w]),
                        outcome=outcome,
                        fall_reason=FALL_REASONS[int(reason[w])] if outcome == "fall" else None,
                        mass_kg=float(episode["mass"][w]),
                        effort_limit_nm=effort_limit,
                        lateral=np.asarray(buf["lateral"]),
                        progress=np.asarray(buf["progress"]),
                        cost_estimated_normal=np.asarray(buf["cost_est"]) if buf["cost_est"] else None,
                        estimator_one_plane=np.asarray(buf["one_plane"], dtype=bool) if buf["one_plane"] else None,
                        true_slope_deg=np.asarray(buf["slope_deg"]) if buf["slope_deg"] else None,
                        foot_lateral=np.stack(buf["foot_lateral"]) if buf["foot_lateral"] else None,
                        foot_contact=np.stack(buf["foot_contact"]) if buf["foot_lateral"] else None,
                    )
                )
                if buf["control_sq"]:
                    per_world_control[w].append(float(np.sum(buf["control_sq"])))
                per_world_returns[w].append(episode_returns[w].copy())
                episode_returns[w] = 0.0
                buffers[w] = _empty_buffer()
        if done_np.any():  # the step reset these worlds: their next episode's setup
            fresh = _episode_setup(env)
            episode = {k: np.where(done_np.reshape(-1, *[1] * (v.ndim - 1)), fresh[k], v) for k, v in episode.items()}
    records = [r for world in per_world for r in world]
    if not records:
        raise InputError("no episode finished within the step limit")
    control = [c for world in per_world_control for c in world][:episodes]
    returns = np.array([r for world in per_world_returns for r in world][:episodes])
    return records[:episodes], control, returns


RECORDED = {
    "torque": "torque", "joint_vel": "joint_vel", "base_pos": "base_pos", "rpy": "roll_pitch_yaw",
    "foot_force": "foot_force", "cost": "yardstick_cost", "cost_est": "yardstick_cost_estimated_normal",
    "est": "estimator_error_deg", "control_sq": "control_sq", "one_plane": "estimator_one_plane",
    "slope_deg": "true_slope_deg", "foot_xy": "foot_xy", "foot_contact": "foot_contact",
}  # fmt: skip
"""What :func:`_rollout` keeps of each step's :class:`StepRecord` (its buffer key: the record's field)."""


def _episode_setup(env: EvalEnv) -> dict[str, np.ndarray]:
    """Per world, what a reset draws and its episode keeps: start [N, 2], goal [N, 2], course length [N], mass [N]."""
    start, goal = env.start_xy, env.goal[:, :2]
    course = torch.linalg.norm(goal - start, dim=-1)
    return {"start": _host(start), "goal": _host(goal), "course": _host(course), "mass": _host(env.robot_mass_kg())}


def _host(t: torch.Tensor) -> np.ndarray:
    """A host copy of ``t``: the step's records may be tensors a step graph writes again at the next replay
    (on the CPU ``.cpu()`` would return the tensor itself and ``.numpy()`` share its memory)."""
    return t.detach().to("cpu", copy=True).numpy()


def _step_returns(env: EvalEnv, yardstick: torch.Tensor) -> np.ndarray:
    """Per world ``[N, 2]``: the step's training reward (the env's weighted terms, annealed terms at
    their end-of-anneal weight 0) and the same reward with the cost term charged with the Finsler
    yardstick (true normals) instead of the env's own cost kind."""
    terms = env.last_reward_terms
    annealed = _annealed_terms(env)
    own = torch.stack([value for name, value in terms.items() if name not in annealed]).sum(0)
    finsler = own - terms["cost"] - env.task.reward.cost_weight * yardstick
    return torch.stack([own, finsler], dim=-1).cpu().numpy()


def training_return_summary(env: EvalEnv, returns: np.ndarray) -> dict[str, Any]:
    """Mean and lower-tail CVaR₀.₁ (mean of the worst 10 % of episodes) of the undiscounted episode
    returns, with the env's own cost kind and with the Finsler cost (so policies trained with
    different cost channels are held to one reward): what PPO (mean) and the CVaR methods (tail)
    maximise, up to the discount and the critic's bootstrap at time-outs."""
    alpha = metrics_mod.DEFAULT_ALPHA
    own, finsler = returns[:, 0], returns[:, 1]
    return {
        "alpha": alpha,
        "cost_kind": env.cost_kind,
        "mean": float(np.mean(own)),
        "cvar": -metrics_mod.upper_tail_cvar(-own, alpha),
        "finsler_cost_mean": float(np.mean(finsler)),
        "finsler_cost_cvar": -metrics_mod.upper_tail_cvar(-finsler, alpha),
        "annealed_terms_left_out": _annealed_terms(env),
    }


def _annealed_terms(env: EvalEnv) -> list[str]:
    """Reward terms with a schedule (annealed to weight 0 by the end of training), left out of the returns."""
    return sorted(name for name, term in env.reward_terms.items() if term.schedule is not None)


def control_energy_summary(values: list[float]) -> dict[str, float] | None:
    """App. K's energy ∫‖u‖² dt per episode: mean and CVaR₀.₁ (worst episodes); None if not recorded."""
    if not values:
        return None
    return {"mean": float(np.mean(values)), "cvar": float(metrics_mod.upper_tail_cvar(values))}


def _empty_buffer() -> dict[str, list]:
    """One world's episode so far: the recorded fields and its progress and lateral offset along the course."""
    return {k: [] for k in (*RECORDED, "progress", "lateral", "foot_lateral")}


def _plots(out: Path, env: EvalEnv, records: list, row: int) -> None:
    course = env.course_map(row)
    plots.visitation_png(out / "visitation.png", records)
    plots.trajectories_png(
        out / "trajectories.png", records, heightmap=course.heights_m, extent=course.extent, goal_xy=course.goal_xy
    )
    plots.cost_hist_png(out / "cost_hist.png", [float(r.cost.sum()) for r in records])
