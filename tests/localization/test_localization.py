"""Map building and the particle filter on hand-worked cases (paper sec:description)."""

import numpy as np
import pytest

from topobench.geometry import se2
from topobench.localization import filter as pf
from topobench.localization.metric import align_query, planar_poses
from topobench.localization.topomap import (
    PlaceModels,
    appearance_loglik,
    cluster_places,
    place_models,
    pose_features,
    pose_loglik,
    reassign_noise,
    select_representatives,
    standardize,
)


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_pose_features_and_standardisation():
    f = pose_features(np.array([[1.0, 2.0, np.pi / 2], [3.0, 2.0, 0.0]]))
    np.testing.assert_allclose(f, [[1, 2, 1, 0], [3, 2, 0, 1]], atol=1e-12)
    s = standardize(f)
    np.testing.assert_allclose(s.mean(0), 0, atol=1e-12)
    np.testing.assert_allclose(s[:, 0], [-1, 1])
    np.testing.assert_allclose(s[:, 1], [0, 0])  # constant column: centred, not divided by zero


def test_noise_reassigned_to_nearest_centroid():
    f = np.array([[0.0, 0], [0.2, 0], [10, 0], [10.2, 0], [9.0, 0], [1.0, 0]])
    labels = np.array([0, 0, 1, 1, -1, -1])
    np.testing.assert_array_equal(reassign_noise(f, labels), [0, 0, 1, 1, 1, 0])
    np.testing.assert_array_equal(reassign_noise(f, np.full(6, -1)), np.zeros(6))


def test_hdbscan_finds_separated_places():
    rng = np.random.default_rng(0)
    centres = np.array([[0, 0, 0], [20, 0, 0], [20, 20, np.pi / 2]])
    poses = np.concatenate([c + rng.normal(0, [0.5, 0.5, 0.05], (80, 3)) for c in centres])
    labels = cluster_places(poses, 50, 15)
    assert labels.max() + 1 == 3
    for k in range(3):
        assert len(np.unique(labels[k * 80:(k + 1) * 80])) == 1


def test_representative_selection_trace():
    # d_cos from the mean: sample 0 is closest to the mean direction; then the farthest (3); then stop at tau
    desc = _unit([[1.0, 0.1, 0], [1.0, 0.0, 0.05], [0.95, 0.3, 0], [0.2, 1.0, 0]])
    mean = _unit(desc.mean(0))
    first = int(np.argmax(desc @ mean))
    sel = select_representatives(desc, tau=0.075, min_count=2)
    assert sel[0] == first
    assert sel[1] == 3  # the farthest in cosine distance from sample `first`
    # remaining distances to {first, 3}: all below 0.075 except possibly sample 2
    rest = [i for i in range(4) if i not in sel]
    d = np.array([min(1 - desc[i] @ desc[r] for r in sel) for i in rest])
    assert np.all(d < 0.075)
    # at least two representatives even when all are identical; all when tau = 0
    assert len(select_representatives(np.ones((5, 3)), 0.075, 2)) == 2
    assert len(select_representatives(desc, 0.0, 2)) == 4


def test_reference_selection_trace():
    # candidates at cosine distance 0, 0.05, 0.2, 0.3, 0.8 from the query direction (2-D unit vectors)
    angles = np.arccos(1 - np.array([0.0, 0.05, 0.2, 0.3, 0.8]))
    cand = np.stack([np.cos(angles), np.sin(angles)], 1)
    q = np.array([1.0, 0.0])
    sel = pf.select_references(cand, q, k=9, d_min=0.1, d_max=0.5)
    # first: the query's nearest (0). δ = [–, .05, .2, .3, .8] → valid {2, 3} → pick 2 (smallest δ);
    # δ to {0, 2}: cand 1 → min(.05, d(1,2)); cand 3 → d(3,2) ≈ .01 (< d_min); cand 4 → d(4,2) → check
    assert sel[:2] == [0, 2]
    for i, j in zip(sel, sel[1:], strict=False):
        assert i != j
    dist = 1 - cand @ cand.T
    for a in range(1, len(sel)):
        d = min(dist[sel[a], s] for s in sel[:a])
        assert 0.1 <= d + 1e-12 and d <= 0.5 + 1e-12
    assert pf.select_references(cand, q, k=1) == [0]
    assert pf.select_references(np.zeros((0, 2)), q) == []


def _places():
    mu = np.array([[0.0, 0, 0], [5.0, 0, np.pi]])
    cov = np.array([np.diag([0.5, 0.2, 0.1]), np.diag([1.0, 1.0, 0.3])])
    mu_d = np.array([[1.0, 0, 0], [0, 1.0, 0]], np.float32)
    return PlaceModels(mu, cov, mu_d, np.array([0.04, 0.09]), np.array([10, 10]))


def test_pose_likelihood_of_a_place():
    places = _places()
    x = np.array([[0.3, -0.2, 0.1]])
    xi = se2.log(se2.between(places.mu_p[0], x[0]))
    cov = places.cov_p[0]
    expected = -0.5 * (3 * np.log(2 * np.pi) + np.log(np.linalg.det(cov)) + xi @ np.linalg.solve(cov, xi))
    assert pose_loglik(x, places)[0, 0] == pytest.approx(expected)
    assert pf.assign_places(np.array([[0.1, 0, 0], [4.8, 0.1, 3.1]]), places).tolist() == [0, 1]


def test_appearance_densities():
    places = _places()
    q = np.array([0.8, 0.6, 0.0], np.float32)
    d2 = np.array([0.2**2 + 0.6**2, 0.8**2 + 0.4**2])
    s2 = places.sigma2_d
    np.testing.assert_allclose(appearance_loglik(q, places), -0.5 * (np.log(2 * np.pi) + np.log(s2) + d2 / s2),
                               rtol=1e-6)
    places.density = "isotropic"
    np.testing.assert_allclose(appearance_loglik(q, places), -0.5 * (3 * np.log(2 * np.pi * s2) + d2 / s2),
                               rtol=1e-6)


def test_place_models_isotropic_variance_divides_by_dimension():
    rng = np.random.default_rng(0)
    poses = rng.normal(size=(30, 3)) * 0.1
    desc = rng.normal(size=(30, 8)).astype(np.float32)
    labels = np.zeros(30, np.int64)
    a = place_models(poses, desc, labels, density="distance1d")
    b = place_models(poses, desc, labels, density="isotropic")
    assert a.sigma2_d[0] == pytest.approx(8 * b.sigma2_d[0], rel=1e-6)
    np.testing.assert_allclose(a.mu_d[0], desc.mean(0), rtol=1e-6)


def test_ratio_tests():
    b = np.array([0.5, 0.04, 0.06, 0.4])
    assert pf.candidate_places(b, 0.1).tolist() == [0, 3, 2]
    s = np.log(np.array([1.0, 0.85, 0.5, 0.79]))
    assert pf.vpr_candidates(s, 0.8).tolist() == [0, 1]


def test_fusion_extremes():
    rng = np.random.default_rng(0)
    la, lm = rng.normal(size=50), rng.normal(size=50) * 10
    z = lambda v: (v - v.mean()) / v.std()  # noqa: E731
    np.testing.assert_allclose(pf.fuse_logliks(la, lm, 0.0), z(la))
    np.testing.assert_allclose(pf.fuse_logliks(la, lm, 1.0), z(lm))
    np.testing.assert_allclose(pf.fuse_logliks(la, lm, 0.7), 0.3 * z(la) + 0.7 * z(lm))
    np.testing.assert_allclose(pf.fuse_logliks(np.ones(5), None, 0.5), 0)  # constant term contributes 0


@pytest.mark.parametrize("alpha", [0.0, 0.3, 0.7, 1.0])
def test_failed_metric_observation_is_the_constant_term(alpha):
    """eq:norm_liks + eq:fused_log_lik: a failed metric observation carries no evidence, i.e. λ_met is the same
    constant for every particle; z-normalised that is 0, so l_met=None must give exactly what a constant l_met
    gives: λ = (1 − α) λ̃_app, not λ̃_app at full weight."""
    rng = np.random.default_rng(1)
    la = rng.normal(size=64) * 3 + 1
    z = (la - la.mean()) / la.std()
    for const in (0.0, -7.5, 123.0):
        np.testing.assert_allclose(pf.fuse_logliks(la, None, alpha), pf.fuse_logliks(la, np.full(64, const), alpha))
    np.testing.assert_allclose(pf.fuse_logliks(la, None, alpha), (1 - alpha) * z)


def test_fused_loglik_does_not_depend_on_sigma_g():
    """Under eq:norm_liks σ_g (Table 1) cancels: eq:met_lik is −d²/(2σ_g²), an affine map of d², and the
    z-normalisation removes any positive scale. The fused λ — and hence the weights — are identical."""
    rng = np.random.default_rng(2)
    x = np.column_stack([rng.normal(size=200) * 2, rng.normal(size=200) * 2, rng.uniform(-np.pi, np.pi, 200)])
    x_g = np.array([0.3, -0.2, 0.4])
    la = rng.normal(size=200)
    ref = pf.fuse_logliks(la, pf.metric_loglik(x, x_g, 1.0), 0.7)
    for sg in (0.05, 0.3, 2.0, 40.0):
        lam = pf.fuse_logliks(la, pf.metric_loglik(x, x_g, sg), 0.7)
        np.testing.assert_allclose(lam, ref, rtol=1e-9, atol=1e-9)
        w0 = np.full(200, 1 / 200)
        np.testing.assert_allclose(pf.update_weights(w0, lam), pf.update_weights(w0, ref), rtol=1e-9, atol=1e-15)


def test_weight_update_log_space_and_resampling_trigger():
    w = np.full(4, 0.25)
    out = pf.update_weights(w, np.array([0.0, np.log(3), -2000.0, 0.0]))
    np.testing.assert_allclose(out, [0.2, 0.6, 0.0, 0.2], atol=1e-12)
    assert pf.effective_sample_size(np.full(200, 1 / 200)) == pytest.approx(200)
    assert pf.effective_sample_size(out) == pytest.approx(1 / (0.04 + 0.36 + 0.04))
    idx = pf.multinomial_resample(np.array([0, 1.0, 0, 0]), np.random.default_rng(0))
    assert set(idx.tolist()) == {1}


def test_propagation_statistics():
    rng = np.random.default_rng(0)
    x = np.zeros((20000, 3))
    u = np.array([1.0, 0.0, 0.5])
    out = pf.propagate(x, u, np.array([0.02, 0.01, 0.01]), rng)
    np.testing.assert_allclose(se2.weighted_mean(out), u, atol=2e-3)
    xi = se2.log(se2.between(u, out))
    np.testing.assert_allclose(xi.std(0), [0.02, 0.01, 0.01], rtol=0.05)


def test_dominant_mode_on_multimodal_belief():
    rng = np.random.default_rng(0)
    a = np.array([0.0, 0, 0]) + rng.normal(0, 0.05, (60, 3))
    b = np.array([8.0, 0, 0]) + rng.normal(0, 0.05, (40, 3))
    x = np.concatenate([a, b])
    w = np.concatenate([np.full(60, 0.4 / 60), np.full(40, 0.6 / 40)])
    c = np.zeros(100, np.int64)  # both modes in one place: the grid must separate them
    pose, place, mask = pf.dominant_mode(x, w, c, cell=0.25)
    assert place == 0 and mask[60:].all() and not mask[:60].any()
    assert np.hypot(*(pose[:2] - [8, 0])) < 0.05
    # unimodal: the weighted mean of the place's particles
    pose1, _, mask1 = pf.dominant_mode(a, np.full(60, 1 / 60), np.zeros(60, np.int64), cell=0.25)
    assert mask1.all()
    np.testing.assert_allclose(pose1, se2.weighted_mean(a), atol=1e-9)


def test_allocate_counts_sums_exactly():
    c = pf.allocate_counts(np.array([0.5, 0.3, 0.2]), 7)
    assert c.sum() == 7 and c.tolist() == [4, 2, 1]


def test_planar_projection_yaw_sign_and_alignment():
    """Cameras on a ground plane seen by an FF3D model in an arbitrary frame: a left turn must stay left."""
    def c2w(x, y, yaw):
        # planar pose → OpenCV camera-to-world with world = robot frame 0 (x fwd, y left) mapped to cam axes
        R_wc = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)  # cam axes in robot axes
        Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        T = np.eye(4)
        T[:3, :3] = Rz @ R_wc
        T[:3, 3] = [x, y, 0]
        return T
    poses = np.array([[0, 0, 0], [1.0, 0.5, 0.3], [2.0, -0.4, -0.2], [3.0, 1.0, 0.6]])
    # an arbitrary rigid+scale frame for the model's output
    G = np.eye(4)
    a = 0.7
    G[:3, :3] = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    G[:3, 3] = [4, -1, 2]
    T = np.array([G @ c2w(*p) for p in poses])
    T[:, :3, 3] *= 2.5
    pl = planar_poses(T)
    np.testing.assert_allclose(pl[:, 2], poses[:, 2], atol=1e-9)  # yaw positive = counter-clockwise
    np.testing.assert_allclose(pl[:, :2], poses[:, :2] * 2.5, atol=1e-9)
    world = se2.compose(np.array([10.0, 5.0, 1.0]), poses)
    for mode in ("positions", "headings", "joint"):
        al = align_query(pl, world[1:], rotation=mode)
        np.testing.assert_allclose(se2.wrap(al.pose - world[0]), 0, atol=1e-6)


def test_fast_pose_loglik_equals_the_lie_group_form():
    rng = np.random.default_rng(0)
    mu = rng.normal(size=(7, 3)) * [5, 5, 2]
    A = rng.normal(size=(7, 3, 3)) * 0.3
    cov = A @ A.transpose(0, 2, 1) + 0.01 * np.eye(3)
    places = PlaceModels(mu, cov, np.zeros((7, 2), np.float32), np.ones(7), np.ones(7, np.int64))
    x = rng.normal(size=(50, 3)) * [5, 5, 3]
    x[:5, 2] = mu[:5, 2] + np.array([np.pi - 1e-9, -np.pi + 1e-9, 1e-9, 0.0, 2.0])
    xi = se2.log(se2.between(mu[None], x[:, None]))
    ref = places.log_norm[None] - 0.5 * np.einsum("nmi,mij,nmj->nm", xi, np.linalg.inv(cov), xi)
    np.testing.assert_allclose(pose_loglik(x, places), ref, rtol=1e-9, atol=1e-9)


def test_dominant_mode_scope_place_vs_global():
    """Place 0 holds the most weight (0.55) but split in two groups (0.30 + 0.25); place 1 holds one compact
    group of 0.45. scope=place: the heavier group of place 0; scope=global: place 1's group."""
    rng = np.random.default_rng(1)
    g1 = np.array([0.0, 0, 0]) + rng.normal(0, 0.03, (30, 3))
    g2 = np.array([5.0, 0, 0]) + rng.normal(0, 0.03, (25, 3))
    g3 = np.array([0.0, 9, 0]) + rng.normal(0, 0.03, (45, 3))
    x = np.concatenate([g1, g2, g3])
    w = np.full(100, 0.01)
    c = np.array([0] * 55 + [1] * 45)
    pose, place, mask = pf.dominant_mode(x, w, c, cell=0.25, scope="place")
    assert place == 0 and mask[:30].all() and not mask[30:].any()
    pose, place, mask = pf.dominant_mode(x, w, c, cell=0.25, scope="global")
    assert place == 0 and mask[55:].all() and not mask[:55].any()
    assert np.hypot(*(pose[:2] - [0, 9])) < 0.05


@pytest.mark.parametrize("seed", range(4))
def test_calibrate_diversity_keeps_the_asked_fraction(seed):
    """The returned τ is the largest at which alg:representative_selection keeps ≥ fraction·N samples: at τ
    itself the count reaches the target, just above τ it no longer does (unless the min_count floor rules)."""
    from topobench.localization.topomap import calibrate_diversity, select_representatives

    rng = np.random.default_rng(seed)
    sizes = rng.integers(3, 80, size=6)
    labels = np.repeat(np.arange(6), sizes)
    desc = (rng.normal(size=(len(labels), 24)) + rng.normal(size=(6, 24))[labels] * 2).astype(np.float32)

    def kept(tau):
        return sum(len(select_representatives(desc[labels == j], tau, 2)) for j in range(6))

    for frac in (0.05, 0.12, 0.3, 0.7):
        tau = calibrate_diversity(desc, labels, frac, 2)
        assert kept(tau) >= frac * len(labels)
        if kept(tau * (1 + 1e-9) + 1e-12) > 2 * 6:
            assert kept(tau * (1 + 1e-9) + 1e-12) < frac * len(labels)


def test_calibrate_diversity_hand_worked():
    """One place, descriptors e1, e2, (e1+e2)/√2: the mean direction picks the diagonal first (δ = ∞), then
    e1 or e2 at cosine distance 1 − 1/√2 ≈ 0.293, then the other at the same distance. Keeping 1/3 of the map
    (the floor min_count=1 allows it) needs τ above 0.293; keeping all three τ = 0.293."""
    from topobench.localization.topomap import calibrate_diversity, select_representatives

    d = np.array([[1, 0], [0, 1], [2**-0.5, 2**-0.5]], np.float32)
    lab = np.zeros(3, np.int64)
    assert calibrate_diversity(d, lab, 1.0, 1) == pytest.approx(1 - 2**-0.5, abs=1e-6)
    assert calibrate_diversity(d, lab, 2 / 3, 1) == pytest.approx(1 - 2**-0.5, abs=1e-6)  # ties: both come
    tau = calibrate_diversity(d, lab, 1 / 3, 1)
    assert tau > 1 - 2**-0.5 and tau == pytest.approx(1 - 2**-0.5, abs=1e-6)
    assert select_representatives(d, tau, 1) == [2]


def test_rotation_auto_resolves_per_method():
    """alignment.rotation=auto: ours keeps the paper's positions-only Sim(2), vpr-ff3d the mode measured best on
    the validation world (headings); a preset's rotation wins; an explicit value applies to every method."""
    from topobench.plugins.methods.ours import Ours
    from topobench.plugins.methods.vpr_ff3d import VprFF3D

    def cfg(mode):
        return {"alignment": {"rotation": mode}}

    assert Ours().rotation_mode(cfg("auto")) == "positions"
    assert Ours(rotation="headings").rotation_mode(cfg("auto")) == "headings"
    assert VprFF3D().rotation_mode(cfg("auto")) == "headings"
    for mode in ("positions", "headings", "joint"):
        assert Ours().rotation_mode(cfg(mode)) == mode
        assert VprFF3D().rotation_mode(cfg(mode)) == mode


def test_declared_choices_equal_the_config_choices():
    """harness/validate's declared choices and harness/config's CHOICES name the same values (one is checked
    before any work, the other by --set parsing)."""
    from topobench.harness.host.config import CHOICES
    from topobench.harness.host.validate import CORE_SPECS

    for key, choices in CHOICES.items():
        assert tuple(CORE_SPECS[key].choices) == tuple(choices), key
