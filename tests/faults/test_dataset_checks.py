"""Dataset checks that see what they claim to (issue #29): duplicated or non-monotonic keyframe timestamps are
named by ``bench datasets check`` with file and line, and a one-frame query is named by the check and refused
by ``bench run`` with exit 2 before any run starts."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.datasets.fixtures import write_4seasons, write_cold_sequence
from tests.faults.conftest import one_line_error

DATE = "2020-03-26_13-32-55"


def _check_4seasons(bench, root: Path):
    return bench("datasets", "check", "--dataset", "4seasons", "--data-root", root, "--set",
                 "dataset.map_recordings=1", "--set", "dataset.query_recordings=3")


@pytest.fixture
def fs(tmp_path):
    root = tmp_path / "data"
    root.mkdir()
    write_4seasons(root)
    return root


def test_a_duplicated_keyframe_timestamp_in_times_txt_is_named_with_its_line(bench, fs):
    times = fs / f"recording_{DATE}" / "times.txt"
    lines = times.read_text().splitlines()
    # keyframes are the frames 0, 2, 4, …: give keyframe 2 (line 3) the timestamp of keyframe 0 (line 1)
    fid, _, exposure = lines[2].split()
    lines[2] = f"{fid} {lines[0].split()[1]} {exposure}"
    times.write_text("\n".join(lines) + "\n")
    proc = _check_4seasons(bench, fs)
    assert proc.returncode == 0, proc.stderr
    assert "problems: none" not in proc.stdout
    assert "duplicated or non-monotonic timestamp" in proc.stdout and "times.txt:3" in proc.stdout, proc.stdout


def test_a_non_monotonic_keyframe_timestamp_is_named(bench, fs):
    times = fs / f"recording_{DATE}" / "times.txt"
    lines = times.read_text().splitlines()
    fid, sec, exposure = lines[4].split()         # keyframe 4 goes back in time before keyframe 2
    lines[4] = f"{fid} {float(lines[1].split()[1]):.6f} {exposure}"
    times.write_text("\n".join(lines) + "\n")
    proc = _check_4seasons(bench, fs)
    assert "duplicated or non-monotonic timestamp" in proc.stdout and "times.txt:5" in proc.stdout, proc.stdout


def test_a_frame_id_listed_twice_in_times_txt_is_named(bench, fs):
    times = fs / f"recording_{DATE}" / "times.txt"
    lines = times.read_text().splitlines()
    times.write_text("\n".join(lines + [lines[2]]) + "\n")       # keyframe 2's row again, as the last line
    proc = _check_4seasons(bench, fs)
    assert f"times.txt:{len(lines) + 1}" in proc.stdout and "frame id listed twice" in proc.stdout, proc.stdout


@pytest.fixture
def one_frame_query(tmp_path) -> Path:
    """COLD's aliasing split whose query (seq2_cloudy1) keeps one image (its second image deleted)."""
    root = tmp_path / "cold"
    write_cold_sequence(root, "seq2_cloudy2", 12)
    write_cold_sequence(root, "seq2_cloudy1", 2, t0=1152890000.000321)
    sorted((root / "freiburg" / "seq2_cloudy1" / "std_cam").iterdir())[1].unlink()
    return root


def test_a_one_frame_query_is_named_by_check(bench, one_frame_query):
    proc = bench("datasets", "check", "--dataset", "cold-aliasing", "--data-root", one_frame_query,
                 "--set", "dataset.width=64", "--set", "dataset.height=48")
    assert proc.returncode == 0, proc.stderr
    assert "seq2_cloudy1: query with 1 frame(s); at least 2 are needed" in proc.stdout, proc.stdout


def test_a_one_frame_query_is_refused_by_run_with_exit_2(bench, one_frame_query, tmp_path):
    proc = bench("run", "--dataset", "cold-aliasing", "--data-root", one_frame_query, "--method", "vpr-ff3d",
                 "--descriptor", "densevlad", "--seeds", "0", "--workers", "1", "--out", tmp_path / "res")
    one_line_error(proc, 2, ("seq2_cloudy1", "1 frame(s)"))
    assert not (tmp_path / "res").exists() or not any((tmp_path / "res").iterdir())
