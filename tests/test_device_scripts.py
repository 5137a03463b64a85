"""The device-side helpers in scripts/device/: the wheel re-split and the training call's checks."""

from __future__ import annotations

import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPLIT = ROOT / "scripts" / "device" / "split_wheels.sh"
TRAIN_CALL = ROOT / "scripts" / "device" / "train_call.sh"
MB = 1_000_000


def _git(repo: Path, *args: str) -> None:
    subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True)


def _repo_with_bundle(tmp_path: Path) -> tuple[Path, bytes]:
    """A git repo with gpu-wheels.sh's layout: three parts in .gpu1..3 and unpack.sh in .gpu3."""
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    (repo / ".gitignore").write_text("/.gpu*/\n")
    (repo / "tracked.txt").write_bytes(b"t" * 1000)
    _git(repo, "add", ".")
    _git(repo, "-c", "user.email=ci@example.com", "-c", "user.name=ci", "commit", "-qm", "init")
    parts = [bytes([65 + k]) * (20 * MB) for k in range(3)]
    for k, part in enumerate(parts):
        folder = repo / f".gpu{k + 1}"
        folder.mkdir()
        (folder / f"part.{k}").write_bytes(part)
    (repo / ".gpu3" / "unpack.sh").write_text("echo unpack\n")
    return repo, b"".join(parts)


def _split(repo: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(SPLIT), *args], cwd=repo, capture_output=True, text=True)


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
    tree = 1000 + len("/.gpu*/\n") + 40 * MB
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
