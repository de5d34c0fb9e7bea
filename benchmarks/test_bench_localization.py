"""Latency of the filter step, reference selection and map building (DESIGN §5; paper
fig:particle_count_tradeoff measures the filter step against N_p)."""

import numpy as np
import pytest

from topobench.geometry import se2
from topobench.localization import filter as pf
from topobench.localization.topomap import (
    appearance_loglik,
    cluster_places,
    place_models,
    select_representatives,
)


def _places(n_places=47, dim=512, seed=0):
    rng = np.random.default_rng(seed)
    n = n_places * 60
    centres = np.stack([rng.uniform(0, 40, n_places), rng.uniform(0, 20, n_places),
                        rng.uniform(-np.pi, np.pi, n_places)], 1)
    lab = np.repeat(np.arange(n_places), 60)
    poses = centres[lab] + rng.normal(0, [0.5, 0.5, 0.1], (n, 3))
    desc = rng.normal(size=(n, dim)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    return place_models(poses, desc, lab), poses, desc


def filter_step(x, w, places, u, q, x_g, rng, cell=0.25):
    """One full step without the FF3D call: propagation, place assignment, belief, candidate places, both
    likelihoods, fusion, weight update, dominant mode, N_eff and resampling."""
    x = pf.propagate(x, u, np.array([0.025, 0.01, 0.015]), rng)
    c = pf.assign_places(x, places)
    b = pf.place_belief(c, w, places.n_places)
    pf.candidate_places(b, 0.1)
    l_app = appearance_loglik(q, places)[c]
    w = pf.update_weights(w, pf.fuse_logliks(l_app, pf.metric_loglik(x, x_g, 0.2), 0.7))
    pf.dominant_mode(x, w, c, cell=cell)
    if pf.effective_sample_size(w) < 0.5 * len(w):
        idx = pf.multinomial_resample(w, rng)
        x, c, w = x[idx], c[idx], np.full(len(w), 1 / len(w))
    return x, w


@pytest.mark.parametrize("n_particles", [50, 100, 200, 500, 1000, 2000])
def test_filter_step(benchmark, n_particles):
    places, poses, desc = _places()
    rng = np.random.default_rng(0)
    x = poses[rng.choice(len(poses), n_particles)] + rng.normal(0, 0.1, (n_particles, 3))
    w = np.full(n_particles, 1 / n_particles)
    benchmark(filter_step, x, w, places, np.array([0.1, 0, 0.01]), desc[0], x[0], rng)


def test_reference_selection_500x512(benchmark):
    rng = np.random.default_rng(0)
    cand = rng.normal(size=(500, 512)).astype(np.float32)
    cand /= np.linalg.norm(cand, axis=1, keepdims=True)
    q = cand[0] + 0.1 * rng.normal(size=512).astype(np.float32)
    benchmark(pf.select_references, cand, q, 9, 0.10, 1.5)


def test_map_building_12482x512(benchmark):
    rng = np.random.default_rng(0)
    n_places, per = 47, 266
    centres = np.stack([rng.uniform(0, 40, n_places), rng.uniform(0, 20, n_places),
                        rng.uniform(-np.pi, np.pi, n_places)], 1)
    lab = np.repeat(np.arange(n_places), per)[:12482]
    poses = centres[lab] + rng.normal(0, [0.4, 0.4, 0.08], (len(lab), 3))
    desc = rng.normal(size=(len(lab), 512)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)

    def build():
        labels = cluster_places(poses, 50, 15)
        pm = place_models(poses, desc, labels)
        for j in range(pm.n_places):
            select_representatives(desc[labels == j], 0.075, 2)
        return pm

    benchmark.pedantic(build, rounds=1, iterations=1)


def test_weighted_mean_fixed_point(benchmark):
    rng = np.random.default_rng(0)
    p = rng.normal(size=(200, 3)) * 0.2
    benchmark(se2.weighted_mean, p, None)
