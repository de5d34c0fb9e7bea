"""``alg:reference_selection``: the few-candidates path (Python floats) selects what the array path selects."""

from __future__ import annotations

import numpy as np
import pytest

from topobench.localization import filter as pf
from topobench.localization.retrieval import unit_rows


def _cases(n_cases):
    rng = np.random.default_rng(11)
    for i in range(n_cases):
        n, d = int(rng.integers(1, 65)), int(rng.choice([4, 64, 1280]))
        x = rng.normal(size=(n, d))
        if i % 3 == 0:               # correlated rows: many deltas inside the band
            x = x + rng.normal(size=d) * rng.uniform(0.5, 4)
        if i % 17 == 0:              # a NaN row never enters the band
            x[rng.integers(0, n)] = np.nan
        if i % 19 == 0 and n > 2:    # a duplicate: a tie of deltas
            x[1] = x[0]
        lo, hi = sorted(rng.uniform(-0.1, 1.5, 2))
        yield unit_rows(x), rng.normal(size=d).astype(np.float32), int(rng.integers(1, 12)), lo, hi


def test_few_candidates_select_what_the_array_loop_selects(monkeypatch):
    cases = list(_cases(2000))
    fast = [pf.select_references(c, q, k, lo, hi, unit=True) for c, q, k, lo, hi in cases]
    monkeypatch.setattr(pf, "_FEW_CANDIDATES", 0)      # every case through the array loop
    slow = [pf.select_references(c, q, k, lo, hi, unit=True) for c, q, k, lo, hi in cases]
    assert fast == slow
    assert sum(len(s) > 2 for s in fast) > 500          # the loop ran, not just the first pick


@pytest.mark.parametrize(("n", "want"), [(3, [0]), (64, [0, 3, 6, 9, 12]), (65, [0, 3, 6, 9, 12]),
                                         (150, [0, 3, 6, 9, 12])])
def test_hand_made_band(n, want):
    """Unit vectors at angles 0°, 2°, 4°, …; the query at 0° picks row 0 first. With the band δ ∈ [1 − cos 5°,
    1 − cos 13°] (angles 5°–13° from the nearest selected row) the next is the smallest such angle, 6° (row 3);
    rows 4 and 5 are then within 5° of it, so the next is 12° (row 6), then 18° (row 9), 24° (row 12).
    Three rows (0°, 2°, 4°) have nothing in the band. 64 rows take the few-candidates path, 65 and 150 not
    (at most 298°: nothing wraps round to 0°)."""
    ang = np.radians(2.0 * np.arange(n))
    c = np.column_stack([np.cos(ang), np.sin(ang)])
    lo, hi = 1 - np.cos(np.radians(5.0)), 1 - np.cos(np.radians(13.0))
    assert pf.select_references(c, np.array([1.0, 0.0], np.float32), 5, lo, hi, unit=True) == want
