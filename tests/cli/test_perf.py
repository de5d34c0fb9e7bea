"""``bench perf frame``: the per-frame online time split by stage."""

import json

from tests.cli.conftest import TINY
from tests.conftest import run_bench


def test_bench_perf_frame_splits_the_online_time(tiny_results, tmp_path):
    out = tmp_path / "frame.json"
    proc = run_bench("perf", "frame", "--method", "ours,vpr-ff3d", "--query", "night", *TINY, "--repeat", "3",
                     "--json", out)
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
    for r in rows.values():   # --repeat 3: three runs each, the column their median
        assert len(r["spread"]) == 3 and sorted(r["spread"])[1] == r["all but ff3d call"]
    assert "3 runs per method" in proc.stdout


def test_bench_perf_frame_refuses_a_repeat_below_one():
    proc = run_bench("perf", "frame", "--repeat", "0")
    assert proc.returncode == 2 and proc.stderr.strip() == "bench: error: --repeat must be at least 1, got 0"
