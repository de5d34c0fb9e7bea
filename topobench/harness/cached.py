"""Content-keyed caching wrappers around plugins (DESIGN §7): FF3D outputs keyed by the model's
fingerprint, the ordered hashes of the input images and the intrinsics."""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

from topobench.harness.cache import Cache, key_of
from topobench.harness.specs import FF3DFailure, FF3DModel, FF3DOutput

__all__ = ["CachedFF3D"]


def _hash_array(a: np.ndarray) -> str:
    return hashlib.sha1(np.ascontiguousarray(a).view(np.uint8)).hexdigest()


class CachedFF3D(FF3DModel):
    """Wraps an FF3D model; identical calls (same images in the same order, same intrinsics) are served from
    the cache, failures included (they are deterministic too)."""

    def __init__(self, model: FF3DModel, cache: Cache) -> None:
        self.model = model
        self.cache = cache
        self.name = model.name
        self.input_size = model.input_size
        self.calls = 0
        self.hits = 0

    @property
    def fingerprint(self) -> dict[str, Any]:
        return self.model.fingerprint

    def infer(self, images, intrinsics=None) -> FF3DOutput:
        self.calls += 1
        key = key_of("ff3d", self.model.fingerprint, [_hash_array(im) for im in images],
                     None if intrinsics is None else _hash_array(np.asarray(intrinsics, np.float64)))
        hit = self.cache.get_arrays("ff3d", key)
        if hit is not None:
            self.hits += 1
            if "failure" in hit:
                raise FF3DFailure(str(hit["failure"]))
            return FF3DOutput(hit["poses"], hit.get("confidence"))
        try:
            out = self.model.infer(images, intrinsics)
        except FF3DFailure as exc:
            self.cache.put_arrays("ff3d", key, {"failure": np.array(str(exc))})
            raise
        if not isinstance(out, FF3DOutput):
            out = FF3DOutput(np.asarray(out, np.float64))
        arrays = {"poses": out.poses}
        if out.confidence is not None:
            arrays["confidence"] = np.asarray(out.confidence)
        self.cache.put_arrays("ff3d", key, arrays)
        return out
