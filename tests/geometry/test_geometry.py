"""SE(2) / Sim(2) against closed forms and property tests."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from topobench.geometry import DegenerateAlignment, Sim2, se2, sim2

finite = st.floats(-50, 50, allow_nan=False, allow_infinity=False)
angles = st.floats(-np.pi + 1e-6, np.pi - 1e-6, allow_nan=False)
pose = st.tuples(finite, finite, angles).map(np.array)


@given(st.tuples(finite, finite, angles).map(np.array))
def test_log_exp_roundtrip(xi):
    np.testing.assert_allclose(se2.log(se2.exp(xi)), xi, atol=1e-9)


@given(pose)
def test_exp_log_roundtrip(x):
    np.testing.assert_allclose(se2.exp(se2.log(x)), x, atol=1e-9)


@given(pose, pose, pose)
def test_group_identities(a, b, c):
    ident = se2.identity()
    np.testing.assert_allclose(se2.compose(a, se2.inverse(a)), ident, atol=1e-9)
    np.testing.assert_allclose(se2.compose(se2.inverse(a), a), ident, atol=1e-9)
    lhs = se2.compose(se2.compose(a, b), c)
    rhs = se2.compose(a, se2.compose(b, c))
    np.testing.assert_allclose(se2.wrap(lhs - rhs), 0, atol=1e-7)
    np.testing.assert_allclose(se2.compose(a, se2.between(a, b)), b, atol=1e-7)


def test_compose_closed_form():
    a = np.array([1.0, 2.0, np.pi / 2])
    b = np.array([3.0, 0.0, 0.1])
    # rotating (3, 0) by 90° gives (0, 3)
    np.testing.assert_allclose(se2.compose(a, b), [1.0, 5.0, np.pi / 2 + 0.1])


def test_wrap_range():
    a = np.linspace(-20, 20, 1001)
    w = se2.wrap(a)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    assert se2.wrap(np.pi) == pytest.approx(-np.pi)


def test_distance_metres_plus_radians():
    assert se2.distance([0, 0, 0.1], [3, 4, -0.1]) == pytest.approx(5.2)
    assert se2.distance([0, 0, 3.1], [0, 0, -3.1]) == pytest.approx(2 * np.pi - 6.2)


def test_vectorised_shapes():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(4, 5, 3))
    assert se2.compose(a, a).shape == (4, 5, 3)
    assert se2.distance(a, a[0]).shape == (4, 5)


@settings(max_examples=50)
@given(arrays(np.float64, (12, 3), elements=st.floats(-1, 1)), pose)
def test_weighted_mean_equivariant(noise, g):
    base = np.array([2.0, -1.0, 0.4])
    poses = se2.compose(base, noise * np.array([0.5, 0.5, 0.3]))
    w = np.linspace(1, 2, 12)
    mu = se2.weighted_mean(poses, w)
    mu_g = se2.weighted_mean(se2.compose(g, poses), w)
    np.testing.assert_allclose(se2.wrap(se2.compose(g, mu) - mu_g), 0, atol=1e-6)
    # the mean is a fixed point: the weighted tangent residuals vanish
    resid = (w / w.sum()) @ se2.log(se2.between(mu, poses))
    np.testing.assert_allclose(resid, 0, atol=1e-6)


def test_tangent_covariance_of_known_spread():
    rng = np.random.default_rng(1)
    mean = np.array([1.0, 2.0, 0.5])
    xi = rng.normal(size=(20000, 3)) * [0.3, 0.1, 0.05]
    poses = se2.compose(mean, se2.exp(xi))
    mu = se2.weighted_mean(poses)
    cov = se2.tangent_covariance(poses, None, mu)
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), [0.3, 0.1, 0.05], rtol=0.03)


def _random_sim2(rng):
    return Sim2(float(rng.uniform(0.2, 5)), float(rng.uniform(-np.pi, np.pi)), rng.normal(size=2) * 10)


@pytest.mark.parametrize("seed", range(10))
def test_umeyama_recovers_sim2(seed):
    rng = np.random.default_rng(seed)
    t = _random_sim2(rng)
    src = rng.normal(size=(8, 2)) * 3
    est = sim2.umeyama(src, t.apply(src))
    assert est.scale == pytest.approx(t.scale, abs=1e-9)
    assert se2.wrap(est.rotation - t.rotation) == pytest.approx(0, abs=1e-9)
    np.testing.assert_allclose(est.translation, t.translation, atol=1e-9)


def test_umeyama_is_reflection_free():
    src = np.array([[0, 0], [1, 0], [0, 1.0]])
    dst = src * [1, -1]  # a mirror image
    est = sim2.umeyama(src, dst)
    assert est.scale > 0
    r = est.matrix[:2, :2]
    assert np.linalg.det(r) > 0


@pytest.mark.parametrize("seed", range(10))
def test_lmeds_with_outliers(seed):
    rng = np.random.default_rng(seed)
    t = _random_sim2(rng)
    src = rng.normal(size=(9, 2)) * 3
    dst = t.apply(src)
    bad = rng.choice(9, 3, replace=False)
    dst[bad] += rng.normal(size=(3, 2)) * 20 + 10
    est, inliers = sim2.lmeds(src, dst)
    assert est.scale == pytest.approx(t.scale, rel=1e-6)
    np.testing.assert_allclose(est.translation, t.translation, atol=1e-6)
    assert not inliers[bad].any() and inliers.sum() == 6


def test_apply_pose_rotates_heading():
    t = Sim2(2.0, np.pi / 2, np.array([1.0, 0.0]))
    np.testing.assert_allclose(t.apply_pose([1.0, 0.0, 0.2]), [1.0, 2.0, np.pi / 2 + 0.2])


@pytest.mark.parametrize("src", [np.zeros((1, 2)), np.ones((4, 2)), np.full((3, 2), np.nan)])
def test_degenerate_alignment(src):
    with pytest.raises(DegenerateAlignment):
        sim2.umeyama(src, src)
    with pytest.raises(DegenerateAlignment):
        sim2.lmeds(src, src)


@pytest.mark.parametrize("sigma", [0.01, 0.5, 3.0])
def test_lmeds_robust_scale_of_2d_residuals(sigma):
    """‖r‖²/σ² ~ χ²₂ (median 2 ln 2) for isotropic 2-D Gaussian residuals: σ̂ within 3 % of σ on 10⁴ of them.
    (The 1-D constant 1.4826 would give ≈ 1.75 σ.)"""
    rng = np.random.default_rng(7)
    r = rng.normal(size=(10_000, 2)) * sigma
    est = sim2.robust_scale(float(np.median(np.sum(r * r, axis=1))), len(r))
    assert est == pytest.approx(sigma, rel=0.03)


def test_lmeds_inlier_gate_is_2p5_sigma():
    """With the true transform among the candidates, the 2.5 σ̂ gate keeps P(χ²₂ ≤ 6.25) = 1 − e^{−3.125} ≈ 95.6 %
    of Gaussian-noise correspondences (with the 1-D constant it would keep ≈ 99.99 %)."""
    rng = np.random.default_rng(3)
    src = rng.normal(size=(3000, 2)) * 10
    t = Sim2(1.3, 0.4, np.array([2.0, -1.0]))
    dst = t.apply(src) + rng.normal(size=src.shape) * 0.05
    _, inliers = sim2.lmeds(src, dst, max_subsets=400, rng=np.random.default_rng(0))
    assert inliers.mean() == pytest.approx(1 - np.exp(-3.125), abs=0.015)
