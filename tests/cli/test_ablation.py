"""bench ablation end to end on the tiny synthetic world: the sweep's table, figures and honest labels."""

import matplotlib.image as mpimg

from tests.conftest import run_bench

TINY = ["--set", "dataset.route_fraction=0.12", "--query", "night", "--seeds", "0", "--workers", "1"]


def test_alpha_sweep_writes_table_and_figures(tmp_path):
    out = tmp_path / "abl"
    proc = run_bench("ablation", "alpha", "--values", "0.0,1.0", *TINY, "--out", out)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "reduced budget: seeds 0, queries night" in proc.stderr
    assert "reduced sweep: filter.alpha in 0.0, 1.0" in proc.stderr
    table = (out / "ablation-alpha.md").read_text()
    rows = [ln for ln in table.splitlines() if ln.startswith("| synthetic-indoor")]
    assert len(rows) == 2 and "| 0.0 " in rows[0] and "| 1.0 " in rows[1]
    for suffix in ("png", "svg"):
        assert (out / f"ablation-alpha.{suffix}").stat().st_size > 1000
    img = mpimg.imread(out / "ablation-alpha.png")
    assert img[..., :3].std() > 0.05


def test_descriptor_sweep_says_what_it_skipped(tmp_path):
    out = tmp_path / "abl"
    proc = run_bench("ablation", "descriptor", "--method", "allom", "--values", "effnet-gem", *TINY, "--out", out)
    assert proc.returncode == 0, proc.stderr[-3000:]
    md = (out / "ablation-descriptor.md").read_text()
    assert "| effnet-gem | 1280 |" in md   # the cost axis: the descriptor's dimension, next to its AUC
    assert (out / "ablation-descriptor.png").stat().st_size > 5000 and (out / "ablation-descriptor.svg").exists()
    proc = run_bench("ablation", "ff3d", "--method", "vpr-ff3d", "--values", "nonesuch", *TINY, "--out", out)
    assert proc.returncode == 2 and "--values 'nonesuch': not a registered ff3d" in proc.stderr
    proc = run_bench("ablation", "ff3d", "--method", "vpr-ff3d", "--values", "opencv-sfm", *TINY, "--out",
                     tmp_path / "f")
    assert proc.returncode == 0, proc.stderr[-3000:]
    md = (tmp_path / "f" / "ablation-ff3d.md").read_text()
    assert "| ff3d | latency [ms] |" in md and "| opencv-sfm |" in md   # Table 3's backend latency
    assert (tmp_path / "f" / "ablation-ff3d.png").exists()
