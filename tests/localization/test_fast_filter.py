"""The filter's fast paths give the same numbers as the reference implementation (issue: performance).

Every compiled kernel (numba) is compared bit for bit with its numpy twin, which is the code the filter ran
before; reference selection is compared with the algorithm as it was written before its speed-up; and the
recorded real-map stream (``benchmarks/data/synthetic_indoor_filter.npz``) replays to the recorded run's own
estimates on both paths.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from topobench.geometry import se2
from topobench.harness.studies.replay import FilterFixture, default_fixture_path, replay
from topobench.localization import filter as pf
from topobench.localization import kernels as K
from topobench.localization.topomap import PlaceModels, appearance_loglik, place_models

needs_numba = pytest.mark.skipif(not K.HAVE_NUMBA, reason="numba not installed (the numpy path is the only one)")


def bits(a) -> np.ndarray:
    a = np.ascontiguousarray(a)
    return a.view(np.uint8)


def same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(bits(a), bits(b))


def _paths(fn):
    """``fn()`` on the numpy path, then on the compiled path (the setting restored after)."""
    old = K.set_enabled(False)
    try:
        a = fn()
        K.set_enabled(True)
        return a, fn()
    finally:
        K.set_enabled(old)


def _elongated_places(rng, m=16, spread=20.0):
    """Places like a built map's: elongated along corridors (σ up to 3 m along, 0.1 m across), some with a
    near-degenerate direction (the 1e-6 regulariser), headings anywhere."""
    mu = np.stack([rng.uniform(-spread, spread, m), rng.uniform(-spread, spread, m), rng.uniform(-np.pi, np.pi, m)], 1)
    cov = np.zeros((m, 3, 3))
    for j in range(m):
        a = rng.uniform(-np.pi, np.pi)
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        s = np.diag([rng.uniform(0.3, 3.0) ** 2, rng.choice([1e-6, rng.uniform(0.01, 0.5) ** 2])])
        cov[j, :2, :2] = R @ s @ R.T
        cov[j, 2, 2] = rng.uniform(0.02, 0.6) ** 2
        # a position–heading correlation, kept positive definite (a tangent covariance always is)
        g = rng.normal(size=(3, 3)) * 0.3
        cov[j] += g @ g.T * np.sqrt(np.trace(cov[j]) / 3) * 0.1
        cov[j] += 1e-6 * np.eye(3)
    return PlaceModels(mu, cov, np.zeros((m, 4), np.float32), np.ones(m), np.full(m, 10))


def _particles(rng, places, n):
    src = places.mu_p[rng.integers(0, places.n_places, n)]
    x = src + rng.normal(0, 1, (n, 3)) * rng.choice([0.05, 0.5, 3.0])
    x[:, 2] = se2.wrap(x[:, 2]) if rng.random() < 0.7 else rng.uniform(-12, 12, n)  # unwrapped headings too
    return x


# ------------------------------------------------------------------------------------------- the kernels
@needs_numba
@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 40), n=st.integers(1, 400))
def test_place_assignment_is_the_numpy_argmax(seed, m, n):
    rng = np.random.default_rng(seed)
    places = _elongated_places(rng, m)
    x = _particles(rng, places, n)
    assert np.array_equal(K.assign_places_compiled(x, places), K.assign_places_numpy(x, places))


@needs_numba
def test_place_assignment_ties_and_duplicates_take_the_lowest_index():
    rng = np.random.default_rng(1)
    p = _elongated_places(rng, 6)
    dup = PlaceModels(np.concatenate([p.mu_p, p.mu_p]), np.concatenate([p.cov_p, p.cov_p]),
                      np.zeros((12, 4), np.float32), np.ones(12), np.full(12, 10))   # places 6..11 = 0..5
    x = np.concatenate([dup.mu_p, _particles(rng, dup, 300)])
    got = K.assign_places_compiled(x, dup)
    assert np.array_equal(got, K.assign_places_numpy(x, dup))
    assert got.max() < 6  # exact ties: the first place, as np.argmax


@needs_numba
def test_place_assignment_without_a_positive_definite_covariance_prunes_nothing():
    rng = np.random.default_rng(10)
    p = _elongated_places(rng, 8)
    cov = p.cov_p.copy()
    cov[3] = np.diag([1.0, -0.5, 0.2])          # not a covariance: no bound holds, so place 3 is always evaluated
    bad = PlaceModels(p.mu_p, cov, p.mu_d, p.sigma2_d, p.counts)
    assert bad.bound_coeffs[0][3] == -1.0 and (np.delete(bad.bound_coeffs[0], 3) > 0).all()
    x = _particles(rng, bad, 500)
    assert np.array_equal(K.assign_places_compiled(x, bad), K.assign_places_numpy(x, bad))


@needs_numba
def test_place_assignment_non_finite_rows_follow_numpy():
    p = _elongated_places(np.random.default_rng(2), 5)
    x = np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0], [1.0, np.inf, 0.0]])
    with np.errstate(invalid="ignore"):
        assert np.array_equal(K.assign_places_compiled(x, p), K.assign_places_numpy(x, p))


@needs_numba
def test_bound_coefficients_bound_the_quadratic_form():
    rng = np.random.default_rng(3)
    p = _elongated_places(rng, 20)
    lam, kappa = p.bound_coeffs
    u = rng.normal(size=(20, 1000, 3))
    maha = np.einsum("jni,jik,jnk->jn", u, p.cov_inv, u)
    assert np.all(maha >= lam[:, None] * (u**2).sum(-1))
    assert np.all(kappa >= np.abs(p.cov_inv).max(axis=(1, 2)))


@needs_numba
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 500), scale=st.sampled_from([1e-8, 1e-3, 1.0]))
def test_propagation_is_bit_identical(seed, n, scale):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 3)) * 10
    x[:, 2] = rng.uniform(-7, 7, n)
    u = rng.normal(size=3) * 0.3
    sigma = np.array([0.025, 0.01, 0.015]) * scale     # scale 1e-8: every φ takes exp's series branch
    a, b = _paths(lambda: pf.propagate(x, u, sigma, np.random.default_rng(seed)))
    assert same(a, b)


@needs_numba
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 300), tight=st.booleans())
def test_weighted_mean_is_bit_identical(seed, n, tight):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 3)) * rng.uniform(0.01, 5)
    x[:, 2] = rng.normal(0, 1e-8, n) if tight else rng.uniform(-np.pi, np.pi, n)
    w = rng.random(n)
    w[rng.random(n) < 0.3] = 0.0
    w[0] = 1.0
    for max_iter, tol in ((5, 1e-10), (20, 1e-12)):
        assert same(se2.weighted_mean(x, w, max_iter=max_iter, tol=tol),
                    K.weighted_mean_compiled(x, w, max_iter=max_iter, tol=tol))
    assert same(se2.weighted_mean(x), K.weighted_mean_compiled(x, None))


@needs_numba
@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 500), cell=st.sampled_from([0.02, 0.25, 1.0, 50.0]),
       scope=st.sampled_from(["place", "global"]))
def test_dominant_mode_is_bit_identical(seed, n, cell, scope):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 3)) * rng.choice([0.1, 1.0, 5.0])
    x[:, 2] = rng.uniform(-np.pi, np.pi, n)
    c = rng.integers(0, 4, n)
    w = rng.random(n) ** 4
    w /= w.sum()
    (pa, ja, ma), (pb, jb, mb) = _paths(lambda: pf.dominant_mode(x, w, c, cell=cell, scope=scope))
    assert same(pa, pb) and ja == jb and np.array_equal(ma, mb)


@needs_numba
def test_mode_members_split_modes_like_label_propagation():
    rng = np.random.default_rng(4)
    # three separated blobs, two of them joined by a chain of cells; θ near ±π joins across the wrap
    blobs = [rng.normal([0, 0, np.pi - 0.01], 0.05, (60, 3)), rng.normal([3, 0, -np.pi + 0.01], 0.05, (80, 3)),
             np.stack([np.linspace(0, 3, 40), np.zeros(40), np.full(40, np.pi - 0.02)], 1),
             rng.normal([10, 10, 0], 0.05, (70, 3))]
    x = np.concatenate(blobs)
    w = rng.random(len(x))
    off = pf._OFF
    for cell in (0.1, 0.3, 2.0):
        assert np.array_equal(K.mode_members_compiled(x, w, cell, 12, off), K.mode_members_numpy(x, w, cell, 12, off))


def test_znorm_is_numpys_mean_and_std():
    rng = np.random.default_rng(5)
    for _ in range(500):
        lam = rng.normal(size=int(rng.integers(1, 3000))) * 10 ** rng.uniform(-14, 8) + rng.normal() * 1e3
        sd = lam.std()
        ref = np.zeros_like(lam) if (not np.isfinite(sd) or sd < 1e-12) else (lam - lam.mean()) / sd
        assert same(pf._znorm(lam), ref)


def test_appearance_loglik_is_the_plain_expression():
    rng = np.random.default_rng(6)
    poses = rng.normal(size=(300, 3))
    desc = rng.normal(size=(300, 64)).astype(np.float32)
    for density in ("distance1d", "isotropic"):
        p = place_models(poses, desc, np.arange(300) % 7, density=density)
        for q in desc[:20]:
            d2 = ((p.mu_d.astype(np.float64) - np.asarray(q, np.float64)[None]) ** 2).sum(axis=1)
            s2 = p.sigma2_d
            ref = (-0.5 * (64 * np.log(2 * np.pi * s2) + d2 / s2) if density == "isotropic"
                   else -0.5 * (np.log(2 * np.pi) + np.log(s2) + d2 / s2))
            assert same(appearance_loglik(q, p), ref)


def test_numpy_path_when_disabled():
    import subprocess
    import sys

    code = "from topobench.localization import kernels as K; print(K.numba_enabled())"
    env = {**os.environ, "TOPOBENCH_NUMBA": "0"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == "False"
    old = K.set_enabled(False)
    try:
        assert not K.numba_enabled()
        p = _elongated_places(np.random.default_rng(7), 4)
        x = _particles(np.random.default_rng(8), p, 50)
        assert np.array_equal(pf.assign_places(x, p), K.assign_places_numpy(x, p))
    finally:
        K.set_enabled(old)


# --------------------------------------------------------------------------------- reference selection
def _select_references_before(cand_desc, q, k=9, d_min=0.10, d_max=0.50):
    """``alg:reference_selection`` exactly as it was written before its speed-up (the reference)."""
    if len(cand_desc) == 0:
        return []
    c = np.asarray(cand_desc, np.float64)
    c = c / (np.linalg.norm(c, axis=1, keepdims=True) + 1e-12)
    qq = np.asarray(q, np.float64)
    qq = qq / (np.linalg.norm(qq) + 1e-12)
    first = int(np.argmax(c @ qq))
    sel = [first]
    delta = 1.0 - c @ c[first]
    taken = np.zeros(len(c), bool)
    taken[first] = True
    while len(sel) < k:
        valid = (~taken) & (delta >= d_min) & (delta <= d_max)
        if not valid.any():
            break
        i = int(np.flatnonzero(valid)[np.argmin(delta[valid])])
        sel.append(i)
        taken[i] = True
        delta = np.minimum(delta, 1.0 - c @ c[i])
    return sel


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(0, 600), dim=st.sampled_from([8, 64, 512]),
       k=st.integers(0, 12), d_min=st.sampled_from([0.0, 0.05, 0.1, 0.3]),
       d_max=st.sampled_from([0.2, 0.5, 1.0, 2.0]), dups=st.booleans(), coarse=st.booleans())
def test_reference_selection_is_the_algorithm_as_before(seed, n, dim, k, d_min, d_max, dups, coarse):
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(max(n, 1), dim))
    if coarse:  # few distinct values: exact ties in δ and at the thresholds
        base = np.round(base)
    desc = base[:n].astype(np.float32)
    if dups and n > 2:
        desc[rng.integers(0, n, n // 3)] = desc[0]
    q = (desc[0] if n else rng.normal(size=dim)).astype(np.float32) + np.float32(0.1) * rng.normal(size=dim).astype(
        np.float32)
    ref = _select_references_before(desc, q, k, d_min, d_max)
    assert pf.select_references(desc, q, k, d_min, d_max) == ref
    # the deployable map's path: rows normalised once for the whole map, then gathered
    big = np.concatenate([rng.normal(size=(7, dim)).astype(np.float32), desc])
    unit = pf.unit_rows(big)
    buf = np.empty_like(unit)
    idx = np.arange(7, 7 + n)
    rows = np.take(unit, idx, axis=0, out=buf[:n], mode="clip")
    assert pf.select_references(rows, q, k, d_min, d_max, unit=True) == ref


def test_topomap_unit_desc_gathers_the_normalised_rows():
    from topobench.plugins.methods.ours import TopoMap

    rng = np.random.default_rng(9)
    desc = rng.normal(size=(30, 16)).astype(np.float32)
    p = place_models(rng.normal(size=(30, 3)), desc, np.arange(30) % 3)
    m = TopoMap(p, np.arange(30) % 3, rng.normal(size=(30, 3)), desc, None, np.arange(30), images=[])
    reps = m.reps_of([2, 0])
    assert same(m.unit_desc(reps), pf.unit_rows(desc[reps]))


# ------------------------------------------------------------------------------ the recorded real map
@pytest.fixture(scope="module")
def fixture_stream() -> FilterFixture:
    if not default_fixture_path().exists():
        pytest.skip("benchmarks/data/synthetic_indoor_filter.npz is not in this checkout")
    return FilterFixture.load()


def test_replay_reproduces_the_recorded_run(fixture_stream):
    """The recorded ours run (frames.csv x, y, yaw) on the numpy path and the compiled path: the two paths
    agree bit for bit on this machine, and both reproduce the recording to 1e-12. Not bit for bit: the fixture
    was recorded on another CPU, and this one's libm/BLAS differ from it by an ulp (measured on 2026-12-18:
    7 of 253 frames differ, by at most 4.4e-16 m); a real divergence of the filter would be of metres."""
    fx = fixture_stream
    a, b = _paths(lambda: replay(fx, appearance=True).estimates)
    assert same(a, b)
    assert np.abs(a - fx.estimates).max() <= 1e-12


@needs_numba
@pytest.mark.parametrize("n_particles,seed", [(50, 1), (500, 2), (2000, 3)])
def test_replay_paths_agree_at_other_particle_counts(fixture_stream, n_particles, seed):
    a, b = _paths(lambda: replay(fixture_stream, n_particles=n_particles, seed=seed))
    assert same(a.estimates, b.estimates)
    assert [d["place"] for d in a.diagnostics] == [d["place"] for d in b.diagnostics]
    assert [d["n_eff"] for d in a.diagnostics] == [d["n_eff"] for d in b.diagnostics]


def test_bench_perf_filter_reports_the_paper_axis(tmp_path, capsys, fixture_stream):
    import json

    from topobench.cli import main

    out = tmp_path / "pf.png"
    assert main(["perf", "filter", "--particles", "50,200", "--repeat", "1", "-o", str(out),
                 "--json", str(tmp_path / "pf.json")]) == 0
    text = capsys.readouterr().out
    assert "26.38" in text and "5.6" in text           # the paper's figures beside ours
    data = json.loads((tmp_path / "pf.json").read_text())
    rows = {r["n_particles"]: r for r in data["rows"]}
    assert set(rows) == {50, 200} and rows[200]["frames"] == fixture_stream.n_frames - 1
    assert rows[200]["p90_ms"] >= rows[200]["median_ms"] > 0
    assert rows[200]["speedup_vs_paper"] == pytest.approx(26.38 / rows[200]["median_ms"])
    assert out.exists() and out.with_suffix(".svg").exists()
    assert data["machine"]["cores"] and "cpu" in data["machine"]
