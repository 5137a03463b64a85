"""Saving and restoring an env's episode state (checkpoints that resume bit for bit)."""

from __future__ import annotations

from typing import Any

import torch

from legged_firl.errors import InputError


def episode_state(env: Any, names: tuple[str, ...]) -> dict[str, Any]:
    """Everything a resumed run needs to continue ``env`` exactly: copies of the tensors (and plain
    counters) named in ``names``, the simulator's state, the episode averages, the observations the
    next action is computed from, and the env's random generator."""
    state: dict[str, Any] = {}
    for name in names:
        value = getattr(env, name)
        state[name] = value.clone() if isinstance(value, torch.Tensor) else value
    state["sim"] = env.sim.state_dict()
    state["episode_averages"] = env._episode_avg.state_dict()
    state["obs"] = {key: value.clone() for key, value in env.get_observations().items()}
    state["generator"] = env.generator.get_state()
    state["device_type"] = torch.device(env.device).type  # a CUDA generator's state does not fit a CPU one
    return state


def load_episode_state(env: Any, state: dict[str, Any], names: tuple[str, ...]) -> None:
    """Restore what :func:`episode_state` saved; ``InputError`` where it does not fit this env (another
    world count or model). Tensors are rebound to copies on the env's device; the simulator's are
    written in place."""
    from tensordict import TensorDict

    missing = sorted(set(names) - set(state))
    if state.get("device_type") != torch.device(env.device).type:
        raise InputError(f"saved env state is of a {state.get('device_type')} env, this one runs on {env.device}")
    if missing:
        raise InputError(f"saved env state lacks {', '.join(missing)}")
    for name in names:
        mine, saved = getattr(env, name), state[name]
        if isinstance(mine, torch.Tensor):
            if tuple(saved.shape) != tuple(mine.shape):
                raise InputError(f"saved env state {name} has shape {tuple(saved.shape)}, this env {tuple(mine.shape)}")
            saved = saved.to(device=mine.device, dtype=mine.dtype).clone()
        setattr(env, name, saved)
    env.sim.load_state_dict(state["sim"])
    env._episode_avg.load_state_dict(state["episode_averages"])
    obs = {key: value.to(env.device).clone() for key, value in state["obs"].items()}
    env._obs = TensorDict(obs, batch_size=[env.num_envs], device=env.device)
    env.generator.set_state(state["generator"].cpu())
