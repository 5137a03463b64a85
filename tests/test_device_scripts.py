"""The device-side helpers in scripts/device/: the wheel re-split and the training call's checks."""

from __future__ import annotations

import os
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPLIT = ROOT / "scripts" / "device" / "split_wheels.sh"
TRAIN_CALL = ROOT / "scripts" / "device" / "train_call.sh"
MB = 1_000_000
BASE_TREE = 1000 + len("/.gpu*/\n")
"""Bytes of the tree that _repo_with_bundle makes: tracked.txt and .gitignore."""


def _git(repo: Path, *args: str) -> None:
    subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True)


def _commit(repo: Path, message: str) -> None:
    _git(repo, "add", ".")
    _git(repo, "-c", "user.email=ci@example.com", "-c", "user.name=ci", "commit", "-qm", message)


def _repo(tmp_path: Path) -> Path:
    """A git repo that ignores the wheel folders, as gpu-wheels.sh sets up."""
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    (repo / ".gitignore").write_text("/.gpu*/\n")
    return repo


def _repo_with_bundle(tmp_path: Path) -> tuple[Path, bytes]:
    """A git repo with gpu-wheels.sh's layout: three parts in .gpu1..3 and unpack.sh in .gpu3."""
    repo = _repo(tmp_path)
    (repo / "tracked.txt").write_bytes(b"t" * 1000)
    _commit(repo, "init")
    parts = [bytes([65 + k]) * (20 * MB) for k in range(3)]
    for k, part in enumerate(parts):
        folder = repo / f".gpu{k + 1}"
        folder.mkdir()
        (folder / f"part.{k}").write_bytes(part)
    (repo / ".gpu3" / "unpack.sh").write_text("echo unpack\n")
    return repo, b"".join(parts)


def _split(repo: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHON": sys.executable}  # --xz installs with this interpreter's pip
    return subprocess.run(["bash", str(SPLIT), *args], cwd=repo, capture_output=True, text=True, env=env)


def _parts(repo: Path) -> list[Path]:
    return sorted(repo.glob(".gpu*/part.*"), key=lambda p: int(p.parent.name[4:]))


def test_split_counts_untracked_files_and_parts_rejoin_to_the_bundle(tmp_path):
    repo, bundle = _repo_with_bundle(tmp_path)
    # an untracked, not ignored file (a new result folder) travels with every call too: with it the
    # 60-MB bundle no longer fits beside the tree in one part (room 67.1 - 40 - 3 MB ≈ 24 MB)
    with open(repo / "new_result.bin", "wb") as f:
        f.truncate(40 * MB)
    done = _split(repo)
    assert done.returncode == 0, done.stderr
    parts = _parts(repo)
    assert len(parts) == 3, done.stdout
    tree = BASE_TREE + 40 * MB
    assert all(p.stat().st_size + tree <= 64 * 2**20 - 3 * MB for p in parts)
    assert b"".join(p.read_bytes() for p in parts) == bundle
    assert (repo / f".gpu{len(parts)}" / "unpack.sh").is_file()
    assert f"tree {tree} bytes" in done.stdout


def test_split_without_untracked_files_uses_one_part(tmp_path):
    repo, bundle = _repo_with_bundle(tmp_path)
    done = _split(repo)
    assert done.returncode == 0, done.stderr
    parts = _parts(repo)
    assert len(parts) == 1 and parts[0].read_bytes() == bundle


def test_split_leaves_out_tracked_files_moved_out_of_the_checkout(tmp_path):
    # the device-call procedure moves results/ aside: its tracked files are gone from the tree, do
    # not travel, and must neither count nor stop the split
    repo, bundle = _repo_with_bundle(tmp_path)
    (repo / "results").mkdir()
    with open(repo / "results" / "big.bin", "wb") as f:
        f.truncate(40 * MB)
    _commit(repo, "results")
    (repo / "results" / "big.bin").rename(tmp_path / "big.bin")
    done = _split(repo)
    assert done.returncode == 0, done.stderr
    parts = _parts(repo)
    assert len(parts) == 1 and parts[0].read_bytes() == bundle
    assert f"tree {BASE_TREE} bytes" in done.stdout


def test_split_refuses_bad_input_with_one_line(tmp_path):
    repo, _ = _repo_with_bundle(tmp_path)
    bad_n = _split(repo, "x")
    assert bad_n.returncode == 2 and bad_n.stderr.strip() == "N must be a whole number 1-99, got 'x'"
    with open(repo / "new_result.bin", "wb") as f:
        f.truncate(40 * MB)
    too_big = _split(repo, "1")  # one 60-MB part beside a 40-MB tree does not fit
    assert too_big.returncode == 2 and "do not fit beside" in too_big.stderr
    assert len(too_big.stderr.strip().splitlines()) == 1
    assert len(_parts(repo)) == 3  # nothing was re-split
    empty = tmp_path / "empty"
    empty.mkdir()
    _git(empty, "init", "-q")
    missing = _split(empty)
    assert missing.returncode == 2 and "run bash ../shared/tools/gpu-wheels.sh first" in missing.stderr


def test_train_call_checks_its_arguments_before_anything_runs(tmp_path):
    usage = subprocess.run(["bash", str(TRAIN_CALL), "staircase"], capture_output=True, text=True, cwd=ROOT)
    assert usage.returncode == 2 and usage.stderr.startswith("usage: train_call.sh")
    bad = subprocess.run(["bash", str(TRAIN_CALL), "staircase", "ppo", "ten"], capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode == 2 and bad.stderr.strip() == "SECONDS must be a whole number, got 'ten'"
    env = {"PATH": "/usr/bin:/bin"}
    no_out = subprocess.run(
        ["bash", str(TRAIN_CALL), "staircase", "ppo", "10"], capture_output=True, text=True, cwd=tmp_path, env=env
    )
    assert no_out.returncode != 0 and "OUT is not set" in no_out.stderr


def _fake_wheel(folder: Path) -> Path:
    """A pure-Python wheel holding stand-ins for the five packages unpack.sh imports."""
    wheel = folder / "fakebundle-0.1-py3-none-any.whl"
    names = {
        f"{pkg}/__init__.py": f"__version__ = '{pkg}-1'\n"
        for pkg in ("warp", "mujoco", "mujoco_warp", "rsl_rl", "trimesh")
    }
    names["fakebundle-0.1.dist-info/METADATA"] = "Metadata-Version: 2.1\nName: fakebundle\nVersion: 0.1\n"
    names["fakebundle-0.1.dist-info/WHEEL"] = (
        "Wheel-Version: 1.0\nGenerator: test\nRoot-Is-Purelib: true\nTag: py3-none-any\n"
    )
    record = "".join(f"{name},,\n" for name in names) + "fakebundle-0.1.dist-info/RECORD,,\n"
    with zipfile.ZipFile(wheel, "w") as z:
        for name, text in names.items():
            z.writestr(name, text)
        z.writestr("fakebundle-0.1.dist-info/RECORD", record)
    return wheel


def test_split_xz_installs_the_wheels_once_and_unpack_restores_the_site(tmp_path):
    repo = _repo(tmp_path)
    # gpu-wheels.sh's layout: bundle/wheels/*.whl and bundle/site/ (the robot descriptions), in three parts
    src = tmp_path / "src" / "bundle"
    (src / "wheels").mkdir(parents=True)
    (src / "site" / "robots").mkdir(parents=True)
    (src / "site" / "robots" / "go1.urdf").write_text("<robot/>\n")
    _fake_wheel(src / "wheels")
    with tarfile.open(tmp_path / "bundle.tar", "w") as tar:
        tar.add(src, arcname="bundle")
    data = (tmp_path / "bundle.tar").read_bytes()
    third = len(data) // 3 + 1
    for k in range(3):
        (repo / f".gpu{k + 1}").mkdir()
        (repo / f".gpu{k + 1}" / f"part.{k}").write_bytes(data[k * third : (k + 1) * third])
    (repo / ".gpu3" / "unpack.sh").write_text("echo the tar unpack\n")
    done = _split(repo, "--xz", "2")
    assert done.returncode == 0, done.stderr
    parts = _parts(repo)
    assert len(parts) == 2
    assert "split_wheels.sh --xz" in (repo / ".gpu2" / "unpack.sh").read_text()
    # the device side: part 1 came in an earlier call, part 2 travels with unpack.sh
    w, site = tmp_path / "w", tmp_path / "site"
    w.mkdir()
    (w / parts[0].name).write_bytes(parts[0].read_bytes())
    parts[0].unlink()
    env = {"PATH": "/usr/bin:/bin", "W": str(w), "SITE": str(site)}
    unpacked = subprocess.run(
        ["bash", ".gpu2/unpack.sh"], cwd=repo, capture_output=True, text=True, env=env, check=False
    )
    assert unpacked.returncode == 0, unpacked.stderr
    assert "gpu bundle ready: warp warp-1 mujoco mujoco-1" in unpacked.stdout
    assert (site / "rsl_rl" / "__init__.py").is_file()  # installed, not a wheel
    assert (site / "robots" / "go1.urdf").read_text() == "<robot/>\n"
    assert list(w.iterdir()) == []  # the parts and the archive are gone


def _device_side(tmp_path: Path) -> tuple[Path, dict[str, str]]:
    """An empty $OUT and an environment whose ``python`` is this interpreter, as on the device."""
    out = tmp_path / "out"
    out.mkdir()
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "python").symlink_to(sys.executable)
    return out, {"PATH": f"{bin_dir}:/usr/bin:/bin", "OUT": str(out)}


def _stand_in_study(tmp_path: Path, head: str, tail: str = "") -> None:
    """scripts/study.py that "trains" the run folder ``d`` which ``head`` names: a log and a checkpoint.

    ``head`` may call ``train(folder)`` for more run folders than ``d``.
    """
    train = (
        "def train(d):\n"
        "    (d / 'train').mkdir(parents=True)\n"
        "    (d / 'train.log').write_text('Learning iteration 0/1\\n')\n"
        "    (d / 'train' / 'model_0.pt').write_bytes(b'm')\n"
    )
    (tmp_path / "scripts").mkdir()
    (tmp_path / "scripts" / "study.py").write_text(train + head + "train(d)\n" + tail)


def test_train_call_packs_only_the_runs_it_trained(tmp_path):
    # a stand-in study.py that "trains" ppo seed 0 (a log and a checkpoint), on a machine that kept an
    # earlier call's firl run: only the new run comes back, as one tar named after it
    _stand_in_study(tmp_path, "import pathlib\nd = pathlib.Path('runs/study/staircase/ppo/seed0')\n")
    old = tmp_path / "runs" / "study" / "staircase" / "firl" / "seed0"
    (old / "train").mkdir(parents=True)
    (old / "train.log").write_text("Learning iteration 0/1\n")
    (old / "train" / "model_0.pt").write_bytes(b"o")
    os.utime(old / "train.log", (1_000_000_000, 1_000_000_000))
    out, env = _device_side(tmp_path)
    done = subprocess.run(
        ["bash", str(TRAIN_CALL), "staircase", "ppo", "60"], capture_output=True, text=True, cwd=tmp_path, env=env
    )
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in out.iterdir()) == ["staircase_ppo_seed0.tgz", "study.log"]
    with tarfile.open(out / "staircase_ppo_seed0.tgz") as tar:
        assert "runs/study/staircase/ppo/seed0/train/model_0.pt" in tar.getnames()
    assert "runs/study/staircase/ppo/seed0: model_0.pt after 1 iterations" in done.stdout


def test_train_call_packs_a_run_it_resumed_from_the_work_folder_it_was_given(tmp_path):
    # a run cut off in an earlier call (its train.log and first checkpoint are old) that this call's
    # stand-in study.py resumes under --work: it comes back with its resumed log and resumes.txt (the
    # evaluation here lists the resumes in run.json), and only its last checkpoint
    d = tmp_path / "runs" / "study_3x" / "platform_beam" / "ppo" / "seed1"
    (d / "train").mkdir(parents=True)
    (d / "train.log").write_text("Learning iteration 0/2\n")
    (d / "train" / "model_0.pt").write_bytes(b"m")
    os.utime(d / "train.log", (1_000_000_000, 1_000_000_000))
    (tmp_path / "scripts").mkdir()
    (tmp_path / "scripts" / "study.py").write_text(
        "import pathlib, sys\n"
        "d = pathlib.Path(sys.argv[sys.argv.index('--work') + 1]) / 'platform_beam' / 'ppo' / 'seed1'\n"
        "(d / 'resumes.txt').write_text('1\\n')\n"
        "(d / 'train_resumed.log').write_text('Learning iteration 1/2\\n')\n"
        "(d / 'train' / 'model_1.pt').write_bytes(b'n')\n"
    )
    out, env = _device_side(tmp_path)
    argv = ["bash", str(TRAIN_CALL), "platform_beam", "ppo", "60", "--work", "runs/study_3x"]
    done = subprocess.run(argv, capture_output=True, text=True, cwd=tmp_path, env=env)
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in out.iterdir()) == ["3x_platform_beam_ppo_seed1.tgz", "study.log"]
    with tarfile.open(out / "3x_platform_beam_ppo_seed1.tgz") as tar:
        names = set(tar.getnames())
    run = "runs/study_3x/platform_beam/ppo/seed1"
    assert {f"{run}/train.log", f"{run}/train_resumed.log", f"{run}/resumes.txt", f"{run}/train/model_1.pt"} <= names
    assert f"{run}/train/model_0.pt" not in names
    assert f"{run}: model_1.pt after 2 iterations" in done.stdout


def test_train_call_packs_the_runs_of_every_task_it_was_given(tmp_path):
    # TASK may be a list (one method on two tasks: six runs a call); each task's run comes back
    _stand_in_study(
        tmp_path,
        "import pathlib, sys\n"
        "tasks = sys.argv[sys.argv.index('--tasks') + 1].split(',')\n"
        "for t in tasks[:-1]:\n"
        "    train(pathlib.Path('runs/study') / t / 'cvar_ppo' / 'seed0')\n"
        "d = pathlib.Path('runs/study') / tasks[-1] / 'cvar_ppo' / 'seed0'\n",
    )
    out, env = _device_side(tmp_path)
    argv = ["bash", str(TRAIN_CALL), "staircase,platform_beam", "cvar_ppo", "60"]
    done = subprocess.run(argv, capture_output=True, text=True, cwd=tmp_path, env=env)
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in out.iterdir()) == [
        "platform_beam_cvar_ppo_seed0.tgz",
        "staircase_cvar_ppo_seed0.tgz",
        "study.log",
    ]
    with tarfile.open(out / "staircase_cvar_ppo_seed0.tgz") as tar:
        assert "runs/study/staircase/cvar_ppo/seed0/train/model_0.pt" in tar.getnames()


def test_train_call_sweep_runs_one_study_per_value_and_packs_their_results(tmp_path):
    # a stand-in study.py that "trains" (and, as --stage all does, evaluates) seed 0 of its --work and
    # --results folders, recording the --set it got: each value's run comes back in its own tar, the
    # result files of both in one results tar, both logs in study.log
    _stand_in_study(
        tmp_path,
        "import pathlib, sys\n"
        "a = sys.argv\n"
        "value = a[a.index('--set') + 1]\n"
        "d = pathlib.Path(a[a.index('--work') + 1]) / 'ramp_climb' / 'firl' / 'seed0'\n",
        "(d / 'eval' / 'eval').mkdir(parents=True)\n"
        "(d / 'eval' / 'eval' / 'metrics.json').write_text('{}')\n"
        "r = pathlib.Path(a[a.index('--results') + 1]) / 'ramp_climb' / 'firl' / 'seed0'\n"
        "r.mkdir(parents=True)\n"
        "(r / 'run.json').write_text(value)\n"
        "print('stage', a[a.index('--stage', a.index('--stage') + 1) + 1], value)\n",
    )
    old = tmp_path / "results" / "ramp_climb" / "ppo" / "seed0"  # a result folder of an earlier call
    old.mkdir(parents=True)
    (old / "run.json").write_text("{}")
    os.utime(old / "run.json", (1_000_000_000, 1_000_000_000))
    out, env = _device_side(tmp_path)
    argv = ["bash", str(TRAIN_CALL), "ramp_climb", "firl", "60", "--sweep", "algo.alpha=0.5,1.0", "--stage", "all"]
    done = subprocess.run(argv, capture_output=True, text=True, cwd=tmp_path, env=env)
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in out.iterdir()) == [
        "alpha0.5_ramp_climb_firl_seed0.tgz",
        "alpha1.0_ramp_climb_firl_seed0.tgz",
        "results_ramp_climb.tgz",
        "study.log",
    ]
    with tarfile.open(out / "alpha1.0_ramp_climb_firl_seed0.tgz") as tar:
        names = tar.getnames()
    assert "runs/study_alpha1.0/ramp_climb/firl/seed0/train/model_0.pt" in names
    assert "runs/study_alpha1.0/ramp_climb/firl/seed0/eval/eval/metrics.json" in names
    with tarfile.open(out / "results_ramp_climb.tgz") as tar:
        assert sorted(tar.getnames()) == [
            "results/ramp_climb_alpha0.5/ramp_climb/firl/seed0/run.json",
            "results/ramp_climb_alpha1.0/ramp_climb/firl/seed0/run.json",
        ]
    log = (out / "study.log").read_text()
    assert "== study_alpha0.5.log\nstage all algo.alpha=0.5" in log
    assert "== study_alpha1.0.log\nstage all algo.alpha=1.0" in log


def test_train_call_refuses_a_malformed_sweep(tmp_path):
    env = {"PATH": "/usr/bin:/bin", "OUT": str(tmp_path)}
    for bad in ("algo.alpha", "=0.5", "algo.alpha=0.5=1"):
        done = subprocess.run(
            ["bash", str(TRAIN_CALL), "ramp_climb", "firl", "60", "--sweep", bad],
            capture_output=True,
            text=True,
            cwd=tmp_path,
            env=env,
        )
        assert done.returncode == 2
        assert done.stderr.strip() == f"--sweep wants KEY=V1,V2,... (e.g. algo.alpha=0.5,1.0), got '{bad}'"
    assert list(tmp_path.iterdir()) == []  # nothing written
