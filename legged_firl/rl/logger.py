"""rsl-rl's Logger with episode statistics kept on the device and a hook at the end of every iteration.

rsl-rl's ``Logger.process_env_step`` moves the finished episodes' returns and lengths to Python
lists every env step: a host sync per step, which stalls a GPU rollout. :class:`FirlLogger` sums
them on the device instead and hands the iteration's means to rsl-rl's buffers once per iteration,
so its "Mean reward" / "Mean episode length" are the means over the episodes that finished in that
iteration (rsl-rl's: over the last 100 episodes).

rsl-rl's training loop has no per-iteration hook of its own; ``Logger.log`` runs exactly once per
finished iteration (after the update, before the periodic save), so that is where
:attr:`FirlLogger.on_iteration_logged` is called, and where the compact progress line is printed
(:func:`progress_line`; rsl-rl's own summary of some 40 lines an iteration only with ``full_summary``).
"""

from __future__ import annotations

import contextlib
import io
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import torch
from rsl_rl.utils.logger import Logger
from tensorboard.compat.proto.event_pb2 import Event, SessionLog


def format_duration(seconds: float) -> str:
    """``H:MM:SS`` of a non-negative duration, rounded down to the second."""
    whole = int(max(seconds, 0.0))
    return f"{whole // 3600}:{whole // 60 % 60:02d}:{whole % 60:02d}"


def progress_line(
    it: int,
    start_it: int,
    total_it: int,
    elapsed_s: float,
    mean_reward: float | None,
    success_rate: float | None,
    fall_rate: float | None,
) -> str:
    """One line on iteration ``it`` (0-based) of a session that runs ``start_it`` .. ``total_it - 1``,
    ``elapsed_s`` into it: iterations done, elapsed and estimated remaining time (the session's mean
    iteration time so far times the iterations left), mean episode reward of the iteration, and the
    success and fall rates over about the last 100 episodes (None: not known yet, or not logged by the env)."""
    done = it + 1 - start_it
    left = total_it - it - 1
    remaining_s = elapsed_s / max(done, 1) * left
    reward = "n/a" if mean_reward is None else f"{mean_reward:.2f}"
    rates = "n/a" if success_rate is None else f"{100.0 * success_rate:.1f}%"
    falls = "" if fall_rate is None else f", falls {100.0 * fall_rate:.1f}%"
    return (
        f"iteration {it + 1}/{total_it}  elapsed {format_duration(elapsed_s)}  remaining ~{format_duration(remaining_s)}"
        f"  mean reward {reward}  success {rates}{falls} (last ~100 episodes)"
    )


class FirlLogger(Logger):
    """rsl-rl's Logger, constructed with the same keyword arguments plus ``on_iteration_logged``."""

    clock: Callable[[], float] = staticmethod(time.monotonic)
    """Seconds on a monotonic clock for the progress line's times (a test injects its own); read once when
    learning starts (:meth:`start_progress`) and once per printed line."""

    def __init__(self, *, on_iteration_logged: Callable[[int], None], **logger_kwargs: Any) -> None:
        """``logger_kwargs`` are rsl-rl ``Logger``'s; ``on_iteration_logged(it)`` runs after each iteration's log."""
        super().__init__(**logger_kwargs)
        self.on_iteration_logged = on_iteration_logged
        """Called with the iteration index once that iteration is logged; it may raise to stop training."""
        self.restart_step: int | None = None
        """Where a resumed run starts: the next log first writes a tensorboard restart marker at this step."""
        self.rewbuffer: deque[float] = deque(maxlen=1)
        self.lenbuffer: deque[float] = deque(maxlen=1)
        self._episodes_done = torch.zeros((), device=self.device)
        self._episodes_reward = torch.zeros((), device=self.device)
        self._episodes_length = torch.zeros((), device=self.device)
        self.progress_every: int | None = None
        """Print :func:`progress_line` after every this many iterations, and after a session's first and last
        (None: never)."""
        self.full_summary = True
        """Print rsl-rl's per-iteration summary (False: it is dropped; tensorboard still gets every figure)."""
        self._progress_started = 0.0

    def start_progress(self) -> None:
        """Mark the start of a learning session: the progress line's elapsed time counts from here."""
        self._progress_started = self.clock()

    def process_env_step(
        self, rewards: torch.Tensor, dones: torch.Tensor, extras: dict, intrinsic_rewards: torch.Tensor | None = None
    ) -> None:
        """Add one env step to the running episode sums, without leaving the device."""
        if self.writer is None:
            return
        if intrinsic_rewards is not None:  # RND bookkeeping: leave it to rsl-rl
            super().process_env_step(rewards, dones, extras, intrinsic_rewards)
            return
        self.record_extras(extras)
        self.add_step(rewards, dones)

    def record_extras(self, extras: dict) -> None:
        """Keep the env's episode log of this step (``extras["episode"]``, else ``extras["log"]``) for the next log."""
        if self.writer is None:
            return
        if "episode" in extras:
            self.ep_extras.append(extras["episode"])
        elif "log" in extras:
            self.ep_extras.append(extras["log"])

    def add_step(self, rewards: torch.Tensor, dones: torch.Tensor) -> None:
        """Add one step's rewards to the running episode sums, and the episodes it ended to the totals (in place)."""
        if self.writer is None:
            return
        self.cur_reward_sum += rewards
        self.cur_episode_length += 1
        done = (dones > 0).float()  # [N]
        self._episodes_done += done.sum()
        self._episodes_reward += (self.cur_reward_sum * done).sum()
        self._episodes_length += (self.cur_episode_length * done).sum()
        self.cur_reward_sum *= 1.0 - done
        self.cur_episode_length *= 1.0 - done

    def log(self, it: int, *args: Any, **kwargs: Any) -> None:  # type: ignore[override]
        """rsl-rl's log of iteration ``it`` (after this iteration's episode means and any restart
        marker), then :attr:`on_iteration_logged`."""
        self._flush_episode_stats()
        self._write_restart_marker()
        line = self._progress(it, kwargs.get("start_it", 0), kwargs.get("total_it", it + 1))
        if self.full_summary:
            super().log(it, *args, **kwargs)
        else:
            with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl prints its summary unconditionally
                super().log(it, *args, **kwargs)
        if line is not None:
            print(line, flush=True)
        self.on_iteration_logged(it)

    def _progress(self, it: int, start_it: int, total_it: int) -> str | None:
        """This iteration's :func:`progress_line`, or None where none is due (read before rsl-rl's log
        clears the iteration's episode figures)."""
        every = self.progress_every
        if self.writer is None or every is None:
            return None
        if not ((it + 1 - start_it) % every == 0 or it == start_it or it == total_it - 1):
            return None
        reward = self.rewbuffer[-1] if self.rewbuffer else None
        latest = self.ep_extras[-1] if self.ep_extras else {}
        success, fall = latest.get("Episode/success_rate"), latest.get("Episode/fall_rate")
        return progress_line(
            it,
            start_it,
            total_it,
            self.clock() - self._progress_started,
            reward,
            None if success is None else float(success),
            None if fall is None else float(fall),
        )

    def _flush_episode_stats(self) -> None:
        count = float(self._episodes_done)  # the iteration's one host sync
        if count > 0:
            self.rewbuffer.append(float(self._episodes_reward) / count)
            self.lenbuffer.append(float(self._episodes_length) / count)
        self._episodes_done.zero_()
        self._episodes_reward.zero_()
        self._episodes_length.zero_()

    def _write_restart_marker(self) -> None:
        file_writer = getattr(self.writer, "file_writer", None)
        if self.restart_step is not None and file_writer is not None:
            # What SummaryWriter(purge_step=) writes: readers drop earlier events with step >= this.
            file_writer.add_event(Event(step=self.restart_step, session_log=SessionLog(status=SessionLog.START)))
            self.restart_step = None
