"""Evaluation metrics, reports, plots, multi-seed comparison and sweep planning (no simulator)."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import re
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import matplotlib.image
import numpy as np
import pytest
from conftest import run_main
from scipy import stats

from legged_firl.errors import InputError
from legged_firl.eval import compare, metrics, plots
from legged_firl.eval.episode import EpisodeRecord
from legged_firl.study import sweep

REPO = Path(__file__).resolve().parents[1]
PNG_SHAPE = (round(plots.FIGSIZE_IN[1] * plots.DPI), round(plots.FIGSIZE_IN[0] * plots.DPI), 4)
METRIC_KEYS = {
    "episodes", "success_rate", "fall_rate", "timeout_rate", "energy_per_m", "cost_of_transport",
    "mean_cost", "cvar_cost", "cvar_impact_force", "torque_p95", "cvar_max_pitch", "cvar_max_roll",
    "estimator_error_deg", "failures",
}  # fmt: skip


def make_record(
    steps: int = 10,
    outcome: str = "success",
    fall_reason: str | None = None,
    cost_total: float = 1.0,
    peak_force: float = 100.0,
    start: float = 5.0,
    final: float = 1.0,
    seed: int = 0,
    tile: bool = True,
) -> EpisodeRecord:
    """A record with known values: τ = ±2 N·m, q̇ = 3 rad/s on 2 joints, a straight 0.1 m/step walk."""
    rng = np.random.default_rng(seed)
    torque = np.tile([2.0, -2.0], (steps, 1))  # [T, 2]; the negative joint checks |τ·q̇|
    joint_vel = np.full((steps, 2), 3.0)
    base_pos = np.zeros((steps, 3))
    base_pos[:, 0] = 0.1 * np.arange(steps)
    base_pos[:, 2] = 0.5
    foot_force = rng.uniform(0.0, peak_force * 0.5, (steps, 4))
    foot_force[steps // 2, 1] = peak_force
    return EpisodeRecord(
        dt=0.02,
        torque=torque,
        joint_vel=joint_vel,
        base_pos=base_pos,
        roll=np.linspace(0.0, np.radians(5.0), steps),
        pitch=-np.linspace(0.0, np.radians(10.0), steps),
        foot_force=foot_force,
        cost=np.full(steps, cost_total / steps),
        estimator_error_deg=np.linspace(0.0, 9.0, steps),
        start_goal_distance_m=start,
        final_goal_distance_m=final,
        outcome=outcome,
        fall_reason=fall_reason,
        mass_kg=50.0,
        lateral=rng.normal(0.0, 0.3, steps) if tile else None,
        progress=np.linspace(0.0, 4.0, steps) if tile else None,
    )


def all_finite(value: Any) -> bool:
    if isinstance(value, dict):
        return all(all_finite(v) for v in value.values())
    return isinstance(value, (int, float)) and math.isfinite(value)


def run_script(name: str, *args: str) -> subprocess.CompletedProcess[str]:
    """Run a CLI as ``python scripts/NAME ARGS`` in a fresh interpreter."""
    return subprocess.run(
        [sys.executable, str(REPO / "scripts" / name), *args], capture_output=True, text=True, timeout=60
    )


# --- metrics -------------------------------------------------------------------------------------


def test_episode_metrics_match_hand_computed_values() -> None:
    row = metrics.summarize_episode(make_record(steps=10))
    # 10 steps × 2 joints × |±2·3| = 6 W × 0.02 s
    assert row["energy_j"] == pytest.approx(10 * 2 * 6.0 * 0.02)
    assert row["progress_m"] == pytest.approx(4.0)
    assert row["distance_m"] == pytest.approx(0.9)
    assert row["energy_per_m"] == pytest.approx(2.4 / 4.0)
    assert row["cost_of_transport"] == pytest.approx(2.4 / (50.0 * 9.81 * 0.9))
    assert row["cost"] == pytest.approx(1.0)
    assert row["peak_impact_force_n"] == pytest.approx(100.0)
    assert row["max_abs_pitch_deg"] == pytest.approx(10.0)
    assert row["max_abs_roll_deg"] == pytest.approx(5.0)
    assert row["duration_s"] == pytest.approx(0.2)
    assert row["fall_reason"] == ""
    assert tuple(row) == metrics.EPISODE_COLUMNS


def test_stance_width_is_the_median_track_of_each_foot_pair_while_both_stand() -> None:
    steps = 10
    lateral = np.tile([0.2, -0.2, 0.15, -0.1], (steps, 1))  # LF, RF, LH, RH across the line
    lateral[0] = [0.9, -0.9, 0.9, -0.9]  # a step with every foot in the air: not counted
    contact = np.ones((steps, 4), bool)
    contact[0] = False
    contact[1:4, 3] = False  # RH swings: the hind pair stands together on 6 steps
    record = dataclasses.replace(make_record(steps=steps), foot_lateral=lateral, foot_contact=contact)
    row = metrics.summarize_episode(record)
    assert row["front_stance_width_m"] == pytest.approx(0.4) and row["hind_stance_width_m"] == pytest.approx(0.25)
    never = dataclasses.replace(make_record(steps=steps), foot_lateral=lateral, foot_contact=np.zeros((steps, 4), bool))
    assert metrics.summarize_episode(never)["front_stance_width_m"] == ""
    assert metrics.aggregate([record, never, record])["stance_width_m"] == pytest.approx({"front": 0.4, "hind": 0.25})
    assert "stance_width_m" not in metrics.aggregate([make_record()])  # no feet recorded
    with pytest.raises(InputError, match="foot_lateral and .foot_contact: give both or neither"):
        dataclasses.replace(make_record(steps=steps), foot_lateral=lateral)


def test_path_length_is_horizontal() -> None:
    # a 3-4-5 step with a vertical jump that must not count
    assert metrics.path_length_m(np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 7.0], [3.0, 4.0, 0.0]])) == pytest.approx(5.0)


def test_cvar_of_twenty_known_costs() -> None:
    costs = np.arange(1.0, 21.0)  # 1..20
    rng = np.random.default_rng(1)
    shuffled = rng.permutation(costs)
    assert metrics.upper_tail_cvar(shuffled, 0.1) == pytest.approx((19 + 20) / 2)
    assert metrics.upper_tail_cvar(shuffled, 0.15) == pytest.approx((18 + 19 + 20) / 3)
    # 0.07·100 is 7.000000000000001 in floating point: the tail must still be 7 episodes
    assert metrics.tail_count(100, 0.07) == 7 and metrics.tail_count(50, 0.14) == 7
    assert metrics.upper_tail_cvar(np.arange(100.0), 0.07) == pytest.approx(np.mean(np.arange(93.0, 100.0)))
    assert metrics.upper_tail_cvar(shuffled, 0.12) == pytest.approx((18 + 19 + 20) / 3)  # ⌈2.4⌉ = 3
    assert metrics.upper_tail_cvar(shuffled, 1.0) == pytest.approx(10.5)
    with pytest.raises(InputError):
        metrics.upper_tail_cvar(shuffled, 0.0)


def test_aggregate_values_and_failures() -> None:
    outcomes = ["success"] * 12 + ["fall"] * 5 + ["timeout"] * 3
    reasons = [None] * 12 + ["height", "height", "orientation", "base_contact", "height"] + [None] * 3
    records = [
        make_record(steps=8 + i, outcome=o, fall_reason=r, cost_total=float(i + 1), peak_force=10.0 * (i + 1), seed=i)
        for i, (o, r) in enumerate(zip(outcomes, reasons, strict=True))
    ]
    result = metrics.aggregate(records, alpha=0.1)
    assert METRIC_KEYS <= set(result)
    assert result["episodes"] == 20
    assert (result["success_rate"], result["fall_rate"], result["timeout_rate"]) == pytest.approx((0.6, 0.25, 0.15))
    assert result["failures"] == {"base_contact": 1, "orientation": 1, "height": 3, "over_torque": 0}
    assert result["mean_cost"] == pytest.approx(10.5)
    assert result["cvar_cost"] == pytest.approx(19.5)
    assert result["cvar_impact_force"] == pytest.approx(195.0)
    all_torque = np.concatenate([np.abs(r.torque).ravel() for r in records])
    assert result["torque_p95"] == pytest.approx(np.percentile(all_torque, 95))
    all_error = np.concatenate([r.estimator_error_deg for r in records])
    assert result["estimator_error_deg"]["mean"] == pytest.approx(all_error.mean())
    assert result["estimator_error_deg"]["p95"] == pytest.approx(np.percentile(all_error, 95))
    assert result["cvar_max_pitch"] == pytest.approx(10.0)
    energy = sum(metrics.episode_energy_j(r) for r in records)
    assert result["energy_per_m"] == pytest.approx(energy / (20 * 4.0))
    distance = sum(metrics.path_length_m(r.base_pos) for r in records)
    assert result["cost_of_transport"] == pytest.approx(energy / (50.0 * 9.81 * distance))
    assert all_finite(result)
    json.dumps(result, allow_nan=False)


def test_ruler_charges_falls_and_reports_cost_per_metre_and_the_success_tail() -> None:
    """Def. F.1's M on every fall; a policy that falls early no longer has the "lower cost tail"."""
    walker = [make_record(cost_total=10.0 + i, seed=i) for i in range(9)]  # 4 m each
    faller = make_record(outcome="fall", fall_reason="height", cost_total=1.0, start=5.0, final=5.0)
    plain = metrics.aggregate([*walker, faller], alpha=0.1)
    assert plain["cvar_cost"] == pytest.approx(18.0) and plain["failure_cost"] == 0.0
    charged = metrics.aggregate([*walker, faller], alpha=0.1, failure_cost=50.0)
    assert charged["cvar_cost"] == pytest.approx(51.0)
    assert charged["mean_cost"] == pytest.approx((sum(10.0 + i for i in range(9)) + 51.0) / 10)
    assert charged["cost_per_m"] == pytest.approx(charged["mean_cost"] * 10 / (9 * 4.0))
    assert charged["cvar_cost_success"] == pytest.approx(18.0)  # worst ⌈0.1·9⌉ = 1 successful episode
    assert "cvar_cost_estimated_normal" not in charged  # not recorded
    falls_only = metrics.aggregate([faller], failure_cost=50.0)
    assert falls_only["cvar_cost_success"] is None
    json.dumps(falls_only, allow_nan=False)
    with pytest.raises(InputError, match="failure_cost=-1.0 is not allowed"):
        metrics.aggregate(walker, failure_cost=-1.0)
    estimated = [dataclasses.replace(r, cost_estimated_normal=2.0 * r.cost) for r in walker]
    result = metrics.aggregate(estimated, failure_cost=50.0)
    assert result["mean_cost_estimated_normal"] == pytest.approx(2.0 * result["mean_cost"])
    assert result["cvar_cost_estimated_normal"] == pytest.approx(36.0)


def test_timeout_charged_ruler_makes_standing_still_as_costly_as_falling() -> None:
    """The paper's ruler charges M on falls only, so a policy that waits out the time limit looks
    cheap; the ``*_timeout_charged`` figures charge M on time-outs too, and change nothing else."""
    walkers = [make_record(cost_total=10.0 + i, seed=i) for i in range(8)]
    stander = make_record(outcome="timeout", cost_total=2.0, start=5.0, final=5.0)
    faller = make_record(outcome="fall", fall_reason="height", cost_total=1.0)
    result = metrics.aggregate([*walkers, stander, faller], alpha=0.2, failure_cost=50.0)
    assert result["cvar_cost"] == pytest.approx((51.0 + 17.0) / 2)  # the stander is not in the tail
    assert result["cvar_cost_timeout_charged"] == pytest.approx((51.0 + 52.0) / 2)
    assert result["mean_cost_timeout_charged"] == pytest.approx(result["mean_cost"] + 50.0 / 10)
    only_walkers = metrics.aggregate(walkers, failure_cost=50.0)
    assert only_walkers["cvar_cost_timeout_charged"] == only_walkers["cvar_cost"]


def test_route_tells_a_straight_line_from_a_detour_and_a_diagonal() -> None:
    """``route``: lateral excursion from the start→goal line and the heading of the motion to it."""
    straight = make_record(steps=50)
    straight.lateral = np.zeros(50)
    straight.progress = np.linspace(0.0, 4.0, 50)
    detour = make_record(steps=50)
    detour.lateral = -3.0 * np.sin(np.linspace(0.0, np.pi, 50))  # out to 3 m beside the line and back
    detour.progress = np.linspace(0.0, 4.0, 50)
    diagonal = make_record(steps=50)
    diagonal.progress = np.linspace(0.0, 4.0, 50)
    diagonal.lateral = np.linspace(0.0, 4.0, 50) * np.tan(np.radians(30.0))  # 30° off the line throughout
    diagonal.lateral[25:] = diagonal.lateral[25]  # ... then straight on (half the steps, shorter path)
    rows = [metrics.summarize_episode(r) for r in (straight, detour, diagonal)]
    assert rows[0]["max_abs_lateral_m"] == 0.0 and rows[0]["heading_abs_deg"] == pytest.approx(0.0, abs=1e-9)
    assert rows[1]["max_abs_lateral_m"] == pytest.approx(3.0, abs=0.01)
    first_half = 2.0 / np.cos(np.radians(30.0))  # path length of the 30° part, then 2 m straight
    assert rows[2]["heading_abs_deg"] == pytest.approx(30.0 * first_half / (first_half + 2.0), rel=0.03)
    route = metrics.aggregate([straight, detour, diagonal])["route"]
    assert route["off_line_share"] == pytest.approx(2.0 / 3.0)  # the detour (3 m) and the diagonal (1.15 m)
    assert route["max_abs_lateral_m"]["mean"] == pytest.approx((0.0 + 3.0 + rows[2]["max_abs_lateral_m"]) / 3, abs=0.01)
    standing = make_record(steps=20)
    standing.lateral, standing.progress = np.zeros(20), np.zeros(20)
    assert metrics.summarize_episode(standing)["heading_abs_deg"] == 0.0  # no motion, no heading
    assert "route" not in metrics.aggregate([make_record(tile=False)])
    assert metrics.summarize_episode(make_record(tile=False))["heading_abs_deg"] == ""


def test_zero_and_negative_progress_stay_finite() -> None:
    stuck = make_record(start=3.0, final=3.0)
    away = make_record(start=3.0, final=4.0)
    row = metrics.summarize_episode(stuck)
    assert row["energy_per_m"] == pytest.approx(row["energy_j"] / metrics.PROGRESS_EPS_M)
    result = metrics.aggregate([stuck, away])
    # negative progress does not cancel energy: the evaluation gained no metre at all
    assert result["energy_per_m"] == pytest.approx(2 * row["energy_j"] / metrics.PROGRESS_EPS_M)
    assert all_finite(result)
    # one progressing episode: the stalled one's energy is charged to its metres
    moving = make_record(start=5.0, final=1.0)
    assert metrics.aggregate([stuck, moving])["energy_per_m"] == pytest.approx(2 * row["energy_j"] / 4.0)


@pytest.mark.parametrize(
    "change",
    [
        {"outcome": "crashed"},
        {"outcome": "fall", "fall_reason": None},
        {"outcome": "success", "fall_reason": "height"},
        {"torque": np.zeros((10, 3))},
        {"cost": np.full(10, np.nan)},
        {"dt": 0.0},
        {"lateral": None},
    ],
)
def test_bad_records_raise_input_error(change: dict[str, Any]) -> None:
    fields = make_record().__dict__ | change
    with pytest.raises(InputError):
        EpisodeRecord(**fields)


def test_aggregate_rejects_no_episodes() -> None:
    with pytest.raises(InputError):
        metrics.aggregate([])


def test_write_report_files(tmp_path: Path) -> None:
    records = [make_record(seed=i, cost_total=i) for i in range(3)] + [
        make_record(outcome="fall", fall_reason="height")
    ]
    run = {"task": "ramp_climb", "algo": "firl", "seed": 3}
    returned = metrics.write_report(tmp_path / "eval", records, {"run": run})
    on_disk = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert on_disk == returned and on_disk["run"] == run
    assert METRIC_KEYS <= set(on_disk)
    with open(tmp_path / "eval" / "episodes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and list(rows[0]) == ["episode", *metrics.EPISODE_COLUMNS]
    assert rows[3]["fall_reason"] == "height" and float(rows[1]["cost"]) == pytest.approx(1.0)
    assert sorted(p.name for p in (tmp_path / "eval").iterdir()) == ["episodes.csv", "metrics.json"]  # no temp files
    with pytest.raises(InputError):
        metrics.write_report(tmp_path / "x", records, {"cvar_cost": 1.0})
    with pytest.raises(InputError):
        metrics.write_report(tmp_path / "x", records, {"note": math.nan})


# --- plots ---------------------------------------------------------------------------------------


def read_png(path: Path) -> np.ndarray:
    assert path.stat().st_size > 1000
    image = matplotlib.image.imread(path)
    assert image.shape == PNG_SHAPE
    assert np.ptp(image[..., :3]) > 0.1  # something was drawn, not a blank canvas
    return image


def test_plots_write_images(tmp_path: Path) -> None:
    records = [make_record(seed=i, outcome=o, fall_reason=r) for i, (o, r) in
               enumerate([("success", None), ("fall", "height"), ("timeout", None)])]  # fmt: skip
    plots.visitation_png(tmp_path / "visitation.png", records)
    plots.visitation_png(tmp_path / "visitation_box.png", records, extent=(-2, 2, 0, 5))
    heightmap = np.add.outer(np.linspace(0, 1, 20), np.zeros(30))  # [rows, cols] ramp along y
    plots.trajectories_png(tmp_path / "traj.png", records, heightmap=heightmap, extent=(-1, 2, -1, 1), goal_xy=(1.5, 0))
    plots.trajectories_png(tmp_path / "traj_plain.png", records)
    plots.cost_hist_png(tmp_path / "cost.png", np.arange(1.0, 21.0), alpha=0.1)
    points = [plots.ParetoPoint("a", 1.0, 0.1, 2.0, 0.2), plots.ParetoPoint("b", 2.0, math.nan, 1.0, math.nan),
              plots.ParetoPoint("c", 3.0, 0.1, 3.0, 0.1)]  # fmt: skip
    plots.pareto_png(tmp_path / "pareto.png", points)
    for name in ("visitation", "visitation_box", "traj", "traj_plain", "cost", "pareto"):
        read_png(tmp_path / f"{name}.png")
    assert [p.label for p in plots.pareto_front(points)] == ["a", "b"]


def test_plot_bad_inputs(tmp_path: Path) -> None:
    with pytest.raises(InputError):
        plots.visitation_png(tmp_path / "v.png", [make_record(tile=False)])
    with pytest.raises(InputError):
        plots.trajectories_png(tmp_path / "t.png", [make_record()], heightmap=np.zeros((3, 3)))
    with pytest.raises(InputError):
        plots.visitation_png(tmp_path / "v.png", [make_record()], extent=(1, 0, 0, 1))
    assert not list(tmp_path.iterdir())


# --- compare -------------------------------------------------------------------------------------

METHODS = {
    "ppo": {"energy_per_m": [100.0, 120.0, 110.0], "cvar_cost": [10.0, 14.0, 12.0], "fall_rate": [0.2, 0.3, 0.1]},
    "firl": {"energy_per_m": [80.0, 85.0, 90.0], "cvar_cost": [6.0, 7.0, 11.0], "fall_rate": [0.0, 0.1, 0.05]},
}


def write_run(root: Path, algo: str, seed: int, values: dict[str, float], nested: bool = False, **run: Any) -> Path:
    run_dir = root / f"{algo}_{seed}"
    report_dir = run_dir / "eval" if nested else run_dir
    report_dir.mkdir(parents=True)
    report = {**values, "estimator_error_deg": {"mean": 3.0 + seed, "p95": 6.0}, "failures": {"height": seed},
              "evaluation": {"row": 3, "alpha": None},
              "run": {"task": "ramp_climb", "algo": algo, "seed": seed, "checkpoint": "model_9.pt", **run}}  # fmt: skip
    (report_dir / "metrics.json").write_text(json.dumps(report))
    return run_dir


@pytest.fixture
def run_dirs(tmp_path: Path) -> list[Path]:
    dirs = []
    for algo, table in METHODS.items():
        for seed in range(3):
            dirs.append(
                write_run(tmp_path / "runs", algo, seed, {k: v[seed] for k, v in table.items()}, nested=seed == 1)
            )
    return dirs


def test_ci_matches_scipy(run_dirs: list[Path]) -> None:
    result = compare.compare_runs(run_dirs)
    assert [g.label for g in result.groups] == ["firl", "ppo"]
    for group in result.groups:
        assert group.seeds == (0, 1, 2)
        for key, values in METHODS[group.algo].items():
            low, high = stats.t.interval(0.95, len(values) - 1, loc=np.mean(values), scale=stats.sem(values))
            assert group.stats[key].mean == pytest.approx(np.mean(values))
            assert group.stats[key].ci95 == pytest.approx((high - low) / 2)
        assert group.stats["estimator_error_deg.mean"].mean == pytest.approx(4.0)
        assert not any(key.startswith(("run.", "evaluation.")) for key in group.stats)
    single = compare.mean_ci95([5.0])
    assert single.mean == 5.0 and math.isnan(single.ci95)


def test_baseline_normalisation(run_dirs: list[Path]) -> None:
    result = compare.compare_runs(run_dirs, baseline="ppo")
    firl, ppo = result.groups
    assert firl.normalised is not None and ppo.normalised is not None
    assert firl.normalised["energy_per_m"].mean == pytest.approx(85.0 / 110.0)
    assert firl.normalised["energy_per_m"].ci95 == pytest.approx(firl.stats["energy_per_m"].ci95 / 110.0)
    assert ppo.normalised["cvar_cost"].mean == pytest.approx(1.0)
    assert firl.normalised["fall_rate"] == firl.stats["fall_rate"]  # rates are not normalised


@pytest.mark.slow
def test_compare_cli_writes_tables(run_dirs: list[Path], tmp_path: Path) -> None:
    single = write_run(tmp_path / "single", "qr_ac", 0, {"energy_per_m": 95.0, "cvar_cost": 9.0, "fall_rate": 0.1})
    out = tmp_path / "cmp"
    proc = run_script("compare.py", *map(str, run_dirs), str(single), "--baseline", "ppo", "--out", str(out),
                      "--metrics", "energy_per_m,cvar_cost,fall_rate")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    markdown = (out / "compare.md").read_text()
    assert proc.stdout == markdown
    table = [line for line in markdown.splitlines() if line.startswith("|")]
    assert table[0] == "| task | method | seeds | energy_per_m | cvar_cost | fall_rate |"
    assert len(table) == 2 + 3
    qr_row = next(line for line in table if "qr_ac" in line)
    assert f"{95.0 / 110.0:.4g} ± –" in qr_row  # one seed: no CI
    with open(out / "compare.csv", newline="") as f:
        rows = {row["algo"]: row for row in csv.DictReader(f)}
    assert float(rows["ppo"]["energy_per_m_mean"]) == pytest.approx(110.0)
    assert float(rows["firl"]["cvar_cost_norm_mean"]) == pytest.approx(8.0 / 12.0)
    assert rows["qr_ac"]["energy_per_m_ci95"] == ""
    read_png(out / "pareto.png")


def test_compare_groups_variants_apart(tmp_path: Path) -> None:
    dirs = [
        write_run(tmp_path / "a", "firl", s, {"energy_per_m": 1.0 + s, "cvar_cost": 1.0}, overrides={"algo.alpha": 0.1})
        for s in range(2)
    ] + [write_run(tmp_path / "b", "firl", 0, {"energy_per_m": 5.0, "cvar_cost": 1.0}, variant="alpha=0.5")]
    result = compare.compare_runs(dirs)
    assert [(g.label, g.seeds) for g in result.groups] == [
        ("firl [algo.alpha=0.1]", (0, 1)),
        ("firl [alpha=0.5]", (0,)),
    ]
    with pytest.raises(InputError, match="ambiguous"):
        compare.compare_runs(dirs, baseline="firl")
    assert compare.compare_runs(dirs, baseline="firl [alpha=0.5]").groups[0].normalised["energy_per_m"].mean == 0.3


def test_compare_lists_the_per_seed_columns_with_their_lowest_and_highest_seed(run_dirs: list[Path]) -> None:
    result = compare.compare_runs(run_dirs, metrics=["energy_per_m", "fall_rate"], per_seed=["energy_per_m"])
    lines = compare.to_markdown(result).splitlines()
    for algo, table in METHODS.items():
        values = table["energy_per_m"]
        listed = ", ".join(f"{seed}: {value:.4g}" for seed, value in enumerate(values))
        row = f"| ramp_climb | {algo} | energy_per_m | {listed} | {min(values):.4g} | {max(values):.4g} |"
        assert row in lines, lines
    assert not any("| ppo | fall_rate |" in line for line in lines)  # only the columns named
    assert "Seed by seed" not in compare.to_markdown(compare.compare_runs(run_dirs))
    with pytest.raises(InputError, match="per_seed torque_p95"):
        compare.compare_runs(run_dirs, metrics=["energy_per_m"], per_seed=["torque_p95"])


def test_compare_refuses_runs_of_one_task_scored_with_different_rulers(tmp_path: Path) -> None:
    def scored(root: str, algo: str, eta: float | None) -> Path:
        run_dir = write_run(tmp_path / root, algo, 0, {"cvar_cost": 2.0})
        if eta is not None:
            report = json.loads((run_dir / "metrics.json").read_text())
            report["yardstick"] = {"source": "task file", "cost": {"kind": "finsler", "eta": eta, "w_energy": 1.0}}
            (run_dir / "metrics.json").write_text(json.dumps(report))
        return run_dir

    same = [scored("a", "ppo", 1.0), scored("b", "firl", 1.0), scored("c", "qr_ac", None)]  # None: an older report
    assert [g.algo for g in compare.compare_runs(same).groups] == ["firl", "ppo", "qr_ac"]
    other = scored("d", "ppo_finsler", 0.0)
    with pytest.raises(InputError, match=r"ppo_finsler_0/metrics.json: scored with another yardstick cost .*in eta"):
        compare.compare_runs([*same, other])


def trained_with(run_dir: Path, algo: str, task_algo: dict[str, Any], eta: float = 1.0) -> Path:
    """Give ``run_dir`` the config.json train.py writes (the part a sweep reads)."""
    task = {"name": "ramp_climb", "algo": task_algo, "cost": {"kind": "finsler", "eta": eta}}
    (run_dir / "config.json").write_text(json.dumps({"task": task, "algo": algo, "train_cfg": {}}))
    return run_dir


def test_compare_sweep_reads_each_runs_value_and_plots_every_seed(tmp_path: Path) -> None:
    success = {0.5: [0.2, 0.6], 1.0: [1.0, 0.0, 0.9]}
    dirs = [trained_with(write_run(tmp_path / "default", "firl", s, {"success_rate": v, "cvar_cost": 3.0}, nested=s == 1),
                         "firl", {}) for s, v in enumerate([0.0, 0.1])]  # fmt: skip
    for alpha, values in success.items():
        for seed, value in enumerate(values):
            run = write_run(tmp_path / f"a{alpha}", "firl", seed, {"success_rate": value, "cvar_cost": 2.0},
                            variant=f"algo.alpha={alpha}")  # fmt: skip
            dirs.append(trained_with(run, "firl", {"alpha": alpha}))
    result = compare.compare_runs(dirs, metrics=["success_rate", "cvar_cost"], sweep="algo.alpha")
    # The default's runs (no override) count as FiRL's default α, 0.1; the groups run in order of α.
    assert [(g.label, g.sweep_value, g.per_seed["success_rate"]) for g in result.groups] == [
        ("firl", 0.1, (0.0, 0.1)),
        ("firl [algo.alpha=0.5]", 0.5, (0.2, 0.6)),
        ("firl [algo.alpha=1.0]", 1.0, (1.0, 0.0, 0.9)),
    ]
    out = tmp_path / "cmp"
    markdown = compare.write_comparison(out, result)
    assert "| task | method | seeds | algo.alpha | success_rate | cvar_cost |" in markdown
    assert "| ramp_climb | firl [algo.alpha=0.5] | 2 | 0.5 | 0.4 ± " in markdown
    with open(out / "sweep.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 7 * 2
    tail = [r for r in rows if r["algo.alpha"] == "1.0" and r["metric"] == "success_rate"]
    assert [(r["seed"], float(r["value"])) for r in tail] == [("0", 1.0), ("1", 0.0), ("2", 0.9)]
    lines = compare.sweep_lines(result, "success_rate")
    assert [(p.x, p.seeds) for p in lines["ramp_climb / firl"]] == [(0.1, (0.0, 0.1)), (0.5, (0.2, 0.6)),
                                                                   (1.0, (1.0, 0.0, 0.9))]  # fmt: skip
    assert read_png(out / "sweep_success_rate.png").shape[:2] == (450, 600)
    read_png(out / "sweep_cvar_cost.png")
    eta = compare.compare_runs(dirs[:2], sweep="cost.eta")  # a task-file key, read from the task table
    assert [g.sweep_value for g in eta.groups] == [1.0]


def test_compare_sweep_over_checkpoints_is_an_evaluated_learning_curve(tmp_path: Path) -> None:
    success = {(0, 250): 1.0, (1, 250): 0.9, (0, 692): 0.0, (1, 692): 0.5}
    dirs = [write_run(tmp_path / f"it{it}", "ppo", seed, {"success_rate": v}, iteration=it)
            for (seed, it), v in success.items()]  # fmt: skip
    result = compare.compare_runs(dirs, metrics=["success_rate"], sweep="iteration")
    assert [(g.label, g.sweep_value, g.seeds, g.per_seed["success_rate"]) for g in result.groups] == [
        ("ppo [iteration=250]", 250.0, (0, 1), (1.0, 0.9)),
        ("ppo [iteration=692]", 692.0, (0, 1), (0.0, 0.5)),
    ]
    assert [p.mean for p in compare.sweep_lines(result, "success_rate")["ramp_climb / ppo"]] == pytest.approx(
        [0.95, 0.25]
    )
    undated = write_run(tmp_path / "undated", "ppo", 0, {"success_rate": 1.0}, iteration=-1)
    with pytest.raises(InputError, match="names no run.iteration"):
        compare.compare_runs([undated], sweep="iteration")


def test_compare_sweep_refuses_what_it_cannot_place(tmp_path: Path) -> None:
    bare = write_run(tmp_path / "bare", "firl", 0, {"cvar_cost": 1.0})
    with pytest.raises(InputError, match=r"no config.json .* --sweep algo.alpha"):
        compare.compare_runs([bare], sweep="algo.alpha")
    trained_with(bare, "firl", {})
    with pytest.raises(InputError, match="'finsler'; allowed: a setting with a number"):
        compare.compare_runs([bare], sweep="cost.kind")
    with pytest.raises(InputError, match="no such setting"):
        compare.compare_runs([bare], sweep="cost.no_such_weight")
    twin = trained_with(write_run(tmp_path / "twin", "firl", 0, {"cvar_cost": 1.0}, variant="algo.alpha=0.1"),
                        "firl", {"alpha": 0.1})  # fmt: skip
    with pytest.raises(InputError, match=r"'firl' and 'firl \[algo.alpha=0.1\]' .* both have algo.alpha=0.1"):
        compare.compare_runs([bare, twin], sweep="algo.alpha")
    mixed = trained_with(write_run(tmp_path / "mixed", "firl", 1, {"cvar_cost": 1.0}), "firl", {"alpha": 0.5})
    with pytest.raises(InputError, match="the seeds of 'firl' differ"):
        compare.compare_runs([bare, mixed], sweep="algo.alpha")


@pytest.mark.slow
@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["{empty}"], "no metrics.json"),
        (["{runs}", "--baseline", "sac"], "'sac'"),
        (["{runs}", "--metrics", "energy_per_m,speed"], "speed"),
        (["{runs}", "{runs}"], "same task/algo/variant/seed"),
        (["{runs}", "--sweep", "algo.alpha"], "no config.json"),
        ([], "RUN_DIR"),
    ],
)
def test_compare_bad_input_exits_2(run_dirs: list[Path], tmp_path: Path, args: list[str], needle: str) -> None:
    (tmp_path / "empty").mkdir()
    argv = [a.format(empty=tmp_path / "empty", runs=run_dirs[0]) for a in args]
    proc = run_main("compare.py", *argv, "--out", str(tmp_path / "out"))
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and needle in proc.stderr
    assert not (tmp_path / "out").exists()


# --- sweep ---------------------------------------------------------------------------------------


def plan(tmp_path: Path, **kwargs: Any) -> list[sweep.SweepRun]:
    grid = [sweep.parse_grid("algo.alpha=0.05,0.1,0.2,0.5,1.0"), sweep.parse_grid("cost.eta=0,0.5,1,2")]
    defaults = dict(task="ramp_climb", algo="firl", grid=grid, seeds=sweep.parse_seeds("3"), out_dir=tmp_path / "sw",
                    scripts_dir=REPO / "scripts", num_envs=64, device="cpu")  # fmt: skip
    return sweep.plan_sweep(**(defaults | kwargs))


def test_sweep_plan_grid_times_seeds(tmp_path: Path) -> None:
    runs = plan(tmp_path, fixed=[("rl.gamma", "0.99")])
    assert len(runs) == 5 * 4 * 3
    names = [run.name for run in runs]
    assert len(set(names)) == len(names)
    assert all(re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9._+-]*", name) for name in names)
    assert {(run.overrides, run.seed) for run in runs} == {
        ((("algo.alpha", a), ("cost.eta", e)), s)
        for a in ("0.05", "0.1", "0.2", "0.5", "1.0") for e in ("0", "0.5", "1", "2") for s in (0, 1, 2)
    }  # fmt: skip
    first = runs[0]
    argv = list(first.train_argv)
    assert argv[1].endswith("train.py")
    assert argv[argv.index("--seed") + 1] == "0" and argv[argv.index("--num-envs") + 1] == "64"
    assert argv[argv.index("--run-dir") + 1] == str(tmp_path / "sw" / first.name)
    sets = [argv[i + 1] for i, a in enumerate(argv) if a == "--set"]
    assert sets == ["rl.gamma=0.99", "algo.alpha=0.05", "cost.eta=0"]
    play = first.play_argv("ckpt.pt")
    assert play[1].endswith("play.py") and play[2:4] == ["--checkpoint", "ckpt.pt"]
    assert play[play.index("--out") + 1] == str(first.eval_dir) and "--device" in play


def test_sweep_names_are_sanitised_and_unique(tmp_path: Path) -> None:
    runs = plan(tmp_path, grid=[sweep.parse_grid('terrain.kind="a b",c/d')], seeds=(0,))
    assert [run.name for run in runs] == [
        "ramp_climb__firl__terrain.kind-_a_b___seed0",
        "ramp_climb__firl__terrain.kind-c_d__seed0",
    ]
    with pytest.raises(InputError, match="run name"):
        plan(tmp_path, grid=[sweep.parse_grid("x.y=a/b,a_b")])
    assert len(plan(tmp_path, grid=[], seeds=(4, 7))) == 2


def test_seed_lists_take_counts_lists_and_ranges() -> None:
    assert sweep.parse_seeds("3") == (0, 1, 2)
    assert sweep.parse_seeds("0,4,7") == (0, 4, 7)
    assert sweep.parse_seeds("3-3") == (3,)  # one seed other than 0
    assert sweep.parse_seeds("1-2") == (1, 2)
    assert sweep.parse_seeds("0, 3-5") == (0, 3, 4, 5)


@pytest.mark.parametrize(
    ("spec", "parser"),
    [("alpha", sweep.parse_grid), ("a.alpha=", sweep.parse_grid), ("a=1,1", sweep.parse_grid), ("a=1,,2", sweep.parse_grid),
     ("0", sweep.parse_seeds), ("1,1", sweep.parse_seeds), ("-1", sweep.parse_seeds), ("x", sweep.parse_seeds),
     ("2-1", sweep.parse_seeds), ("1-2,2", sweep.parse_seeds), ("1-", sweep.parse_seeds), ("0-100000", sweep.parse_seeds)],
)  # fmt: skip
def test_sweep_parsers_reject(spec: str, parser: Any) -> None:
    with pytest.raises(InputError):
        parser(spec)


@pytest.mark.slow
def test_sweep_dry_run_lists_commands(tmp_path: Path) -> None:
    proc = run_script("sweep.py", "--task", "ramp_climb", "--algo", "firl", "--grid", "algo.alpha=0.1,0.5",
                      "--seeds", "2", "--out", str(tmp_path / "sw"), "--dry-run")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert sum("train.py" in line for line in lines) == 4
    assert sum("play.py" in line and "--checkpoint" in line for line in lines) == 4
    assert "compare.py" in lines[-1] and lines[-1].endswith("--sweep algo.alpha")
    assert not (tmp_path / "sw").exists()  # a dry run creates nothing


def test_a_one_axis_grid_of_numbers_is_plotted_against_its_key() -> None:
    assert sweep.swept_key([sweep.parse_grid("algo.alpha=0.05,0.1,1")]) == "algo.alpha"
    assert sweep.swept_key([sweep.parse_grid("cost.eta=0,0.5,2")]) == "cost.eta"
    assert sweep.swept_key([sweep.parse_grid("cost.kind=finsler,isotropic")]) is None  # not a number
    assert sweep.swept_key([sweep.parse_grid("algo.alpha=0.1,1"), sweep.parse_grid("cost.eta=0,1")]) is None


@pytest.mark.slow
@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--grid", "alpha"], "--grid"),
        (["--grid", "a.b=1", "--set", "a.b=2"], "a.b"),
        (["--seeds", "0"], "--seeds"),
        (["--parallel", "0"], "--parallel"),
    ],
)
def test_sweep_bad_input_exits_2(tmp_path: Path, args: list[str], needle: str) -> None:
    proc = run_main("sweep.py", "--task", "t", "--algo", "a", "--out", str(tmp_path / "sw"), "--dry-run", *args)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and needle in proc.stderr


FAKE_TRAIN = """
import argparse, pathlib
p = argparse.ArgumentParser(); p.add_argument("--run-dir"); p.add_argument("--seed", type=int)
p.add_argument("--set", action="append", default=[]); args, _ = p.parse_known_args()
run = pathlib.Path(args.run_dir); run.mkdir(parents=True, exist_ok=True)
if "algo.alpha=bad" in args.set:
    raise SystemExit(3)
for it in (5, 50, 10):
    (run / f"model_{it}.pt").write_text("")
"""
FAKE_PLAY = """
import argparse, json, pathlib
p = argparse.ArgumentParser(); p.add_argument("--checkpoint"); p.add_argument("--out"); args, _ = p.parse_known_args()
ckpt = pathlib.Path(args.checkpoint); assert ckpt.name == "model_50.pt", ckpt
point = json.loads((ckpt.parent / "sweep_point.json").read_text())
out = pathlib.Path(args.out); out.mkdir(parents=True, exist_ok=True)
report = {"energy_per_m": 10.0 + point["seed"], "cvar_cost": 1.0, "run": {"task": point["task"], "algo": "firl", "seed": point["seed"]}}
(out / "metrics.json").write_text(json.dumps(report))
"""


@pytest.mark.slow
def test_sweep_executes_with_stand_in_scripts(tmp_path: Path) -> None:
    scripts = tmp_path / "scripts"
    scripts.mkdir()
    (scripts / "train.py").write_text(textwrap.dedent(FAKE_TRAIN))
    (scripts / "play.py").write_text(textwrap.dedent(FAKE_PLAY))
    runs = plan(tmp_path, grid=[sweep.parse_grid("algo.alpha=0.1,bad")], seeds=(0, 1), scripts_dir=scripts)
    outcomes = sweep.execute_sweep(runs, parallel=2)
    assert [o.status for o in outcomes] == ["ok", "ok", "failed", "failed"]
    assert "train.py exited with 3" in outcomes[2].message
    assert sweep.last_checkpoint(runs[0].run_dir) == runs[0].run_dir / "model_50.pt"
    result = compare.compare_runs([o.run.run_dir for o in outcomes if o.status == "ok"])
    (group,) = result.groups
    assert group.label == "firl [algo.alpha=0.1]" and group.stats["energy_per_m"].mean == pytest.approx(10.5)
    assert [o.status for o in sweep.execute_sweep(runs[:2])] == ["skipped", "skipped"]


def test_speed_and_torque_saturation_from_known_records() -> None:
    """0.1 m per 0.02 s step is 5 m/s; saturation counts steps with any joint at the effort limit."""
    plain = make_record(steps=10)
    assert "torque_saturation" not in metrics.aggregate([plain])  # no effort limit recorded
    rec = make_record(steps=10)
    rec.torque[3, 0] = 80.0  # at the limit
    rec.torque[6, 1] = -79.99  # within the tolerance
    rec.torque[8, 0] = 79.0  # 1.25 % below: not saturated
    rec.effort_limit_nm = 80.0
    result = metrics.aggregate([rec])
    assert result["speed_mps"] == pytest.approx({"mean": 5.0, "p95": 5.0})
    assert result["torque_saturation"] == pytest.approx(2 / 10)
    slow = make_record(steps=10)
    slow.base_pos[:, 0] = 0.01 * np.arange(10) ** 2  # accelerating: speeds 0.5, 1.5, …, 8.5 m/s
    speeds = metrics.horizontal_speeds_mps(slow)
    assert speeds == pytest.approx(0.5 + np.arange(9))
    assert metrics.aggregate([slow])["speed_mps"]["p95"] == pytest.approx(np.percentile(0.5 + np.arange(9), 95))
