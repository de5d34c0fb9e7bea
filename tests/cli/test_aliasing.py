"""``bench aliasing`` end to end on the tiny synthetic world: episodes, the comparison, figures, a bad query."""

from tests.conftest import run_bench


def test_bench_aliasing_end_to_end(tmp_path):
    out = tmp_path / "al"
    proc = run_bench("aliasing", "--query", "night", "--set", "dataset.route_fraction=0.12", "--seeds", "0",
                     "--context", "5", "--out", out, "--workers", "1", "--quiet")
    assert proc.returncode == 0, proc.stderr[-3000:]
    md = (out / "aliasing.md").read_text()
    assert "Selected from ground truth and global VPR only" in md and "| ours" in md and "| vpr-ff3d" in md
    for name in ("aliasing-errors.png", "aliasing-errors.svg", "aliasing-references.png"):
        assert (out / name).stat().st_size > 5000, name
    # the runs are ordinary results: the leaderboard reads them
    lb = run_bench("leaderboard", out / "runs")
    assert lb.returncode == 0 and "vpr-ff3d" in lb.stdout
    bad = run_bench("aliasing", "--query", "nope", "--set", "dataset.route_fraction=0.12", "--out", tmp_path / "x")
    assert bad.returncode == 2 and "has queries" in bad.stderr
