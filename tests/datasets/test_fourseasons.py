"""The 4Seasons adapter on fixtures in its exact native format (tests/datasets/fixtures.py)."""

import numpy as np
import pytest

from tests.conftest import run_bench
from tests.datasets.fixtures import assert_odometry_composes_to_ground_truth, write_4seasons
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
    assert m.extras["frame_ids"] == ids and all(isinstance(i, int) and len(str(i)) == 19 for i in m.extras["frame_ids"])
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


# ------------------------------------------------------------------ the authors' scale order and accuracy filter
def _with_lever(root, date, lever):
    """Give ``date``'s transform_S_AS a translation ``lever`` (its rotation unchanged)."""
    from tests.datasets.fixtures import TRANSFORMATIONS

    path = root / f"recording_{date}" / "Transformations.txt"
    old = "0.000000,0.000000,0.000000,0.000590,-0.005845,0.005162,0.999969"
    assert old in TRANSFORMATIONS
    path.write_text(TRANSFORMATIONS.replace(old, ",".join(f"{v:.6f}" for v in lever) + old[26:]))


def test_scale_is_applied_after_T_S_AS_as_libartipy(fs):
    """With a lever L in T_S_AS, libartipy's ``inv(T_w_gpsw) · diag(s) · T_S_AS`` puts every keyframe at
    p_S = s·(R t + L) = (the lever-free point) + s·L, so the ENU position moves by R(T_w_gpsw)ᵀ (s·L); the README's
    ``T_S_AS · (s·t)`` would move it by R(T_w_gpsw)ᵀ L (here s = 0.8: 20 % of the lever apart)."""
    from tests.datasets.fixtures import TRANSFORMATIONS, _parse_T

    root, truth = fs
    date = "2020-03-26_13-32-55"
    L = np.array([1.0, -0.5, 0.3])
    _with_lever(root, date, L)
    ds = _ds(root)
    (m,) = ds.map_sequences()
    T_w = _parse_T(TRANSFORMATIONS.split("\n")[7])
    s = 0.8
    shift = (T_w[:3, :3].T @ (s * L))[:2]
    np.testing.assert_allclose(m.poses[:, :2], truth[date][1][:, :2] + shift, atol=1e-6)
    readme = (T_w[:3, :3].T @ L)[:2]
    gap = np.linalg.norm(m.poses[0, :2] - (truth[date][1][0, :2] + readme))   # vs the README's order
    assert gap == pytest.approx(np.linalg.norm((T_w[:3, :3].T @ ((1 - s) * L))[:2]), abs=1e-6) and gap > 0.1
    np.testing.assert_allclose(se2.wrap(m.poses[:, 2] - truth[date][1][:, 2]), 0, atol=1e-6)  # rotation: no scale
    assert any("transform_S_AS has a translation of 1.158 m" in n for n in ds.notes)


def test_datasets_check_warns_on_a_T_S_AS_translation(fs):
    root, _ = fs
    args = ("datasets", "check", "--dataset", "4seasons", "--data-root", root, "--set", "dataset.map_recordings=1",
            "--set", "dataset.query_recordings=3")
    proc = run_bench(*args)
    assert proc.returncode == 0 and "transform_S_AS" not in proc.stdout      # the sample's T_S_AS: no lever
    _with_lever(root, "2020-10-07_14-53-52", [0.0, 0.2, 0.0])
    proc = run_bench(*args)
    assert proc.returncode == 0, proc.stderr
    assert "note: recording_2020-10-07_14-53-52: transform_S_AS has a translation of 0.200 m" in proc.stdout


def test_gnss_accuracy_max_keeps_keyframes_within_the_bound(fs, capsys):
    root, truth = fs
    date = "2020-03-26_13-32-55"
    ids = truth[date][0]
    rows = ["#Keyframe with accuracy better than 0.0500 m: 3 of 5", "",
            "# timestamp_ns std_gnss_north_m std_gnss_east_m horizontal_diff_m",
            f"{ids[0]} 0.0100 0.0100 0.0300", f"{ids[1]} 0.0100 0.0100 0.0700", f"{ids[2]} 0.0100 0.0100 0.0500",
            f"{ids[4]} 0.0100 0.0100 0.0000"]   # ids[3] is not listed
    (root / f"recording_{date}" / "keyframe_accuracy.txt").write_text("\n".join(rows) + "\n")
    ds = FourSeasonsDataset(data_root=str(root), map_recordings="1", query_recordings="1", gnss_accuracy_max=0.05)
    (m,) = ds.map_sequences()
    assert m.extras["frame_ids"] == [ids[0], ids[2], ids[4]]
    assert "skipped 2 keyframes over gnss_accuracy_max 0.05 m" in capsys.readouterr().err
    assert ds.fingerprint["gnss_accuracy_max"] == 0.05
    assert "gnss_accuracy_max" not in _ds(root).fingerprint          # default off: every keyframe, as before
    assert len(_ds(root).map_sequences()[0]) == 5
    with pytest.raises(UserError, match="keyframe_accuracy.txt does not exist"):
        FourSeasonsDataset(data_root=str(root), map_recordings="3", query_recordings="3",
                           gnss_accuracy_max=0.05).map_sequences()
    with pytest.raises(UserError, match="positive"):
        FourSeasonsDataset(data_root=str(root), gnss_accuracy_max=-1)
