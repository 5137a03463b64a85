"""The plain-text table of a ``benchmark.py`` report (:func:`legged_firl.benchmark.measure`'s JSON)."""

from __future__ import annotations

from functools import partial
from typing import Any


def _optional_figure(row: dict[str, Any], key: str, fmt: str, setting: str) -> str:
    """``row[key]`` formatted; else "failed" where ``setting`` failed (``row["errors"]``), "-" where not asked for."""
    if row.get(key) is not None:
        return format(row[key], fmt)
    return "failed" if setting in (row.get("errors") or {}) else "-"


def table(report: dict[str, Any]) -> str:
    """Plain-text table of a report."""
    head = [
        "envs",
        "bare phys/s",
        "bare same st",
        "env phys/s",
        "ratio",
        "ratio same st",
        "env steps/s",
        "graph steps/s",
        "train steps/s",
        "graph train/s",
        "iter s",
        "update s",
        "updgr train/s",
        "updgr upd s",
        "rollgr train/s",
    ]
    lines = [
        f"{report['task']} / {report['algo']} on {report['device']} ({report['device_name']})",
        "  ".join(f"{h:>13}" for h in head),
    ]
    for r in report["results"]:
        figure = partial(_optional_figure, r)
        vals = [
            r["num_envs"],
            f"{r['bare_physics_steps_per_s']:.0f}",
            f"{r['bare_physics_from_env_state_steps_per_s']:.0f}",
            f"{r['env_physics_steps_per_s']:.0f}",
            f"{r['physics_ratio']:.2f}",
            f"{r['physics_ratio_same_state']:.2f}",
            f"{r['env_steps_per_s']:.0f}",
            figure("env_steps_per_s_step_graph", ".0f", "step_graph"),
            f"{r['train_steps_per_s']:.0f}",
            figure("train_steps_per_s_step_graph", ".0f", "step_graph"),
            f"{r['train_iteration_s']:.3f}",
            f"{r['update_s']:.3f}",
            figure("train_steps_per_s_update_graph", ".0f", "update_graph"),
            figure("update_s_update_graph", ".3f", "update_graph"),
            figure("train_steps_per_s_rollout_graph", ".0f", "rollout_graph"),
        ]
        lines.append("  ".join(f"{v:>13}" for v in vals))
    for r in report["results"]:
        bare_over = r.get("bare_overflow_worlds") or []
        if any(bare_over) or r.get("env_constraint_overflows"):
            lines.append(
                f"{r['num_envs']} worlds, over njmax (rows dropped): bare physics {' / '.join(map(str, bare_over))}"
                f" worlds (keyframe / env states), env {r.get('env_constraint_overflows', 0)} world-steps"
            )
    for r in report["results"]:
        for setting, error in (r.get("errors") or {}).items():
            lines.append(f"{r['num_envs']} worlds, {setting} failed: {error}")
    for r in report["results"]:
        if r.get("profile_iteration"):
            reads = ", ".join(f"{k} {v}" for k, v in r["profile_iteration"]["host_reads"].items())
            lines.append(f"one training iteration, {r['num_envs']} worlds: waits for the device: {reads}")
            for site, count in (r["profile_iteration"]["sync_sites"] or {}).items():
                lines.append(f"  {count:6d} synchronising calls at {site}")
            lines.append(r["profile_iteration"]["by_self_cpu_time"])
    for r in report["results"]:
        if r.get("collision_sets"):
            sets = r["collision_sets"]
            lines.append(
                f"bare physics from the env's states, {r['num_envs']} worlds, by robot collisions with the terrain:"
            )
            lines.append("  ".join(f"{k:>13}" for k in sets))
            lines.append("  ".join(f"{v:>13.0f}" for v in sets.values()))
    return "\n".join(lines)
