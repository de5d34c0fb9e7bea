"""Issue 29, smaller items: --set values of the wrong JSON type for path keys (exit 2, one line; 50k nested
brackets no RecursionError), a dangling-symlink --out refused before any work, a read-only cache folder refused up
front, and SIGTERM / SIGHUP ending bench as Ctrl-C does (one line, staging removed, exit 143 / 129)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.faults.conftest import FAST_RUN, SMALL, one_line_error


@pytest.mark.parametrize("value", ["[1,2]", '{"a": 1}', "true", "[" * 50_000, "[" * 50_000 + "]" * 50_000])
@pytest.mark.parametrize("key", ["descriptor.weights", "dataset.root"])
def test_a_path_key_of_the_wrong_json_type_is_one_line(bench, key, value):
    proc = bench("run", "--method", "vpr-ff3d", "--query", "night", "--seeds", "0", "--set", f"{key}={value}",
                 "--show-config")
    line = one_line_error(proc, 2, key)
    assert "RecursionError" not in line and "TypeError" not in line and len(line) < 300


def test_a_path_key_keeps_a_numeric_name_as_text(bench):
    proc = bench("run", "--method", "vpr-ff3d", "--set", "descriptor.weights=123", "--show-config")
    assert proc.returncode == 0 and "descriptor.weights = '123'" in proc.stdout


def test_a_dangling_symlink_out_is_refused_before_any_work(bench, tmp_path):
    link = tmp_path / "results"
    link.symlink_to(tmp_path / "nowhere" / "results")
    proc = bench(*FAST_RUN, "--out", link)
    one_line_error(proc, 2, ("--out", "symbolic link", "does not exist"))
    assert not (tmp_path / "cache").exists() and not (tmp_path / "nowhere").exists()


def test_a_read_only_cache_folder_is_refused_up_front(bench, tmp_path, monkeypatch):
    ro = tmp_path / "cache" / "ff3d"
    ro.mkdir(parents=True)
    ro.chmod(0o555)
    if os.geteuid() == 0:   # root writes anyway: let os.access say what it says for any other user
        real = os.access
        monkeypatch.setattr(os, "access", lambda p, m, **kw: False if Path(p) == ro and m & os.W_OK else
                            real(p, m, **kw))
    try:
        proc = bench(*FAST_RUN, "--out", tmp_path / "out")
    finally:
        ro.chmod(0o755)
    one_line_error(proc, 2, ("read-only", str(ro), "--no-cache"))
    assert not (tmp_path / "out").exists() and sorted(p.name for p in (tmp_path / "cache").iterdir()) == ["ff3d"]


@pytest.mark.parametrize(("sig", "code", "times"), [(signal.SIGTERM, 143, 1), (signal.SIGHUP, 129, 1),
                                                   (signal.SIGTERM, 143, 2)])
def test_sigterm_and_sighup_end_bench_like_ctrl_c(tmp_path, sig, code, times):
    """The signal goes to bench's own pid only (``kill PID``; a terminal's hang-up): its world-rendering children
    must end with it and the staging directory must go. A second SIGTERM right after the first (a supervisor
    that insists) does not cut the cleanup short with a traceback."""
    err = tmp_path / "stderr.txt"
    args = ["run", "--method", "vpr-ff3d", "--query", "night", "--seeds", "0", *SMALL,
            "--set", "dataset.route_fraction=1.0", "--set", "dataset.seed=11",
            "--set", f"dataset.root={tmp_path / 'w'}", "--out", tmp_path / "r"]
    with open(err, "w") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "topobench.cli", *map(str, args)], stdout=fh, stderr=fh,
                                start_new_session=True)
    deadline = time.monotonic() + 240
    while "rendering synthetic-indoor" not in err.read_text() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(0.3)
    assert proc.poll() is None, err.read_text()[-3000:]
    for _ in range(times):
        os.kill(proc.pid, sig)
        time.sleep(0.05)
    rc = proc.wait(120)
    text = err.read_text()
    assert rc == code, text[-3000:]
    assert "Traceback" not in text and "KeyboardInterrupt" not in text, text[-3000:]
    assert [ln for ln in text.splitlines() if ln.startswith("bench:")] == \
        [f"bench: interrupted ({signal.Signals(sig).name})"]
    time.sleep(1.0)
    assert not list((tmp_path / "w").glob(".tmp-world-*"))
    leftovers = []
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and os.getpgid(int(d.name)) == proc.pid:
                state = (d / "stat").read_text().split(") ")[-1][:1]
                if state != "Z":
                    leftovers.append(d.name)
        except OSError:
            continue
    assert leftovers == []
