"""Process lifecycle: worker processes die with their parent, Ctrl-C is one line in the parent and silence in
the children, and what a killed process left behind is removed by the next start.

- :func:`child_setup` runs first in every worker process (the scheduler's run processes and shared-stage
  pool, and — through :func:`install` — every process forked by ``bench``, e.g. the world renderer's pool):
  ``PR_SET_PDEATHSIG`` = SIGKILL on Linux (via ``prctl``), plus a thread polling the parent's pid where
  ``prctl`` is unavailable or the parent died before it took effect; SIGINT ends the child silently (the
  parent reports the interrupt once and stops the others).
- SIGTERM and SIGHUP end ``bench`` as Ctrl-C does (:func:`exit_status`: exit 143 and 129, Ctrl-C 130).
- :func:`sweep_leftovers` removes ``--no-cache`` map directories of dead processes, stale world staging
  directories and stale temporary result directories.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

__all__ = ["child_setup", "install", "interrupted", "exit_status", "sigint_blocked", "sweep_leftovers", "STALE_S"]

#: a temporary directory untouched this long belongs to a process that died (longer than any write of one)
STALE_S = 30 * 60
_PR_SET_PDEATHSIG = 1
_STATE: dict[str, object] = {"interrupted": False, "installed": False, "signal": None}
#: signals that end ``bench`` like Ctrl-C: one line, temporary directories removed (:func:`exit_status`)
_TERMINATING = tuple(getattr(signal, n) for n in ("SIGTERM", "SIGHUP") if hasattr(signal, n))


def _quiet_exit(signum, frame) -> None:  # noqa: ANN001 - a signal handler
    os._exit(128 + signum)


def _watch_parent(ppid: int, period: float) -> None:
    while True:
        time.sleep(period)
        if os.getppid() != ppid:
            os._exit(137)


def child_setup(parent_pid: int | None = None, poll: float = 1.0) -> None:
    """Tie this process's life to its parent's and make SIGINT quiet (call it first in a worker). A child
    started inside :func:`sigint_blocked` has SIGINT blocked until here, so a Ctrl-C while it was starting
    up ends it quietly now instead of as a traceback of its interpreter's start-up."""
    ppid = parent_pid if parent_pid is not None else os.getppid()
    signal.signal(signal.SIGINT, _quiet_exit)
    for sig in _TERMINATING:   # a forked child must not inherit the parent's handler (pools end workers by SIGTERM)
        signal.signal(sig, signal.SIG_DFL)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != ppid:  # the parent died before the death signal was armed
        os._exit(137)
    threading.Thread(target=_watch_parent, args=(ppid, poll), daemon=True, name="topobench-parent-watch").start()


@contextlib.contextmanager
def sigint_blocked() -> Iterator[None]:
    """Block SIGINT in this thread while worker processes are started: they inherit the blocked signal
    (through ``exec`` too) until :func:`child_setup` unblocks it; here a Ctrl-C is only delayed to the end
    of the block."""
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _after_fork_in_child() -> None:
    try:
        child_setup()
    except Exception:  # noqa: BLE001 - never break a fork
        pass


def _on_sigint(signum, frame) -> None:  # noqa: ANN001 - a signal handler
    """Ctrl-C, SIGTERM or SIGHUP: unwind as KeyboardInterrupt (temporary directories are removed on the way). A
    signal sent to bench's pid alone (``kill PID``) is passed on to its worker processes as the SIGINT a Ctrl-C
    gives the whole group; a second signal within 5 s of the first is not raised again, so that it does not cut
    the cleanup short (a later one is: a cleanup that hangs can still be interrupted)."""
    now = time.monotonic()
    if _STATE["interrupted"] and now - float(_STATE.get("since") or 0.0) < 5.0:  # type: ignore[arg-type]
        return
    _STATE.update(interrupted=True, signal=signum, since=now)
    if signum != signal.SIGINT:
        import multiprocessing

        for child in multiprocessing.active_children():
            with contextlib.suppress(OSError):
                os.kill(child.pid, signal.SIGINT)
    raise KeyboardInterrupt


def install() -> None:
    """In ``bench``'s main process: remember an interrupt (so that a worker's death caused by the same Ctrl-C
    is reported as the interrupt) and set up every forked child with :func:`child_setup`."""
    if _STATE["installed"]:
        return
    _STATE["installed"] = True
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _on_sigint)
        for sig in _TERMINATING:   # SIGTERM and SIGHUP end bench as Ctrl-C does (not when ignored: nohup)
            if signal.getsignal(sig) is not signal.SIG_IGN:
                signal.signal(sig, _on_sigint)
    os.register_at_fork(after_in_child=_after_fork_in_child)
    previous = threading.excepthook

    def excepthook(args) -> None:  # noqa: ANN001
        # after Ctrl-C, a pool's manager thread may trip over its workers' deaths (a CPython quirk): say nothing
        if not interrupted():
            previous(args)

    threading.excepthook = excepthook


def exit_status() -> tuple[int, str]:
    """The exit code and line of an interrupt: 130 for Ctrl-C, 128 + N for another signal N (SIGTERM 143,
    SIGHUP 129), as a shell reports a process that signal ended.

    ``bench`` calls it when it ends after an interrupt, its cleanup done; from then on SIGTERM and SIGHUP are
    ignored. Otherwise a supervisor's second signal could arrive during the interpreter's finalisation, which
    restores the default handlers, and end ``bench`` by the signal (status −15) instead of its exit code."""
    if threading.current_thread() is threading.main_thread():
        for sig in _TERMINATING:
            with contextlib.suppress(OSError, ValueError):
                signal.signal(sig, signal.SIG_IGN)
    signum = int(_STATE.get("signal") or signal.SIGINT)
    if signum == signal.SIGINT:
        return 130, "bench: interrupted"
    return 128 + signum, f"bench: interrupted ({signal.Signals(signum).name})"


def interrupted() -> bool:
    """Whether this process received SIGINT (Ctrl-C)."""
    return bool(_STATE["interrupted"])


def sweep_leftovers(out_dir: Path | None = None, older_than: float = STALE_S) -> list[Path]:
    """Remove what killed processes left: ``--no-cache`` map directories whose process is gone, and stale
    ``.tmp-*`` result directories in ``out_dir``. Returns what was removed."""
    import shutil

    from topobench.harness.store.cache import sweep_nocache_dirs

    removed = sweep_nocache_dirs()
    if out_dir is not None and Path(out_dir).is_dir():
        now = time.time()
        for p in Path(out_dir).iterdir():
            try:
                if p.name.startswith(".tmp-") and p.is_dir() and now - p.stat().st_mtime > older_than:
                    shutil.rmtree(p, ignore_errors=True)
                    removed.append(p)
            except OSError:
                continue
    return removed
