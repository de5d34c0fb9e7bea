"""Writers of tiny datasets in exactly the native formats of ``reference/datasets.md`` (never real data)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from topobench.geometry import se2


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
