"""Sim(2) similarity transforms: closed-form Umeyama fit, a robust LMedS estimator and :func:`robust_fit`, the
alignment's rule for every n ≥ 2 (LMedS where its median is informative, a prior-gated least-squares fit below;
DESIGN §6)."""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from topobench.geometry.se2 import wrap

__all__ = ["Sim2", "DegenerateAlignment", "umeyama", "lmeds", "robust_scale", "robust_fit", "gated_least_squares",
           "LMEDS_MIN_N", "order_statistic"]


class DegenerateAlignment(ValueError):
    """The correspondences do not determine a similarity transform (too few, or coincident points)."""


@dataclass(frozen=True)
class Sim2:
    """``p ↦ s R(φ) p + t``; ``rotation`` is the angle φ in radians."""

    scale: float
    rotation: float
    translation: NDArray[np.float64]

    @classmethod
    def identity(cls) -> "Sim2":
        return cls(1.0, 0.0, np.zeros(2))

    @property
    def matrix(self) -> NDArray[np.float64]:
        """Homogeneous 3×3 matrix."""
        c, s = np.cos(self.rotation), np.sin(self.rotation)
        m = np.eye(3)
        m[:2, :2] = self.scale * np.array([[c, -s], [s, c]])
        m[:2, 2] = self.translation
        return m

    def apply(self, points: ArrayLike) -> NDArray[np.float64]:
        """Transform points of shape ``(..., 2)``."""
        p = np.asarray(points, dtype=np.float64)
        c, s = np.cos(self.rotation), np.sin(self.rotation)
        x = self.scale * (c * p[..., 0] - s * p[..., 1]) + self.translation[0]
        y = self.scale * (s * p[..., 0] + c * p[..., 1]) + self.translation[1]
        return np.stack([x, y], axis=-1)

    def apply_pose(self, poses: ArrayLike) -> NDArray[np.float64]:
        """Transform SE(2) poses ``(..., 3)``: positions by the similarity, headings rotated by φ."""
        p = np.asarray(poses, dtype=np.float64)
        xy = self.apply(p[..., :2])
        return np.concatenate([xy, wrap(p[..., 2:3] + self.rotation)], axis=-1)


def _check(src: ArrayLike, dst: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    s = np.asarray(src, dtype=np.float64)
    d = np.asarray(dst, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != 2 or s.shape != d.shape:
        raise ValueError(f"expected two (n, 2) point arrays of equal shape, got {s.shape} and {d.shape}")
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(d))):
        raise DegenerateAlignment("correspondences contain NaN or infinite coordinates")
    if s.shape[0] < 2:
        raise DegenerateAlignment(f"a Sim(2) fit needs at least 2 correspondences, got {s.shape[0]}")
    return s, d


def umeyama(src: ArrayLike, dst: ArrayLike) -> Sim2:
    """Least-squares similarity mapping ``src → dst`` (Umeyama 1991), reflection-free, closed form."""
    return _umeyama(*_check(src, dst))


def _umeyama(s: NDArray[np.float64], d: NDArray[np.float64]) -> Sim2:
    """:func:`umeyama` of checked points. With ``S = diag(1, sign(det U · det Vᵀ))``: ``R = U S Vᵀ``,
    ``scale = tr(Σ S) / σ²_s``. ``U S`` is ``U`` with its second column times ±1 and ``tr(Σ S) = σ₁ ± σ₂``: the
    same numbers as the matrix products, without building them; the sign of the determinants of the orthogonal
    ``U``, ``Vᵀ`` (±1) is their 2×2 expansion's."""
    n = s.shape[0]
    mu_s, mu_d = np.add.reduce(s, axis=0) / n, np.add.reduce(d, axis=0) / n   # = .mean(axis=0): numpy's _mean
    sc, dc = s - mu_s, d - mu_d
    var_s = float((sc**2).sum() / n)
    if var_s < 1e-18:
        raise DegenerateAlignment("source points coincide: scale and rotation are undetermined")
    cov = dc.T @ sc / n
    u, sing, vt = np.linalg.svd(cov)
    det_u = u[0, 0] * u[1, 1] - u[0, 1] * u[1, 0]
    det_vt = vt[0, 0] * vt[1, 1] - vt[0, 1] * vt[1, 0]
    flip = -1.0 if det_u * det_vt < 0 else 1.0
    rot = (u * np.array([1.0, flip])) @ vt
    scale = float((sing[0] + sing[1] * flip) / var_s)
    t = mu_d - scale * rot @ mu_s
    return Sim2(scale, float(np.arctan2(rot[1, 0], rot[0, 0])), t)


_CHI2_2_MEDIAN = 2.0 * np.log(2.0)
_PAIRS: dict[int, tuple[NDArray[np.int64], NDArray[np.int64]]] = {}


def _row_median(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """``np.median(a, axis=1)`` as numpy computes it (the middle order statistic, or the mean ``(a + b) / 2``
    of the two middle ones), from one ``partition`` without ``median``'s generic overhead; rows with a NaN go
    to ``np.median`` itself."""
    n = a.shape[1]
    h = n // 2
    if np.isnan(a).any():
        return np.median(a, axis=1)
    if n % 2:
        return np.partition(a, h, axis=1)[:, h]
    p = np.partition(a, (h - 1, h), axis=1)
    return (p[:, h - 1] + p[:, h]) / 2.0


def _all_pairs(n: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The first and second indices of every pair ``(i < j)`` of ``n`` points in ``combinations`` order, as two
    contiguous arrays (memoised, read-only)."""
    pairs = _PAIRS.get(n)
    if pairs is None:
        both = np.array(list(combinations(range(n), 2)))
        pairs = _PAIRS[n] = (np.ascontiguousarray(both[:, 0]), np.ascontiguousarray(both[:, 1]))
        for a in pairs:
            a.flags.writeable = False
    return pairs


def robust_scale(median_sq: float, n: int) -> float:
    """LMedS scale of 2-D residuals: ``σ̂ = (1 + 5/(n − 2)) · √(median ‖r‖² / (2 ln 2))``.

    ``‖r‖²/σ² ~ χ²₂`` for isotropic Gaussian 2-D residuals, whose median is ``2 ln 2``; ``1 + 5/(n − 2)`` is
    Rousseeuw & Leroy's small-sample correction (p = 2 parameters of a minimal subset).
    """
    return float((1.0 + 5.0 / max(n - 2, 1)) * np.sqrt(median_sq / _CHI2_2_MEDIAN))


def lmeds(
    src: ArrayLike,
    dst: ArrayLike,
    *,
    max_subsets: int = 200,
    inlier_sigmas: float = 2.5,
    rng: np.random.Generator | None = None,
) -> tuple[Sim2, NDArray[np.bool_]]:
    """Least Median of Squares over 2-point minimal Sim(2) fits, then an Umeyama refit on the inliers.

    All pairs are tried when there are at most ``max_subsets`` of them (always for n ≤ 10); otherwise
    ``max_subsets`` pairs are drawn with ``rng`` (seeded by the caller; a fixed seed if absent). The score of
    a candidate is the median squared residual; inliers are residuals ≤ ``inlier_sigmas · σ̂`` with the
    robust scale ``σ̂ = (1 + 5 / (n − 2)) √(median ‖r‖² / (2 ln 2))``: the residuals are 2-D, so for isotropic
    Gaussian noise ``‖r‖²/σ²`` is χ²₂ with median ``2 ln 2`` (Rousseeuw's 1.4826 is the 1-D constant and would
    overstate σ by ≈ 1.75×; DESIGN §6). Returns ``(transform, inlier_mask)``.
    """
    return _lmeds(*_check(src, dst), max_subsets=max_subsets, inlier_sigmas=inlier_sigmas, rng=rng)


def _candidates(s: NDArray[np.float64], d: NDArray[np.float64], max_subsets: int,
                rng: np.random.Generator | None) -> tuple[NDArray[np.complex128], NDArray[np.complex128],
                                                          NDArray[np.float64]]:
    """The 2-point candidate fits ``z ↦ a z + t`` (complex: ``a = scale · e^{iφ}``) and their squared residuals
    at every point, ``(n_candidates, n)``: all pairs when there are at most ``max(max_subsets, 45)`` of them,
    else ``max_subsets`` pairs drawn with ``rng`` (a fixed seed if absent); pairs of coincident source points
    determine nothing and are left out."""
    n = s.shape[0]
    n_pairs = n * (n - 1) // 2
    if n_pairs <= max(max_subsets, 45):
        i, j = _all_pairs(n)
    else:
        gen = rng if rng is not None else np.random.default_rng(0)
        i = gen.integers(0, n, size=max_subsets)
        j = (i + gen.integers(1, n, size=max_subsets)) % n
    zs = s[:, 0] + 1j * s[:, 1]
    zd = d[:, 0] + 1j * d[:, 1]
    ds = zs[j] - zs[i]
    ok = np.abs(ds) > 1e-12
    if not ok.all():   # pairs of coincident source points determine nothing
        if not ok.any():
            raise DegenerateAlignment("all source points coincide")
        i, j, ds = i[ok], j[ok], ds[ok]
    a = (zd[j] - zd[i]) / ds  # scale · e^{iφ}
    t = zd[i] - a * zs[i]
    res2 = np.abs(a[:, None] * zs[None, :] + t[:, None] - zd[None, :]) ** 2
    return a, t, res2


def _lmeds(s: NDArray[np.float64], d: NDArray[np.float64], *, max_subsets: int = 200, inlier_sigmas: float = 2.5,
           rng: np.random.Generator | None = None) -> tuple[Sim2, NDArray[np.bool_]]:
    """:func:`lmeds` of checked points (float64 (n, 2), finite, n ≥ 2)."""
    n = s.shape[0]
    if n == 2:
        return _umeyama(s, d), np.ones(2, dtype=bool)
    a, t, res2 = _candidates(s, d, max_subsets, rng)
    med = _row_median(res2)
    best = int(np.argmin(med))
    sigma = robust_scale(med[best], n)
    thresh = max((inlier_sigmas * sigma) ** 2, 1e-18)
    inliers = res2[best] <= thresh
    if inliers.sum() >= 2:
        try:
            return _umeyama(s[inliers], d[inliers]), inliers
        except DegenerateAlignment:
            pass
    ab, tb = a[best], t[best]
    return Sim2(float(np.abs(ab)), float(np.angle(ab)), np.array([tb.real, tb.imag])), inliers


#: The fewest correspondences for which :func:`robust_fit` uses LMedS. A 2-point minimal fit is exact, so two of
#: the n squared residuals of every candidate are 0 and the h-th order statistic (``h = ⌊(n + p + 1)/2⌋``,
#: p = 2) rests on ``h − 2`` free residuals only: 1 for n = 3 (the rejected third point of the old rule), 2 for
#: n = 4 … 6, 3 from n = 7 on. Below 7 the median says too little; there a scale known in advance gates the fit.
LMEDS_MIN_N = 7


def order_statistic(n: int, p: int = 2) -> int:
    """Rousseeuw & Leroy's ``h = ⌊(n + p + 1)/2⌋`` (1-based): the order statistic of the squared residuals that
    LMedS minimises for the highest breakdown point, with ``p = 2`` points in a minimal Sim(2) sample."""
    return (n + p + 1) // 2


def gated_least_squares(src: ArrayLike, dst: ArrayLike, *, prior_scale: float, inlier_sigmas: float = 3.0
                        ) -> tuple[Sim2, NDArray[np.bool_]]:
    """A least-squares (Umeyama) fit on the largest set of points consistent at a scale known in advance.

    Every subset of two or more points gives a least-squares candidate; its consensus is the points whose
    residual is at most ``k σ₀`` (``k = inlier_sigmas``, ``σ₀ = prior_scale``). The candidate with the largest
    consensus wins, ties going to the smallest truncated cost ``Σ min(‖r‖², (k σ₀)²)``; the result is the
    Umeyama fit of its consensus. This is RANSAC's consensus with a fixed threshold (Fischler & Bolles 1981)
    and MSAC's tie-break (Torr & Zisserman 2000), searched exhaustively (2ⁿ − n − 1 candidates: 57 at n = 6).

    ``σ₀`` is the per-axis standard deviation of a good correspondence's residual in metres, fixed before the
    fit (config ``alignment.prior_scale``), never estimated from this fit's residuals: with n ≤ 6 they have
    ``2n − 4`` degrees of freedom, too few for a scale (the fault of LMedS at n = 3, where any pair fits exactly
    and the third point is always rejected). Good points with isotropic Gaussian noise at σ₀ all fit the
    all-points candidate: ``‖r‖²/σ₀² ≤ χ²₂`` for a least-squares residual, so each fails the gate with
    probability below ``exp(−k²/2)`` (1.1 % at k = 3). With n = 3 one outlier cannot be told from the good
    points (every pair is an exact fit with consensus 2); from n = 4 one gross outlier is outvoted.
    Returns ``(transform, inlier_mask)``.
    """
    s, d = _check(src, dst)
    return _gated(s, d, prior_scale, inlier_sigmas)


_SUBSETS: dict[int, NDArray[np.float64]] = {}


def _subsets(n: int) -> NDArray[np.float64]:
    """Every subset of ``range(n)`` with at least two members as rows of a 0/1 matrix (memoised, read-only),
    largest first."""
    m = _SUBSETS.get(n)
    if m is None:
        rows = [[1.0 if i in c else 0.0 for i in range(n)]
                for size in range(n, 1, -1) for c in combinations(range(n), size)]
        m = _SUBSETS[n] = np.array(rows)
        m.flags.writeable = False
    return m


def _gated(s: NDArray[np.float64], d: NDArray[np.float64], prior_scale: float, inlier_sigmas: float
           ) -> tuple[Sim2, NDArray[np.bool_]]:
    n = s.shape[0]
    if n == 2:
        return _umeyama(s, d), np.ones(2, dtype=bool)
    m = _subsets(n)
    size = m.sum(axis=1)
    zs = s[:, 0] + 1j * s[:, 1]
    zd = d[:, 0] + 1j * d[:, 1]
    mu_s, mu_d = (m @ zs) / size, (m @ zd) / size
    sc = zs[None, :] - mu_s[:, None]
    var = (m * np.abs(sc) ** 2).sum(axis=1)
    ok = var > 1e-18 * size                      # subsets of coincident points determine nothing
    if not ok.any():
        raise DegenerateAlignment("all source points coincide")
    a = (m * (zd[None, :] - mu_d[:, None]) * np.conj(sc)).sum(axis=1) / np.where(ok, var, 1.0)
    r2 = np.abs(a[:, None] * sc + mu_d[:, None] - zd[None, :]) ** 2   # the complex form of Umeyama's fit
    thresh2 = max((inlier_sigmas * prior_scale) ** 2, 1e-18)
    count = np.where(ok, (r2 <= thresh2).sum(axis=1), -1)
    cost = np.minimum(r2, thresh2).sum(axis=1)
    best = np.flatnonzero(count == count.max())
    best = int(best[np.argmin(cost[best])])
    keep = r2[best] <= thresh2
    if keep.sum() < 2:                           # nothing consistent: the best candidate's own points
        keep = m[best] > 0
    return _umeyama(s[keep], d[keep]), keep


def robust_fit(src: ArrayLike, dst: ArrayLike, *, prior_scale: float, inlier_sigmas: float = 3.0,
               max_subsets: int = 200, rng: np.random.Generator | None = None) -> tuple[Sim2, NDArray[np.bool_]]:
    """The metric alignment's Sim(2) fit (paper ``sec:description:metric_pose_estimation``), defined for n ≥ 2.

    - n < :data:`LMEDS_MIN_N`: :func:`gated_least_squares` with the prior scale σ₀.
    - otherwise Least Median of Squares in Rousseeuw & Leroy's form (*Robust Regression and Outlier Detection*,
      1987, ch. 4–5): the 2-point candidate (all pairs up to ``max_subsets``, else drawn with ``rng``) with the
      smallest h-th squared residual ``r²_(h)``, ``h`` = :func:`order_statistic`; the preliminary scale
      ``s₀ = (1 + 5/(n − p)) √(r²_(h) / F⁻¹_χ²₂((h − ½)/n))`` (their small-sample factor; the χ²₂ quantile of
      2-D residuals); inliers ``‖r‖ ≤ k s₀``; then their reweighted least squares: an Umeyama refit on the
      inliers, the scale ``σ* = √(Σ‖r‖² / (2 n_in − 4))`` of its residuals, floored at σ₀, and one more gate
      and refit at ``k σ*``.

    ``k = inlier_sigmas``; 3 carries Rousseeuw & Leroy's 1-D cutoff 2.5 (98.8 % of Gaussian inliers kept) to
    2-D residual norms at about the same coverage (``1 − e^{−k²/2}`` = 98.9 %). Returns
    ``(transform, inlier_mask)``.
    """
    s, d = _check(src, dst)
    n = len(s)
    if n < LMEDS_MIN_N:
        return _gated(s, d, prior_scale, inlier_sigmas)
    h = order_statistic(n)
    a, t, res2 = _candidates(s, d, max_subsets, rng)
    kth = np.partition(res2, h - 1, axis=1)[:, h - 1]
    best = int(np.argmin(kth))
    s0 = (1.0 + 5.0 / (n - 2)) * np.sqrt(kth[best] / (-2.0 * np.log(1.0 - (h - 0.5) / n)))
    keep = res2[best] <= max((inlier_sigmas * max(s0, prior_scale)) ** 2, 1e-18)
    if keep.sum() < 2:
        ab, tb = a[best], t[best]
        return Sim2(float(np.abs(ab)), float(np.angle(ab)), np.array([tb.real, tb.imag])), keep
    fit = _umeyama(s[keep], d[keep])
    r2 = ((fit.apply(s) - d) ** 2).sum(axis=1)
    sigma = np.sqrt(r2[keep].sum() / (2 * keep.sum() - 4)) if keep.sum() > 2 else s0
    final = r2 <= (inlier_sigmas * max(sigma, prior_scale)) ** 2
    if final.sum() >= 2 and not np.array_equal(final, keep):
        return _umeyama(s[final], d[final]), final
    return fit, keep
