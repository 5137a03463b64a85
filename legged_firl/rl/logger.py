"""rsl-rl's Logger with episode statistics kept on the device and a hook at the end of every iteration.

rsl-rl's ``Logger.process_env_step`` moves the finished episodes' returns and lengths to Python
lists every env step: a host sync per step, which stalls a GPU rollout. :class:`FirlLogger` sums
them on the device instead and hands the iteration's means to rsl-rl's buffers once per iteration,
so its "Mean reward" / "Mean episode length" are the means over the episodes that finished in that
iteration (rsl-rl's: over the last 100 episodes).

rsl-rl's training loop has no per-iteration hook of its own; ``Logger.log`` runs exactly once per
finished iteration (after the update, before the periodic save), so that is where
:attr:`FirlLogger.on_iteration_logged` is called.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import Any

import torch
from rsl_rl.utils.logger import Logger
from tensorboard.compat.proto.event_pb2 import Event, SessionLog


class FirlLogger(Logger):
    """rsl-rl's Logger, constructed with the same keyword arguments plus ``on_iteration_logged``."""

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

    def process_env_step(
        self, rewards: torch.Tensor, dones: torch.Tensor, extras: dict, intrinsic_rewards: torch.Tensor | None = None
    ) -> None:
        """Add one env step to the running episode sums, without leaving the device."""
        if self.writer is None:
            return
        if intrinsic_rewards is not None:  # RND bookkeeping: leave it to rsl-rl
            super().process_env_step(rewards, dones, extras, intrinsic_rewards)
            return
        if "episode" in extras:
            self.ep_extras.append(extras["episode"])
        elif "log" in extras:
            self.ep_extras.append(extras["log"])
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
        super().log(it, *args, **kwargs)
        self.on_iteration_logged(it)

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
