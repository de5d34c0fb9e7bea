"""The COLD-Freiburg adapter on fixtures in its exact native format (tests/datasets/fixtures.py)."""

import numpy as np
import pytest

from tests.conftest import run_bench
from tests.datasets.fixtures import assert_odometry_composes_to_ground_truth, write_cold, write_cold_sequence
from topobench.datasets.cold import ColdDataset, parse_image_name
from topobench.geometry import se2
from topobench.harness.errors import UserError


@pytest.fixture
def cold(tmp_path):
    truth = write_cold(tmp_path)
    return tmp_path, truth


def test_image_names_parse_tolerantly():
    t, p = parse_image_name("t1152886489.631946_x0.200554_y0.000158_a0.000639.jpeg")
    assert t == pytest.approx(1152886489.631946, abs=1e-7) and p.tolist() == [0.200554, 0.000158, 0.000639]
    assert parse_image_name("t1152889564.947042_x0.200000_y-0.000000_a0.000000.jpeg")[1][1] == 0.0
    assert parse_image_name("t1.5_x0.3068230_y-0.0158034_a-0.0096662.jpeg")[1][2] == pytest.approx(-0.0096662)
    assert parse_image_name("t1.5_x0.762576_y-4.34677_a1.36297.jpeg")[1][1] == pytest.approx(-4.34677)
    for bad in ("t1.5_x0.1_y0.2_a0.3.jpg", "t1.5_xnan_y0.2_a0.3.jpeg", "x0.1_y0.2_a0.3.jpeg", "t1.5_x1e-3_y0_a0.jpeg"):
        assert parse_image_name(bad) is None, bad


def test_frames_poses_timestamps_and_yaw_convention(cold):
    root, truth = cold
    ds = ColdDataset(data_root=str(root), split="aliasing")
    (m,), (q,) = ds.map_sequences(), ds.query_sequences()
    assert m.name == "seq2_cloudy2" and q.name == "seq2_cloudy1" and len(m) == 12 and len(q) == 12
    t, poses = truth["seq2_cloudy2"]
    np.testing.assert_allclose([f.timestamp for f in m.frames], t, atol=1e-6)
    np.testing.assert_allclose(m.poses, poses, atol=1e-9)
    assert np.all(np.abs(m.poses[:, 2]) <= np.pi)
    # the fixture turns left (CCW) through ±π: yaw wraps from ≈ +π to ≈ −π
    assert m.poses[0, 2] > 2.5 and m.poses[-1, 2] < -2.5
    # CCW-positive yaw: the robot moves along its +x axis (direction of motion ≈ heading)
    d = np.diff(m.poses[:, :2], axis=0)
    motion = np.arctan2(d[:, 1], d[:, 0])
    assert np.abs(se2.wrap(motion - m.poses[:-1, 2])).max() < 0.05
    assert m.extras["labels"] == ["CR-A"] * 12
    assert m.intrinsics[0, 0] == pytest.approx(320 / np.tan(np.radians(68.9) / 2))
    assert m.frames[0].image_path.name.startswith("t1152886489.631946_")  # keys are the original names
    assert m.frames[0].load_image().shape == (48, 64, 3)


def test_noise_free_odometry_composes_to_the_ground_truth_motion(cold):
    root, _ = cold
    ds = ColdDataset(data_root=str(root), split="aliasing")
    for seq in ds.map_sequences() + ds.query_sequences():
        assert_odometry_composes_to_ground_truth(seq, atol_yaw=1e-5)
        np.testing.assert_array_equal(seq.frames[0].odometry, np.zeros(3))


def test_paper_split_needs_all_its_folders(cold):
    root, _ = cold
    with pytest.raises(UserError, match=r"no folder for sequence seq1_cloudy1 under .*freiburg.*found "
                                        r"cold-freiburg_part_a_seq2_cloudy1, seq1_night1, seq2_cloudy2"):
        ColdDataset(data_root=str(root)).map_sequences()
    ds = ColdDataset(data_root=str(root), map_sequences="seq2_cloudy2", query_sequences="seq1_night1,seq2_cloudy1")
    assert [q.name for q in ds.query_sequences()] == ["seq1_night1", "seq2_cloudy1"]
    assert ds.query("seq1_night1").poses[0, 1] == 0.0  # negative zero in the name


def test_no_data_root_says_how_to_give_one(monkeypatch, tmp_path):
    monkeypatch.delenv("TOPOBENCH_DATA_COLD", raising=False)
    with pytest.raises(UserError, match="--data-root DIR or set TOPOBENCH_DATA_COLD.*cas.kth.se/COLD"):
        ColdDataset().map_sequences()
    monkeypatch.setenv("TOPOBENCH_DATA_COLD", str(tmp_path / "nowhere"))
    with pytest.raises(UserError, match="nowhere is not a directory"):
        ColdDataset().map_sequences()


def test_malformed_lines_report_file_and_line(tmp_path):
    write_cold_sequence(tmp_path, "seq2_cloudy2")
    odom = tmp_path / "freiburg" / "seq2_cloudy2" / "odom_scans" / "odom.tdf"
    lines = odom.read_text().splitlines()
    lines[4] = lines[4].replace(" 2 0 6 ", " 2 0 6 oops ", 1)
    odom.write_text("\n".join(lines) + "\n")
    ds = ColdDataset(data_root=str(tmp_path), split="aliasing", query_sequences="seq2_cloudy2")
    with pytest.raises(UserError, match=r"odom.tdf:5: non-numeric field"):
        ds.map_sequences()
    odom.write_text("0 0 0 1152886489\n")
    with pytest.raises(UserError, match=r"odom.tdf:1: expected at least 12"):
        ColdDataset(data_root=str(tmp_path), split="aliasing", query_sequences="seq2_cloudy2").map_sequences()
    write_cold_sequence(tmp_path / "b", "seq2_cloudy2")
    places = tmp_path / "b" / "freiburg" / "seq2_cloudy2" / "localization" / "places.lst"
    places.write_text(places.read_text() + "just-one-field\n")
    with pytest.raises(UserError, match=r"places.lst:13: expected '<image name> <label>'"):
        ColdDataset(data_root=str(tmp_path / "b"), split="aliasing", query_sequences="seq2_cloudy2").map_sequences()


def test_bad_rows_and_files_are_skipped_with_a_count_printed(tmp_path, capsys):
    t, _ = write_cold_sequence(tmp_path, "seq2_cloudy2", n=20)
    seq = tmp_path / "freiburg" / "seq2_cloudy2"
    odom = seq / "odom_scans" / "odom.tdf"
    lines = odom.read_text().splitlines()
    lines[6] = " ".join(lines[6].split()[:8] + ["nan"] + lines[6].split()[9:])   # NaN pose
    lines.insert(10, lines[9])                                                   # duplicated timestamp
    del lines[-6:]                                                               # odometry ends early
    odom.write_text("\n".join(lines) + "\n")
    (seq / "std_cam" / "t1.000000_xnan_y0.0_a0.0.jpeg").write_bytes(b"")          # unparseable name
    places = seq / "localization" / "places.lst"
    places.write_text(places.read_text() + "t9.000000_x0.0_y0.0_a0.0.jpeg CR-A\n")  # no such image
    ds = ColdDataset(data_root=str(tmp_path), split="aliasing", query_sequences="seq2_cloudy2")
    (m,) = ds.map_sequences()
    err = capsys.readouterr().err
    assert "skipped 1 odometry rows with NaN" in err
    assert "skipped 1 odometry rows with duplicated or non-monotonic timestamps" in err
    assert "skipped 1 files in std_cam/ whose names are not" in err
    assert "skipped 1 places.lst entries without an image" in err
    assert "images outside the odometry coverage" in err
    assert 14 <= len(m) < 20 and np.all(np.diff([f.timestamp for f in m.frames]) > 0)


def test_bench_datasets_check(cold):
    root, _ = cold
    proc = run_bench("datasets", "check", "--dataset", "cold-aliasing", "--data-root", root)
    # the fixture's images are 64×48, not the 640×480 the default intrinsics describe: check decodes and says so
    assert proc.returncode == 0 and "image(s) not 640×480" in proc.stdout, proc.stderr
    proc = run_bench("datasets", "check", "--dataset", "cold-aliasing", "--data-root", root,
                     "--set", "dataset.width=64", "--set", "dataset.height=48")
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert "seq2_cloudy2" in out and "map" in out and "query" in out and "problems: none" in out
    row = next(line for line in out.splitlines() if line.startswith("seq2_cloudy2"))
    assert row.split()[2] == "12" and float(row.split()[4]) == pytest.approx(11 * 0.15, abs=0.006)
    proc = run_bench("datasets", "check", "--dataset", "cold", "--data-root", root)
    assert proc.returncode == 2 and "no folder for sequence seq1_cloudy1" in proc.stderr
