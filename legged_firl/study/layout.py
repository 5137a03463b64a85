"""What a study run leaves in its result folder, and what of it git keeps.

A run's result folder is ``RESULTS/<task>/<method>/seed<S>/``. Its **summary** is committed and is
all that ``study.py report``, ``study.py test`` and the runner's skipping read:

- ``run.json`` (:data:`DONE_FILE`), written last: task, method, seed, worlds, iterations, env steps,
  wall times, device, card, versions and commit; a run with it is done;
- ``config.json``: the resolved task and training configuration train.py wrote;
- ``scalars.csv`` (:data:`SCALARS_FILE`): per iteration, the tensorboard scalars the report plots
  (:data:`CURVE_PANELS`), nothing else;
- ``<condition>/metrics.json`` per :data:`CONDITIONS` entry evaluated, and
  ``checkpoints/it<N>/metrics.json`` per evaluated checkpoint: play.py's reports (success, falls,
  costs, the route shares, the training-return check);
- ``<condition>/sweep_point.json`` for a study with ``--set``, naming the variant for compare.py.

The **raw files** beside them (:data:`RAW_FILES`: the per-episode rows, gzip-compressed, and the route
heatmap) are kept where they were made but ignored by git (``.gitignore``): they do not outlive the
machine that made them, so nothing the report prints may depend on them. Checkpoints, tensorboard
event files and logs stay in the run's work folder (``runs/``, ignored as well).
"""

from __future__ import annotations

import csv
import glob
import gzip
import io
import os
import shutil
from collections.abc import Sequence
from pathlib import Path

from legged_firl.atomic import atomic_path
from legged_firl.errors import InputError
from legged_firl.rl.presets import NUM_STEPS_PER_ENV

HARDER = "eval.row=+1"
"""The spec that stands for one step harder (:func:`harder_override` resolves it per run)."""
PERTURBATIONS = ("eval.action_noise=0.1", "eval.friction_scale=0.8", "eval.added_mass_frac=0.1")
"""App. J.3's magnitudes, all at once: action noise 0.1 (its "up to 10 %"), friction −20 %, +10 % base mass."""

CONDITIONS: dict[str, tuple[str, ...]] = {
    "eval": (),
    "harder": (HARDER,),
    "perturbed": PERTURBATIONS,
    # Both: the perturbation set one row harder, where a tail of cost has most room to differ
    "harder_perturbed": (HARDER, *PERTURBATIONS),
    # The policy as it trained (actions sampled): the return distribution its objective shaped
    "stochastic": ("eval.stochastic=true",),
}
"""Evaluation conditions: play.py ``--set`` overrides. ``eval.row=+1`` stands for one step harder
(:func:`harder_override`): the task's eval row + 1 (its last row where the eval row is the last), or,
for a planar task on a slope (one row), the slope :data:`HARDER_SLOPE_DEG` steeper. ``stochastic``
is the eval course with sampled actions: its ``training_return`` (mean and CVaR₀.₁ of the episode
return, one Finsler-cost reward for every method) says whether a CVaR method's policy is better on
its own objective than PPO's, i.e. whether what it converged to is the objective's or the optimiser's doing."""

HARDER_SLOPE_DEG = 3.0
"""How much steeper a planar slope task's "harder" evaluation is: the paper tests its 12° Hopper on 15° (App. M)."""
CURVE_PANELS: tuple[tuple[str, str], ...] = (
    ("Episode/success_rate", "training success rate"),
    ("Cost/yardstick", "yardstick cost per step (mean over worlds)"),
    ("Loss/episode_cost_mean", "mean episode yardstick cost (no failure cost)"),
    ("Loss/episode_cost_cvar10", "CVaR0.1 of episode yardstick cost (no failure cost)"),
)
"""(tensorboard tag, panel title) of the report's ``curves.png``; a panel without data for any method is left out."""
CURVE_TAGS: tuple[str, ...] = tuple(tag for tag, _ in CURVE_PANELS)
"""The tensorboard scalars a run's summary keeps (those it logged): the ones the report plots."""
SCALARS_FILE = "scalars.csv"
SCALAR_DIGITS = 6
"""Significant digits a summary keeps of each scalar: the curves it draws, at a third of the bytes."""
RAW_FILES: tuple[str, ...] = ("episodes.csv", "visitation.png")
"""play.py's outputs kept per condition beside metrics.json on the machine that made them, ignored by git:
the per-episode rows (gzip-compressed, as ``episodes.csv.gz``, see :func:`keep_raw_file`) and the route heatmap."""
DONE_FILE = "run.json"
STEPS_PER_ENV = NUM_STEPS_PER_ENV
"""rsl-rl's ``num_steps_per_env`` of every preset (the budget's iteration count uses it)."""
CHECKPOINTS_DIR = "checkpoints"
"""Result (and work) sub-folder of the checkpoint evaluations: ``checkpoints/it<N>/``."""
CHECKPOINT_CONDITION = "eval"
"""The condition a ``--checkpoints`` evaluation is made under (the learning curve's points are the eval row's)."""


def _cell(value: float | None) -> str:
    return "" if value is None else f"{value:.{SCALAR_DIGITS}g}"


def read_scalars(run_dir: Path, tags: Sequence[str]) -> dict[str, dict[int, float]]:
    """``{tag: {iteration: value}}`` of the run's tensorboard event files, for the ``tags`` it logged (a later
    file's value for an iteration wins, as after a resume)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    series: dict[str, dict[int, float]] = {}
    for path in sorted(glob.glob(str(run_dir / "events.out.tfevents.*"))):
        events = EventAccumulator(path, size_guidance={"scalars": 0})
        events.Reload()
        for tag in tags:
            if tag in events.Tags()["scalars"]:
                series.setdefault(tag, {}).update({e.step: e.value for e in events.Scalars(tag)})
    return series


def curve_csv(run_dir: Path, tags: Sequence[str] = CURVE_TAGS) -> str:
    """``iteration,<tag>...`` rows of the run's tensorboard scalars, :data:`SCALAR_DIGITS` significant
    digits (empty cells where a tag is missing)."""
    series = read_scalars(run_dir, tags)
    kept = [tag for tag in tags if tag in series]
    steps = sorted({step for tag in kept for step in series[tag]})
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["iteration", *kept])
    for step in steps:
        writer.writerow([step, *(_cell(series[tag].get(step)) for tag in kept)])
    return buffer.getvalue()


def keep_raw_file(source: Path, target: Path) -> None:
    """Copy ``source`` to ``target`` atomically; a ``.csv`` goes to ``target.gz``, gzip-compressed.

    The per-episode rows compress about fivefold. The header carries no file name or time, so equal
    rows give equal bytes.
    """
    if source.suffix != ".csv":
        with atomic_path(target) as tmp:
            shutil.copyfile(source, tmp)
        return
    with atomic_path(target.with_name(target.name + ".gz")) as tmp, open(tmp, "wb") as raw:
        with gzip.GzipFile(filename="", mode="wb", fileobj=raw, compresslevel=9, mtime=0) as packed:
            packed.write(source.read_bytes())
    target.unlink(missing_ok=True)  # an uncompressed copy kept before this rule


def variant_name(extra_sets: Sequence[str]) -> str:
    """A ``--set`` study's variant as compare.py and the report name it ("" for the defaults)."""
    return ",".join(sorted(extra_sets))


def finished_runs(results_root: str | os.PathLike[str]) -> list[Path]:
    """Result folders with a ``run.json``, sorted."""
    return sorted(path.parent for path in Path(results_root).glob(f"*/*/seed*/{DONE_FILE}"))


def pooled_runs(
    results_roots: Sequence[str | os.PathLike[str]], allow_empty: bool = False
) -> dict[tuple[str, str, str], Path]:
    """The finished runs of several results folders as one: ``(task, method, "seed<S>")`` → folder.

    A run of one task, method and seed in two of the folders is refused; so is a pool without runs, unless
    ``allow_empty`` (a spec naming folders not run yet: a rule's arm, a budget, a claim's group)."""
    found: dict[tuple[str, str, str], Path] = {}
    for root in results_roots:
        for run in finished_runs(root):
            identity = (run.parent.parent.name, run.parent.name, run.name)
            if identity in found:
                raise InputError(
                    f"{run}: the same task/method/seed as {found[identity]}; give each run in one folder only"
                )
            found[identity] = run
    if not found and not allow_empty:
        named = ", ".join(str(root) for root in results_roots)
        raise InputError(f"{named}: no finished study run (no */*/seed*/{DONE_FILE}); run `study.py run` first")
    return found
