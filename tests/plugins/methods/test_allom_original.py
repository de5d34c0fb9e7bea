"""``allom-original``: the authors' one-step SE(2) mean, their 1e-10 ridge and K = 10, against hand-worked cases
(``reference/allom.md`` §1.3, §4, §6.2). The default ``allom`` keeps the iterated mean and the extra 1e-6."""

import numpy as np
import pytest

from topobench.geometry import se2
from topobench.harness.host.registry import build_registry
from topobench.harness.running.runner import RunSpec, execute_run
from topobench.harness.store.cache import Cache
from topobench.plugins.methods.allom import (
    AUTHORS_COND_REG,
    REG,
    Allom,
    LocalModel,
    em_places,
    fit_local_model,
    one_step_mean,
)

#: two poses at (1, 0) facing ±90° and one at the origin facing 0° (see the hand computation below)
TRIANGLE = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, np.pi / 2], [1.0, 0.0, -np.pi / 2]])


def test_one_step_mean_translation_only_is_the_weighted_average():
    # no rotation: log(μ₀⁻¹x) = (t − t₀, 0), so one step lands on the weighted average exactly
    p = np.array([[2.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    np.testing.assert_allclose(one_step_mean(p, np.array([0.5, 0.5]), np.zeros(3)), [1.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(one_step_mean(p, np.array([1.0, 3.0]), np.zeros(3)), [0.5, 1.5, 0.0], atol=1e-15)


def test_one_step_mean_heading_is_the_circular_mean():
    # headings 0 and π/2 with weights ¼, ¾: atan2(¾ sin π/2, ¼ + ¾ cos π/2) = atan(3), not the arithmetic 3π/8
    p = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, np.pi / 2]])
    got = one_step_mean(p, np.array([0.25, 0.75]), np.zeros(3))
    np.testing.assert_allclose(got, [0.0, 0.0, np.arctan(3.0)], atol=1e-15)
    assert abs(got[2] - 3 * np.pi / 8) > 0.07


def test_one_step_mean_is_not_the_karcher_mean():
    """(1, 0, ±π/2) from the origin: V(±π/2)⁻¹ (1, 0) = (π/4, ∓π/4), so one step gives (π/4, 0, 0); by symmetry
    the Karcher mean is (m, 0, 0) with (π/4)(1 − m) = 0, i.e. (1, 0, 0)."""
    p = TRIANGLE[1:]
    w = np.array([0.5, 0.5])
    np.testing.assert_allclose(one_step_mean(p, w, np.zeros(3)), [np.pi / 4, 0.0, 0.0], atol=1e-12)
    # (the iterated mean stops once its squared step is under 1e-12)
    np.testing.assert_allclose(se2.weighted_mean(p, w, init=np.zeros(3)), [1.0, 0.0, 0.0], atol=1e-6)


def test_one_step_mean_starts_from_init_in_its_frame():
    # the same hand case seen from a rotated and shifted frame: the rule is left-invariant
    g = np.array([3.0, -2.0, 0.7])
    p = se2.compose(g, TRIANGLE[1:])
    np.testing.assert_allclose(one_step_mean(p, np.array([0.5, 0.5]), g), se2.compose(g, [np.pi / 4, 0.0, 0.0]),
                               atol=1e-12)


def _two_triangles():
    """Two copies of TRIANGLE 140 m apart (responsibilities exactly 0/1) with one descriptor each."""
    poses = np.concatenate([TRIANGLE, TRIANGLE + [100.0, 100.0, 0.0]])
    desc = np.repeat(np.eye(2, dtype=np.float32), 3, axis=0)
    return poses, desc


@pytest.mark.parametrize("one_step", [True, False])
def test_em_m_step_mean(one_step):
    """One EM iteration from the K-Means seeds. Seeds: the centroid of TRIANGLE's [x, y, cos θ, sin θ] is
    (2/3, 0, 1/3, 0), i.e. the pose (2/3, 0, 0); the nearest sample is the origin (distance 2/3; the others
    1/3 + π/2). One step from it with weights ⅓: ū = (0 + 2·π/4)/3 = π/6, heading atan2(0, ⅓) = 0 → (π/6, 0, 0).
    The iterated mean solves −m + 2·(π/4)(1 − m) = 0: m = (π/2)/(1 + π/2)."""
    poses, desc = _two_triangles()
    places, _, _ = em_places(poses, desc, 2, np.random.default_rng(0), max_iter=1, tol=0.0, one_step=one_step)
    mu = places.mu_p[np.argsort(places.mu_p[:, 0])]
    m = np.pi / 6 if one_step else (np.pi / 2) / (1 + np.pi / 2)
    np.testing.assert_allclose(mu, [[m, 0.0, 0.0], [100.0 + m, 100.0, 0.0]], atol=1e-12 if one_step else 1e-6)


def test_local_model_mean_is_one_step_from_the_heaviest_sample():
    rng = np.random.default_rng(0)
    desc = rng.normal(size=(3, 4)).astype(np.float32)
    w = np.array([3.0, 1.0, 1.0])        # the origin is the heaviest: one step from it with weights (⅗, ⅕, ⅕)
    lm = fit_local_model(TRIANGLE, desc, w, max_dim=2, one_step=True, cond_reg=AUTHORS_COND_REG)
    np.testing.assert_allclose(lm.mu, [2 * 0.2 * np.pi / 4, 0.0, 0.0], atol=1e-12)
    it = fit_local_model(TRIANGLE, desc, w, max_dim=2)
    # the iterated mean solves −⅗ m + ⅖ (π/4)(1 − m) = 0: m = 0.1π / (0.6 + 0.1π)
    np.testing.assert_allclose(it.mu, [0.1 * np.pi / (0.6 + 0.1 * np.pi), 0.0, 0.0], atol=1e-6)


def test_conditional_covariance_ridge():
    """z | x covariance: sym(C ∘ M) + 1e-10 I for the authors (M = I + ½ 11ᵀ), + 1e-6 I more for ``allom``."""
    rng = np.random.default_rng(1)
    e = rng.normal(size=(50, 5))
    cov = e.T @ e / 50
    args = (np.zeros(3), np.zeros(2), np.eye(2), np.zeros(2), cov)
    orig, corr = LocalModel(*args, cond_reg=AUTHORS_COND_REG), LocalModel(*args)
    spz = cov[:3, 3:]
    c = cov[3:, 3:] - spz.T @ np.linalg.inv(cov[:3, :3] + 1e-6 * np.eye(3)) @ spz
    infl = np.array([[1.5, 0.5], [0.5, 1.5]])
    np.testing.assert_allclose(orig.cov_z_given_x, c * infl + 1e-10 * np.eye(2), rtol=0, atol=1e-15)
    np.testing.assert_allclose(corr.cov_z_given_x - orig.cov_z_given_x, REG * np.eye(2), rtol=0, atol=1e-15)


def test_preset_is_registered_with_the_authors_values():
    entry = build_registry(entry_points=False).get("method", "allom-original")
    assert entry.default_conf() == {"original": True, "n_places": 10}
    assert build_registry(entry_points=False).get("method", "allom").default_conf() == {"original": False,
                                                                                         "n_places": None}
    assert Allom().original is False


@pytest.mark.slow
def test_allom_original_runs_with_ten_places_and_differs_from_allom(tmp_path):
    reg = build_registry(entry_points=False)
    out = {}
    for method in ("allom", "allom-original"):
        spec = RunSpec(method, "densevlad", None, "synthetic-indoor", "night", 0, {"dataset.route_fraction": "0.12"})
        out[method] = execute_run(spec, out_dir=tmp_path / method, cache=Cache(tmp_path / "cache"), registry=reg)
    m = out["allom-original"]
    assert m.metrics["n_frames"] > 0 and np.isfinite(m.metrics["ep_mean"])
    from topobench.plugins.methods.allom import AllomMap

    maps = sorted((tmp_path / "cache").rglob("meta.json"))
    metas = [AllomMap.load(p.parent).meta for p in maps]
    orig = [mt for mt in metas if mt.get("original")]
    assert len(orig) == 1 and orig[0]["n_places_requested"] == 10 and orig[0]["cond_reg"] == AUTHORS_COND_REG
    assert not np.array_equal(out["allom"].frames[["x", "y"]].to_numpy(), m.frames[["x", "y"]].to_numpy())
