"""The runner's rollout on CUDA as one graph per rollout step: the action, the env step, the bookkeeping.

With the env step as one graph (:mod:`legged_firl.sim.step_graph`) and the update as one
(:mod:`legged_firl.rl.update_graph`), what is left of an iteration's launches is the rollout's bookkeeping
around the env step: rsl-rl's ``act`` (actor and critic forward, the sample, its log-probability),
``process_env_step`` (the time-out bootstrap, the storage writes, the algorithm's extras) and the logger's
running sums, about a hundred small kernels per step. :class:`RolloutGraph` captures all of it together with
the env's eager step, one graph per storage index (the storage writes at a Python index), during the second
rollout, and replays the graphs from then on: one launch per step.

What a replay cannot repeat is checked at each capture (a :class:`GraphUnsafe` names it):
- the env keeps :mod:`~legged_firl.sim.step_graph`'s rules (its rebound state is copied back into the
  tensors the step started with, and put back before each replay where something outside rebound it);
- the algorithm, its storage and the logger may change a Python number in a step only as a function of the
  storage index (the write cursor): after a replay each takes the value its capture left, and before one it
  must hold the value its capture started from;
- they may not rebind a tensor attribute in a step, nor the actor's or critic's buffers (a replay would
  write the old one; rsl-rl updates its normaliser in the update, not in the rollout);
- Python values a step reads that move between rollouts are the algorithm's ``rollout_key()`` (return
  capping's α < 1 switch): a new key captures every step anew;
- the actor's and critic's buffers the update rebinds (rsl-rl's normaliser) are copied back into the tensors
  the graphs read before every rollout.
The logger's record of the env's episode log is kept outside the graphs, from a copy of each replay's.
The policy's sample is drawn as ``loc + scale * N(0, 1)`` (:func:`sampling_without_host_read`): torch's
``Normal.sample`` calls ``torch.normal(loc, scale)``, which checks ``scale >= 0`` on the host first, a read a
capture refuses (on an H100: ``cudaErrorStreamCaptureUnsupported`` at the first captured step).

On the CPU (``emulate``) every step runs eagerly and is checked against the same rules, so the CPU tests hold
a rollout under them to rsl-rl's, bit for bit.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Iterator
from typing import Any

import torch
from tensordict import TensorDict

from legged_firl.errors import ConfigError
from legged_firl.sim.step_graph import COUNTER, GraphUnsafe, put_back_rebound, reconcile, snapshot, tensor_paths

_NUMBER = (int, float, bool)


@contextlib.contextmanager
def sampling_without_host_read() -> Iterator[None]:
    """Within: ``torch.distributions.Normal.sample`` draws ``loc + scale * eps`` with ``eps = N(0, 1)`` (its
    ``rsample``, without gradient) instead of ``torch.normal(loc, scale)``, whose kernel first reads
    ``scale.min() >= 0`` back to the host. Both draw the same standard normals from the same generator offset and
    scale them with the same two float operations, so the actions are the same bit for bit."""
    normal = torch.distributions.Normal
    original = normal.sample

    def sample(self: torch.distributions.Normal, sample_shape: torch.Size = torch.Size()) -> torch.Tensor:  # noqa: B008
        with torch.no_grad():
            return self.rsample(sample_shape)

    normal.sample = sample  # type: ignore[method-assign]
    try:
        yield
    finally:
        normal.sample = original  # type: ignore[method-assign]


def _numbers(obj: Any) -> dict[str, Any]:
    return {k: v for k, v in vars(obj).items() if isinstance(v, _NUMBER)}


def _tensor_ids(obj: Any) -> dict[str, int]:
    return {k: id(v) for k, v in vars(obj).items() if isinstance(v, torch.Tensor)}


def _buffer_ids(alg: Any) -> dict[str, int]:
    return {f"{o}.{n}": id(b) for o in ("actor", "critic") for n, b in getattr(alg, o).named_buffers()}


def _clone(value: Any) -> Any:
    if isinstance(value, torch.Tensor | TensorDict):
        return value.clone()
    if isinstance(value, dict):
        return {k: _clone(v) for k, v in value.items()}
    return value


@dataclasses.dataclass
class _Step:
    """One storage index's captured step: its graph, the Python numbers it moves, the extras it returns."""

    graph: torch.cuda.CUDAGraph | None
    before: dict[str, dict[str, Any]]
    """Per owner (``alg``, ``storage``, ``logger``): the numbers the step changed, as they were before it."""
    after: dict[str, dict[str, Any]]
    """The same numbers after it."""
    extras: dict
    """The env's extras as the capture made them (each replay writes into their tensors)."""


class RolloutGraph:
    """A runner's rollout, one CUDA graph per storage index; built by :meth:`FirlRunner.enable_rollout_graph`."""

    def __init__(self, env: Any, alg: Any, logger: Any, num_steps: int, emulate: bool = False) -> None:
        """``emulate``: no graph (any device); every step runs eagerly, then is checked as a capture would be."""
        refused = {
            "RND": getattr(alg, "rnd", None) is not None,
            "recurrent models": alg.actor.is_recurrent or alg.critic.is_recurrent,
        }
        for what, present in refused.items():
            if present:
                raise ConfigError(f"a rollout graph is not allowed with {what}")
        self.env, self.alg, self.logger = env, alg, logger
        self._env_step = getattr(env, "_step", env.step)
        """The env's eager step (ours: not the env's own step graph, which this one replaces)."""
        self.num_steps = int(num_steps)
        self.emulate = bool(emulate)
        self._obs: TensorDict | None = None
        """The observations every step reads and overwrites (the runner's ``obs`` between rollouts)."""
        self._steps: list[_Step | None] = [None] * self.num_steps
        self._env_paths: list[tuple[tuple, torch.Tensor]] = []
        self._buffers: dict[str, torch.Tensor] = {}
        self._key: tuple | None = None
        self._pool: Any = None
        self.rollouts = 0
        """Rollouts collected (the first is eager everywhere, the second captures on CUDA)."""
        self.replays = 0
        """Steps done by replaying a graph."""

    def _owners(self) -> dict[str, Any]:
        return {"alg": self.alg, "storage": self.alg.storage, "logger": self.logger}

    def _rollout_key(self) -> tuple:
        key = getattr(self.alg, "rollout_key", None)
        return () if key is None else tuple(key())

    def collect(self, obs: TensorDict) -> TensorDict:
        """One rollout of ``num_steps`` steps from ``obs``; returns the last observations (for the returns)."""
        with torch.inference_mode(), sampling_without_host_read():
            if self._obs is None:
                self._obs = obs.clone()
            elif obs is not self._obs:
                self._obs.update_(obs)
            self._restore_buffers()
            key = self._rollout_key()
            if key != self._key:
                self._steps, self._key = [None] * self.num_steps, key
            for index in range(self.num_steps):
                self._one(index)
            self.rollouts += 1
        return self._obs

    def _body(self) -> dict:
        """The runner's step: act on the observations, step the env, record the step; the next observations
        overwrite the read ones."""
        assert self._obs is not None
        alg, env = self.alg, self.env
        actions = alg.act(self._obs)
        obs, rewards, dones, extras = self._env_step(actions.to(env.device))
        obs, rewards, dones = obs.to(alg.device), rewards.to(alg.device), dones.to(alg.device)
        alg.process_env_step(obs, rewards, dones, extras)
        self.logger.add_step(rewards, dones)
        self._obs.update_(obs)
        return extras

    def _one(self, index: int) -> None:
        step = self._steps[index]
        if step is not None and step.graph is not None:
            self._replay(index, step)
            return
        if self._env_paths:
            put_back_rebound(self.env, self._env_paths)
        cuda = torch.device(self.alg.device).type == "cuda"
        if self.rollouts == 0 or not (cuda or self.emulate):
            extras = self._body()  # the first rollout: eager (lazy allocations, cuBLAS handles, warm-up)
            self.logger.record_extras(extras)
            return
        owners = self._owners()
        numbers = {name: _numbers(o) for name, o in owners.items()}
        tensors = {name: _tensor_ids(o) for name, o in owners.items()}
        buffers = _buffer_ids(self.alg)
        before_env = snapshot(self.env)
        counter = getattr(self.env, COUNTER, None)
        graph = None
        if self.emulate:
            extras = self._body()
            reconcile(before_env, self.env)
        else:
            if self._pool is None:
                self._pool = torch.cuda.graph_pool_handle()
            graph = torch.cuda.CUDAGraph()
            if getattr(self.env, "generator", None) is not None:
                graph.register_generator_state(self.env.generator)
            torch.cuda.synchronize(self.env.device)
            with torch.cuda.graph(graph, pool=self._pool):
                extras = self._body()
                reconcile(before_env, self.env)
            if counter is not None:  # the capture ran the step's Python once: that step is the replay's
                setattr(self.env, COUNTER, counter + 1)
        self._env_paths = tensor_paths(before_env)
        captured = _Step(graph, {}, {}, extras)
        moved_buffers = sorted(k for k, i in _buffer_ids(self.alg).items() if buffers.get(k, i) != i)
        if moved_buffers:
            raise GraphUnsafe(f"alg.{moved_buffers[0]}: the rollout step rebinds this buffer (update it in place)")
        for name, owner in owners.items():
            rebound = sorted(k for k, i in _tensor_ids(owner).items() if tensors[name].get(k, i) != i)
            if rebound:
                raise GraphUnsafe(f"{name}.{rebound[0]}: the rollout step rebinds this tensor (update it in place)")
            now = _numbers(owner)
            moved = sorted(k for k in now.keys() | numbers[name].keys() if now.get(k) != numbers[name].get(k))
            captured.before[name] = {k: numbers[name].get(k) for k in moved}
            captured.after[name] = {k: now.get(k) for k in moved}
        self._check_moves(index, captured)
        if graph is None:
            self.logger.record_extras(extras)
            return
        self._steps[index] = captured
        graph.replay()  # a capture records the step without running it
        self.replays += 1
        self.logger.record_extras(_clone(extras))

    def _check_moves(self, index: int, captured: _Step) -> None:
        """In emulation: the numbers this step moved are those (and as) the same index's first checked step moved."""
        if not self.emulate:
            return
        first = self._steps[index]
        if first is None:
            self._steps[index] = dataclasses.replace(captured, extras={})  # graph None: the next one is checked too
            return
        for name in captured.after:
            if (captured.before[name], captured.after[name]) != (first.before[name], first.after[name]):
                raise GraphUnsafe(
                    f"{name}: step {index} moved {captured.before[name]} -> {captured.after[name]}, its capture moved "
                    f"{first.before[name]} -> {first.after[name]} (a Python number that depends on more than the step's index)"
                )

    def _replay(self, index: int, step: _Step) -> None:
        owners = self._owners()
        for name, values in step.before.items():
            for k, v in values.items():
                if getattr(owners[name], k, None) != v:
                    raise GraphUnsafe(
                        f"{name}.{k} is {getattr(owners[name], k, None)!r} before step {index}, its capture saw {v!r}"
                    )
        put_back_rebound(self.env, self._env_paths)
        assert step.graph is not None
        step.graph.replay()
        if hasattr(self.env, COUNTER):
            setattr(self.env, COUNTER, getattr(self.env, COUNTER) + 1)
        for name, values in step.after.items():
            for k, v in values.items():
                setattr(owners[name], k, v)
        self.replays += 1
        self.logger.record_extras(_clone(step.extras))

    def _restore_buffers(self) -> None:
        """Copy the actor's and critic's buffers that something rebound since the last rollout back into the
        tensors the graphs read (the first rollout records them)."""
        for owner in ("actor", "critic"):
            module = getattr(self.alg, owner)
            for name, buffer in module.named_buffers():
                key = f"{owner}.{name}"
                kept = self._buffers.setdefault(key, buffer)
                if buffer is kept:
                    continue
                kept.copy_(buffer)
                path, _, leaf = name.rpartition(".")
                setattr(module.get_submodule(path) if path else module, leaf, kept)
