"""Latency on a real deployable map: the synthetic-indoor map of ``ours`` (16 elongated places, 79
representatives, 1280-d effnet-gem descriptors) and a recorded query stream (odometry, appearance
log-likelihoods, metric observations of the opencv-sfm run on ``night``, seed 0), from
``benchmarks/data/synthetic_indoor_filter.npz`` (``scripts/record_filter_fixture.py``).

Beside the synthetic-places benchmarks of ``test_bench_localization.py`` (47 round places): the filter step of
``fig:particle_count_tradeoff`` (DESIGN §5: ≤ 0.5 ms at N_p 200, ≤ 3 ms at 2000), its fusion + weight update,
and reference selection over the map's representatives. Each call processes the next recorded frame, so the
particle cloud stays a realistic one (it follows the recorded metric observations). Only public functions
that every revision has are called, so the latency gate can time the base revision with the same file.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from topobench.localization import filter as pf
from topobench.localization.topomap import PlaceModels, appearance_loglik

FIXTURE = Path(__file__).resolve().parent / "data" / "synthetic_indoor_filter.npz"


@pytest.fixture(scope="module")
def rec():
    if not FIXTURE.exists():
        pytest.skip(f"{FIXTURE} missing (scripts/record_filter_fixture.py writes it)")
    with np.load(FIXTURE, allow_pickle=False) as z:
        a = {k: z[k] for k in z.files}
    a["meta"] = json.loads(bytes(a["meta"]).decode())
    a["places"] = PlaceModels(a["mu_p"], a["cov_p"], a["mu_d"], a["sigma2_d"], a["counts"])
    return a


class Stream:
    """The recorded frames in a loop, with a particle set carried from one call to the next."""

    def __init__(self, rec, n_particles: int, seed: int = 0) -> None:
        self.r, self.n, self.t = rec, n_particles, 1
        self.rng = np.random.default_rng(seed)
        f = rec["meta"]["filter"]
        self.alpha, self.sigma_g, self.tau_cl = f["alpha"], f["sigma_g"], f["tau_cl"]
        self.resample = f["resample_fraction"]
        self.cell = f["mode_cell"] * float(rec["tolerance_r"])
        self.sigma = rec["motion_noise"] * np.sqrt(int(rec["query_stride"]))
        self.reset()

    def reset(self) -> None:
        e0 = self.r["estimates"][0]
        self.x = e0 + self.rng.normal(0, 1, (self.n, 3)) * self.sigma * 4.0
        self.w = np.full(self.n, 1.0 / self.n)
        self.t = 1

    def frame(self):
        t = self.t
        self.t += 1
        if self.t >= len(self.r["odometry"]):
            self.reset()
        x_g = self.r["x_g"][t]
        q = self.r["desc"][t % len(self.r["desc"])]
        return t, self.r["odometry"][t], (x_g if np.isfinite(x_g).all() else None), q

    def step(self) -> None:
        """``ours``' filter work for one frame without the FF3D call and reference selection: appearance,
        propagation, place assignment, belief and candidate places, both likelihoods, fusion, weights,
        dominant mode, N_eff, resampling."""
        _, u, x_g, q = self.frame()
        places = self.r["places"]
        app = appearance_loglik(q, places)
        x = pf.propagate(self.x, u, self.sigma, self.rng)
        c = pf.assign_places(x, places)
        pf.candidate_places(pf.place_belief(c, self.w, places.n_places), self.tau_cl)
        l_met = None if x_g is None else pf.metric_loglik(x, x_g, self.sigma_g)
        w = pf.update_weights(self.w, pf.fuse_logliks(app[c], l_met, self.alpha))
        pf.dominant_mode(x, w, c, cell=self.cell)
        if pf.effective_sample_size(w) < self.resample * self.n:
            idx = pf.multinomial_resample(w, self.rng)
            x, w = x[idx], np.full(self.n, 1.0 / self.n)
        self.x, self.w = x, w


@pytest.mark.parametrize("n_particles", [50, 100, 200, 500, 1000, 2000])
def test_realmap_filter_step(benchmark, rec, n_particles):
    s = Stream(rec, n_particles)
    for _ in range(5):
        s.step()   # compile / warm caches outside the timing
    benchmark(s.step)


@pytest.mark.parametrize("n_particles", [200, 2000])
def test_realmap_fusion(benchmark, rec, n_particles):
    """``eq:norm_liks`` + ``eq:fused_log_lik`` + the weight update on a recorded frame's particles."""
    s = Stream(rec, n_particles)
    for _ in range(30):
        s.step()
    places = rec["places"]
    c = pf.assign_places(s.x, places)
    t = next(i for i in range(30, len(rec["x_g"])) if np.isfinite(rec["x_g"][i]).all())
    l_app = rec["app"][t][c]
    x, w, x_g = s.x, s.w, rec["x_g"][t]

    def fuse():
        return pf.update_weights(w, pf.fuse_logliks(l_app, pf.metric_loglik(x, x_g, 0.2), 0.7))

    benchmark(fuse)


def _online_selector(rep_desc):
    """Reference selection as ``ours`` runs it online: on the map's rows normalised once and gathered, where
    this revision has that (``unit_rows``), else on the gathered float32 rows."""
    if hasattr(pf, "unit_rows"):
        unit = pf.unit_rows(rep_desc)
        buf = np.empty_like(unit)

        def select(cands, q, k, d_min, d_max):
            rows = np.take(unit, cands, axis=0, out=buf[:len(cands)], mode="clip")
            return pf.select_references(rows, q, k, d_min, d_max, unit=True)
    else:
        def select(cands, q, k, d_min, d_max):
            return pf.select_references(rep_desc[cands], q, k, d_min, d_max)
    return select


def test_realmap_reference_selection(benchmark, rec):
    """All 79 representatives as candidates (1280-d), a recorded query descriptor, Table 1's K, d_min, d_max."""
    r = rec["meta"]["references"]
    select = _online_selector(rec["rep_desc"])
    cands = np.argsort(rec["rep_place"], kind="stable")
    benchmark(select, cands, rec["desc"][3], r["k"], r["d_min"], r["d_max"])


def test_reference_selection_500x512_online(benchmark):
    """DESIGN §5's case (500 candidates × 512-d, K 9) the way ``ours`` runs it: candidates gathered from a
    1000-representative map, two candidate places of 250."""
    rng = np.random.default_rng(0)
    reps = rng.normal(size=(1000, 512)).astype(np.float32)
    reps /= np.linalg.norm(reps, axis=1, keepdims=True)
    cands = np.concatenate([np.arange(100, 350), np.arange(600, 850)])
    q = reps[cands[0]] + 0.1 * rng.normal(size=512).astype(np.float32)
    select = _online_selector(reps)
    benchmark(select, cands, q, 9, 0.10, 1.5)
