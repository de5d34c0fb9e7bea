"""Global retrieval by descriptor similarity (paper ``sec:experiments:implementation``: the ``vpr-ff3d``
baseline's top-K from the complete map, and the perceptual-aliasing study's selection of episodes,
``sec:experiments:pa``): cosine similarity of unit rows, best first."""

from __future__ import annotations

import numpy as np

__all__ = ["unit_rows", "retrieve"]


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
