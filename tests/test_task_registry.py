"""Task files are data: loading, validation, --set overrides, and tasks from other installed packages."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from legged_firl.envs.task import list_tasks, load_task, split_overrides
from legged_firl.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def test_flat_task_loads_with_overrides():
    task = load_task("flat", split_overrides(["reward.progress=3.5", "terrain.num_cols=2", "algo.alpha=0.2"]))
    assert task.reward.progress == 3.5
    assert task.terrain.num_cols == 2
    assert task.algo == {"entropy_coef": 0.0, "alpha": 0.2}  # the task file's own algo table, plus --set


def test_each_quadruped_task_has_one_exploration_rule_for_every_algorithm():
    """Each quadruped task's exploration rule (its ablation's choice) holds for every method: no entropy bonus on
    ramp_climb, rsl-rl's 0.01 on staircase and platform_beam."""
    from legged_firl.rl.presets import ALGORITHMS, make_train_cfg

    for name, rule in (("ramp_climb", 0.0), ("staircase", 0.01), ("platform_beam", 0.01)):
        task = load_task(name)
        coefs = {algo: make_train_cfg(algo, dict(task.algo))["algorithm"]["entropy_coef"] for algo in ALGORITHMS}
        assert set(coefs.values()) == {rule}, (name, coefs)
    assert make_train_cfg("ppo", dict(load_task("sloped_hopper_12").algo))["algorithm"]["entropy_coef"] == 0.01


@pytest.mark.parametrize(
    "override, message",
    [
        ("reward.progres=1", "progres"),
        ("reward.progress=fast", "progress"),
        ("cost.w_drift=-1", "w_drift"),
        ("cost.w_drift=nan", "w_drift"),
        ("nonsense=1", "nonsense"),
        ("terrain.recipe=moon", "moon"),
    ],
)
def test_bad_overrides_name_the_key(override: str, message: str):
    with pytest.raises(ConfigError, match=message):
        load_task("flat", split_overrides([override]))


def test_task_name_cannot_be_a_path():
    with pytest.raises(ConfigError):
        load_task("../../etc/passwd")


@pytest.mark.slow
def test_tasks_from_an_installed_package_are_found(tmp_path: Path):
    site = tmp_path / "site"
    pkg_tasks = site / "mylab_tasks" / "tasks"
    pkg_tasks.mkdir(parents=True)
    (site / "mylab_tasks" / "__init__.py").write_text(
        "from pathlib import Path\nTASK_DIR = Path(__file__).parent / 'tasks'\n"
    )
    (pkg_tasks / "mylab_flat.toml").write_text((ROOT / "tasks" / "flat.toml").read_text())
    dist = site / "mylab_tasks-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: mylab-tasks\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[legged_firl.tasks]\nmylab = mylab_tasks:TASK_DIR\n")
    code = textwrap.dedent(
        f"""
        import sys; sys.path.insert(0, {str(site)!r})
        from legged_firl.envs.task import list_tasks, load_task
        assert "mylab_flat" in list_tasks(), list_tasks()
        assert "flat" in list_tasks()
        print(load_task("mylab_flat").name)
        """
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "mylab_flat"


def test_builtin_tasks_listed():
    assert "flat" in list_tasks()


def test_cost_kind_is_the_algorithms_choice():
    """A task (or --set) naming cost.kind is refused: the algorithm picks the reward cost."""
    from legged_firl.envs.task import COST_KIND_BY_ALGO_HINT
    from legged_firl.rl.presets import ALGORITHMS, cost_kind

    with pytest.raises(ConfigError, match=r"cost.kind='anf' is not allowed in a task.*choose --algo"):
        load_task("ramp_climb", split_overrides(["cost.kind=anf"]))
    for name in list_tasks():
        load_task(name)  # no shipped task names cost.kind
    hint = dict(part.split(": ") for part in COST_KIND_BY_ALGO_HINT.split("; "))
    named = {algo.strip(): kind for algos, kind in hint.items() for algo in algos.split(",")}
    assert named == {algo: cost_kind(algo) for algo in ALGORITHMS}
