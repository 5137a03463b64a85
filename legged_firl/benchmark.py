"""Throughput of the stack in one run: bare mujoco-warp, the env step, and end-to-end training.

- ``bare_physics_steps_per_s``: ``mjw.step`` of the task's compiled model, captured as one graph
  per physics step, random position targets, no env around it.
- ``env_physics_steps_per_s``: the captured decimation graph that ``env.step`` replays, timed
  alone on the env's own worlds (physics steps = worlds × decimation per replay).
- ``env_steps_per_s``: whole ``env.step`` calls (physics + observations, cost, reward, resets).
- ``train_steps_per_s``: rsl-rl iterations (collection + update + the logger, as ``train.py`` runs them, checkpoints
  aside) of the chosen algorithm;
  ``update_s`` is the part of an iteration spent in the algorithm's update (timed around ``alg.update``,
  synchronised), the rest is collection.
- ``profile_iteration`` (``--profile-iteration``): torch.profiler tables of one training iteration in the last
  setting trained, and its waits for the device (``host_reads``).
- ``collision_sets`` (``--collision-sets``): bare physics from the env's own states with some of the
  robot's terrain collisions switched off (the base, the thighs, the shanks, base and thighs as
  ``physics.terrain_contacts = "feet_shanks"`` does, all but the feet): what
  each kind of collision pair costs, the data for a contact diet. These models differ in physics;
  the figure is speed only.
Ratios: ``physics_ratio = env_physics / bare`` (the env's overhead on the physics itself) and
``env_over_bare_env_bound = env_steps·decimation / bare`` (the whole step against the physics bound).

A setting asked for beside the plain figures (the eager step, the step, update and rollout graphs, the profiles,
the collision sets) that fails at run time (a CUDA error, a capture's ``GraphUnsafe``, out of memory: a
``RuntimeError``) leaves its figure empty and its error's first line in the row's ``errors``; the other settings
are still measured (after a failed graph capture only those before it), and ``on_row`` receives each world
count's row as soon as it is done.
"""

from __future__ import annotations

import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any, TypeVar

import mujoco
import mujoco_warp as mjw
import torch
import warp as wp

from legged_firl.bench_policy import checkpoint_policy, policy_run, walk_with_policy
from legged_firl.bench_profile import profile_env_step, profile_iteration, scratch_runner, sync
from legged_firl.envs.planar_task import PlanarTaskConfig
from legged_firl.envs.task import load_task, split_overrides
from legged_firl.errors import InputError
from legged_firl.rl import presets
from legged_firl.rl.runner import FirlRunner
from legged_firl.robots import BASE_GEOM, FOOT_GEOM_FMT, SHANK_GEOM_FMT, THIGH_GEOM_FMT
from legged_firl.sim import resolve_device
from legged_firl.training import build_env
from legged_firl.versions import package_versions


@dataclass(kw_only=True)
class BenchRequest:
    """What to measure."""

    task: str = "flat"
    algo: str = "ppo"
    device: str = "cpu"
    num_envs: list[int]
    steps: int = 50
    """Timed env steps (and bare physics steps × decimation) per measurement, after warm-up."""
    train_iterations: int = 3
    overrides: list[str]
    eager: bool = False
    """Also time env.step with eager (uncaptured) physics, for the capture speed-up."""
    step_graph: bool = False
    """Also time env.step replayed as one CUDA graph, and train with it (CUDA only)."""
    profile_steps: int = 0
    """If > 0, add a torch.profiler table of that many env steps per world count (key ``profile``)."""
    collision_sets: bool = False
    """Also time bare physics with some robot geoms' terrain collision off (quadruped tasks)."""
    update_graph: bool = False
    """Also train with ``algo.update_graph`` (after the step graph's training where ``step_graph``)."""
    rollout_graph: bool = False
    """Also train with each rollout step as one CUDA graph (with the update graph where ``update_graph``; CUDA)."""
    profile_iteration: bool = False
    """Also profile one training iteration in the last setting trained (key ``profile_iteration``)."""
    policy: str | None = None
    """A train.py checkpoint of ``task`` and ``algo`` whose actor walks the worlds before the timings
    (:mod:`legged_firl.bench_policy`); the env is the checkpoint's task."""


COLLISION_SETS: dict[str, tuple[str, ...]] = {
    "all": (),
    "no base": ("base",),
    "no thighs": ("thigh",),
    "no shanks": ("shank",),
    "feet + shanks": ("base", "thigh"),
    "feet only": ("base", "thigh", "shank"),
}
"""Named sets of collision geom kinds switched off (kinds as :func:`_geom_kind` names them)."""


def _timed(fn, repeats: int, device: str) -> float:
    sync(device)
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    sync(device)
    return time.perf_counter() - start


def bare_world(env, from_env_state: bool = False, model=None):
    """A fresh ``(model, data)`` pair of the env's worlds for bare ``mjw.step``: ``model`` (default: the env's
    own compiled model on the device) and new data from the keyframe, or, with ``from_env_state``, from the
    env's current joint state and targets (robots mid-gait or fallen, as the env's own physics sees them)."""
    sim = env.sim
    m = sim.model if model is None else model
    with wp.ScopedDevice(sim.wp_device):
        d = mjw.put_data(
            sim.mj_model,
            _fresh_data(sim.mj_model),
            nworld=sim.num_worlds,
            nconmax=sim.naconmax // sim.num_worlds,
            njmax=sim.njmax,
        )
        ctrl = wp.to_torch(d.ctrl)
        rest = getattr(env, "default_joint_pos", None)  # the quadruped's position targets; planar models take torques
        ctrl.copy_((0.0 if rest is None else rest.expand_as(ctrl)) + 0.1 * torch.randn_like(ctrl))
        if from_env_state:
            ctrl.copy_(sim.ctrl)
            wp.to_torch(d.qpos).copy_(sim.qpos)
            wp.to_torch(d.qvel).copy_(sim.qvel)
        sync(env.device)  # torch's writes land before warp's stream reads them
    return m, d


def bare_physics(env, steps: int, from_env_state: bool = False, model=None) -> tuple[float, int]:
    """Physics steps/s of plain captured ``mjw.step`` on the worlds of :func:`bare_world` (same arguments), and
    the worlds whose last timed step asked for more constraint rows than ``njmax`` (mujoco-warp drops the rest
    and only prints a warning, so a figure with such worlds timed less physics than the env's).

    The gap between the keyframe's figure and the env's states' is the contact load.
    """
    sim = env.sim
    m, d = bare_world(env, from_env_state, model)
    with wp.ScopedDevice(sim.wp_device):
        mjw.step(m, d)
        graph = sim.capture(lambda: mjw.step(m, d))

        def one() -> None:
            sim.launch(graph)

        for _ in range(3):
            one()
        seconds = _timed(one, steps * sim.decimation, env.device)
    over_njmax = int((wp.to_torch(d.nefc) > sim.njmax).sum())
    return sim.num_worlds * steps * sim.decimation / seconds, over_njmax


def _geom_kind(env, name: str) -> str | None:
    """``"base"``, ``"thigh"``, ``"shank"`` or ``"foot"`` for the robot's named collision geoms, else None."""
    if name == BASE_GEOM:
        return "base"
    for leg in env.recipe.legs:
        for kind, fmt in (("thigh", THIGH_GEOM_FMT), ("shank", SHANK_GEOM_FMT), ("foot", FOOT_GEOM_FMT)):
            if name == fmt.format(leg=leg):
                return kind
    return None


def collision_set_physics(env, steps: int) -> dict[str, float]:
    """Bare physics steps/s from the env's states for each of :data:`COLLISION_SETS`.

    Each set is a copy of the env's compiled model with those geoms' ``contype`` zeroed (they no
    longer collide with the terrain), put on the device afresh; "all" is the unchanged model put the
    same way, so the figures compare with each other (not with ``bare_physics_steps_per_s``, whose
    model carries the env's per-world randomised fields).
    """
    return {
        label: bare_physics(env, steps, from_env_state=True, model=collision_set_model(env, dropped))[0]
        for label, dropped in COLLISION_SETS.items()
    }


def collision_set_model(env, dropped):
    """The env's compiled model on its device with the geoms of the kinds in ``dropped`` (``"base"``,
    ``"thigh"``, ``"shank"``, ``"foot"``) no longer colliding (``contype`` 0)."""
    mj_model = env.sim.mj_model
    copy = mj_model.__copy__()
    for i in range(mj_model.ngeom):
        if _geom_kind(env, mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_GEOM, i)) in dropped:
            copy.geom_contype[i] = 0
    with wp.ScopedDevice(env.sim.wp_device):
        model = mjw.put_model(copy)
    model.opt.warn_overflow = env.sim.model.opt.warn_overflow
    return model


def _fresh_data(model):
    import mujoco

    data = mujoco.MjData(model)
    if model.nkey:
        mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_forward(model, data)
    return data


def _time_updates(runner: FirlRunner, device: str) -> list[float]:
    """Wrap ``runner.alg.update`` so that each call's duration (synchronised) is appended to the returned list."""
    times: list[float] = []
    update = runner.alg.update

    def timed(*args: Any, **kwargs: Any) -> Any:
        sync(device)
        start = time.perf_counter()
        out = update(*args, **kwargs)
        sync(device)
        times.append(time.perf_counter() - start)
        return out

    runner.alg.update = timed  # type: ignore[method-assign]
    return times


def _train(
    env: Any, cfg: dict[str, Any], iterations: int, device: str, rollout_graph: bool = False
) -> tuple[float, list[float]]:
    """Seconds for ``iterations`` rsl-rl iterations as ``train.py`` trains them (the logger summing each step and
    writing its event file, to a scratch folder; no checkpoints), and each of those iterations' update seconds.

    Timed from the end of the first to the end of the last of ``iterations + 1`` iterations, after a warm-up one
    (allocations, the first backward, a graph's capture), so the writer's start is not in the time; with
    ``rollout_graph`` the rollouts' graphs are captured in the first timed iteration's, which is not timed either.
    """
    stamps: list[float] = []
    with scratch_runner(env, cfg, device) as runner:
        if rollout_graph:
            runner.enable_rollout_graph()
        runner.learn(1)
        update_times = _time_updates(runner, device)
        logged = runner.logger.on_iteration_logged

        def stamp(it: int) -> None:
            logged(it)
            sync(device)
            stamps.append(time.perf_counter())

        runner.logger.on_iteration_logged = stamp
        runner.learn(iterations + 1)
    return stamps[-1] - stamps[0], update_times[1:]


_T = TypeVar("_T")


GRAPH_SETTINGS = ("step_graph", "update_graph", "rollout_graph")
"""Settings that capture CUDA graphs: a failed capture can leave the env's state and torch's CUDA generator
unusable (a capture that raised left the generator in its capture state on an H100), so none runs after one."""


def _optional(errors: dict[str, str], setting: str, run: Callable[[], _T]) -> _T | None:
    """``run()``, or None with the error's first line in ``errors[setting]`` where it raises a ``RuntimeError``
    (torch's CUDA errors and ``GraphUnsafe`` are ones): one setting's failure is a result, not the run's end.
    After a failed capture (:data:`GRAPH_SETTINGS`) the later settings are not run, and say so."""
    failed_capture = next((name for name in errors if name in GRAPH_SETTINGS), None)
    if failed_capture is not None:
        errors[setting] = f"not run: {failed_capture} failed before it"
        return None
    try:
        return run()
    except RuntimeError as err:
        lines = str(err).strip().splitlines()
        errors[setting] = f"{type(err).__name__}: {lines[0] if lines else ''}"
        return None


def _bench_train_cfg(algo: str, settings: dict[str, Any]) -> dict[str, Any]:
    """The train config of ``algo`` with ``settings``, without rsl-rl's per-iteration NaN check (a host sync)."""
    cfg = presets.make_train_cfg(algo, dict(settings))
    cfg["check_for_nan"] = False
    return cfg


def measure(req: BenchRequest, on_row: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Run every measurement for each world count; returns the JSON-ready report (``on_row`` gets each row)."""
    device = resolve_device(req.device)
    policy_infos = None
    if req.policy is None:
        task = load_task(req.task, split_overrides(req.overrides))
    else:
        task, policy_infos = policy_run(req.policy, req.task, req.algo, req.overrides)
    if req.collision_sets and isinstance(task, PlanarTaskConfig):
        raise InputError(f"--collision-sets needs a quadruped task; {req.task!r} is a planar model")
    rows = []
    for num_envs in req.num_envs:
        rows.append(_measure_row(req, task, device, num_envs, policy_infos))
        if on_row is not None:
            on_row(rows[-1])
    return {
        "task": req.task,
        "algo": req.algo,
        "device": device,
        "device_name": torch.cuda.get_device_name(device)
        if device.startswith("cuda")
        else platform.processor() or platform.machine(),
        "cpu_count": __import__("os").cpu_count(),
        "versions": package_versions(),
        "results": rows,
    }


def _measure_row(
    req: BenchRequest, task: Any, device: str, num_envs: int, policy_infos: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Every measurement at ``num_envs`` worlds: one row of the report (``policy_infos``: a ``--policy``'s run record)."""
    start = time.perf_counter()
    env = build_env(task, req.algo, num_envs, device, seed=0)
    build_s = time.perf_counter() - start
    gen = torch.Generator(device=device).manual_seed(0)
    actions = 0.3 * torch.randn(num_envs, env.num_actions, device=device, generator=gen)
    errors: dict[str, str] = {}

    if req.policy is not None and policy_infos is not None:
        actions = walk_with_policy(env, checkpoint_policy(env, policy_infos, req.policy, device))
    for _ in range(5):
        env.step(actions)
    env_s = _timed(partial(env.step, actions), req.steps, device)
    physics_s = _timed(env.sim.step, req.steps, device)
    bare, bare_over = bare_physics(env, req.steps)
    bare_env_state, bare_env_state_over = bare_physics(env, req.steps, from_env_state=True)

    profile_table = None
    if req.profile_steps > 0:
        profile_table = _optional(errors, "profile", lambda: profile_env_step(env, actions, req.profile_steps))

    eager_sps = None
    if req.eager:

        def eager() -> float:
            eager_env = build_env(task, req.algo, num_envs, device, seed=0, capture=False)
            eager_steps = max(req.steps // 5, 5)
            return num_envs * eager_steps / _timed(partial(eager_env.step, actions), eager_steps, device)

        eager_sps = _optional(errors, "eager", eager)

    cfg = _bench_train_cfg(req.algo, task.algo)
    steps_per_iter = cfg["num_steps_per_env"] * num_envs
    train_s, update_times = _train(env, cfg, req.train_iterations, device)

    sets = None
    if req.collision_sets:
        sets = _optional(errors, "collision_sets", lambda: collision_set_physics(env, req.steps))

    graph_sps = graph_train_sps = None
    if req.step_graph:

        def step_graph() -> tuple[float, float]:
            env.enable_step_graph()
            for _ in range(5):  # two eager warm-up steps, the capture, two replays
                env.step(actions)
            sps = num_envs * req.steps / _timed(partial(env.step, actions), req.steps, device)
            return sps, steps_per_iter * req.train_iterations / _train(env, cfg, req.train_iterations, device)[0]

        graph_sps, graph_train_sps = _optional(errors, "step_graph", step_graph) or (None, None)

    updates_graphed = None  # (training env steps/s, update s) with algo.update_graph
    if req.update_graph:
        cfg = _bench_train_cfg(req.algo, {**task.algo, "update_graph": True})

        def update_graph() -> tuple[float, float]:
            seconds, times = _train(env, cfg, req.train_iterations, device)
            return steps_per_iter * req.train_iterations / seconds, sum(times) / max(len(times), 1)

        updates_graphed = _optional(errors, "update_graph", update_graph)
    rollout_graphed = None  # training env steps/s with each rollout step as one graph
    if req.rollout_graph:

        def rollout_graph() -> float:
            seconds, _ = _train(env, cfg, req.train_iterations, device, rollout_graph=True)
            return steps_per_iter * req.train_iterations / seconds

        rollout_graphed = _optional(errors, "rollout_graph", rollout_graph)
    iteration_profile = None
    if req.profile_iteration:
        iteration_profile = _optional(errors, "profile_iteration", lambda: profile_iteration(env, cfg, device))

    env_sps = num_envs * req.steps / env_s
    env_physics = num_envs * env.sim.decimation * req.steps / physics_s
    return {
        "num_envs": num_envs,
        "policy": req.policy,
        "env_build_s": build_s,
        "first_step_compile_s": env.sim.compile_report.first_step_s,
        "bare_physics_steps_per_s": bare,
        "env_physics_steps_per_s": env_physics,
        "env_steps_per_s": env_sps,
        "train_steps_per_s": steps_per_iter * req.train_iterations / train_s,
        "train_iteration_s": train_s / req.train_iterations,
        "update_s": sum(update_times) / max(len(update_times), 1),
        "bare_physics_from_env_state_steps_per_s": bare_env_state,
        "bare_overflow_worlds": [bare_over, bare_env_state_over],  # keyframe start, the env's states
        "env_constraint_overflows": int(env.sim.constraint_overflows),
        "physics_ratio": env_physics / bare,
        "physics_ratio_same_state": env_physics / bare_env_state,
        "env_over_bare_env_bound": env_sps * env.sim.decimation / bare,
        "decimation": env.sim.decimation,
        "env_steps_per_s_eager": eager_sps,
        "env_steps_per_s_step_graph": graph_sps,
        "train_steps_per_s_step_graph": graph_train_sps,
        "train_steps_per_s_update_graph": None if updates_graphed is None else updates_graphed[0],
        "update_s_update_graph": None if updates_graphed is None else updates_graphed[1],
        "train_steps_per_s_rollout_graph": rollout_graphed,
        "profile": profile_table,
        "profile_iteration": iteration_profile,
        "collision_sets": sets,
        "errors": errors,
    }
