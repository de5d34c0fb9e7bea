"""The scheduler: concurrent cache writers, a SIGKILLed run, resume and invalidation, the Ray executor."""

import importlib.util
import multiprocessing as mp
import os

import numpy as np
import pytest

from tests.conftest import run_bench
from tests.harness.host.test_plugins import _write_dist
from topobench.harness.store.cache import Cache
from topobench.harness.store.results import iter_results

TINY = ["--set", "dataset.route_fraction=0.12", "--query", "night", "--seeds", "0"]

KAMIKAZE = """
import os, signal
from pathlib import Path
from topobench import hookimpl
from topobench.plugins.methods.vpr_ff3d import VprFF3D

class Kamikaze(VprFF3D):
    '''vpr-ff3d whose process SIGKILLs itself on its first query frame while the marker file is absent.'''

    def localize(self, deployable, stream, context):
        marker = Path(os.environ["KAMIKAZE_MARKER"])
        for est in super().localize(deployable, stream, context):
            if not marker.exists():
                marker.touch()
                os.kill(os.getpid(), signal.SIGKILL)
            yield est

@hookimpl
def topobench_register(registry):
    registry.add_method("kamikaze", Kamikaze, description="test: dies by SIGKILL mid-run once")
"""


# ------------------------------------------------------------------------------------------ caches
def _writer(root: str, seed: int, n: int, rounds: int) -> None:
    cache = Cache(root)
    order = np.random.default_rng(seed).permutation(n)
    for _ in range(rounds):
        for k in order:
            key = f"{k:064x}"
            cache.put_arrays("arr", key, {"v": np.full(20_000, k, np.float64)})
            cache.put_dir("dirs", key, lambda d, k=k: (d / "payload.bin").write_bytes(bytes([k % 256]) * 50_000))
            got = cache.get_arrays("arr", key)
            assert got is None or np.all(got["v"] == k)  # a reader never sees a torn entry


def test_two_processes_writing_the_same_keys_lose_and_corrupt_nothing(tmp_path):
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_writer, args=(str(tmp_path), seed, 40, 3)) for seed in (1, 2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    assert [p.exitcode for p in procs] == [0, 0]
    cache = Cache(tmp_path)
    for k in range(40):
        key = f"{k:064x}"
        arr = cache.get_arrays("arr", key)
        assert arr is not None and np.all(arr["v"] == k)
        d = cache.get_dir("dirs", key)
        assert d is not None and (d / "payload.bin").read_bytes() == bytes([k % 256]) * 50_000
    leftovers = [p for p in tmp_path.rglob(".tmp-*")]
    assert leftovers == []
    assert cache.info()["arr"]["entries"] == 40 and cache.info()["dirs"]["entries"] == 40


def test_corrupt_entries_are_dropped_and_recomputed(tmp_path):
    cache = Cache(tmp_path)
    key = "ab" * 32
    cache.put_arrays("arr", key, {"v": np.arange(1000.0)})
    path = tmp_path / "arr" / key[:2] / f"{key}.npz"
    path.write_bytes(path.read_bytes()[:300])  # truncated by a crash of some other tool
    calls = []
    out = cache.arrays("arr", key, lambda: calls.append(1) or {"v": np.arange(1000.0)})
    assert calls == [1] and np.array_equal(out["v"], np.arange(1000.0))
    assert np.array_equal(Cache(tmp_path).get_arrays("arr", key)["v"], np.arange(1000.0))
    # an entry stored under another key (a renamed file) is rejected, not served
    other = "cd" * 32
    (tmp_path / "arr" / other[:2]).mkdir(parents=True)
    (tmp_path / "arr" / other[:2] / f"{other}.npz").write_bytes(path.read_bytes())
    assert cache.get_arrays("arr", other) is None
    d = cache.put_dir("dirs", key, lambda p: (p / "x").write_text("1"))
    (d / ".key").write_text("wrong")
    assert cache.get_dir("dirs", key) is None and not d.exists()


# ------------------------------------------------------------------------------ kill, resume, config
@pytest.fixture(scope="module")
def kamikaze(tmp_path_factory):
    base = tmp_path_factory.mktemp("kamikaze")
    site = base / "site"
    site.mkdir()
    _write_dist(site, "kamikaze_plugin", KAMIKAZE)
    env = {"PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")]),
           "KAMIKAZE_MARKER": str(base / "died-once")}
    return base, env


@pytest.fixture(scope="module")
def killed_grid(kamikaze):
    base, env = kamikaze
    out = base / "results"
    args = ["run", "--method", "kamikaze,vpr-ff3d,allom", *TINY, "--workers", "2", "--retries", "0", "--out", out]
    first = run_bench(*args, env=env)
    second = run_bench(*args, env=env)
    return out, args, env, first, second


def test_a_sigkilled_run_fails_alone_and_a_rerun_completes_it(killed_grid, kamikaze):
    out, _, _, first, second = killed_grid
    assert (kamikaze[0] / "died-once").exists()  # the kill really happened
    assert first.returncode == 1, first.stderr[-2000:]
    assert "FAILED kamikaze" in first.stderr and "process died" in first.stderr
    assert second.returncode == 0, second.stderr[-2000:]
    assert "2 run(s) already finished" in second.stderr
    runs = list(iter_results(out))
    assert sorted(r.run["method"] for r in runs) == ["allom", "kamikaze", "vpr-ff3d"]
    assert not [p for p in out.iterdir() if p.name.startswith(".tmp")]  # the kill left nothing half-written
    # the killed-then-rerun run equals its unkilled twin (same estimator, same inputs)
    by = {r.run["method"]: r for r in runs}
    assert np.array_equal(by["kamikaze"].frames["e_p"], by["vpr-ff3d"].frames["e_p"])


def test_a_config_change_invalidates_exactly_the_affected_runs(killed_grid):
    out, args, env, _, _ = killed_grid
    before = {p.name for p in out.iterdir() if not p.name.startswith(".")}
    proc = run_bench(*args, "--set", "allom.weighting=exp", env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "2 run(s) already finished" in proc.stderr
    new = {p.name for p in out.iterdir() if not p.name.startswith(".")} - before
    assert len(new) == 1 and next(iter(new)).startswith("allom_")
    # and a key of the sections vpr-ff3d reads invalidates it (and its kamikaze twin), not allom
    proc = run_bench(*args, "--set", "allom.weighting=exp", "--set", "alignment.inlier_sigmas=2.5", env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "1 run(s) already finished" in proc.stderr
    newer = {p.name for p in out.iterdir() if not p.name.startswith(".")} - before - new
    assert sorted(n.split("_")[0] for n in newer) == ["kamikaze", "vpr-ff3d"]


# ------------------------------------------------------------------------------------------- errors
def test_gpus_naming_a_missing_device_is_a_clear_error(tmp_path):
    proc = run_bench("run", "--gpus", "0,7", "--out", tmp_path)
    assert proc.returncode == 2
    assert "GPU" in proc.stderr and "does not exist" in proc.stderr
    assert not (tmp_path / ".logs").exists()


def test_unreachable_ray_address_is_a_clear_error(tmp_path):
    proc = run_bench("run", "--ray-address", "127.0.0.1:9", "--out", tmp_path / "r")
    assert proc.returncode == 2, proc.stderr
    assert "no Ray cluster answers there" in proc.stderr
    assert not (tmp_path / "r").exists()


def test_malformed_ray_address(tmp_path):
    proc = run_bench("run", "--ray-address", "nowhere", "--out", tmp_path)
    assert proc.returncode == 2 and "expected host:port" in proc.stderr


# ---------------------------------------------------------------------------------------------- ray
@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="the optional extra 'ray' is not installed")
def test_ray_executor_gives_the_local_executor_results(killed_grid, tmp_path):
    out_local, _, env, _, _ = killed_grid
    out = tmp_path / "ray"
    proc = run_bench("run", "--executor", "ray", "--workers", "2", "--method", "vpr-ff3d,allom", *TINY,
                     "--out", out, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "ray:" in proc.stderr and "| allom" in proc.stdout
    local = {(r.run["method"], r.run["config_hash"]): r for r in iter_results(out_local)}
    remote = list(iter_results(out))
    assert sorted(r.run["method"] for r in remote) == ["allom", "vpr-ff3d"]
    for r in remote:
        twin = local[(r.run["method"], r.run["config_hash"])]
        assert r.run_id == twin.run_id
        assert r.metrics == twin.metrics
        for col in ("x", "y", "yaw", "e_p"):
            assert np.array_equal(r.frames[col], twin.frames[col]), col
    # resume works through Ray too
    again = run_bench("run", "--executor", "ray", "--workers", "2", "--method", "vpr-ff3d,allom", *TINY,
                      "--out", out, env=env)
    assert again.returncode == 0 and "2 run(s) already finished" in again.stderr


def test_costliest_runs_start_first_and_ties_keep_the_grid_order():
    from topobench.harness.running.runner import RunSpec
    from topobench.harness.running.scheduler import costliest_first

    specs = [RunSpec(m, "densevlad", None if m == "allom" else "opencv-sfm", "synthetic-indoor", "night", seed, {})
             for m, seed in [("allom", 0), ("ours", 0), ("vpr-ff3d", None), ("ours", 1), ("no-such-method", 0)]]
    # vpr-ff3d (hint 2) first; ours (1) and the unloadable method (1 by default) in grid order; allom (0.1) last
    assert costliest_first(specs, range(len(specs))) == [2, 1, 3, 4, 0]
    assert costliest_first(specs, [3, 0]) == [3, 0]


def test_resumed_runs_from_other_code_are_pointed_out(killed_grid):
    """A run id hashes the configuration, not the code: a finished run is skipped on resume even if the code
    has changed since. Results record the source hash, and ``bench run`` names the skipped runs that another
    source produced (here: one result's recorded hash altered by hand), not the others."""
    import json

    from topobench.harness.running.scheduler import stale_runs
    from topobench.harness.store.integrity import code_sha256

    out, args, env, _, second = killed_grid
    assert "other topobench code" not in second.stderr
    runs = list(iter_results(out))
    assert {r.provenance["code_sha256"] for r in runs} == {code_sha256()}
    assert stale_runs(runs) == {}
    victim = next(r for r in runs if r.run["method"] == "allom")
    path = out / victim.run_id / "result.json"
    data = json.loads(path.read_text())
    data["provenance"]["code_sha256"] = "0" * 64
    path.write_text(json.dumps(data))
    assert set(stale_runs(list(iter_results(out)))) == {victim.run_id}
    proc = run_bench(*args, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "warning: 1 of them were produced by other topobench code" in proc.stderr


def test_shared_stages_compute_only_the_queried_sequences():
    """``--query night`` computes the map's and night's descriptors, not every query sequence's (issue 22)."""
    from types import SimpleNamespace

    from topobench.harness.running.runner import RunSpec
    from topobench.harness.running.scheduler import shared_stage_specs

    seq = SimpleNamespace
    ds = SimpleNamespace(map_sequences=lambda: [seq(name="map1"), seq(name="map2")],
                         query_sequences=lambda: [seq(name="night"), seq(name="sunny"), seq(name="blinds")])
    specs = [RunSpec(m, "effnet-gem", "opencv-sfm", "w", "night", 0) for m in ("ours", "vpr-ff3d")]
    fits, seqs, maps = shared_stage_specs(specs, {"w": ds})
    assert [name for _, name in seqs] == ["map1", "map2", "night"] and len(fits) == 1 and len(maps) == 2
    specs.append(RunSpec("ours", "effnet-gem", "opencv-sfm", "w", "blinds", 1))
    assert [name for _, name in shared_stage_specs(specs, {"w": ds})[1]] == ["map1", "map2", "night", "blinds"]
