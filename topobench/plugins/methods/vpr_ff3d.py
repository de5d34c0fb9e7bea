"""Baseline ``vpr-ff3d`` (paper ``sec:experiments:implementation``, Baselines): for each query, the K map
images nearest in descriptor space (cosine) from the **complete** map — original images, no FPS, no
resizing, no recompression — the FF3D call on query + references, planar projection, robust Sim(2)
alignment to the references' map poses, that pose as the estimate. No filtering: deterministic. When the
metric step fails the estimate falls back to the top-1 reference's pose (counted as ``fallback``)."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from topobench.geometry import DegenerateAlignment
from topobench.harness.specs import DeployableMap, Estimate, FF3DFailure, Method, MethodContext, QueryFrame
from topobench.localization.images import decode_image
from topobench.localization.metric import observe
from topobench.localization.topomap import load_npz, save_npz

__all__ = ["VprFF3D", "ImageMap", "retrieve", "unit_rows"]


def unit_rows(desc: np.ndarray) -> np.ndarray:
    """Rows scaled to unit L2 norm (float64): cosine similarity becomes a dot product."""
    m = np.asarray(desc, np.float64)
    return m / (np.linalg.norm(m, axis=1, keepdims=True) + 1e-12)


def retrieve(map_desc: np.ndarray, q: np.ndarray, k: int, normalized: bool = False) -> np.ndarray:
    """Indices of the ``k`` most cosine-similar map descriptors, best first (ties by index).

    ``normalized=True`` says ``map_desc`` already has unit rows (:func:`unit_rows`), so a localization loop
    normalises the map once instead of once per query."""
    m = np.asarray(map_desc, np.float64) if normalized else unit_rows(map_desc)
    qq = np.asarray(q, np.float64)
    sim = m @ (qq / (np.linalg.norm(qq) + 1e-12))
    k = min(k, len(sim))
    part = np.argpartition(-sim, k - 1)[:k]
    return part[np.lexsort((part, -sim[part]))]


class ImageMap(DeployableMap):
    """Every map image (original files, copied byte for byte), descriptors, poses and intrinsics."""

    def __init__(self, poses: np.ndarray, desc: np.ndarray, K: np.ndarray | None, files: list[Path],
                 directory: Path | None = None) -> None:
        self.poses, self.desc, self.K, self.files = poses, desc, K, files
        self._dir = directory

    def save(self, directory: Path) -> None:
        directory = Path(directory)
        (directory / "images").mkdir(parents=True, exist_ok=True)
        names = []
        for i, f in enumerate(self.files):
            name = f"{i:06d}{Path(f).suffix}"
            shutil.copyfile(f, directory / "images" / name)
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
        return decode_image(self.files[i])


class VprFF3D(Method):
    name = "vpr-ff3d"
    uses_ff3d = True
    stochastic = False
    cost_hint = 2.0   # an FF3D call with K = 9 full-size references on every frame
    keeps_images = True
    map_type = ImageMap
    config_sections = ("references", "alignment")
    summary_keys = ("fallback",)
    default_conf: dict[str, Any] = {}

    def build_map(self, map_sequences, map_descriptors, context: MethodContext) -> ImageMap:
        frames = [f for s in map_sequences for f in s.frames]
        Ks = [s.intrinsics for s in map_sequences for _ in s.frames]
        K = np.array(Ks) if all(k is not None for k in Ks) else None
        return ImageMap(np.array([f.pose for f in frames]), np.asarray(map_descriptors, np.float32), K,
                        [f.image_path for f in frames])

    def localize(self, deployable_map: DeployableMap, query_stream: Iterable[QueryFrame],
                 context: MethodContext) -> Iterator[Estimate]:
        m: ImageMap = deployable_map  # type: ignore[assignment]
        if context.ff3d is None:
            raise ValueError("method 'vpr-ff3d' needs an FF3D model")
        cfg = context.config
        k = int(cfg["references"]["k"])
        with context.timer("references"):
            unit_desc = unit_rows(m.desc)
        for q in query_stream:
            diag: dict[str, Any] = {}
            with context.timer("references"):
                refs = retrieve(unit_desc, q.descriptor, k, normalized=True)
            with context.timer("decode"):
                imgs = [q.image] + [m.image(int(r)) for r in refs]
            diag["references"] = refs.tolist()
            diag["n_references"] = len(refs)
            K = None
            if q.intrinsics is not None and m.K is not None:
                K = np.concatenate([np.asarray(q.intrinsics)[None], m.K[refs]])
            pose = None
            try:
                al = observe(context.ff3d, imgs, K, m.poses[refs], rotation=cfg["alignment"]["rotation"],
                             inlier_sigmas=cfg["alignment"]["inlier_sigmas"], timer=context.timer)
                pose = al.pose
                diag.update(metric_status="ok", alignment_inliers=int(al.inliers.sum()),
                            alignment_residual=al.residual)
            except (FF3DFailure, DegenerateAlignment) as exc:
                diag["metric_status"] = f"{type(exc).__name__}: {exc}"
            diag["fallback"] = int(pose is None)
            if pose is None:
                pose = m.poses[refs[0]].copy()
            yield Estimate(q.index, pose, diag)
