"""Groups 1 and 5 of issue 20: nothing outside the cache, the --out directory or the named output file is ever
written or deleted; unusable output paths are one-line errors before any work."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import run_bench
from tests.faults.conftest import one_line_error
from topobench.harness.store.cache import Cache

UNWRITABLE = "/proc/topobench-no-such-dir"   # not creatable, even by root


@pytest.fixture
def cache_with_victim(tmp_path):
    cache = Cache(tmp_path / "cache")
    cache.put_arrays("descriptors", "ab" * 32, {"d": np.zeros(3)})
    cache.put_dir("maps", "cd" * 32, lambda p: (p / "m.bin").write_bytes(b"x"))
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "precious.txt").write_text("keep me")
    return cache, victim


@pytest.mark.parametrize("kind", ["../victim", "../../victim", "ABS", "descriptor", ".", ""])
def test_cache_clear_kind_accepts_only_known_kinds(cache_with_victim, kind, bench):
    cache, victim = cache_with_victim
    kind = str(victim) if kind == "ABS" else kind
    proc = bench("cache", "clear", "--kind", kind, "--cache-dir", cache.root)
    line = one_line_error(proc, 2, "not a cache kind")
    if kind == "descriptor":
        assert "Did you mean 'descriptors'" in line
    assert (victim / "precious.txt").read_text() == "keep me"
    assert cache.get_arrays("descriptors", "ab" * 32) is not None


def test_cache_clear_removes_only_cache_entries(cache_with_victim, tmp_path, bench):
    cache, victim = cache_with_victim
    (cache.root / "notes.txt").write_text("the user's own file")
    proc = bench("cache", "clear", "--kind", "maps", "--cache-dir", cache.root)
    assert proc.returncode == 0 and not (cache.root / "maps").exists()
    assert cache.get_arrays("descriptors", "ab" * 32) is not None
    proc = bench("cache", "clear", "--cache-dir", cache.root)
    assert proc.returncode == 0 and not (cache.root / "descriptors").exists()
    assert (cache.root / "notes.txt").exists() and (victim / "precious.txt").exists()


def test_cache_info_on_a_file(tmp_path, bench):
    f = tmp_path / "file"
    f.write_text("x")
    one_line_error(bench("cache", "info", "--cache-dir", f), 2, "not a directory")


def test_out_is_a_file_fails_before_any_work(tmp_path):
    f = tmp_path / "out-file"
    f.write_text("x")
    cache = tmp_path / "fresh-cache"
    proc = run_bench("run", "--method", "ours", "--out", f, env={"TOPOBENCH_CACHE": str(cache)})
    one_line_error(proc, 2, ("--out", "not a directory"))
    assert f.read_text() == "x" and not (cache / "worlds").exists()  # no world generated


def test_out_unwritable_fails_before_any_work(tmp_path):
    cache = tmp_path / "fresh-cache"
    proc = run_bench("run", "--method", "ours", "--workers", "2", "--out", UNWRITABLE,
                     env={"TOPOBENCH_CACHE": str(cache)})
    one_line_error(proc, 2, ("--out", "not a writable directory"))
    assert not (cache / "worlds").exists()


def test_cache_dir_unwritable_fails_before_any_work(tmp_path):
    proc = run_bench("run", "--method", "ours", "--out", tmp_path / "r", "--cache-dir", UNWRITABLE)
    one_line_error(proc, 2, ("--cache-dir", "not a writable directory"))


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_read_only_out_directory(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        one_line_error(run_bench("run", "--method", "ours", "--out", ro / "sub"), 2, "--out")
    finally:
        ro.chmod(0o755)


def test_report_into_an_existing_directory(baseline, tmp_path, bench):
    target = tmp_path / "site"
    target.mkdir()
    one_line_error(bench("report", baseline, "-o", target), 2, "is a directory")
    assert list(tmp_path.iterdir()) == [target] and list(target.iterdir()) == []  # no <name>_files left behind


@pytest.mark.parametrize("cmd", [["plot", "recall", "BASE"], ["report", "BASE"], ["world", "preview"]])
def test_outputs_into_unwritable_places(baseline, cmd, tmp_path, bench):
    args = [str(baseline) if a == "BASE" else a for a in cmd]
    one_line_error(bench(*args, "-o", f"{UNWRITABLE}/out.png"), 2, "cannot write into")
    f = tmp_path / "file"
    f.write_text("x")
    one_line_error(bench(*args, "-o", f / "out.png"), 2, "is not a directory")


def test_plot_into_a_missing_directory_creates_it(baseline, tmp_path, bench):
    proc = bench("plot", "recall", baseline, "-o", tmp_path / "new" / "deeper" / "recall.png")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "new" / "deeper" / "recall.png").exists()


def test_sequence_names_stay_inside_the_data_root(tmp_path):
    from tests.datasets.fixtures import write_cold

    root = tmp_path / "cold"
    write_cold(root)
    outside = tmp_path / "elsewhere" / "seq2_cloudy2"
    outside.mkdir(parents=True)
    proc = run_bench("datasets", "check", "--dataset", "cold-aliasing", "--data-root", root,
                     "--set", "dataset.map_sequences=../elsewhere/seq2_cloudy2")
    one_line_error(proc, 2, "is not a sequence name")
    proc = run_bench("datasets", "check", "--dataset", "cold-aliasing", "--data-root", root,
                     "--set", "dataset.lab=../elsewhere")
    one_line_error(proc, 2, "outside the data root")


def test_inside_root_refuses_escapes(tmp_path):
    from topobench.datasets.common import inside_root
    from topobench.harness.errors import UserError

    assert inside_root(tmp_path, "a/b", "x") == tmp_path / "a" / "b"
    for bad in ("..", "../x", "/etc", "a/../../x"):
        with pytest.raises(UserError, match="outside the data root"):
            inside_root(tmp_path, bad, "x")
    (tmp_path / "link").symlink_to("/etc")
    with pytest.raises(UserError):
        inside_root(tmp_path, "link", "x")
    assert Path(tmp_path).exists()
