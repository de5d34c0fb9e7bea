"""Dataset ``folder``: any robot log in a documented layout, without code (``bench datasets init DIR`` writes a
commented template; ``bench datasets export --dataset NAME --to folder DIR`` writes a supported dataset in it).

Layout::

    ROOT/
      dataset.toml          which sequences are the map and the queries, and what a native adapter sets in
                            code: evaluation tolerances, query stride, motion-noise profile, odometry noise
      <sequence>/
        images/             the images (any format OpenCV decodes)
        poses.csv           ground truth, one row per image, read by header name:
                              image,timestamp,x,y,yaw                 planar pose (metres, radians CCW), or
                              image,timestamp,qx,qy,qz,qw,tx,ty,tz    camera-to-world SE(3), quaternion w last;
                            ``image`` is a file name in images/ (without the column: the images sorted by name,
                            one per row); timestamps in seconds, strictly increasing
        odometry.csv        optional: timestamp,dx,dy,dyaw (the motion since the previous row, in the body frame
                            of that row) or timestamp,x,y,yaw (odometry poses in their own frame, interpolated at
                            the image times as COLD's adapter does); without it the odometry is derived from
                            poses.csv with the Gaussian noise of ``[odometry]`` and ``datasets check`` says so
        intrinsics.txt      optional 3×3 camera matrix (three lines) or one line ``fx fy cx cy``; else the
                            ``[intrinsics]`` table of dataset.toml, else none

A full SE(3) pose is projected to the plane as the 4Seasons adapter does (``planar_from_camera``: x, y of the
translation, yaw the heading of the camera's optical axis z, world z up); ``[poses] frame = "body"`` reads a
body frame instead (x forward, z up: yaw the heading of its x axis).

Rows that no run can use are skipped and named with file and line, all of them in one report (``bench datasets
check``): missing images, NaN poses, duplicated or non-monotonic timestamps, rows that are not numbers. Floats
are written with Python's shortest round-trip repr, so an export read back is exact.
"""

from __future__ import annotations

import difflib
import math
import shutil
import sys
import tomllib
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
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
    interpolate_poses,
    odometry_increments,
    read_csv,
)
from topobench.geometry import se2
from topobench.harness.errors import UserError
from topobench.harness.specs import Dataset, Frame

__all__ = ["FolderDataset", "FolderSpec", "read_spec", "write_folder", "TEMPLATE", "planar_from_se3"]

HINT = "see 'bench datasets init DIR' for a commented template of the folder layout"
PLANAR = ("x", "y", "yaw")
SE3 = ("qx", "qy", "qz", "qw", "tx", "ty", "tz")
#: how many line numbers a problem lists before "…"
MAX_LINES = 12

#: the keys of dataset.toml: table → key → (type, what it is)
SCHEMA: dict[str, dict[str, tuple[type, str]]] = {
    "": {"name": (str, "a label for this dataset"), "map": (list, "map sequence folders"),
         "query": (list, "query sequence folders")},
    "evaluation": {"tolerances": (list, "[r metres, δ degrees] of R_loc"),
                   "query_stride": (int, "evaluate every k-th query frame")},
    "motion": {"noise": (list, "the filter's motion-noise σx [m], σy [m], σθ [rad] per frame")},
    "odometry": {"noise": (list, "σx [m], σy [m], σθ [rad] of the odometry derived from poses.csv"),
                 "seed": (int, "seed of that noise"), "max_gap": (float, "largest odometry gap [s] bridged")},
    "poses": {"frame": (str, "camera (optical axis z) or body (x forward) for quaternion poses")},
    "images": {"width": (int, "the images' width [px]"), "height": (int, "the images' height [px]")},
    "intrinsics": {"fx": (float, "focal length x [px]"), "fy": (float, "focal length y [px]"),
                   "cx": (float, "principal point x [px]"), "cy": (float, "principal point y [px]")},
    "conditions": {},   # sequence name → condition label (any string)
    "source": {},       # what an export was made from (free text, not read)
}

TEMPLATE = '''# dataset.toml of a topobench "folder" dataset (bench run --dataset folder --data-root THIS_DIRECTORY).
# Each sequence is a folder beside this file:
#   <sequence>/images/        the images
#   <sequence>/poses.csv      header image,timestamp,x,y,yaw  (metres, radians CCW; timestamps in seconds)
#                             or image,timestamp,qx,qy,qz,qw,tx,ty,tz (camera-to-world, quaternion w last)
#   <sequence>/odometry.csv   optional: timestamp,dx,dy,dyaw (motion since the previous row, body frame)
#                             or timestamp,x,y,yaw (odometry poses); without it odometry is derived from
#                             poses.csv with the [odometry] noise below
#   <sequence>/intrinsics.txt optional: a 3×3 camera matrix, or one line "fx fy cx cy"
# Check it with: bench datasets check --dataset folder --data-root THIS_DIRECTORY

name = "my-robot"
map = ["map1", "map2"]          # the map traversals (folder names)
query = ["query1"]              # each query is evaluated as its own run

[evaluation]
tolerances = [0.5, 5.0]         # R_loc's position [m] and heading [deg] tolerances (paper: indoor 0.5/5, outdoor 5/10)
query_stride = 1                # evaluate every k-th query frame (RobotCar: 10)

[motion]
noise = [0.025, 0.010, 0.015]   # the filter's motion noise σx [m], σy [m], σθ [rad] per frame (Table 1: indoor)

[odometry]                      # only for sequences without odometry.csv
noise = [0.025, 0.010, 0.015]   # Gaussian noise added to the increments of poses.csv (σx, σy [m], σθ [rad])
seed = 0
max_gap = 1.0                   # odometry poses further apart than this [s] do not cover an image

[poses]
frame = "camera"                # quaternion poses: "camera" (optical axis z) or "body" (x forward, z up)

# [images]                      # the images' size, checked by datasets check (else the most common size)
# width = 640
# height = 480

# [intrinsics]                  # for sequences without intrinsics.txt
# fx = 500.0
# fy = 500.0
# cx = 320.0
# cy = 240.0

# [conditions]                  # a label per sequence (shown in results), e.g.
# query1 = "night"
'''


def _did_you_mean(key: str, known) -> str:
    close = difflib.get_close_matches(key, list(known), n=1)
    return f"; did you mean {close[0]!r}?" if close else f"; known: {', '.join(known) or 'none'}"


def _numbers(path: Path, where: str, value: Any, n: int) -> tuple[float, ...]:
    if (not isinstance(value, list) or len(value) != n
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)):
        raise DatasetFormatError(f"{path}: {where} = {value!r}: expected a list of {n} finite numbers")
    return tuple(float(v) for v in value)


@dataclass
class FolderSpec:
    """What ``dataset.toml`` says (each value checked; see :data:`TEMPLATE`)."""

    name: str = "folder"
    map: list[str] = field(default_factory=list)
    query: list[str] = field(default_factory=list)
    tolerances: tuple[float, float] = (0.5, 5.0)
    query_stride: int = 1
    motion_noise: tuple[float, float, float] = (0.025, 0.010, 0.015)
    odometry_noise: tuple[float, float, float] = (0.025, 0.010, 0.015)
    odometry_seed: int = 0
    max_gap: float = 1.0
    pose_frame: str = "camera"
    image_size: tuple[int, int] | None = None
    intrinsics: np.ndarray | None = None
    conditions: dict[str, str] = field(default_factory=dict)


def read_spec(root: Path) -> FolderSpec:
    """``ROOT/dataset.toml`` checked: an unknown table or key, or a value of the wrong type, is one
    :class:`DatasetFormatError` naming the file and the key (with a did-you-mean)."""
    path = Path(root) / "dataset.toml"
    if not path.is_file():
        raise UserError(f"folder: {path} does not exist; {HINT}")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise DatasetFormatError(f"{path}: not valid TOML ({exc})") from None
    for key, value in data.items():
        if isinstance(value, dict):
            if key not in SCHEMA or key == "":
                raise DatasetFormatError(f"{path}: unknown table [{key}]{_did_you_mean(key, [t for t in SCHEMA if t])}")
            for sub, v in value.items():
                if SCHEMA[key] and sub not in SCHEMA[key]:
                    raise DatasetFormatError(f"{path}: unknown key {key}.{sub}{_did_you_mean(sub, SCHEMA[key])}")
                _type_ok(path, f"{key}.{sub}", v, SCHEMA[key][sub][0] if SCHEMA[key] else str)
        elif key not in SCHEMA[""]:
            raise DatasetFormatError(f"{path}: unknown key {key!r}{_did_you_mean(key, SCHEMA[''])}")
        else:
            _type_ok(path, key, value, SCHEMA[""][key][0])
    spec = FolderSpec(name=data.get("name", "folder"))
    for key in ("map", "query"):
        names = data.get(key, [])
        if not all(isinstance(n, str) and n for n in names):
            raise DatasetFormatError(f"{path}: {key} = {names!r}: expected a list of sequence folder names")
        setattr(spec, key, list(names))
    ev, mo, od = data.get("evaluation", {}), data.get("motion", {}), data.get("odometry", {})
    if "tolerances" in ev:
        spec.tolerances = _numbers(path, "evaluation.tolerances", ev["tolerances"], 2)
    spec.query_stride = ev.get("query_stride", 1)
    if spec.query_stride < 1:
        raise DatasetFormatError(f"{path}: evaluation.query_stride = {spec.query_stride}: expected an integer ≥ 1")
    if "noise" in mo:
        spec.motion_noise = _numbers(path, "motion.noise", mo["noise"], 3)
    spec.odometry_noise = _numbers(path, "odometry.noise", od["noise"], 3) if "noise" in od else spec.motion_noise
    if min(spec.odometry_noise + spec.motion_noise + spec.tolerances) < 0:
        raise DatasetFormatError(f"{path}: tolerances and noise σ must be ≥ 0")
    spec.odometry_seed = od.get("seed", 0)
    spec.max_gap = float(od.get("max_gap", 1.0))
    spec.pose_frame = data.get("poses", {}).get("frame", "camera")
    if spec.pose_frame not in ("camera", "body"):
        raise DatasetFormatError(f"{path}: poses.frame = {spec.pose_frame!r}: expected 'camera' or 'body'")
    im = data.get("images", {})
    if im:
        if set(im) != {"width", "height"} or min(im.values()) < 1:
            raise DatasetFormatError(f"{path}: [images] needs width and height, both ≥ 1")
        spec.image_size = (im["width"], im["height"])
    k = data.get("intrinsics", {})
    if k:
        if set(k) != {"fx", "fy", "cx", "cy"}:
            raise DatasetFormatError(f"{path}: [intrinsics] needs fx, fy, cx and cy")
        spec.intrinsics = np.array([[k["fx"], 0, k["cx"]], [0, k["fy"], k["cy"]], [0, 0, 1.0]])
    spec.conditions = dict(data.get("conditions", {}))
    return spec


def _type_ok(path: Path, key: str, value: Any, want: type) -> None:
    ok = (isinstance(value, (int, float)) and not isinstance(value, bool)) if want is float else \
        (isinstance(value, want) and not (want is int and isinstance(value, bool)))
    if not ok:
        names = {list: "a list", int: "an integer", float: "a number", str: "a string"}
        raise DatasetFormatError(f"{path}: {key} = {value!r}: expected {names.get(want, want.__name__)}")


def planar_from_se3(q: np.ndarray, t: np.ndarray, frame: str = "camera") -> np.ndarray:
    """(x, y, yaw) of camera-to-world poses given as quaternions (x, y, z, w) and translations (N, 3): the
    translation's x, y and the heading of the optical axis z (``frame="camera"``, as
    :func:`topobench.datasets.fourseasons.planar_from_camera`) or of the body's x axis (``"body"``)."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_quat(np.asarray(q, float).reshape(-1, 4)).as_matrix()
    axis = R[:, :, 2] if frame == "camera" else R[:, :, 0]
    t = np.asarray(t, float).reshape(-1, 3)
    return np.stack([t[:, 0], t[:, 1], np.arctan2(axis[:, 1], axis[:, 0])], axis=-1)


def _read_intrinsics(path: Path) -> np.ndarray:
    rows = [ln.replace(",", " ").split() for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip()]
    try:
        v = [[float(x) for x in r] for r in rows]
    except ValueError:
        raise DatasetFormatError(f"{path}: expected numbers (a 3×3 matrix or 'fx fy cx cy')") from None
    if len(v) == 1 and len(v[0]) == 4:
        fx, fy, cx, cy = v[0]
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    if len(v) == 3 and all(len(r) == 3 for r in v) and np.all(np.isfinite(v)):
        return np.array(v)
    raise DatasetFormatError(f"{path}: expected a 3×3 matrix (three lines of three numbers) or one line 'fx fy cx cy'")


def _lines(numbers: list[int]) -> str:
    head = ", ".join(map(str, numbers[:MAX_LINES]))
    return head + (f", … ({len(numbers)} in all)" if len(numbers) > MAX_LINES else "")


class FolderDataset(NamedSplitDataset):
    """A dataset in the folder layout (see the module docstring); the split is dataset.toml's ``map`` and
    ``query`` unless ``map_sequences`` / ``query_sequences`` (comma lists) are configured."""

    name = "folder"
    default_conf: dict[str, Any] = {"data_root": None, "map_sequences": "", "query_sequences": ""}
    #: the commented dataset.toml that ``bench datasets init`` writes
    template = TEMPLATE

    @staticmethod
    def export(dataset: Dataset, directory: str | Path, **kw: Any) -> Path:
        """``bench datasets export --to folder``: :func:`write_folder` (the harness reaches it through the
        registry entry, as it reaches every dataset)."""
        return write_folder(dataset, directory, **kw)

    def __init__(self, data_root: str | None = None, map_sequences: str = "", query_sequences: str = "") -> None:
        self._root_conf = data_root
        self._map_conf = [s.strip() for s in map_sequences.split(",") if s.strip()]
        self._query_conf = [s.strip() for s in query_sequences.split(",") if s.strip()]

    @cached_property
    def root(self) -> Path:
        return data_root(self.name, self._root_conf, HINT)

    @cached_property
    def spec(self) -> FolderSpec:
        return read_spec(self.root)

    @property
    def map_names(self) -> list[str]:  # type: ignore[override]
        names = self._map_conf or self.spec.map
        if not names:
            raise UserError(f"folder: no map sequences: set map = [...] in {self.root / 'dataset.toml'} or "
                            "dataset.map_sequences")
        return names

    @property
    def query_names(self) -> list[str]:  # type: ignore[override]
        return self._query_conf or self.spec.query

    tolerances = property(lambda self: self.spec.tolerances)            # type: ignore[assignment]
    motion_noise = property(lambda self: self.spec.motion_noise)        # type: ignore[assignment]
    query_stride = property(lambda self: self.spec.query_stride)        # type: ignore[assignment]

    @property
    def image_size(self) -> tuple[int, int] | None:
        """(width, height) declared in dataset.toml's ``[images]`` (checked by ``datasets check``)."""
        return self.spec.image_size

    def preflight(self) -> list[str]:
        """What stops the dataset from loading, every instance at once (``bench datasets check`` lists them
        before reading any row): dataset.toml, and per named sequence its folder, images/, poses.csv and the
        headers of poses.csv and odometry.csv; empty when it can be read."""
        try:
            names = list(dict.fromkeys(self.map_names + self.query_names))
        except UserError as exc:
            return [str(exc)]
        out = []
        for name in names:
            folder = self.root / name
            if "/" in name or "\\" in name or name in (".", "..") or not folder.is_dir():
                out.append(f"{name}: no sequence folder {folder}")
                continue
            for need in ("images", "poses.csv"):
                if not (folder / need).exists():
                    out.append(f"{name}: missing {folder / need}")
            for csv_name, need in (("poses.csv", (PLANAR, SE3)), ("odometry.csv", (("dx", "dy", "dyaw"), PLANAR))):
                path = folder / csv_name
                if not path.is_file():
                    continue
                try:
                    header, _ = read_csv(path, ("timestamp",))
                except UserError as exc:
                    out.append(f"{name}: {exc}")
                    continue
                if not any(all(c in header for c in cols) for cols in need):
                    out.append(f"{path}:1: header needs timestamp and {' or '.join(','.join(c) for c in need)} "
                               f"(got {','.join(header)})")
        return out

    def read_traversal(self, name: str, probs: Problems) -> Traversal:
        """One sequence folder: the usable rows of poses.csv in order, their odometry (from odometry.csv, or
        derived with the documented noise), the intrinsics; every skipped row counted with its line."""
        folder = inside_root(self.root, name, "folder: sequence")
        if not folder.is_dir():
            found = sorted(p.name for p in self.root.iterdir() if p.is_dir())
            raise UserError(f"folder: no sequence folder {name!r} under {self.root}; found "
                            f"{', '.join(found) or 'none'}")
        images, poses_csv = folder / "images", folder / "poses.csv"
        for need in (images, poses_csv):
            if not need.exists():
                raise UserError(f"folder: {name}: missing {need.name} in {folder}; {HINT}")
        t, poses, files, lines = self._read_poses(poses_csv, images, probs)
        if len(t) == 0:
            raise UserError(f"folder: {name}: no usable row in {poses_csv}")
        odo_csv = folder / "odometry.csv"
        if odo_csv.exists():
            keep, inc = self._read_odometry(odo_csv, t, lines, probs)
        else:
            keep = np.arange(len(t))
            inc = self._derived_odometry(name, poses)
            self.notes.append(f"{name}: no odometry.csv; odometry derived from poses.csv with Gaussian noise σ = "
                              f"({', '.join(f'{s:g}' for s in self.spec.odometry_noise)}) per frame "
                              f"(seed {self.spec.odometry_seed})")
        frames = [Frame(k, float(t[i]), files[i], poses[i].copy(), inc[k]) for k, i in enumerate(keep)]
        K = _read_intrinsics(folder / "intrinsics.txt") if (folder / "intrinsics.txt").exists() else \
            (self.spec.intrinsics.copy() if self.spec.intrinsics is not None else None)
        return Traversal(frames, K, condition=self.spec.conditions.get(name, name))

    def _read_poses(self, path: Path, images: Path, probs: Problems):
        header, rows = read_csv(path, ("timestamp",))
        col = {h: i for i, h in enumerate(header)}
        planar = all(c in col for c in PLANAR)
        if not planar and not all(c in col for c in SE3):
            raise DatasetFormatError(f"{path}:1: header needs timestamp and x,y,yaw or qx,qy,qz,qw,tx,ty,tz "
                                     f"(got {','.join(header)})")
        listed = sorted(p for p in images.iterdir() if p.is_file()) if "image" not in col else None
        if listed is not None and len(listed) != len(rows):
            raise DatasetFormatError(f"{path}: no image column, and {len(rows)} rows for {len(listed)} files in "
                                     f"{images.name}/ (without the column the images, sorted by name, are one per row)")
        bad: dict[str, list[int]] = {}
        t_out, values, files, lines = [], [], [], []
        want = PLANAR if planar else SE3
        for k, (n, row) in enumerate(rows):
            try:
                ts = float(row[col["timestamp"]])
                v = [float(row[col[c]]) for c in want]
            except (ValueError, IndexError):
                bad.setdefault("rows that are not numbers", []).append(n)
                continue
            file = images / row[col["image"]].strip() if listed is None else listed[k]
            if not np.all(np.isfinite(v + [ts])):
                bad.setdefault("rows with a NaN or infinite pose or timestamp", []).append(n)
            elif not file.is_file():
                bad.setdefault("rows whose image is missing", []).append(n)
            elif t_out and ts <= t_out[-1]:
                bad.setdefault("rows with a duplicated or non-monotonic timestamp", []).append(n)
            else:
                t_out.append(ts)
                values.append(v)
                files.append(file)
                lines.append(n)
        for what, ns in bad.items():
            probs.add(f"poses.csv {what}", f"{path.name} line {_lines(ns)}", len(ns))
        v = np.array(values, float).reshape(-1, len(want))
        poses = v if planar else planar_from_se3(v[:, :4], v[:, 4:], self.spec.pose_frame)
        if planar:
            poses = poses.copy()
            out = np.abs(poses[:, 2]) > np.pi   # only those: se2.wrap of a wrapped yaw may move its last bit
            poses[out, 2] = se2.wrap(poses[out, 2])
        return np.array(t_out), poses, files, lines

    def _read_odometry(self, path: Path, t: np.ndarray, lines: list[int], probs: Problems):
        """The odometry increment of each frame: from ``dx,dy,dyaw`` rows (the rows between two frames
        composed; exactly the row's values when one row per frame) or from odometry poses interpolated at
        the image times. Frames the odometry does not cover are skipped and named."""
        header, rows = read_csv(path, ("timestamp",))
        col = {h: i for i, h in enumerate(header)}
        inc_form = all(c in col for c in ("dx", "dy", "dyaw"))
        want = ("dx", "dy", "dyaw") if inc_form else PLANAR
        if not inc_form and not all(c in col for c in PLANAR):
            raise DatasetFormatError(f"{path}:1: header needs timestamp and dx,dy,dyaw or x,y,yaw "
                                     f"(got {','.join(header)})")
        bad: dict[str, list[int]] = {}
        t_o, v_o = [], []
        for n, row in rows:
            try:
                ts, v = float(row[col["timestamp"]]), [float(row[col[c]]) for c in want]
            except (ValueError, IndexError):
                bad.setdefault("rows that are not numbers", []).append(n)
                continue
            if not np.all(np.isfinite(v + [ts])):
                bad.setdefault("rows with NaN", []).append(n)
            elif t_o and ts <= t_o[-1]:
                bad.setdefault("rows with a duplicated or non-monotonic timestamp", []).append(n)
            else:
                t_o.append(ts)
                v_o.append(v)
        for what, ns in bad.items():
            probs.add(f"odometry.csv {what}", f"{path.name} line {_lines(ns)}", len(ns))
        t_o, v_o = np.array(t_o), np.array(v_o, float).reshape(-1, 3)
        if inc_form:
            at = {ts: i for i, ts in enumerate(t_o)}
            keep = [i for i in range(len(t)) if t[i] in at]
            missing = [lines[i] for i in range(len(t)) if t[i] not in at]
            if missing:
                probs.add("frames without an odometry.csv row at their timestamp",
                          f"poses.csv line {_lines(missing)}", len(missing))
            inc = np.zeros((len(keep), 3))
            for k in range(1, len(keep)):
                a, b = at[t[keep[k - 1]]], at[t[keep[k]]]
                step = v_o[a + 1]
                for j in range(a + 2, b + 1):
                    step = se2.compose(step, v_o[j])
                inc[k] = step
            return np.array(keep, int), inc
        o, ok = interpolate_poses(t_o, v_o, t, self.spec.max_gap)
        if (~ok).any():
            probs.add(f"frames outside the odometry coverage or in a gap > {self.spec.max_gap:g} s",
                      f"poses.csv line {_lines([lines[i] for i in np.flatnonzero(~ok)])}", int((~ok).sum()))
        keep = np.flatnonzero(ok)
        return keep, odometry_increments(o[keep])

    def _derived_odometry(self, name: str, poses: np.ndarray) -> np.ndarray:
        """The ground-truth increments plus N(0, diag(σ²)) per frame (σ = ``[odometry] noise``), seeded by
        ``[odometry] seed`` and the sequence name; the first frame's increment is the identity."""
        inc = odometry_increments(poses)
        sigma = np.asarray(self.spec.odometry_noise)
        if len(inc) > 1 and sigma.any():
            rng = np.random.default_rng([self.spec.odometry_seed, zlib.crc32(name.encode())])
            inc[1:] += rng.normal(0.0, 1.0, (len(inc) - 1, 3)) * sigma
            inc[1:, 2] = se2.wrap(inc[1:, 2])
        return inc

    @property
    def fingerprint(self) -> dict[str, Any]:
        s = self.spec
        return {"name": self.name, "root": str(self.root), "map": self.map_names, "query": self.query_names,
                "odometry_noise": list(s.odometry_noise), "odometry_seed": s.odometry_seed, "max_gap": s.max_gap,
                "pose_frame": s.pose_frame}


# --------------------------------------------------------------------------------------------- the exporter
def _r(v: float) -> str:
    return repr(float(v))


def _toml_value(v: Any) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, float):
        return _r(v)
    return str(v)


def _plain_image(frame: Frame) -> bool:
    """Whether the file decodes to the frame's pixels as is (no adapter-specific ``load_image``)."""
    return type(frame).load_image is Frame.load_image


def write_folder(dataset: Dataset, directory: str | Path, *, source: Mapping[str, Any] | None = None,
                 line=lambda text: print(text, file=sys.stderr)) -> Path:
    """Write ``dataset`` (its map and query sequences) in the folder layout at ``directory`` (new or empty):
    image files copied byte for byte, or written as PNG from the adapter's decoded pixels where it decodes
    them itself (RobotCar's Bayer demosaicing); poses, timestamps, odometry increments and intrinsics in
    round-trip float text; tolerances, query stride and motion noise in dataset.toml. Returns ``directory``."""
    import cv2

    out = Path(directory)
    if out.exists() and any(out.iterdir()):
        raise UserError(f"datasets export: {out} exists and is not empty")
    out.mkdir(parents=True, exist_ok=True)
    maps, queries = dataset.map_sequences(), dataset.query_sequences()
    seqs = {s.name: s for s in maps + queries}
    for name in seqs:
        if not name or "/" in name or name.startswith("."):
            raise UserError(f"datasets export: sequence name {name!r} cannot be a folder name")
    sizes = set()
    for name, seq in seqs.items():
        d = out / name
        (d / "images").mkdir(parents=True)
        pose_rows, odo_rows = ["image,timestamp,x,y,yaw"], ["timestamp,dx,dy,dyaw"]
        for k, f in enumerate(seq.frames):
            if _plain_image(f):
                file = f"{k:06d}{Path(f.image_path).suffix.lower() or '.png'}"
                shutil.copyfile(f.image_path, d / "images" / file)
            else:
                img = f.load_image()
                file = f"{k:06d}.png"
                if not cv2.imwrite(str(d / "images" / file), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
                    raise UserError(f"datasets export: cannot write {d / 'images' / file}")
                sizes.add((img.shape[1], img.shape[0]))
            pose_rows.append(",".join([file, _r(f.timestamp), *map(_r, f.pose)]))
            odo_rows.append(",".join([_r(f.timestamp), *map(_r, f.odometry)]))
        (d / "poses.csv").write_text("\n".join(pose_rows) + "\n")
        (d / "odometry.csv").write_text("\n".join(odo_rows) + "\n")
        if seq.intrinsics is not None:
            K = np.asarray(seq.intrinsics, float)
            (d / "intrinsics.txt").write_text("".join(" ".join(map(_r, r)) + "\n" for r in K))
        line(f"  {name}: {len(seq)} frames")
    size = getattr(dataset, "image_size", None) or (sizes.pop() if len(sizes) == 1 else None)
    toml = [f"# written by bench datasets export from {dataset.name!r}; read with --dataset folder",
            f"name = {_toml_value(dataset.name)}", f"map = {_toml_value([s.name for s in maps])}",
            f"query = {_toml_value([s.name for s in queries])}", "", "[evaluation]",
            f"tolerances = {_toml_value([float(x) for x in dataset.tolerances])}",
            f"query_stride = {int(dataset.query_stride)}", "", "[motion]",
            f"noise = {_toml_value([float(x) for x in dataset.motion_noise])}"]
    if size:
        toml += ["", "[images]", f"width = {int(size[0])}", f"height = {int(size[1])}"]
    toml += ["", "[conditions]"] + [f"{_toml_value(n)} = {_toml_value(s.condition)}" for n, s in seqs.items()]
    if source:
        toml += ["", "[source]"] + [f"{_toml_value(k)} = {_toml_value(str(v))}" for k, v in source.items()]
    (out / "dataset.toml").write_text("\n".join(toml) + "\n")
    return out
