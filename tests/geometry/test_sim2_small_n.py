"""The alignment's Sim(2) rule for every n ≥ 2 (:func:`topobench.geometry.sim2.robust_fit`), pinned by the rule:
below :data:`~topobench.geometry.sim2.LMEDS_MIN_N` a least-squares fit gated by a prior scale σ₀, from there on
LMedS with Rousseeuw & Leroy's h-th order statistic. The noise of these tests is at σ₀ (the scale the gate
assumes) and the gross outlier 25 σ₀ or more away."""

import numpy as np
import pytest

from topobench.geometry import Sim2, sim2

SIGMA = 0.05


def _world(rng, n, outlier=None):
    t = Sim2(float(rng.uniform(0.5, 2.0)), float(rng.uniform(-np.pi, np.pi)), rng.normal(size=2) * 5)
    src = rng.normal(size=(n, 2)) * 2.0
    dst = t.apply(src) + rng.normal(size=(n, 2)) * SIGMA
    if outlier is not None:
        ang = rng.uniform(0, 2 * np.pi)
        dst[0] += outlier * np.array([np.cos(ang), np.sin(ang)])
    return t, src, dst


@pytest.mark.parametrize("n, h", [(3, 3), (4, 3), (5, 4), (6, 4), (7, 5), (9, 6), (10, 6)])
def test_order_statistic_is_rousseeuw_leroys(n, h):
    assert sim2.order_statistic(n) == h == (n + 2 + 1) // 2


def test_three_good_points_keep_all_three_and_equal_umeyama():
    """The old LMedS rejected the third reference on every fit with n = 3 (any pair fits exactly, σ̂ ≈ 0). The
    gated fit keeps all three, so it is Umeyama's fit of all three, and the mapped query is no worse."""
    rng = np.random.default_rng(0)
    kept, err_fit, err_ls = 0, [], []
    for _ in range(300):
        t, src, dst = _world(rng, 3)
        q = rng.normal(size=2) * 2.0
        fit, inl = sim2.robust_fit(src, dst, prior_scale=SIGMA)
        kept += inl.all()
        err_fit.append(np.linalg.norm(fit.apply(q) - t.apply(q)))
        err_ls.append(np.linalg.norm(sim2.umeyama(src, dst).apply(q) - t.apply(q)))
        if inl.all():
            assert np.array_equal(fit.matrix, sim2.umeyama(src, dst).matrix)
        assert sim2.lmeds(src, dst)[1].sum() == 2                   # the old rule's failure, which this rule replaces
    assert kept >= 297                              # P(a residual > 3 σ₀) < e^{-4.5} per point
    assert np.median(err_fit) <= np.median(err_ls) + 1e-12
    assert np.percentile(err_fit, 90) <= np.percentile(err_ls, 90) + 1e-12


@pytest.mark.parametrize("n", [4, 5])
def test_one_gross_outlier_among_four_or_five_is_rejected(n):
    rng = np.random.default_rng(n)
    for _ in range(200):
        t, src, dst = _world(rng, n, outlier=rng.uniform(25 * SIGMA, 5.0))
        fit, inl = sim2.robust_fit(src, dst, prior_scale=SIGMA)
        assert not inl[0] and inl[1:].all()
        assert abs(fit.scale / t.scale - 1) < 0.2


@pytest.mark.parametrize("n", [4, 5, sim2.LMEDS_MIN_N - 1, sim2.LMEDS_MIN_N])
def test_good_points_at_the_switch_are_all_kept(n):
    """On both sides of the switch between the two regimes, good points are all kept about as often as three
    are: in at least 95 % of 400 seeded fits each."""
    rng = np.random.default_rng(100 + n)
    kept = sum(sim2.robust_fit(*_world(rng, n)[1:], prior_scale=SIGMA)[1].all() for _ in range(400))
    assert kept >= 0.95 * 400


def test_lmeds_regime_rejects_outliers_and_ignores_a_tiny_prior():
    """From LMEDS_MIN_N on, the scale is LMedS's own (σ₀ only floors it): with σ₀ a hundred times too small
    the gross outliers still go and the good points stay."""
    rng = np.random.default_rng(5)
    for _ in range(100):
        t, src, dst = _world(rng, 9)
        dst[:2] += 3.0
        fit, inl = sim2.robust_fit(src, dst, prior_scale=SIGMA / 100)
        assert not inl[:2].any() and inl[2:].sum() >= 6
        assert abs(fit.scale / t.scale - 1) < 0.1


def test_small_n_gate_is_the_prior_scale_not_the_residuals():
    """Below the switch the gate is k σ₀ in metres: the same four points keep the off point at a loose σ₀ and
    drop it at a tight one, whatever their own residuals say."""
    src = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    dst = src.copy()
    dst[3] += [0.3, 0.0]
    _, loose = sim2.robust_fit(src, dst, prior_scale=0.2)     # all residuals ≤ 0.15 m < 3 · 0.2
    _, tight = sim2.robust_fit(src, dst, prior_scale=0.02)
    assert loose.all()
    assert tight.tolist() == [True, True, True, False]


def test_two_points_are_an_exact_fit():
    src = np.array([[0.0, 0.0], [1.0, 0.0]])
    t = Sim2(2.0, 0.3, np.array([1.0, -1.0]))
    fit, inl = sim2.robust_fit(src, t.apply(src), prior_scale=SIGMA)
    assert inl.all() and np.allclose(fit.matrix, t.matrix)
