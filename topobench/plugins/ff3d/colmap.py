"""``colmap`` (optional extra ``colmap``): pycolmap incremental mapping on the view set, with the FF3D contract.

Per call: the images are written as JPEG into a temporary directory (pycolmap must not be imported before
anything that writes PNGs with Pillow — ``reference/ff3d.md`` §10 — so images are written with OpenCV and
pycolmap is imported lazily), SIFT extraction with a SIMPLE_PINHOLE camera (known intrinsics when given:
tiny sets register badly with the default SIMPLE_RADIAL guess), exhaustive matching, incremental mapping with
a fixed random seed; the reconstruction with the most registered images is used. Poses are returned as
camera-to-world (``cam_from_world().inverse()``), OpenCV axes; unregistered images are NaN; a query that does
not register, or fewer than ``min_views`` registered images, raise :class:`FF3DFailure`.
"""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from topobench.harness.specs import FF3DFailure, FF3DModel, FF3DOutput

__all__ = ["Colmap", "colmap_status"]


def colmap_status(conf: dict[str, Any]) -> str:
    import importlib.util

    return "ready" if importlib.util.find_spec("pycolmap") else "needs package: pip install 'topobench[colmap]'"


class Colmap(FF3DModel):
    default_conf: dict[str, Any] = {"max_features": 2048, "min_views": 3, "seed": 0, "input_size": [320, 240],
                                    "num_threads": 1}

    def __init__(self, max_features: int = 2048, min_views: int = 3, seed: int = 0,
                 input_size: Sequence[int] = (320, 240), num_threads: int = 1) -> None:
        self.name = "colmap"
        self.max_features = int(max_features)
        self.min_views = int(min_views)
        self.seed = int(seed)
        self.input_size = tuple(input_size or self.default_conf["input_size"])
        self.num_threads = int(num_threads)

    @property
    def fingerprint(self) -> dict[str, Any]:
        import importlib.metadata as md

        try:
            version = md.version("pycolmap")
        except md.PackageNotFoundError:
            version = None
        return {"name": self.name, "pycolmap": version, "max_features": self.max_features, "seed": self.seed,
                "min_views": self.min_views, "input_size": list(self.input_size), "code": 1}

    def infer(self, images: list[np.ndarray], intrinsics: np.ndarray | None = None) -> FF3DOutput:
        try:
            import pycolmap
        except ImportError as exc:
            raise FF3DFailure("the colmap FF3D plugin needs pycolmap: pip install 'topobench[colmap]'") from exc
        n = len(images)
        if n < self.min_views:
            raise FF3DFailure(f"colmap needs at least {self.min_views} images, got {n}")
        if len({im.shape for im in images}) != 1:
            raise FF3DFailure("colmap needs images of one size (one shared camera)")
        pycolmap.logging.minloglevel = 2
        with tempfile.TemporaryDirectory(prefix="topobench-colmap-") as tmp:
            root = Path(tmp)
            (root / "images").mkdir()
            names = [f"{i:03d}.jpg" for i in range(n)]
            for name, im in zip(names, images, strict=True):
                cv2.imwrite(str(root / "images" / name), cv2.cvtColor(im, cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, 95])
            reader = pycolmap.ImageReaderOptions()
            reader.camera_model = "SIMPLE_PINHOLE"
            if intrinsics is not None:
                K = np.asarray(intrinsics, float).reshape(-1, 3, 3)[0]
                reader.camera_params = f"{0.5 * (K[0, 0] + K[1, 1])},{K[0, 2]},{K[1, 2]}"
            extraction = pycolmap.FeatureExtractionOptions()
            extraction.num_threads = self.num_threads
            extraction.sift.max_num_features = self.max_features
            db = root / "database.db"
            pycolmap.extract_features(db, root / "images", camera_mode=pycolmap.CameraMode.SINGLE,
                                      reader_options=reader, extraction_options=extraction,
                                      device=pycolmap.Device.cpu)
            pycolmap.match_exhaustive(db, device=pycolmap.Device.cpu)
            opts = pycolmap.IncrementalPipelineOptions()
            opts.num_threads = self.num_threads
            opts.random_seed = self.seed
            (root / "sparse").mkdir()
            recs = pycolmap.incremental_mapping(db, root / "images", root / "sparse", options=opts)
            if not recs:
                raise FF3DFailure("colmap reconstructed nothing")
            rec = max(recs.values(), key=lambda r: r.num_reg_images())
            c2w = np.full((n, 4, 4), np.nan)
            for image_id in rec.reg_image_ids():
                img = rec.image(image_id)
                T = img.cam_from_world().inverse().matrix()
                i = names.index(img.name)
                c2w[i] = np.vstack([T, [0, 0, 0, 1]])
        ok = np.isfinite(c2w[:, 0, 0])
        if not ok[0]:
            raise FF3DFailure("colmap did not register the query")
        if ok.sum() < self.min_views:
            raise FF3DFailure(f"colmap registered {int(ok.sum())} of {n} images (need {self.min_views})")
        return FF3DOutput(c2w, ok.astype(float))
