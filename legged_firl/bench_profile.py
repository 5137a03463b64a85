"""Profiles for ``benchmark.py``: torch.profiler tables of env steps and of a training iteration, and where an
iteration waits for the device."""

from __future__ import annotations

import contextlib
import io
import tempfile
from collections.abc import Iterator
from typing import Any

import torch
import warp as wp

from legged_firl.rl.runner import FirlRunner


def sync(device: str) -> None:
    """Wait for the device's queued work (torch's and warp's)."""
    if device.startswith("cuda"):
        torch.cuda.synchronize(device)
    wp.synchronize()


@contextlib.contextmanager
def scratch_runner(env: Any, cfg: dict[str, Any], device: str) -> Iterator[FirlRunner]:
    """A runner that logs as ``train.py``'s does, into a scratch folder removed afterwards, with rsl-rl's
    summaries kept off stdout and no checkpoints written (what the benchmark times is training)."""
    with tempfile.TemporaryDirectory(prefix="bench_") as log_dir, contextlib.redirect_stdout(io.StringIO()):
        runner = FirlRunner(env, cfg, log_dir=log_dir, device=device)
        runner.save = lambda *args, **kwargs: None  # type: ignore[method-assign]
        try:
            yield runner
        finally:
            runner.close_writer()


def profile_env_step(env, actions: torch.Tensor, steps: int, row_limit: int = 30) -> str:
    """torch.profiler table of ``steps`` env steps: the ops (and warp graph) that take the time.

    Sorted by device time on CUDA (self CPU time on the CPU). The captured physics graph shows as
    one ``cudaGraphLaunch``; everything else in the table is the env's own glue around it.
    """
    from torch.profiler import ProfilerActivity, profile

    activities = [ProfilerActivity.CPU]
    if env.device.startswith("cuda"):
        activities.append(ProfilerActivity.CUDA)
    for _ in range(3):
        env.step(actions)
    sync(env.device)
    with profile(activities=activities) as prof:
        for _ in range(steps):
            env.step(actions)
        sync(env.device)
    sort = "self_cuda_time_total" if env.device.startswith("cuda") else "self_cpu_time_total"
    return prof.key_averages().table(sort_by=sort, row_limit=row_limit)


HOST_READS = ("aten::_local_scalar_dense", "cudaStreamSynchronize", "cudaDeviceSynchronize", "cudaEventSynchronize")
"""Profiler events of a wait for the device: a tensor read as a Python number, and CUDA's synchronisations."""


def profile_iteration(env: Any, cfg: dict[str, Any], device: str, row_limit: int = 25) -> dict[str, Any]:
    """torch.profiler tables of one training iteration (rollout, returns, update and the logger writing to a
    scratch folder, as in ``train.py``) after a warm-up iteration: where an iteration's time goes beyond the env
    step. ``host_reads`` counts the iteration's waits for the device by event (:data:`HOST_READS`): each one
    stops the host from queueing work ahead, and a CUDA graph capture refuses them; on CUDA ``sync_sites`` says
    where they are made (:func:`_sync_sites`, one more iteration)."""
    from torch.profiler import ProfilerActivity, profile

    cuda = device.startswith("cuda")
    activities = [ProfilerActivity.CPU, *([ProfilerActivity.CUDA] if cuda else [])]
    with scratch_runner(env, cfg, device) as runner:
        runner.learn(1)
        sync(device)
        with profile(activities=activities) as prof:
            runner.learn(1)
            sync(device)
        sync_sites = _sync_sites(runner) if cuda else None
    events = prof.key_averages()
    counts = {e.key: e.count for e in events if e.key in HOST_READS}
    return {
        "host_reads": {key: counts.get(key, 0) for key in HOST_READS},
        "sync_sites": sync_sites,
        "by_self_cpu_time": events.table(sort_by="self_cpu_time_total", row_limit=row_limit),
        "by_device_time": events.table(sort_by="self_cuda_time_total", row_limit=row_limit) if cuda else None,
    }


def _sync_sites(runner: FirlRunner, top: int = 20) -> dict[str, int]:
    """One more iteration under torch's CUDA sync debug mode: where the waits for the device are made, as
    ``file:line`` of the Python call that made each (torch warns once per synchronising call), most first."""
    import collections
    import warnings

    sites: collections.Counter[str] = collections.Counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        torch.cuda.set_sync_debug_mode("warn")
        try:
            runner.learn(1)
            torch.cuda.synchronize()
        finally:
            torch.cuda.set_sync_debug_mode("default")
    for w in caught:
        if "synchroniz" in str(w.message):
            sites[f"{w.filename}:{w.lineno}"] += 1
    return dict(sites.most_common(top))
