"""The CLI and the runner end to end on a tiny synthetic world (route_fraction 0.12)."""

import json
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import run_bench
from topobench.harness.cache import Cache
from topobench.harness.registry import build_registry
from topobench.harness.results import iter_results
from topobench.harness.runner import RunSpec, execute_run
from topobench.harness.specs import Dataset, FF3DFailure, FF3DModel, Sequence

TINY = ["--set", "dataset.route_fraction=0.12"]


@pytest.fixture(scope="module")
def tiny_results(tmp_path_factory):
    out = tmp_path_factory.mktemp("e2e") / "results"
    proc = run_bench("run", "--query", "night,blinds", "--seeds", "0", *TINY, "--out", out)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, proc


def test_bench_run_writes_valid_results_and_prints_leaderboard(tiny_results):
    out, proc = tiny_results
    runs = list(iter_results(out))
    assert sorted({r.run["method"] for r in runs}) == ["allom", "ours", "ours-headings", "vpr-ff3d"]
    assert len(runs) == 8  # 4 methods × 2 queries × 1 seed
    for r in runs:
        m = r.metrics
        assert 0 <= m["auc"] <= 1 and m["n_frames"] == len(r.frames) - 1 and m["map_size_mib"] > 0
        assert r.run["ff3d"] is None if r.run["method"] == "allom" else r.run["ff3d"] == "opencv-sfm"
        assert r.run["seed"] is None if r.run["method"] == "vpr-ff3d" else r.run["seed"] == 0
        f = r.frames
        np.testing.assert_allclose(f["e_p"], np.hypot(f.x - f.gt_x, f.y - f.gt_y))
        assert not f["evaluated"].iloc[0] and f["evaluated"].iloc[1:].all()
        assert {"descriptor_s", "references_s", "ff3d_s", "filter_s", "total_s"} <= set(r.timing)
        assert r.timing["decode_s"] > 0   # the query images' decode (and ours' resize, references' decode)
    for method in ("ours", "ours-headings", "allom", "vpr-ff3d"):
        assert any(line.startswith(f"| synthetic-indoor | {method} ") for line in proc.stdout.splitlines())
    # maps: ours keeps fewer images than vpr-ff3d keeps of the full map
    size = {r.run["method"]: r.metrics["map_size_mib"] for r in runs}
    assert size["ours"] < size["vpr-ff3d"]


def test_bench_perf_frame_splits_the_online_time(tiny_results, tmp_path):
    out = tmp_path / "frame.json"
    proc = run_bench("perf", "frame", "--method", "ours,vpr-ff3d", "--query", "night", *TINY, "--json", out)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = {r["method"]: r for r in json.loads(out.read_text())["rows"]}
    assert set(rows) == {"ours", "vpr-ff3d"}
    for r in rows.values():
        assert r["frames"] > 0 and r["decode"] > 0 and r["total"] > 0
        assert r["all but ff3d call"] <= r["total"] + 1e-9
        # tiny_results ran the same runs: every FF3D call is served by the cache, no model call is made
        assert r["ff3d_cache_hits"] == r["ff3d_calls"] and r["ff3d call"] == 0.0
    assert rows["ours"]["filter"] > 0 and rows["vpr-ff3d"]["filter"] == 0.0
    assert "all but ff3d call" in proc.stdout


def test_rerun_is_resumed_and_leaderboard_reads_results(tiny_results):
    out, _ = tiny_results
    before = {p.name: (p / "result.json").stat().st_mtime for p in out.iterdir() if p.is_dir() and p.name[0] != "."}
    proc = run_bench("run", "--query", "night,blinds", "--seeds", "0", *TINY, "--out", out)
    assert proc.returncode == 0
    after = {p.name: (p / "result.json").stat().st_mtime for p in out.iterdir() if p.is_dir() and p.name[0] != "."}
    assert before == after  # nothing recomputed
    lb = run_bench("leaderboard", out, "--format", "json")
    rows = json.loads(lb.stdout)
    assert {r["method"] for r in rows} == {"ours", "ours-headings", "allom", "vpr-ff3d"}
    # a changed configuration never reuses an old result
    proc = run_bench("run", "--method", "ours", "--query", "night", "--seeds", "0", *TINY,
                     "--set", "filter.alpha=0.5", "--out", out)
    assert proc.returncode == 0
    ours = [p.name for p in out.iterdir() if p.is_dir() and p.name.startswith("ours_")]
    assert len(ours) == 3 and sum("_night_" in n for n in ours) == 2  # night with the old and the new alpha


def test_show_config_prints_table1():
    proc = run_bench("run", "--show-config")
    assert proc.returncode == 0
    for line in ("filter.n_particles = 200", "filter.alpha = 0.7", "references.k = 9", "map.tau_diversity = 0.075",
                 "filter.tau_vpr = 0.8", "appearance.density = 'distance1d'"):
        assert line in proc.stdout


class AlwaysFails(FF3DModel):
    """Test stub (not a registered plugin): an FF3D model that never produces poses."""

    name = "always-fails"
    input_size = (320, 240)

    def infer(self, images, intrinsics=None):
        raise FF3DFailure("simulated failure")


def _registry_with_stubs(single_frame_root: Path):
    reg = build_registry(entry_points=False)
    reg.add_ff3d("always-fails", AlwaysFails)

    class OneFrame(Dataset):
        name = "one-frame"

        def __init__(self):
            from topobench.datasets.synthetic.renderer import Camera

            self.full = reg.create("dataset", "synthetic-indoor", route_fraction=0.12)
            f0 = self.full.map_sequences()[0].frames[0]
            self._map = [Sequence("map", [f0], Camera().K)]

        def map_sequences(self):
            return self._map

        def query_sequences(self):
            return self.full.query_sequences()

    reg.add_dataset("one-frame", OneFrame)
    return reg


@pytest.mark.parametrize("method", ["ours", "vpr-ff3d"])
def test_ff3d_failing_on_every_frame_still_finishes(tmp_path, method):
    reg = _registry_with_stubs(tmp_path)
    spec = RunSpec(method, "densevlad", "always-fails", "synthetic-indoor", "night", 0 if method == "ours" else None,
                   {"dataset.route_fraction": "0.12"})
    r = execute_run(spec, out_dir=tmp_path, cache=Cache(), registry=reg)
    key = "metric_failed" if method == "ours" else "fallback"
    assert r.metrics[key] == r.metrics["n_frames"] + 1  # every frame, the initial one included
    assert np.isfinite(r.metrics["ep_mean"])


@pytest.mark.parametrize("method", ["ours", "allom", "vpr-ff3d"])
def test_single_map_frame_dataset(tmp_path, method):
    reg = _registry_with_stubs(tmp_path)
    spec = RunSpec(method, "densevlad", None if method == "allom" else "opencv-sfm", "one-frame", "night",
                   None if method == "vpr-ff3d" else 0, {})
    try:
        r = execute_run(spec, out_dir=tmp_path, cache=Cache(), registry=reg)
    except Exception as exc:  # a clear, one-line reason is acceptable; a crash deep in numpy is not
        assert "map" in str(exc).lower() and len(str(exc).splitlines()) == 1, exc
        return
    assert r.metrics["n_frames"] > 0 and np.isfinite(r.metrics["ep_mean"])


def test_query_longer_than_the_map_finishes(tmp_path):
    """A query that drives past the end of the map (map: 12 % of the route, query: 25 %) still finishes."""
    reg = build_registry(entry_points=False)

    class ShortMap(Dataset):
        name = "short-map"

        def __init__(self):
            self.small = reg.create("dataset", "synthetic-indoor", route_fraction=0.12)
            self.large = reg.create("dataset", "synthetic-indoor", route_fraction=0.25)

        def map_sequences(self):
            return self.small.map_sequences()

        def query_sequences(self):
            return self.large.query_sequences()

    reg.add_dataset("short-map", ShortMap)
    for method, seed in (("ours", 0), ("vpr-ff3d", None), ("allom", 0)):
        spec = RunSpec(method, "densevlad", None if method == "allom" else "opencv-sfm", "short-map", "night", seed,
                       {})
        r = execute_run(spec, out_dir=tmp_path, cache=Cache(), registry=reg)
        assert r.metrics["n_frames"] > 40 and np.isfinite(r.metrics["ep_mean"])


def test_vpr_ff3d_is_bit_identical_across_seeds(tmp_path):
    reg = build_registry(entry_points=False)
    frames = []
    for seed in (0, 7):
        spec = RunSpec("vpr-ff3d", "densevlad", "opencv-sfm", "synthetic-indoor", "night", seed,
                       {"dataset.route_fraction": "0.12"})
        r = execute_run(spec, out_dir=tmp_path / str(seed), cache=Cache(), registry=reg)
        frames.append(r.frames[["x", "y", "yaw"]].to_numpy())
    np.testing.assert_array_equal(frames[0], frames[1])
