"""The README's main job over several seeds: train each, evaluate it as play.py does, tabulate the spread.

``scripts/main_job.py`` runs it. Every seed is ``train.py``'s main job (``flat``, PPO, CPU, 128 worlds, 300
iterations unless told otherwise) with its own run dir under ``OUT``, then ``play.py``'s evaluation of its
final checkpoint (200 episodes by default, into ``OUT/seed<S>/eval``). ``OUT/main_job.json`` and
``OUT/main_job.md`` hold one row per seed (success, time-out and fall rates, mean speed, training wall
time), the median and the worst of each column, and what the numbers were measured on: the CPU model,
the core count, torch's intra-op threads and the git commit. A seed whose evaluation is already in
``OUT`` (from an earlier, interrupted call) is not run again.
"""

from __future__ import annotations

import json
import os
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from legged_firl import ranges
from legged_firl.atomic import write_text_atomic
from legged_firl.errors import InputError

DEFAULT_SEEDS = (0, 1, 2, 3, 4)
COLUMNS = ("success_rate", "timeout_rate", "fall_rate", "speed_mps", "train_wall_s")
"""The table's columns, in order."""
WORST_IS_LOW = {
    "success_rate": True,
    "timeout_rate": False,
    "fall_rate": False,
    "speed_mps": True,
    "train_wall_s": False,
}
"""Which end of each column is the worst: the lowest success and speed, the highest time-outs, falls and time."""
SEED_RECORD = "main_job_seed.json"
"""Written into a seed's run dir once its evaluation is done (its presence skips the seed on a rerun)."""


@dataclass(kw_only=True)
class MainJobRequest:
    """What main_job.py was asked to do."""

    seeds: Sequence[int] = DEFAULT_SEEDS
    iterations: int | None = None
    """Learning iterations per seed (None: train.py's CPU default, 300)."""
    out: str = "runs/main_job"
    episodes: int = 200
    """Evaluation episodes per seed (play.py's ``--episodes``)."""
    num_envs: int | None = None
    """Training worlds (None: train.py's CPU default, 128)."""
    clock: Callable[[], float] = field(default=time.monotonic, repr=False)
    """Seconds on a monotonic clock, what the training wall time is measured with (a test injects its own)."""


def cpu_model() -> str:
    """The processor's model name from ``/proc/cpuinfo`` (``"unknown"`` where there is none)."""
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return "unknown"


def machine() -> dict[str, Any]:
    """What the table was measured on: CPU model, cores, torch's intra-op threads, git commit, packages."""
    from legged_firl.study.runner import head_commit
    from legged_firl.versions import package_versions

    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "commit": head_commit(),
        "versions": package_versions(),
    }


def _check(req: MainJobRequest) -> None:
    if not req.seeds:
        raise InputError("--seeds: no seed given; allowed: one or more integers in [0, 2**32-1]")
    if len(set(req.seeds)) != len(req.seeds):
        raise InputError(f"--seeds {' '.join(map(str, req.seeds))}: a seed is repeated; allowed: distinct seeds")
    for seed in req.seeds:
        ranges.check_seed("--seeds", seed)
    if req.iterations is not None:
        ranges.check_int("--iterations", req.iterations, 1, ranges.MAX_ITERATIONS)
    ranges.check_int("--episodes", req.episodes, 1, ranges.MAX_EPISODES)


def _training_threads(run_dir: Path) -> int | None:
    """torch's intra-op threads in the seed's training, as its ``config.json`` recorded them (None: not recorded)."""
    config = run_dir / "config.json"
    return json.loads(config.read_text()).get("torch_threads") if config.is_file() else None


def run_seed(req: MainJobRequest, seed: int) -> dict[str, Any]:
    """Train and evaluate one seed (or read its record if an earlier call finished it); returns its row."""
    from legged_firl.eval.evaluate import PlayRequest, play
    from legged_firl.training import TrainRequest, final_checkpoint, plan_training, train

    run_dir = Path(req.out) / f"seed{seed}"
    record = run_dir / SEED_RECORD
    if record.is_file():
        row = json.loads(record.read_text())
        row.setdefault("torch_threads", _training_threads(run_dir))
        wanted = {"iterations": req.iterations or row["iterations"], "episodes": req.episodes}
        if any(row[k] != v for k, v in wanted.items()):
            raise InputError(
                f"--out {req.out!r} holds seed {seed} with {row['iterations']} iterations and {row['episodes']}"
                f" episodes, not {wanted['iterations']} and {wanted['episodes']}; use another --out"
            )
        return row
    plan = plan_training(
        TrainRequest(seed=seed, max_iterations=req.iterations, num_envs=req.num_envs, run_dir=str(run_dir))
    )
    started = req.clock()
    train(plan)
    train_wall_s = req.clock() - started
    checkpoint = final_checkpoint(run_dir)
    if checkpoint is None:  # train() always saves the last iteration; a missing one is a broken run dir
        raise InputError(f"{str(run_dir)!r}: training wrote no checkpoint")
    report = play(PlayRequest(checkpoint=str(checkpoint), episodes=req.episodes, out=str(run_dir / "eval")))
    row = {
        "seed": seed,
        "success_rate": report["success_rate"],
        "timeout_rate": report["timeout_rate"],
        "fall_rate": report["fall_rate"],
        "speed_mps": report["speed_mps"]["mean"],
        "train_wall_s": round(train_wall_s, 1),
        "iterations": plan.max_iterations,
        "episodes": report["episodes"],
        "torch_threads": _training_threads(run_dir),
        "checkpoint": str(checkpoint),
    }
    write_text_atomic(record, json.dumps(row, indent=2))
    return row


def summarize(rows: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """``{"median": {column: value}, "worst": {column: value}}`` over the seeds' rows."""
    return {
        "median": {c: float(statistics.median(r[c] for r in rows)) for c in COLUMNS},
        "worst": {c: float((min if WORST_IS_LOW[c] else max)(r[c] for r in rows)) for c in COLUMNS},
    }


def to_markdown(report: dict[str, Any]) -> str:
    """The table of :func:`run_main_job`'s report, with the machine it was measured on."""

    def cells(values: dict[str, Any]) -> str:
        rates = [f"{100.0 * values[c]:.1f} %" for c in ("success_rate", "timeout_rate", "fall_rate")]
        return " | ".join([*rates, f"{values['speed_mps']:.3f}", f"{values['train_wall_s']:.0f}"])

    m = report["machine"]
    threads = sorted({row.get("torch_threads") or m["torch_threads"] for row in report["seeds"]})
    lines = [
        f"Main job (`python scripts/train.py`, {report['iterations']} iterations) per seed, each evaluated over"
        f" {report['episodes']} episodes (`play.py`).",
        "",
        f"Measured on: {m['cpu']}, {m['cores']} cores, torch {' / '.join(map(str, threads))} threads in training"
        f" ({m['torch_cpu_capability']}), commit {m['commit'] or 'unknown'}.",
        "",
        "| seed | success | time-outs | falls | speed (m/s) | training wall time (s) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    lines += [f"| {row['seed']} | {cells(row)} |" for row in report["seeds"]]
    lines += [f"| {name} | {cells(report['summary'][name])} |" for name in ("median", "worst")]
    return "\n".join(lines) + "\n"


def run_main_job(req: MainJobRequest) -> dict[str, Any]:
    """Every seed of ``req`` (validated first), then ``OUT/main_job.json`` and ``OUT/main_job.md``; returns the report."""
    _check(req)
    out = Path(req.out)
    rows = []
    for seed in req.seeds:
        rows.append(run_seed(req, seed))
        print(f"main_job: seed {seed}: success {100.0 * rows[-1]['success_rate']:.1f} %", flush=True)
    report = {
        "iterations": rows[0]["iterations"],
        "episodes": req.episodes,
        "machine": machine(),
        "seeds": rows,
        "summary": summarize(rows),
    }
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "main_job.json", json.dumps(report, indent=2))
    write_text_atomic(out / "main_job.md", to_markdown(report))
    return report
