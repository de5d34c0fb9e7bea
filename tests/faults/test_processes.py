"""Groups 6, 7 and 9 of issue 20: shared-stage tasks retried like runs, children that die with their parent,
temporary directories removed on exit and on the next start, Ctrl-C as one line with exit 130, and --gpus auto
saying that it runs on the CPU."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import ROOT, run_bench
from tests.faults import helpers
from tests.faults.conftest import FAST_RUN, SMALL, no_traceback
from topobench.harness.running.scheduler import _Pool, run_shared_stage


def _pool(n: int = 2) -> _Pool:
    """The scheduler's pool, forked (the retry logic is the same; forking is much quicker than spawning)."""
    return _Pool(n, {"mp_context": mp.get_context("fork")})


def test_a_shared_stage_task_whose_worker_dies_is_retried(tmp_path):
    lines: list[str] = []
    tasks = [(helpers.die_once, (str(tmp_path / "marker"), str(tmp_path / "a")), "a")]
    tasks += [(helpers.ok, (str(tmp_path / f"b{i}"),), f"b{i}") for i in range(3)]
    pool = _pool()
    try:
        failed = run_shared_stage("descriptors", tasks, pool, 1, lines.append, time.perf_counter())
    finally:
        pool.close()
    assert failed == [] and (tmp_path / "a").read_text() == "done"
    assert all((tmp_path / f"b{i}").exists() for i in range(3))
    assert any("a worker process died; retrying" in ln for ln in lines)
    assert not any("failed" in ln for ln in lines)


def test_a_shared_stage_task_that_keeps_dying_fails_alone(tmp_path):
    lines: list[str] = []
    tasks = [(helpers.always_die, (), "doomed"), (helpers.fail, ("boom",), "raises"),
             (helpers.ok, (str(tmp_path / "fine"),), "fine")]
    pool = _pool()
    try:
        failed = run_shared_stage("map", tasks, pool, 1, lines.append, time.perf_counter())
    finally:
        pool.close()
    assert sorted(failed) == ["doomed", "raises"] and (tmp_path / "fine").exists()
    assert any("doomed failed: its worker process died 2 time(s)" in ln for ln in lines)
    assert sum("retrying shared stage map of doomed" in ln for ln in lines) == 1
    assert any("raises failed (RuntimeError: boom)" in ln for ln in lines)


PARENT = """
import multiprocessing as mp, os, sys, time
from tests.faults import helpers
if __name__ == "__main__":
    p = mp.get_context("spawn").Process(target=helpers.late_writer,
                                        args=(sys.argv[1], 4.0, sys.argv[2] == "1", os.getpid()))
    p.start()
    print(p.pid, flush=True)
    time.sleep(60)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:   # a zombie (reaped by init soon) counts as dead
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("mechanism", ["death-signal", "parent-poll"])
def test_children_die_with_their_parent(tmp_path, mechanism):
    out = tmp_path / "late.txt"
    parent = subprocess.Popen([sys.executable, "-c", PARENT, str(out), "1" if mechanism == "parent-poll" else "0"],
                              stdout=subprocess.PIPE, text=True, cwd=ROOT)
    child = int(parent.stdout.readline())
    ready = Path(str(out) + ".ready")
    deadline = time.monotonic() + 300
    while not ready.exists() and time.monotonic() < deadline:   # the child is set up (slow on a loaded machine)
        time.sleep(0.05)
    assert ready.exists()
    parent.kill()
    parent.wait()
    deadline = time.monotonic() + 3.5    # well before the child's 4 s are up
    while _alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(child)
    time.sleep(4.5)
    assert not out.exists()   # it never wrote anything after its parent died


def test_stale_world_staging_is_removed_and_a_live_one_kept(tmp_path):
    from topobench.datasets.synthetic.dataset import STALE_STAGING_S, sweep_stale_staging

    stale, live = tmp_path / ".tmp-world-dead", tmp_path / ".tmp-world-busy"
    for d in (stale, live):
        (d / "night").mkdir(parents=True)
        (d / "night" / "000000.png").write_bytes(b"x" * 100)
    old = time.time() - STALE_STAGING_S - 60
    for p in (stale, stale / "night"):
        os.utime(p, (old, old))
    assert sweep_stale_staging(tmp_path) == [stale]
    assert not stale.exists() and live.exists()


def test_stale_temporary_result_directories_are_removed(tmp_path):
    from topobench.harness.running.lifecycle import STALE_S, sweep_leftovers

    stale, fresh = tmp_path / ".tmp-ours_x-abc", tmp_path / ".tmp-ours_y-def"
    stale.mkdir()
    fresh.mkdir()
    (tmp_path / "ours_z").mkdir()
    old = time.time() - STALE_S - 60
    os.utime(stale, (old, old))
    assert stale in sweep_leftovers(tmp_path)
    assert not stale.exists() and fresh.exists() and (tmp_path / "ours_z").exists()


def _interrupt_when(args, needle: str, tmp_path, env=None, timeout: float = 240, after: float = 0.5):
    """Start ``bench`` in its own session (as a terminal would have it), press Ctrl-C (SIGINT to the whole
    process group) once ``needle`` appears on stderr; returns (exit code, stderr)."""
    err = tmp_path / "stderr.txt"
    with open(err, "w") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "topobench.cli", *map(str, args)], stdout=fh,
                                stderr=fh, start_new_session=True, env={**os.environ, **(env or {})})
    deadline = time.monotonic() + timeout
    while needle not in err.read_text() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    assert proc.poll() is None, err.read_text()[-3000:]
    time.sleep(after)
    assert proc.poll() is None, "bench ended before the Ctrl-C: " + err.read_text()[-3000:]
    os.killpg(proc.pid, signal.SIGINT)
    rc = proc.wait(120)
    survivors: list[str] = []
    deadline = time.monotonic() + 20   # nothing of the group survives (a loaded machine takes a moment)
    while time.monotonic() < deadline:
        survivors = []
        for d in Path("/proc").iterdir():
            try:
                if d.name.isdigit() and os.getpgid(int(d.name)) == proc.pid and _alive(int(d.name)):
                    survivors.append((d / "cmdline").read_text().replace("\0", " ")[:200])
            except OSError:
                continue
        if not survivors:
            break
        time.sleep(0.2)
    return rc, err.read_text(), survivors


@pytest.mark.parametrize("stage", ["world-generation", "shared-stages"])
def test_ctrl_c_is_one_line_exit_130_and_no_traceback(world, tmp_path, stage):
    if stage == "world-generation":   # a world not generated yet, in a private root
        # the whole route (~2,500 frames, ~4 s of rendering here) so that the Ctrl-C lands inside the rendering:
        # a world of SMALL's 355 frames rendered, and the run finished, before the Ctrl-C on a quick machine
        args = ["run", "--method", "vpr-ff3d", "--query", "night", "--seeds", "0", *SMALL,
                "--set", "dataset.route_fraction=1.0", "--set", "dataset.seed=7",
                "--set", f"dataset.root={tmp_path / 'w'}", "--out", tmp_path / "r"]
        needle, done = "rendering synthetic-indoor", "bench run:"
    else:                             # the shared stages of two workers, in a fresh cache
        import shutil

        (tmp_path / "w").mkdir()
        shutil.copytree(world, tmp_path / "w" / world.name)
        args = ["run", "--method", "vpr-ff3d,ours", "--query", "night", "--seeds", "0", *SMALL, "--workers", "2",
                "--set", f"dataset.root={tmp_path / 'w'}", "--cache-dir", tmp_path / "c", "--out", tmp_path / "r"]
        needle, done = "shared stage", "shared stages (descriptor state, descriptors, maps) ready"
    rc, err, survivors = _interrupt_when(args, needle, tmp_path, after=0.2)
    assert rc == 130, err[-3000:]
    assert done not in err, f"the Ctrl-C came after the {stage} stage: {err[-3000:]}"
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err[-3000:]
    assert [ln for ln in err.splitlines() if ln.startswith("bench:")] == ["bench: interrupted"]
    assert survivors == []
    assert not list((tmp_path / "w").glob(".tmp-world-*"))   # staging removed on the way out


def test_gpus_auto_without_a_gpu_says_it_runs_on_the_cpu(baseline, tmp_path):
    torch = pytest.importorskip("torch")
    if torch.cuda.device_count():
        pytest.skip("this machine has a GPU")
    proc = run_bench(*FAST_RUN, "--gpus", "auto", "--out", tmp_path / "r")
    assert proc.returncode == 0, proc.stderr[-2000:]
    no_traceback(proc)
    assert "--gpus auto: no CUDA device found; running on the CPU" in proc.stderr
