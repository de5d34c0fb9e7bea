"""Dataset ``robotcar``: Oxford RobotCar (Maddern et al. 2017) with the RTK ground truth (2020), in the
native layout (``reference/datasets.md`` §3).

Per traversal ``<root>/<date>/``: ``stereo.timestamps`` (``<µs> <chunk>``), ``stereo/centre/<µs>.png`` (raw
Bayer **GBRG**, demosaiced with OpenCV's ``COLOR_BayerGR2RGB`` — ``COLOR_BayerGB2RGB``, which looks right,
returns BGR-ordered data), ``vo/vo.csv`` (relative VO poses, vehicle frame x forward, y right, z down),
``gps/ins.csv``; RTK at ``<rtk_root>/rtk/<date>/rtk.csv`` (or ``ground_truth_rtk/rtk/<date>/``), INS as a
flagged fallback. SDK files: ``models/stereo_narrow_left.txt`` (fx fy cx cy) and its distortion LUT (raw
float64: u block then v block, 0-based, per undistorted pixel), ``extrinsics/ins.txt``.

Ground truth: our own interpolation at image times (linear northing/easting, angle-aware yaw; the SDK's
interpolation returns the lower bracketing pose because of an integer division), RTK yaw offset checked per
file against the velocity heading (0 or 3π/2, logged), the INS→camera lever arm, then ENU (x = easting,
y = northing, yaw = π/2 − yaw_NED). The INS → camera step is the SDK's full SE(3) chain
``interpolated INS · inv(T_ins)`` with the INS roll and pitch (:func:`camera_in_world`), projected to the
plane afterwards. Odometry: VO rows with ``t_{k−1} < source ≤ t_k`` composed, as
``(x, −y, −yaw)``. The route is restricted to the segment common to all traversals (automatic: frames within
``overlap_radius`` of every other traversal; or a configured ``polygon``); every 10th query frame is
evaluated (``query_stride``; the runner composes the skipped odometry).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from topobench.datasets.common import (
    DatasetFormatError,
    NamedSplitDataset,
    Problems,
    Traversal,
    common_route_mask,
    data_root,
    inside_root,
    interpolate_poses,
    read_csv,
    read_text,
)
from topobench.geometry import se2
from topobench.harness.errors import UserError
from topobench.harness.specs import Frame

__all__ = ["RobotCarDataset", "demosaic_gbrg", "read_lut", "read_pose_csv", "read_vo", "read_camera_model",
           "rtk_yaw_offset", "common_route_mask"]

MAP = ["2015-03-03-11-31-36", "2015-07-29-13-09-26"]
QUERIES = ["2015-08-12-15-04-18", "2015-10-29-12-18-17", "2015-08-13-16-02-58"]
HINT = ("RobotCar comes from https://robotcar-dataset.robots.ox.ac.uk/ (per traversal: stereo centre, vo and gps "
        "tars, extracted into <root>/<date>/), the RTK ground truth from https://robotcar-dataset.robots.ox.ac.uk/"
        "ground_truth/ (<root>/rtk/<date>/rtk.csv), and the SDK's models/ and extrinsics/ folders from "
        "https://github.com/ori-mrg/robotcar-dataset-sdk (copied to <root>/models and <root>/extrinsics)")
POSE_COLUMNS = ("timestamp", "northing", "easting", "yaw", "velocity_north", "velocity_east")


def demosaic_gbrg(raw: np.ndarray) -> np.ndarray:
    """RGB of a raw GBRG Bayer image (RobotCar stereo): OpenCV's ``COLOR_BayerGR2RGB`` (its names are shifted)."""
    import cv2

    return cv2.cvtColor(raw, cv2.COLOR_BayerGR2RGB)


def read_lut(path: Path, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The SDK distortion LUT: raw little-endian float64, ``u`` (W·H, row-major) then ``v``; for each pixel of
    the undistorted image the 0-based source position in the distorted one. → (map_x, map_y) float32 (H, W)."""
    data = np.fromfile(path, dtype="<f8")
    if data.size != 2 * width * height:
        raise DatasetFormatError(f"{path}: {data.size} float64 values, expected 2·{width}·{height} = "
                                 f"{2 * width * height} for a {width}×{height} camera")
    u, v = data[: width * height], data[width * height:]
    return u.reshape(height, width).astype(np.float32), v.reshape(height, width).astype(np.float32)


def read_camera_model(path: Path) -> np.ndarray:
    """``models/stereo_narrow_left.txt``: first line ``fx fy cx cy`` → K."""
    first = read_text(path).splitlines()[0].split()
    try:
        fx, fy, cx, cy = (float(v) for v in first[:4])
    except ValueError:
        raise DatasetFormatError(f"{path}:1: expected 'fx fy cx cy'") from None
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def _se3(x, y, z, roll, pitch, yaw) -> np.ndarray:
    """The SDK's ``build_se3_transform``: ``[Rz(yaw)·Ry(pitch)·Rx(roll) | (x, y, z)]``."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = (np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]]) @ np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
                 @ np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]]))
    T[:3, 3] = (x, y, z)
    return T


def read_extrinsics(path: Path) -> np.ndarray:
    vals = read_text(path).split()
    if len(vals) != 6:
        raise DatasetFormatError(f"{path}: expected one line 'x y z roll pitch yaw', got {len(vals)} values")
    return _se3(*(float(v) for v in vals))


def read_pose_csv(path: Path, problems: Problems | None = None) -> dict[str, np.ndarray]:
    """``rtk.csv`` / ``ins.csv`` parsed **by header name** (the two files' columns are shifted by
    ``ins_status``): timestamps as int64 µs, northing, easting, yaw (NED, clockwise from North), velocities,
    roll and pitch (zero where the file has no such columns)."""
    header, lines = read_csv(path, POSE_COLUMNS)
    idx = {c: header.index(c) for c in POSE_COLUMNS}
    # roll and pitch (both files have them): the INS → camera chain is a full SE(3); without them, level
    tilt = [header.index(c) for c in ("roll", "pitch")] if {"roll", "pitch"} <= set(header) else []
    rows: list[tuple] = []
    for n, row in lines:
        try:
            ts = int(row[idx["timestamp"]])
            vals = [float(row[idx[c]]) for c in POSE_COLUMNS[1:]]
            rp = [float(row[k]) for k in tilt] or [0.0, 0.0]
        except (ValueError, IndexError):
            raise DatasetFormatError(f"{path}:{n}: malformed row {','.join(row)[:80]!r}") from None
        if not np.all(np.isfinite(vals)):
            if problems:
                problems.add(f"{path.name} rows with NaN", f"line {n}")
            continue
        if rows and ts <= rows[-1][0]:
            if problems:
                problems.add(f"{path.name} rows with duplicated or non-monotonic timestamps", f"line {n}")
            continue
        rows.append((ts, *vals, *np.nan_to_num(rp)))
    if not rows:
        raise DatasetFormatError(f"{path}: no pose rows")
    a = np.array([r[1:] for r in rows], np.float64)
    out = {"t": np.array([r[0] for r in rows], np.int64), "north": a[:, 0], "east": a[:, 1], "yaw": a[:, 2],
           "vn": a[:, 3], "ve": a[:, 4], "roll": a[:, 5], "pitch": a[:, 6]}
    return out


def camera_in_world(north: NDArray, east: NDArray, roll: NDArray, pitch: NDArray, yaw: NDArray,
                    T_ins_cam: NDArray) -> NDArray[np.float64]:
    """The SDK chain ``T_world_ins · inv(T_ins)`` (``T_ins_cam = inv(extrinsics/ins.txt)``) as a full SE(3) per
    pose — ``T_world_ins = [Rz(yaw) Ry(pitch) Rx(roll) | (north, east, 0)]`` in NED — projected to the plane
    afterwards: (north, east, heading of the camera/vehicle x axis, clockwise from North). Rotating the lever
    arm by yaw alone (as before) dropped roll and pitch: ~4 cm at 2° tilt for the RobotCar lever arm."""
    out = np.zeros((len(north), 3))
    for i in range(len(north)):
        T = _se3(north[i], east[i], 0.0, roll[i], pitch[i], yaw[i]) @ T_ins_cam
        out[i] = T[0, 3], T[1, 3], np.arctan2(T[1, 0], T[0, 0])
    return out


def rtk_yaw_offset(p: dict[str, np.ndarray], min_speed: float = 2.0) -> tuple[float, float]:
    """The yaw offset (0 or 3π/2) that best matches the velocity heading ``atan2(v_E, v_N)`` at speed >
    ``min_speed`` (users report RTK yaw 270° below INS yaw): (offset, its median circular error [rad])."""
    fast = np.hypot(p["vn"], p["ve"]) > min_speed
    if not fast.any():
        return 0.0, float("nan")
    heading = np.arctan2(p["ve"][fast], p["vn"][fast])
    errs = {off: float(np.median(np.abs(se2.wrap(p["yaw"][fast] + off - heading)))) for off in (0.0, 1.5 * np.pi)}
    best = min(errs, key=errs.get)
    return best, errs[best]


def read_vo(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``vo/vo.csv`` → (source timestamps µs int64, planar steps (x, −y, −yaw) in the §0 FLU convention)."""
    need = ("source_timestamp", "x", "y", "yaw")
    header, lines = read_csv(path, need)
    idx = {c: header.index(c) for c in need}
    ts, steps = [], []
    for n, row in lines:
        try:
            ts.append(int(row[idx["source_timestamp"]]))
            steps.append((float(row[idx["x"]]), -float(row[idx["y"]]), -float(row[idx["yaw"]])))
        except (ValueError, IndexError):
            raise DatasetFormatError(f"{path}:{n}: malformed row {','.join(row)[:80]!r}") from None
    ts_a = np.array(ts, np.int64)
    if len(ts_a) > 1 and np.any(np.diff(ts_a) <= 0):
        bad = int(np.flatnonzero(np.diff(ts_a) <= 0)[0]) + 3
        raise DatasetFormatError(f"{path}:{bad}: source timestamps must increase")
    return ts_a, np.array(steps).reshape(-1, 3)


_LUTS: dict[tuple[str, int, int], tuple[np.ndarray, np.ndarray]] = {}


@dataclass(frozen=True)
class BayerFrame(Frame):
    """A RobotCar frame: raw GBRG PNG → RGB, undistorted with the SDK LUT when one is given."""

    lut: str | None = None

    def load_image(self) -> np.ndarray:
        import cv2

        raw = cv2.imread(str(self.image_path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise FileNotFoundError(f"cannot read image {self.image_path}")
        if raw.ndim != 2:
            raise DatasetFormatError(f"{self.image_path}: expected a single-channel raw Bayer PNG, got {raw.shape}")
        rgb = demosaic_gbrg(raw)
        if self.lut is None:
            return rgb
        h, w = raw.shape
        key = (self.lut, w, h)
        if key not in _LUTS:
            _LUTS[key] = read_lut(Path(self.lut), w, h)
        mx, my = _LUTS[key]
        return cv2.remap(rgb, mx, my, cv2.INTER_LINEAR)


class RobotCarDataset(NamedSplitDataset):
    """Oxford RobotCar + RTK in the native layout (see the module docstring)."""

    name = "robotcar"
    tolerances = (5.0, 10.0)
    motion_noise = (0.25, 0.10, 0.015)
    query_stride = 10
    default_conf: dict[str, Any] = {"data_root": None, "rtk_root": None, "sdk_root": None,
                                    "map_sequences": ",".join(MAP), "query_sequences": ",".join(QUERIES),
                                    "undistort": True, "overlap_radius": 20.0, "polygon": "", "max_gap_s": 1.0}

    def __init__(self, data_root: str | None = None, rtk_root: str | None = None, sdk_root: str | None = None,
                 map_sequences: str = ",".join(MAP), query_sequences: str = ",".join(QUERIES), undistort: bool = True,
                 overlap_radius: float = 20.0, polygon: str = "", max_gap_s: float = 1.0) -> None:
        self._root_conf, self._rtk_conf, self._sdk_conf = data_root, rtk_root, sdk_root
        self.map_names = [s.strip() for s in map_sequences.split(",") if s.strip()]
        self.query_names = [s.strip() for s in query_sequences.split(",") if s.strip()]
        self.undistort = bool(undistort)
        self.overlap_radius = float(overlap_radius)
        self.polygon = self._parse_polygon(polygon)
        self.max_gap_us = int(float(max_gap_s) * 1e6)

    @staticmethod
    def _parse_polygon(text: str) -> np.ndarray | None:
        if not text.strip():
            return None
        try:
            pts = np.array([[float(v) for v in p.split()] for p in text.split(";") if p.strip()])
        except ValueError:
            raise UserError(f"robotcar: polygon {text!r}: expected 'x y; x y; ...' (ENU metres)") from None
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
            raise UserError(f"robotcar: polygon {text!r}: needs at least 3 'x y' vertices")
        return pts

    @cached_property
    def root(self) -> Path:
        return data_root(self.name, self._root_conf, HINT)

    @cached_property
    def sdk(self) -> Path:
        return Path(self._sdk_conf) if self._sdk_conf else self.root

    @cached_property
    def K(self) -> np.ndarray:
        f = self.sdk / "models" / "stereo_narrow_left.txt"
        if not f.exists():
            raise UserError(f"robotcar: missing the camera model {f} (the centre camera is 'stereo_narrow_left'). "
                            f"{HINT}")
        return read_camera_model(f)

    @cached_property
    def lut_path(self) -> str | None:
        if not self.undistort:
            return None
        f = self.sdk / "models" / "stereo_narrow_left_distortion_lut.bin"
        if not f.exists():
            raise UserError(f"robotcar: undistort is on but {f} is missing (set dataset.undistort=false to use the "
                            f"distorted images). {HINT}")
        return str(f)

    def _rtk(self, date: str) -> Path | None:
        base = Path(self._rtk_conf) if self._rtk_conf else self.root
        for c in (base / "rtk" / date / "rtk.csv", base / "ground_truth_rtk" / "rtk" / date / "rtk.csv",
                  base / date / "rtk.csv"):
            if c.exists():
                return c
        return None

    def read_traversal(self, date: str, probs: Problems) -> Traversal:
        """One traversal, every frame with an image: ENU camera poses, the VO step of each interval as its
        odometry, µs timestamps in ``extras["timestamps_us"]`` (:meth:`restrict` keeps the common route)."""
        folder = inside_root(self.root, date, "robotcar: traversal")
        if not folder.is_dir():
            found = sorted(p.name for p in self.root.iterdir() if p.is_dir())
            raise UserError(f"robotcar: no traversal folder {date} under {self.root}; found "
                            f"{', '.join(found) or 'nothing'}. {HINT}")
        for need in ("stereo.timestamps", "vo/vo.csv"):
            if not (folder / need).exists():
                raise UserError(f"robotcar: {date}: missing {need} (looked in {folder}). {HINT}")
        ts_list = []
        for n, line in enumerate(read_text(folder / "stereo.timestamps").splitlines(), 1):
            parts = line.split()
            if not parts:
                continue
            try:
                ts_list.append(int(parts[0]))
            except ValueError:
                raise DatasetFormatError(f"{folder / 'stereo.timestamps'}:{n}: expected '<µs> <chunk>'") from None
        ts = np.array(sorted(set(ts_list)), np.int64)
        if len(ts) < len(ts_list):
            probs.add("duplicated stereo timestamps", n=len(ts_list) - len(ts))
        cam = folder / "stereo" / "centre"
        has = np.array([(cam / f"{t}.png").exists() for t in ts], bool)
        if (~has).any():
            probs.add("listed stereo frames without a centre PNG (chunk not downloaded?)", f"{ts[~has][0]}.png",
                      int((~has).sum()))
        ts = ts[has]
        gt_file = self._rtk(date)
        source = "rtk"
        if gt_file is None:
            gt_file = folder / "gps" / "ins.csv"
            source = "ins"
            if not gt_file.exists():
                raise UserError(f"robotcar: {date}: no rtk.csv (looked under {self._rtk_conf or self.root}/rtk/{date}) "
                                f"and no gps/ins.csv fallback. {HINT}")
            self.notes.append(f"{date}: no RTK ground truth, using INS ({gt_file}) — less accurate")
        p = read_pose_csv(gt_file, probs)
        off, err = rtk_yaw_offset(p)
        self.notes.append(f"{date}: {source} yaw offset {np.degrees(off):.0f}° (median heading error "
                          f"{np.degrees(err):.1f}° against the velocity direction)")
        t_s = (p["t"] - p["t"][0]) / 1e6
        ned = np.stack([p["north"], p["east"], se2.wrap(p["yaw"] + off)], axis=1)
        q_s = (ts - p["t"][0]) / 1e6
        pose_ins, ok = interpolate_poses(t_s, ned, q_s, self.max_gap_us / 1e6)
        if (~ok).any():
            probs.add(f"frames outside the {source} time range or in a gap", f"{ts[~ok][0]}.png", int((~ok).sum()))
        # roll and pitch at the same times (angle-aware linear interpolation, as the yaw)
        rp = [np.interp(q_s, t_s, np.unwrap(p[k])) for k in ("roll", "pitch")]
        ts, pose_ins = ts[ok], pose_ins[ok]
        roll, pitch = rp[0][ok], rp[1][ok]
        # INS → camera lever arm (extrinsics/ins.txt is the INS pose in the camera/vehicle frame)
        ext = self.sdk / "extrinsics" / "ins.txt"
        if not ext.exists():
            raise UserError(f"robotcar: missing {ext} (the INS lever arm). {HINT}")
        T_ins_cam = np.linalg.inv(read_extrinsics(ext))
        cam_ned = camera_in_world(pose_ins[:, 0], pose_ins[:, 1], roll, pitch, pose_ins[:, 2], T_ins_cam)
        enu = np.stack([cam_ned[:, 1], cam_ned[:, 0], se2.wrap(np.pi / 2 - cam_ned[:, 2])], axis=1)
        vo_t, vo_steps = read_vo(folder / "vo" / "vo.csv")
        steps = np.zeros((len(ts), 3))
        no_vo = 0
        for k in range(1, len(ts)):
            lo, hi = np.searchsorted(vo_t, ts[k - 1], "right"), np.searchsorted(vo_t, ts[k], "right")
            if hi <= lo:
                no_vo += 1
                continue
            x = np.zeros(3)
            for st in vo_steps[lo:hi]:
                x = se2.compose(x, st)
            steps[k] = x
        if no_vo:
            probs.add("frame intervals without VO (odometry unknown there: zero motion assumed)", n=no_vo)
        frames = [BayerFrame(k, float(ts[k]) / 1e6, cam / f"{ts[k]}.png", enu[k], steps[k]) for k in range(len(ts))]
        return Traversal(frames, extras={"timestamps_us": ts})

    def restrict(self, traversals: dict[str, Traversal]) -> dict[str, Traversal]:
        """The route segment common to all traversals (or inside ``polygon``), with the camera model, the LUT and
        the odometry of the dropped frames composed into the next kept one's."""
        poses = {n: t.poses for n, t in traversals.items()}
        if self.polygon is not None:
            from matplotlib.path import Path as MplPath

            poly = MplPath(self.polygon)
            masks = {n: poly.contains_points(p[:, :2]) for n, p in poses.items()}
        elif len(poses) > 1 and self.overlap_radius > 0:
            masks = dict(zip(poses, common_route_mask(list(poses.values()), self.overlap_radius), strict=True))
        else:
            masks = {n: np.ones(len(p), bool) for n, p in poses.items()}
        K, lut = self.K, self.lut_path
        transform = "bayer-gbrg" + (f"+lut:{hashlib.sha256(Path(lut).read_bytes()).hexdigest()[:16]}" if lut else "")
        out = {}
        for n, t in traversals.items():
            keep = np.flatnonzero(masks[n])
            if len(keep) == 0:
                raise UserError(f"robotcar: {n}: no frame inside the common route (overlap_radius "
                                f"{self.overlap_radius:g} m / polygon); check the traversals or the polygon")
            dropped = len(t.frames) - len(keep)
            if dropped:
                self.problems[n].add("frames outside the route segment common to all traversals", n=dropped)
            frames, prev = [], None
            for k, i in enumerate(keep):
                odo = np.zeros(3)
                if prev is not None:  # compose every step since the previous kept frame (the car drove there)
                    for j in range(prev + 1, i + 1):
                        odo = se2.compose(odo, t.frames[j].odometry)
                frames.append(replace(t.frames[i], index=k, odometry=odo, lut=lut))
                prev = i
            out[n] = Traversal(frames, K.copy(), condition=n, image_transform=transform,
                               extras={"timestamps_us": t.extras["timestamps_us"][keep]})  # µs, kept as int64
        return out

    @property
    def fingerprint(self) -> dict[str, Any]:
        return {"name": self.name, "root": str(self.root), "map": self.map_names, "query": self.query_names,
                "undistort": self.undistort, "overlap_radius": self.overlap_radius,
                "polygon": None if self.polygon is None else self.polygon.tolist()}
