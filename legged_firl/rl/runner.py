"""rsl-rl's OnPolicyRunner with safe checkpoints: atomic writes, ``weights_only`` loads, resume without gaps.

rsl-rl's own ``load`` unpickles with ``weights_only=False``, which runs any code a crafted file
carries; ours only accepts tensors, numbers, strings and plain containers. Its ``save`` writes in
place, so a kill mid-write leaves a truncated file; ours writes a temporary file and renames it.
"""

from __future__ import annotations

import os
import pickle
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import torch
from rsl_rl.runners import OnPolicyRunner

from legged_firl.errors import InputError

CHECKPOINT_FORMAT = "legged_firl/1"


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> None:
    """``torch.save`` to a temporary file in the same folder, fsync, then rename over ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            torch.save(obj, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def safe_torch_load(path: str | os.PathLike, map_location: str | None = None) -> dict[str, Any]:
    """Load a checkpoint with ``weights_only=True``; any failure becomes one clear ``InputError``."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"checkpoint {str(path)!r} does not exist")
    try:
        loaded = torch.load(path, weights_only=True, map_location=map_location)
    except pickle.UnpicklingError as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else "unpickling refused"
        raise InputError(
            f"checkpoint {str(path)!r} refused: it holds objects other than tensors, numbers, strings and plain"
            f" containers ({first[:160]})"
        ) from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as err:
        raise InputError(f"checkpoint {str(path)!r} is truncated or corrupt ({type(err).__name__})") from None
    if not isinstance(loaded, dict) or "actor_state_dict" not in loaded:
        raise InputError(f"checkpoint {str(path)!r} is not an rsl-rl/legged_firl checkpoint (no actor_state_dict)")
    return loaded


class FirlRunner(OnPolicyRunner):
    """OnPolicyRunner whose checkpoints are atomic, code-free and carry the run's metadata.

    ``run_info`` (a plain dict: task, algo, observation sizes, resolved configs) is stored in
    every checkpoint under ``infos`` so play.py can rebuild the env and refuse a mismatched one.
    The env's curriculum rows are saved too, so a resumed run continues its curriculum.
    """

    run_info: dict[str, Any]

    def __init__(self, env, train_cfg: dict, log_dir: str | None = None, device: str = "cpu", run_info=None) -> None:
        """Construct like OnPolicyRunner; ``run_info`` is written into every checkpoint."""
        super().__init__(env, train_cfg, log_dir=log_dir, device=device)
        self.run_info = dict(run_info or {})

    def save(self, path: str, infos: dict | None = None) -> None:
        """Write the checkpoint atomically (temporary file + rename)."""
        saved = self.alg.save()
        saved["iter"] = self.current_learning_iteration
        saved["infos"] = {**self.run_info, **(infos or {}), "format": CHECKPOINT_FORMAT}
        if hasattr(self.env, "curriculum_state"):
            saved["curriculum"] = self.env.curriculum_state()
        atomic_torch_save(saved, path)
        self.logger.save_model(path, self.current_learning_iteration)

    def load(self, path: str, load_cfg: dict | None = None, strict: bool = True, map_location: str | None = None) -> dict:
        """Load with ``weights_only=True``; training resumes at the iteration after the saved one."""
        loaded = safe_torch_load(path, map_location=map_location or self.device)
        check_compatible(loaded, self.run_info, path)
        try:
            load_iteration = self.alg.load(loaded, load_cfg, strict)
        except (RuntimeError, KeyError) as err:
            raise InputError(f"checkpoint {str(path)!r} does not fit this model ({str(err).splitlines()[0][:160]})") from None
        if load_iteration:
            # rsl-rl saves the index of the last finished iteration; continuing from it again
            # would log and save that index twice.
            self.current_learning_iteration = int(loaded["iter"]) + 1
        if "curriculum" in loaded and hasattr(self.env, "load_curriculum_state"):
            self.env.load_curriculum_state(loaded["curriculum"])
        return loaded.get("infos") or {}


def check_compatible(loaded: dict[str, Any], run_info: dict[str, Any], path: str | os.PathLike) -> None:
    """Refuse a checkpoint made for another task, algorithm or observation size."""
    infos = loaded.get("infos") or {}
    for key in ("task", "algo", "obs_dims", "num_actions"):
        if key in run_info and key in infos and infos[key] != run_info[key]:
            raise InputError(
                f"checkpoint {str(path)!r} was made for {key}={infos[key]!r}, this run has {key}={run_info[key]!r}"
            )
