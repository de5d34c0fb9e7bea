"""The online topometric particle filter of the paper (``sec:description:localization``).

Every step is vectorised over particles (numpy): no Python loop over particles or places.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from topobench.geometry import se2
from topobench.localization import kernels
from topobench.localization.retrieval import unit_rows
from topobench.localization.topomap import PlaceModels

__all__ = ["propagate", "assign_places", "place_belief", "candidate_places", "select_references", "unit_rows",
           "vpr_candidates", "metric_loglik", "fuse_logliks", "update_weights", "effective_sample_size",
           "multinomial_resample", "dominant_mode", "allocate_counts", "sample_around"]


def propagate(x: NDArray[np.float64], u: NDArray[np.float64], sigma: NDArray[np.float64],
              rng: np.random.Generator) -> NDArray[np.float64]:
    """``x_t = x_{t−1} ⊕ u_t ⊕ exp(η)``, ``η ~ N(0, Q)``, ``Q = diag(σ²)`` (``eq:particle_prediction``)."""
    eta = rng.standard_normal(x.shape) * np.asarray(sigma)
    if kernels.numba_enabled():
        return kernels.propagate_compiled(x, u, eta)   # the same numbers, fewer array passes
    return se2.compose(se2.compose(x, u), se2.exp(eta))


def assign_places(x: NDArray[np.float64], places: PlaceModels) -> NDArray[np.int64]:
    """``c = argmax_j P(x | C_j)`` for every particle (``eq:particle_cluster_assignment``).

    The compiled kernel (numba, when installed) evaluates the same expression as
    :func:`~topobench.localization.topomap.pose_loglik` and skips only places an exact bound rules out; the
    numpy path takes the argmax of the full matrix. Both give the same assignment
    (:mod:`topobench.localization.kernels`)."""
    return kernels.assign_places(x, places)


def place_belief(c: NDArray[np.int64], w_prev: NDArray[np.float64], n_places: int) -> NDArray[np.float64]:
    """``b_t(j) = Σ_{n: c_n = j} w_{t−1}^n`` (``eq:cluster_belief``)."""
    return np.bincount(c, weights=w_prev, minlength=n_places)


def candidate_places(belief: NDArray[np.float64], tau_cl: float) -> NDArray[np.int64]:
    """``J_t = {j : b_t(j) ≥ τ_cl b_t(j*)}`` (``eq:selected_clusters``), ordered by decreasing belief."""
    keep = np.nonzero(belief >= tau_cl * belief.max())[0]
    return keep[np.argsort(-belief[keep], kind="stable")]


def vpr_candidates(app_loglik: NDArray[np.float64], tau_vpr: float) -> NDArray[np.int64]:
    """``J_0 = {j : s_j ≥ τ_vpr s_{j*}}`` with ``s_j = P(d_0 | C_j)`` (``eq:init_vpr_regions``), in log space."""
    keep = np.nonzero(app_loglik >= np.log(tau_vpr) + app_loglik.max())[0]
    return keep[np.argsort(-app_loglik[keep], kind="stable")]


def select_references(cand_desc: NDArray[np.floating], q: NDArray[np.float32], k: int = 9,
                      d_min: float = 0.10, d_max: float = 0.50, *, unit: bool = False) -> list[int]:
    """Cluster-conditioned reference selection (``alg:reference_selection``).

    The candidate most similar to the query first; then, while fewer than ``k``, the unselected candidate with
    the smallest ``δ_i = min_r d_cos(d_i, d_r)`` among those with ``d_min ≤ δ_i ≤ d_max``. Indices into
    ``cand_desc``. ``unit=True``: the rows are already :func:`unit_rows` (a map normalises its representatives
    once; the selection is the same).
    """
    if len(cand_desc) == 0:
        return []
    c = cand_desc if unit else unit_rows(cand_desc)
    qq = np.asarray(q, np.float64)
    qq = qq / (np.linalg.norm(qq) + 1e-12)
    first = int(np.argmax(c @ qq))
    sel = [first]
    if k <= 1:
        return sel
    if len(c) <= _FEW_CANDIDATES:
        return _select_few(c, first, k, d_min, d_max)
    delta = 1.0 - c @ c[first]
    taken = np.zeros(len(c), bool)
    taken[first] = True
    while True:
        valid = (~taken) & (delta >= d_min) & (delta <= d_max)
        if not valid.any():
            break
        i = int(np.flatnonzero(valid)[np.argmin(delta[valid])])
        sel.append(i)
        if len(sel) >= k:  # the k-th reference: no δ update is needed after it
            break
        taken[i] = True
        delta = np.minimum(delta, 1.0 - c @ c[i])
    return sel


#: up to this many candidates (ours' usual case: one or two places' representatives) the selection's bookkeeping
#: runs on Python floats, fewer calls than numpy's per-iteration array passes (measured crossover ≈ 100)
_FEW_CANDIDATES = 64


def _select_few(c: NDArray[np.float64], first: int, k: int, d_min: float, d_max: float) -> list[int]:
    """The loop of :func:`select_references` on lists: the same matrix-vector products (numpy's), ``1 − ·``,
    band test, first minimum and ``np.minimum``'s NaN-propagating ``a if a ≤ b or a ≠ a else b``; hence the
    same selection."""
    delta = (1.0 - c @ c[first]).tolist()
    n = len(delta)
    taken = [False] * n
    taken[first] = True
    sel = [first]
    while True:
        best, i = 0.0, -1
        for j in range(n):
            dj = delta[j]
            if not taken[j] and d_min <= dj <= d_max and (i < 0 or dj < best):
                best, i = dj, j
        if i < 0:
            break
        sel.append(i)
        if len(sel) >= k:
            break
        taken[i] = True
        delta = [a if a <= b or a != a else b for a, b in zip(delta, (1.0 - c @ c[i]).tolist(), strict=True)]
    return sel


def metric_loglik(x: NDArray[np.float64], x_g: NDArray[np.float64], sigma_g: float) -> NDArray[np.float64]:
    """``log ℓ_met = −d_SE(2)(x̂^g, x)² / (2σ_g²)`` (``eq:met_lik``)."""
    return -se2.distance(x, x_g) ** 2 / (2.0 * sigma_g**2)


def _znorm(lam: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(λ − mean λ) / std λ``, 0 where the spread is ~0. Spelled out as numpy's own ``mean`` and ``std``
    compute them (pairwise ``add.reduce``, then ``/ n``; the deviations reused), in one pass fewer."""
    lam = np.asarray(lam, np.float64)
    n = lam.size
    d = lam - np.add.reduce(lam, axis=None) / n
    sd = np.sqrt(np.add.reduce(d * d, axis=None) / n)
    if not np.isfinite(sd) or sd < 1e-12:
        return np.zeros_like(lam)
    return d / sd


def fuse_logliks(l_app: NDArray[np.float64], l_met: NDArray[np.float64] | None, alpha: float) -> NDArray[np.float64]:
    """``λ_fuse = (1 − α) λ̃_app + α λ̃_met`` with per-term z-normalisation over the particles
    (``eq:norm_liks``, ``eq:fused_log_lik``).

    Without a metric observation (FF3D failure, fewer than two references, degenerate alignment) λ_met is the
    uninformative constant term, which z-normalises to 0, so ``λ = (1 − α) λ̃_app`` (DESIGN §6) — never
    ``λ̃_app`` at full weight. Under the z-normalisation σ_g of ``eq:met_lik`` cancels exactly (λ_met is
    an affine function of ``−d²`` with slope ``1/(2σ_g²)``).
    """
    a = (1.0 - alpha) * _znorm(l_app)
    if l_met is None:
        return a
    return a + alpha * _znorm(l_met)


def update_weights(w: NDArray[np.float64], lam: NDArray[np.float64]) -> NDArray[np.float64]:
    """``w̃ = w exp(λ)``, normalised (``eq:weight_update``, ``eq:weight_normalization``), in log space."""
    lw = np.log(np.maximum(w, 1e-300)) + lam
    lw -= lw.max()
    out = np.exp(lw)
    return out / out.sum()


def effective_sample_size(w: NDArray[np.float64]) -> float:
    """``N_eff = 1 / Σ w²`` (``eq:effective_sample_size``)."""
    return float(1.0 / np.sum(w * w))


def multinomial_resample(w: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.int64]:
    """Indices of N independent draws from the weights (inverse CDF)."""
    cdf = np.cumsum(w)
    cdf[-1] = 1.0
    return np.searchsorted(cdf, rng.random(len(w)), side="right")


def allocate_counts(pi: NDArray[np.float64], total: int) -> NDArray[np.int64]:
    """``N_a ≈ π_a · total`` summing exactly to ``total`` (largest remainder)."""
    raw = np.asarray(pi, float) * total
    counts = np.floor(raw).astype(np.int64)
    rest = total - counts.sum()
    if rest > 0:
        counts[np.argsort(-(raw - counts), kind="stable")[:rest]] += 1
    return counts


def sample_around(centers: NDArray[np.float64], counts: NDArray[np.int64], sigma: NDArray[np.float64],
                  rng: np.random.Generator) -> NDArray[np.float64]:
    """``counts[a]`` particles ``p_a ⊕ exp(ξ)``, ``ξ ~ N(0, diag(σ²))`` around each centre."""
    rep = np.repeat(np.asarray(centers, float).reshape(-1, 3), counts, axis=0)
    return se2.compose(rep, se2.exp(rng.standard_normal(rep.shape) * np.asarray(sigma)))


_OFF = np.array([(dx, dy, dt) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dt in (-1, 0, 1)
                 if (dx, dy, dt) > (0, 0, 0)], dtype=np.int64)


def dominant_mode(x: NDArray[np.float64], w: NDArray[np.float64], c: NDArray[np.int64], *,
                  cell: float, cell_yaw: float = np.radians(30.0), scope: str = "place"
                  ) -> tuple[NDArray[np.float64], int, NDArray[np.bool_]]:
    """Pose from the dominant mode (``sec:description:particle_resampling``, DESIGN §6).

    ``scope="place"`` (DESIGN's reading): the place with the largest total weight; among its particles, the
    heaviest connected group of occupied cells of a coarse (x, y, θ) grid (26-neighbourhood, θ wraps;
    O(N log N), no pairwise pass); the weighted SE(2) mean of that group. ``scope="global"``: the heaviest
    connected group over all particles, whatever their place. Returns ``(pose, heaviest place, member mask)``.
    """

    place = int(np.argmax(np.bincount(c, weights=w)))
    idx = np.flatnonzero(c == place) if scope == "place" else np.arange(len(x))
    xs = x[idx]
    nth = max(1, int(round(2 * np.pi / cell_yaw)))
    members = idx[kernels.mode_members(xs, w[idx], cell, nth, _OFF)] if len(idx) else idx
    mask = np.zeros(len(x), bool)
    mask[members] = True
    wm = w[members]
    mean = kernels.weighted_mean_compiled if kernels.numba_enabled() else se2.weighted_mean
    pose = mean(x[members], wm if wm.sum() > 0 else None, max_iter=5, tol=1e-10)
    return pose, place, mask
