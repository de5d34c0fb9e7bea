"""Global retrieval by descriptor similarity (paper ``sec:experiments:implementation``: the ``vpr-ff3d``
baseline's top-K from the complete map, and the perceptual-aliasing study's selection of episodes,
``sec:experiments:pa``): cosine similarity of unit rows, best first.

:func:`retrieve` is the reference (float64 scores over the whole map). For a localization loop,
:func:`build_index` makes an index once per map (``retrieval.index``):

- ``exact`` (:class:`ExactIndex`, the default, the paper's baseline): the same top-K as :func:`retrieve`, faster.
  It screens with float32 scores and rescores, in float64, every row that the float32 error bound cannot rule
  out; memory traffic halves, the answer does not change.
- ``hnsw`` (:class:`HNSWIndex`): faiss's approximate HNSW graph (extra ``ann``). Approximate: it can miss a
  true neighbour; results that use it say so in their configuration.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

__all__ = ["unit_rows", "retrieve", "RetrievalIndex", "ExactIndex", "HNSWIndex", "build_index", "INDEX_KINDS"]

INDEX_KINDS = ("exact", "hnsw")


def unit_rows(desc: np.ndarray) -> np.ndarray:
    """Rows scaled to unit L2 norm (float64): cosine similarity becomes a dot product."""
    m = np.asarray(desc, np.float64)
    return m / (np.linalg.norm(m, axis=1, keepdims=True) + 1e-12)


def _unit_query(q: np.ndarray) -> np.ndarray:
    qq = np.asarray(q, np.float64)
    return qq / (np.linalg.norm(qq) + 1e-12)


def _top_k(sim: np.ndarray, k: int, index: np.ndarray | None = None) -> np.ndarray:
    """The ``k`` largest of ``sim``, best first, ties by (original) index."""
    k = min(k, len(sim))
    part = np.argpartition(-sim, k - 1)[:k]
    idx = part if index is None else index[part]
    return idx[np.lexsort((idx, -sim[part]))]


def retrieve(map_desc: np.ndarray, q: np.ndarray, k: int, normalized: bool = False) -> np.ndarray:
    """Indices of the ``k`` most cosine-similar map descriptors, best first (ties of the float64 scores by index).

    ``normalized=True`` says ``map_desc`` already has unit rows (:func:`unit_rows`), so a localization loop
    normalises the map once instead of once per query."""
    m = np.asarray(map_desc, np.float64) if normalized else unit_rows(map_desc)
    return _top_k(m @ _unit_query(q), k)


class RetrievalIndex(Protocol):
    """A map's descriptors, indexed once; ``search`` gives the top-``k`` map indices, best first."""

    kind: str
    approximate: bool

    def search(self, q: np.ndarray, k: int) -> np.ndarray: ...


class ExactIndex:
    """:func:`retrieve`'s top-K (float64 scores, ties by index), by float32 screening and float64 rescoring.
    Up to exact ties: the reference's BLAS rounds identical rows differently by their position in the map, so
    among rows whose scores are equal in exact arithmetic either may come first; here the lowest index does.

    For unit vectors ``a``, ``b`` in ``D`` dimensions, the float32 dot product of their float32 roundings
    differs from the exact one by at most ``ε = γ_D + 3u`` (``u = 2⁻²⁴``, ``γ_D = D u / (1 − D u)``; Higham,
    *Accuracy and Stability of Numerical Algorithms*, §3.1, with ``Σ|a_i b_i| ≤ 1``), whatever the summation
    order of the BLAS. Let ``t`` be the k-th largest float32 score: the k rows above it have exact scores
    ``≥ t − ε``, so a row with float32 score ``< t − 2ε`` (exact score ``< t − ε``) cannot be in the top K.
    Every other row is rescored in float64 exactly as :func:`retrieve` scores it.
    """

    kind = "exact"
    approximate = False

    def __init__(self, desc: np.ndarray) -> None:
        self.unit = unit_rows(desc)
        # stored transposed (D × N): the screening is then q · Uᵀ, a column-streaming gemv, about twice as fast
        # here as the row-dot gemv of U · q on the same numbers
        self.unit32_t = np.ascontiguousarray(self.unit.T, dtype=np.float32)
        d = self.unit.shape[1] if self.unit.ndim == 2 else 0
        u = 2.0 ** -24
        self.eps = 1.01 * (d * u / (1.0 - d * u) + 3 * u) + 1e-12    # 1 % and 1e-12 margin: float64 rounding

    def search(self, q: np.ndarray, k: int) -> np.ndarray:
        qn = _unit_query(q)
        n = len(self.unit)
        if n == 0 or k <= 0:
            return np.zeros(0, np.int64)
        if k >= n:
            return _top_k(self.unit @ qn, k)
        s32 = qn.astype(np.float32) @ self.unit32_t
        t = np.partition(s32, n - k)[n - k]                  # the k-th largest float32 score
        cand = np.flatnonzero(s32 >= np.float32(t - 2 * self.eps))
        return _top_k(self.unit[cand] @ qn, k, cand)


class HNSWIndex:
    """faiss's HNSW graph over the unit rows, inner-product metric (approximate; ``pip install faiss-cpu``,
    extra ``ann``). ``m`` links per node and ``ef_search`` candidates per query trade recall for time."""

    kind = "hnsw"
    approximate = True

    def __init__(self, desc: np.ndarray, *, m: int = 32, ef_construction: int = 80, ef_search: int = 64) -> None:
        try:
            import faiss
        except ImportError:
            from topobench.harness.errors import UserError

            raise UserError("retrieval.index=hnsw needs faiss: pip install faiss-cpu (or the 'ann' extra); "
                            "retrieval.index=exact needs nothing") from None
        unit = np.ascontiguousarray(unit_rows(desc), dtype=np.float32)
        self.index = faiss.IndexHNSWFlat(unit.shape[1], int(m), faiss.METRIC_INNER_PRODUCT)
        self.index.hnsw.efConstruction = int(ef_construction)
        self.index.hnsw.efSearch = int(ef_search)
        self.index.add(unit)
        self.n = len(unit)

    def search(self, q: np.ndarray, k: int) -> np.ndarray:
        k = min(int(k), self.n)
        if k <= 0:
            return np.zeros(0, np.int64)
        qn = _unit_query(q).astype(np.float32)[None]
        self.index.hnsw.efSearch = max(self.index.hnsw.efSearch, k)
        _, idx = self.index.search(qn, k)
        return idx[0][idx[0] >= 0].astype(np.int64)


def build_index(desc: np.ndarray, kind: str = "exact", **params: int) -> RetrievalIndex:
    """The retrieval index ``kind`` (:data:`INDEX_KINDS`) over ``desc``'s rows."""
    if kind == "exact":
        return ExactIndex(desc)
    if kind == "hnsw":
        return HNSWIndex(desc, **params)
    raise ValueError(f"retrieval.index={kind!r}: expected one of {', '.join(INDEX_KINDS)}")
