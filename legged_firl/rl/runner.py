"""rsl-rl's OnPolicyRunner with safe checkpoints: atomic writes, ``weights_only`` loads, resume without gaps.

rsl-rl's own ``load`` unpickles with ``weights_only=False``, which runs any code a crafted file
carries; ours only accepts tensors, numbers, strings and plain containers. Its ``save`` writes in
place, so a kill mid-write leaves a truncated file; ours writes a temporary file and renames it.

What "resume without gaps" means after a ``kill -9``: a checkpoint ``model_K.pt`` (``iter`` = K,
the last finished iteration) is only written after the tensorboard events of iterations ``<= K``
are flushed, and a resumed run continues at ``K + 1`` and writes a tensorboard ``SessionLog.START``
marker at step ``K + 1``. Events a killed run flushed for iterations after its last checkpoint
are therefore superseded: TensorBoard (and ``EventAccumulator``) hides them, and the merged
scalars show each iteration once, from the run that produced the kept checkpoint chain.
"""

from __future__ import annotations

import os
import pickle
import re
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from rsl_rl.runners import OnPolicyRunner

from legged_firl.atomic import atomic_torch_save
from legged_firl.errors import InputError
from legged_firl.rl.logger import FirlLogger
from legged_firl.rl.rollout_graph import RolloutGraph

CHECKPOINT_FORMAT = "legged_firl/1"


def safe_torch_load(path: str | os.PathLike, map_location: str | None = None) -> dict[str, Any]:
    """Load a checkpoint with ``weights_only=True``; any failure becomes one clear ``InputError``."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"checkpoint {str(path)!r} does not exist")
    try:
        with warnings.catch_warnings():
            # torch warns (a second stderr line) about pickle protocols it did not write itself.
            warnings.simplefilter("ignore", UserWarning)
            loaded = torch.load(path, weights_only=True, map_location=map_location)
    except pickle.UnpicklingError as err:
        text = re.sub(r"\x1b\[[0-9;]*m", "", str(err))
        found = re.search(r"Unsupported global: GLOBAL ([\w.]+)", text)
        if found:
            raise InputError(
                f"checkpoint {str(path)!r} refused: loading it would call {found.group(1)}; only tensors, numbers,"
                " strings and plain containers are accepted"
            ) from None
        detail = next((line.strip() for line in text.splitlines() if line.strip().startswith("Unsupported")), "")
        raise InputError(f"checkpoint {str(path)!r} is truncated or corrupt (not a pickle: {detail[:80]})") from None
    except Exception as err:  # noqa: BLE001 - garbage bytes fail deep inside the unpickler (IndexError, KeyError, ...)
        raise InputError(f"checkpoint {str(path)!r} is truncated or corrupt ({type(err).__name__})") from None
    if not isinstance(loaded, dict) or "actor_state_dict" not in loaded:
        raise InputError(f"checkpoint {str(path)!r} is not an rsl-rl/legged_firl checkpoint (no actor_state_dict)")
    return loaded


class FirlRunner(OnPolicyRunner):
    """OnPolicyRunner whose checkpoints are atomic, code-free and carry the run's metadata.

    ``run_info`` (a plain dict: task, algo, observation sizes, resolved configs) is stored in
    every checkpoint under ``infos`` so play.py can rebuild the env and refuse a mismatched one.
    A checkpoint also holds the env's full episode state (``env_state``: worlds, timers, goals,
    randomisation draws, histories, estimator buffers, curriculum rows, the env-step counter of the
    shaping anneal, its generator), the algorithm's per-env rollout state and the random streams,
    so on the CPU a run resumed from ``model_K.pt`` gives bit for bit the weights of a run that
    never stopped. With another world count or device type the env state cannot be continued: the
    resumed worlds start fresh (curriculum rows tiled or cut) and :attr:`resume_notes` says so.
    """

    run_info: dict[str, Any]
    clock: Callable[[], float] = staticmethod(time.monotonic)
    """Seconds on a monotonic clock, what :attr:`time_limit_s` is measured with (a test injects its own)."""

    def __init__(self, env, train_cfg: dict, log_dir: str | None = None, device: str = "cpu", run_info=None) -> None:
        """Construct like OnPolicyRunner; ``run_info`` is written into every checkpoint."""
        super().__init__(env, train_cfg, log_dir=log_dir, device=device)
        self.run_info = dict(run_info or {})
        self.stop_requested = False
        """Set (e.g. by a SIGINT handler) to stop at the end of the current iteration."""
        self.time_limit_s: float | None = None
        """Wall-clock budget of :meth:`learn` (s): the first iteration that ends past it is the last."""
        self._learn_started = self.clock()
        self.last_finished_iteration: int | None = None
        """Index of the last iteration whose update and logging finished in this process."""
        self.rollout_graph: RolloutGraph | None = None
        """Set by :meth:`enable_rollout_graph`: the rollouts are collected through it."""
        self.resume_notes: list[str] = []
        """What :meth:`load` could not continue exactly (empty: the run continues bit for bit)."""
        # rsl-rl builds its own Logger in OnPolicyRunner.__init__ (no factory to pass); ours takes its place
        # before anything was logged, built from the same arguments.
        self.logger = FirlLogger(
            log_dir=log_dir,
            cfg=self.cfg,
            env_cfg=self.env.cfg,
            num_envs=self.env.num_envs,
            is_distributed=self.is_distributed,
            gpu_world_size=self.gpu_world_size,
            gpu_global_rank=self.gpu_global_rank,
            device=self.device,
            on_iteration_logged=self.iteration_logged,
        )

    def learn(self, num_learning_iterations: int, init_at_random_ep_len: bool = False) -> None:
        """rsl-rl's loop, plus: a restart marker for tensorboard on resume, a stop at an iteration
        boundary when :attr:`stop_requested` is set (raises :class:`TrainingStopped`), the progress
        line's clock started (``logger.progress_every``), and the event file closed at the end. Zero iterations train and save nothing (rsl-rl would save
        the untouched state under the next iteration's number, which a later resume would skip).
        """
        if num_learning_iterations <= 0:
            return
        start = self.current_learning_iteration
        if hasattr(self.alg, "plan_iterations"):
            self.alg.plan_iterations(start + num_learning_iterations)  # the KL anneal is a fraction of the run
        self.logger.restart_step = start if start > 0 else None
        self._learn_started = self.clock()
        self.logger.start_progress()
        try:
            if self.rollout_graph is None:
                super().learn(num_learning_iterations, init_at_random_ep_len)
            else:
                self._learn_with_rollout_graph(num_learning_iterations, init_at_random_ep_len)
        finally:
            self.close_writer()

    def enable_rollout_graph(self, emulate: bool = False) -> None:
        """Collect every rollout through a :class:`~legged_firl.rl.rollout_graph.RolloutGraph` (CUDA; ``emulate``:
        eagerly under its rules, on any device)."""
        self.rollout_graph = RolloutGraph(
            self.env, self.alg, self.logger, self.cfg["num_steps_per_env"], emulate=emulate
        )

    def _learn_with_rollout_graph(self, num_learning_iterations: int, init_at_random_ep_len: bool) -> None:
        """rsl-rl 5.5.1's ``OnPolicyRunner.learn``, statement for statement, with the rollout loop collected by
        :attr:`rollout_graph` (no per-step NaN check: the env resets and counts non-finite worlds)."""
        assert self.rollout_graph is not None
        if init_at_random_ep_len:
            self.env.episode_length_buf = torch.randint_like(
                self.env.episode_length_buf, high=int(self.env.max_episode_length)
            )
        obs = self.env.get_observations().to(self.device)
        self.alg.train_mode()
        if self.is_distributed:
            print(f"Synchronizing parameters for rank {self.gpu_global_rank}...")
            self.alg.broadcast_parameters()
        self.logger.init_logging_writer()
        start_it = self.current_learning_iteration
        total_it = start_it + num_learning_iterations
        for it in range(start_it, total_it):
            start = time.time()
            obs = self.rollout_graph.collect(obs)
            stop = time.time()
            collect_time = stop - start
            start = stop
            with torch.inference_mode():
                self.alg.compute_returns(obs)
            loss_dict = self.alg.update()
            stop = time.time()
            learn_time = stop - start
            self.current_learning_iteration = it
            self.logger.log(
                it=it,
                start_it=start_it,
                total_it=total_it,
                collect_time=collect_time,
                learn_time=learn_time,
                loss_dict=loss_dict,
                learning_rate=self.alg.learning_rate,
                action_std=self.alg.get_policy().output_std,
                rnd_weight=None,
            )
            if self.logger.writer is not None and it % self.cfg["save_interval"] == 0:
                self.save(os.path.join(self.logger.log_dir, f"model_{it}.pt"))  # type: ignore[arg-type]
        if self.logger.writer is not None:
            self.save(os.path.join(self.logger.log_dir, f"model_{self.current_learning_iteration}.pt"))  # type: ignore[arg-type]
            self.logger.stop_logging_writer()

    def iteration_logged(self, it: int) -> None:
        """Called by the logger once iteration ``it`` is logged (before rsl-rl's periodic save): record it
        as finished, then stop here if :attr:`stop_requested` is set or :attr:`time_limit_s` ran out."""
        self.last_finished_iteration = int(it)
        if self.stop_requested:
            raise TrainingStopped(self.last_finished_iteration)
        if self.time_limit_s is not None and self._time_is_up():
            raise TrainingStopped(self.last_finished_iteration, reason="time_limit")

    def _time_is_up(self) -> bool:
        """Past :attr:`time_limit_s`? Under ``--distributed`` every rank stops if any rank's clock says
        so (one all-reduce per iteration), so no rank waits in a collective the others left."""
        up = self.clock() - self._learn_started >= self.time_limit_s
        if self.is_distributed:
            flag = torch.tensor(float(up), device=self.device)
            torch.distributed.all_reduce(flag, op=torch.distributed.ReduceOp.MAX)
            up = bool(flag.item())
        return up

    def flush_writer(self) -> None:
        """Write buffered tensorboard events to disk."""
        writer = self.logger.writer
        if writer is not None and hasattr(writer, "flush"):
            writer.flush()

    def close_writer(self) -> None:
        """Flush and close the tensorboard writer (rsl-rl only stops its own LogWriter classes)."""
        writer = self.logger.writer
        if writer is not None and hasattr(writer, "close"):
            writer.close()

    def save(self, path: str, infos: dict | None = None) -> None:
        """Write the checkpoint atomically (temporary file + rename), after flushing the events it covers."""
        self.flush_writer()
        saved = self.alg.save()
        saved["iter"] = self.current_learning_iteration
        saved["infos"] = {**self.run_info, **(infos or {}), "format": CHECKPOINT_FORMAT}
        if hasattr(self.env, "curriculum_state"):
            saved["curriculum"] = self.env.curriculum_state()
        if hasattr(self.env, "state_dict"):
            saved["env_state"] = self.env.state_dict()
        saved["rollout_state"] = self._rollout_state()
        saved["rng"] = self._rng_state()
        atomic_torch_save(saved, path)
        self.logger.save_model(path, self.current_learning_iteration)

    def load(
        self, path: str, load_cfg: dict | None = None, strict: bool = True, map_location: str | None = None
    ) -> dict:
        """Load with ``weights_only=True``; training resumes at the iteration after the saved one."""
        loaded = safe_torch_load(path, map_location=map_location or self.device)
        check_compatible(loaded, self.run_info, path)
        try:
            load_iteration = self.alg.load(loaded, load_cfg, strict)
        except (RuntimeError, KeyError) as err:
            detail = " ".join(line.strip() for line in str(err).splitlines()[:2])
            raise InputError(f"checkpoint {str(path)!r} does not fit this model ({detail[:240]})") from None
        if load_iteration:
            # rsl-rl saves the index of the last finished iteration; continuing from it again
            # would log and save that index twice.
            self.current_learning_iteration = int(loaded["iter"]) + 1
        if load_iteration:
            self._load_env_and_rollout_state(loaded)
        elif "curriculum" in loaded and hasattr(self.env, "load_curriculum_state"):
            self.env.load_curriculum_state(loaded["curriculum"])
        if load_iteration and "rng" in loaded:
            self._load_rng_state(loaded["rng"])
        return loaded.get("infos") or {}

    def _load_env_and_rollout_state(self, loaded: dict[str, Any]) -> None:
        """Continue the saved worlds and per-env rollout state where they fit; else fresh worlds with
        the saved curriculum rows, noted in :attr:`resume_notes`. Under ``--distributed`` only rank 0's
        state is saved, so every rank starts fresh worlds (as with the random streams)."""
        env_state = loaded.get("env_state")
        saved_envs = None if env_state is None else int(env_state["episode_length_buf"].shape[0])
        same_device = env_state is not None and env_state.get("device_type") == torch.device(self.env.device).type
        if env_state is not None and saved_envs == self.env.num_envs and same_device and not self.is_distributed:
            self.env.load_state_dict(env_state)
            self._load_rollout_state(loaded.get("rollout_state") or {})
            return
        if env_state is None:
            self.resume_notes.append("the checkpoint has no env state: worlds start fresh")
        elif self.is_distributed:
            self.resume_notes.append("--distributed: worlds start fresh on every rank")
        elif saved_envs != self.env.num_envs:
            self.resume_notes.append(f"num_envs {saved_envs} -> {self.env.num_envs}: worlds start fresh")
        else:
            self.resume_notes.append("another device type: worlds start fresh")
        if "curriculum" in loaded and hasattr(self.env, "load_curriculum_state"):
            self.env.load_curriculum_state(loaded["curriculum"])

    def _rollout_state(self) -> dict[str, torch.Tensor]:
        """What the algorithm and logger carry over between iterations: the α-conditioned policy's
        current α per env, the running episode cost, reward and length, and the console's step total."""
        alg, lg = self.alg, self.logger
        state = {
            "cur_reward_sum": lg.cur_reward_sum.clone(),
            "cur_episode_length": lg.cur_episode_length.clone(),
            "tot_timesteps": torch.tensor(lg.tot_timesteps),
        }
        if getattr(alg, "risk_alpha", None) is not None:
            state["risk_alpha"] = alg.risk_alpha.clone()
        if isinstance(getattr(alg, "_episode_cost", None), torch.Tensor):
            state["episode_cost"] = alg._episode_cost.clone()
        if getattr(alg, "_budget", None) is not None:  # FiRL-AC's episode-CVaR budget per env
            state["cvar_budget"] = alg._budget.budget.clone()
            state["cvar_budget_fresh"] = alg._budget.fresh.clone()
        return state

    def _load_rollout_state(self, state: dict[str, torch.Tensor]) -> None:
        """Restore :meth:`_rollout_state` in place (the tensors keep their identity)."""
        if "tot_timesteps" in state:
            self.logger.tot_timesteps = int(state["tot_timesteps"])
        targets = {
            "cur_reward_sum": self.logger.cur_reward_sum,
            "cur_episode_length": self.logger.cur_episode_length,
            "risk_alpha": getattr(self.alg, "risk_alpha", None),
            "episode_cost": getattr(self.alg, "_episode_cost", None),
            "cvar_budget": getattr(getattr(self.alg, "_budget", None), "budget", None),
            "cvar_budget_fresh": getattr(getattr(self.alg, "_budget", None), "fresh", None),
        }
        for name, value in state.items():
            target = targets.get(name)
            if isinstance(target, torch.Tensor) and target.shape == value.shape:
                target.copy_(value)

    def _rng_state(self) -> dict[str, torch.Tensor]:
        """Random-number state a resumed run continues from: torch's (policy sampling, mini-batch
        order) on the CPU and the training device, and the env's own generator (randomisation,
        resets, noise). Without it a resumed run would replay the draws of iteration 0."""
        state = {"torch_cpu": torch.get_rng_state()}
        if str(self.device).startswith("cuda"):
            state["torch_cuda"] = torch.cuda.get_rng_state(self.device)
        generator = getattr(self.env, "generator", None)
        if isinstance(generator, torch.Generator):
            state["env"] = generator.get_state()
        return state

    def _load_rng_state(self, state: dict[str, torch.Tensor]) -> None:
        """Continue the saved random streams. Under ``--distributed`` only rank 0's state is saved, so
        every rank keeps its own seed + rank stream instead (restoring rank 0's on all would make the
        ranks draw the same numbers)."""
        if self.is_distributed:
            return
        torch.set_rng_state(state["torch_cpu"].cpu())
        if "torch_cuda" in state and str(self.device).startswith("cuda"):
            torch.cuda.set_rng_state(state["torch_cuda"].cpu(), self.device)
        generator = getattr(self.env, "generator", None)
        if "env" in state and isinstance(generator, torch.Generator):
            if state["env"].numel() == generator.get_state().numel():
                generator.set_state(state["env"].cpu())
            else:  # a CUDA generator's state on the CPU or back: another stream, not one to continue
                self.resume_notes.append("the env's random stream was saved on another device type: it starts anew")


class TrainingStopped(KeyboardInterrupt):
    """Training stopped at an iteration boundary: :attr:`FirlRunner.stop_requested` was set
    (``reason="interrupt"``) or :attr:`FirlRunner.time_limit_s` ran out (``reason="time_limit"``)."""

    def __init__(self, iteration: int, reason: str = "interrupt") -> None:
        super().__init__(f"stopped after iteration {iteration} ({reason})")
        self.iteration = iteration
        """The last finished iteration (the one a checkpoint should be saved for)."""
        self.reason = reason
        self.checkpoint: str | None = None
        """Where the caller saved it, if it did."""


def check_compatible(loaded: dict[str, Any], run_info: dict[str, Any], path: str | os.PathLike) -> None:
    """Refuse a checkpoint made for another task, algorithm or observation size."""
    infos = loaded.get("infos") or {}
    for key in ("task", "algo", "obs_dims", "num_actions"):
        if key in run_info and key in infos and infos[key] != run_info[key]:
            raise InputError(
                f"checkpoint {str(path)!r} was made for {key}={infos[key]!r}, this run has {key}={run_info[key]!r}"
            )
