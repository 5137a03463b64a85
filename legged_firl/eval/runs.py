"""Evaluated runs read from disk: one report (``metrics.json``) and the identity of the run behind it.

Input, per run directory ``RUN_DIR``: ``RUN_DIR/metrics.json`` or, when the run's evaluation
was written below it, ``RUN_DIR/eval/metrics.json`` (play.py's report, see
:mod:`legged_firl.eval.metrics`). Its ``"run"`` field identifies the run::

    "run": {"task": "ramp_climb", "algo": "firl", "seed": 0,        # required
            "variant": "alpha=0.1",                                # optional free text, or
            "overrides": {"algo.alpha": 0.1}}                      # optional --set overrides

An optional ``RUN_DIR/sweep_point.json`` (written by the sweep and the study harness) holds the same
keys; the report's ``"run"`` field wins where both give one. Runs are grouped by
(task, algo, variant): ``variant`` when given, else the overrides as ``k=v,k=v`` sorted by key,
else empty. So the points of a hyper-parameter sweep stay apart while seeds pool.

Every numeric metric is flattened (``estimator_error_deg.mean``, ``failures.height``; the ``"run"``
and ``"evaluation"`` settings fields are not metrics). A swept setting's value (:func:`swept_value`)
is read from train.py's ``config.json`` beside the report, one folder up (the study's and the
sweep's layout) or beside the run's checkpoint.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from legged_firl.errors import InputError
from legged_firl.rl.presets import setting_value

RUN_KEYS: tuple[str, ...] = ("task", "algo", "seed")
"""Keys the ``"run"`` field must have."""

NON_METRIC_FIELDS: frozenset[str] = frozenset({"run", "evaluation"})
"""Top-level report fields that describe the run or the evaluation settings, not its results."""

SWEEP_POINT_FILE = "sweep_point.json"
"""Optional run-info file next to the report, written by the sweep."""

CONFIG_FILE = "config.json"
"""train.py's resolved configuration of a run, where a swept setting's value is read."""

ITERATION = "iteration"
"""The ``sweep`` over checkpoints: the training iteration of the evaluated checkpoint (``run.iteration``)."""


@dataclass(frozen=True)
class RunResult:
    """One evaluated run: its identity and its flattened numeric metrics."""

    path: Path
    """The ``metrics.json`` read."""
    task: str
    algo: str
    seed: int
    variant: str
    """Hyper-parameter variant within (task, algo); ``""`` when there is none."""
    metrics: dict[str, float]
    """Numeric metrics, nested dicts flattened with dots."""
    yardstick: dict[str, Any] | None = None
    """The cost table the yardstick figures were measured with; None in reports from before it was recorded."""
    checkpoint: str | None = None
    """The evaluated checkpoint's path (the report's ``run.checkpoint``), where given."""
    iteration: int | None = None
    """Training iteration of the evaluated checkpoint (the report's ``run.iteration``), where given."""

    @property
    def label(self) -> str:
        """Method name in tables and plots: ``algo`` or ``algo [variant]``."""
        return f"{self.algo} [{self.variant}]" if self.variant else self.algo


def flatten_metrics(report: dict[str, Any], prefix: str = "") -> dict[str, float]:
    """Numeric leaves of ``report`` keyed by dotted path; :data:`NON_METRIC_FIELDS` and text are skipped."""
    flat: dict[str, float] = {}
    for key, value in report.items():
        name = f"{prefix}{key}"
        if not prefix and key in NON_METRIC_FIELDS:
            continue
        if isinstance(value, dict):
            flat.update(flatten_metrics(value, f"{name}."))
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            flat[name] = float(value)
    return flat


def read_json(path: Path) -> Any:
    """``path``'s JSON; a missing or broken file is an :class:`InputError` naming it."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputError(f"{path}: not readable JSON ({err})") from err


def _variant(run: dict[str, Any], where: Path) -> str:
    """The run's variant text: ``variant``, else sorted ``overrides`` as ``k=v,k=v``, else ``""``."""
    if run.get("variant") not in (None, ""):
        return str(run["variant"])
    overrides = run.get("overrides")
    if not overrides:
        return ""
    if isinstance(overrides, dict):
        pairs = [f"{key}={value}" for key, value in overrides.items()]
    elif isinstance(overrides, list) and all(isinstance(item, str) for item in overrides):
        pairs = list(overrides)
    else:
        raise InputError(f"{where}: run.overrides {overrides!r}; allowed: a {{key: value}} table or a list of 'k=v'")
    return ",".join(sorted(pairs))


def find_report(run_dir: str | os.PathLike[str]) -> Path:
    """``RUN_DIR/metrics.json``, else ``RUN_DIR/eval/metrics.json``; InputError naming both if neither exists."""
    root = Path(run_dir)
    for candidate in (root / "metrics.json", root / "eval" / "metrics.json"):
        if candidate.is_file():
            return candidate
    raise InputError(f"{root}: no metrics.json; allowed: a run dir holding metrics.json or eval/metrics.json")


def load_run(run_dir: str | os.PathLike[str]) -> RunResult:
    """Read one run's report and identity (see the module docstring for the file format)."""
    path = find_report(run_dir)
    report = read_json(path)
    if not isinstance(report, dict):
        raise InputError(f"{path}: top level is {type(report).__name__}; allowed: a JSON object")
    run: dict[str, Any] = {}
    sweep_point = Path(run_dir) / SWEEP_POINT_FILE
    if sweep_point.is_file():
        point = read_json(sweep_point)
        if isinstance(point, dict):
            run.update(point)
    reported = report.get("run")
    if reported is not None and not isinstance(reported, dict):
        raise InputError(f"{path}: run field is {reported!r}; allowed: an object with {', '.join(RUN_KEYS)}")
    run.update(reported or {})
    missing = [key for key in RUN_KEYS if key not in run]
    if missing:
        raise InputError(f"{path}: run field lacks {', '.join(missing)}; required: {', '.join(RUN_KEYS)}")
    seed = run["seed"]
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise InputError(f"{path}: run.seed {seed!r}; allowed: an integer")
    return RunResult(
        path=path,
        task=str(run["task"]),
        algo=str(run["algo"]),
        seed=seed,
        variant=_variant(run, path),
        metrics=flatten_metrics(report),
        yardstick=_yardstick(report),
        checkpoint=run["checkpoint"] if isinstance(run.get("checkpoint"), str) and run["checkpoint"] else None,
        iteration=run["iteration"] if isinstance(run.get("iteration"), int) and run["iteration"] >= 0 else None,
    )


def _find_config(run: RunResult) -> Path | None:
    """train.py's config.json of ``run``: beside its report, one folder up, or beside its checkpoint."""
    candidates = [run.path.parent / CONFIG_FILE, run.path.parent.parent / CONFIG_FILE]
    if run.checkpoint is not None:
        candidates.append(Path(run.checkpoint).parent / CONFIG_FILE)
    return next((path for path in candidates if path.is_file()), None)


def swept_value(run: RunResult, key: str) -> float:
    """The run's value of the ``--set`` key ``key`` (default or overridden), from its config.json;
    for :data:`ITERATION`, its checkpoint's iteration."""
    if key == ITERATION:
        if run.iteration is None:
            raise InputError(f"--sweep {ITERATION}: {run.path} names no run.iteration; allowed: play.py's reports")
        return float(run.iteration)
    config_path = _find_config(run)
    if config_path is None:
        raise InputError(
            f"{run.path}: no {CONFIG_FILE} beside it, one folder up or at its checkpoint to read --sweep {key} from"
        )
    config = read_json(config_path)
    task_config = config.get("task") if isinstance(config, dict) else None
    if not isinstance(task_config, dict):
        raise InputError(f"{config_path}: no 'task' table; allowed: the config.json train.py writes")
    value = setting_value(task_config, str(config.get("algo", run.algo)), key)
    if value is None:
        raise InputError(f"--sweep {key}: run {config_path.parent} has no such setting; allowed: a --set key it has")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"--sweep {key}: run {config_path.parent} has {value!r}; allowed: a setting with a number")
    return float(value)


def _yardstick(report: dict[str, Any]) -> dict[str, Any] | None:
    ruler = report.get("yardstick")
    cost = ruler.get("cost") if isinstance(ruler, dict) else None
    return cost if isinstance(cost, dict) else None
