"""Issue 29, stores: ``bench cache clear`` deletes only what the cache wrote (a marked root; a folder that is
not a cache is refused in one line with nothing deleted), and a cached array rewritten under its own key is
caught by its content checksum and recomputed, never served."""

from __future__ import annotations

import io

import numpy as np
import pytest

from tests.faults.conftest import one_line_error
from topobench.harness.store import cache as cache_mod
from topobench.harness.store.cache import Cache

KEY = "ab" * 32


def _tree(root):
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*"))


# ------------------------------------------------------------------------------------------- cache clear
@pytest.mark.parametrize("kind", [None, "maps"])
def test_clear_refuses_a_folder_that_is_not_a_cache(tmp_path, bench, kind):
    root = tmp_path / "my-files"
    for rel in ("maps/city/plan.txt", "photos/2a/img.txt", "descriptors/ab/notes.npz"):
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text("the user's own file")
    before = _tree(root)
    args = ["cache", "clear", "--cache-dir", root] + (["--kind", kind] if kind else [])
    line = one_line_error(bench(*args), 2, ("not a topobench cache", "nothing was deleted"))
    assert "plan.txt" in line or "notes.npz" in line or "img.txt" in line
    assert _tree(root) == before


def test_clear_on_a_marked_cache_keeps_what_the_cache_did_not_write(tmp_path, bench):
    cache = Cache(tmp_path / "cache")
    cache.put_arrays("descriptors", KEY, {"d": np.zeros(3)})
    cache.put_dir("maps", "cd" * 32, lambda p: (p / "m.bin").write_bytes(b"x"))
    assert (cache.root / cache_mod.MARKER).is_file()              # marked when it first wrote
    for rel in ("maps/city/plan.txt", "photos/2a/img.txt", "descriptors/ab/" + "ef" * 32 + ".npz.bak"):
        (cache.root / rel).parent.mkdir(parents=True, exist_ok=True)
        (cache.root / rel).write_text("the user's own file")
    proc = bench("cache", "clear", "--cache-dir", cache.root)
    assert proc.returncode == 0, proc.stderr
    left = _tree(cache.root)
    assert "maps/city/plan.txt" in left and "photos/2a/img.txt" in left
    assert "descriptors/ab/" + "ef" * 32 + ".npz.bak" in left
    assert not (cache.root / "descriptors" / "ab" / f"{KEY}.npz").exists()
    assert not (cache.root / "maps" / "cd").exists()
    assert "kept 3 files" in proc.stdout


def test_a_cache_written_before_the_marker_is_adopted_when_every_entry_is_its_own(tmp_path, bench):
    cache = Cache(tmp_path / "old")
    cache.put_arrays("descriptors", KEY, {"d": np.zeros(3)})
    cache.put_dir("maps", "cd" * 32, lambda p: (p / "m.bin").write_bytes(b"x"))
    (cache.root / "stamps").mkdir()
    (cache.root / "stamps" / ("0" * 32 + ".json")).write_text("{}")
    (cache.root / "worlds" / "indoor-0123456789abcdef").mkdir(parents=True)
    (cache.root / "worlds" / "indoor-0123456789abcdef" / "manifest.json").write_text("{}")
    (cache.root / cache_mod.MARKER).unlink()                      # as an older topobench left it
    proc = bench("cache", "clear", "--cache-dir", cache.root)
    assert proc.returncode == 0, proc.stderr
    assert _tree(cache.root) == [cache_mod.MARKER]


def test_an_empty_or_missing_folder_is_nothing_to_clear(tmp_path, bench):
    assert bench("cache", "clear", "--cache-dir", tmp_path / "none").returncode == 0
    (tmp_path / "empty").mkdir()
    assert bench("cache", "clear", "--cache-dir", tmp_path / "empty").returncode == 0
    assert not (tmp_path / "none").exists()


def test_a_symlinked_kind_is_not_followed_or_removed(tmp_path, bench):
    cache = Cache(tmp_path / "cache")
    cache.put_arrays("descriptors", KEY, {"d": np.zeros(3)})
    elsewhere = tmp_path / "photos"
    (elsewhere / "ab").mkdir(parents=True)
    (elsewhere / "ab" / f"{'ab' * 32}.npz").write_bytes(b"PK\x03\x04 not the cache's")
    (cache.root / "ff3d").symlink_to(elsewhere)
    proc = bench("cache", "clear", "--cache-dir", cache.root)
    assert proc.returncode == 0, proc.stderr
    assert (elsewhere / "ab" / f"{'ab' * 32}.npz").exists() and (cache.root / "ff3d").is_symlink()


# ---------------------------------------------------------------------------------------- content checks
def _tamper(path, key, rows, keep_checksum: bool):
    with np.load(path) as z:
        stored = {k: z[k] for k in z.files}
    forged = {"__key__": np.array(key), "d": rows}
    if keep_checksum and "__sha256__" in stored:
        forged["__sha256__"] = stored["__sha256__"]
    buf = io.BytesIO()
    np.savez(buf, **forged)
    path.write_bytes(buf.getvalue())


@pytest.mark.parametrize("keep_checksum", [False, True])
def test_a_rewritten_descriptor_entry_is_recomputed_not_served(tmp_path, capsys, keep_checksum):
    rng = np.random.default_rng(0)
    true = rng.standard_normal((5, 8)).astype(np.float32)
    cache = Cache(tmp_path / "cache")
    assert np.array_equal(cache.arrays("descriptors", KEY, lambda: {"d": true})["d"], true)
    path = cache.root / "descriptors" / KEY[:2] / f"{KEY}.npz"
    _tamper(path, KEY, rng.standard_normal((5, 8)).astype(np.float32), keep_checksum)
    cache_mod._REPORTED.clear()
    fresh = Cache(tmp_path / "cache")
    got = fresh.arrays("descriptors", KEY, lambda: {"d": true})["d"]
    assert np.array_equal(got, true) and fresh.misses == 1
    err = capsys.readouterr().err
    assert "warning: cache: " in err and "descriptors" in err and "checksum" in err
    assert np.array_equal(Cache(tmp_path / "cache").get_arrays("descriptors", KEY)["d"], true)   # rewritten


def test_a_rewrite_after_a_verified_read_in_the_same_process_is_caught(tmp_path):
    cache = Cache(tmp_path / "cache")
    cache.put_arrays("ff3d", KEY, {"poses": np.eye(4)[None]})
    assert cache.get_arrays("ff3d", KEY) is not None          # verified (and remembered) once
    assert cache.get_arrays("ff3d", KEY) is not None
    path = cache.root / "ff3d" / KEY[:2] / f"{KEY}.npz"
    _tamper(path, KEY, np.zeros((1, 4, 4)), keep_checksum=True)
    assert cache.get_arrays("ff3d", KEY) is None              # its stat signature changed: checked again


def test_a_fifo_in_an_entrys_place_does_not_hang_the_run(tmp_path, capsys):
    import os

    cache = Cache(tmp_path / "cache")
    cache.put_arrays("descriptors", KEY, {"d": np.zeros(3)})
    path = cache.root / "descriptors" / KEY[:2] / f"{KEY}.npz"
    path.unlink()
    os.mkfifo(path)                      # opening it for reading would block until a writer came
    cache_mod._REPORTED.clear()
    got = cache.arrays("descriptors", KEY, lambda: {"d": np.ones(3)})["d"]
    assert got.tolist() == [1.0, 1.0, 1.0] and path.is_file()
    assert "not a regular file" in capsys.readouterr().err


def test_a_compressed_entry_is_not_inflated(tmp_path, monkeypatch):
    """The cache writes stored archives; a compressed one that declares 50× its size (a zip bomb: 200 MB of
    zeros in 200 kB) is dropped before numpy inflates it."""
    cache = Cache(tmp_path / "cache")
    path = cache.root / "descriptors" / KEY[:2] / f"{KEY}.npz"
    path.parent.mkdir(parents=True)
    np.savez_compressed(path, __key__=np.array(KEY), d=np.zeros(2 * 10**8 // 8))
    assert path.stat().st_size < 10**6
    inflated = []
    real_load = np.load
    monkeypatch.setattr(np, "load", lambda *a, **k: inflated.append(1) or real_load(*a, **k))
    assert cache.arrays("descriptors", KEY, lambda: {"d": np.ones(3)})["d"].shape == (3,)
    assert not inflated
