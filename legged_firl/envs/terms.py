"""Reward, fall and observation terms as declarations: a function ``(env, state) -> [N]`` plus its settings.

The envs declare their terms in tables (``locomotion_terms``, ``planar_terms``), the way mjlab's
``RewardTermCfg(func=…, weight=…)`` and ``ObsTerm(func=…, noise=…, scale=…)`` do; the weights come
from the task file's ``[reward]`` section, named by the term. ``state`` is the dict the env reads
from the simulator each step (base pose and velocities, joint positions, velocities and torques,
foot contacts and forces …) plus the step's outcomes (``goal_dist``, ``success``, ``fall``,
``cost``), so a term reads what it needs by name.

Unlike mjlab's managers, nothing here calls ``nonzero()`` or leaves the device: every term is a
batched ``[N]`` tensor and resets are masks.

Adding a reward term is one entry in the env's table (and a weight field in its reward config)::

    "joint_power": RewardTerm(lambda env, s: (s["torque"] * s["joint_vel"]).abs().sum(-1),
                              weight="joint_power", sign=-1.0, dt_power=1),
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from legged_firl.errors import ConfigError

State = dict[str, Tensor]
TermFn = Callable[[Any, State], Tensor]

FALL_REASONS: tuple[str, ...] = ("base_contact", "orientation", "height", "over_torque")
"""Why an episode ended as a fall; ``StepRecord.fall_reason`` indexes this tuple (-1: no fall)."""


@dataclass(frozen=True)
class RewardTerm:
    """One reward term: ``sign · weight · func(env, state) · dt^dt_power``, NaN-free, logged as ``Reward/NAME``.

    ``func`` may also be a class: the env instantiates it once with itself (``func(env)``) and
    calls ``reset(mask)`` on it at every masked reset (a term with per-world memory, e.g. feet air time).
    """

    func: TermFn | type
    weight: str | None
    """Field of the task's reward config holding the weight (a magnitude); None: weight 1 (the sign still applies)."""
    sign: float = 1.0
    """-1 for a penalty: task files declare weights as magnitudes."""
    dt_power: int = 0
    """1: a rate, integrated over the control interval (legged_gym's ``* dt``); -1: a per-step
    displacement turned into a velocity; 0: a per-step amount."""
    schedule: Callable[[Any], float | Tensor] | None = None
    """Factor on the weight computed each step from the env (an annealed shaping term); None: 1."""


@dataclass(frozen=True)
class FallTerm:
    """One way to fall: ``func(env, state)`` is [N] bool; ``reason`` is its name in :data:`FALL_REASONS`."""

    func: TermFn
    reason: str

    def __post_init__(self) -> None:
        """Reasons are a closed set (metrics count falls per reason)."""
        if self.reason not in FALL_REASONS:
            raise ConfigError(f"fall reason {self.reason!r} is not allowed; allowed: {', '.join(FALL_REASONS)}")


@dataclass(frozen=True)
class ObsTerm:
    """One observation block: ``func(env, state) * scale`` ([N, d]), plus uniform noise of half-width ``noise · scale``."""

    func: TermFn
    scale: float | None = None
    """Multiplies the block (None: left as is)."""
    noise: float = 0.0
    """Half-width of the actor's uniform noise in ``func``'s own units (rad/s, m, …), before ``scale``."""


def fall(env: Any, s: State) -> Tensor:
    """1 on a fall, whatever the env's fall terms count as one (weighted by the paper's failure penalty M)."""
    return s["fall"].float()


def cost(env: Any, s: State) -> Tensor:
    """The cost rate the algorithm asks for (isotropic, finsler or anf)."""
    return s["cost"]


FALL_PENALTY = RewardTerm(fall, weight="fall_penalty", sign=-1.0)
"""The reward's fall term, the same in every env: ``−fall_penalty`` on the step of a fall."""

COST_PENALTY = RewardTerm(cost, weight="cost_weight", sign=-1.0, dt_power=1)
"""The reward's cost term, the same in every env: ``−cost_weight · c · dt``, the cost rate integrated over the step."""


class RewardTerms:
    """The reward terms of one env, with their per-world memory; ``compute`` sums them in declaration order."""

    def __init__(self, terms: dict[str, RewardTerm], env: Any, weights: Any) -> None:
        """Check every weight field exists in ``weights`` and instantiate class terms with ``env``."""
        for name, term in terms.items():
            if term.weight is not None and not hasattr(weights, term.weight):
                raise ConfigError(
                    f"reward term {name!r}: its weight {term.weight!r} is no field of {type(weights).__name__}"
                )
        self.terms = terms
        self.weights = weights
        self.funcs: dict[str, Any] = {
            k: (t.func(env) if isinstance(t.func, type) else t.func) for k, t in terms.items()
        }

    def compute(self, env: Any, state: State) -> tuple[Tensor, dict[str, Tensor]]:
        """Total reward [N] and each weighted term [N] (NaN and inf replaced by 0)."""
        parts: dict[str, Tensor] = {}
        for name, term in self.terms.items():
            value = self.funcs[name](env, state)
            weight: float | Tensor = term.sign * (1.0 if term.weight is None else getattr(self.weights, term.weight))
            if term.schedule is not None:
                weight = weight * term.schedule(env)
            value = weight * value
            if term.dt_power == 1:
                value = value * env.dt
            elif term.dt_power == -1:
                value = value / env.dt
            parts[name] = torch.nan_to_num(value, nan=0.0, posinf=0.0, neginf=0.0)
        return torch.stack(list(parts.values())).sum(0), parts

    def state_dict(self) -> dict[str, dict[str, Tensor]]:
        """Copies of the per-world memory of the terms that keep any (checkpoints)."""
        return {k: f.state_dict() for k, f in self.funcs.items() if hasattr(f, "state_dict")}

    def load_state_dict(self, state: dict[str, dict[str, Tensor]]) -> None:
        """Restore a :meth:`state_dict`; ``InputError`` if a term's memory has another shape."""
        for name, func in self.funcs.items():
            if name in state and hasattr(func, "load_state_dict"):
                func.load_state_dict(state[name])

    def reset(self, mask: Tensor) -> None:
        """Forget the memory of the worlds in ``mask`` [N] (terms that keep any)."""
        for func in self.funcs.values():
            if hasattr(func, "reset"):
                func.reset(mask)


def falls(terms: tuple[FallTerm, ...], env: Any, state: State) -> tuple[Tensor, Tensor]:
    """([N] bool fall, [N] long index into FALL_REASONS, -1 where none); a later term's reason wins."""
    hits = [term.func(env, state) for term in terms]
    fall = hits[0]
    reason = torch.full_like(fall, -1, dtype=torch.long)
    for term, hit in zip(terms, hits):
        fall = fall | hit
        reason = torch.where(hit, torch.full_like(reason, FALL_REASONS.index(term.reason)), reason)
    return fall, reason


def observe(terms: dict[str, ObsTerm], env: Any, state: State) -> list[Tensor]:
    """The blocks of a group, each [N, d], scaled, in declaration order."""
    blocks = []
    for term in terms.values():
        block = term.func(env, state)
        blocks.append(block if term.scale is None else block * term.scale)
    return blocks


def noise_half_widths(terms: dict[str, ObsTerm], blocks: list[Tensor]) -> Tensor:
    """[D] per-channel half-width of the uniform noise of a group whose blocks are ``blocks``."""
    parts = [
        torch.full((block.shape[-1],), term.noise * (1.0 if term.scale is None else term.scale))
        for term, block in zip(terms.values(), blocks)
    ]
    return torch.cat(parts)
