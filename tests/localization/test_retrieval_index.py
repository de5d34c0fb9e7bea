"""The retrieval indexes of ``retrieval.index``: ``exact`` returns :func:`retrieve`'s top-K on every query (its
float32 screening is bounded, not tuned), ``hnsw`` is approximate and says so."""

import numpy as np
import pytest

from topobench.localization.retrieval import ExactIndex, build_index, retrieve, unit_rows


def _clustered(rng, n, d, spread):
    """Many near-duplicate rows (a route driven several times): the hard case for a screening bound."""
    base = rng.normal(size=(max(n // 40, 1), d))
    return (base[rng.integers(0, len(base), n)] + spread * rng.normal(size=(n, d))).astype(np.float32)


@pytest.mark.parametrize("n,d,spread", [(3000, 512, 0.05), (2000, 64, 1e-4), (500, 4096, 0.2)])
def test_exact_index_gives_the_reference_top_k(n, d, spread):
    rng = np.random.default_rng(n + d)
    desc = _clustered(rng, n, d, spread)
    unit, index = unit_rows(desc), ExactIndex(desc)
    for i in range(40):
        q = desc[rng.integers(n)] + spread * rng.normal(size=d).astype(np.float32)
        for k in (1, 9, 50):
            assert np.array_equal(index.search(q, k), retrieve(unit, q, k, normalized=True)), (i, k)


def test_exact_ties_resolve_by_index():
    """Six identical rows: the index returns the first four by index. (The float64 reference's BLAS gemv rounds
    identical rows differently by their position in its blocks, so its choice among exact ties is arbitrary;
    the index's rescoring ranks the same candidates by a tie rule, lowest index first.)"""
    rng = np.random.default_rng(3)
    row = rng.normal(size=32).astype(np.float32)
    desc = np.vstack([rng.normal(size=(20, 32)), np.tile(row, (6, 1)), rng.normal(size=(20, 32))]).astype(np.float32)
    got = ExactIndex(desc).search(row, 4)
    assert got.tolist() == [20, 21, 22, 23]
    assert set(retrieve(desc, row, 4).tolist()) <= set(range(20, 26))   # the reference: four of the six, some order


def test_small_maps_and_degenerate_k():
    desc = np.eye(3, dtype=np.float32)
    index = ExactIndex(desc)
    assert index.search(np.array([0, 1, 0.5]), 10).tolist() == [1, 2, 0]     # k ≥ N: every row, best first
    assert index.search(np.ones(3), 0).size == 0
    assert ExactIndex(np.zeros((0, 3), np.float32)).search(np.ones(3), 5).size == 0


def test_the_screening_bound_covers_the_float32_error():
    rng = np.random.default_rng(7)
    d = 512
    desc = rng.normal(size=(4000, d))
    index = ExactIndex(desc)
    q = unit_rows(rng.normal(size=(1, d)))[0]
    err = np.abs(q.astype(np.float32) @ index.unit32_t - index.unit @ q)
    assert err.max() < index.eps / 10      # the worst-case bound is far above the typical error


def test_unknown_index_kind():
    with pytest.raises(ValueError, match="retrieval.index='flat'"):
        build_index(np.eye(2), "flat")


def test_hnsw_is_approximate_with_high_recall():
    pytest.importorskip("faiss")
    rng = np.random.default_rng(11)
    desc = _clustered(rng, 4000, 128, 0.3)
    index = build_index(desc, "hnsw")
    assert index.approximate and index.kind == "hnsw"
    unit = unit_rows(desc)
    hits = [len(set(index.search(q, 9)) & set(retrieve(unit, q, 9, normalized=True))) / 9
            for q in desc[rng.integers(0, len(desc), 50)]]
    assert np.mean(hits) >= 0.99
