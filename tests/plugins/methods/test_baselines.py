"""ALLOM's EM and local observation models, and the vpr-ff3d retrieval (hand-checkable cases)."""

import numpy as np
import pytest

from topobench.geometry import se2
from topobench.plugins.methods.allom import LocalModel, em_places, fit_local_model
from topobench.plugins.methods.vpr_ff3d import retrieve, unit_rows


def _two_places(rng, n=120):
    a = np.array([0.0, 0.0, 0.0]) + rng.normal(0, [0.3, 0.3, 0.05], (n, 3))
    b = np.array([10.0, 5.0, np.pi / 2]) + rng.normal(0, [0.3, 0.3, 0.05], (n, 3))
    da = rng.normal(0, 0.05, (n, 8)) + np.eye(8)[0]
    db = rng.normal(0, 0.05, (n, 8)) + np.eye(8)[1]
    return np.concatenate([a, b]), np.concatenate([da, db]).astype(np.float32)


def test_em_never_decreases_loglik_and_recovers_places():
    rng = np.random.default_rng(0)
    poses, desc = _two_places(rng)
    places, priors, trace = em_places(poses, desc, 2, np.random.default_rng(1), max_iter=50, tol=1e-9)
    diffs = np.diff(trace)
    assert np.all(diffs >= -1e-6 * np.abs(trace[:-1])), diffs  # EM never decreases the log-likelihood
    order = np.argsort(places.mu_p[:, 0])
    np.testing.assert_allclose(places.mu_p[order, :2], [[0, 0], [10, 5]], atol=0.15)
    np.testing.assert_allclose(priors, [0.5, 0.5], atol=0.02)
    # descriptor variance: the mean squared distance to the mean (ALLOM's σ², not divided by D)
    assert places.sigma2_d[order[0]] == pytest.approx(8 * 0.05**2, rel=0.25)


def test_conditional_gaussians_match_a_numerical_check():
    """The local model's conditionals against sampling the joint Gaussian it was fitted to."""
    rng = np.random.default_rng(0)
    n, k = 4000, 3
    mu = np.array([2.0, 1.0, 0.3])
    xi = rng.normal(size=(n, 3)) * [0.4, 0.2, 0.1]
    M = rng.normal(size=(k, 3))
    z = xi @ M.T + rng.normal(0, 0.1, (n, k))
    # descriptors whose PCA space is z itself (D = k, centred)
    poses = se2.compose(mu, se2.exp(xi))
    lm = fit_local_model(poses, z.astype(np.float32), np.ones(n), max_dim=4)
    assert lm.pca_comp.shape[0] == k
    # regression of appearance on pose recovers M (up to the PCA rotation): check z | x on a held-out point
    x0 = se2.compose(mu, se2.exp(np.array([0.3, -0.1, 0.05])))
    xi0 = se2.log(se2.between(lm.mu, x0))
    zhat = lm.project(np.array([0.3, -0.1, 0.05]) @ M.T)
    pred = lm.mu_z + lm.A @ xi0
    assert np.linalg.norm(pred - zhat) < 0.05
    # numerical check of the conditional covariance (before ALLOM's inflation): Σ_zz − Σ_zp Σ_pp⁻¹ Σ_pz
    c = lm.cov
    cond = c[3:, 3:] - c[3:, :3] @ np.linalg.inv(c[:3, :3] + 1e-6 * np.eye(3)) @ c[:3, 3:]
    resid = lm.project(z) - (lm.mu_z + se2.log(se2.between(lm.mu, poses)) @ lm.A.T)
    np.testing.assert_allclose(np.cov(resid.T, bias=True), cond, atol=2e-3)
    infl = np.eye(k) + 0.5 * np.ones((k, k))
    np.testing.assert_allclose(lm.cov_z_given_x, cond * infl + 1e-10 * np.eye(k) + 1e-6 * np.eye(k), atol=1e-9)
    # pose given appearance: the regression mean lands near the true pose
    mean, cov = lm.pose_given_appearance(np.array([0.3, -0.1, 0.05]) @ M.T)
    assert se2.distance(mean, x0) < 0.1 and np.all(np.linalg.eigvalsh(cov) > -1e-9)
    assert isinstance(lm, LocalModel)


def test_retrieval_returns_true_nearest_neighbours():
    rng = np.random.default_rng(0)
    m = rng.normal(size=(300, 32))
    q = rng.normal(size=32)
    sim = (m / np.linalg.norm(m, axis=1, keepdims=True)) @ (q / np.linalg.norm(q))
    np.testing.assert_array_equal(retrieve(m, q, 9), np.argsort(-sim, kind="stable")[:9])
    assert len(retrieve(m[:4], q, 9)) == 4
    # the pre-normalised path (one normalisation per map, not per query) returns the same neighbours
    np.testing.assert_array_equal(retrieve(unit_rows(m), q, 9, normalized=True), retrieve(m, q, 9))
    np.testing.assert_allclose(np.linalg.norm(unit_rows(m), axis=1), 1.0)
