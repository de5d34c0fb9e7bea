"""Shared pieces of the real-dataset adapters (``reference/datasets.md`` §0): data roots, planar-pose
interpolation at image times, odometry increments, and explicit reporting of skipped data."""

from __future__ import annotations

import csv
import io
import os
import sys
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from topobench.geometry import se2
from topobench.harness.errors import UserError
from topobench.harness.specs import Dataset, Frame, Sequence

__all__ = ["NamedSplitDataset", "Traversal", "data_root", "data_status", "interpolate_poses",
           "odometry_increments", "Problems", "DatasetFormatError", "read_text", "read_csv", "inside_root",
           "common_route_mask"]


class DatasetFormatError(UserError):
    """A dataset file that cannot be read as its native format (names the file and line)."""


def read_text(path: Path) -> str:
    """A dataset text file's content; a binary or non-UTF-8 file is a :class:`DatasetFormatError` naming it."""
    data = Path(path).read_bytes()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DatasetFormatError(f"{path}: not a text file (undecodable byte at offset {exc.start})") from None


def read_csv(path: Path, need: Iterable[str]) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """A CSV file read **by header name**: its header (names stripped) and its non-empty rows with their line
    numbers; a :class:`DatasetFormatError` names the columns in ``need`` that the header lacks."""
    with io.StringIO(read_text(path), newline="") as fh:
        reader = csv.reader(fh)
        header = [h.strip() for h in next(reader, [])]
        missing = [c for c in need if c not in header]
        if missing:
            raise DatasetFormatError(f"{path}:1: header lacks {', '.join(missing)} (got {', '.join(header)})")
        return header, [(n, row) for n, row in enumerate(reader, 2) if row]


def common_route_mask(positions: list[NDArray[np.float64]], radius: float) -> list[NDArray[np.bool_]]:
    """Per traversal, which frames lie within ``radius`` metres of some frame of *every* other traversal."""
    from scipy.spatial import cKDTree

    trees = [cKDTree(p[:, :2]) for p in positions]
    masks = []
    for i, p in enumerate(positions):
        m = np.ones(len(p), bool)
        for j, tree in enumerate(trees):
            if j != i:
                d, _ = tree.query(p[:, :2], k=1)
                m &= d <= radius
        masks.append(m)
    return masks


def inside_root(root: Path, sub: str | os.PathLike[str], what: str) -> Path:
    """``root / sub``, refused unless it resolves inside ``root`` (a configured name such as
    ``../elsewhere`` or an absolute path never reads outside the data root)."""
    path = Path(root) / sub
    base = Path(root).resolve()
    target = path.resolve()
    if target != base and base not in target.parents:
        raise UserError(f"{what} {str(sub)!r} resolves to {target}, outside the data root {base}")
    return path


def data_status(name: str):
    """A registry status probe: "ready" when ``$TOPOBENCH_DATA_<NAME>`` (or a configured root) is a directory."""
    env = f"TOPOBENCH_DATA_{name.upper().replace('-', '_')}"

    def status(conf: dict) -> str:
        root = conf.get("data_root") or os.environ.get(env)
        if not root:
            return f"needs data: --data-root DIR or {env}"
        return "ready" if Path(root).expanduser().is_dir() else f"needs data: {root} is not a directory"

    return status


def data_root(name: str, configured: str | os.PathLike[str] | None, hint: str) -> Path:
    """The dataset's root: ``dataset.data_root`` (``--data-root``), else ``$TOPOBENCH_DATA_<NAME>``; a clear
    error naming both, and where to obtain the data (``hint``), when neither points at a directory."""
    env = f"TOPOBENCH_DATA_{name.upper().replace('-', '_')}"
    root = configured or os.environ.get(env)
    if not root:
        raise UserError(f"dataset {name!r}: no data root; pass --data-root DIR or set {env}. {hint}")
    path = Path(root).expanduser()
    if not path.is_dir():
        raise UserError(f"dataset {name!r}: data root {path} is not a directory. {hint}")
    return path


@dataclass
class Problems:
    """Per-sequence counts of skipped data; printed once, never dropped silently."""

    sequence: str
    counts: dict[str, int] = field(default_factory=dict)
    examples: dict[str, str] = field(default_factory=dict)

    def add(self, what: str, example: str = "", n: int = 1) -> None:
        self.counts[what] = self.counts.get(what, 0) + n
        if example and what not in self.examples:
            self.examples[what] = example

    def lines(self) -> list[str]:
        return [f"{self.sequence}: skipped {n} {what}" + (f" (e.g. {self.examples[what]})" if what in self.examples
                                                          else "") for what, n in self.counts.items()]

    def report(self, stream=None) -> None:
        for line in self.lines():
            print(f"warning: {line}", file=stream or sys.stderr)


def interpolate_poses(t_src: NDArray[np.float64], poses: NDArray[np.float64], t: NDArray[np.float64],
                      max_gap: float = np.inf) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Planar poses at times ``t``: linear in x, y and angle-aware in yaw (``θ_a + f·wrap(θ_b − θ_a)``)
    between the bracketing samples of strictly increasing ``t_src``. Returns the poses and a mask of the
    times that are covered (inside the samples' span, bracket not wider than ``max_gap`` seconds)."""
    t_src, t = np.asarray(t_src, np.float64), np.asarray(t, np.float64)
    poses = np.asarray(poses, np.float64)
    j = np.searchsorted(t_src, t, side="right")
    ok = (j > 0) & (j < len(t_src)) | ((j == len(t_src)) & (len(t_src) > 0) & (t == t_src[-1]))
    j = np.clip(j, 1, max(len(t_src) - 1, 1))
    a, b = j - 1, j
    span = t_src[b] - t_src[a] if len(t_src) > 1 else np.zeros_like(t)
    ok &= span <= max_gap
    f = np.where(span > 0, (t - t_src[a]) / np.where(span > 0, span, 1.0), 0.0)
    f = np.clip(f, 0.0, 1.0)
    out = np.empty((len(t), 3))
    out[:, :2] = poses[a, :2] + f[:, None] * (poses[b, :2] - poses[a, :2])
    out[:, 2] = se2.wrap(poses[a, 2] + f * se2.wrap(poses[b, 2] - poses[a, 2]))
    return out, ok


def odometry_increments(poses: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pose ``k`` in the frame of pose ``k−1`` (``§0``: dx, dy in the body frame, wrapped dθ); identity first."""
    poses = np.asarray(poses, np.float64)
    out = np.zeros_like(poses)
    if len(poses) > 1:
        out[1:] = se2.between(poses[:-1], poses[1:])
    return out


@dataclass
class Traversal:
    """One traversal as an adapter reads it (:meth:`NamedSplitDataset.read_traversal`); the base turns it into
    the :class:`~topobench.harness.specs.Sequence` of that name."""

    frames: list[Frame]
    intrinsics: NDArray[np.float64] | None = None
    condition: str = ""
    image_transform: str = ""
    #: :attr:`Sequence.extras <topobench.harness.specs.Sequence.extras>`
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def poses(self) -> NDArray[np.float64]:
        return np.array([f.pose for f in self.frames]).reshape(-1, 3)


class NamedSplitDataset(Dataset):
    """A real dataset whose split is two lists of traversal names (``map_names``, ``query_names``).

    A template method: the base checks the names, gives each traversal a fresh :class:`Problems` (the skipped
    data, in :attr:`problems`), has the adapter read it (hook :meth:`read_traversal`), lets the adapter see all
    traversals together (hook :meth:`restrict`, e.g. RobotCar's common route), makes the
    :class:`~topobench.harness.specs.Sequence` of each and reports the problems once. Adapters add free-text
    :attr:`notes` (``bench datasets check`` prints both)."""

    map_names: list[str]
    query_names: list[str]

    @cached_property
    def problems(self) -> dict[str, Problems]:
        """Per traversal, in load order: what was skipped while reading it."""
        return {}

    @cached_property
    def notes(self) -> list[str]:
        """Observations about the data that are not skipped data (e.g. a ground-truth fallback)."""
        return []

    def read_traversal(self, name: str, problems: Problems) -> Traversal:
        """Hook: read one traversal from the native layout, counting every skipped item in ``problems``."""
        raise NotImplementedError

    def restrict(self, traversals: dict[str, Traversal]) -> dict[str, Traversal]:
        """Hook: the traversals once all are read (an adapter restricts or completes them together); default
        as read."""
        return traversals

    def _read(self, name: str) -> Traversal:
        problems = self.problems[name] = Problems(name)
        return self.read_traversal(name, problems)

    def _finish(self, traversals: dict[str, Traversal]) -> dict[str, Sequence]:
        out = {n: Sequence(n, t.frames, t.intrinsics, t.condition, t.image_transform, extras=t.extras)
               for n, t in self.restrict(traversals).items()}
        for n in traversals:
            self.problems[n].report()
        return out

    def load_sequence(self, name: str) -> Sequence:
        """One traversal on its own: read (:meth:`read_traversal`), restricted as a dataset of that traversal
        alone (:meth:`restrict`), as a Sequence, its problems recorded and reported."""
        return self._finish({name: self._read(name)})[name]

    @cached_property
    def _sequences(self) -> dict[str, Sequence]:
        for n in self.map_names + self.query_names:
            if "/" in n or "\\" in n or n in (".", "..") or n != n.strip():
                raise UserError(f"{self.name}: {n!r} is not a sequence name (a name inside the data root, not a "
                                "path); see dataset.map_sequences / dataset.query_sequences")
        return self._finish({n: self._read(n) for n in dict.fromkeys(self.map_names + self.query_names)})

    def map_sequences(self) -> list[Sequence]:
        return [self._sequences[n] for n in self.map_names]

    def query_sequences(self) -> list[Sequence]:
        return [self._sequences[n] for n in self.query_names]
