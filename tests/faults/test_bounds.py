"""Issue 29, "bounded work": every size-like key has an upper bound checked before any work (exit 2, one line,
stated by --show-config; 2**63 is no OverflowError), weights paths that are not regular files are refused before
any read, and a hanging plugin call in a worker process ends as a failure that is retried and leaves no process."""

from __future__ import annotations

import os
import textwrap
import uuid
from pathlib import Path

import pytest

from tests.conftest import ROOT, run_bench
from tests.faults.conftest import SMALL, one_line_error
from topobench.harness.errors import UserError

BIG = 2**63


@pytest.mark.parametrize(("key", "value"), [
    ("filter.n_particles", 10**9), ("filter.n_particles", BIG), ("allom.places_max", 100_000),
    ("allom.em_max_iter", 10**9), ("allom.n_particles", BIG), ("references.k", 100_000),
    ("map.min_cluster_size", BIG), ("allom.pca_max_dim", BIG), ("dataset.seed", BIG), ("dataset.map_traversals", BIG)])
def test_a_size_beyond_its_bound_is_refused_up_front(bench, key, value):
    proc = bench("run", "--method", "ours,allom", "--query", "night", "--seeds", "0", "--set", f"{key}={value}",
                 "--show-config")
    one_line_error(proc, 2, (key, str(value), "expected an integer in ["))
    assert not Path("cache").exists()                     # nothing generated


def test_show_config_states_the_upper_bounds(bench):
    proc = bench("run", "--method", "ours,allom", "--show-config")
    assert proc.returncode == 0, proc.stderr
    shown = dict(ln.split(" = ", 1) for ln in proc.stdout.splitlines() if " = " in ln)
    for key in ("filter.n_particles", "allom.places_max", "allom.em_max_iter", "references.k", "allom.n_particles"):
        assert "an integer in [" in shown[key], (key, shown[key])


def test_an_undeclared_plugin_integer_beyond_64_bits_is_refused():
    from topobench.harness.host.validate import check_plugin_conf

    with pytest.raises(UserError, match="descriptor.batch_size"):
        check_plugin_conf("descriptor", "effnet-gem", object, {"batch_size": BIG})


@pytest.mark.parametrize("kind", ["fifo", "device", "directory"])
def test_weights_that_are_not_regular_files_are_refused_before_any_read(tmp_path, kind):
    from topobench.plugins.weights import read_state, sha256_of

    path = {"fifo": tmp_path / "w.pt", "device": Path("/dev/zero"), "directory": tmp_path}[kind]
    if kind == "fifo":
        os.mkfifo(path)
    for read in (sha256_of, read_state):      # a FIFO blocked and /dev/zero never ended here before
        with pytest.raises(UserError, match="not a regular file"):
            read(path)


def test_a_run_with_fifo_weights_fails_in_one_line_without_hanging(bench, tmp_path):
    fifo = tmp_path / "weights.pt"
    os.mkfifo(fifo)
    proc = bench("run", "--method", "vpr-ff3d", "--query", "night", "--seeds", "0", "--workers", "1", *SMALL,
                 "--set", f"descriptor.weights={fifo}")
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert "a FIFO, not a regular file" in proc.stderr


HANG_PLUGIN = """
from topobench import hookimpl

@hookimpl
def topobench_register(registry):
    registry.add_ff3d("hostile-ff3d", "tests.faults.hostile:HostileFF3D")
"""


def _procs_with(marker: str) -> list[int]:
    found = []
    for pid in os.listdir("/proc"):
        if pid.isdigit() and int(pid) != os.getpid():
            try:
                if marker.encode() in Path(f"/proc/{pid}/environ").read_bytes():
                    found.append(int(pid))
            except OSError:
                pass
    return found


def test_a_hanging_ff3d_call_in_a_worker_fails_is_retried_and_leaves_no_process(tmp_path, world):
    site = tmp_path / "site" / "hangplug"
    site.mkdir(parents=True)
    (site / "__init__.py").write_text(textwrap.dedent(HANG_PLUGIN))
    info = tmp_path / "site" / "hangplug-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: hangplug\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[topobench]\nhangplug = hangplug\n")
    marker = f"TOPOBENCH_TEST_MARK={uuid.uuid4().hex}"
    env = {"PYTHONPATH": f"{tmp_path / 'site'}{os.pathsep}{ROOT}", marker.split("=")[0]: marker.split("=")[1]}
    proc = run_bench("run", "--method", "vpr-ff3d", "--ff3d", "hostile-ff3d", "--query", "night", "--seeds", "0",
                     "--workers", "2", "--retries", "1", *SMALL, "--set", "ff3d.mode=hang", "--set", "timeout.ff3d=1",
                     "--out", tmp_path / "out", env=env, timeout=600)
    assert proc.returncode == 1, proc.stderr[-2000:]
    err = proc.stderr + proc.stdout
    assert "Traceback" not in err
    assert "retrying" in err and "ff3d 'hostile-ff3d': infer() ran past its timeout of 1 s" in err
    failed = [ln for ln in proc.stderr.splitlines() if ln.startswith("failed: ")]
    assert len(failed) == 1 and "PluginTimeout" in failed[0]
    assert _procs_with(marker) == []
