"""Metrics of sec:experiments:metrics and the paper's aggregation."""

import numpy as np
import pytest

from topobench.metrics import aggregate, auc, pose_errors, recall, summarize


def test_pose_errors_closed_form():
    est = np.array([[0, 0, 0.0], [3, 4, np.pi - 0.1]])
    gt = np.array([[0, 0, 0.0], [0, 0, -np.pi + 0.1]])
    ep, eth = pose_errors(est, gt)
    np.testing.assert_allclose(ep, [0, 5])
    np.testing.assert_allclose(eth, [0, np.degrees(0.2)])


@pytest.mark.parametrize("seed", range(5))
def test_auc_equals_numeric_integral(seed):
    rng = np.random.default_rng(seed)
    ep = rng.exponential(0.3, 200)
    eth = rng.exponential(3.0, 200)
    lam = np.linspace(0, 1, 20001)
    numeric = np.trapezoid([recall(ep, eth, l * 0.5, l * 5.0) for l in lam], lam)
    assert auc(ep, eth, 0.5, 5.0) == pytest.approx(numeric, abs=1e-3)


def test_recall_and_auc_hand_worked():
    ep = np.array([0.0, 0.25, 1.0])
    eth = np.array([0.0, 1.0, 0.0])
    assert recall(ep, eth, 0.5, 5.0) == pytest.approx(2 / 3)
    # m = [0, 0.5, 2] → contributions [1, 0.5, 0]
    assert auc(ep, eth, 0.5, 5.0) == pytest.approx(0.5)
    s = summarize(ep, eth, 0.5, 5.0)
    assert s["ep_median"] == pytest.approx(0.25) and s["n_frames"] == 3


def test_aggregation_hand_computed():
    runs = [
        # dataset A, query q1: seeds 0,1 -> mean auc 0.5; q2: one seed 0.9 -> dataset mean 0.7
        {"method": "ours", "dataset": "A", "query": "q1", "seed": 0, "auc": 0.4, "ep_mean": 1.0},
        {"method": "ours", "dataset": "A", "query": "q1", "seed": 1, "auc": 0.6, "ep_mean": 3.0},
        {"method": "ours", "dataset": "A", "query": "q2", "seed": 0, "auc": 0.9, "ep_mean": 0.0},
        # dataset B: 0.1
        {"method": "ours", "dataset": "B", "query": "q", "seed": 0, "auc": 0.1, "ep_mean": 100.0},
        {"method": "vpr", "dataset": "A", "query": "q1", "seed": None, "auc": 0.2, "ep_mean": 2.0},
    ]
    agg = aggregate(runs, keys=("auc", "ep_mean"))
    assert agg[("ours", "A")]["auc"] == pytest.approx(0.7)
    assert agg[("ours", "A")]["ep_mean"] == pytest.approx(1.0)  # (2 + 0) / 2
    assert agg[("ours", "B")]["ep_mean"] == pytest.approx(100.0)
    assert agg[("ours", "*")]["auc_avg"] == pytest.approx(0.4)  # (0.7 + 0.1) / 2
    assert "ep_mean" not in agg[("ours", "*")]  # metres are never averaged across datasets
    assert agg[("vpr", "A")]["n_runs"] == 1
