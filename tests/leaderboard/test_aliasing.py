"""The perceptual-aliasing case study: episode selection from ground truth + VPR (hand-worked cases), the
window statistics (`bench aliasing` end to end: tests/cli/test_aliasing.py)."""

import numpy as np
import pandas as pd
import pytest

from topobench.leaderboard import aliasing as A


def test_episodes_bridge_short_gaps_and_keep_long_runs():
    flags = np.zeros(40, bool)
    flags[[2, 3, 4, 6, 7]] = True      # one gap of 1 → bridged: 2–7 (5 aliased)
    flags[[12, 13]] = True             # too short (2 < 3)
    flags[[20, 21, 22, 26, 27, 28]] = True   # gap of 3 > max_gap 2 → two episodes 20–22 and 26–28
    flags[[38, 39]] = True
    eps = A.find_episodes(flags, min_length=3, max_gap=2, context=5)
    assert [(e.start, e.end, e.n_aliased) for e in eps] == [(2, 7, 5), (20, 22, 3), (26, 28, 3)]
    assert eps[0].window == (0, 12) and eps[1].window == (15, 27) and eps[0].length == 6
    assert A.find_episodes(np.zeros(5, bool)) == []
    tail = A.find_episodes(flags, min_length=2, max_gap=0, context=5)
    assert (38, 39) in [(e.start, e.end) for e in tail] and [e for e in tail if e.start == 38][0].window == (33, 39)


def test_aliased_frames_on_a_hand_built_map():
    # map: 10 frames 1 m apart along x, heading 0; descriptors: one-hot of the frame index
    map_poses = np.c_[np.arange(10.0), np.zeros(10), np.zeros(10)]
    map_desc = np.eye(10, dtype=np.float32)
    # queries: at x = 0, 3, 5.2, 20 (no map frame near), and at x = 7 looking backwards (yaw π: not nearby)
    qp = np.array([[0.0, 0, 0], [3.0, 0, 0], [5.2, 0, 0], [20.0, 0, 0], [7.0, 0, np.pi]])
    qd = np.zeros((5, 10), np.float32)
    qd[0, 0] = 1      # retrieves itself: fine
    qd[1, 8] = 1      # at x = 3 but looks like x = 8: aliased
    qd[2, 5] = 1      # 0.2 m from frame 5 and retrieves it: fine
    qd[3, 3] = 1      # nothing within tolerance: not aliased (no nearby image)
    qd[4, 7] = 1      # retrieved frame 7 has the wrong heading: no nearby image either
    f = A.aliased_frames(map_poses, map_desc, qp, qd, k=1, tolerance=(0.5, 5.0))
    assert f["nearby"].tolist() == [True, True, True, False, False]
    assert f["retrieved_ok"].tolist() == [True, False, True, False, False]
    assert f["aliased"].tolist() == [False, True, False, False, False]
    assert f["retrieved"][1].tolist() == [8] and f["nearest_retrieved_m"][1] == pytest.approx(5.0)
    # the stricter variant: 5 m away passes a 4 m floor, not a 6 m one
    assert A.aliased_frames(map_poses, map_desc, qp, qd, 1, (0.5, 5.0), min_distance=4.0)["aliased"][1]
    assert not A.aliased_frames(map_poses, map_desc, qp, qd, 1, (0.5, 5.0), min_distance=6.0)["aliased"][1]
    # with k = 2 the true neighbour (second most similar) is among the retrieved: not aliased
    qd2 = qd.copy()
    qd2[1] = 0
    qd2[1, [8, 3]] = [1.0, 0.5]
    assert A.aliased_frames(map_poses, map_desc, qp, qd2, 2, (0.5, 5.0))["aliased"][1] == np.False_


def test_window_stats_and_summary():
    frames = pd.DataFrame({"index": np.arange(10), "e_p": np.arange(10, dtype=float),
                           "e_theta_deg": np.arange(10, dtype=float) * 2})
    s = A.window_stats(frames, (2, 6))   # e_p 2..6
    assert s == {"ep_median": 4.0, "ep_p90": pytest.approx(5.6), "eth_median": 8.0, "frames": 5}

    class R:
        def __init__(self, method, seed, shift):
            self.run = {"method": method, "seed": seed}
            self.frames = frames.assign(e_p=frames.e_p + shift)

    ep = A.Episode(3, 5, 3, (2, 6))
    rows = A.summarise([R("ours", 0, 0.0), R("ours", 1, 2.0), R("vpr-ff3d", None, 1.0)], ep)
    assert [(r["method"], r["runs"]) for r in rows] == [("ours", 2), ("vpr-ff3d", 1)]
    assert rows[0]["ep_median"] == pytest.approx(5.0) and rows[1]["ep_median"] == pytest.approx(5.0)
