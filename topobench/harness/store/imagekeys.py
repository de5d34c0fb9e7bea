"""The image-key manifest: which pixels an image source decodes to, so that an FF3D cache hit decodes nothing.

The FF3D cache keys a call by the sha1 of its input images' *pixels*
(:class:`~topobench.harness.store.cached.CachedFF3D`, keys unchanged since the first cache). Computing that needs the
pixels, i.e. decoding the query PNG, resizing it and decoding the references' JPEGs on every frame (measured: most of
a frame's time outside the FF3D call). Methods hand the FF3D model :class:`~topobench.localization.images.LazyImage`s
instead, named by their *source* (the sha256 of the image file, plus how it becomes pixels, e.g. ``…|resize
320x240``); this persistent manifest maps a source to the sha1 of its pixels and their shape, recorded the first time
the image is decoded. A source is a content hash, so an entry never goes stale; entries are also keyed on the OpenCV
version (decoding and resizing are OpenCV's: another build may give other pixels).

Layout: ``<cache>/image_keys/<source[:2]>/<version key>.json`` (``{source: [sha1, *shape]}``), read shard by shard
when first needed and written by :meth:`ImageKeys.flush` at the end of a run (merged with what other processes
wrote meanwhile, atomic replace; a lost race only loses entries, which are recomputed).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from typing import Any

import numpy as np

from topobench.harness.specs import QueryFrame
from topobench.harness.store.integrity import json_dict

__all__ = ["ImageKeys", "LazyQueryFrame", "pixel_hash", "KIND"]

KIND = "image_keys"


def pixel_hash(a: np.ndarray) -> str:
    """The FF3D cache's key of an image: the sha1 of its C-contiguous bytes."""
    return hashlib.sha1(np.ascontiguousarray(a).view(np.uint8)).hexdigest()


def _version_key() -> str:
    """What the stored keys depend on besides a file's bytes: the decoder (2: ``load_image`` keeps the values of
    16-bit files, which version 1 decoded to black) and OpenCV's version."""
    import cv2

    return hashlib.sha256(f"image-keys 2 opencv {cv2.__version__}".encode()).hexdigest()[:16]


class ImageKeys:
    """Source → (pixel sha1, shape) for :class:`~topobench.localization.images.LazyImage`s, persistent in the
    cache (``cache.enabled``; ``--no-cache`` keeps it in memory, ``--overwrite`` ignores what is stored)."""

    def __init__(self, cache: Any | None = None) -> None:
        self.cache = cache
        self.persistent = cache is not None and cache.enabled
        self.read = self.persistent and not cache.overwrite
        self._shards: dict[str, dict[str, list]] = {}
        self._new: dict[str, dict[str, list]] = {}
        self._version = _version_key() if self.persistent else ""

    def _path(self, shard: str):
        return self.cache.root / KIND / shard / f"{self._version}.json"

    def _load(self, shard: str) -> dict[str, list]:
        got = self._shards.get(shard)
        if got is None:
            got = json_dict(self._path(shard)) if self.read else {}
            self._shards[shard] = got
        return got

    def preload(self) -> int:
        """Read every stored shard now (one pass over ``image_keys/``, before a run's query loop), so that no
        frame pays for reading a shard on its first lookup; returns the number of entries known."""
        if self.read:
            try:
                shards = sorted(d.name for d in os.scandir(self.cache.root / KIND) if d.is_dir())
            except OSError:
                shards = []
            for shard in shards:
                self._load(shard)
        return sum(len(v) for v in self._shards.values())

    def lookup(self, source: str) -> list | None:
        """``[sha1, *shape]`` of a known source, else None."""
        entry = self._load(source[:2]).get(source)
        return entry if isinstance(entry, list) and len(entry) >= 2 and isinstance(entry[0], str) else None

    def shape(self, source: str) -> tuple[int, ...] | None:
        entry = self.lookup(source)
        return tuple(int(v) for v in entry[1:]) if entry is not None else None

    def record(self, source: str, array: np.ndarray) -> str:
        """Hash ``array`` (the pixels ``source`` decodes to), remember it and return the sha1."""
        h = pixel_hash(array)
        entry = [h, *(int(v) for v in array.shape)]
        self._load(source[:2])[source] = entry
        self._new.setdefault(source[:2], {})[source] = entry
        return h

    def pixel_key(self, image: Any) -> str:
        """The FF3D cache key of a LazyImage (decoded only when its source is unknown); the decoded ancestors
        of a derived image are recorded too (their shapes spare the next run a decode)."""
        if image.pixel_key is not None:
            return image.pixel_key
        entry = self.lookup(image.source)
        if entry is not None and (not image.decoded or tuple(image.shape) == tuple(entry[1:])):
            image.pixel_key = entry[0]
            return entry[0]
        image.pixel_key = self.record(image.source, image.array())
        p = image.parent
        while p is not None:
            if p.decoded and self.lookup(p.source) is None:
                self.record(p.source, p.array())
            p = p.parent
        return image.pixel_key

    def flush(self) -> None:
        """Write the new entries (merged into the shards as stored now); nothing when not persistent."""
        if not self.persistent:
            self._new.clear()
            return
        if self._new:
            from topobench.harness.store.ownership import mark

            mark(self.cache.root)
        for shard, entries in self._new.items():
            path = self._path(shard)
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                stored = json_dict(path)
                stored.update(entries)
                fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=path.parent)
                with os.fdopen(fd, "w") as fh:
                    json.dump(stored, fh, separators=(",", ":"))
                os.replace(tmp, path)
            except OSError:   # a read-only cache: the entries are recomputed next time
                pass
        self._new.clear()


class LazyQueryFrame(QueryFrame):
    """A :class:`~topobench.harness.specs.QueryFrame` whose ``image`` is decoded on first access;
    ``lazy_image`` is the :class:`~topobench.localization.images.LazyImage` (for the FF3D cache)."""

    def __init__(self, index: int, timestamp: float, image: Any, odometry: np.ndarray,
                 intrinsics: np.ndarray | None, descriptor: np.ndarray | None = None) -> None:
        from topobench.localization.images import LazyImage

        lazy = image if isinstance(image, LazyImage) else None
        for name, value in (("index", index), ("timestamp", timestamp), ("odometry", odometry),
                            ("intrinsics", intrinsics), ("descriptor", descriptor), ("lazy_image", lazy),
                            ("_image", None if lazy is not None else image)):
            object.__setattr__(self, name, value)    # QueryFrame is frozen

    @property  # type: ignore[override]
    def image(self) -> np.ndarray:
        return self.lazy_image.array() if self.lazy_image is not None else self._image
