"""``--ci`` resamples starts too (``bootstrap_cell``: run → start → seed → query), and a one-start run draws
exactly what it drew before starts existed."""

import numpy as np
import pandas as pd
import pytest

from topobench.leaderboard.stats import bootstrap_cell, start_errors


def _run(path, starts, query="q"):
    """A run directory whose frames table holds ``starts``: a list of (e_p, e_θ) arrays, each start's first frame
    the unscored initialising one."""
    path.mkdir(parents=True)
    rows = []
    for s, (ep, et) in enumerate(starts):
        rows.append({"start": s, "e_p": 9.0, "e_theta_deg": 90.0, "evaluated": False})
        rows += [{"start": s, "e_p": a, "e_theta_deg": b, "evaluated": True} for a, b in zip(ep, et, strict=True)]
    pd.DataFrame(rows).to_csv(path / "frames.csv", index=False)
    return {"query": query, "path": str(path), "tolerance_r": 0.5, "tolerance_delta": 5.0, "run_id": path.name}


def test_start_errors_splits_the_scored_frames_by_start(tmp_path):
    r = _run(tmp_path / "a", [(np.full(3, 0.1), np.ones(3)), (np.full(2, 0.2), np.ones(2))])
    got = start_errors(r["path"])
    assert [e.tolist() for e, _ in got] == [[0.1] * 3, [0.2] * 2]


def test_starts_are_resampled(tmp_path):
    """Two starts with constant but different errors, one seed: frames and seeds give no spread, so the whole
    interval is the starts' — it runs from the better start's AUC to the worse one's."""
    r = _run(tmp_path / "a", [(np.full(20, 0.1), np.full(20, 1.0)), (np.full(20, 0.4), np.full(20, 1.0))])
    b = bootstrap_cell([r], level=90, n_boot=400, rng=np.random.default_rng(0))
    assert b["auc"] == pytest.approx((1 - 0.4 / 0.5, 1 - 0.1 / 0.5))
    assert b["ep_mean"] == pytest.approx((0.1, 0.4))


def test_one_start_draws_what_a_run_without_starts_drew(tmp_path):
    rng = np.random.default_rng(3)
    ep, et = rng.gamma(2, 0.2, 40), rng.gamma(2, 2.0, 40)
    with_col = _run(tmp_path / "a", [(ep, et)])
    f = pd.read_csv(tmp_path / "a" / "frames.csv").drop(columns="start")
    (tmp_path / "b").mkdir()
    f.to_csv(tmp_path / "b" / "frames.csv", index=False)
    without = {**with_col, "path": str(tmp_path / "b")}
    assert (bootstrap_cell([with_col], n_boot=300, rng=np.random.default_rng(1))
            == bootstrap_cell([without], n_boot=300, rng=np.random.default_rng(1)))
