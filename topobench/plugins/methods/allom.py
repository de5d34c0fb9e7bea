"""Baseline ``allom``: Appearance-based Localization with Local Observation Models (Jaenal et al., RA-L 2022 /
IJRR 2023), reimplemented from ``reference/allom.md`` (the original code is GPL; none of it is copied).

Offline: K places from K-Means on ``[x, y, cos θ, sin θ]`` (seeds = nearest map samples), EM on the joint
pose–descriptor place model (block-diagonal: tangent-space pose Gaussian × 1-D Gaussian of the descriptor
distance), then per place a *local observation model*: hard assignment, PCA (≤ 128 dims), a full joint
Gaussian over [tangent pose; PCA descriptor] and its two conditionals. Online: a particle filter with hard
place assignment, VPR initialisation (0.8 ratio, pose regressed from appearance), odometry noise, the
observation likelihood of appearance given pose, ALLOM's output-window rule and N_eff resampling.

Number of places (``allom.n_places = 0``): the K in ``[places_min, places_max]`` with the lowest
Davies–Bouldin index of K-Means on the pose features — a documented rule, not a pick by eye (the authors
sweep K with the same index and read the curve).

Weighting (``allom.weighting``): ``fidelity`` (default) is ALLOM's shifted-log-likelihood rule — the
published baseline as its authors run it; ``exp`` is the principled ``w ∝ w·exp(ℓ)``.

Two presets (``reference/allom.md`` §1.3, §4, §6.2):

* ``allom`` (default) — the corrected baseline: the place means of the EM M-step and of the local models are
  iterated Karcher means (:func:`topobench.geometry.se2.weighted_mean` to convergence), and the conditional
  covariance of appearance given pose carries an extra ``REG = 1e-6`` on top of the authors' 1e-10.
* ``allom-original`` (``original=True``, ``n_places=10``) — the authors' code where it deviates from that: one
  SE(2) mean step (``μ₀ ⊕ exp(Σ wᵢ log(μ₀⁻¹ xᵢ))``, :func:`one_step_mean`) from the previous EM mean in the
  M-step and from the heaviest sample in the local models; ``1e-10 I`` alone on the conditional covariance;
  K = 10 places, the authors' value in all their examples; the output window's one step from the seed with
  the authors' circular heading mean (``allom`` takes that step too, with the arithmetic mean of the wrapped
  heading offsets; the two differ only to second order in the heading spread).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import logsumexp

from topobench.geometry import se2
from topobench.harness.specs import DeployableMap, Estimate, Method, MethodContext, QueryFrame
from topobench.localization import filter as pf
from topobench.localization.topomap import PlaceModels, load_npz, pose_loglik, save_npz

__all__ = ["Allom", "AllomMap", "em_places", "choose_n_places", "LocalModel", "fit_local_model", "one_step_mean",
           "REG", "AUTHORS_COND_REG"]

REG = 1e-6
#: the authors' only regulariser on the conditional covariance of appearance given pose (§4.4)
AUTHORS_COND_REG = 1e-10
#: iterations of an "iterated" SE(2) mean (converges in 3–5 on unimodal clusters, reference §6.2)
KARCHER_ITER = 20


def one_step_mean(poses: np.ndarray, weights: np.ndarray, init: np.ndarray) -> np.ndarray:
    """ALLOM's SE(2) mean (reference §6.2), not iterated: with ``(uᵢ, φᵢ) = log(μ₀⁻¹ xᵢ)`` and normalised
    weights, ``μ = μ₀ ⊕ exp(Σ wᵢ uᵢ, atan2(Σ wᵢ sin φᵢ, Σ wᵢ cos φᵢ))`` — the translation part the weighted
    arithmetic mean of the tangent u, the rotation part the weighted circular (chordal) mean, as the authors'
    ``Rotation.mean`` gives for planar rotations."""
    p = np.asarray(poses, np.float64).reshape(-1, 3)
    w = np.asarray(weights, np.float64).reshape(-1)
    if len(p) == 0 or w.sum() <= 0:
        raise ValueError("one_step_mean needs at least one pose of positive weight")
    w = w / w.sum()
    xi = se2.log(se2.between(np.asarray(init, np.float64), p))
    step = np.array([w @ xi[:, 0], w @ xi[:, 1], np.arctan2(w @ np.sin(xi[:, 2]), w @ np.cos(xi[:, 2]))])
    return se2.compose(np.asarray(init, np.float64), se2.exp(step))


def _mean(poses: np.ndarray, weights: np.ndarray, init: np.ndarray, one_step: bool) -> np.ndarray:
    return one_step_mean(poses, weights, init) if one_step else se2.weighted_mean(poses, weights, init=init,
                                                                                   max_iter=KARCHER_ITER)


def _features(poses: np.ndarray) -> np.ndarray:
    return np.stack([poses[:, 0], poses[:, 1], np.cos(poses[:, 2]), np.sin(poses[:, 2])], axis=1)


def choose_n_places(poses: np.ndarray, lo: int, hi: int, rng: np.random.Generator) -> int:
    """K in [lo, hi] minimising the Davies–Bouldin index of K-Means on ``[x, y, cos θ, sin θ]``."""
    from sklearn.cluster import KMeans
    from sklearn.metrics import davies_bouldin_score

    f = _features(poses)
    hi = min(hi, len(f) - 1)
    best, best_k = np.inf, max(1, min(lo, hi))
    for k in range(max(2, lo), hi + 1):
        labels = KMeans(k, n_init=4, random_state=int(rng.integers(2**31))).fit_predict(f)
        if len(np.unique(labels)) < 2:
            continue
        db = davies_bouldin_score(f, labels)
        if db < best:
            best, best_k = db, k
    return best_k


def _joint_loglik(poses, d2, places: PlaceModels) -> np.ndarray:
    """log p(x, d | C_j) (N, K): tangent pose Gaussian × 1-D Gaussian of the descriptor distance."""
    lp = pose_loglik(poses, places)
    s2 = places.sigma2_d[None]
    return lp - 0.5 * (np.log(2 * np.pi) + np.log(s2) + d2 / s2)


def _sq_dists(desc: np.ndarray, mu: np.ndarray) -> np.ndarray:
    d = desc.astype(np.float64)
    m = mu.astype(np.float64)
    return np.maximum((d**2).sum(1)[:, None] - 2 * d @ m.T + (m**2).sum(1)[None], 0.0)


def em_places(poses: np.ndarray, desc: np.ndarray, k: int, rng: np.random.Generator, *, max_iter: int = 100,
              tol: float = 10.0, one_step: bool = False) -> tuple[PlaceModels, np.ndarray, list[float]]:
    """K-Means initialisation + EM on the block-diagonal pose–descriptor model (``reference/allom.md`` §1–2).

    ``one_step``: the M-step's place mean is one SE(2) step from the previous mean (the authors' code, §1.3)
    instead of the iterated Karcher mean.

    Returns the places, their priors and the log-likelihood trace (one value per E-step).
    """
    from sklearn.cluster import KMeans

    f = _features(poses)
    km = KMeans(k, n_init=10, tol=1e-5, max_iter=1000, algorithm="lloyd", random_state=int(rng.integers(2**31)))
    labels = km.fit_predict(f)
    cent = km.cluster_centers_
    cpose = np.stack([cent[:, 0], cent[:, 1], np.arctan2(cent[:, 3], cent[:, 2])], axis=1)
    seeds = np.array([int(np.argmin(se2.distance(poses, c))) for c in cpose])
    mu_p = poses[seeds].copy()
    mu_d = desc[seeds].astype(np.float64)
    cov = np.zeros((k, 3, 3))
    s2 = np.zeros(k)
    for j in range(k):
        m = labels == j
        xi = se2.log(se2.between(mu_p[j], poses[m]))
        cov[j] = (np.cov(xi.T) if m.sum() > 1 else np.eye(3) * 1e-2) + REG * np.eye(3)
        s2[j] = ((desc[m] - mu_d[j]) ** 2).sum(1).mean() + REG
    pri = np.full(k, 1.0 / k)
    n2 = (desc.astype(np.float64) ** 2).sum(1)
    trace: list[float] = []
    for _ in range(max_iter):
        places = PlaceModels(mu_p, cov, mu_d.astype(np.float32), s2, np.zeros(k, np.int64))
        ll = _joint_loglik(poses, _sq_dists(desc, mu_d), places) + np.log(pri)[None]
        tot = logsumexp(ll, axis=1)
        trace.append(float(tot.sum()))
        if len(trace) > 3 and all(abs(trace[-i] - trace[-i - 1]) < tol for i in range(1, 4)):
            break
        gamma = np.exp(ll - tot[:, None])
        nk = gamma.sum(0)
        alive = nk > 1e-8
        W = gamma[:, alive] / nk[alive]                      # responsibilities normalised per cluster
        mu_d[alive] = W.T @ desc                              # Σ_i w_i d_i
        s2[alive] = W.T @ n2 - (mu_d[alive] ** 2).sum(1) + REG  # Σ_i w_i ‖d_i − μ‖² (= E‖d‖² − ‖μ‖²)
        for j, col in zip(np.flatnonzero(alive), W.T, strict=True):
            mu_p[j] = _mean(poses, col, mu_p[j], one_step)
            cov[j] = se2.tangent_covariance(poses, col, mu_p[j]) + REG * np.eye(3)
        pri = np.maximum(nk / len(poses), 1e-300)
    keep = (np.trace(cov, axis1=1, axis2=2) > 1e-5) & (pri > 1e-6)
    places = PlaceModels(mu_p[keep], cov[keep], mu_d[keep].astype(np.float32), s2[keep], np.zeros(keep.sum(), np.int64))
    return places, pri[keep] / pri[keep].sum(), trace


class LocalModel:
    """Per-place joint linear-Gaussian model over [ξ (3); z (k)] in the place's PCA space (§4)."""

    def __init__(self, mu: np.ndarray, pca_mean: np.ndarray, pca_comp: np.ndarray, mu_z: np.ndarray,
                 cov: np.ndarray, cond_reg: float = AUTHORS_COND_REG + REG) -> None:
        """``cond_reg``: the ridge on the conditional covariance of z given x (after the ×1.5/×0.5 inflation);
        the corrected default is the authors' 1e-10 plus ``REG``, ``allom-original`` the authors' 1e-10."""
        self.mu, self.pca_mean, self.pca_comp, self.mu_z, self.cov = mu, pca_mean, pca_comp, mu_z, cov
        self.cond_reg = float(cond_reg)
        k = len(mu_z)
        spp, spz, szz = cov[:3, :3], cov[:3, 3:], cov[3:, 3:]
        spp_r = spp + REG * np.eye(3)
        self.cov_pp = spp_r
        self.A = spz.T @ np.linalg.inv(spp_r)                                    # z | x: mean μ_z + A ξ
        c = szz - self.A @ spz
        infl = np.eye(k) + 0.5 * np.ones((k, k))                                  # ×1.5 diagonal, ×0.5 off
        if self.cond_reg == AUTHORS_COND_REG + REG:   # the corrected default, summed as it always was
            self.cov_z_given_x = 0.5 * ((c * infl) + (c * infl).T) + AUTHORS_COND_REG * np.eye(k) + REG * np.eye(k)
        else:
            self.cov_z_given_x = 0.5 * ((c * infl) + (c * infl).T) + self.cond_reg * np.eye(k)
        self.L = np.linalg.cholesky(self.cov_z_given_x)
        self.L_inv = np.linalg.inv(self.L)
        self.log_norm_z = -0.5 * (k * np.log(2 * np.pi)) - np.log(np.diag(self.L)).sum()
        szz_r = szz + REG * np.eye(k)
        self.G = spz @ np.linalg.inv(szz_r)                                       # x | z: ξ = G (z − μ_z)
        self.cov_x_given_z = spp - self.G @ spz.T

    def project(self, d: np.ndarray) -> np.ndarray:
        return (np.asarray(d, np.float64) - self.pca_mean) @ self.pca_comp.T

    def pose_given_appearance(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean ``μ̃ ⊕ exp(Σ_pz Σ_zz⁻¹ (z − μ_z))`` and covariance ``Σ_pp − Σ_pz Σ_zz⁻¹ Σ_zp``."""
        xi = self.G @ (self.project(d) - self.mu_z)
        return se2.compose(self.mu, se2.exp(xi)), self.cov_x_given_z

    def arrays(self, j: int) -> dict[str, np.ndarray]:
        return {f"l{j}_mu": self.mu, f"l{j}_pca_mean": self.pca_mean.astype(np.float32),
                f"l{j}_pca_comp": self.pca_comp.astype(np.float32), f"l{j}_mu_z": self.mu_z, f"l{j}_cov": self.cov}


def fit_local_model(poses: np.ndarray, desc: np.ndarray, weights: np.ndarray, max_dim: int = 128, *,
                    one_step: bool = False, cond_reg: float = AUTHORS_COND_REG + REG) -> LocalModel:
    """Local observation model of one place from its hard-assigned samples (§4). ``one_step``: the place mean
    is one SE(2) step from the heaviest sample (the authors' code) instead of the iterated mean."""
    n = len(poses)
    k = int(2 ** min(int(np.log2(max_dim)), int(np.floor(np.log2(max(n - 1, 1))))))
    k = max(1, min(k, n - 1 if n > 1 else 1))
    d = desc.astype(np.float64)
    mean = d.mean(0)
    _, _, vt = np.linalg.svd(d - mean, full_matrices=False)
    comp = vt[:k]
    z = (d - mean) @ comp.T
    w = weights / weights.sum()
    mu = _mean(poses, w, poses[int(np.argmax(w))], one_step)
    mu_z = w @ z
    e = np.concatenate([se2.log(se2.between(mu, poses)), z - mu_z], axis=1)
    cov = (e * w[:, None]).T @ e
    return LocalModel(mu, mean, comp, mu_z, cov, cond_reg)


class AllomMap(DeployableMap):
    """The serialised probabilistic map only (no images): EM places + local observation models."""

    def __init__(self, places: PlaceModels, priors: np.ndarray, local: list[LocalModel], meta: dict[str, Any]):
        self.places, self.priors, self.local, self.meta = places, priors, local, meta
        self.metric = PlaceModels(np.array([m.mu for m in local]), np.array([m.cov_pp for m in local]),
                                  places.mu_d, places.sigma2_d, places.counts)
        # every place's PCA projection stacked: one matrix-vector product projects a query into all of them
        self._comp = np.concatenate([m.pca_comp for m in local]).astype(np.float32)
        self._shift = np.concatenate([m.pca_comp @ m.pca_mean for m in local])
        self._split = np.cumsum([len(m.mu_z) for m in local])[:-1]

    def project_all(self, d: np.ndarray) -> list[np.ndarray]:
        """The query in each place's PCA space."""
        z = (self._comp @ np.asarray(d, np.float32)).astype(np.float64) - self._shift
        return np.split(z, self._split)

    def save(self, directory: Path) -> None:
        arrays: dict[str, Any] = {**self.places.arrays(), "priors": self.priors}
        arrays["mu_d"] = arrays["mu_d"].astype(np.float32)
        for j, m in enumerate(self.local):
            arrays.update(m.arrays(j))
        save_npz(Path(directory) / "allom.npz", arrays)
        (Path(directory) / "meta.json").write_text(json.dumps({**self.meta, "n_places": self.places.n_places}))

    @classmethod
    def load(cls, directory: Path) -> "AllomMap":
        a = load_npz(Path(directory) / "allom.npz")
        meta = json.loads((Path(directory) / "meta.json").read_text())
        places = PlaceModels(a["mu_p"], a["cov_p"], a["mu_d"], a["sigma2_d"], a["counts"])
        reg = float(meta.get("cond_reg", AUTHORS_COND_REG + REG))
        local = [LocalModel(a[f"l{j}_mu"], a[f"l{j}_pca_mean"].astype(np.float64),
                            a[f"l{j}_pca_comp"].astype(np.float64), a[f"l{j}_mu_z"], a[f"l{j}_cov"], reg)
                 for j in range(meta["n_places"])]
        return cls(places, a["priors"], local, meta)


def _univariate_vpr(q: np.ndarray, places: PlaceModels) -> np.ndarray:
    d2 = ((places.mu_d.astype(np.float64) - np.asarray(q, np.float64)) ** 2).sum(1)
    return -0.5 * (np.log(2 * np.pi) + np.log(places.sigma2_d) + d2 / places.sigma2_d)


class Allom(Method):
    name = "allom"
    uses_ff3d = False
    stochastic = True
    cost_hint = 0.1   # no FF3D: a few seconds per run
    keeps_images = False
    map_type = AllomMap
    config_sections = ("allom",)
    #: ``original``: the authors' one-step means and 1e-10 ridge; ``n_places``: fixes K over ``allom.n_places``
    default_conf: dict[str, Any] = {"original": False, "n_places": None}

    def __init__(self, original: bool = False, n_places: int | None = None) -> None:
        self.original = bool(original)
        self.n_places = None if n_places is None else int(n_places)

    def build_map(self, map_sequences, map_descriptors, context: MethodContext) -> AllomMap:
        ac = context.config["allom"]
        poses = np.array([f.pose for s in map_sequences for f in s.frames])
        desc = np.asarray(map_descriptors, np.float32)
        if len(poses) < 2:
            raise ValueError(f"allom needs at least 2 map frames to build places; the map has {len(poses)}")
        rng = context.rng
        k = self.n_places or int(ac["n_places"]) or choose_n_places(poses, ac["places_min"], ac["places_max"], rng)
        k = max(1, min(k, len(poses)))
        one = self.original
        reg = AUTHORS_COND_REG if one else AUTHORS_COND_REG + REG
        places, priors, trace = em_places(poses, desc, k, rng, max_iter=ac["em_max_iter"], tol=ac["em_tol"],
                                          one_step=one)
        # hard assignment by the joint likelihood (no priors), weights = that likelihood
        ll = _joint_loglik(poses, _sq_dists(desc, places.mu_d), places)
        lab = np.argmax(ll, axis=1)
        best = ll[np.arange(len(lab)), lab]
        keep = [j for j in range(places.n_places) if (lab == j).sum() >= 2]
        places = PlaceModels(places.mu_p[keep], places.cov_p[keep], places.mu_d[keep], places.sigma2_d[keep],
                             np.array([(lab == j).sum() for j in keep]))
        priors = priors[keep] / priors[keep].sum()
        local = []
        for j in keep:
            m = lab == j
            w = np.exp(best[m] - best[m].max())
            local.append(fit_local_model(poses[m], desc[m], w, ac["pca_max_dim"], one_step=one, cond_reg=reg))
        meta: dict[str, Any] = {"n_places_requested": k, "em_iterations": len(trace),
                                "em_loglik": trace[-1] if trace else None}
        if one:
            meta.update(original=True, cond_reg=reg)
        return AllomMap(places, priors, local, meta)

    def localize(self, deployable_map: DeployableMap, query_stream: Iterable[QueryFrame],
                 context: MethodContext) -> Iterator[Estimate]:
        m: AllomMap = deployable_map  # type: ignore[assignment]
        ac = context.config["allom"]
        n_p = int(ac["n_particles"])
        rng = context.rng
        sigma = np.asarray(context.dataset.motion_noise, float) * np.sqrt(context.dataset.query_stride)
        x = w = None
        est = None
        M = m.places.n_places
        for t, q in enumerate(query_stream):
            diag: dict[str, Any] = {}
            with context.timer("filter"):
                z = m.project_all(q.descriptor)                           # the query in each place's PCA space
                if t == 0:
                    s = _univariate_vpr(q.descriptor, m.places)
                    feas = np.flatnonzero(s >= np.log(0.8) + s.max())
                    p = np.exp(s[feas] - s[feas].max())
                    counts = pf.allocate_counts(p / p.sum(), n_p)
                    parts, regs = [], []
                    for j, cnt in zip(feas, counts, strict=True):
                        if cnt == 0:
                            continue
                        mu, S = m.local[j].pose_given_appearance(q.descriptor)
                        S = 0.5 * (S + S.T) + 1e-5 * np.eye(3)
                        S = S + np.eye(3) * max(0.0, -np.linalg.eigvalsh(S).min() + 1e-9)
                        xi = rng.multivariate_normal(np.zeros(3), S, size=cnt)
                        parts.append(se2.compose(mu, se2.exp(xi)))
                        regs += [j] * cnt
                    x = np.concatenate(parts)
                    w = np.full(n_p, 1.0 / n_p)
                    diag["vpr_places"] = feas.tolist()
                else:
                    x = se2.compose(x, se2.compose(q.odometry, se2.exp(rng.standard_normal(x.shape) * sigma)))
                r = np.argmax(pose_loglik(x, m.metric), axis=1)               # hard place re-assignment
                # log N(z_r; μ_z + A ξ, C) for every particle, vectorised through per-place quadratic forms
                xi = se2.log(se2.between(m.metric.mu_p[r], x))
                ell = np.empty(len(x))
                for j in np.unique(r):
                    sel = r == j
                    lm = m.local[j]
                    res = (z[j] - lm.mu_z)[None, :] - xi[sel] @ lm.A.T
                    y = lm.L_inv @ res.T
                    ell[sel] = lm.log_norm_z - 0.5 * (y * y).sum(0)
                if t > 0:
                    if ac["weighting"] == "fidelity":
                        lw = ell.copy()
                        if (lw < 0).any():
                            mn = lw.min()
                            lw = lw - mn + abs(mn) / 100.0
                        w = w * lw
                        w = w / w.sum() if w.sum() > 0 else np.full(n_p, 1.0 / n_p)
                    else:
                        w = pf.update_weights(w, ell)
                est = self._output(x, w, est, ac["window"], one_step_mean if self.original else None)
                place = int(np.argmax(np.bincount(r, weights=w, minlength=M)))
                n_eff = pf.effective_sample_size(w)
                resampled = n_eff < 0.5 * n_p
                if resampled:
                    idx = pf.multinomial_resample(w, rng)
                    x, w = x[idx], np.full(n_p, 1.0 / n_p)
            diag.update(place=place, n_eff=round(n_eff, 2), resampled=bool(resampled))
            yield Estimate(q.index, est.copy(), diag)

    @staticmethod
    def _output(x: np.ndarray, w: np.ndarray, prev: np.ndarray | None, window: float,
                mean: Any = None) -> np.ndarray:
        """ALLOM's window rule: the window of radius ``window`` (metres + radians) around the previous estimate;
        if it holds < ½ of the weight, the heaviest of the windows around the heaviest particles (stopping at
        the first that holds ≥ ½). Output: one weighted SE(2) mean step from the seed — ``mean`` (the authors'
        :func:`one_step_mean`, circular heading mean) for ``allom-original``; ``allom`` keeps its Gauss–Newton
        step (arithmetic mean of the wrapped heading offsets)."""
        seed = x[int(np.argmax(w))] if prev is None else prev
        inside = se2.distance(x, seed) < window
        if w[inside].sum() < 0.5:
            top = np.argsort(-w, kind="stable")[:32]
            masks = se2.distance(x[None, :, :], x[top][:, None, :]) < window     # (32, N)
            mass = masks.astype(float) @ w
            enough = np.flatnonzero(mass >= 0.5)
            pick = enough[0] if len(enough) else int(np.argmax(mass))
            if mass[pick] > w[inside].sum():
                seed, inside = x[top[pick]], masks[pick]
        if mean is not None:
            return mean(x[inside], w[inside], seed)
        return se2.weighted_mean(x[inside], w[inside], init=seed, max_iter=1)
