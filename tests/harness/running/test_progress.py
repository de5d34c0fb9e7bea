"""Progress output: live bars with rate and ETA on a terminal (a real pty), the plain lines when piped."""

import io
import re
import sys
import textwrap

import pytest

from tests.conftest import run_bench, run_on_pty
from topobench.harness.running.progress import ProgressPrinter, current, is_live, set_current

TINY = ["--set", "dataset.route_fraction=0.12"]
SCRIPT = textwrap.dedent("""
    import time
    from topobench.harness.running.progress import ProgressPrinter
    p = ProgressPrinter()
    print("live", p.tty, flush=True)
    p.grid_start(4, skipped=1)
    for i in range(1, 11):
        p("rendering world", i, 10)
        time.sleep(0.12)
    p.run_done("ok", "[2/4] run-a: AUC 0.5")
    p.step("shared stage: maps", 1, 2, "plain map line")
    p.step("shared stage: maps", 2, 2, "plain map line")
    p.run_done("failed", "  FAILED run-b: boom")
    p.close()
""")


def _lines(text: str) -> list[str]:
    """The lines that stay on the screen: each newline-terminated line's last carriage-return segment."""
    return [seg.split("\r")[-1] for seg in text.replace("\r\n", "\n").split("\n")]


def test_plain_lines_when_not_a_terminal():
    buf = io.StringIO()
    p = ProgressPrinter(buf)
    assert not p.tty and not is_live(buf)
    p.grid_start(3)
    for i in range(1, 51):
        p("descriptors d map1", i, 50)
    p.step("shared stage: maps", 1, 1, "  shared stage: map of ours ready (1/1, 0 s)")
    p.run_done("ok", "[1/3] a: AUC 0.5")
    p.run_done("failed", "  FAILED b: boom")
    p.run_done("skipped", "[3/3] c: resumed")
    p.close()
    # a stage prints at its start, every 20 s and at its end, never a bar or a carriage return
    assert buf.getvalue().splitlines() == ["  descriptors d map1: 1/50", "  descriptors d map1: 50/50",
                                           "  shared stage: map of ours ready (1/1, 0 s)",
                                           "[1/3] a: AUC 0.5", "  FAILED b: boom", "[3/3] c: resumed"]
    assert p.counts == {"ok": 1, "failed": 1, "skipped": 1}
    with pytest.raises(ValueError, match="unknown run outcome"):
        p.run_done("lost", "x")


def test_quiet_prints_nothing_and_a_sink_gets_the_lines():
    buf = io.StringIO()
    q = ProgressPrinter(buf, quiet=True, live=True)
    q("x", 1, 1)
    q.line("hello")
    q.run_done("ok", "r")
    assert buf.getvalue() == ""
    got = []
    s = ProgressPrinter(sink=got.append, live=True)   # a sink is never live
    s.step("maps", 1, 1, "map ready")
    assert not s.tty and got == ["map ready"]
    set_current(q)
    assert current() is q
    set_current(None)
    assert current() is not q


def test_live_bars_with_rate_and_eta_on_a_pty():
    rc, out = run_on_pty([sys.executable, "-c", SCRIPT])
    assert rc == 0, out
    assert "live True" in out
    # tqdm bars: percentage, count, elapsed<remaining (the ETA) and a rate, redrawn in place with \r
    assert re.search(r"rendering world:\s+\d+%\|.*\| \d+/10 \[\d\d:\d\d<\d\d:\d\d, +[\d.]+it/s\]", out), out
    assert re.search(r"runs:\s+\d+%\|.*\| [1-4]/4 \[\d\d:\d\d<.*run", out)
    assert "1 ok, 1 failed, 1 skipped" in out        # the grid bar counts every outcome
    kept = _lines(out)
    # the finished stage and every run outcome stay as lines of their own (the bars are redrawn below them)
    assert any(re.fullmatch(r"  rendering world: 10/10 in [\d.]+ s, [\d.]+/s", ln) for ln in kept), kept
    assert "[2/4] run-a: AUC 0.5" in kept and "  FAILED run-b: boom" in kept
    assert "plain map line" not in out                # on a terminal a shared-stage step is a bar, not a line


def test_bench_run_piped_is_plain_and_on_a_terminal_shows_the_grid_bar(tmp_path):
    out = tmp_path / "results"
    args = ["run", "--method", "vpr-ff3d", "--query", "night", "--seeds", "0", *TINY, "--out", out]
    proc = run_bench(*args, "--workers", "1", env={"CI": ""})
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "\r" not in proc.stderr and "\x1b[" not in proc.stderr     # piped: plain lines only
    assert "[1/1] vpr-ff3d / effnet-gem / opencv-sfm / synthetic-indoor:night / det" in proc.stderr
    assert re.search(r"^    AUC [\d.]+  e_p median", proc.stderr, re.M)
    assert "finished 1 run(s), 0 failed" in proc.stderr
    # on a terminal, the same grid through the scheduler (resumed: nothing recomputed) draws the runs bar
    rc, screen = run_on_pty([sys.executable, "-m", "topobench.cli", *map(str, args), "--workers", "2"])
    assert rc == 0, screen[-2000:]
    assert re.search(r"runs: 100%\|.*\| 1/1 .*0 ok, 0 failed, 1 skipped", screen), screen[-2000:]
    kept = _lines(screen)
    assert any("1 run(s) already finished" in ln for ln in kept)
    assert any(ln.startswith("| synthetic-indoor | vpr-ff3d") for ln in kept)   # the table follows the bars
    quiet = run_bench(*args, "--workers", "1", "--quiet")
    assert quiet.returncode == 0 and quiet.stderr == ""
