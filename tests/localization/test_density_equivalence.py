"""``appearance.density``: ``isotropic`` is ``D × distance1d`` plus a constant, so under ``eq:norm_liks`` the two
give the same fused log-likelihood and differ only where the raw scale counts: the frame-0 place set of
``eq:init_vpr_regions`` (the τ_vpr ratio)."""

import numpy as np

from topobench.localization import filter as pf
from topobench.localization.topomap import appearance_loglik, place_models


def _maps(D=16, seed=0):
    rng = np.random.default_rng(seed)
    labels = np.repeat(np.arange(6), 5)
    poses = np.c_[rng.normal(size=(30, 2)) + labels[:, None] * 3.0, rng.uniform(-3, 3, 30)]
    centres = rng.normal(size=(6, D))
    desc = (centres[labels] + rng.normal(size=(30, D)) * rng.uniform(0.2, 1.0, (30, 1))).astype(np.float32)
    return (place_models(poses, desc, labels, density="distance1d"),
            place_models(poses, desc, labels, density="isotropic"), rng)


def test_isotropic_is_D_times_distance1d_plus_a_constant():
    """−½(D log 2πσ²/D + D‖d − μ‖²/σ²) = D · (−½(log 2π + log σ² + ‖d − μ‖²/σ²)) + (D/2) log D."""
    D = 16
    one, iso, rng = _maps(D)
    for _ in range(20):
        q = rng.normal(size=D).astype(np.float32)
        np.testing.assert_allclose(appearance_loglik(q, iso),
                                   D * appearance_loglik(q, one) + 0.5 * D * np.log(D), rtol=1e-12, atol=1e-9)


def test_under_norm_liks_only_the_frame0_place_set_differs():
    D = 16
    one, iso, rng = _maps(D)
    differ = 0
    for _ in range(50):
        q = rng.normal(size=D).astype(np.float32)
        a1, ai = appearance_loglik(q, one), appearance_loglik(q, iso)
        c = rng.integers(0, 6, size=200)                        # the particles' places
        l_met = rng.normal(size=200)
        for l in (None, l_met):
            np.testing.assert_allclose(pf.fuse_logliks(ai[c], l, 0.7), pf.fuse_logliks(a1[c], l, 0.7), atol=1e-9)
        differ += not np.array_equal(pf.vpr_candidates(a1, 0.8), pf.vpr_candidates(ai, 0.8))
    assert differ > 0      # log τ_vpr is a fixed gap on a scale D times wider: fewer places pass it
