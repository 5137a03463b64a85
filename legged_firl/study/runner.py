"""Running a planned study: train, evaluate under every condition in the same call, keep the summary.

:func:`execute_study` runs :class:`~legged_firl.study.plan.StudyRun` s ``parallel`` at a time as
separate processes (the GPU env step is launch-bound, so processes side by side fill the card better
than one alone). Each run trains (or resumes) in its work folder, is evaluated from its final
checkpoint under each condition asked for, and leaves its summary in the result folder, ``run.json``
last (:mod:`legged_firl.study.layout`). A done run trained on another budget (env steps or worlds) is
reported as failed rather than mixed into the study.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

from legged_firl.atomic import write_text_atomic
from legged_firl.errors import InputError
from legged_firl.eval.compare import SWEEP_POINT_FILE
from legged_firl.study.children import run_logged, stop_children_on_sigterm
from legged_firl.study.layout import (
    CHECKPOINT_CONDITION,
    CHECKPOINTS_DIR,
    CONDITIONS,
    DONE_FILE,
    RAW_FILES,
    SCALARS_FILE,
    curve_csv,
    keep_raw_file,
    variant_name,
)
from legged_firl.study.plan import (
    PLAN_FILE,
    RESUMES_FILE,
    STAGES,
    TRAINED_ON_FILE,
    StudyOutcome,
    StudyRun,
    checkpoint_iteration,
    harder_override,
    missing_checkpoint_evals,
    plan_of,
    play_argv,
    resumable_checkpoint,
    training_argv,
)
from legged_firl.study.sweep import last_checkpoint
from legged_firl.versions import package_versions


def execute_run(run: StudyRun, scripts_dir: Path, environment: dict[str, str], stage: str = "all") -> StudyOutcome:
    """Train, evaluate under every condition, and write the result folder (``run.json`` last).

    ``stage`` (:data:`STAGES`): ``train`` stops at the final checkpoint (outcome ``trained``);
    ``eval`` trains nothing — a run without its final checkpoint fails — and evaluates on
    ``run.device`` (so a GPU's checkpoints can be evaluated on a CPU, where time is not lent).
    """
    if stage not in STAGES:
        raise InputError(f"--stage {stage!r} is not allowed; allowed: {', '.join(STAGES)}")
    done_file = run.result_dir / DONE_FILE
    if done_file.is_file():
        before = json.loads(done_file.read_text(encoding="utf-8"))
        if (before.get("env_steps"), before.get("num_envs")) != (run.env_steps, run.num_envs):
            return StudyOutcome(
                run,
                "failed",
                f"{done_file} was trained for {before.get('env_steps')} env steps at {before.get('num_envs')} worlds; "
                f"this plan asks {run.env_steps} at {run.num_envs}: use another --results folder or the same budget",
            )
        missing = [c for c in run.conditions if not (run.result_dir / c / "metrics.json").is_file()]
        if stage == "train" or not (missing or missing_checkpoint_evals(run)):
            return StudyOutcome(run, "skipped", f"done before: {done_file}")
        added = _add_conditions(run, before, missing, scripts_dir, environment) if missing else None
        if added is not None and added.status == "failed":
            return added
        curve = _add_checkpoint_evals(run, scripts_dir, environment)
        if added is None or curve is None:
            return added or curve or StudyOutcome(run, "skipped", f"done before: {done_file}")
        if curve.status == "failed":
            return curve
        status = "ok" if "ok" in (added.status, curve.status) else "skipped"
        return StudyOutcome(run, status, f"{added.message}; {curve.message}")
    start = time.monotonic()
    checkpoint = resumable_checkpoint(run)
    if stage == "eval" and (checkpoint is None or checkpoint_iteration(checkpoint) != run.iterations - 1):
        final = run.train_dir / f"model_{run.iterations - 1}.pt"
        return StudyOutcome(run, "failed", f"{final} (this plan's final checkpoint) is not there: train it first")
    if checkpoint is None:
        if run.work_dir.exists():
            shutil.rmtree(run.work_dir)  # another plan's work, or nothing saved yet: start again
        run.work_dir.mkdir(parents=True)
        write_text_atomic(run.work_dir / PLAN_FILE, json.dumps(plan_of(run), indent=2) + "\n")
    argv = training_argv(run, checkpoint, scripts_dir)
    if checkpoint is not None and argv:
        with open(run.work_dir / RESUMES_FILE, "a", encoding="utf-8") as handle:
            handle.write(f"{checkpoint_iteration(checkpoint) + 1}\n")
    if argv:
        shutil.rmtree(run.work_dir / "eval", ignore_errors=True)  # evaluations of an earlier checkpoint
        log = run.work_dir / f"train{'' if checkpoint is None else '_resumed'}.log"
        commit = head_commit()  # what the child imports: the tree may move on while a long study runs
        code = run_logged(argv, log)
        # Written after every training segment, cut off or not: a resumed run's wall time is their sum.
        trained_file = run.work_dir / TRAINED_ON_FILE
        before = json.loads(trained_file.read_text(encoding="utf-8")) if trained_file.is_file() else {}
        trained_on = {
            "device": run.device,
            "card": environment.get("card", ""),
            "commit": commit,
            "train_wall_s": round(before.get("train_wall_s", 0.0) + time.monotonic() - start, 1),
        }
        if "plan_sha256" in environment:
            trained_on["plan_sha256"] = environment["plan_sha256"]
        if run.train_graphs:
            trained_on["graphs"] = run.train_graphs
        write_text_atomic(trained_file, json.dumps(trained_on) + "\n")
        if code != 0:
            return StudyOutcome(run, "failed", f"train.py exited with {code}; see {log}")
    checkpoint = last_checkpoint(run.train_dir)
    if checkpoint is None:
        return StudyOutcome(run, "failed", f"train.py wrote no model_*.pt in {run.train_dir}")
    if checkpoint_iteration(checkpoint) != run.iterations - 1:
        return StudyOutcome(run, "failed", f"{checkpoint} is not iteration {run.iterations - 1}; see {run.work_dir}")
    if stage == "train":
        return StudyOutcome(run, "trained", str(checkpoint))
    if (failure := _evaluate(run, checkpoint, list(run.conditions), scripts_dir)) is not None:
        return failure
    if run.result_dir.exists():
        shutil.rmtree(run.result_dir)
    for condition in run.conditions:
        _keep_condition(run, condition)
    shutil.copyfile(run.train_dir / "config.json", run.result_dir / "config.json")
    write_text_atomic(run.result_dir / SCALARS_FILE, curve_csv(run.train_dir))
    trained_file = run.work_dir / TRAINED_ON_FILE
    trained = json.loads(trained_file.read_text(encoding="utf-8")) if trained_file.is_file() else {}
    evaluated = {"device": run.device, "card": environment.get("card", "")}
    resumes_file = run.work_dir / RESUMES_FILE
    resumed = [int(line) for line in resumes_file.read_text(encoding="utf-8").split()] if resumes_file.is_file() else []
    done = {
        "task": run.task,
        "method": run.method,
        "seed": run.seed,
        "num_envs": run.num_envs,
        "iterations": run.iterations,
        "env_steps": run.env_steps,
        "extra_sets": list(run.extra_sets),
        "checkpoint": checkpoint.name,
        "resumed_at_iterations": resumed,
        "train_wall_s": trained.get("train_wall_s"),
        "total_wall_s": round(time.monotonic() - start, 1),
        "device": trained.get("device", run.device),
        "card": trained.get("card", environment.get("card", "")),
        "eval_device": evaluated["device"],
        "eval_card": evaluated["card"],
        "versions": environment.get("versions", ""),
        "commit": trained.get("commit", environment.get("commit", "")),
        "conditions": {name: list(specs) for name, specs in CONDITIONS.items() if name in run.conditions},
    }
    # The plan the run was trained under (one trained without a plan records none, whatever this call has).
    plan_sha256 = trained.get("plan_sha256") if trained else environment.get("plan_sha256")
    if plan_sha256:
        done["plan_sha256"] = plan_sha256
    if trained.get("graphs"):  # as trained (an evaluation elsewhere may run eagerly)
        done["train_graphs"] = trained["graphs"]
    write_text_atomic(run.result_dir / DONE_FILE, json.dumps(done, indent=2) + "\n")
    return _add_checkpoint_evals(run, scripts_dir, environment) or StudyOutcome(run, "ok", str(run.result_dir))


def _evaluate(run: StudyRun, checkpoint: Path, conditions: list[str], scripts_dir: Path) -> StudyOutcome | None:
    """play.py for each of ``conditions`` not yet in the work folder; the failure, or None."""
    harder = harder_override(run.train_dir / "config.json")
    for condition in conditions:
        if (run.work_dir / "eval" / condition / "metrics.json").is_file():
            continue  # evaluated by an earlier call (metrics.json is written last), from this final checkpoint
        argv = play_argv(run, checkpoint, condition, harder, scripts_dir)
        if (code := run_logged(argv, run.work_dir / f"play_{condition}.log")) != 0:
            return StudyOutcome(run, "failed", f"play.py ({condition}) exited with {code}; see {run.work_dir}")
    return None


def _keep_condition(run: StudyRun, condition: str) -> None:
    """Copy one condition's report and :data:`~legged_firl.study.layout.RAW_FILES` from the work folder into the result folder."""
    _keep_evaluation(run, run.work_dir / "eval" / condition, run.result_dir / condition, RAW_FILES)


def _keep_evaluation(run: StudyRun, source: Path, target: Path, files: Sequence[str] = ()) -> None:
    """Copy play.py's metrics.json (and ``files``, where written) from ``source`` to ``target``."""
    write_text_atomic(target / "metrics.json", (source / "metrics.json").read_text(encoding="utf-8"))
    for name in files:
        if (source / name).is_file():
            keep_raw_file(source / name, target / name)
    if run.extra_sets:  # compare.py then tells a --set study's runs from the defaults' (e.g. an α sweep)
        variant = {"variant": variant_name(run.extra_sets)}
        write_text_atomic(target / SWEEP_POINT_FILE, json.dumps(variant) + "\n")


def _add_conditions(
    run: StudyRun, done: dict, missing: list[str], scripts_dir: Path, environment: dict[str, str]
) -> StudyOutcome:
    """Evaluate a finished run under the :data:`CONDITIONS` added since it finished, from its final
    checkpoint (still in the work folder), and record them in its ``run.json``."""
    checkpoint = run.train_dir / str(done.get("checkpoint", ""))
    if not checkpoint.is_file():
        return StudyOutcome(
            run, "skipped", f"done before; not evaluated under {', '.join(missing)}: {checkpoint} is not there"
        )
    commit = head_commit()
    if (failure := _evaluate(run, checkpoint, missing, scripts_dir)) is not None:
        return failure
    for condition in missing:
        _keep_condition(run, condition)
    done["conditions"] = {  # the conditions the result folder holds, a later call's additions among them
        name: list(CONDITIONS[name]) if name in missing else done.get("conditions", {}).get(name, list(specs))
        for name, specs in CONDITIONS.items()
        if name in missing or (run.result_dir / name / "metrics.json").is_file()
    }
    added = done.setdefault("added_conditions", {})
    for condition in missing:
        added[condition] = {
            "device": run.device,
            "card": environment.get("card", ""),
            "commit": commit,
        }
    write_text_atomic(run.result_dir / DONE_FILE, json.dumps(done, indent=2) + "\n")
    return StudyOutcome(run, "ok", f"{run.result_dir}: added {', '.join(missing)}")


def _add_checkpoint_evals(run: StudyRun, scripts_dir: Path, environment: dict[str, str]) -> StudyOutcome | None:
    """Evaluate the checkpoints of :func:`missing_checkpoint_evals` (of a done run) under
    :data:`CHECKPOINT_CONDITION`, keep each in ``checkpoints/it<N>/`` and record it in ``run.json``.

    None where nothing was missing; ``skipped`` where the work folder's checkpoints are gone (the
    result folder is complete but for them); ``failed`` where a checkpoint was never saved
    (``--checkpoints`` not a multiple of train.py's save interval) or play.py failed."""
    missing = missing_checkpoint_evals(run)
    if not missing:
        return None
    if not run.train_dir.is_dir():
        return StudyOutcome(
            run, "skipped", f"done before; checkpoints {', '.join(map(str, missing))} not evaluated: no {run.train_dir}"
        )
    saved = sorted(checkpoint_iteration(path) for path in run.train_dir.glob("model_*.pt"))
    unsaved = [n for n in missing if n not in saved]
    if unsaved:
        return StudyOutcome(
            run,
            "failed",
            f"--checkpoints {','.join(map(str, unsaved))}: not saved in {run.train_dir}; saved: {', '.join(map(str, saved))}",
        )
    commit = head_commit()
    harder = harder_override(run.train_dir / "config.json")
    done_file = run.result_dir / DONE_FILE
    for iteration in missing:
        work = run.work_dir / "eval" / CHECKPOINTS_DIR / f"it{iteration}"
        if not (work / "metrics.json").is_file():  # an earlier call's evaluation of this very file is kept
            checkpoint = run.train_dir / f"model_{iteration}.pt"
            argv = play_argv(run, checkpoint, CHECKPOINT_CONDITION, harder, scripts_dir, out=work)
            if (code := run_logged(argv, run.work_dir / f"play_it{iteration}.log")) != 0:
                return StudyOutcome(
                    run, "failed", f"play.py (checkpoint {iteration}) exited with {code}; see {run.work_dir}"
                )
        _keep_evaluation(run, work, run.result_dir / CHECKPOINTS_DIR / f"it{iteration}")
        # run.json after each one: a call cut off between them keeps what it evaluated
        done = json.loads(done_file.read_text(encoding="utf-8"))
        done.setdefault("checkpoint_evals", {})[str(iteration)] = {
            "condition": CHECKPOINT_CONDITION,
            "device": run.device,
            "card": environment.get("card", ""),
            "commit": commit,
        }
        write_text_atomic(done_file, json.dumps(done, indent=2) + "\n")
    return StudyOutcome(run, "ok", f"{run.result_dir}: checkpoints {', '.join(map(str, missing))} evaluated")


def describe_environment(device: str) -> dict[str, str]:
    """Card name, package versions and the git commit, for every run.json."""
    import torch

    card = torch.cuda.get_device_name(0) if device.startswith("cuda") and torch.cuda.is_available() else "cpu"
    versions = [f"{name} {version}" for name, version in package_versions().items()]
    return {"card": card, "versions": ", ".join(versions), "commit": head_commit()}


def head_commit() -> str:
    """The checked-out commit now (short hash; "" outside a git work tree or without git).

    Read when each train.py / play.py child starts, not once per study: a child imports the code
    on disk at its start, and a study of many runs can outlive several commits."""
    try:
        found = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    except OSError:
        return ""
    return found.stdout.strip() if found.returncode == 0 else ""


def execute_study(
    runs: Sequence[StudyRun], scripts_dir: Path, parallel: int = 1, stage: str = "all", plan: Path | None = None
) -> list[StudyOutcome]:
    """Every run (its ``stage``), ``parallel`` at a time; a failure is reported on stderr as it happens
    and the rest go on. With ``plan``, every run records the plan file's sha256 (``plan_sha256``)."""
    if parallel < 1:
        raise InputError(f"--parallel {parallel}: allowed: an integer ≥ 1")
    if stage not in STAGES:
        raise InputError(f"--stage {stage!r} is not allowed; allowed: {', '.join(STAGES)}")
    environment = describe_environment(runs[0].device) if runs else {}
    if plan is not None:
        environment["plan_sha256"] = hashlib.sha256(plan.read_bytes()).hexdigest()
    stop_children_on_sigterm()
    outcomes: dict[str, StudyOutcome] = {}
    with ThreadPoolExecutor(max_workers=parallel) as pool:
        futures = [pool.submit(execute_run, run, scripts_dir, environment, stage) for run in runs]
        for future in as_completed(futures):
            outcome = future.result()
            outcomes[outcome.run.name] = outcome
            print(f"study: {outcome.run.name}: {outcome.status} ({outcome.message})", file=sys.stderr, flush=True)
    return [outcomes[run.name] for run in runs]
