"""The notebook API (``topobench.load_results`` / ``load_frames``) on stored results."""

import subprocess
import sys

import numpy as np
import pytest

import topobench
from tests.conftest import ROOT
from tests.leaderboard.test_reports import _errors, _write
from topobench.harness.errors import UserError
from topobench.harness.store.results import iter_results


@pytest.fixture
def stored(tmp_path):
    out = tmp_path / "results"
    k = 0
    for method, seeds in (("ours", (0, 1)), ("allom", (0, 1)), ("vpr-ff3d", (None,))):
        for q in ("night", "sunny"):
            for seed in seeds:
                k += 1
                ep, et = _errors(k, n=21)
                _write(out, method, "effnet-gem", "opencv-sfm", "synthetic-indoor", q, seed, ep, et,
                       config={"filter": {"alpha": 0.5 if method == "ours" else 0.0}})
    return out


def test_import_stays_light():
    code = "import sys, topobench; print(sorted(m for m in ('pandas', 'numpy', 'torch') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True).stdout
    assert out.strip() == "[]"
    assert callable(topobench.load_results) and "load_frames" in topobench.__all__
    with pytest.raises(AttributeError):
        topobench.no_such_thing  # noqa: B018


def test_load_results_one_row_per_run_with_keys_metrics_and_timing(stored):
    df = topobench.load_results(stored)
    runs = {r.run_id: r for r in iter_results(stored)}
    assert len(df) == len(runs) == 10 and df["run_id"].is_unique
    assert list(df.columns[:8]) == ["method", "descriptor", "ff3d", "dataset", "query", "seed", "config_hash",
                                    "run_id"]
    for row in df.to_dict("records"):
        r = runs[row["run_id"]]
        assert row["auc"] == pytest.approx(r.metrics["auc"]) and row["ep_median"] == r.metrics["ep_median"]
        assert row["timing.total_s"] == r.timing["total_s"] and row["query"] == r.run["query"]
    assert df.loc[df.method == "ours", "config.filter.alpha"].eq(0.5).all()


def test_where_filters_like_the_cli(stored):
    ours = topobench.load_results(stored, where={"method": "ours"})
    assert set(ours.method) == {"ours"} and len(ours) == 4
    two = topobench.load_results(stored, where={"method": ["ours", "allom"], "query": "night"})
    assert sorted(two.method) == ["allom", "allom", "ours", "ours"]
    # seed 0 keeps the deterministic vpr-ff3d runs (seed None), as `bench plot --where seed=0` does
    s0 = topobench.load_results(str(stored), where={"seed": 0})
    assert sorted(s0.method.unique()) == ["allom", "ours", "vpr-ff3d"] and len(s0) == 6
    assert len(topobench.load_results(stored, where={"auc": lambda a: a >= 0})) == 10
    assert len(topobench.load_results(stored, where={"config.filter.alpha": "0.5"})) == 4   # text compares too
    with pytest.raises(UserError, match="no such field"):
        topobench.load_results(stored, where={"methd": "ours"})
    with pytest.raises(UserError, match="no run matches"):
        topobench.load_results(stored, where={"method": "nope"})
    with pytest.raises(UserError, match="does not exist"):
        topobench.load_results(stored / "missing")


def test_load_frames_estimates_ground_truth_and_run_keys(stored):
    fr = topobench.load_frames(stored, where={"query": "night", "seed": 1})
    assert sorted(fr.method.unique()) == ["allom", "ours", "vpr-ff3d"]
    assert len(fr) == 3 * 21 and fr.groupby("run_id").size().eq(21).all()
    for col in ("x", "y", "yaw", "gt_x", "gt_y", "gt_yaw", "e_p", "e_theta_deg", "evaluated"):
        assert col in fr
    np.testing.assert_allclose(fr.e_p, np.hypot(fr.x - fr.gt_x, fr.y - fr.gt_y))
    # the frames belong to the run named on their row
    one = next(r for r in iter_results(stored) if r.run["method"] == "ours" and r.run["query"] == "night"
               and r.run["seed"] == 1)
    mine = fr[fr.run_id == one.run_id]
    np.testing.assert_allclose(mine.e_p.to_numpy(), one.frames.e_p.to_numpy())
    ev = topobench.load_frames(stored, where={"run_id": one.run_id}, evaluated_only=True)
    assert len(ev) == 20 and ev.evaluated.all()
    # the per-run metrics are the frames' statistics (load_results and load_frames agree)
    df = topobench.load_results(stored, where={"run_id": one.run_id})
    assert df.ep_median.iloc[0] == pytest.approx(float(np.median(ev.e_p)))
