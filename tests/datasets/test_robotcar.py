"""The RobotCar adapter on fixtures in its exact native format (tests/datasets/fixtures.py)."""

import cv2
import numpy as np
import pytest

from tests.datasets.fixtures import (
    BAYER_RGB,
    RTK_HEADER,
    assert_odometry_composes_to_ground_truth,
    gbrg_mosaic,
    write_robotcar_sdk,
    write_robotcar_traversal,
)
from topobench.datasets.robotcar import RobotCarDataset, demosaic_gbrg, read_pose_csv
from topobench.geometry import se2
from topobench.harness.errors import UserError
from topobench.harness.running.runner import query_stream

A, B = "2015-03-03-11-31-36", "2015-08-12-15-04-18"


@pytest.fixture
def rc(tmp_path):
    write_robotcar_sdk(tmp_path)
    a = write_robotcar_traversal(tmp_path, A, n=25)
    b = write_robotcar_traversal(tmp_path, B, n=25, t0=1439391858000000, rtk=False)  # INS fallback
    return tmp_path, {A: a, B: b}


def _ds(root, **kw):
    return RobotCarDataset(data_root=str(root), map_sequences=A, query_sequences=B, **kw)


def test_bayer_gbrg_comes_out_in_the_right_colours():
    rgb = demosaic_gbrg(gbrg_mosaic(BAYER_RGB))
    assert tuple(rgb[2, 3]) == BAYER_RGB
    # the OpenCV code that looks right is wrong: it returns BGR-ordered data
    assert tuple(cv2.cvtColor(gbrg_mosaic(BAYER_RGB), cv2.COLOR_BayerGB2RGB)[2, 3]) == BAYER_RGB[::-1]


def test_frames_ground_truth_and_the_rtk_yaw_offset(rc):
    root, truth = rc
    ds = _ds(root, overlap_radius=0)
    (m,), (q,) = ds.map_sequences(), ds.query_sequences()
    ts, enu = truth[A]
    assert len(m) == 24  # 25 listed, one PNG missing (chunk not downloaded)
    np.testing.assert_array_equal(m.extras["timestamps_us"], ts)
    assert m.extras["timestamps_us"].dtype == np.int64
    np.testing.assert_allclose(m.poses[:, :2], enu[:, :2], atol=1e-6)     # lever arm undone exactly
    np.testing.assert_allclose(se2.wrap(m.poses[:, 2] - enu[:, 2]), 0, atol=1e-6)
    assert any("rtk yaw offset 270°" in n for n in ds.notes)
    assert any(B in n and "no RTK" in n for n in ds.notes) and any("ins yaw offset 0°" in n for n in ds.notes)
    np.testing.assert_allclose(q.poses[:, :2], truth[B][1][:, :2], atol=1e-6)
    img = m.frames[0].load_image()
    assert img.shape == (6, 8, 3) and tuple(img[2, 3]) == BAYER_RGB     # identity LUT: undistorted = demosaiced
    assert m.intrinsics[0, 0] == pytest.approx(964.828979) and "lut:" in m.image_transform


def test_noise_free_vo_composes_to_the_ground_truth_and_across_the_missing_frame(rc):
    root, _ = rc
    (m,) = _ds(root, overlap_radius=0).map_sequences()
    assert_odometry_composes_to_ground_truth(m)


def test_every_tenth_query_frame_with_the_skipped_odometry_composed(rc):
    root, _ = rc
    ds = _ds(root, overlap_radius=0)
    q = ds.query_sequences()[0]
    assert ds.query_stride == 10
    stream = list(query_stream(q, np.zeros((len(q), 4), np.float32), ds.query_stride))
    assert [s.index for s in stream] == [0, 10, 20]
    x = q.frames[0].pose
    for s in stream[1:]:
        x = se2.compose(x, s.odometry)
        np.testing.assert_allclose(x[:2], q.frames[s.index].pose[:2], atol=1e-5)


def test_route_restricted_to_the_common_segment(tmp_path):
    write_robotcar_sdk(tmp_path)
    write_robotcar_traversal(tmp_path, A, n=40, turn=0.0, missing_png=False)          # 0 … 78 m north
    _, enu_b = write_robotcar_traversal(tmp_path, B, n=20, turn=0.0, missing_png=False, t0=1439391858000000,
                                        start=(620000.0, 5735920.0, np.pi / 2))        # 20 … 58 m north
    ds = _ds(tmp_path, overlap_radius=1.0)
    (m,), (q,) = ds.map_sequences(), ds.query_sequences()
    assert len(q) == 20 and len(m) == 20  # A keeps only its frames within 1 m of B's
    assert m.poses[:, 1].min() == pytest.approx(5735920.0, abs=1e-6) and m.poses[:, 1].max() == pytest.approx(
        5735958.0, abs=1e-6)
    assert ds.problems[A].counts["frames outside the route segment common to all traversals"] == 20
    poly = "619990 5735931; 620010 5735931; 620010 5735949; 619990 5735949"
    (m2,) = _ds(tmp_path, polygon=poly).map_sequences()
    assert np.all((m2.poses[:, 1] > 5735931) & (m2.poses[:, 1] < 5735949)) and len(m2) == 9
    # odometry across dropped frames is composed: the first kept frame's successor still tracks
    x = m2.frames[0].pose
    for f in m2.frames[1:]:
        x = se2.compose(x, f.odometry)
    np.testing.assert_allclose(x[:2], m2.frames[-1].pose[:2], atol=1e-5)
    with pytest.raises(UserError, match="at least 3"):
        _ds(tmp_path, polygon="1 2; 3 4")


def test_csv_parsed_by_header_name_and_bad_rows(rc, capsys):
    root, _ = rc
    rtk = root / "rtk" / A / "rtk.csv"
    p = read_pose_csv(rtk)
    assert p["t"].dtype == np.int64 and len(p["t"]) == 49
    # extra trailing columns and reordered columns are tolerated: parse by name
    lines = rtk.read_text().splitlines()
    cols = RTK_HEADER.split(",")
    order = [cols.index(c) for c in reversed(cols)]
    rtk.write_text("\n".join([",".join(reversed(cols)) + ",extra"] +
                             [",".join(ln.split(",")[i] for i in order) + ",9" for ln in lines[1:]]) + "\n")
    q = read_pose_csv(rtk)
    np.testing.assert_array_equal(q["north"], p["north"])
    lines = rtk.read_text().splitlines()
    lines[5] = lines[5].replace(lines[5].split(",")[-2], "north?")
    rtk.write_text("\n".join(lines) + "\n")
    with pytest.raises(UserError, match=r"rtk.csv:6: malformed row"):
        read_pose_csv(rtk)


def test_missing_pieces_are_named(rc):
    root, _ = rc
    with pytest.raises(UserError, match="no traversal folder 2015-07-29-13-09-26 under"):
        RobotCarDataset(data_root=str(root), map_sequences="2015-07-29-13-09-26", query_sequences=B).map_sequences()
    (root / "models" / "stereo_narrow_left_distortion_lut.bin").unlink()
    with pytest.raises(UserError, match="undistort is on but .*lut.bin is missing"):
        _ds(root).map_sequences()
    (m,) = _ds(root, undistort=False, overlap_radius=0).map_sequences()
    assert m.image_transform == "bayer-gbrg"


def test_ins_to_camera_is_the_full_se3_chain_with_roll_and_pitch():
    """The SDK chain ``T_world_ins · inv(T_ins)`` by hand: NED rotation Rz(yaw)·Ry(pitch)·Rx(roll) from
    elementary matrices, the camera at p_ins + R t_ins→cam, its heading that of R·R_ins→cam's x axis."""
    from tests.datasets.fixtures import INS_EXTRINSICS
    from topobench.datasets.robotcar import camera_in_world, read_extrinsics

    roll, pitch, yaw = np.radians(2.0), np.radians(-2.0), np.radians(30.0)
    Rx = np.array([[1, 0, 0], [0, np.cos(roll), -np.sin(roll)], [0, np.sin(roll), np.cos(roll)]])
    Ry = np.array([[np.cos(pitch), 0, np.sin(pitch)], [0, 1, 0], [-np.sin(pitch), 0, np.cos(pitch)]])
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    R = Rz @ Ry @ Rx
    x, y, z, r, p, w = (float(v) for v in INS_EXTRINSICS.split())
    # extrinsics/ins.txt is the INS pose in the camera frame: T_ins = [R(w, p, r) | (x, y, z)], inverted here
    Ri = (np.array([[np.cos(w), -np.sin(w), 0], [np.sin(w), np.cos(w), 0], [0, 0, 1]])
          @ np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
          @ np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]]))
    R_ic, t_ic = Ri.T, -Ri.T @ np.array([x, y, z])
    cam = np.array([10.0, 20.0, 0.0]) + R @ t_ic
    heading = np.arctan2((R @ R_ic)[1, 0], (R @ R_ic)[0, 0])
    T_ins_cam = np.linalg.inv(read_extrinsics_text(INS_EXTRINSICS, read_extrinsics))
    got = camera_in_world(np.array([10.0]), np.array([20.0]), np.array([roll]), np.array([pitch]), np.array([yaw]),
                          T_ins_cam)[0]
    np.testing.assert_allclose(got, [cam[0], cam[1], heading], atol=1e-12)
    level = camera_in_world(np.array([10.0]), np.array([20.0]), np.zeros(1), np.zeros(1), np.array([yaw]),
                            T_ins_cam)[0]
    # yaw alone (the old rule) misses the tilted lever arm (1.19 m up × 2° ≈ 4 cm) by centimetres
    assert np.linalg.norm(level[:2] - got[:2]) > 0.03


def read_extrinsics_text(text, reader):
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "ins.txt"
        f.write_text(text)
        return reader(f)
