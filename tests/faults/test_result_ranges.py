"""Issue 29, stored results: a metric outside its range (an AUC above 1, a negative error, a 400-digit integer,
a non-finite tolerance) is a malformed file, refused by every reader with one line naming the file and the key;
before, ``ep_mean = -3`` was rendered in bold as the best."""

from __future__ import annotations

import contextlib
import json
import os
import signal

import numpy as np
import pandas as pd
import pytest

from tests.faults.conftest import one_line_error
from topobench.harness.store.results import RunResult, make_run, write_result
from topobench.metrics import summarize


def _run(out, method: str, seed: int):
    rng = np.random.default_rng(seed)
    n = 21
    e_p, e_th = rng.exponential(0.2, n), rng.exponential(2.0, n)
    frames = pd.DataFrame({"index": np.arange(n), "x": e_p, "y": 0.0, "yaw": 0.0, "gt_x": 0.0, "gt_y": 0.0,
                           "gt_yaw": 0.0, "e_p": e_p, "e_theta_deg": e_th, "evaluated": True})
    metrics = summarize(e_p, e_th, 0.5, 5.0) | {"map_size_mib": 1.0, "tolerance_r": 0.5, "tolerance_delta": 5.0}
    run = make_run(method, "d", "f", "synthetic-indoor", "q", seed, {})
    return write_result(out, RunResult(run, metrics, {"total_s": 1.0, "n_query_frames": n}, {}), frames)


BAD = {
    "auc-above-1": ("metrics", "auc", 7.5),
    "auc-negative": ("metrics", "auc", -0.1),
    "negative-error": ("metrics", "ep_mean", -3.0),
    "negative-angle": ("metrics", "eth_median", -1.0),
    "angle-over-180": ("metrics", "eth_p90", 540.0),
    "400-digit-integer": ("metrics", "n_frames", 10 ** 400),
    "fractional-frame-count": ("metrics", "n_frames", 20.5),
    "negative-map-size": ("metrics", "map_size_mib", -1.0),
    "zero-tolerance": ("metrics", "tolerance_r", 0.0),
    "infinite-tolerance": ("metrics", "tolerance_delta", float("inf")),
    "huge-other-metric": ("metrics", "fallback", 10 ** 400),
    "negative-count": ("metrics", "fallback", -2),
    "nan-other-metric": ("metrics", "metric_failed", float("nan")),
    "negative-time": ("timing", "total_s", -5.0),
    "infinite-time": ("timing", "ff3d_s", float("inf")),
    "huge-time": ("timing", "filter_s", 10 ** 400),
    "huge-seed": ("run", "seed", 10 ** 400),
    "negative-seed": ("run", "seed", -5),
}


@pytest.mark.parametrize("case", list(BAD))
@pytest.mark.parametrize("cmd", ["leaderboard", "report"])
def test_an_out_of_range_value_is_refused_in_one_line(tmp_path, bench, case, cmd):
    out = tmp_path / "results"
    _run(out, "good", 1)
    path = _run(out, "bad", 2) / "result.json"
    section, key, value = BAD[case]
    data = json.loads(path.read_text())
    data[section][key] = value
    path.write_text(json.dumps(data))       # json writes inf/nan as Infinity/NaN, as a careless writer would
    args = ["leaderboard", out] if cmd == "leaderboard" else ["report", out, "-o", tmp_path / "r.html"]
    line = one_line_error(bench(*args), 2, (str(path), f"{section}.{key}"))
    assert len(line) < 300, line


def test_values_at_the_ends_of_their_ranges_are_accepted(tmp_path, bench):
    out = tmp_path / "results"
    path = _run(out, "edge", 1) / "result.json"
    data = json.loads(path.read_text())
    data["metrics"].update(auc=1.0, ep_mean=0.0, eth_p90=180.0, fallback=0, map_size_mib=0.0)
    data["timing"]["filter_s"] = 0.0
    path.write_text(json.dumps(data))
    proc = bench("leaderboard", out)
    assert proc.returncode == 0, proc.stderr
    assert "1.000" in proc.stdout and "180.000" in proc.stdout


# ------------------------------------------------------------------------------- files that are not results
@contextlib.contextmanager
def deadline(seconds: int):
    """Turn a hang into a failure: SIGALRM interrupts a blocked read."""
    def expire(*_):
        raise TimeoutError(f"the reader hung for {seconds} s")

    old = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _replace(path, how: str) -> None:
    path.unlink()
    if how == "fifo":
        os.mkfifo(path)
    elif how == "dev-zero":
        path.symlink_to("/dev/zero")
    elif how == "huge":
        path.write_text(json.dumps({"schema": 1, "notes": ["x" * 1000] * 70_000}))


@pytest.mark.parametrize("how", ["fifo", "dev-zero", "huge"])
def test_a_result_json_that_is_no_regular_file_or_too_big_is_refused_unread(tmp_path, bench, how):
    path = _run(tmp_path / "results", "m", 1) / "result.json"
    _replace(path, how)
    with deadline(20):
        line = one_line_error(bench("leaderboard", tmp_path / "results"), 2, str(path))
    assert "not a regular file" in line or "MiB a result file may have" in line


def test_a_frames_table_that_is_a_fifo_is_refused(tmp_path, bench):
    run = _run(tmp_path / "results", "m", 1)
    _replace(run / "frames.csv", "fifo")
    with deadline(20):
        one_line_error(bench("plot", "trajectory", run, "-o", tmp_path / "t.png"), 2, ("frames.csv", "regular"))


def test_a_repeated_key_is_refused_not_resolved_silently(tmp_path, bench):
    path = _run(tmp_path / "results", "m", 1) / "result.json"
    path.write_text(path.read_text().replace('"auc":', '"auc": 0.01, "auc":', 1))
    one_line_error(bench("leaderboard", tmp_path / "results"), 2, ("'auc'", "appears twice"))


def test_a_long_name_gives_a_run_directory_that_fits_the_file_system(tmp_path):
    path = _run(tmp_path / "results", "m" * 300, 1)
    assert path.is_dir() and len(path.name) < 255
