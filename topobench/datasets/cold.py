"""Dataset ``cold``: the COLD database, Freiburg part (Pronobis & Caputo 2009), in its native layout
(``reference/datasets.md`` §1).

Per sequence folder (``seq<N>_<cloudy|night|sunny><k>``, optionally with a prefix such as
``cold-freiburg_part_a_``): ``std_cam/t<sec>_x<x>_y<y>_a<yaw>.jpeg`` (the ground-truth pose is in the file
name: map frame, metres, CCW yaw), ``localization/places.lst`` (``<file name> <label>``) and
``odom_scans/odom.tdf`` (whitespace-separated; seconds col 3, microseconds col 4, x col 8, y col 9, yaw col
11). Odometry is interpolated at image times and used only for relative motion (its frame is not the map's).

Splits (paper ``sec:experiments:datasets``): ``paper`` — map Seq1 cloudy1–3 + Seq2 cloudy1–3, queries Seq1
night1, Seq2 night1, Seq1 sunny1; ``aliasing`` (``sec:experiments:pa``) — map Seq2 cloudy2, query Seq2
cloudy1. The lists are config keys (``map_sequences``, ``query_sequences``) for other traversals.
Tolerances (0.5 m, 5°), indoor motion-noise profile. COLD ships no calibration: the intrinsics are config
(default: 640×480, HFOV 68.9°, VFOV 54.4°, principal point at the centre, as in ``reference/datasets.md`` §1.8).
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
    interpolate_poses,
    odometry_increments,
    read_text,
)
from topobench.harness.errors import UserError
from topobench.harness.specs import Frame

__all__ = ["ColdDataset", "parse_image_name", "read_places", "read_odometry", "SPLITS"]

NAME_RE = re.compile(r"^t(\d+\.\d+)_x(-?\d+(?:\.\d+)?)_y(-?\d+(?:\.\d+)?)_a(-?\d+(?:\.\d+)?)\.jpeg$")
SEQ_RE = re.compile(r"seq(\d+)_(cloudy|night|sunny)(\d+)$")
SPLITS = {
    "paper": (["seq1_cloudy1", "seq1_cloudy2", "seq1_cloudy3", "seq2_cloudy1", "seq2_cloudy2", "seq2_cloudy3"],
              ["seq1_night1", "seq2_night1", "seq1_sunny1"]),
    "aliasing": (["seq2_cloudy2"], ["seq2_cloudy1"]),
}
HINT = ("COLD-Freiburg comes from https://www.cas.kth.se/COLD/ (download the Freiburg sequences: std_cam, "
        "odom_scans and localization folders of each); lay it out as <root>/freiburg/seq1_cloudy1/...")


def parse_image_name(name: str) -> tuple[float, np.ndarray] | None:
    """``t<sec>_x<x>_y<y>_a<yaw>.jpeg`` → (timestamp [s], pose (x, y, yaw)); None if the name does not match."""
    m = NAME_RE.match(name)
    if m is None:
        return None
    t, x, y, a = (float(g) for g in m.groups())
    pose = np.array([x, y, a])
    if not np.all(np.isfinite(pose)):
        return None
    return t, pose


def read_places(path: Path) -> dict[str, str]:
    """``localization/places.lst``: one ``<image file name> <label>`` per line (labels are opaque strings)."""
    out: dict[str, str] = {}
    for n, line in enumerate(read_text(path).splitlines(), 1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 2:
            raise DatasetFormatError(f"{path}:{n}: expected '<image name> <label>', got {line.strip()!r}")
        out[parts[0]] = parts[1]
    return out


def read_odometry(path: Path, problems: Problems | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``odom_scans/odom.tdf`` → (timestamps [s], poses (x, y, yaw)) with strictly increasing time.

    Timestamp = col 3 + 1e-6 · col 4 (never the string "sec.usec"). Rows with NaN values, duplicated or
    non-monotonic timestamps are skipped and counted in ``problems``.
    """
    rows = []
    for n, line in enumerate(read_text(path).splitlines(), 1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) < 12:
            raise DatasetFormatError(f"{path}:{n}: expected at least 12 whitespace-separated columns (CURE tdf "
                                     f"odometry), got {len(parts)}")
        try:
            sec, usec = int(parts[3]), int(parts[4])
            x, y, th = float(parts[8]), float(parts[9]), float(parts[11])
        except ValueError:
            raise DatasetFormatError(f"{path}:{n}: non-numeric field in {line.strip()[:80]!r}") from None
        rows.append((sec + 1e-6 * usec, x, y, th, n))
    if not rows:
        raise DatasetFormatError(f"{path}: no odometry rows")
    t_out, p_out = [], []
    for t, x, y, th, n in rows:
        if not np.all(np.isfinite([x, y, th])):
            if problems:
                problems.add("odometry rows with NaN", f"{path.name}:{n}")
            continue
        if t_out and t <= t_out[-1]:
            if problems:
                problems.add("odometry rows with duplicated or non-monotonic timestamps", f"{path.name}:{n}")
            continue
        t_out.append(t)
        p_out.append((x, y, th))
    if len(t_out) < 2:
        raise DatasetFormatError(f"{path}: {len(t_out)} usable odometry row(s) of {len(rows)}; at least 2 are needed "
                                 "to interpolate the motion between images")
    return np.array(t_out), np.array(p_out).reshape(-1, 3)


class ColdDataset(NamedSplitDataset):
    """COLD-Freiburg in its native layout (see the module docstring)."""

    name = "cold"
    tolerances = (0.5, 5.0)
    motion_noise = (0.025, 0.010, 0.015)
    default_conf: dict[str, Any] = {
        "data_root": None, "lab": "freiburg", "split": "paper", "map_sequences": "", "query_sequences": "",
        "width": 640, "height": 480, "hfov_deg": 68.9, "vfov_deg": 54.4, "odometry_max_gap": 1.0,
    }

    def __init__(self, data_root: str | None = None, lab: str = "freiburg", split: str = "paper",
                 map_sequences: str = "", query_sequences: str = "", width: int = 640, height: int = 480,
                 hfov_deg: float = 68.9, vfov_deg: float = 54.4, odometry_max_gap: float = 1.0) -> None:
        if split not in SPLITS:
            raise UserError(f"cold: unknown split {split!r}; splits: {', '.join(SPLITS)}")
        m, q = SPLITS[split]
        self.map_names = [s for s in map_sequences.split(",") if s] or m
        self.query_names = [s for s in query_sequences.split(",") if s] or q
        self._root_conf = data_root
        self.lab = lab
        self.split = split
        self.max_gap = float(odometry_max_gap)
        fx = width / 2 / np.tan(np.radians(hfov_deg) / 2)
        fy = height / 2 / np.tan(np.radians(vfov_deg) / 2)
        self.K = np.array([[fx, 0, width / 2], [0, fy, height / 2], [0, 0, 1.0]])
        self.image_size = (int(width), int(height))   # what the intrinsics describe (checked by datasets check)

    @cached_property
    def root(self) -> Path:
        root = data_root(self.name, self._root_conf, HINT)
        lab = inside_root(root, self.lab, "cold: dataset.lab")
        return lab if lab.is_dir() else root

    def _folder(self, name: str) -> Path:
        want = SEQ_RE.search(name)
        if want is None:
            raise UserError(f"cold: {name!r} is not a COLD sequence name (seq<N>_<cloudy|night|sunny><k>)")
        found = sorted(p for p in self.root.iterdir() if p.is_dir() and SEQ_RE.search(p.name))
        for p in found:
            if SEQ_RE.search(p.name).groups() == want.groups():
                return p
        raise UserError(f"cold: no folder for sequence {name} under {self.root} (looked for *{name}); found "
                        f"{', '.join(p.name for p in found) or 'no sequence folders'}. {HINT}")

    def read_traversal(self, name: str, probs: Problems) -> Traversal:
        """One traversal: frames in time order with file-name poses and interpolated odometry increments; the
        place label of each frame in ``extras["labels"]`` (None where places.lst has none)."""
        folder = self._folder(name)
        cam, odom = folder / "std_cam", folder / "odom_scans" / "odom.tdf"
        for need in (cam, odom):
            if not need.exists():
                raise UserError(f"cold: {name}: missing {need.relative_to(folder)} in {folder}. {HINT}")
        places_file = folder / "localization" / "places.lst"
        labels = read_places(places_file) if places_file.exists() else {}
        if not places_file.exists():
            probs.add("place labels: localization/places.lst is missing")
        entries = []
        for p in sorted(cam.iterdir()):
            parsed = parse_image_name(p.name)
            if parsed is None:
                probs.add("files in std_cam/ whose names are not t<sec>_x<x>_y<y>_a<yaw>.jpeg", p.name)
                continue
            entries.append((parsed[0], parsed[1], p))
        missing = [n for n in labels if not (cam / n).exists()]
        if missing:
            probs.add("places.lst entries without an image", missing[0], len(missing))
        entries.sort(key=lambda e: e[0])
        uniq = []
        for e in entries:
            if uniq and e[0] <= uniq[-1][0]:
                probs.add("images with a duplicated timestamp", e[2].name)
                continue
            uniq.append(e)
        if not uniq:
            raise UserError(f"cold: {name}: no images named t<sec>_x<x>_y<y>_a<yaw>.jpeg in {cam}")
        t_odo, p_odo = read_odometry(odom, probs)
        t_img = np.array([e[0] for e in uniq])
        o, ok = interpolate_poses(t_odo, p_odo, t_img, self.max_gap)
        if (~ok).any():
            probs.add(f"images outside the odometry coverage or in a gap > {self.max_gap:g} s",
                      uniq[int(np.flatnonzero(~ok)[0])][2].name, int((~ok).sum()))
        keep = np.flatnonzero(ok)
        inc = odometry_increments(o[keep])
        frames = [Frame(k, float(uniq[i][0]), uniq[i][2], uniq[i][1], inc[k]) for k, i in enumerate(keep)]
        return Traversal(frames, self.K.copy(), condition=SEQ_RE.search(name).group(2),
                         extras={"labels": [labels.get(uniq[i][2].name) for i in keep]})

    @property
    def fingerprint(self) -> dict[str, Any]:
        return {"name": self.name, "root": str(self.root), "lab": self.lab, "map": self.map_names,
                "query": self.query_names, "K": self.K.round(4).tolist(), "max_gap": self.max_gap}
