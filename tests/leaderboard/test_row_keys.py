"""Leaderboards never merge what differs: one row per method × descriptor × FF3D model × differing config value;
seeds and queries are aggregated over; ``--merge`` is explicit and says what it merged."""

import pandas as pd
import pytest

from tests.conftest import run_bench
from topobench.harness.errors import UserError
from topobench.harness.store.results import RunResult, iter_results, make_run, write_result
from topobench.leaderboard.table import leaderboard, merged_note, render, results_frame


def _write(out, method, descriptor, ff3d, query, seed, auc, alpha=0.7):
    config = {"core": {"filter": {"alpha": alpha, "n_particles": 200}}, "dataset": {"root": f"/tmp/{seed}"}}
    run = make_run(method, descriptor, ff3d, "synthetic-indoor", query, seed, config)
    metrics = {"ep_mean": 1 - auc, "ep_median": 1 - auc, "ep_p90": 2.0, "eth_mean": 1.0, "eth_median": 1.0,
               "eth_p90": 2.0, "auc": auc, "map_size_mib": 1.0, "n_frames": 10}
    write_result(out, RunResult(run, metrics, {"total_s": 1.0}, {}), pd.DataFrame({"index": [0]}))


@pytest.fixture
def mixed(tmp_path):
    """ours with two descriptors, two FF3D models and an alpha override, two queries and two seeds each."""
    out = tmp_path / "results"
    for q in ("night", "sunny"):
        for s in (0, 1):
            _write(out, "ours", "effnet-gem", "opencv-sfm", q, s, 0.68)
            _write(out, "ours", "densevlad", "opencv-sfm", q, s, 0.09)
            _write(out, "ours", "effnet-gem", "colmap", q, s, 0.40)
            _write(out, "ours", "effnet-gem", "opencv-sfm", q, s, 0.50, alpha=0.9)
            _write(out, "allom", "effnet-gem", None, q, s, 0.01)
    return out


def test_one_row_per_combination(mixed):
    t = leaderboard(results_frame(iter_results(mixed)))
    assert t.attrs["row_keys"] == ["method", "descriptor", "ff3d", "config"]
    rows = {(r.method, r.descriptor, r.ff3d, r.config): r for r in t.itertuples()}
    assert len(rows) == 5 and len(t) == 5
    assert rows[("ours", "effnet-gem", "opencv-sfm", "filter.alpha=0.7")].auc == pytest.approx(0.68)
    assert rows[("ours", "effnet-gem", "opencv-sfm", "filter.alpha=0.9")].auc == pytest.approx(0.50)
    assert rows[("ours", "densevlad", "opencv-sfm", "")].auc == pytest.approx(0.09)
    assert rows[("ours", "effnet-gem", "colmap", "")].auc == pytest.approx(0.40)
    assert all(r.runs == 4 and r.queries == 2 and r.seeds == 2 for r in t.itertuples())   # seeds × queries
    # where the data lived (dataset.root differs per seed) splits nothing
    assert not any("dataset.root" in c for c in t["config"])


def test_no_config_column_when_nothing_differs(mixed, tmp_path):
    only = tmp_path / "only"
    for s in (0, 1):
        _write(only, "ours", "effnet-gem", "opencv-sfm", "night", s, 0.5)
    t = leaderboard(results_frame(iter_results(only)))
    assert t.attrs["row_keys"] == ["method", "descriptor", "ff3d"] and len(t) == 1


def test_merge_is_explicit_and_said(mixed):
    t = leaderboard(results_frame(iter_results(mixed)), merge=["descriptor"])
    assert "descriptor" not in t.attrs["row_keys"]
    ours = t[(t.method == "ours") & (t.ff3d == "colmap")]
    assert len(ours) == 1
    assert merged_note(t) == "merged (--merge): descriptor over densevlad, effnet-gem"
    plain = t[(t.method == "ours") & (t.ff3d == "opencv-sfm")]
    assert len(plain) == 2                         # the alpha override still splits


def test_seed_and_start_are_never_row_keys(mixed):
    df = results_frame(iter_results(mixed))
    for key in ("seed", "start"):
        with pytest.raises(UserError, match="aggregates over seeds"):
            leaderboard(df, by=[key])
    with pytest.raises(UserError, match="--merge query"):
        leaderboard(df, merge=["query"])


def test_allom_without_ff3d_shows_a_dash(mixed):
    text = render(leaderboard(results_frame(iter_results(mixed))), "markdown")
    allom = next(line for line in text.splitlines() if "| allom" in line)
    assert "| –" in allom and "nan" not in text and "None" not in text


def test_cli_rows_and_merge(mixed):
    proc = run_bench("leaderboard", mixed)
    assert proc.returncode == 0, proc.stderr
    assert sum(line.startswith("| synthetic-indoor") for line in proc.stdout.splitlines()) == 5
    merged = run_bench("leaderboard", mixed, "--merge", "descriptor,config")
    assert merged.returncode == 0, merged.stderr
    assert "merged (--merge): descriptor over densevlad, effnet-gem; config over filter.alpha=0.7, filter.alpha=0.9" \
        in merged.stdout
    assert sum(line.startswith("| synthetic-indoor") for line in merged.stdout.splitlines()) == 3
