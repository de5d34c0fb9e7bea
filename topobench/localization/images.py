"""Image helpers shared by methods: resizing with intrinsics, JPEG storage, and :class:`LazyImage` (an image
decoded only when its pixels are needed, named by its source so that a content-keyed cache can key it without
decoding it)."""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from topobench.harness.specs import MAX_IMAGE_PIXELS, load_image
from topobench.hashing import file_sha256

__all__ = ["resize_with_intrinsics", "encode_jpeg", "decode_image", "MAX_IMAGE_PIXELS", "LazyImage", "as_array",
           "resize_lazy", "query_image", "file_source"]


class LazyImage:
    """An H×W×3 uint8 RGB image decoded on first use (:meth:`array`), named by ``source``: a string that
    determines its pixels (e.g. the sha256 of the file it is decoded from, plus how it is turned into pixels;
    a :meth:`derive`-ed image appends its step). The FF3D cache (:class:`~topobench.harness.store.cached.CachedFF3D`)
    keys images by the sha1 of their pixels; it maps a known source to that sha1 without decoding the image, so a
    cache hit decodes nothing. ``source`` may be a callable (computed once, when first asked); ``shape`` is the
    array's shape when known beforehand (else it is decoded to tell)."""

    __slots__ = ("_source", "_load", "_array", "_shape", "parent", "pixel_key")

    def __init__(self, source: str | Callable[[], str], load: Callable[[], NDArray[np.uint8]],
                 shape: tuple[int, ...] | None = None, parent: LazyImage | None = None) -> None:
        self._source, self._load, self._shape, self.parent = source, load, shape, parent
        self._array: NDArray[np.uint8] | None = None
        self.pixel_key: str | None = None       # set by whoever hashed the pixels (the FF3D cache)

    @property
    def source(self) -> str:
        if callable(self._source):
            self._source = self._source()
        return self._source

    @property
    def decoded(self) -> bool:
        return self._array is not None

    @property
    def shape(self) -> tuple[int, ...]:
        if self._shape is None:
            self._shape = tuple(self.array().shape)
        return self._shape

    def array(self) -> NDArray[np.uint8]:
        """The pixels (decoded once)."""
        if self._array is None:
            self._array = self._load()
            self._shape = tuple(self._array.shape)
        return self._array

    def derive(self, step: str, fn: Callable[[NDArray[np.uint8]], NDArray[np.uint8]],
               shape: tuple[int, ...] | None = None) -> LazyImage:
        """The image ``fn(self.array())``, itself lazy; its source is this one's followed by ``|step``, so
        ``step`` must name everything ``fn`` does to the pixels."""
        return LazyImage(lambda: f"{self.source}|{step}", lambda: fn(self.array()), shape, parent=self)


def as_array(image: NDArray[np.uint8] | LazyImage) -> NDArray[np.uint8]:
    """The pixels of an array or a :class:`LazyImage`."""
    return image.array() if isinstance(image, LazyImage) else image


def file_source(path: str | Path | None = None, data: bytes | None = None) -> str:
    """The :class:`LazyImage` source of an image file decoded by :func:`decode_image`: the sha256 of its bytes."""
    if data is not None:
        return hashlib.sha256(data).hexdigest()
    # memoised by the file's stat signature; the runner's cache check of a map directory has filled the memo
    return file_sha256(Path(path))  # type: ignore[arg-type]


def query_image(q) -> NDArray[np.uint8] | LazyImage:
    """A query frame's image, lazy when the stream provides one (``q.lazy_image``, the runner's stream),
    else its array."""
    lazy = getattr(q, "lazy_image", None)
    return lazy if lazy is not None else q.image


def _rescaled_K(K, w: int, h: int, W: int, H: int) -> NDArray[np.float64]:
    sx, sy = W / w, H / h
    K2 = np.array(K, float).copy()
    K2[0, 0] *= sx
    K2[1, 1] *= sy
    K2[0, 2] = (K2[0, 2] + 0.5) * sx - 0.5
    K2[1, 2] = (K2[1, 2] + 0.5) * sy - 0.5
    return K2


def _resize(image: NDArray[np.uint8], W: int, H: int) -> NDArray[np.uint8]:
    w = image.shape[1]
    return cv2.resize(image, (W, H), interpolation=cv2.INTER_AREA if W < w else cv2.INTER_LINEAR)


def resize_with_intrinsics(image: NDArray[np.uint8], K: NDArray[np.float64] | None, size: tuple[int, int]
                           ) -> tuple[NDArray[np.uint8], NDArray[np.float64] | None]:
    """Resize to ``size`` (W, H) and rescale ``K`` (pixel centres at integer coordinates:
    ``c' = (c + ½)·s − ½``)."""
    h, w = image.shape[:2]
    W, H = int(size[0]), int(size[1])
    if (w, h) == (W, H):
        return image, None if K is None else np.array(K, float)
    out = _resize(image, W, H)
    if K is None:
        return out, None
    return out, _rescaled_K(K, w, h, W, H)


def resize_lazy(image: NDArray[np.uint8] | LazyImage, K: NDArray[np.float64] | None, size: tuple[int, int]
                ) -> tuple[NDArray[np.uint8] | LazyImage, NDArray[np.float64] | None]:
    """:func:`resize_with_intrinsics` of an array or a :class:`LazyImage`; a lazy image stays lazy (its
    resized pixels are computed when needed; its shape must be known or it is decoded to tell)."""
    if not isinstance(image, LazyImage):
        return resize_with_intrinsics(image, K, size)
    shape = image.shape
    h, w = shape[:2]
    W, H = int(size[0]), int(size[1])
    if (w, h) == (W, H):
        return image, None if K is None else np.array(K, float)
    out = image.derive(f"resize {W}x{H}", lambda a: _resize(a, W, H), (H, W, *shape[2:]))
    return out, None if K is None else _rescaled_K(K, w, h, W, H)


def encode_jpeg(image: NDArray[np.uint8], quality: int = 95) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def decode_image(path: str | Path) -> NDArray[np.uint8]:
    """An image file as H×W×3 uint8 RGB, decoded exactly as a dataset's frames are
    (:func:`topobench.harness.specs.load_image`): a header declaring more than :data:`MAX_IMAGE_PIXELS` is a
    ``ValueError`` before any decode (a decompression bomb), a 16-bit file keeps its values when all fit 8 bits
    (else it is scaled by 255/65535)."""
    return load_image(path)
