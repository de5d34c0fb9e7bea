"""Shared pieces of the real-dataset adapters (``reference/datasets.md`` §0): data roots, planar-pose
interpolation at image times, odometry increments, and explicit reporting of skipped data."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from topobench.geometry import se2
from topobench.harness.errors import UserError
from topobench.harness.specs import Dataset, Sequence

__all__ = ["NamedSplitDataset", "data_root", "data_status", "interpolate_poses",
           "odometry_increments", "Problems", "DatasetFormatError", "read_text", "inside_root"]


class DatasetFormatError(UserError):
    """A dataset file that cannot be read as its native format (names the file and line)."""


def read_text(path: Path) -> str:
    """A dataset text file's content; a binary or non-UTF-8 file is a :class:`DatasetFormatError` naming it."""
    data = Path(path).read_bytes()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DatasetFormatError(f"{path}: not a text file (undecodable byte at offset {exc.start})") from None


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


class NamedSplitDataset(Dataset):
    """A real dataset whose split is two lists of traversal names (``map_names``, ``query_names``), each
    loaded once by :meth:`load_sequence` (an adapter that must see all traversals together overrides
    ``_sequences``)."""

    map_names: list[str]
    query_names: list[str]

    def load_sequence(self, name: str) -> Sequence:
        raise NotImplementedError

    @cached_property
    def _sequences(self) -> dict[str, Sequence]:
        for n in self.map_names + self.query_names:
            if "/" in n or "\\" in n or n in (".", "..") or n != n.strip():
                raise UserError(f"{self.name}: {n!r} is not a sequence name (a name inside the data root, not a "
                                "path); see dataset.map_sequences / dataset.query_sequences")
        return {n: self.load_sequence(n) for n in dict.fromkeys(self.map_names + self.query_names)}

    def map_sequences(self) -> list[Sequence]:
        return [self._sequences[n] for n in self.map_names]

    def query_sequences(self) -> list[Sequence]:
        return [self._sequences[n] for n in self.query_names]
