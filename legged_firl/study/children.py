"""Subprocesses of the sweep and study runners: logged, and ended with their parent on SIGTERM.

A ``kill`` (or ``timeout --foreground``) signals the runner only; without :func:`stop_children_on_sigterm`
its train.py / play.py children would go on training, unsupervised, with nothing to collect them.
The children get SIGINT, train.py's own stop: it finishes the iteration in hand and saves its
checkpoint, so a study cut off by a device call's time limit can go on from there. (Plain ``timeout``
and schedulers signal the whole process group: train.py then gets SIGTERM as well, which stops it the
same way and never escalates.)
"""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import threading
from collections.abc import Sequence
from pathlib import Path

_CHILDREN: set[subprocess.Popen] = set()
_LOCK = threading.Lock()
_STOPPING = threading.Event()
"""Set by the SIGTERM handler: from then on no child starts (a worker thread whose child just
stopped must not start the next run's child, which the exiting runner would leave orphaned)."""
STOPPED_CODE = 128 + signal.SIGTERM
"""What :func:`run_logged` returns for a child it did not start because the runner is stopping."""


def run_logged(argv: Sequence[str], log_path: Path) -> int:
    """Run ``argv`` with stdout and stderr into ``log_path`` (its first line: the command); its exit code."""
    with open(log_path, "w", encoding="utf-8") as log:
        log.write(shlex.join(argv) + "\n")
        log.flush()
        with _LOCK:  # the handler sets _STOPPING under this lock: a child either is in _CHILDREN or never starts
            if _STOPPING.is_set():
                return STOPPED_CODE
            child = subprocess.Popen(list(argv), stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
            _CHILDREN.add(child)
        try:
            return child.wait()
        finally:
            with _LOCK:
                _CHILDREN.discard(child)


STOP_WAIT_S: float = 30.0
"""How long a child may take to stop after SIGINT (train.py: the rest of one iteration and a
checkpoint) before it is killed."""


def _stop_children(signum: int, frame: object) -> None:  # noqa: ARG001
    """Stop every running child (SIGINT, then kill after :data:`STOP_WAIT_S`), then exit ``128 + signum``."""
    with _LOCK:
        _STOPPING.set()
        children = list(_CHILDREN)
    for child in children:
        child.send_signal(signal.SIGINT)
    for child in children:
        try:
            child.wait(timeout=STOP_WAIT_S)
        except subprocess.TimeoutExpired:
            child.kill()
    os._exit(128 + signum)


def stop_children_on_sigterm() -> None:
    """Install the SIGTERM handler (a no-op off the main thread, where signals cannot be handled)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _stop_children)
