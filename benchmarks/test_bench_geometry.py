"""Latency of geometry and metrics primitives (DESIGN §5: robust Sim(2) with 10 correspondences ≤ 0.3 ms)."""

import numpy as np

from topobench.geometry import Sim2, se2, sim2
from topobench.metrics import auc


def _corr(n=10, seed=0):
    rng = np.random.default_rng(seed)
    t = Sim2(1.7, 0.4, np.array([3.0, -2.0]))
    src = rng.normal(size=(n, 2)) * 3
    dst = t.apply(src)
    dst[:3] += 5.0
    return src, dst


def test_lmeds_10(benchmark):
    src, dst = _corr()
    benchmark(sim2.lmeds, src, dst)


def test_umeyama_10(benchmark):
    src, dst = _corr()
    benchmark(sim2.umeyama, src, dst)


def test_compose_2000(benchmark):
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2000, 3)), rng.normal(size=(2000, 3))
    benchmark(se2.compose, a, b)


def test_weighted_mean_200(benchmark):
    rng = np.random.default_rng(0)
    p = rng.normal(size=(200, 3)) * 0.3
    w = rng.random(200)
    benchmark(se2.weighted_mean, p, w)


def test_auc_10000(benchmark):
    rng = np.random.default_rng(0)
    benchmark(auc, rng.random(10000), rng.random(10000) * 5, 0.5, 5.0)
