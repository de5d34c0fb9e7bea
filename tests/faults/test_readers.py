"""Group 8 of issue 20: readers of stored results and of dataset files turn any malformed file into one line
naming it (exit 2); a result missing a metric is a named warning; datasets check decodes and size-checks
images and never crashes."""

from __future__ import annotations

import json
import math
import shutil

import cv2
import numpy as np
import pytest

from tests.datasets.fixtures import write_cold
from tests.faults.conftest import one_line_error


@pytest.fixture
def run_copy(baseline, tmp_path):
    run = next(p for p in baseline.iterdir() if (p / "result.json").exists())
    dst = tmp_path / "results" / run.name
    shutil.copytree(run, dst)
    return dst


def _edit(path, fn):
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


CORRUPT = {
    "binary": lambda p: p.write_bytes(bytes(range(256)) * 8),
    "deeply-nested": lambda p: p.write_text("[" * 100_000 + "]" * 100_000),
    "auc-is-text": lambda p: _edit(p, lambda d: d["metrics"].__setitem__("auc", "high")),
    "nan-metric": lambda p: _edit(p, lambda d: d["metrics"].__setitem__("ep_mean", math.nan)),
    "seed-is-text": lambda p: _edit(p, lambda d: d["run"].__setitem__("seed", "zero")),
    "metrics-is-list": lambda p: _edit(p, lambda d: d.__setitem__("metrics", [1, 2])),
    "empty": lambda p: p.write_text(""),
}


@pytest.mark.parametrize("fault", list(CORRUPT))
@pytest.mark.parametrize("cmd", ["leaderboard", "report", "plot-recall"])
def test_a_malformed_result_is_one_line_naming_it(run_copy, bench, fault, cmd):
    CORRUPT[fault](run_copy / "result.json")
    args = {"leaderboard": ["leaderboard"], "report": ["report", "-o", "rep.html"],
            "plot-recall": ["plot", "recall", "-o", "r.png"]}[cmd]
    one_line_error(bench(*args, run_copy.parent), 2, "result.json")


def test_leaderboard_of_a_file(bench, tmp_path):
    f = tmp_path / "notes.txt"
    f.write_text("x")
    one_line_error(bench("leaderboard", f), 2, "is a file")


def test_a_result_missing_a_metric_is_a_named_warning(run_copy, bench):
    _edit(run_copy / "result.json", lambda d: d["metrics"].pop("auc"))
    proc = bench("leaderboard", run_copy.parent)
    assert proc.returncode == 0, proc.stderr
    assert f"warning: {run_copy}: the result lacks auc" in proc.stderr and "–" in proc.stdout


@pytest.mark.parametrize("fault", ["binary", "text-in-a-number-column"])
def test_a_malformed_frames_table_is_one_line(run_copy, bench, fault):
    f = run_copy / "frames.csv"
    if fault == "binary":
        f.write_bytes(np.random.default_rng(0).bytes(3000))
    else:
        f.write_text(f.read_text().replace("\n1,", "\nabc,", 1) + "x,y\n")
    one_line_error(bench("plot", "trajectory", run_copy, "-o", "t.png"), 2, "frames.csv")


ODOM = {
    "one-row": lambda p: p.write_text(p.read_text().splitlines()[0] + "\n"),
    "all-nan-column": lambda p: p.write_text("\n".join(
        " ".join("nan" if i == 8 else v for i, v in enumerate(ln.split())) for ln in p.read_text().splitlines())),
    "random-bytes": lambda p: p.write_bytes(np.random.default_rng(1).bytes(4000)),
    "empty": lambda p: p.write_text(""),
    "short-rows": lambda p: p.write_text("1 2 3\n4 5 6\n"),
}


@pytest.mark.parametrize("fault", list(ODOM))
def test_datasets_check_on_a_malformed_cold_odometry(tmp_path, bench, fault):
    write_cold(tmp_path / "cold")
    ODOM[fault](tmp_path / "cold" / "freiburg" / "seq2_cloudy2" / "odom_scans" / "odom.tdf")
    one_line_error(bench("datasets", "check", "--dataset", "cold-aliasing", "--data-root", tmp_path / "cold"), 2,
                   "odom.tdf")


def test_datasets_check_on_binary_place_labels(tmp_path, bench):
    write_cold(tmp_path / "cold")
    (tmp_path / "cold" / "freiburg" / "seq2_cloudy2" / "localization" / "places.lst").write_bytes(b"\xff\xfe" * 50)
    one_line_error(bench("datasets", "check", "--dataset", "cold-aliasing", "--data-root", tmp_path / "cold"), 2,
                   "places.lst")


@pytest.mark.parametrize("fault", ["not-an-image", "wrong-size"])
def test_datasets_check_decodes_and_size_checks_images(tmp_path, bench, fault):
    write_cold(tmp_path / "cold")
    cam = tmp_path / "cold" / "freiburg" / "seq2_cloudy2" / "std_cam"
    img = sorted(cam.iterdir())[4]
    if fault == "not-an-image":
        img.write_bytes(b"these bytes are no JPEG")
    else:
        ok, buf = cv2.imencode(".jpeg", np.zeros((30, 40, 3), np.uint8))
        img.write_bytes(buf.tobytes())
    proc = bench("datasets", "check", "--dataset", "cold-aliasing", "--data-root", tmp_path / "cold",
                 "--set", "dataset.width=64", "--set", "dataset.height=48")
    assert proc.returncode == 0 and "problems: none" not in proc.stdout, proc.stdout
    want = "cannot be decoded" if fault == "not-an-image" else "not 64×48"
    line = next(ln for ln in proc.stdout.splitlines() if want in ln)
    assert "seq2_cloudy2" in line and img.name in line
