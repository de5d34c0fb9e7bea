"""The LMedS Sim(2) fit's fast paths give the numbers of the plain formulas, bit for bit (DESIGN §6): the
per-frame alignment of ``ours`` was sped up without moving any estimate."""

from __future__ import annotations

from itertools import combinations

import numpy as np
import pytest

from topobench.geometry import DegenerateAlignment, sim2


def _umeyama_plain(s, d):
    """Umeyama as first written: determinants by LU, the correction as a diagonal matrix, full products."""
    mu_s, mu_d = s.mean(axis=0), d.mean(axis=0)
    sc, dc = s - mu_s, d - mu_d
    var_s = float((sc**2).sum() / s.shape[0])
    if var_s < 1e-18:
        raise DegenerateAlignment("source points coincide: scale and rotation are undetermined")
    cov = dc.T @ sc / s.shape[0]
    u, sing, vt = np.linalg.svd(cov)
    corr = np.diag([1.0, np.sign(np.linalg.det(u) * np.linalg.det(vt)) or 1.0])
    rot = u @ corr @ vt
    scale = float(np.trace(np.diag(sing) @ corr) / var_s)
    return scale, float(np.arctan2(rot[1, 0], rot[0, 0])), tuple(mu_d - scale * rot @ mu_s)


def _cases(n_cases: int):
    rng = np.random.default_rng(7)
    for i in range(n_cases):
        n = int(rng.integers(2, 13))
        s = rng.normal(size=(n, 2)) * rng.choice([1e-3, 1.0, 30.0])
        if i % 5 == 0 and n > 3:   # coincident source points: their pairs are skipped
            s[1] = s[0]
        kind = i % 4
        if kind == 0:     # a similarity plus noise
            phi, k = rng.uniform(-np.pi, np.pi), rng.uniform(0.1, 5)
            R = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
            d = k * s @ R.T + rng.normal(size=2) * 10 + rng.normal(size=(n, 2)) * rng.choice([0.0, 1e-3, 0.1])
        elif kind == 1:   # a reflection: the determinant correction flips
            d = s * np.array([1.0, -1.0]) + rng.normal(size=(n, 2)) * 0.01
        elif kind == 2:
            d = rng.normal(size=(n, 2))
        else:             # a third of the points are outliers
            d = s.copy()
            d[: max(1, n // 3)] += rng.normal(size=(max(1, n // 3), 2)) * 5
        yield s, d


def test_umeyama_is_the_plain_formula_bit_for_bit():
    flips = 0
    for s, d in _cases(3000):
        t = sim2.umeyama(s, d)
        assert (t.scale, t.rotation, tuple(t.translation)) == _umeyama_plain(s, d)
        u, _, vt = np.linalg.svd((d - d.mean(0)).T @ (s - s.mean(0)))
        flips += np.linalg.det(u) * np.linalg.det(vt) < 0
    assert flips > 100     # the reflected cases exercised the correction


def test_lmeds_scores_with_numpys_median():
    """LMedS with ``np.median`` and every pair from ``combinations``, against the fast path."""
    for s, d in _cases(1500):
        n = len(s)
        if n == 2:
            continue
        pairs = np.array(list(combinations(range(n), 2)))
        zs, zd = s[:, 0] + 1j * s[:, 1], d[:, 0] + 1j * d[:, 1]
        ds = zs[pairs[:, 1]] - zs[pairs[:, 0]]
        ok = np.abs(ds) > 1e-12
        pairs, ds = pairs[ok], ds[ok]
        a = (zd[pairs[:, 1]] - zd[pairs[:, 0]]) / ds
        t = zd[pairs[:, 0]] - a * zs[pairs[:, 0]]
        res2 = np.abs(a[:, None] * zs[None, :] + t[:, None] - zd[None, :]) ** 2
        med = np.median(res2, axis=1)
        best = int(np.argmin(med))
        thresh = max((2.5 * sim2.robust_scale(med[best], n)) ** 2, 1e-18)
        fit, inliers = sim2.lmeds(s, d)
        assert np.array_equal(inliers, res2[best] <= thresh)
        if inliers.sum() >= 2:
            assert (fit.scale, fit.rotation, tuple(fit.translation)) == _umeyama_plain(s[inliers], d[inliers])


@pytest.mark.parametrize("n", range(1, 14))
def test_row_median_is_numpys(n):
    rng = np.random.default_rng(n)
    for _ in range(200):
        a = rng.random((int(rng.integers(1, 40)), n)) * rng.choice([1e-9, 1.0, 1e9])
        if rng.random() < 0.3:
            a = np.round(a, 1)      # ties
        assert np.array_equal(sim2._row_median(a), np.median(a, axis=1))
    a = np.array([[1.0, np.nan, 2.0, 0.5][:max(n, 1)]] * 2)
    assert np.array_equal(sim2._row_median(a), np.median(a, axis=1), equal_nan=True)
