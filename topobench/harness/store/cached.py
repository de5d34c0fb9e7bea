"""Content-keyed caching wrappers around plugins (DESIGN §7): FF3D outputs keyed by the model's
fingerprint, the ordered hashes of the input images' pixels and the intrinsics."""

from __future__ import annotations

import hashlib
import json
import time
from typing import Any

import numpy as np

from topobench.harness.specs import FF3DFailure, FF3DModel, FF3DOutput
from topobench.harness.store.cache import Cache
from topobench.harness.store.imagekeys import ImageKeys
from topobench.harness.store.imagekeys import pixel_hash as _hash_array

__all__ = ["CachedFF3D"]


class CachedFF3D(FF3DModel):
    """Wraps an FF3D model; identical calls (same images in the same order, same intrinsics) are served from
    the cache, failures included (they are deterministic too).

    Images may be arrays or :class:`~topobench.localization.images.LazyImage`s (``accepts_lazy_images``):
    a lazy image is keyed through ``keys`` (the image-key manifest: no decode when its source is known) and
    decoded only when the model is called. ``timer``: the run's stage timer; that decode is counted in
    ``decode``, not in ``ff3d``."""

    accepts_lazy_images = True

    def __init__(self, model: FF3DModel, cache: Cache, keys: ImageKeys | None = None, timer: Any = None) -> None:
        self.model = model
        self.cache = cache
        self.keys = keys if keys is not None else ImageKeys(None)
        self.timer = timer
        self.name = model.name
        self.input_size = model.input_size
        self.calls = 0
        self.hits = 0
        self._fingerprint_json: str | None = None

    def _image_key(self, im: Any) -> str:
        return _hash_array(im) if isinstance(im, np.ndarray) else self.keys.pixel_key(im)

    def _arrays(self, images) -> list[np.ndarray]:
        from topobench.localization.images import as_array

        t0 = time.perf_counter()
        arrays = [as_array(im) for im in images]
        if self.timer is not None:   # inside the caller's ``ff3d`` stage: move the decode to ``decode``
            dt = time.perf_counter() - t0
            self.timer.add("decode", dt)
            self.timer.add("ff3d", -dt)
        return arrays

    @property
    def fingerprint(self) -> dict[str, Any]:
        return self.model.fingerprint

    def key(self, images, intrinsics=None) -> str:
        """The cache key of a call: ``key_of("ff3d", fingerprint, image keys, intrinsics hash)``, with the
        fingerprint's JSON serialised once per wrapper (the same string ``key_of`` builds: a JSON list is its
        items' JSON joined by commas)."""
        if self._fingerprint_json is None:
            self._fingerprint_json = json.dumps(self.model.fingerprint, sort_keys=True, separators=(",", ":"),
                                                default=str)
        k = None if intrinsics is None else _hash_array(np.asarray(intrinsics, np.float64))
        blob = (f'["ff3d",{self._fingerprint_json},'
                f'{json.dumps([self._image_key(im) for im in images], separators=(",", ":"))},{json.dumps(k)}]')
        return hashlib.sha256(blob.encode()).hexdigest()

    def infer(self, images, intrinsics=None) -> FF3DOutput:
        self.calls += 1
        key = self.key(images, intrinsics)
        hit = self.cache.get_arrays("ff3d", key)
        if hit is not None:
            self.hits += 1
            if "failure" in hit:
                raise FF3DFailure(str(hit["failure"]))
            return FF3DOutput(hit["poses"], hit.get("confidence"))
        images = self._arrays(images)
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
