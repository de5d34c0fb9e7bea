import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True, scope="session")
def _session_cache(tmp_path_factory):
    """The session's cache for module- and session-scoped fixtures too (they run before any function-scoped
    fixture: without this, their ``bench`` subprocesses used ~/.cache/topobench, whose older entries made a
    fixture's results differ from a test's in the last bits)."""
    os.environ["TOPOBENCH_CACHE"] = str(tmp_path_factory.getbasetemp() / "cache")
    yield


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Every test gets the shared session cache unless it sets its own (keeps the user's cache clean)."""
    base = str(tmp_path_factory.getbasetemp())
    if not os.environ.get("TOPOBENCH_CACHE", "").startswith(base):
        monkeypatch.setenv("TOPOBENCH_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


def run_bench(*args, env=None, cwd=None, timeout=600):
    """Run the real ``bench`` console entry (as a subprocess) and return the CompletedProcess."""
    e = dict(os.environ)
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "topobench.cli", *map(str, args)], capture_output=True,
                          text=True, env=e, cwd=cwd, timeout=timeout)


def run_on_pty(argv, env=None, cols=100, rows=30, timeout=600):
    """Run ``argv`` with stdin, stdout and stderr on a pseudo-terminal of ``cols`` × ``rows`` (no ``CI``,
    ``COLUMNS`` or ``LINES`` variable: the terminal's own size counts); returns (exit code, decoded output)."""
    import fcntl
    import pty
    import struct
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
    e = {k: v for k, v in os.environ.items() if k not in ("CI", "COLUMNS", "LINES")}
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    e.update({"TERM": "xterm-256color", "PYTHONPATH": path, **(env or {})})
    proc = subprocess.Popen(argv, stdin=slave, stdout=slave, stderr=slave, env=e, close_fds=True, cwd=ROOT)
    os.close(slave)
    out = b""
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:   # EIO: the child closed the terminal
            break
        if not chunk:
            break
        out += chunk
    os.close(master)
    return proc.wait(timeout=timeout), out.decode("utf-8", "replace")
