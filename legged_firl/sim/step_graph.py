"""A whole env step (physics and the torch work around it) replayed as one CUDA graph.

The env's step reads and rebinds its state freely (``self.rows = torch.where(...)``); a graph
replays fixed addresses. :class:`StepGraph` bridges the two without changing the env: it takes a
snapshot of every tensor reachable from the env before the captured step, and at the end of the
capture copies each state tensor the step rebound back into the tensor it replaced (the copies
are part of the graph). A replay therefore reads and writes the same memory every time, and the
env's attributes keep pointing at it. Before each replay it checks that nothing outside the step
rebound a state tensor (a reset, a load, the runner's random episode lengths) and copies such a
tensor into place first.

Rules the capture checks (a :class:`GraphUnsafe` error names the attribute): the step must not
create or delete attributes, change a Python number other than ``common_step_counter`` (kept
here, one per replay), or replace a tensor by one of another shape or dtype. Random draws use
the env's generator, registered with the graph, so every replay draws anew. Outputs are copied
after each replay (the caller may keep them while the next replay runs).

Only for CUDA: torch on the CPU has no graphs (the physics there is already one warp graph).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import torch
import warp as wp
from tensordict import TensorDict

COUNTER = "common_step_counter"
"""The one Python number the step may change (by one per step)."""

_PLAIN = (int, float, bool, str, type(None))


class GraphUnsafe(RuntimeError):
    """The step does something a replayed graph cannot repeat (the message says what, and where)."""


def _is_ours(value: Any) -> bool:
    if isinstance(value, StepGraph):
        return False
    return type(value).__module__.startswith("legged_firl.") and (
        hasattr(value, "__dict__") or dataclasses.is_dataclass(value)
    )


def _fields(obj: Any) -> dict[str, Any]:
    if hasattr(obj, "__dict__"):
        return dict(vars(obj))
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}


class _Node:
    """The value at one place of the snapshot: a tensor, a container of nodes, or an opaque value."""

    __slots__ = ("value", "children")

    def __init__(self, value: Any, children: dict[Any, _Node] | None) -> None:
        self.value = value
        self.children = children


def snapshot(env: Any) -> _Node:
    """The structure under ``env`` (its attributes, into our own objects and containers) with
    references to its leaves: containers are copied, tensors are not."""
    seen = {id(env)}
    return _Node(env, {k: _snapshot(v, seen) for k, v in _items(env)})


def _snapshot(value: Any, seen: set[int]) -> _Node:
    if isinstance(value, torch.Tensor) or isinstance(value, _PLAIN):
        return _Node(value, None)
    if id(value) in seen:
        return _Node(value, None)
    if isinstance(value, TensorDict):
        seen.add(id(value))
        return _Node(value, {k: _Node(v, None) for k, v in value.items()})
    if isinstance(value, (dict, list, tuple)) or _is_ours(value):
        seen.add(id(value))
        return _Node(value, {k: _snapshot(v, seen) for k, v in _items(value)})
    return _Node(value, None)


def _items(value: Any) -> list[tuple[Any, Any]]:
    """Keys and values of a container or of one of our objects (its attributes, the counter left out)."""
    if isinstance(value, dict):
        return list(value.items())
    if isinstance(value, (list, tuple)):
        return list(enumerate(value))
    return [(k, v) for k, v in _fields(value).items() if k != COUNTER]


def _same_value(old: Any, new: Any) -> bool:
    if new is old:
        return True
    if not (isinstance(old, _PLAIN) and type(new) is type(old)):
        return False
    return bool(new == old or (new != new and old != old))  # NaN is its own value here


class _Reconciler:
    """Puts the values the captured step produced into the tensors the snapshot recorded.

    Each old tensor takes one new value; a new value that is itself a recorded tensor, or a view
    of recorded memory with another layout, would make the result depend on the order of the
    copies (or on memory the next physics step changes), so both are refused."""

    def __init__(self, before: _Node) -> None:
        leaves = [t for _, t in tensor_paths(before)]
        self._old_ids = {id(t) for t in leaves}
        self._storages = {t.untyped_storage().data_ptr() for t in leaves if t.numel() > 0}
        self._taken: dict[int, int] = {}

    def tensor(self, old: torch.Tensor, new: Any, where: str) -> torch.Tensor:
        if new is old:
            return old
        if not isinstance(new, torch.Tensor) or new.shape != old.shape or new.dtype != old.dtype:
            got = f"{tuple(new.shape)} {new.dtype}" if isinstance(new, torch.Tensor) else type(new).__name__
            raise GraphUnsafe(f"{where}: a {tuple(old.shape)} {old.dtype} tensor became {got}")
        if new.data_ptr() == old.data_ptr() and new.stride() == old.stride():
            return old  # another view of the same memory, same layout
        if id(new) in self._old_ids:
            raise GraphUnsafe(f"{where}: the step moved another attribute's tensor here (clone it)")
        if new.numel() > 0 and new.untyped_storage().data_ptr() in self._storages:
            raise GraphUnsafe(f"{where}: the step keeps a view of state memory with another layout (clone it)")
        if self._taken.setdefault(id(old), id(new)) != id(new):
            raise GraphUnsafe(f"{where}: one tensor would take two different values (it is shared)")
        old.copy_(new)
        return old

    def node(self, node: _Node, new: Any, where: str) -> Any:
        """Write ``new`` into the storage ``node`` recorded; returns the old object (now holding ``new``)."""
        old = node.value
        if isinstance(old, torch.Tensor):
            return self.tensor(old, new, where)
        if node.children is None:
            if _same_value(old, new):
                return old
            raise GraphUnsafe(f"{where}: {old!r} became {new!r} inside the step")
        if type(new) is not type(old):
            raise GraphUnsafe(f"{where}: a {type(old).__name__} became a {type(new).__name__}")
        if isinstance(old, TensorDict):
            if set(new.keys()) != set(node.children):
                raise GraphUnsafe(f"{where}: keys {sorted(node.children)} became {sorted(new.keys())}")
            for key, child in node.children.items():
                old.set(key, self.tensor(child.value, new.get(key), f"{where}[{key!r}]"))
            return old
        now = dict(_items(new))
        if set(now) != set(node.children):
            added, gone = (
                sorted(map(str, set(now) - set(node.children))),
                sorted(map(str, set(node.children) - set(now))),
            )
            raise GraphUnsafe(f"{where}: the step added {added} and removed {gone}")
        restored = {k: self.node(child, now[k], f"{where}.{k}") for k, child in node.children.items()}
        if isinstance(old, tuple):
            if any(restored[i] is not old[i] for i in range(len(old))):
                raise GraphUnsafe(f"{where}: a tuple whose items changed")
            return old
        for key, value in restored.items():
            if isinstance(old, (dict, list)):
                old[key] = value
            else:
                object.__setattr__(old, key, value)
        return old


def reconcile(before: _Node, env: Any) -> None:
    """Put the state ``env``'s step left into the tensors ``before`` (its :func:`snapshot`) recorded (in a capture:
    the copies are part of the graph); :class:`GraphUnsafe` names what a replay could not repeat."""
    _Reconciler(before).node(before, env, "env")


def tensor_paths(node: _Node, path: tuple = ()) -> list[tuple[tuple, torch.Tensor]]:
    """(path, tensor) for every tensor leaf under ``node`` (paths of attribute names and keys)."""
    if isinstance(node.value, torch.Tensor):
        return [(path, node.value)]
    out: list[tuple[tuple, torch.Tensor]] = []
    for key, child in (node.children or {}).items():
        out += tensor_paths(child, (*path, key))
    return out


def _put_back(old: torch.Tensor, new: Any, where: str) -> torch.Tensor:
    if not isinstance(new, torch.Tensor) or new.shape != old.shape or new.dtype != old.dtype:
        got = f"{tuple(new.shape)} {new.dtype}" if isinstance(new, torch.Tensor) else type(new).__name__
        raise GraphUnsafe(f"{where} was replaced outside the step by {got} (was {tuple(old.shape)} {old.dtype})")
    old.copy_(new)
    return old


def _get(obj: Any, key: Any) -> Any:
    if isinstance(obj, (dict, list, tuple, TensorDict)):
        return obj[key]
    return getattr(obj, key)


def _clone(value: Any) -> Any:
    if isinstance(value, torch.Tensor | TensorDict):
        return value.clone()
    if isinstance(value, dict):
        return {k: _clone(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return tuple(_clone(v) for v in value)
    return value


class StepGraph:
    """``env``'s step as one CUDA graph: eager for ``warmup`` calls, then captured once and replayed."""

    def __init__(self, env: Any, step: Callable[[torch.Tensor], Any], warmup: int = 2, emulate: bool = False) -> None:
        """``step`` is the env's eager step (what gets captured); ``env`` owns the state it changes.

        ``emulate``: no graph (any device); each step runs eagerly and is then reconciled as the
        capture would be, so the CPU tests check that the step keeps these rules bit for bit."""
        self.env = env
        self._step = step
        self.emulate = emulate
        self._warmup = warmup
        self._calls = 0
        self._graph: torch.cuda.CUDAGraph | None = None
        self._actions: torch.Tensor | None = None
        self._outputs: Any = None
        self._paths: list[tuple[tuple, torch.Tensor]] = []
        self.replays = 0
        """Steps done by replaying the graph (0 while warming up)."""

    def __call__(self, actions: torch.Tensor) -> Any:
        """One env step: eager while warming up, then a replay (outputs copied)."""
        with torch.inference_mode():
            if self._graph is None and self._calls < self._warmup:
                self._calls += 1
                return self._step(actions)
            self._put_back_rebound()
            if self.emulate:
                before = snapshot(self.env)
                outputs = self._step(actions)
                reconcile(before, self.env)
                self._paths = tensor_paths(before)
                return outputs
            if self._graph is None:
                self._capture(actions)
            else:
                assert self._actions is not None
                self._actions.copy_(actions)
            assert self._graph is not None
            self._graph.replay()
            if self.replays > 0:
                setattr(self.env, COUNTER, getattr(self.env, COUNTER) + 1)
            self.replays += 1
            return _clone(self._outputs)

    def _capture(self, actions: torch.Tensor) -> None:
        env = self.env
        self._actions = actions.detach().clone()
        before = snapshot(env)
        counter = getattr(env, COUNTER)
        torch.cuda.synchronize(env.device)
        graph = torch.cuda.CUDAGraph()
        graph.register_generator_state(env.generator)
        try:
            with torch.cuda.graph(graph):
                outputs = self._step(self._actions)
                reconcile(before, env)
        except GraphUnsafe as err:  # the step's Python ran on tensors a capture never filled
            raise GraphUnsafe(
                f"{err}; this env's state is now undefined: build it anew, or step it without a graph"
            ) from err
        setattr(env, COUNTER, counter + 1)  # the capture ran the step's Python once: one step, done by the replay
        self._graph, self._outputs = graph, outputs
        self._paths = tensor_paths(before)

    def _put_back_rebound(self) -> None:
        """Copy into the graph's tensors any state tensor rebound since the last replay (eagerly)."""
        put_back_rebound(self.env, self._paths)


def put_back_rebound(env: Any, paths: list[tuple[tuple, torch.Tensor]]) -> None:
    """Copy into each tensor of ``paths`` (those a capture of ``env``'s step recorded, :func:`tensor_paths`) the
    value its place under ``env`` now holds, where something outside the step rebound it, and put it back there."""
    for path, tensor in paths:
        owner = env
        for key in path[:-1]:
            owner = _get(owner, key)
        now = _get(owner, path[-1])
        if now is tensor:
            continue
        restored = _put_back(tensor, now, "env." + ".".join(map(str, path)))
        if isinstance(owner, (dict, list)):
            owner[path[-1]] = restored
        elif isinstance(owner, TensorDict):
            owner.set(path[-1], restored)
        else:
            object.__setattr__(owner, path[-1], restored)


def physics_in_torch_capture(device: Any, substeps: Callable[[], None]) -> None:
    """Run ``substeps`` (warp launches on the warp ``device``) into the CUDA graph torch is capturing
    on its current stream: warp is told the capture is external, so it records into it."""
    stream = wp.stream_from_torch(torch.cuda.current_stream())
    with wp.ScopedDevice(device), wp.ScopedStream(stream, sync_enter=False):
        wp.capture_begin(stream=stream, external=True, capture_mode=wp.CaptureMode.GLOBAL)
        try:
            substeps()
        finally:
            wp.capture_end(stream=stream)
