"""Baseline ``vpr-ff3d`` (paper ``sec:experiments:implementation``, Baselines): for each query, the K map
images nearest in descriptor space (cosine) from the **complete** map — original images, no FPS, no
resizing, no recompression — the FF3D call on query + references, planar projection, robust Sim(2)
alignment to the references' map poses, that pose as the estimate. No filtering: deterministic. When the
metric step fails the estimate falls back to the top-1 reference's pose (counted as ``fallback``)."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from topobench.harness.specs import DeployableMap, Estimate, Method, MethodContext, QueryFrame
from topobench.localization.images import LazyImage, decode_image, file_source, query_image
from topobench.localization.metric import metric_observation, require_ff3d
from topobench.localization.retrieval import build_index, retrieve, unit_rows
from topobench.localization.topomap import load_npz, save_npz

#: ``retrieve`` and ``unit_rows`` live in topobench.localization.retrieval; re-exported for old imports
__all__ = ["VprFF3D", "ImageMap", "retrieve", "unit_rows"]


class ImageMap(DeployableMap):
    """Every map image, descriptors, poses and intrinsics. An image is its original file, copied byte for byte,
    where the dataset's frames decode their files plainly; where they transform them (``Sequence.image_transform``,
    e.g. RobotCar's Bayer demosaicing), the frame's pixels as a lossless PNG, so that the map holds what the
    queries are compared with (``loaders[i]``: the frame's ``load_image``, or None for a plain copy)."""

    def __init__(self, poses: np.ndarray, desc: np.ndarray, K: np.ndarray | None, files: list[Path],
                 directory: Path | None = None, loaders: list[Callable[[], np.ndarray] | None] | None = None
                 ) -> None:
        self.poses, self.desc, self.K, self.files = poses, desc, K, files
        self._dir = directory
        self.loaders = loaders if loaders is not None else [None] * len(files)

    def save(self, directory: Path) -> None:
        import cv2

        directory = Path(directory)
        (directory / "images").mkdir(parents=True, exist_ok=True)
        names = []
        for i, (f, load) in enumerate(zip(self.files, self.loaders, strict=True)):
            if load is None:
                name = f"{i:06d}{Path(f).suffix}"
                shutil.copyfile(f, directory / "images" / name)
            else:
                name = f"{i:06d}.png"
                ok, buf = cv2.imencode(".png", cv2.cvtColor(load(), cv2.COLOR_RGB2BGR))
                if not ok:
                    raise ValueError(f"PNG encoding of map image {f} failed")
                (directory / "images" / name).write_bytes(buf.tobytes())
            names.append(name)
        arrays = {"poses": self.poses, "desc": self.desc}
        if self.K is not None:
            arrays["K"] = self.K
        save_npz(directory / "map.npz", arrays)
        (directory / "images.json").write_text(json.dumps(names))

    @classmethod
    def load(cls, directory: Path) -> "ImageMap":
        directory = Path(directory)
        a = load_npz(directory / "map.npz")
        names = json.loads((directory / "images.json").read_text())
        return cls(a["poses"], a["desc"], a.get("K"), [directory / "images" / n for n in names], directory)

    def image(self, i: int) -> np.ndarray:
        load = self.loaders[i]
        return decode_image(self.files[i]) if load is None else load()

    def lazy_image(self, i: int) -> LazyImage:
        """Map image ``i`` decoded on first use, named by its file's sha256 (memoised per map)."""
        memo = self.__dict__.setdefault("_sources", {})
        if i not in memo:
            memo[i] = file_source(self.files[i])
        return LazyImage(memo[i], lambda: self.image(i))


class VprFF3D(Method):
    name = "vpr-ff3d"
    uses_ff3d = True
    stochastic = False
    cost_hint = 2.0   # an FF3D call with K = 9 full-size references on every frame
    keeps_images = True
    map_type = ImageMap
    config_sections = ("references", "alignment", "retrieval")
    summary_keys = ("fallback",)
    stateless = True   # one frame's estimate depends on that frame alone: K starts are scored from one pass
    default_conf: dict[str, Any] = {}
    #: ``alignment.rotation=auto``: the rotation from the references' heading offsets. Measured on the validation
    #: world (dataset.seed=1, every query): AUC 0.592 headings vs 0.458 joint vs 0.370 positions (README).
    auto_rotation = "headings"

    def rotation_mode(self, cfg) -> str:
        """``alignment.rotation``; ``auto`` is :attr:`auto_rotation`."""
        mode = cfg["alignment"]["rotation"]
        return self.auto_rotation if mode == "auto" else mode

    def build_map(self, map_sequences, map_descriptors, context: MethodContext) -> ImageMap:
        frames = [f for s in map_sequences for f in s.frames]
        Ks = [s.intrinsics for s in map_sequences for _ in s.frames]
        K = np.array(Ks) if all(k is not None for k in Ks) else None
        loaders = [f.load_image if s.image_transform else None for s in map_sequences for f in s.frames]
        return ImageMap(np.array([f.pose for f in frames]), np.asarray(map_descriptors, np.float32), K,
                        [f.image_path for f in frames], loaders=loaders)

    def localize(self, deployable_map: DeployableMap, query_stream: Iterable[QueryFrame],
                 context: MethodContext) -> Iterator[Estimate]:
        m: ImageMap = deployable_map  # type: ignore[assignment]
        require_ff3d(context, "vpr-ff3d")
        cfg = context.config
        k = int(cfg["references"]["k"])
        rotation = self.rotation_mode(cfg)
        with context.timer("references"):
            index = build_index(m.desc, cfg["retrieval"]["index"])
        for q in query_stream:
            diag: dict[str, Any] = {}
            with context.timer("references"):
                refs = index.search(q.descriptor, k)
            with context.timer("decode"):
                q_img = query_image(q)
                ref_imgs = [m.lazy_image(int(r)) for r in refs]   # decoded on an FF3D cache miss
            al = metric_observation(context, q_img, q.intrinsics, refs, ref_imgs, m.poses, m.K, rotation=rotation,
                                    diag=diag)
            pose = None if al is None else al.pose
            diag["fallback"] = int(pose is None)
            if pose is None:
                pose = m.poses[refs[0]].copy()
            yield Estimate(q.index, pose, diag)
