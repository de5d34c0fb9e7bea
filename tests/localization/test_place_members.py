"""``place_members`` is ``np.flatnonzero(labels == j)`` for every place, in one sort (the map build's
O(N·M) loops became O(N log N)); the farthest-point order it feeds is unchanged."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from topobench.localization.topomap import _fps_steps, place_members


@given(st.lists(st.integers(-1, 9), max_size=80), st.integers(0, 3))
def test_place_members_equals_the_per_place_scan(labels, extra):
    lab = np.array(labels, dtype=np.int64)
    m = (int(lab.max()) + 1 if lab.size else 0) + extra      # places with no member are empty, not dropped
    got = place_members(lab, m)
    assert len(got) == max(m, 0)
    for j, members in enumerate(got):
        assert np.array_equal(members, np.flatnonzero(lab == j))


def test_no_place_at_all():
    assert place_members(np.zeros(0, np.int64)) == []
    assert place_members(np.full(4, -1)) == []


def _fps_reference(desc):
    """The farthest-point order written plainly: argmax of the minimum cosine distance to the selected set."""
    d = desc / (np.linalg.norm(desc, axis=1, keepdims=True) + 1e-12)
    mean = d.mean(0) / (np.linalg.norm(d.mean(0)) + 1e-12)
    order = [int(np.argmax(d @ mean))]
    while len(order) < len(d):
        dist = np.min(1.0 - d @ d[order].T, axis=1)
        dist[order] = -np.inf
        order.append(int(np.argmax(dist)))
    return order


def test_farthest_point_order_matches_a_plain_reference():
    rng = np.random.default_rng(5)
    for n in (1, 3, 7, 40):      # (two samples tie exactly for the first: rounding picks)
        desc = rng.normal(size=(n, 16))
        steps = list(_fps_steps(desc))
        assert [i for i, _ in steps] == _fps_reference(desc)
        deltas = [dl for _, dl in steps]
        assert deltas[0] == np.inf and all(a >= b for a, b in zip(deltas[1:], deltas[2:], strict=False))
