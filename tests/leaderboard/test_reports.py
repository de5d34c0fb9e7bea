"""Matrix, latency columns, bootstrap intervals, plots and the HTML report, on hand-made result fixtures."""

import json
import re
from html.parser import HTMLParser

import numpy as np
import pandas as pd
import pytest

from tests.conftest import run_bench
from topobench.harness.errors import UserError
from topobench.harness.store.results import RunResult, iter_results, make_run, write_result
from topobench.leaderboard.plots import plot_errors_over_frames, plot_recall, plot_sweep, plot_trajectory, recall_curve
from topobench.leaderboard.stats import bootstrap_cell
from topobench.leaderboard.table import leaderboard, matrix, render, render_matrix, results_frame, tolerance_note
from topobench.metrics import auc, summarize

TOL = {"synthetic-indoor": (0.5, 5.0), "synthetic-outdoor": (5.0, 10.0)}


def _write(out, method, descriptor, ff3d, dataset, query, seed, e_p, e_th, timing=None, config=None, size=1.0):
    """A run whose metrics are computed from its frames exactly as the runner does."""
    r, d = TOL[dataset]
    e_p, e_th = np.asarray(e_p, float), np.asarray(e_th, float)
    n = len(e_p)
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    gt = np.stack([10 * np.cos(t), 5 * np.sin(t), t], 1)
    frames = pd.DataFrame({"index": np.arange(n), "timestamp": np.arange(n) * 0.1,
                           "x": gt[:, 0] + e_p, "y": gt[:, 1], "yaw": gt[:, 2], "gt_x": gt[:, 0],
                           "gt_y": gt[:, 1], "gt_yaw": gt[:, 2], "e_p": e_p, "e_theta_deg": e_th,
                           "evaluated": [False] + [True] * (n - 1)})
    metrics = summarize(e_p[1:], e_th[1:], r, d) | {"map_size_mib": size, "tolerance_r": r, "tolerance_delta": d}
    run = make_run(method, descriptor, ff3d, dataset, query, seed, config or {})
    timing = timing or {"descriptor_s": 0.1, "references_s": 0.0, "ff3d_s": 0.0, "filter_s": 0.1, "total_s": 5.0,
                        "map_build_s": 3.0, "map_descriptors_s": 1.0, "n_query_frames": n}
    return write_result(out, RunResult(run, metrics, timing, {}), frames)


def _errors(seed, n=41, scale=0.3):
    rng = np.random.default_rng(seed)
    return rng.exponential(scale, n), rng.exponential(2.0, n)


@pytest.fixture
def grid(tmp_path):
    """Two descriptors × two FF3D models for ours, on two datasets with different tolerances."""
    out = tmp_path / "results"
    k = 0
    for desc in ("d1", "d2"):
        for ff3d in ("f1", "f2"):
            for ds in TOL:
                for q in ("q1", "q2"):
                    for seed in (0, 1):
                        k += 1
                        scale = {"d1": 0.2, "d2": 0.4}[desc] * {"f1": 1, "f2": 2}[ff3d] * (10 if "out" in ds else 1)
                        ep, et = _errors(k, scale=scale)
                        _write(out, "ours", desc, ff3d, ds, q, seed, ep, et)
    return out


# ---------------------------------------------------------------------------------------------- matrix
def test_matrix_auc_avg_is_the_mean_of_per_dataset_aucs(grid):
    df = results_frame(iter_results(grid))
    mats = matrix(df, "descriptor", "ff3d", "auc_avg")
    m = mats["ours"]
    assert list(m.index) == ["d1", "d2"] and list(m.columns) == ["f1", "f2"]
    for desc in ("d1", "d2"):
        for ff3d in ("f1", "f2"):
            per_ds = []
            for ds in TOL:
                sub = df[(df.descriptor == desc) & (df.ff3d == ff3d) & (df.dataset == ds)]
                per_ds.append(np.mean([sub[sub["query"] == q]["auc"].mean() for q in ("q1", "q2")]))
            assert m.loc[desc, ff3d] == pytest.approx(np.mean(per_ds))
    assert m.attrs["runs"][("d1", "f1")] == 8
    md = render_matrix(mats, "markdown")
    best = m.to_numpy().max()
    assert f"**{best:.3f}** (8)" in md and md.count("**") == 4  # the title and one best cell


def test_matrix_refuses_to_average_metres_across_datasets(grid):
    df = results_frame(iter_results(grid))
    with pytest.raises(UserError, match="only auc_avg may combine datasets"):
        matrix(df, "descriptor", "ff3d", "ep_mean")
    one = matrix(df, "descriptor", "ff3d", "ep_mean", where={"dataset": "synthetic-indoor"})["ours"]
    sub = df[(df.descriptor == "d2") & (df.ff3d == "f2") & (df.dataset == "synthetic-indoor")]
    hand = np.mean([sub[sub["query"] == q]["ep_mean"].mean() for q in ("q1", "q2")])
    assert one.loc["d2", "f2"] == pytest.approx(hand)
    with pytest.raises(UserError, match="--metric"):
        matrix(df, "descriptor", "ff3d", "nonsense")


def test_matrix_cli_and_mixed_tolerances_note(grid):
    proc = run_bench("leaderboard", grid, "--matrix", "descriptor,ff3d", "--metric", "auc_avg")
    assert proc.returncode == 0, proc.stderr
    assert "descriptor \\ ff3d" in proc.stdout and "| d1" in proc.stdout
    proc = run_bench("leaderboard", grid, "--by", "descriptor,ff3d")
    assert proc.returncode == 0
    assert "different tolerances" in proc.stdout and "(0.5 m, 5°)" in proc.stdout and "(5 m, 10°)" in proc.stdout


def test_one_dataset_scored_with_two_tolerances_is_refused(tmp_path):
    out = tmp_path / "r"
    _write(out, "ours", "d", "f", "synthetic-indoor", "q", 0, *_errors(1))
    p = _write(out, "ours", "d", "f", "synthetic-indoor", "q", 1, *_errors(2))
    data = json.loads((p / "result.json").read_text())
    data["metrics"]["tolerance_r"] = 1.0
    (p / "result.json").write_text(json.dumps(data))
    with pytest.raises(UserError, match="different tolerances"):
        results_frame(iter_results(out))
    assert tolerance_note(results_frame([next(iter_results(out))])) is None


# ------------------------------------------------------------------------------------------- latency
def test_latency_columns_from_stored_timings(tmp_path):
    out = tmp_path / "r"
    timing = {"descriptor_s": 0.5, "references_s": 0.25, "ff3d_s": 2.0, "filter_s": 0.25, "map_build_s": 50.0,
              "map_descriptors_s": 9.0, "total_s": 70.0, "n_query_frames": 10, "ff3d_cache_hits": 0}
    _write(out, "ours", "d", "f", "synthetic-indoor", "q", 0, *_errors(1, n=10), timing=timing)
    t = leaderboard(results_frame(iter_results(out)), latency=True)
    assert t.loc[0, "latency_ms"] == pytest.approx(1e3 * 3.0 / 10)   # map stages and the total excluded
    assert t.loc[0, "ff3d_ms"] == pytest.approx(200.0)
    md = render(t, "markdown")
    assert "ms/frame" in md and "300.0" in md and "served from the cache" not in md
    timing["ff3d_cache_hits"] = 3
    _write(out, "ours", "d", "f", "synthetic-indoor", "q", 1, *_errors(2, n=10), timing=timing)
    assert "served from the cache" in render(leaderboard(results_frame(iter_results(out)), latency=True))


def test_ff3d_failed_share_from_each_methods_stored_count(tmp_path):
    """ours stores metric_failed, vpr-ff3d fallback, allom neither: one column, "–" where there is no
    metric observation."""
    out = tmp_path / "r"
    for method, key, count in (("ours", "metric_failed", 10), ("vpr-ff3d", "fallback", 4), ("allom", None, 0)):
        p = _write(out, method, "d", "f", "synthetic-indoor", "q", 0, *_errors(1, n=41))
        data = json.loads((p / "result.json").read_text())
        if key:
            data["metrics"][key] = count
        (p / "result.json").write_text(json.dumps(data))
    t = leaderboard(results_frame(iter_results(out)), latency=True).set_index("method")
    n = json.loads(next(out.glob("ours*/result.json")).read_text())["metrics"]["n_frames"]
    assert t.loc["ours", "ff3d_failed_pct"] == pytest.approx(100 * 10 / n)
    assert t.loc["vpr-ff3d", "ff3d_failed_pct"] == pytest.approx(100 * 4 / n)
    assert np.isnan(t.loc["allom", "ff3d_failed_pct"])
    md = render(t.reset_index(), "markdown")
    assert "FF3D failed [%]" in md and "–" in md


# --------------------------------------------------------------------------------------- bootstrap
def test_bootstrap_interval_brackets_the_value_and_collapses_without_spread(tmp_path):
    out = tmp_path / "r"
    for seed in (0, 1, 2):
        _write(out, "ours", "d", "f", "synthetic-indoor", "q1", seed, *_errors(seed))
        _write(out, "ours", "d", "f", "synthetic-indoor", "q2", seed, *_errors(10 + seed))
    t = leaderboard(results_frame(iter_results(out)), ci=95, rng=np.random.default_rng(0))
    row = t.iloc[0]
    for k in ("ep_mean", "ep_median", "eth_p90", "auc"):
        assert row[f"{k}_lo"] < row[k] < row[f"{k}_hi"], k
    again = leaderboard(results_frame(iter_results(out)), ci=95, rng=np.random.default_rng(0))
    assert again.iloc[0]["auc_lo"] == row["auc_lo"]  # reproducible from its seed
    assert "[" in render(t, "markdown") and "bootstrap" in render(t, "markdown")
    # constant errors: every resample is the same, so the interval is the point
    flat = tmp_path / "flat"
    for seed in (0, 1):
        _write(flat, "ours", "d", "f", "synthetic-indoor", "q", seed, np.full(20, 0.1), np.full(20, 1.0))
    rows = results_frame(iter_results(flat)).to_dict("records")
    b = bootstrap_cell(rows, level=90, n_boot=200, rng=np.random.default_rng(1))
    assert b["auc"] == pytest.approx((0.8, 0.8)) and b["ep_p90"] == pytest.approx((0.1, 0.1))
    with pytest.raises(UserError, match="confidence level"):
        bootstrap_cell(rows, level=100, rng=np.random.default_rng(1))


# ------------------------------------------------------------------------------------------- formats
def test_latex_and_html_bold_cells(grid):
    t = leaderboard(results_frame(iter_results(grid)), by=["descriptor", "ff3d"])
    best = t[t.dataset == "synthetic-indoor"]["auc"].max()
    assert f"\\textbf{{{best:.3f}}}" in render(t, "latex", by=["descriptor", "ff3d"])
    assert f"<b>{best:.3f}</b>" in render(t, "html", by=["descriptor", "ff3d"])


# ---------------------------------------------------------------------------------------------- plots
def _png(path):
    import matplotlib.image as mpimg

    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    return img


def test_recall_curve_integrates_to_the_closed_form_auc():
    rng = np.random.default_rng(3)
    ep, et = rng.exponential(0.3, 500), rng.exponential(3.0, 500)
    lam = np.linspace(0, 1, 20001)
    curve = recall_curve(ep, et, 0.5, 5.0, lam)
    assert np.all(np.diff(curve) >= 0) and curve[-1] == pytest.approx(np.mean((ep <= 0.5) & (et <= 5.0)))
    assert np.trapezoid(curve, lam) == pytest.approx(auc(ep, et, 0.5, 5.0), abs=1e-3)


def test_plots_are_images_of_the_expected_size_with_data_drawn(grid, tmp_path):
    runs = list(iter_results(grid))
    one = [r for r in runs if r.run["dataset"] == "synthetic-indoor" and r.run["query"] == "q1"]
    p = plot_trajectory(one[0], tmp_path / "traj.png")
    img = _png(p)
    assert img.shape[:2] == (480, 640)
    assert img[..., :3].std() > 0.05  # not blank
    # the data region really varies: the centre third of the image is not one colour
    h, w = img.shape[:2]
    assert img[h // 3:2 * h // 3, w // 4:w // 2, :3].std() > 0.01
    seed0 = [r for r in one if r.run["seed"] == 0]
    p = plot_errors_over_frames(seed0, tmp_path / "err.png", fields=["descriptor", "ff3d"])
    assert _png(p).shape[:2] == (400, 800)
    with pytest.raises(UserError, match="one query"):
        plot_errors_over_frames(runs, tmp_path / "bad.png")
    p = plot_recall(runs, tmp_path / "recall.svg", fields=["descriptor", "ff3d"])
    svg = p.read_text()
    assert svg.lstrip().startswith("<?xml") and "</svg>" in svg and "AUC" in svg
    rows = results_frame(runs).assign(**{"config.filter.n_particles": lambda d: np.where(d["seed"] == 0, 100, 200)})
    p = plot_sweep(rows.to_dict("records"), "config.filter.n_particles", tmp_path / "sweep.png", group="descriptor")
    assert _png(p).std() > 0.05
    with pytest.raises(UserError, match="nothing is swept"):
        plot_sweep(results_frame(runs).assign(x=1).to_dict("records"), "x", tmp_path / "s.png")
    with pytest.raises(UserError, match=".png or .svg"):
        plot_trajectory(one[0], tmp_path / "traj.jpg")


def test_plot_cli(grid, tmp_path):
    proc = run_bench("plot", "recall", grid, "--where", "descriptor=d1", "-o", tmp_path / "r.png")
    assert proc.returncode == 0, proc.stderr
    assert _png(tmp_path / "r.png").std() > 0.05
    proc = run_bench("plot", "trajectory", grid, "-o", tmp_path / "t.png")
    assert proc.returncode == 2 and "narrow with --where" in proc.stderr


# --------------------------------------------------------------------------------------------- report
class _Refs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs = []

    def handle_starttag(self, tag, attrs):
        for k, v in attrs:
            if k in ("src", "href"):
                self.refs.append(v)


def test_report_references_only_files_that_exist(grid, tmp_path):
    out = tmp_path / "site" / "report.html"
    proc = run_bench("report", grid, "-o", out)
    assert proc.returncode == 0, proc.stderr
    page = out.read_text()
    parser = _Refs()
    parser.feed(page)
    assert len(parser.refs) >= 4
    for ref in parser.refs:
        assert not re.match(r"[a-z]+://", ref), ref  # offline: nothing from the network
        assert (out.parent / ref).is_file(), ref
    assert 'name="viewport"' in page and "AUC<sub>avg</sub>" in page and "<table>" in page
    assert "different tolerances" in page


def test_empty_results_and_unknown_schema_are_clear(tmp_path):
    (tmp_path / "empty").mkdir()
    proc = run_bench("report", tmp_path / "empty")
    assert proc.returncode == 2 and "no results found" in proc.stderr
    bad = tmp_path / "bad" / "run1"
    bad.mkdir(parents=True)
    (bad / "result.json").write_text(json.dumps({"schema": 99}))
    proc = run_bench("leaderboard", tmp_path / "bad", "--matrix", "descriptor,ff3d")
    assert proc.returncode == 2 and "unsupported result schema 99" in proc.stderr


def test_where_seed_keeps_deterministic_runs(tmp_path):
    out = tmp_path / "r"
    _write(out, "ours", "d", "f", "synthetic-indoor", "q", 0, *_errors(1))
    _write(out, "ours", "d", "f", "synthetic-indoor", "q", 1, *_errors(2))
    _write(out, "vpr-ff3d", "d", "f", "synthetic-indoor", "q", None, *_errors(3))
    proc = run_bench("plot", "errors", out, "--where", "seed=0", "-o", tmp_path / "e.svg")
    assert proc.returncode == 0, proc.stderr
    svg = (tmp_path / "e.svg").read_text()
    assert "vpr-ff3d" in svg and "ours" in svg
