"""``bench plot``: ours' topometric map (``bench plot map``), and a method without one refused."""

import matplotlib.image as mpimg

from tests.conftest import run_bench


def test_plot_map_draws_the_topometric_map(tmp_path):
    proc = run_bench("plot", "map", "--method", "ours", "--set", "dataset.route_fraction=0.12",
                     "-o", tmp_path / "m.png")
    assert proc.returncode == 0, proc.stderr[-2000:]
    img = mpimg.imread(tmp_path / "m.png")
    assert img.shape[:2] == (600, 700) and img[..., :3].std() > 0.05
    proc = run_bench("plot", "map", "--method", "allom", "-o", tmp_path / "a.png")
    assert proc.returncode == 2 and "does not build a topometric map" in proc.stderr
