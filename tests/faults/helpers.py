"""Functions the spawned worker processes of the fault cases import (a spawned child imports by name)."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path


def die_once(marker: str, out: str) -> None:
    """SIGKILL this worker process the first time (while ``marker`` is absent), succeed after."""
    if not Path(marker).exists():
        Path(marker).touch()
        os.kill(os.getpid(), signal.SIGKILL)
    Path(out).write_text("done")


def always_die() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def fail(message: str) -> None:
    raise RuntimeError(message)


def ok(out: str) -> None:
    Path(out).write_text("done")


def late_writer(path: str, delay: float, disarm: bool, parent: int) -> None:
    """A child tied to its parent by :func:`child_setup`; with ``disarm`` the death signal is switched off so
    that only the parent-pid poll can end it. Writes ``path`` after ``delay`` seconds if still alive."""
    import ctypes

    from topobench.harness.running.lifecycle import child_setup

    child_setup(parent, poll=0.2)
    if disarm:
        ctypes.CDLL(None).prctl(1, 0, 0, 0, 0)
    Path(path + ".ready").touch()
    time.sleep(delay)
    Path(path).write_text("the child outlived its parent")


def noop() -> None:
    return None
