"""Leaderboard over hand-made result fixtures: aggregation, bold/underline, formats."""

import io
import json

import pandas as pd
import pytest

from tests.conftest import run_bench
from topobench.harness.store.results import RunResult, iter_results, make_run, write_result
from topobench.leaderboard.table import leaderboard, render, results_frame


def _write(out, method, query, seed, auc, ep, size, dataset="synthetic-indoor"):
    run = make_run(method, "densevlad", None if method == "allom" else "opencv-sfm", dataset, query, seed, {})
    metrics = {"ep_mean": ep, "ep_median": ep, "ep_p90": 2 * ep, "eth_mean": 1.0, "eth_median": 1.0,
               "eth_p90": 2.0, "auc": auc, "map_size_mib": size, "n_frames": 10}
    write_result(out, RunResult(run, metrics, {"total_s": 1.0}, {}), pd.DataFrame({"index": [0]}))


@pytest.fixture
def results(tmp_path):
    out = tmp_path / "results"
    _write(out, "ours", "night", 0, 0.5, 0.10, 50.0)
    _write(out, "ours", "night", 1, 0.7, 0.30, 50.0)
    _write(out, "ours", "sunny", 0, 0.3, 0.20, 50.0)
    _write(out, "vpr-ff3d", "night", None, 0.4, 0.05, 100.0)
    _write(out, "vpr-ff3d", "sunny", None, 0.2, 0.15, 100.0)
    _write(out, "allom", "night", 0, 0.1, 3.0, 5.0)
    _write(out, "allom", "sunny", 0, 0.1, 2.0, 5.0)
    return out


def test_aggregation_matches_hand_computation(results):
    t = leaderboard(results_frame(iter_results(results)))
    ours = t[t.method == "ours"].iloc[0]
    assert ours.auc == pytest.approx(((0.5 + 0.7) / 2 + 0.3) / 2)      # seeds → query → dataset
    assert ours.ep_mean == pytest.approx(((0.1 + 0.3) / 2 + 0.2) / 2)
    assert ours.runs == 3 and ours.queries == 2 and ours.incomplete  # night has 2 seeds, sunny 1
    vpr = t[t.method == "vpr-ff3d"].iloc[0]
    assert vpr.auc == pytest.approx(0.3) and not vpr.incomplete


def test_bold_and_underline_cells(results):
    md = render(leaderboard(results_frame(iter_results(results))), "markdown")
    rows = {line.split("|")[2].strip(): line for line in md.splitlines() if line.startswith("| synthetic")}
    assert "**0.450**" in rows["ours"]          # best AUC: ((0.5 + 0.7) / 2 + 0.3) / 2
    assert "**0.100**" in rows["vpr-ff3d"]      # best mean position error
    assert "**5.0**" in rows["allom"]           # smallest map overall
    assert "<u>50.0</u>" in rows["ours"]        # smallest among methods that keep images
    assert "<u>" not in rows["vpr-ff3d"] and "<u>" not in rows["allom"]
    assert "mix query sequences with different numbers of seeds" in md


def test_csv_and_json_round_trip(results):
    t = leaderboard(results_frame(iter_results(results)))
    back = pd.read_csv(io.StringIO(render(t, "csv")))
    pd.testing.assert_frame_equal(back[["method", "auc"]], t[["method", "auc"]], check_dtype=False)
    js = pd.DataFrame(json.loads(render(t, "json")))
    assert js["auc"].tolist() == pytest.approx(t["auc"].tolist())


def test_cli_formats_and_filters(results):
    for fmt in ("markdown", "latex", "csv", "json", "html"):
        proc = run_bench("leaderboard", results, "--format", fmt)
        assert proc.returncode == 0, proc.stderr
    proc = run_bench("leaderboard", results, "--where", "method=ours", "--format", "json")
    assert [r["method"] for r in json.loads(proc.stdout)] == ["ours"]
    proc = run_bench("leaderboard", results, "--by", "method,query", "--format", "json")
    assert len(json.loads(proc.stdout)) == 6
    proc = run_bench("leaderboard", results, "--by", "nonsense")
    assert proc.returncode == 2 and "no such field" in proc.stderr
