"""The 4Seasons adapter on fixtures in its exact native format (tests/dataset_fixtures.py)."""

import numpy as np
import pytest

from tests.conftest import run_bench
from tests.dataset_fixtures import assert_odometry_composes_to_ground_truth, write_4seasons
from topobench.datasets.fourseasons import FourSeasonsDataset, read_gnss_poses, read_transformations
from topobench.geometry import se2
from topobench.harness.errors import UserError


@pytest.fixture
def fs(tmp_path):
    return tmp_path, write_4seasons(tmp_path)


def _ds(root, **kw):
    return FourSeasonsDataset(data_root=str(root), map_recordings=kw.get("map", "1"), query_recordings=kw.get("q", "3"))


def test_keyframe_ground_truth_in_enu_with_integer_ns_ids(fs):
    root, truth = fs
    ds = _ds(root)
    (m,), (q,) = ds.map_sequences(), ds.query_sequences()
    ids, poses = truth["2020-03-26_13-32-55"]
    assert m.frame_ids == ids and all(isinstance(i, int) and len(str(i)) == 19 for i in m.frame_ids)
    assert len(m) == 5  # 9 frames, every 2nd a keyframe: GT only where GNSSPoses has a row
    np.testing.assert_allclose(m.poses[:, :2], poses[:, :2], atol=1e-6)
    np.testing.assert_allclose(se2.wrap(m.poses[:, 2] - poses[:, 2]), 0, atol=1e-6)
    assert m.poses[:, 2].max() <= np.pi and m.poses[0, 2] > 2.9 and m.poses[-1, 2] < -2.8  # CCW, wrapped
    assert m.frames[1].timestamp == pytest.approx(ids[1] / 1e9, abs=1e-6)
    assert m.intrinsics[0, 0] == 50.1 and m.frames[0].load_image().shape == (40, 80, 3)
    # the query recording shares the ENU plane (same transform_e_gpsw here: identity re-projection)
    np.testing.assert_allclose(q.poses[:, :2], truth["2020-10-07_14-53-52"][1][:, :2], atol=1e-6)


def test_noise_free_vio_odometry_composes_to_the_ground_truth_motion(fs):
    root, _ = fs
    ds = _ds(root)
    for seq in ds.map_sequences() + ds.query_sequences():
        assert_odometry_composes_to_ground_truth(seq)


def test_native_parsers(fs):
    root, _ = fs
    rec = root / "recording_2020-03-26_13-32-55"
    tr = read_transformations(rec / "Transformations.txt")
    assert float(tr["GNSS scale"]) == pytest.approx(0.969397)
    assert tr["transform_e_gpsw"][0, 3] == pytest.approx(4172814.292643)
    np.testing.assert_allclose(tr["transform_w_gpsw"][:3, :3] @ tr["transform_w_gpsw"][:3, :3].T, np.eye(3), atol=1e-5)
    g = read_gnss_poses(rec / "GNSSPoses.txt")
    assert len(g) == 5 and all(s == pytest.approx(0.8) for _, s in g.values())


def test_recording_numbers_and_missing_files(fs, tmp_path):
    root, _ = fs
    assert _ds(root, map="1,2,6", q="3,4,7").map_names == ["2020-03-26_13-32-55", "2020-10-07_14-47-51",
                                                            "2021-05-10_18-02-12"]
    with pytest.raises(UserError, match="out of 1..7"):
        _ds(root, map="9")
    with pytest.raises(UserError, match=r"no folder recording_2020-10-07_14-47-51 under .*found recording_2020-03-26"):
        _ds(root, map="2").map_sequences()
    (root / "recording_2020-03-26_13-32-55" / "result.txt").unlink()
    with pytest.raises(UserError, match="lacks result.txt"):
        _ds(root).map_sequences()


def test_malformed_gnss_line_reports_file_and_line(fs):
    root, _ = fs
    f = root / "recording_2020-03-26_13-32-55" / "GNSSPoses.txt"
    lines = f.read_text().splitlines()
    lines[3] = lines[3].replace(",", ";", 3)
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(UserError, match=r"GNSSPoses.txt:4: expected 9–11 comma-separated columns"):
        _ds(root).map_sequences()


def test_missing_images_and_nan_poses_are_counted(fs, capsys):
    root, _ = fs
    rec = root / "recording_2020-03-26_13-32-55"
    first = sorted((rec / "undistorted_images" / "cam0").iterdir())[2]  # a keyframe's image
    first.unlink()
    f = rec / "GNSSPoses.txt"
    lines = f.read_text().splitlines()
    parts = lines[-1].split(",")
    parts[1] = "nan"
    lines[-1] = ",".join(parts)
    f.write_text("\n".join(lines) + "\n")
    (m,) = _ds(root).map_sequences()
    err = capsys.readouterr().err
    assert "skipped 1 keyframes without an undistorted cam0 image" in err
    assert "skipped 1 keyframes with NaN poses" in err
    assert len(m) == 3


def test_calibration_locations(fs):
    root, _ = fs
    (root / "calibration" / "calibration").mkdir()
    (root / "calibration" / "undistorted_calib_0.txt").rename(root / "calibration" / "calibration" /
                                                             "undistorted_calib_0.txt")
    assert _ds(root).map_sequences()[0].intrinsics[0, 2] == 42.2
    (root / "calibration" / "calibration" / "undistorted_calib_0.txt").unlink()
    with pytest.raises(UserError, match="no undistorted_calib_0.txt in"):
        _ds(root).map_sequences()


def test_bench_datasets_check_4seasons(fs):
    root, _ = fs
    proc = run_bench("datasets", "check", "--dataset", "4seasons", "--data-root", root, "--set",
                     "dataset.map_recordings=1", "--set", "dataset.query_recordings=3")
    assert proc.returncode == 0, proc.stderr
    assert "2020-03-26_13-32-55  map" in proc.stdout and "(5 m, 10°)" in proc.stdout
