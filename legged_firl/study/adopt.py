"""``study.py adopt``: a run trained and evaluated outside ``study.py run`` becomes a study summary.

A run trained with ``train.py`` directly (e.g. under a wall-time budget, ``--time-limit-min``) and
evaluated with ``play.py`` gets the same result folder a study run does
(``RESULTS/<task>/<method>/seed<S>/``, :mod:`legged_firl.study.layout`), so ``study.py report``,
``compare.py`` and the published tables read it like any other. What it is made from:

- ``--eval CONDITION=DIR`` per condition: a folder with play.py's ``metrics.json`` (a ``--out`` folder,
  or its ``row<R>/`` of a ``--rows`` call). Every report must name the same run (task, algorithm, seed,
  checkpoint file) and be of its condition: ``eval`` at the task's eval row, ``harder`` one row up,
  ``stochastic`` at the eval row with sampled actions, the perturbed ones with the perturbation set;
- ``--checkpoint CK`` (where it is kept): the task and training settings are read from it, each
  ``--set`` the run was trained with is checked against them, and the tensorboard scalars beside it
  become ``scalars.csv``. Without it (a run whose checkpoint was not kept) the ``--set`` list and
  ``--num-envs`` are recorded as given, and ``run.json`` says they were not checked.

``run.json`` records the training as the adopter states it (card, commit of the tree trained, wall
time) beside what the files say (iterations and env steps from the checkpoint's iteration).
Nothing is written unless every check passes; the folder appears whole (written aside, then renamed).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from legged_firl.atomic import write_text_atomic
from legged_firl.config import to_dict
from legged_firl.envs.task import load_task, split_overrides
from legged_firl.errors import InputError
from legged_firl.eval.compare import SWEEP_POINT_FILE
from legged_firl.rl.runner import safe_torch_load
from legged_firl.study.layout import CONDITIONS, DONE_FILE, SCALARS_FILE, STEPS_PER_ENV, curve_csv, variant_name
from legged_firl.study.plan import checkpoint_iteration
from legged_firl.study.sweep import parse_override

IGNORED = frozenset({"num_envs"})
"""Task-file keys a run may differ in without a ``--set``: the world count is train.py's ``--num-envs``."""
PERTURBATION_KEYS = ("eval.action_noise=", "eval.friction_scale=", "eval.added_mass_frac=")
ADOPTED_BY = "study.py adopt"
"""``run.json``'s ``trained_by`` of an adopted run (a study run has no such key)."""


def _read_report(folder: Path) -> dict[str, Any]:
    path = folder / "metrics.json"
    if not path.is_file():
        raise InputError(f"--eval {folder}: no metrics.json there; allowed: a play.py --out folder or its row<R>/")
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        raise InputError(f"{path}: not readable JSON ({err})") from err
    if not isinstance(report, dict) or not isinstance(report.get("run"), dict):
        raise InputError(f"{path}: no 'run' field; allowed: a report play.py wrote")
    return report


def _identity(report: Mapping[str, Any], where: Path) -> tuple[str, str, int, str, int]:
    """(task, algorithm, seed, checkpoint file name, iteration) of the run a report is of."""
    run = report["run"]
    numbers = [run.get("seed", -1), run.get("iteration", -1)]
    if any(isinstance(value, bool) or not isinstance(value, int) for value in numbers):
        raise InputError(f"{where}/metrics.json: run seed/iteration {numbers!r}; allowed: integers, as play.py writes")
    checkpoint = Path(str(run.get("checkpoint", ""))).name
    return str(run.get("task")), str(run.get("algo")), numbers[0], checkpoint, numbers[1]


def _check_condition(condition: str, report: Mapping[str, Any], rows: tuple[int, int], path: Path) -> None:
    """The report is of ``condition``: its row (``rows``: the eval row and the number of rows), its policy and
    its perturbations."""
    evaluation = report.get("evaluation") or {}
    specs = CONDITIONS[condition]
    eval_row, num_rows = rows
    want_row = min(eval_row + 1, num_rows - 1) if "eval.row=+1" in specs else eval_row
    stochastic = "eval.stochastic=true" in specs
    perturbed = [spec for spec in specs if spec.startswith(PERTURBATION_KEYS)]
    overrides = set(evaluation.get("overrides") or [])
    problems = []
    if evaluation.get("row") != want_row:
        problems.append(f"row {evaluation.get('row')} (the condition is row {want_row})")
    if (evaluation.get("policy") == "stochastic") != stochastic:
        problems.append(
            f"policy {evaluation.get('policy')!r} (the condition's: {'stochastic' if stochastic else 'mean'})"
        )
    missing = [spec for spec in perturbed if spec not in overrides]
    extra = sorted(o for o in overrides if o.startswith(PERTURBATION_KEYS))
    if missing or (not perturbed and extra):
        problems.append(f"perturbations {extra} (the condition's: {perturbed})")
    if problems:
        raise InputError(f"--eval {condition}={path}: {'; '.join(problems)}")


def _flat(node: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a.b": value}`` of nested tables (lists stay values)."""
    out: dict[str, Any] = {}
    for key, value in node.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _checked_sets(sets: Sequence[str], task_config: Mapping[str, Any], where: Path) -> list[str]:
    """``sets`` unchanged, once they are exactly how the run differs from its task's defaults: the task file with
    them applied (as train.py's --set applies them) is the run's task, so a run of another variant cannot be
    filed among the defaults' runs."""
    for spec in sets:
        parse_override(spec)
    expected = _flat(to_dict(load_task(str(task_config.get("name")), split_overrides(list(sets)))))
    actual = _flat(dict(task_config))
    differ = sorted(
        key for key in expected.keys() | actual.keys() if key not in IGNORED and expected.get(key) != actual.get(key)
    )
    if differ:
        shown = "; ".join(
            f"{key}: run {actual.get(key)!r}, task with the --set {expected.get(key)!r}" for key in differ[:3]
        )
        raise InputError(
            f"--checkpoint {where}: its settings are not the task file's with this --set list ({shown}); "
            "allowed: a --set per setting it changed, with the run's value, against this tree's task file"
        )
    return list(sets)


def adopt_run(
    evaluations: Mapping[str, Path],
    results: Path,
    *,
    checkpoint: Path | None,
    sets: Sequence[str],
    card: str,
    commit: str,
    num_envs: int | None = None,
    train_wall_s: float | None = None,
    eval_card: str = "",
) -> Path:
    """Write the study summary of one run trained outside ``study.py run``; its result folder.

    See the module docstring for what is read and checked. Refuses a run already in ``results``.
    """
    if "eval" not in evaluations:
        raise InputError("--eval: no eval=DIR given; allowed: the eval condition and any of " + ", ".join(CONDITIONS))
    unknown = sorted(set(evaluations) - set(CONDITIONS))
    if unknown:
        raise InputError(f"--eval {unknown[0]}=…: not a condition; allowed: {', '.join(CONDITIONS)}")
    if not card or not commit:
        raise InputError("--card and --commit are required: the card and the tree's commit the run trained on")
    reports = {condition: _read_report(Path(folder)) for condition, folder in evaluations.items()}
    identities = {condition: _identity(report, Path(evaluations[condition])) for condition, report in reports.items()}
    task, algo, seed, checkpoint_name, iteration = identities["eval"]
    for condition, identity in identities.items():
        if identity != identities["eval"]:
            raise InputError(
                f"--eval {condition}={evaluations[condition]}: a report of {identity[:4]}, not of the eval "
                f"condition's {identities['eval'][:4]}; allowed: one run's evaluations"
            )
    if iteration < 0 or seed < 0:
        raise InputError(f"{evaluations['eval']}/metrics.json: run field lacks seed or iteration")
    config: dict[str, Any] | None = None
    if checkpoint is not None:
        config = _checkpoint_config(checkpoint)
        if (config["task"], config["algo"], config["seed"], checkpoint.name) != (task, algo, seed, checkpoint_name):
            raise InputError(
                f"--checkpoint {checkpoint}: run {config['task']}/{config['algo']}/seed{config['seed']} "
                f"({checkpoint.name}); the reports are of {task}/{algo}/seed{seed} ({checkpoint_name})"
            )
        if num_envs is not None and num_envs != config["num_envs"]:
            raise InputError(f"--num-envs {num_envs}: the checkpoint trained {config['num_envs']} worlds")
        num_envs = config["num_envs"]
        kept_sets = _checked_sets(sets, config["task_config"], checkpoint)
        terrain = config["task_config"].get("terrain") or {}
        eval_row = int((config["task_config"].get("curriculum") or {}).get("eval_row", -1))
        num_rows = int(terrain.get("num_rows", 1))
        rows = (num_rows - 1 if eval_row < 0 else eval_row, num_rows)
    else:
        if num_envs is None or num_envs < 1:
            raise InputError("--num-envs: required without --checkpoint (the worlds the run trained)")
        for spec in sets:
            parse_override(spec)
        kept_sets = list(sets)
        row = int(reports["eval"]["evaluation"].get("row", -1))
        rows = (row, row + 2)  # unchecked without the task: the eval report's row, one up for harder
    for condition, report in reports.items():
        _check_condition(condition, report, rows, Path(evaluations[condition]))
    target = results / task / algo / f"seed{seed}"
    if target.exists():
        raise InputError(f"{target}: already there; allowed: a run not yet in --results (remove it to adopt again)")
    iterations = iteration + 1
    done: dict[str, Any] = {
        "task": task,
        "method": algo,
        "seed": seed,
        "num_envs": num_envs,
        "iterations": iterations,
        "env_steps": iterations * STEPS_PER_ENV * num_envs,
        "extra_sets": kept_sets,
        "checkpoint": checkpoint_name,
        "resumed_at_iterations": [],
        "train_wall_s": train_wall_s,
        "device": "cuda" if card.startswith("NVIDIA") else "cpu",
        "card": card,
        "eval_device": str(reports["eval"]["evaluation"].get("device", "")),
        "eval_card": eval_card,
        "commit": commit,
        "conditions": {name: list(CONDITIONS[name]) for name in CONDITIONS if name in reports},
        "trained_by": ADOPTED_BY,
        "sets_checked": config is not None,
    }
    staging = target.with_name(f".{target.name}.adopting")
    shutil.rmtree(staging, ignore_errors=True)
    try:
        for condition, report in reports.items():
            (staging / condition).mkdir(parents=True)
            write_text_atomic(staging / condition / "metrics.json", json.dumps(report, indent=2) + "\n")
            if kept_sets:
                point = {"variant": variant_name(kept_sets)}
                write_text_atomic(staging / condition / SWEEP_POINT_FILE, json.dumps(point) + "\n")
        if checkpoint is not None:
            assert config is not None
            write_text_atomic(staging / "config.json", json.dumps(config["config_json"], indent=2) + "\n")
            if list(checkpoint.parent.glob("events.out.tfevents.*")):
                write_text_atomic(staging / SCALARS_FILE, curve_csv(checkpoint.parent))
        write_text_atomic(staging / DONE_FILE, json.dumps(done, indent=2) + "\n")
        staging.rename(target)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return target


def _checkpoint_config(checkpoint: Path) -> dict[str, Any]:
    """What a checkpoint says of its run: task, algo, seed, worlds, the task config, and config.json's body
    (the one beside it where kept, else rebuilt from the checkpoint's own record)."""
    checkpoint_iteration(checkpoint)
    infos = safe_torch_load(checkpoint, map_location="cpu").get("infos")
    if not isinstance(infos, dict) or not isinstance(infos.get("task_config"), dict):
        raise InputError(
            f"--checkpoint {checkpoint}: no run record (infos.task_config); allowed: train.py's checkpoints"
        )
    beside = checkpoint.parent / "config.json"
    if beside.is_file():
        body = json.loads(beside.read_text(encoding="utf-8"))
    else:
        body = {"task": infos["task_config"], "algo": infos["algo"], "train_cfg": infos.get("train_cfg"), "run": infos}
    return {
        "task": str(infos["task"]),
        "algo": str(infos["algo"]),
        "seed": int(infos["seed"]),
        "num_envs": int(infos["num_envs"]),
        "task_config": infos["task_config"],
        "config_json": body,
    }
