"""Image helpers shared by methods: resizing with intrinsics, JPEG storage."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["resize_with_intrinsics", "encode_jpeg", "decode_image"]


def resize_with_intrinsics(image: NDArray[np.uint8], K: NDArray[np.float64] | None, size: tuple[int, int]
                           ) -> tuple[NDArray[np.uint8], NDArray[np.float64] | None]:
    """Resize to ``size`` (W, H) and rescale ``K`` (pixel centres at integer coordinates:
    ``c' = (c + ½)·s − ½``)."""
    h, w = image.shape[:2]
    W, H = int(size[0]), int(size[1])
    if (w, h) == (W, H):
        return image, None if K is None else np.array(K, float)
    out = cv2.resize(image, (W, H), interpolation=cv2.INTER_AREA if W < w else cv2.INTER_LINEAR)
    if K is None:
        return out, None
    sx, sy = W / w, H / h
    K2 = np.array(K, float).copy()
    K2[0, 0] *= sx
    K2[1, 1] *= sy
    K2[0, 2] = (K2[0, 2] + 0.5) * sx - 0.5
    K2[1, 2] = (K2[1, 2] + 0.5) * sy - 0.5
    return out, K2


def encode_jpeg(image: NDArray[np.uint8], quality: int = 95) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def decode_image(path) -> NDArray[np.uint8]:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(f"cannot read image {path}")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
