"""Cost-weight calibration behind ``scripts/calibrate.py`` (paper App. D.1's warm-up idea).

``reward.cost_weight`` (w in ``−w·c_t·dt``) decides how much the cost matters beside the task
reward. It is set from a short warm-up rollout so that the cost term is a declared share
``reward.cost_share`` (default 25 %) of the progress term:

``w = share · mean_t,i |r^progress_{t,i}| / mean_t,i (c_{t,i}·dt)``

with ``c`` the Finsler cost rate (FiRL's cost; the same w is then used by every algorithm, so the
isotropic and ANF costs get the same weight and their shares differ only by geometry) and
``r^progress`` whatever the env's ``progress`` reward term is, read from the env itself
(``LocomotionEnv.last_reward_terms``), so a change of that term is picked up by rerunning the
calibration. Both are per-step magnitudes over all worlds and steps of the rollout (falls reset
and the rollout goes on). The warm-up policy is a checkpoint's (e.g. a short PPO run) or, without
one, an untrained rsl-rl policy's action distribution, N(0, 1) per joint (``init_std = 1``). Limit:
with the untrained policy the robot stumbles rather than walks, so the magnitudes are those of
its stumbling (progress both ways), not of a gait; pass ``--checkpoint`` for a gait's.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch

from legged_firl.envs.kinds import make_env
from legged_firl.envs.task import TaskConfig, load_task
from legged_firl.errors import InputError

CALIBRATION_COST_KIND = "finsler"
"""The cost whose share is declared (FiRL's); every algorithm then uses the resulting weight."""


@dataclass
class Calibration:
    """What a warm-up rollout measured and the weight it implies."""

    task: str
    steps: int
    num_envs: int
    policy: str
    """``"untrained"`` or the checkpoint's path."""
    progress_per_step: float
    """mean |progress term| per world and control step (reward units)."""
    cost_per_step: float
    """mean Finsler cost c·dt per world and control step (cost units, before w)."""
    cost_share: float
    """The declared share aimed for."""
    cost_weight: float
    """``cost_share · progress_per_step / cost_per_step``."""
    previous_cost_weight: float
    """The task's weight before, and the share it realised in this rollout:"""
    previous_share: float


def calibrate(
    task_name: str,
    steps: int = 200,
    num_envs: int = 64,
    seed: int = 0,
    device: str = "cpu",
    checkpoint: str | None = None,
    overrides: list[tuple[str, object]] | None = None,
) -> Calibration:
    """Run the warm-up rollout on ``task_name`` and return the weight that gives its declared share."""
    if steps < 1 or num_envs < 1:
        raise InputError(f"--steps {steps} / --num-envs {num_envs} are not allowed; both must be >= 1")
    task: TaskConfig = load_task(task_name, overrides)
    if not hasattr(task.reward, "cost_share"):
        raise InputError(
            f"--task {task_name!r} is not allowed: its reward declares no cost_share to calibrate to (the planar"
            " models' cost_weight is set in their task file); allowed: the quadruped tasks"
        )
    previous = task.reward.cost_weight
    # Measure with w = 1 so the cost term is exactly −c·dt.
    measured = dataclasses.replace(task, reward=dataclasses.replace(task.reward, cost_weight=1.0))
    torch.manual_seed(seed)
    env = make_env(measured, num_envs=num_envs, device=device, seed=seed, cost_kind=CALIBRATION_COST_KIND)
    if not hasattr(env, "last_reward_terms"):
        raise InputError(
            f"task {task_name!r}: env kind {task.env!r} does not expose its reward terms; calibration needs them"
        )
    progress, cost = measure_terms(env, steps, _warm_up_policy(env, checkpoint, device), seed)
    if not (math.isfinite(progress) and math.isfinite(cost) and progress > 0.0 and cost > 0.0):
        raise InputError(
            f"task {task_name!r}: the warm-up measured progress {progress:.3g}/step and cost {cost:.3g}/step; "
            "both must be > 0 to set a share (try more --steps or a --checkpoint that moves)"
        )
    share = task.reward.cost_share
    return Calibration(
        task=task_name,
        steps=steps,
        num_envs=env.num_envs,
        policy=checkpoint or "untrained",
        progress_per_step=progress,
        cost_per_step=cost,
        cost_share=share,
        cost_weight=share * progress / cost,
        previous_cost_weight=previous,
        previous_share=previous * cost / progress,
    )


def measure_terms(env, steps: int, policy=None, seed: int = 0) -> tuple[float, float]:
    """Mean ``|progress term|`` and ``|cost term|`` per world and control step over ``steps`` steps.

    ``policy`` maps observations to actions; None draws N(0, 1) actions (an untrained policy's).
    The cost term is the env's ``−w·c·dt`` with its current ``reward.cost_weight``.
    """
    generator = torch.Generator(device=env.device).manual_seed(seed)
    obs = env.get_observations()
    progress_sum = torch.zeros((), device=env.device)
    cost_sum = torch.zeros((), device=env.device)
    for _ in range(steps):
        with torch.inference_mode():
            if policy is None:
                actions = torch.randn(env.num_envs, env.num_actions, generator=generator, device=env.device)
            else:
                actions = policy(obs)
        obs, _, _, _ = env.step(actions)
        terms = env.last_reward_terms
        progress_sum += terms["progress"].abs().sum()
        cost_sum += terms["cost"].abs().sum()
    count = steps * env.num_envs
    return float(progress_sum) / count, float(cost_sum) / count


def _warm_up_policy(env, checkpoint: str | None, device: str):
    """The checkpoint's inference policy, or None for the untrained N(0, 1) actions."""
    if checkpoint is None:
        return None
    from legged_firl.rl.runner import FirlRunner, safe_torch_load

    infos = safe_torch_load(checkpoint, map_location="cpu").get("infos") or {}
    if "train_cfg" not in infos:
        raise InputError(f"checkpoint {checkpoint!r} has no 'train_cfg': not written by legged_firl's train.py")
    runner = FirlRunner(env, dict(infos["train_cfg"]), log_dir=None, device=device)
    runner.load(checkpoint, load_cfg={"actor": True, "critic": True})
    return runner.get_inference_policy(device)


def toml_line(cal: Calibration) -> str:
    """The ``reward.cost_weight`` line to commit, with the command and what it measured as a comment."""
    source = "untrained N(0,1) actions" if cal.policy == "untrained" else f"--checkpoint {cal.policy}"
    return (
        f"cost_weight = {cal.cost_weight:.4g}  # {cal.cost_share:.0%} of progress: scripts/calibrate.py --task {cal.task} "
        f"--steps {cal.steps} --num-envs {cal.num_envs} ({source}; |progress| {cal.progress_per_step:.4g}/step, "
        f"Finsler cost {cal.cost_per_step:.4g}/step)"
    )


def write_weight(cal: Calibration) -> str:
    """Rewrite the ``cost_weight`` line of the task file's ``[reward]`` section; return the file's path."""
    import re

    from legged_firl.envs.task import task_registry

    path = task_registry()[cal.task]
    text = path.read_text()
    section = re.search(r"^\[reward\]\n(?:(?!\[).*\n)*", text, flags=re.MULTILINE)
    if section is None or not re.search(r"^cost_weight\s*=.*$", section.group(0), flags=re.MULTILINE):
        raise InputError(f"{path}: no 'cost_weight = ...' line in its [reward] section to rewrite")
    body = re.sub(r"^cost_weight\s*=.*$", toml_line(cal), section.group(0), count=1, flags=re.MULTILINE)
    path.write_text(text[: section.start()] + body + text[section.end() :])
    return str(path)
