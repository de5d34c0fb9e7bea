"""The public interfaces of topobench plugins (DESIGN.md §3.2).

Third-party packages implement these to add descriptors, FF3D models, methods and datasets. They are small
and typed on purpose; ``topobench.testing`` has a conformance helper to check an implementation.
"""

from __future__ import annotations

import abc
import hashlib
import json
import math
import os
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

__all__ = ["Descriptor", "FF3DModel", "FF3DFailure", "FF3DOutput", "Dataset", "Sequence", "Frame", "QueryFrame",
           "Method", "DeployableMap", "Estimate", "MethodContext", "load_image", "directory_size", "Spec", "Progress",
           "ArtifactStore", "PluginContext", "default_context", "PluginRegistry", "key_of", "default_cache_dir"]


#: The most pixels an image file may declare (2^27, e.g. 16384×8192; a decompression bomb claims 30000×30000).
MAX_IMAGE_PIXELS = 2**27


def _check_size(path: str | os.PathLike[str]) -> None:
    """``ValueError`` when a PNG's IHDR or a JPEG's SOF segment declares over :data:`MAX_IMAGE_PIXELS` (no decode)."""
    with open(path, "rb") as fh:
        head, size = fh.read(24), None
        if head[:8] == b"\x89PNG\r\n\x1a\n":
            size = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
        fh.seek(2)
        while size is None and head[:2] == b"\xff\xd8" and len(seg := fh.read(4)) == 4 and seg[0] == 0xFF:
            if 0xC0 <= seg[1] <= 0xCF and seg[1] not in (0xC4, 0xC8, 0xCC):
                size = int.from_bytes((sof := fh.read(5))[3:5], "big"), int.from_bytes(sof[1:3], "big")
            else:
                fh.seek(int.from_bytes(seg[2:4], "big") - 2, 1)
    if size is not None and size[0] * size[1] > MAX_IMAGE_PIXELS:
        raise ValueError(f"image {path}: {size[0]}×{size[1]} pixels, over the limit of {MAX_IMAGE_PIXELS}")


def load_image(path: str | os.PathLike[str]) -> NDArray[np.uint8]:
    """Load an image file as an H×W×3 uint8 RGB array (its size checked first: :func:`_check_size`). A 16-bit
    file keeps its values when all fit 8 bits (OpenCV's high byte would be black), else is scaled by 255/65535."""
    import cv2

    _check_size(path)
    img = cv2.imread(os.fspath(path), cv2.IMREAD_COLOR | cv2.IMREAD_ANYDEPTH)
    if img is None:
        raise FileNotFoundError(f"cannot read image {path}")
    if img.dtype != np.uint8:
        img = img.astype(np.uint8) if img.max() < 256 else np.round(img / 257.0).astype(np.uint8)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


# ---------------------------------------------------------------------------------- what plugins are handed
def key_of(*parts: Any) -> str:
    """Content key (sha256 hex) of JSON-serialisable parts: every cache key and the world fingerprint."""
    blob = json.dumps(parts, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def default_cache_dir() -> Path:
    """The unconfigured cache root: ``$TOPOBENCH_CACHE``, else ``${XDG_CACHE_HOME:-~/.cache}/topobench``."""
    env = os.environ.get("TOPOBENCH_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "topobench"


@dataclass(frozen=True)
class Spec:
    """A config key's declared type and range: ``lo``/``hi`` bounds (``None``: unbounded), open or closed, or
    ``choices``; floats must be finite. Plugins declare theirs as ``conf_specs`` (key → Spec), which the
    harness checks before any work (:mod:`topobench.harness.host.validate`) and ``--show-config`` prints."""

    type: type
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[str, ...] | None = None

    def allowed(self) -> str:
        """The allowed values in words, e.g. ``a float in [0, 1]``, ``an integer ≥ 1``."""
        if self.choices is not None:
            return "one of " + ", ".join(self.choices)
        kind = {int: "an integer", float: "a finite number", bool: "true or false", str: "a string"}.get(
            self.type, self.type.__name__)
        if self.lo is not None and self.hi is not None:
            return f"{kind} in {'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}{')' if self.hi_open else ']'}"
        if self.lo is not None:
            return f"{kind} {'>' if self.lo_open else '≥'} {self.lo:g}"
        if self.hi is not None:
            return f"{kind} {'<' if self.hi_open else '≤'} {self.hi:g}"
        return kind

    def ok(self, value: Any) -> bool:
        if self.choices is not None:
            return value in self.choices
        if self.type is bool:
            return isinstance(value, bool)
        if self.type in (int, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return False
            if self.type is int and not float(value).is_integer():
                return False
            v = float(value)
            if not math.isfinite(v):
                return False
            if self.lo is not None and (v < self.lo or (self.lo_open and v == self.lo)):
                return False
            if self.hi is not None and (v > self.hi or (self.hi_open and v == self.hi)):
                return False
            return True
        return isinstance(value, self.type)


class Progress(Protocol):
    """Where a plugin reports a counted stage: ``progress(label, done, total)`` (bars on a terminal, plain
    lines in a log; ``--quiet`` silences it)."""

    def __call__(self, label: str, done: int, total: int) -> None: ...


class ArtifactStore:
    """Where a plugin keeps what it generates and reuses (a synthetic world): a directory per ``kind`` under the
    cache root, and the content check of its files. A run hands its cache (``topobench.harness.store.cache.Cache``,
    a subclass that remembers each file's hash by its stat signature across processes, so a check costs one
    ``stat`` per file); this base class, a plugin's fallback outside a run, reads every file on every check and
    remembers nothing. Generated inputs ignore ``--no-cache`` and ``--overwrite``."""

    def __init__(self, root: str | os.PathLike[str] | None = None) -> None:
        self.root = Path(root) if root is not None else default_cache_dir()

    def directory(self, kind: str) -> Path:
        """The directory of the entries of ``kind`` (not created)."""
        return self.root / kind

    def verified_hashes(self, directory: Path, files: Iterable[str]) -> tuple[dict[str, str], dict[str, str]]:
        """(each file's sha256 now, those of the previous check); OSError if a file is unreadable. The base
        class keeps no previous check, so its second dict is empty."""
        hashes = {}
        for rel in files:
            with open(os.path.join(directory, rel), "rb") as fh:
                hashes[rel] = hashlib.file_digest(fh, "sha256").hexdigest()
        return hashes, {}

    def forget(self, directory: Path) -> None:
        """Drop what the checks remember of ``directory`` (it was removed or replaced); the base remembers
        nothing."""


@dataclass(frozen=True)
class PluginContext:
    """What the harness hands a plugin besides its configuration (:meth:`Dataset.bind`): where to report
    progress and where to keep and verify what it generates. Plugins import nothing else of the harness."""

    progress: Progress | None = None
    store: ArtifactStore = field(default_factory=ArtifactStore)


def default_context() -> PluginContext:
    """The context of a plugin used outside a run and never bound (a script): no progress, and the default
    cache directory checked by the plain :class:`ArtifactStore`. The harness binds every dataset it creates
    (``bench run``, ``bench world preview``, ...) with its progress printer and its cache instead."""
    return PluginContext(None, ArtifactStore())


class PluginRegistry(Protocol):
    """What a plugin's ``topobench_register(registry)`` hook is handed: the ``add_*`` calls of the harness's
    registry (``topobench.harness.host.registry.Registry``). ``factory`` is a class, a callable, or a
    ``"module:attribute"`` string imported on first use; ``conf`` is the preset's configuration, ``status`` says
    whether the entry can run (e.g. its weights are missing), ``weights`` the files it needs (``WeightSpec``s of
    ``topobench.plugins.weights``)."""

    def add_descriptor(self, name: str, factory: Any, conf: dict[str, Any] | None = None, *, status: Any = None,
                       description: str = "", weights: Iterable[Any] = ()) -> None: ...

    def add_ff3d(self, name: str, factory: Any, conf: dict[str, Any] | None = None, *, status: Any = None,
                 description: str = "", weights: Iterable[Any] = ()) -> None: ...

    def add_method(self, name: str, factory: Any, conf: dict[str, Any] | None = None, *, status: Any = None,
                   description: str = "", weights: Iterable[Any] = ()) -> None: ...

    def add_dataset(self, name: str, factory: Any, conf: dict[str, Any] | None = None, *, status: Any = None,
                    description: str = "", weights: Iterable[Any] = ()) -> None: ...


# ----------------------------------------------------------------------------------------------- descriptors
class Descriptor(abc.ABC):
    """A global image descriptor ``φ``: images → L2-normalised rows.

    Subclasses set ``name`` and ``dim`` and implement :meth:`describe`. The plugin does its own resizing,
    normalisation and batching. ``fingerprint`` identifies the computation (family, preset, weights checksum,
    code version) and keys every cache of its outputs.
    """

    name: str = "descriptor"
    dim: int = 0
    #: True when the descriptor must be fitted on the map images before use (e.g. a VLAD vocabulary).
    needs_fit: bool = False

    @abc.abstractmethod
    def describe(self, images: list[NDArray[np.uint8]]) -> NDArray[np.float32]:
        """Return an ``(N, dim)`` float32 array with unit-norm rows for N H×W×3 uint8 RGB images."""

    def fit(self, images: Iterable[NDArray[np.uint8]], *, rng: np.random.Generator) -> None:
        """Learn data-dependent parameters from map images (only when ``needs_fit``)."""
        return None  # noqa: B027 - optional hook with a no-op default

    @property
    def fingerprint(self) -> dict[str, Any]:
        """JSON-serialisable identity of the computation."""
        return {"name": self.name, "dim": self.dim}


# ---------------------------------------------------------------------------------------------------- FF3D
class FF3DFailure(RuntimeError):
    """The FF3D model could not produce usable poses; the filter skips the metric term for that step."""


@dataclass
class FF3DOutput:
    """Camera-to-world poses (N, 4, 4) in the model frame, OpenCV axes; optional per-image confidence."""

    poses: NDArray[np.float64]
    confidence: NDArray[np.float64] | None = None


class FF3DModel(abc.ABC):
    """A feed-forward 3-D model ``g`` (paper ``eq:ff3d``): images → camera-to-world poses.

    ``infer`` returns ``(N, 4, 4)`` float64 camera-to-world poses in the model's own frame with OpenCV camera
    axes (x right, y down, z forward), at any scale. ``input_size`` (W, H) is the resolution the model works
    at; map images stored for it are resized to it.
    """

    name: str = "ff3d"
    input_size: tuple[int, int] = (518, 392)

    @abc.abstractmethod
    def infer(
        self, images: list[NDArray[np.uint8]], intrinsics: NDArray[np.float64] | None = None
    ) -> NDArray[np.float64] | FF3DOutput:
        """Poses of ``images`` (first = the query). Raise :class:`FF3DFailure` when it cannot."""

    @property
    def fingerprint(self) -> dict[str, Any]:
        return {"name": self.name, "input_size": list(self.input_size)}


# ------------------------------------------------------------------------------------------------ datasets
@dataclass(frozen=True)
class Frame:
    """One georeferenced image: ground-truth SE(2) pose in the map frame and the odometry increment from the
    previous frame in its body frame (identity for the first frame)."""

    index: int
    timestamp: float
    image_path: Path
    pose: NDArray[np.float64]
    odometry: NDArray[np.float64]

    def load_image(self) -> NDArray[np.uint8]:
        return load_image(self.image_path)


@dataclass
class Sequence:
    """A named traversal: a list of frames and the camera intrinsics of its images (3×3) when known."""

    name: str
    frames: list[Frame]
    intrinsics: NDArray[np.float64] | None = None
    condition: str = ""
    #: How ``Frame.load_image`` turns the files into pixels when that is not a plain decode (e.g. RobotCar's
    #: Bayer demosaicing and undistortion LUT); part of every cache key of the images.
    image_transform: str = ""
    #: What an adapter knows of the traversal beyond the contract, by name (e.g. COLD's per-frame place
    #: ``labels``, 4Seasons' nanosecond ``frame_ids``, RobotCar's microsecond ``timestamps_us``); no cache key
    #: and no result reads it.
    extras: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def poses(self) -> NDArray[np.float64]:
        return np.array([f.pose for f in self.frames]).reshape(-1, 3)


class Dataset(abc.ABC):
    """A dataset: map sequences, query sequences, tolerances and the motion-noise profile of Table 1."""

    name: str = "dataset"
    #: Evaluation tolerances (r [m], δ [deg]) of ``sec:experiments:metrics``.
    tolerances: tuple[float, float] = (0.5, 5.0)
    #: Motion-noise standard deviations (σx [m], σy [m], σθ [rad]) per frame (``tab:experimental_parameters``).
    motion_noise: tuple[float, float, float] = (0.025, 0.010, 0.015)
    #: Evaluate every k-th query frame, composing the odometry of the skipped ones (RobotCar: 10).
    query_stride: int = 1
    #: The harness's services for this dataset (set by :meth:`bind`; ``None``: :func:`default_context`).
    context: PluginContext | None = None

    def bind(self, context: PluginContext) -> Dataset:
        """Receive the harness's progress and artifact store before any sequence is read (the harness binds
        every dataset it creates for a run); returns the dataset."""
        self.context = context
        return self

    @abc.abstractmethod
    def map_sequences(self) -> list[Sequence]:
        """The map traversals."""

    @abc.abstractmethod
    def query_sequences(self) -> list[Sequence]:
        """The query traversals, each evaluated as its own run."""

    def query(self, name: str) -> Sequence:
        for q in self.query_sequences():
            if q.name == name:
                return q
        names = [q.name for q in self.query_sequences()]
        from topobench.harness.errors import UserError

        raise UserError(f"dataset {self.name!r} has no query {name!r}; its queries are {', '.join(names)}")

    @property
    def intrinsics(self) -> NDArray[np.float64] | None:
        seqs = self.map_sequences()
        return seqs[0].intrinsics if seqs else None

    @property
    def fingerprint(self) -> dict[str, Any]:
        return {"name": self.name}


# ------------------------------------------------------------------------------------------------- methods
@dataclass(frozen=True)
class QueryFrame:
    """What a method sees of a query frame: no ground truth."""

    index: int
    timestamp: float
    image: NDArray[np.uint8]
    odometry: NDArray[np.float64]
    intrinsics: NDArray[np.float64] | None
    descriptor: NDArray[np.float32] | None = None


@dataclass
class Estimate:
    """A method's pose estimate for one query frame, with free-form per-frame diagnostics."""

    index: int
    pose: NDArray[np.float64]
    diagnostics: dict[str, Any] = field(default_factory=dict)


def directory_size(path: str | os.PathLike[str]) -> int:
    """Total bytes of the regular files under ``path``, without the cache's verification bookkeeping (each
    file's checksum and the stamp of verified files: not part of what a deployed map needs)."""
    total = 0
    for root, _, files in os.walk(path):
        for f in files:
            if f in _BOOKKEEPING or f.startswith(".tmp-stamp-"):
                continue
            total += os.path.getsize(os.path.join(root, f))
    return total


_BOOKKEEPING = frozenset({".files.json", ".sha256-stamp.json"})


class DeployableMap(abc.ABC):
    """What ``localize`` needs online; saved to a directory, measured there and loaded back."""

    @abc.abstractmethod
    def save(self, directory: Path) -> None:
        """Write every file ``localize`` needs into ``directory`` (no pickle)."""

    @classmethod
    @abc.abstractmethod
    def load(cls, directory: Path) -> "DeployableMap":
        """Read a map written by :meth:`save`."""

    @staticmethod
    def size_bytes(directory: Path) -> int:
        """Measured on-disk size of a saved map."""
        return directory_size(directory)

    @staticmethod
    def write_json(path: Path, obj: Mapping[str, Any]) -> None:
        path.write_text(json.dumps(obj, indent=1, sort_keys=True))


@dataclass
class MethodContext:
    """What a method gets besides the map and the query stream."""

    descriptor: Descriptor
    ff3d: FF3DModel | None
    rng: np.random.Generator
    config: Mapping[str, Any]
    cache: Any
    timer: Any
    dataset: Dataset
    map_intrinsics: NDArray[np.float64] | None = None


class Method(abc.ABC):
    """A localization method: builds a deployable map offline, then localizes a query stream online."""

    name: str = "method"
    #: Whether the method calls an FF3D model (runs that do not are deduplicated across FF3D choices).
    uses_ff3d: bool = True
    #: Whether the method is stochastic (deterministic ones run once whatever the seeds).
    stochastic: bool = True
    #: Whether its deployable map keeps reference images (leaderboard underlines the smallest such map).
    keeps_images: bool = True
    #: Relative cost of one run (scheduling hint only: costlier runs start first, so a grid's last minutes
    #: are not one long run with the other workers idle).
    cost_hint: float = 1.0
    #: The DeployableMap subclass ``localize`` expects (used to load the saved map back).
    map_type: type[DeployableMap]

    @abc.abstractmethod
    def build_map(
        self, map_sequences: list[Sequence], map_descriptors: NDArray[np.float32], context: MethodContext
    ) -> DeployableMap:
        """Build the deployable map from all map frames (concatenated in sequence order) and their descriptors."""

    @abc.abstractmethod
    def localize(
        self, deployable_map: DeployableMap, query_stream: Iterable[QueryFrame], context: MethodContext
    ) -> Iterator[Estimate]:
        """Yield one :class:`Estimate` per query frame."""
