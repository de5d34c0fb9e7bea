"""Groups 2 and 3 of issue 20: inputs verified by content. A changed or truncated world image regenerates the
world (never a silent result); every cache kind verifies what it reads and heals a corrupt entry, reporting it
once."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import run_bench
from tests.faults.conftest import FAST_RUN, frames_of, no_traceback
from topobench.harness.store.cache import Cache


def _night(world: Path) -> list[Path]:
    return sorted((world / "night").glob("*.png"))


def _rerun(tmp_path, root: Path | None = None, name: str = "r"):
    extra = ["--set", f"dataset.root={root}"] if root else []
    return run_bench(*FAST_RUN, *extra, "--out", tmp_path / name)


@pytest.mark.parametrize("fault", ["copied-over", "truncated"])
def test_a_tampered_world_is_regenerated_and_the_result_is_right(baseline, world, private_world, tmp_path, fault):
    target = private_world / world.name
    imgs = _night(target)
    if fault == "copied-over":   # the reproduction: one image copied over another
        shutil.copyfile(imgs[-1], imgs[1])
    else:
        imgs[1].write_bytes(imgs[1].read_bytes()[:100])
    proc = _rerun(tmp_path, private_world)
    assert proc.returncode == 0, proc.stderr[-3000:]
    no_traceback(proc)
    warn = [ln for ln in proc.stderr.splitlines() if "regenerating it" in ln]
    assert len(warn) == 1, proc.stderr  # reported once, by the process that found it
    # the result equals the untampered baseline's: same estimates frame by frame
    assert np.array_equal(frames_of(tmp_path / "r")["e_p"], frames_of(baseline)["e_p"])
    assert (target / "night" / imgs[1].name).read_bytes() == (world / "night" / imgs[1].name).read_bytes()


def test_verification_names_the_changed_file_and_uses_the_stamp(world, private_world, monkeypatch):
    from topobench import hashing
    from topobench.datasets.synthetic.dataset import verify_world
    from topobench.harness.store.cache import Cache

    target = private_world / world.name
    store = Cache(private_world / "cache")       # the store a run binds the dataset to
    assert verify_world(target, store)[0] is None       # stamps every image
    calls = []
    real = hashing.hash_file
    monkeypatch.setattr(hashing, "hash_file", lambda p: calls.append(p) or real(p))
    hashing._MEMO.clear()
    assert verify_world(target, store)[0] is None and calls == []   # second check: stat only, nothing re-read
    imgs = _night(target)
    shutil.copyfile(imgs[-1], imgs[2])
    problem, _ = verify_world(target, store)
    assert problem is not None and f"night/{imgs[2].name}" in problem and len(calls) == 1


@pytest.mark.parametrize("fault", ["deleted", "manifest-broken", "manifest-wrong-types", "image-replaced"])
def test_every_world_fault_is_detected(world, private_world, fault):
    from topobench.datasets.synthetic.dataset import verify_world

    target = private_world / world.name
    imgs = _night(target)
    if fault == "deleted":
        imgs[3].unlink()
    elif fault == "manifest-broken":
        (target / "manifest.json").write_text('{"sequences": [')
    elif fault == "manifest-wrong-types":
        (target / "manifest.json").write_text('{"sequences": 5, "content_sha256": 1}')
    else:
        imgs[3].write_bytes(b"not a png at all")
    problem, manifest = verify_world(target)
    assert problem is not None and manifest == {}
    if fault == "deleted":
        assert f"night/{imgs[3].name} is missing" in problem


def test_a_world_that_cannot_be_repaired_is_one_line(world, private_world, monkeypatch):
    """If regenerating does not fix the world (here: verification always fails), the run refuses with one line
    naming the problem instead of computing anything."""
    from topobench.datasets.synthetic import dataset as D
    from topobench.harness.errors import UserError

    monkeypatch.setattr(D, "verify_world", lambda d, store=None: ("night/000001.png does not match", {}))
    monkeypatch.setattr(D, "generate", lambda cfg, root, progress=None: Path(root) / world.name)
    monkeypatch.setattr(D, "discard_world", lambda d, store=None: None)
    ds = D.SyntheticDataset(route_fraction=0.12, width=64, height=48, root=str(private_world))
    with pytest.raises(UserError, match="night/000001.png does not match, even after regenerating"):
        ds.query_sequences()


def _entries(cache_root: Path, kind: str) -> list[Path]:
    return sorted(p for p in (cache_root / kind).glob("*/*") if not p.name.startswith(".tmp"))


@pytest.mark.parametrize("what", ["map-npz-truncated", "map-json-broken", "map-json-legacy-broken",
                                  "descriptors-truncated", "ff3d-truncated"])
def test_a_corrupt_cache_entry_heals_and_is_reported_once(baseline, cache_root, tmp_path, what):
    kind = what.split("-")[0].replace("map", "maps")
    entries = _entries(cache_root, kind)
    assert entries, kind
    if kind == "maps":   # every vpr-ff3d map (the session cache holds other cases' entries too)
        for entry in [e for e in entries if (e / "images.json").exists() and (e / "map.npz").exists()]:
            if what == "map-npz-truncated":
                f = entry / "map.npz"
                f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
            else:
                (entry / "images.json").write_text("{broken")
                if what == "map-json-legacy-broken":  # an entry of an older topobench: no checksums, load fails
                    (entry / ".files.json").unlink(missing_ok=True)
    elif kind == "descriptors":   # exactly the night query's descriptors of the baseline run
        from topobench.datasets.synthetic.dataset import SyntheticDataset
        from topobench.harness.host.registry import get_registry
        from topobench.harness.running.runner import frame_keys
        from topobench.harness.store.cache import key_of

        desc = get_registry().create("descriptor", "effnet-gem")
        night = SyntheticDataset(route_fraction=0.12, width=64, height=48).query("night")
        key = key_of("descriptors", desc.fingerprint, frame_keys(night))
        e = cache_root / "descriptors" / key[:2] / f"{key}.npz"
        e.write_bytes(e.read_bytes()[:200])
    else:
        for e in entries:
            e.write_bytes(e.read_bytes()[:200])
    proc = _rerun(tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    no_traceback(proc)
    warns = [ln for ln in proc.stderr.splitlines() if ln.startswith("warning: cache: dropped a corrupt")]
    assert warns and len(warns) == len(set(warns)), proc.stderr   # each entry reported once
    assert all(f" {kind} entry " in w for w in warns)
    assert np.array_equal(frames_of(tmp_path / "r")["e_p"], frames_of(baseline)["e_p"])
    if what == "map-npz-truncated":  # healed: the next run reads the rebuilt entry without a word
        again = _rerun(tmp_path, name="r2")
        assert again.returncode == 0 and "dropped a corrupt" not in again.stderr


def test_dir_entry_with_a_same_size_change_is_dropped(tmp_path):
    cache = Cache(tmp_path)
    key = "ef" * 32
    d = cache.put_dir("maps", key, lambda p: (p / "m.bin").write_bytes(b"abcdef"))
    assert cache.get_dir("maps", key) == d
    (d / "m.bin").write_bytes(b"abcdeX")            # same size, other content
    assert cache.get_dir("maps", key) is None and not d.exists()
    info = json.dumps(Cache(tmp_path).info())
    assert "maps" in info


NOCACHE = """
import os, sys
from topobench.harness.store.cache import Cache
d = Cache(enabled=False).put_dir("maps", "ab" * 32, lambda p: (p / "m.bin").write_bytes(b"x" * 1000))
print(d, flush=True)
if sys.argv[1] == "kill":
    os.kill(os.getpid(), 9)
"""


def test_no_cache_map_directories_are_removed_on_exit_and_after_a_kill(tmp_path, monkeypatch):
    from topobench.harness.store.cache import sweep_nocache_dirs

    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "tempdir", None)
    for how in ("exit", "kill"):
        out = subprocess.run([sys.executable, "-c", NOCACHE, how], capture_output=True, text=True)
        assert Path(out.stdout.strip()).name.startswith("topobench-nocache-"), out.stderr
    left = list(tmp_path.glob("topobench-nocache-*"))
    assert len(left) == 1                     # only the killed process's directory is left ...
    assert sweep_nocache_dirs() == left       # ... and the next start removes it (its process is gone)
    assert not list(tmp_path.glob("topobench-nocache-*"))
    mine = Cache(enabled=False).put_dir("maps", "cd" * 32, lambda p: None)
    assert sweep_nocache_dirs() == [] and mine.exists()   # a live process's directory stays
    Cache.release(mine)
    assert not mine.exists()
