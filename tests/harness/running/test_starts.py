"""``evaluation.starts=K`` (topobench.harness.running.evaluation): K evenly spread start frames per query, each a
fresh localisation whose first frame initialises and is not scored; metrics are the mean over starts; a stateless
method is localised once and each start scores its own frames of that pass. On the synthetic world and on the
real-format fixtures of tests/datasets."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tests.datasets.fixtures import write_4seasons, write_cold, write_robotcar_sdk, write_robotcar_traversal
from topobench.harness.errors import UserError
from topobench.harness.host.registry import build_registry
from topobench.harness.running.evaluation import start_frames
from topobench.harness.running.runner import RunSpec, execute_run
from topobench.harness.store.cache import Cache
from topobench.metrics import SUMMARY_KEYS

SMALL = {"dataset.route_fraction": "0.12"}


@pytest.mark.parametrize("n, k, want", [(10, 1, [0]), (10, 2, [0, 5]), (10, 3, [0, 3, 6]), (9, 4, [0, 2, 4, 6]),
                                        (4, 2, [0, 2]), (3, 2, [0, 1])])
def test_start_frames_are_spread_evenly(n, k, want):
    assert start_frames(n, k) == want


@pytest.mark.parametrize("n, k", [(10, 0), (5, 5), (3, 3), (19, 25)])
def test_too_many_starts_is_a_one_line_user_error(n, k):
    with pytest.raises(UserError) as e:
        start_frames(n, k)
    assert "evaluation.starts" in str(e.value) and "\n" not in str(e.value)


def _check_starts(r, k: int) -> pd.DataFrame:
    """The frames table and metrics of a K-start result obey the protocol; returns the frames."""
    f = r.frames
    assert sorted(f["start"].unique()) == list(range(k))
    firsts = []
    for s in range(k):
        rows = f[f["start"] == s]
        assert not bool(rows["evaluated"].iloc[0]) and rows["evaluated"].iloc[1:].astype(bool).all()
        assert rows["index"].is_monotonic_increasing and rows["index"].iloc[-1] == f["index"].max()
        firsts.append(int(rows["index"].iloc[0]))
        assert r.metrics[f"start{s}.frame"] == firsts[-1]
        assert r.metrics[f"start{s}.n_frames"] == len(rows) - 1
    assert firsts == sorted(firsts) and len(set(firsts)) == k
    for key in SUMMARY_KEYS:   # run → start: the equal-weight mean of the starts
        assert r.metrics[key] == pytest.approx(np.mean([r.metrics[f"start{s}.{key}"] for s in range(k)]))
    assert r.metrics["n_frames"] == int(f["evaluated"].astype(bool).sum()) and r.metrics["starts"] == k
    assert r.run["config"]["evaluation"] == {"starts": k}
    return f


def test_ours_from_three_starts_on_the_synthetic_world(tmp_path):
    reg = build_registry(entry_points=False)
    one = execute_run(RunSpec("ours", "densevlad", "opencv-sfm", "synthetic-indoor", "night", 0, SMALL),
                      out_dir=tmp_path / "one", cache=Cache(tmp_path / "c"), registry=reg)
    three = execute_run(RunSpec("ours", "densevlad", "opencv-sfm", "synthetic-indoor", "night", 0,
                                {**SMALL, "evaluation.starts": "3"}),
                        out_dir=tmp_path / "three", cache=Cache(tmp_path / "c"), registry=reg)
    f = _check_starts(three, 3)
    # one start is the paper's protocol, and the first of three starts is that same pass, number for number
    assert "evaluation" not in one.run["config"] and (one.frames["start"] == 0).all()
    s0 = f[f["start"] == 0]
    np.testing.assert_array_equal(s0[["x", "y", "yaw"]].to_numpy(), one.frames[["x", "y", "yaw"]].to_numpy())
    assert one.metrics["auc"] == three.metrics["start0.auc"]
    # a stateful method localises each start afresh: its frames (and the latency denominator) add up
    assert three.timing["n_query_frames"] == len(f)
    assert (Path(three.path) / "frames.csv").exists() and "start" in pd.read_csv(Path(three.path) / "frames.csv")


def test_a_stateless_method_is_localised_once_and_scored_per_start(tmp_path):
    reg = build_registry(entry_points=False)
    r = execute_run(RunSpec("vpr-ff3d", "densevlad", "opencv-sfm", "synthetic-indoor", "night", None,
                            {**SMALL, "evaluation.starts": "4"}),
                    out_dir=tmp_path, cache=Cache(tmp_path / "c"), registry=reg)
    f = _check_starts(r, 4)
    s0 = f[f["start"] == 0].set_index("index")
    assert r.timing["n_query_frames"] == len(s0)       # one pass
    for s in range(1, 4):
        rows = f[f["start"] == s].set_index("index")
        np.testing.assert_array_equal(rows[["x", "y", "yaw"]].to_numpy(), s0.loc[rows.index, ["x", "y", "yaw"]])


def _cold(root):
    write_cold(root)
    return "cold-aliasing", {"dataset.data_root": str(root)}


def _4seasons(root):
    write_4seasons(root)
    return "4seasons", {"dataset.data_root": str(root), "dataset.map_recordings": "1", "dataset.query_recordings": "3"}


def _robotcar(root):
    write_robotcar_sdk(root)
    a, b = "2015-03-03-11-31-36", "2015-08-12-15-04-18"
    write_robotcar_traversal(root, a, n=25)
    write_robotcar_traversal(root, b, n=25, t0=1439391858000000, rtk=False)
    return "robotcar", {"dataset.data_root": str(root), "dataset.map_sequences": a, "dataset.query_sequences": b}


@pytest.mark.parametrize("make", [_cold, _4seasons, _robotcar])
def test_starts_on_the_real_format_fixtures(tmp_path, make):
    name, sets = make(tmp_path / "data")
    reg = build_registry(entry_points=False)
    query = reg.create("dataset", name, **{k.split(".", 1)[1]: v for k, v in sets.items()}).query_sequences()[0]
    r = execute_run(RunSpec("allom", "effnet-gem", None, name, query.name, 0, {**sets, "evaluation.starts": "2"}),
                    out_dir=tmp_path / "r", cache=Cache(tmp_path / "c"), registry=reg)
    _check_starts(r, 2)
