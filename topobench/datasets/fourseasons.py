"""Dataset ``4seasons``: 4Seasons (Wenzel et al. 2020) Neighborhood recordings in their native layout
(``reference/datasets.md`` §2).

Per recording ``recording_<date>/``: ``times.txt`` (ns frame id, seconds, exposure), ``GNSSPoses.txt``
(comma separated, one ``#`` header line; ``frame_id, t, q (x, y, z, w), scale, fusion_quality[, v3]``:
globally consistent camera-to-world poses of the cam0 keyframes, in the SLAM frame ``AS``),
``Transformations.txt`` (named blocks), ``result.txt`` (VIO camera-to-world pose of every frame, seconds)
and ``undistorted_images/cam0/<ns>.png``. Calibration: ``undistorted_calib_0.txt`` in ``<root>/calibration``,
``<root>/calibration/calibration`` or ``<recording>/Calibration``.

Ground truth (exact, keyframes only — the images with a GNSSPoses row): ``T_w_gpsw⁻¹ · diag(s, s, s, 1) · T_S_AS
· T_AS_cam``, i.e. ``p_ENU = T_w_gpsw⁻¹ · (s · (R_S_AS t + t_S_AS))`` — the per-pose scale applied **after**
``T_S_AS``, as the authors' libartipy (``Artisense-ai/libartipy`` @ 7a6a773, its GNSS-pose → ENU chain) does;
the dataset README writes the scale first (``T_S_AS · (s·t)``). The two agree when ``T_S_AS`` has no
translation (the published sample) and differ by ``(s − 1) · t_S_AS`` otherwise (``datasets check`` warns on
such a recording). ``R_ENU_cam = R(T_w_gpsw⁻¹) R(T_S_AS) R(q)``, yaw = heading of the optical axis, CCW from
East; recordings
are put in one ENU plane through ECEF (``transform_e_gpsw``) at the first map recording's origin. Odometry:
the VIO relative pose of consecutive keyframes, translation × the previous keyframe's scale, projected to the
plane (``dx = t_z``, ``dy = −t_x``, ``dθ = atan2(−R[0,2], R[2,2])``). Nanosecond ids are kept as integers
(``Sequence.frame_ids``); ``GNSS scale`` is not applied (official README).

``gnss_accuracy_max`` (metres; default off): keep only keyframes whose ``keyframe_accuracy.txt`` row (the
authors' map-accuracy evaluation: ``timestamp_ns std_north std_east horizontal_diff_m``, ``#`` comments) has a
horizontal deviation from GNSS at most that bound — the authors' odometry benchmark uses 5 cm (its GNSS
variance threshold 0.0025 m²). Keyframes the file does not list are dropped too (counted as problems).

Recordings are numbered as the Neighborhood recordings *with reference poses*, in time order (the withheld
challenge query 2021-05-10_18-26-26 has none); the paper's map = 1, 2, 6, queries = 3, 4, 7. That numbering
is our reading of the paper ([inferred]): the recording lists are config keys (``map_recordings``,
``query_recordings``: numbers or folder dates).
"""

from __future__ import annotations

import re
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from topobench.datasets.common import (
    DatasetFormatError,
    NamedSplitDataset,
    Problems,
    Traversal,
    data_root,
    inside_root,
    read_text,
)
from topobench.harness.errors import UserError
from topobench.harness.specs import Frame

__all__ = ["FourSeasonsDataset", "RECORDINGS", "read_transformations", "read_gnss_poses", "read_times",
           "read_times_lines", "read_vio", "read_calibration", "planar_from_camera", "planar_step"]

RECORDINGS = ["2020-03-26_13-32-55", "2020-10-07_14-47-51", "2020-10-07_14-53-52", "2020-12-22_11-54-24",
              "2021-02-25_13-25-15", "2021-05-10_18-02-12", "2021-05-10_18-32-32"]
HINT = ("4Seasons comes from https://www.4seasons-dataset.com/ (per Neighborhood recording: reference_poses, "
        "stereo_images_undistorted and imu_gnss zips, plus calibration.zip), extracted as "
        "<root>/recording_<date>/ and <root>/calibration/")


def _quat_to_R(q: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.asarray(q, float)).as_matrix()  # (x, y, z, w): w last, as 4Seasons stores it


def _T(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = _quat_to_R(q)
    T[:3, 3] = t
    return T


def _floats(path: Path, n: int, text: str, sep: str | None, count: int) -> list[float]:
    parts = [p for p in (text.split(sep) if sep else text.split()) if p.strip() != ""]
    if len(parts) < count:
        raise DatasetFormatError(f"{path}:{n}: expected at least {count} values, got {len(parts)}")
    try:
        return [float(p) for p in parts]
    except ValueError:
        raise DatasetFormatError(f"{path}:{n}: non-numeric field in {text.strip()[:80]!r}") from None


def read_transformations(path: Path) -> dict[str, np.ndarray]:
    """``Transformations.txt``: ``# <name>: ...`` blocks each followed by ``t_x,t_y,t_z,q_x,q_y,q_z,q_w`` (4×4
    matrices), and ``# GNSS scale`` followed by one float. Parsed by block name; blank lines optional."""
    out: dict[str, np.ndarray] = {}
    name = None
    for n, line in enumerate(read_text(path).splitlines(), 1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            name = s[1:].split(":")[0].strip()
            continue
        if name is None:
            raise DatasetFormatError(f"{path}:{n}: values before any '# <name>' block header")
        vals = _floats(path, n, s, ",", 1)
        if name == "GNSS scale":
            out[name] = np.array(vals[0])
        else:
            if len(vals) != 7:
                raise DatasetFormatError(f"{path}:{n}: block {name!r} needs 7 values (t, q x y z w), got {len(vals)}")
            out[name] = _T(vals[:3], vals[3:])
        name = None
    for need in ("transform_S_AS", "transform_w_gpsw", "transform_e_gpsw"):
        if need not in out:
            raise DatasetFormatError(f"{path}: no '# {need}' block")
    return out


def read_gnss_poses(path: Path) -> dict[int, tuple[np.ndarray, float]]:
    """``GNSSPoses.txt`` → {ns frame id: (camera-to-AS 4×4, scale)}; one ``#`` header line, comma separated,
    9 to 11 columns."""
    out: dict[int, tuple[np.ndarray, float]] = {}
    for n, line in enumerate(read_text(path).splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split(",")
        if not 9 <= len(parts) <= 11:
            raise DatasetFormatError(f"{path}:{n}: expected 9–11 comma-separated columns, got {len(parts)}")
        try:
            fid = int(parts[0])
        except ValueError:
            raise DatasetFormatError(f"{path}:{n}: frame id {parts[0]!r} is not an integer (ns)") from None
        v = _floats(path, n, ",".join(parts[1:9]), ",", 8)
        if fid in out:
            raise DatasetFormatError(f"{path}:{n}: duplicated frame id {fid}")
        out[fid] = (_T(v[:3], v[3:7]), v[7])
    return out


def read_times(path: Path) -> list[tuple[int, float]]:
    """``times.txt`` → [(ns frame id, seconds)], whitespace separated, no header."""
    return [(fid, t) for fid, t, _ in read_times_lines(path)]


def read_times_lines(path: Path) -> list[tuple[int, float, int]]:
    """``times.txt`` → [(ns frame id, seconds, line number)] (the line numbers name a problem's row)."""
    out = []
    for n, line in enumerate(read_text(path).splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) < 2:
            raise DatasetFormatError(f"{path}:{n}: expected 'frame_id timestamp exposure', got {line.strip()!r}")
        try:
            out.append((int(parts[0]), float(parts[1]), n))
        except ValueError:
            raise DatasetFormatError(f"{path}:{n}: malformed line {line.strip()[:80]!r}") from None
    return out


def read_vio(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``result.txt`` → (seconds (N,), camera-to-VIO-world 4×4 (N, 4, 4)), 8 whitespace-separated columns."""
    ts, Ts = [], []
    for n, line in enumerate(read_text(path).splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        v = _floats(path, n, line, None, 8)
        ts.append(v[0])
        Ts.append(_T(v[1:4], v[4:8]))
    return np.array(ts), np.array(Ts).reshape(-1, 4, 4)


def read_calibration(path: Path) -> tuple[np.ndarray, tuple[int, int]]:
    """``undistorted_calib_0.txt`` (DSO style): ``Pinhole fx fy cx cy k1..k4`` / ``w h`` / mode / ``w h`` →
    (K, output size)."""
    lines = [ln for ln in read_text(path).splitlines() if ln.strip()]
    if len(lines) < 4:
        raise DatasetFormatError(f"{path}: expected 4 lines (model, input size, mode, output size), got {len(lines)}")
    head = lines[0].split()
    if head[0] != "Pinhole":
        raise DatasetFormatError(f"{path}:1: expected a 'Pinhole' undistorted camera, got {head[0]!r}")
    fx, fy, cx, cy = _floats(path, 1, " ".join(head[1:5]), None, 4)
    w, h = (int(v) for v in _floats(path, 4, lines[3], None, 2)[:2])
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), (w, h)


def planar_from_camera(T_enu_cam: np.ndarray) -> np.ndarray:
    """(x = East, y = North, yaw = heading of the optical axis CCW from East) of camera-to-ENU poses (…, 4, 4)."""
    T = np.asarray(T_enu_cam)
    return np.stack([T[..., 0, 3], T[..., 1, 3], np.arctan2(T[..., 1, 2], T[..., 0, 2])], axis=-1)


def planar_step(T_prev: np.ndarray, T_next: np.ndarray, scale: float) -> np.ndarray:
    """Planar odometry step between two camera-to-world poses (camera x right, y down, z forward): the
    relative pose, translation × ``scale``, as (forward = t_z, left = −t_x, CCW yaw about −y)."""
    rel = np.linalg.inv(T_prev) @ T_next
    t = rel[:3, 3] * scale
    return np.array([t[2], -t[0], np.arctan2(-rel[0, 2], rel[2, 2])])


class FourSeasonsDataset(NamedSplitDataset):
    """4Seasons Neighborhood in its native layout (see the module docstring)."""

    name = "4seasons"
    tolerances = (5.0, 10.0)
    motion_noise = (0.25, 0.10, 0.015)
    default_conf: dict[str, Any] = {"data_root": None, "map_recordings": "1,2,6", "query_recordings": "3,4,7",
                                    "vio_tolerance_ms": 2.0, "gnss_accuracy_max": None}

    def __init__(self, data_root: str | None = None, map_recordings: str = "1,2,6", query_recordings: str = "3,4,7",
                 vio_tolerance_ms: float = 2.0, gnss_accuracy_max: float | None = None) -> None:
        self._root_conf = data_root
        self.map_names = [self._recording(r) for r in str(map_recordings).split(",") if r.strip()]
        self.query_names = [self._recording(r) for r in str(query_recordings).split(",") if r.strip()]
        self.vio_tol = float(vio_tolerance_ms) * 1e-3
        self.gnss_accuracy_max = None if gnss_accuracy_max in (None, "", "none", "off") else float(gnss_accuracy_max)
        if self.gnss_accuracy_max is not None and not self.gnss_accuracy_max > 0:
            raise UserError(f"4seasons: dataset.gnss_accuracy_max must be a positive number of metres, "
                            f"not {gnss_accuracy_max!r}")

    @staticmethod
    def _recording(ref: str) -> str:
        ref = ref.strip().removeprefix("recording_")
        if ref.isdigit():
            k = int(ref)
            if not 1 <= k <= len(RECORDINGS):
                raise UserError(f"4seasons: recording number {k} out of 1..{len(RECORDINGS)} ({', '.join(RECORDINGS)})")
            return RECORDINGS[k - 1]
        if not re.fullmatch(r"\d{4}-\d{2}-\d{2}_\d{2}-\d{2}-\d{2}", ref):
            raise UserError(f"4seasons: {ref!r} is neither a recording number nor a date like 2020-03-26_13-32-55")
        return ref

    @cached_property
    def root(self) -> Path:
        return data_root(self.name, self._root_conf, HINT)

    def _calibration(self, rec: Path) -> Path:
        for c in (self.root / "calibration", self.root / "calibration" / "calibration", rec / "Calibration"):
            if (c / "undistorted_calib_0.txt").exists():
                return c / "undistorted_calib_0.txt"
        raise UserError(f"4seasons: no undistorted_calib_0.txt in {self.root / 'calibration'}, "
                        f"{self.root / 'calibration' / 'calibration'} or {rec / 'Calibration'}. {HINT}")

    @cached_property
    def _frames_enu(self) -> Path:
        return self.root / f"recording_{self.map_names[0]}" / "Transformations.txt"

    @cached_property
    def _T_ref_e(self) -> np.ndarray:
        """ECEF → the common ENU (the first map recording's ``transform_e_gpsw``, inverted)."""
        return np.linalg.inv(read_transformations(self._frames_enu)["transform_e_gpsw"])

    def read_traversal(self, date: str, probs: Problems) -> Traversal:
        """One recording's keyframes (see the module docstring); their ns ids in ``extras["frame_ids"]``."""
        rec = inside_root(self.root, f"recording_{date}", "4seasons: recording")
        if not rec.is_dir():
            found = sorted(p.name for p in self.root.glob("recording_*"))
            raise UserError(f"4seasons: no folder recording_{date} under {self.root}; found "
                            f"{', '.join(found) or 'no recordings'}. {HINT}")
        files = {n: rec / n for n in ("times.txt", "GNSSPoses.txt", "Transformations.txt", "result.txt")}
        for n, f in files.items():
            if not f.exists():
                raise UserError(f"4seasons: recording_{date} lacks {n} (looked in {rec}). {HINT}")
        K, _ = read_calibration(self._calibration(rec))
        tr = read_transformations(files["Transformations.txt"])
        gnss = read_gnss_poses(files["GNSSPoses.txt"])
        times = self._times(files["times.txt"], probs)
        vio_t, vio_T = read_vio(files["result.txt"])
        to_S = self._T_ref_e @ tr["transform_e_gpsw"] @ np.linalg.inv(tr["transform_w_gpsw"])
        T_S_AS = tr["transform_S_AS"]
        lever = float(np.linalg.norm(T_S_AS[:3, 3]))
        if lever > 0:
            self.notes.append(f"recording_{date}: transform_S_AS has a translation of {lever:.3f} m — the per-pose "
                              f"scale is applied after it (libartipy's order), the README's order would move "
                              f"each keyframe by (s − 1) × that")
        accurate = self._accurate_keyframes(rec) if self.gnss_accuracy_max is not None else None
        kf = sorted(gnss)
        cam = rec / "undistorted_images" / "cam0"
        rows = []
        for fid in kf:
            T_as_cam, s = gnss[fid]
            if fid not in times:
                probs.add("keyframes missing from times.txt", str(fid))
                continue
            img = cam / f"{fid}.png"
            if not img.exists():
                probs.add("keyframes without an undistorted cam0 image", img.name)
                continue
            if accurate is not None and fid not in accurate:
                probs.add(f"keyframes over gnss_accuracy_max {self.gnss_accuracy_max:g} m (or not in "
                          f"keyframe_accuracy.txt)", str(fid))
                continue
            # libartipy's order: T_w_gpsw⁻¹ · diag(s, s, s, 1) · T_S_AS · T_AS_cam (scale after T_S_AS)
            T_enu = to_S @ np.diag([s, s, s, 1.0]) @ T_S_AS @ T_as_cam
            T_enu[:3, :3] /= np.cbrt(np.linalg.det(T_enu[:3, :3]))      # rotation part only (no scale enters)
            pose = planar_from_camera(T_enu)
            if not np.all(np.isfinite(pose)):
                probs.add("keyframes with NaN poses", str(fid))
                continue
            j = int(np.argmin(np.abs(vio_t - times[fid][0]))) if len(vio_t) else -1
            if j < 0 or abs(vio_t[j] - times[fid][0]) > self.vio_tol:
                probs.add(f"keyframes without a VIO pose within {self.vio_tol * 1e3:g} ms", str(fid))
                continue
            if rows and times[fid][0] <= rows[-1][1]:
                probs.add("keyframes with a duplicated or non-monotonic timestamp (skipped)",
                          f"times.txt:{times[fid][1]}")
                continue
            rows.append((fid, times[fid][0], img, pose, vio_T[j], s))
        if not rows:
            raise UserError(f"4seasons: recording_{date}: no usable keyframe (GNSSPoses row + image + VIO pose)")
        frames = []
        for k, (_fid, t, img, pose, Tv, _s) in enumerate(rows):
            odo = np.zeros(3) if k == 0 else planar_step(rows[k - 1][4], Tv, rows[k - 1][5])
            frames.append(Frame(k, t, img, pose, odo))
        return Traversal(frames, K, condition=date, extras={"frame_ids": [r[0] for r in rows]})  # 19-digit ns ints

    @staticmethod
    def _times(path: Path, probs: Problems) -> dict[int, tuple[float, int]]:
        """``times.txt`` by frame id: (seconds, line); a frame id listed again is a counted problem (its first
        row is kept), so that no duplicate is collapsed silently."""
        out: dict[int, tuple[float, int]] = {}
        for fid, t, n in read_times_lines(path):
            if fid in out:
                probs.add("times.txt rows with a frame id listed twice (the first is kept)", f"times.txt:{n}")
                continue
            out[fid] = (t, n)
        return out

    def _accurate_keyframes(self, rec: Path) -> set[int]:
        """Frame ids whose ``keyframe_accuracy.txt`` horizontal deviation is ≤ ``gnss_accuracy_max``."""
        path = rec / "keyframe_accuracy.txt"
        if not path.exists():
            raise UserError(f"4seasons: dataset.gnss_accuracy_max is set but {path} does not exist (the authors' "
                            f"map-accuracy evaluation writes it; unset the key to use every keyframe)")
        keep: set[int] = set()
        for n, line in enumerate(path.read_text().splitlines(), 1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            parts = line.replace(",", " ").split()
            try:
                fid, dev = int(parts[0]), float(parts[3])
            except (IndexError, ValueError):
                raise UserError(f"{path}:{n}: expected 'timestamp_ns std_north std_east horizontal_diff_m', "
                                f"got {line!r}") from None
            if dev <= self.gnss_accuracy_max:
                keep.add(fid)
        return keep

    @property
    def fingerprint(self) -> dict[str, Any]:
        fp: dict[str, Any] = {"name": self.name, "root": str(self.root), "map": self.map_names,
                              "query": self.query_names, "vio_tol": self.vio_tol, "scale_order": "libartipy"}
        if self.gnss_accuracy_max is not None:
            fp["gnss_accuracy_max"] = self.gnss_accuracy_max
        return fp
