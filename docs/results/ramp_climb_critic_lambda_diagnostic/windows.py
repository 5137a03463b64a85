"""Training-window table of docs/results/ramp_climb_critic_lambda_diagnostic/README.md (run from the project root).

Means of rsl-rl's per-iteration training statistics (stochastic policy, curriculum rows) over fixed
iteration windows, per seed, from the scalars.csv files the study keeps — and this folder's, made with
``legged_firl.eval.study.curve_csv`` from the runs' tensorboard events, ``Policy/mean_std`` added.
A window a run did not reach (the first diagnostic's runs stopped after iteration 67) reads "–".
"""

from __future__ import annotations

import csv
import glob
import statistics

HERE = "docs/results/ramp_climb_critic_lambda_diagnostic"
GROUPS = (
    ("FiRL α = 1, critic_lambda 0.95 (diagnostic)", f"{HERE}/alpha1.0_critic_lambda0.95/seed*/scalars.csv"),
    ("FiRL α = 0.1, critic_lambda 0.95 (diagnostic)", f"{HERE}/alpha0.1_critic_lambda0.95/seed*/scalars.csv"),
    (
        "FiRL α = 1, critic_lambda 0.95, first two runs (cut at 68)",
        f"{HERE}/alpha1.0_critic_lambda0.95_cut_at_68/seed*/scalars.csv",
    ),
    ("FiRL α = 1, critic_lambda 0 (the paper's)", f"{HERE}/alpha1.0_critic_lambda0/seed*/scalars.csv"),
    ("FiRL α = 0.1 (the study's)", "results/ramp_climb/firl/seed*/scalars.csv"),
    ("qr_ac", "results/ramp_climb/qr_ac/seed*/scalars.csv"),
    ("ppo_finsler", "results/ramp_climb/ppo_finsler/seed*/scalars.csv"),
    ("ppo", "results/ramp_climb/ppo/seed*/scalars.csv"),
)
COLUMNS = (  # (header, first iteration, last iteration, tag)
    ("success it. 41–50", 41, 50, "Episode/success_rate"),
    ("success it. 58–67", 58, 67, "Episode/success_rate"),
    ("falls it. 58–67", 58, 67, "Episode/fall_rate"),
    ("curriculum row it. 58–67", 58, 67, "Curriculum/mean_row"),
    ("action std it. 58–67", 58, 67, "Policy/mean_std"),
    ("success it. 91–100", 91, 100, "Episode/success_rate"),
    ("falls it. 91–100", 91, 100, "Episode/fall_rate"),
    ("curriculum row it. 91–100", 91, 100, "Curriculum/mean_row"),
    ("action std it. 91–100", 91, 100, "Policy/mean_std"),
)


def window_mean(path: str, first: int, last: int, tag: str) -> float | None:
    with open(path, encoding="utf-8") as handle:
        values = [float(r[tag]) for r in csv.DictReader(handle) if first <= int(r["iteration"]) <= last and r.get(tag)]
    return statistics.mean(values) if len(values) == last - first + 1 else None


def main() -> None:
    print("| method | seeds | " + " | ".join(c[0] for c in COLUMNS) + " |")
    print("|---|---|" + "---|" * len(COLUMNS))
    for label, pattern in GROUPS:
        files = sorted(glob.glob(pattern))
        cells = []
        for _, first, last, tag in COLUMNS:
            values = [window_mean(f, first, last, tag) for f in files]
            cells.append(
                "–" if all(v is None for v in values) else ", ".join("–" if v is None else f"{v:.2f}" for v in values)
            )
        print(f"| {label} | {len(files)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
