"""Writers of tiny datasets in exactly the native formats of ``reference/datasets.md`` (never real data)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from topobench.geometry import se2


def assert_odometry_composes_to_ground_truth(seq, atol_xy: float = 1e-5, atol_yaw: float = 1e-6) -> None:
    """Noise-free fixtures: chaining a sequence's odometry from its first pose reproduces every ground-truth pose."""
    x = seq.frames[0].pose
    for f in seq.frames[1:]:
        x = se2.compose(x, f.odometry)
        np.testing.assert_allclose(x[:2], f.pose[:2], atol=atol_xy)
        assert abs(se2.wrap(x[2] - f.pose[2])) < atol_yaw


def cold_trajectory(n: int, t0: float, start=(0.2, 0.0, 2.9), step=0.15, turn=0.06) -> tuple[np.ndarray, np.ndarray]:
    """Image times (µs-rounded, ≈5 Hz) and planar poses turning left through ±π (file-name precision)."""
    t = np.round(t0 + 0.204 * np.arange(n) + 0.0003 * np.sin(np.arange(n)), 6)
    poses = np.zeros((n, 3))
    poses[0] = start
    for k in range(1, n):
        poses[k] = se2.compose(poses[k - 1], [step, 0.0, turn])
    poses[:, 2] = se2.wrap(poses[:, 2])
    return t, np.round(poses, 6)


def _fmt(v: float) -> str:
    s = f"{v:.6f}"
    return s


def write_cold_sequence(root: Path, folder: str, n: int = 12, t0: float = 1152886489.631946, *,
                        odom_frame=(3.0, -1.0, 0.7), label: str = "CR-A", colour=(120, 80, 40),
                        start=(0.2, 0.0, 2.9), negative_zero: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``<root>/freiburg/<folder>/{std_cam,localization/places.lst,odom_scans/odom.tdf}``.

    The odometry is the ground truth seen from another frame (``odom_frame``), sampled at the image times
    and half-way between them, so linear interpolation at image times is exact (noise-free)."""
    seq = root / "freiburg" / folder
    (seq / "std_cam").mkdir(parents=True)
    (seq / "localization").mkdir()
    (seq / "odom_scans").mkdir()
    t, poses = cold_trajectory(n, t0, start)
    img = np.zeros((48, 64, 3), np.uint8)
    img[:] = colour
    img[10:20, 10:30] = 255
    ok, jpg = cv2.imencode(".jpeg", img)
    assert ok
    names = []
    for k in range(n):
        y = "-0.000000" if negative_zero and k == 0 else _fmt(poses[k, 1])
        name = f"t{t[k]:.6f}_x{_fmt(poses[k, 0])}_y{y}_a{_fmt(poses[k, 2])}.jpeg"
        (seq / "std_cam" / name).write_bytes(jpg.tobytes())
        names.append(name)
    (seq / "localization" / "places.lst").write_text("".join(f"{nm} {label}\n" for nm in names))
    # odometry samples: image times and mid-points, the pose linearly interpolated, in the odometry frame
    rows = []
    T = np.asarray(odom_frame, float)
    for k in range(n):
        samples = [(t[k], poses[k])]
        if k + 1 < n:
            mid = poses[k].copy()
            mid[:2] = 0.5 * (poses[k, :2] + poses[k + 1, :2])
            mid[2] = se2.wrap(poses[k, 2] + 0.5 * se2.wrap(poses[k + 1, 2] - poses[k, 2]))
            samples.append((0.5 * (t[k] + t[k + 1]), mid))
        for ts, p in samples:
            o = se2.compose(T, p)
            sec = int(np.floor(ts))
            usec = int(round((ts - sec) * 1e6))
            rows.append(f"0 0 0 {sec} {usec} 2 0 6 {o[0]:.9f} {o[1]:.9f} 0.000000 {o[2]:.9f} 0.000000 0.000000")
    (seq / "odom_scans" / "odom.tdf").write_text("\n".join(rows) + "\n")
    return t, poses


def write_cold(root: Path, n: int = 12) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The aliasing split (map seq2_cloudy2, query seq2_cloudy1) plus a seq1_night1 with negative zero."""
    out = {"seq2_cloudy2": write_cold_sequence(root, "seq2_cloudy2", n),
           "seq2_cloudy1": write_cold_sequence(root, "cold-freiburg_part_a_seq2_cloudy1", n, t0=1152890000.000321,
                                               colour=(40, 90, 160)),
           "seq1_night1": write_cold_sequence(root, "seq1_night1", n, t0=1152889564.947042, start=(0.2, 0.0, 0.0),
                                              negative_zero=True)}
    return out


# ------------------------------------------------------------------------------------------- 4Seasons
TRANSFORMATIONS = """# transform_S_AS: translation vector, rotation quaternion
0.000000,0.000000,0.000000,0.000590,-0.005845,0.005162,0.999969

# TS_cam_imu: translation vector, rotation quaternion
0.175412,0.003689,-0.058106,-0.007202,0.708623,-0.705546,-0.002350

# transform_w_gpsw: translation vector, rotation quaternion
0.321948,-0.029350,0.156487,-0.000720,-0.000459,0.125142,0.992138

# transform_gps_imu: translation vector, rotation quaternion
0.000000,0.000000,0.000000,0.000000,0.000000,0.000000,1.000000

# transform_e_gpsw: translation vector, rotation quaternion
4172814.292643,857504.007380,4731704.606937,0.225469,0.276513,0.724007,0.590354

# GNSS scale
0.969397
"""

_R0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # camera (x right, y down, z fwd) → ENU at yaw 0


def _rt(q_or_R):
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(q_or_R).as_quat() if np.ndim(q_or_R) == 2 else Rotation.from_quat(q_or_R).as_matrix()


def _parse_T(line: str) -> np.ndarray:
    v = [float(x) for x in line.split(",")]
    T = np.eye(4)
    T[:3, :3] = _rt(v[3:7])
    T[:3, 3] = v[:3]
    return T


def write_4seasons_recording(root: Path, date: str, n: int = 9, keyframe_every: int = 2, scale: float = 0.8,
                             t0_ns: int = 1585225976123456000, start=(10.0, -4.0, 3.0)) -> tuple[list[int], np.ndarray]:
    """``<root>/recording_<date>/`` in the native 4Seasons format; camera level (no pitch/roll), driving a
    left curve through ±π. Returns the keyframe ids and their ENU ground-truth planar poses."""
    rec = root / f"recording_{date}"
    cam = rec / "undistorted_images" / "cam0"
    cam.mkdir(parents=True)
    (rec / "Transformations.txt").write_text(TRANSFORMATIONS)
    blocks = dict(zip(TRANSFORMATIONS.split("\n")[0::3], TRANSFORMATIONS.split("\n")[1::3], strict=False))
    T_S_AS = _parse_T(blocks["# transform_S_AS: translation vector, rotation quaternion"])
    T_w_gpsw = _parse_T(blocks["# transform_w_gpsw: translation vector, rotation quaternion"])
    ns = [t0_ns + 256 * (130208 * k + 7) for k in range(n)]  # ≈ 33 ms apart, multiples of 256
    poses = np.zeros((n, 3))
    poses[0] = start
    for k in range(1, n):
        poses[k] = se2.compose(poses[k - 1], [1.2, 0.0, 0.05])
    poses[:, 2] = se2.wrap(poses[:, 2])
    G = np.eye(4)  # the VIO world: another rigid frame, in VIO units (metric / scale)
    G[:3, :3] = _rt(np.array([0.1, -0.2, 0.3, 0.927]) / np.linalg.norm([0.1, -0.2, 0.3, 0.927]))
    G[:3, 3] = [5.0, 1.0, -2.0]
    times, gnss, vio = [], ["# timestamp, t_x, t_y, t_z, q_x, q_y, q_z, q_w, scale, fusion_quality, v3"], []
    kf = []
    for k in range(n):
        c, s = np.cos(poses[k, 2]), np.sin(poses[k, 2])
        T_enu = np.eye(4)
        T_enu[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ _R0
        T_enu[:3, 3] = [poses[k, 0], poses[k, 1], 0.3]
        sec = ns[k] / 1e9
        times.append(f"{ns[k]} {sec:.6f} 4.812")
        img = np.full((40, 80), 30 + 20 * k, np.uint8)
        cv2.imwrite(str(cam / f"{ns[k]}.png"), img)
        Tv = G @ T_enu
        Tv[:3, 3] = (G[:3, :3] @ T_enu[:3, 3]) / scale + G[:3, 3]
        q = _rt(Tv[:3, :3])
        vio.append(f"{sec:.9f} " + " ".join(f"{v:.9f}" for v in Tv[:3, 3]) + " " + " ".join(f"{v:.12f}" for v in q))
        if k % keyframe_every == 0:
            T_as = np.linalg.inv(T_S_AS) @ T_w_gpsw @ T_enu       # metric camera-to-AS pose
            t = T_as[:3, 3] / scale                                # GNSSPoses stores t with its per-pose scale
            q = _rt(T_as[:3, :3])
            gnss.append(f"{ns[k]},{t[0]:.9f},{t[1]:.9f},{t[2]:.9f},{q[0]:.12f},{q[1]:.12f},{q[2]:.12f},{q[3]:.12f},"
                        f"{scale:.6f},2,0")
            kf.append(k)
    (rec / "times.txt").write_text("\n".join(times) + "\n")
    (rec / "GNSSPoses.txt").write_text("\n".join(gnss) + "\n")
    (rec / "result.txt").write_text("\n".join(vio) + "\n")
    return [ns[k] for k in kf], poses[kf]


def write_4seasons(root: Path) -> dict[str, tuple[list[int], np.ndarray]]:
    calib = root / "calibration"
    calib.mkdir(parents=True)
    (calib / "undistorted_calib_0.txt").write_text("Pinhole 50.1 50.1 42.2 16.8 0.0 0.0 0.0 0.0\n80 40\ncrop\n80 40\n")
    (calib / "undistorted_calib_stereo.txt").write_text(
        "1 0 0 -0.3\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    return {"2020-03-26_13-32-55": write_4seasons_recording(root, "2020-03-26_13-32-55"),
            "2020-10-07_14-53-52": write_4seasons_recording(root, "2020-10-07_14-53-52", t0_ns=1602074877621449728,
                                                            start=(12.0, -3.0, 2.8), scale=1.1)}


# ------------------------------------------------------------------------------------------- RobotCar
CAMERA_MODEL = """964.828979 964.828979 643.788025 484.407990
0.000000 -0.000000 1.000000 0.000000
1.000000 0.000000 -0.000000 0.000000
0.000000 1.000000 0.000000 0.000000
0.000000 0.000000 0.000000 1.000000
"""
INS_EXTRINSICS = "-1.7132 0.1181 1.1948 -0.0125 0.0400 0.0050\n"
INS_HEADER = ("timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,velocity_north,"
              "velocity_east,velocity_down,roll,pitch,yaw")
RTK_HEADER = ("timestamp,latitude,longitude,altitude,northing,easting,down,utm_zone,velocity_north,velocity_east,"
              "velocity_down,roll,pitch,yaw")
BAYER_RGB = (200, 100, 50)


def gbrg_mosaic(rgb, h=6, w=8) -> np.ndarray:
    """A raw GBRG Bayer image of one colour: rows G B G B … / R G R G …"""
    r, g, b = rgb
    m = np.zeros((h, w), np.uint8)
    m[0::2, 0::2], m[0::2, 1::2], m[1::2, 0::2], m[1::2, 1::2] = g, b, r, g
    return m


def write_robotcar_sdk(root: Path, w: int = 8, h: int = 6) -> None:
    (root / "models").mkdir(parents=True, exist_ok=True)
    (root / "extrinsics").mkdir(exist_ok=True)
    (root / "models" / "stereo_narrow_left.txt").write_text(CAMERA_MODEL)
    u, v = np.meshgrid(np.arange(w, dtype="<f8"), np.arange(h, dtype="<f8"))
    lut = root / "models" / "stereo_narrow_left_distortion_lut.bin"
    np.concatenate([u.ravel(), v.ravel()]).astype("<f8").tofile(lut)
    (root / "extrinsics" / "ins.txt").write_text(INS_EXTRINSICS)


def _ins_from_camera(enu: np.ndarray) -> np.ndarray:
    """INS (north, east, yaw_NED) whose camera (through extrinsics/ins.txt) has the ENU pose ``enu``."""
    from topobench.datasets.robotcar import _se3

    T_ins_cam = np.linalg.inv(_se3(*[float(v) for v in INS_EXTRINSICS.split()]))
    arm, dyaw = T_ins_cam[:2, 3], np.arctan2(T_ins_cam[1, 0], T_ins_cam[0, 0])
    yaw_cam_ned = np.pi / 2 - enu[:, 2]
    psi = yaw_cam_ned - dyaw
    c, s = np.cos(psi), np.sin(psi)
    north = enu[:, 1] - (c * arm[0] - s * arm[1])
    east = enu[:, 0] - (s * arm[0] + c * arm[1])
    return np.stack([north, east, se2.wrap(psi)], axis=1)


def write_robotcar_traversal(root: Path, date: str, n: int = 25, *, t0: int = 1425382296510478, rtk: bool = True,
                             start=(620000.0, 5735900.0, np.pi / 2), step: float = 2.0, turn: float = 0.03,
                             missing_png: bool = True, ins_too: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``<root>/<date>/`` (stereo.timestamps, stereo/centre/*.png Bayer GBRG, vo/vo.csv, gps/ins.csv) and
    ``<root>/rtk/<date>/rtk.csv`` (yaw with the 3π/2 offset users report). Noise-free: VO = the camera motion.
    Returns the image timestamps (µs) that have a PNG and their ENU camera poses."""
    folder = root / date
    (folder / "stereo" / "centre").mkdir(parents=True)
    (folder / "vo").mkdir()
    (folder / "gps").mkdir()
    ts = t0 + 62500 * np.arange(n, dtype=np.int64)                     # 16 Hz
    enu = np.zeros((n, 3))
    enu[0] = start
    for k in range(1, n):
        enu[k] = se2.compose(enu[k - 1], [step, 0.0, turn])
    enu[:, 2] = se2.wrap(enu[:, 2])
    (folder / "stereo.timestamps").write_text("".join(f"{t} 1\n" for t in ts))
    png = cv2.imencode(".png", gbrg_mosaic(BAYER_RGB))[1].tobytes()
    have = np.ones(n, bool)
    if missing_png:
        have[n // 2] = False
    for t, h in zip(ts, have, strict=True):
        if h:
            (folder / "stereo" / "centre" / f"{t}.png").write_bytes(png)
    # VO: one row per stereo frame, the camera step in FRD (x forward, y right, yaw clockwise)
    rows = ["source_timestamp,destination_timestamp,x,y,z,roll,pitch,yaw"]
    for k in range(1, n):
        d = se2.between(enu[k - 1], enu[k])
        rows.append(f"{ts[k]},{ts[k - 1]},{d[0]:.9f},{-d[1]:.9f},0.0,0.0,0.0,{-d[2]:.12f}")
    (folder / "vo" / "vo.csv").write_text("\n".join(rows) + "\n")
    # INS/RTK rows at the image times and half-way (linear), so interpolation at image times is exact
    ins = _ins_from_camera(enu)
    t_rows, p_rows = [], []
    for k in range(n):
        t_rows.append(int(ts[k]))
        p_rows.append(ins[k])
        if k + 1 < n:
            mid = ins[k].copy()
            mid[:2] = 0.5 * (ins[k, :2] + ins[k + 1, :2])
            mid[2] = se2.wrap(ins[k, 2] + 0.5 * se2.wrap(ins[k + 1, 2] - ins[k, 2]))
            t_rows.append(int(ts[k] + 31250))
            p_rows.append(mid)
    speed = step * 16
    lines_ins, lines_rtk = [INS_HEADER], [RTK_HEADER]
    for t, (north, east, yaw) in zip(t_rows, p_rows, strict=True):
        vn, ve = speed * np.cos(yaw), speed * np.sin(yaw)
        lines_ins.append(f"{t},INS_SOLUTION_GOOD,51.76,-1.26,112.3,{north:.9f},{east:.9f},-112.3,30U,{vn:.6f},"
                         f"{ve:.6f},0.0,0.0,0.0,{yaw:.12f}")
        lines_rtk.append(f"{t},51.76,-1.26,110.9,{north:.9f},{east:.9f},-110.9,30U,{vn:.6f},{ve:.6f},0.0,0.0,0.0,"
                         f"{se2.wrap(yaw - 1.5 * np.pi):.12f}")
    if ins_too:
        (folder / "gps" / "ins.csv").write_text("\n".join(lines_ins) + "\n")
    if rtk:
        (root / "rtk" / date).mkdir(parents=True)
        (root / "rtk" / date / "rtk.csv").write_text("\n".join(lines_rtk) + "\n")
    return ts[have], enu[have]


# ------------------------------------------------------------------------------------- NetVLAD .mat
def write_netvlad_mat(model, path: Path, mean=(122.7, 114.9, 101.6)) -> None:
    """A MatConvNet-style ``net`` struct (as netvlad_tf_open exports Pitts30K_struct.mat): ``net.layers`` cells
    (VGG16 convs S×S×IN×OUT with biases, ReLUs, pools; L2 at 29; NetVLAD at 30 with score D×K and *negated*
    centres; intra-norm and L2 at 31–32; whitening at 33 as 1×1×IN×OUT), ``net.meta.normalization.averageImage``."""
    import torch
    from scipy.io import savemat

    def cell(*arrays):
        c = np.empty(len(arrays), dtype=object)
        for i, a in enumerate(arrays):
            c[i] = a
        return c

    layers = np.empty(34, dtype=object)
    for i, m in enumerate(model.backbone):
        if isinstance(m, torch.nn.Conv2d):
            w = m.weight.detach().numpy().transpose(2, 3, 1, 0)  # OUT×IN×S×S → S×S×IN×OUT
            layers[i] = {"name": f"conv{i}", "type": "conv", "weights": cell(w, m.bias.detach().numpy())}
        else:
            layers[i] = {"name": f"{type(m).__name__.lower()}{i}", "type": "relu" if "ReLU" in type(m).__name__
                         else "pool", "weights": cell()}
    layers[29] = {"name": "preL2", "type": "normalize", "weights": cell()}
    score = model.netvlad.score_proj.weight.detach().numpy()[:, :, 0].T          # D×K
    centres = -model.netvlad.centers.detach().numpy()
    layers[30] = {"name": "vlad:core", "type": "custom", "weights": cell(score, centres)}
    layers[31] = {"name": "vlad:intranorm", "type": "normalize", "weights": cell()}
    layers[32] = {"name": "postL2", "type": "normalize", "weights": cell()}
    w = model.whiten.weight.detach().numpy().T[None, None]                          # 1×1×IN×OUT
    layers[33] = {"name": "WPCA", "type": "conv", "weights": cell(w, model.whiten.bias.detach().numpy())}
    savemat(str(path), {"net": {"layers": layers, "meta": {"normalization": {
        "averageImage": np.array(mean, np.float32).reshape(1, 1, 3)}}}})
