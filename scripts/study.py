#!/usr/bin/env python
"""The reproduction study: train and evaluate methods × tasks × seeds, or tabulate what is done.

    python scripts/study.py run --tasks ramp_climb,staircase,platform_beam
        --methods ppo,ppo_finsler,qr_ac,firl,cvar_ppo --seeds 3 --env-steps 16000000
        [--num-envs 4096] [--device cuda] [--parallel 6] [--episodes 200]
        [--results results] [--work runs/study] [--set k=v ...] [--stage all|train|eval]
        [--checkpoints 250,300,...] [--conditions eval,perturbed,...] [--dry-run]
    python scripts/study.py adopt --eval eval=DIR [--eval harder=DIR ...] --results R
        [--checkpoint CK] [--set k=v ...] [--num-envs N] --card CARD --commit SHA
    python scripts/study.py pack --work runs/study --out trained.tar.gz [--checkpoints 50,100]
    python scripts/study.py report [--no-figures]
    python scripts/study.py report --results R [more ...] --out DIR [--no-figures]
    python scripts/study.py test --results R [more ...] --task T --a METHOD[:SEEDS] [--a ...]
        --b METHOD[:SEEDS] [--b ...] --metric CONDITION.KEY [--given CONDITION.KEY>=X]
        [--alternative greater|less|two-sided] [--out test.json]

``run`` skips every run whose ``RESULTS/<task>/<method>/seed<S>/run.json`` exists and continues
with the rest (see legged_firl.study.plan); by default it evaluates every run in the same call that
trained it (the raw files stay on that machine, the summary is what git keeps: legged_firl.study.layout);
``--stage train`` stops each run at its final checkpoint and ``--stage eval`` evaluates such
checkpoints (on ``--device``) without training;
``--checkpoints`` evaluates the checkpoints of those iterations too (the eval condition; done runs
get the ones they lack), for evaluated learning curves; ``--conditions`` evaluates only those
conditions now (when CPU time is short), and a later call without it adds the rest to the done runs.
``adopt`` turns a run trained with train.py and evaluated with play.py into the same summary
(legged_firl.study.adopt), e.g. a run under a wall-time budget.
``pack`` writes every trained run of a work folder into one tarball without the env state its
checkpoints carry for an exact resume (legged_firl.study.pack): train on a GPU, pack, evaluate on a CPU.
``report`` regenerates every published table of docs/results/study.toml from the committed
summaries, the claim → verdict table and the generated blocks of docs/RESULTS.md (run it from the
project root; see legged_firl.study.publish); with ``--results``, one report of those folders into
``--out`` (per task and condition compare.md / compare.csv / pareto.png, the training curves).
``--no-figures`` writes the tables only.
``test`` runs an exact test fixed on its command line between two groups of finished runs (see
legged_firl.study.stats): Mann–Whitney of one metric per run, conditional on ``--given``,
with Fisher's test of how many pass ``--given`` beside it; every seed named must be finished.
"""

from __future__ import annotations

import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from legged_firl.eval.cli import OneLineArgumentParser, run_cli
from legged_firl.eval.stats import ALTERNATIVES

SCRIPTS_DIR = Path(__file__).resolve().parent


def build_parser() -> OneLineArgumentParser:
    """The command line of this script."""
    from legged_firl.study.layout import CONDITIONS

    parser = OneLineArgumentParser(prog="study.py", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="train and evaluate what is not done yet")
    run.add_argument("--tasks", required=True, help="comma-separated task names")
    run.add_argument("--methods", required=True, help="comma-separated algorithms (train.py --algo)")
    run.add_argument(
        "--seeds",
        default="3",
        help="a count N (seeds 0..N-1), or a list of seeds and ranges: 0,4,7 or 1-2 or 3-3 (default 3)",
    )
    run.add_argument(
        "--env-steps",
        required=True,
        help="env steps per run (the same for every method), or 'budget': each task's budget, computed from its "
        "budget-finding runs ([[budget]] in docs/results/study.toml)",
    )
    run.add_argument("--num-envs", type=int, default=4096)
    run.add_argument("--device", default="cuda", help="cpu | cuda | cuda:I")
    run.add_argument("--parallel", type=int, default=1, help="runs at once (default 1)")
    run.add_argument("--episodes", type=int, default=200, help="play.py episodes per condition")
    run.add_argument("--results", default="results", help="result folders (default results/)")
    run.add_argument("--work", default="runs/study", help="checkpoints and logs (default runs/study/)")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="train.py --set for every run")
    run.add_argument(
        "--stage",
        choices=("all", "train", "eval"),
        default="all",
        help="train and evaluate (default), train only (to the final checkpoint), or evaluate only "
        "(checkpoints trained earlier, e.g. on a GPU; evaluated on --device)",
    )
    run.add_argument(
        "--checkpoints",
        default="",
        metavar="N,...",
        help="iterations whose saved checkpoints are evaluated too, under the eval condition (train.py saves every"
        " 50 iterations by default), e.g. 250,300,350: an evaluated learning curve in the report",
    )
    run.add_argument(
        "--conditions",
        default="",
        metavar="NAME,...",
        help=f"evaluation conditions of this call (default: all of {', '.join(CONDITIONS)}); a later call"
        " adds the others to the done runs",
    )
    run.add_argument(
        "--plan",
        default="",
        metavar="FILE",
        help="the study plan these runs are made under (e.g. docs/study-plan.md): its sha256 goes into every"
        " run.json, and a claim naming the plan counts only runs that carry it",
    )
    run.add_argument(
        "--step-graph", action="store_true", help="train and evaluate with --step-graph (cuda: one graph per env step)"
    )
    run.add_argument(
        "--rollout-graph",
        action="store_true",
        help="train with --rollout-graph (cuda: each rollout step, policy and env, as one graph); evaluation is eager",
    )
    run.add_argument(
        "--update-graph",
        action="store_true",
        help="train with --set algo.update_graph=true (the PPO update as one graph); a speed option, not a --set"
        " variant: the runs stay the defaults' in compare and claims, and run.json lists the graphs trained with",
    )
    run.add_argument("--dry-run", action="store_true", help="print the train.py command lines and exit")
    pack = sub.add_parser("pack", help="trained runs' work folders in one small tarball, for --stage eval elsewhere")
    pack.add_argument("--work", default="runs/study", help="the work folder trained into (default runs/study/)")
    pack.add_argument("--out", required=True, help="the tarball to write (unpack with tar xzf OUT -C WORK)")
    pack.add_argument(
        "--checkpoints", default="", metavar="N,...", help="iterations packed besides each run's final checkpoint"
    )
    adopt = sub.add_parser("adopt", help="a run trained with train.py and evaluated with play.py, as a study summary")
    adopt.add_argument(
        "--eval",
        action="append",
        required=True,
        metavar="CONDITION=DIR",
        help=f"play.py's output (metrics.json) of one condition ({', '.join(CONDITIONS)}); eval is required; repeat",
    )
    adopt.add_argument("--results", required=True, help="the results folder the run's summary goes into")
    adopt.add_argument("--checkpoint", default="", help="the run's final checkpoint (its settings are checked)")
    adopt.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a --set it trained with")
    adopt.add_argument("--num-envs", type=int, default=None, help="worlds it trained (only without --checkpoint)")
    adopt.add_argument("--card", required=True, help="the card it trained on, e.g. 'NVIDIA H200'")
    adopt.add_argument("--commit", required=True, help="the commit of the tree it trained on")
    adopt.add_argument("--train-wall-s", type=float, default=None, help="its training wall time")
    adopt.add_argument("--eval-card", default="", help="where it was evaluated, e.g. 'AMD EPYC, 2 cores'")
    report = sub.add_parser("report", help="tables, figures and verdicts of the finished runs")
    report.add_argument(
        "--results", nargs="+", default=[], help="results folder(s), reported as one into --out (default: the spec's)"
    )
    report.add_argument("--out", default="", help="where a --results report goes")
    report.add_argument("--no-figures", action="store_true", help="write the tables only")
    test = sub.add_parser("test", help="an exact test between two groups of finished runs")
    test.add_argument("--results", nargs="+", required=True, help="results folder(s), pooled")
    test.add_argument("--task", required=True)
    for name in ("a", "b"):
        test.add_argument(
            f"--{name}",
            action="append",
            required=True,
            metavar="METHOD[:SEEDS]",
            help=f"a member of group {name.upper()}: seeds and ranges (7-10, 0,4, 3 = seed 3; default: every finished"
            " seed); repeat",
        )
    test.add_argument("--metric", required=True, help="CONDITION.KEY[.SUBKEY], e.g. perturbed.success_rate")
    test.add_argument("--given", default="", help="keep runs with CONDITION.KEY OP X, e.g. eval.success_rate>=0.9")
    test.add_argument("--alternative", choices=ALTERNATIVES, default="greater")
    test.add_argument("--out", default="", help="also write the test as JSON here")
    return parser


def _split(text: str) -> list[str]:
    return [part.strip() for part in text.split(",") if part.strip()]


def main(argv: Sequence[str] | None = None) -> int:
    """Run or report; returns the exit status (1 if a run failed or nothing is finished)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    from legged_firl.study import layout, plan, runner
    from legged_firl.study.sweep import parse_seeds

    if args.command == "report":
        if not args.results:
            from legged_firl.study.publish import publish

            print(publish(Path.cwd(), figures=not args.no_figures), end="")
            return 0
        if not args.out:
            parser.error("--results needs --out (the spec's reports go to docs/results/)")
        from legged_firl.study.report import write_report

        print(write_report(args.results, args.out, figures=not args.no_figures), end="")
        return 0
    if args.command == "adopt":
        from legged_firl.study.adopt import adopt_run

        evaluations: dict[str, Path] = {}
        for spec in args.eval:
            condition, sep, folder = spec.partition("=")
            if not sep or not folder or condition in evaluations:
                parser.error(f"--eval {spec!r} is not allowed; allowed: CONDITION=DIR, each condition once")
            evaluations[condition] = Path(folder)
        target = adopt_run(
            evaluations,
            Path(args.results),
            checkpoint=Path(args.checkpoint) if args.checkpoint else None,
            sets=args.set,
            card=args.card,
            commit=args.commit,
            num_envs=args.num_envs,
            train_wall_s=args.train_wall_s,
            eval_card=args.eval_card,
        )
        print(f"study: adopted {target} ({', '.join(evaluations)})")
        return 0
    if args.command == "pack":
        from legged_firl.study.pack import pack_runs

        try:
            wanted = [int(part) for part in _split(args.checkpoints)]
        except ValueError:
            parser.error(f"--checkpoints {args.checkpoints!r} is not allowed; allowed: comma-separated iterations")
        packed = pack_runs(args.work, args.out, wanted)
        for run in packed:
            listed = ", ".join(map(str, run.checkpoints))
            print(f"{run.name}: checkpoints {listed} ({run.checkpoint_bytes / 1e6:.1f} MB unpacked)")
        print(
            f"study: {len(packed)} trained run{'' if len(packed) == 1 else 's'} packed into {args.out}"
            f" ({Path(args.out).stat().st_size / 1e6:.1f} MB)"
        )
        return 0
    if args.command == "test":
        from legged_firl.atomic import write_text_atomic
        from legged_firl.study.stats import describe, group_test

        result = group_test(args.results, args.task, args.a, args.b, args.metric, args.given, args.alternative)
        if args.out:
            write_text_atomic(args.out, result.to_json())
        print(describe(result), end="")
        return 0 if result.primary is not None else 1
    if not 1 <= args.parallel <= 64:
        parser.error(f"--parallel {args.parallel} is not allowed; allowed: an integer in [1, 64]")
    try:
        checkpoints = [int(part) for part in _split(args.checkpoints)]
    except ValueError:
        parser.error(
            f"--checkpoints {args.checkpoints!r} is not allowed; allowed: comma-separated iterations, e.g. 250,300"
        )
    if args.plan and not Path(args.plan).is_file():
        parser.error(f"--plan {args.plan!r}: no such file; allowed: the study plan's path, e.g. docs/study-plan.md")
    if not _split(args.tasks):
        parser.error(f"--tasks {args.tasks!r} is not allowed; allowed: one or more comma-separated task names")
    if args.env_steps == "budget":
        from legged_firl.errors import InputError
        from legged_firl.study.budget import task_budget

        try:
            env_steps = {task: task_budget(SCRIPTS_DIR.parent, task) for task in _split(args.tasks)}
        except InputError as error:
            parser.error(f"--env-steps budget: {error}; allowed: a number of env steps, or budget for a task with one")
    elif args.env_steps.isdigit():
        env_steps = dict.fromkeys(_split(args.tasks), int(args.env_steps))
    else:
        parser.error(f"--env-steps {args.env_steps!r} is not allowed; allowed: a whole number of env steps, or budget")
    runs = [
        run
        for task, steps in env_steps.items()  # task-major, as plan_study orders one task's runs
        for run in plan.plan_study(
            tasks=[task],
            methods=_split(args.methods),
            seeds=parse_seeds(args.seeds),
            env_steps=steps,
            num_envs=args.num_envs,
            work_root=args.work,
            results_root=args.results,
            device=args.device,
            episodes=args.episodes,
            extra_sets=args.set,
            checkpoints=checkpoints,
            conditions=_split(args.conditions) or tuple(layout.CONDITIONS),
            step_graph=args.step_graph,
            rollout_graph=args.rollout_graph,
            update_graph=args.update_graph,
        )
    ]
    if args.dry_run:
        for run in runs:
            state, argv = plan.planned_training(run, SCRIPTS_DIR)
            print(f"# {run.name} ({state}; {run.iterations} iterations, {run.env_steps} env steps)")
            if argv:
                print(shlex.join(argv))
        return 0
    plan_file = Path(args.plan) if args.plan else None
    outcomes = runner.execute_study(runs, SCRIPTS_DIR, parallel=args.parallel, stage=args.stage, plan=plan_file)
    failed = [o for o in outcomes if o.status == "failed"]
    done = sum(o.status in ("ok", "skipped") for o in outcomes)
    trained = sum(o.status == "trained" for o in outcomes)
    print(
        f"study: {done} of {len(runs)} runs done, {trained} trained only, {len(failed)} failed; results in {args.results}",
        file=sys.stderr,
    )
    return 1 if failed else 0


if __name__ == "__main__":
    run_cli(main, "study.py")
