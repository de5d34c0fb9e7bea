"""``bench run`` end to end on the tiny synthetic world: results, the leaderboard, resuming, --show-config."""

import json

import numpy as np

from tests.cli.conftest import TINY
from tests.conftest import run_bench
from topobench.harness.store.results import iter_results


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
