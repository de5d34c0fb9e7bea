"""The place models of the topometric map (paper ``sec:description:cluster_model``) and what the filter's hot path
evaluates on them: the pose likelihood ``log P(x | C_j)`` and the coefficients of the compiled place assignment's
pruning bound (:mod:`topobench.localization.kernels`). Its own module so that the map
(:mod:`~topobench.localization.topomap`, which re-exports :class:`PlaceModels` and :func:`pose_loglik`) and the
kernels both import it and not each other."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

__all__ = ["PlaceModels", "pose_loglik", "place_bound_coeffs"]


@dataclass
class PlaceModels:
    """Per place j: ``μ_j^p``, ``Σ_j^p`` (tangent, regularised), ``μ_j^d``, ``σ²_{j,d}`` (``eq:cluster_means``,
    ``eq:cluster_covariance``), with the precomputed inverse and log-normaliser of the pose Gaussian."""

    mu_p: NDArray[np.float64]        # (M, 3)
    cov_p: NDArray[np.float64]       # (M, 3, 3)
    mu_d: NDArray[np.float32]        # (M, D)
    sigma2_d: NDArray[np.float64]    # (M,)
    counts: NDArray[np.int64]        # (M,)
    density: str = "distance1d"
    cov_inv: NDArray[np.float64] = field(init=False)
    log_norm: NDArray[np.float64] = field(init=False)

    def __post_init__(self) -> None:
        self.cov_inv = np.linalg.inv(self.cov_p)
        self.log_norm = -0.5 * (3 * np.log(2 * np.pi) + np.linalg.slogdet(self.cov_p)[1])
        # per-place coefficients of the hot path (pose_loglik): heading cos/sin and the 6 inverse entries
        self._cs = np.stack([np.cos(self.mu_p[:, 2]), np.sin(self.mu_p[:, 2])])
        ci = self.cov_inv
        self._q = np.stack([ci[:, 0, 0], ci[:, 1, 1], ci[:, 2, 2], 2 * ci[:, 0, 1], 2 * ci[:, 0, 2], 2 * ci[:, 1, 2]])
        self._bound: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._mu_d64: NDArray[np.float64] | None = None

    @property
    def mu_d64(self) -> NDArray[np.float64]:
        """``μ_j^d`` as float64 (the exact conversion
        :func:`~topobench.localization.topomap.appearance_loglik` uses), made once per map."""
        if self._mu_d64 is None:
            self._mu_d64 = self.mu_d.astype(np.float64)
        return self._mu_d64

    @property
    def scratch_d(self) -> NDArray[np.float64]:
        """An (M, D) float64 work buffer of :func:`~topobench.localization.topomap.appearance_loglik` (not
        shared between threads)."""
        if getattr(self, "_scratch_d", None) is None:
            self._scratch_d = np.empty(self.mu_d.shape, np.float64)
        return self._scratch_d

    @property
    def bound_coeffs(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Per-place coefficients of the exact pruning bound of the compiled place assignment
        (:func:`place_bound_coeffs`), computed once."""
        if self._bound is None:
            self._bound = place_bound_coeffs(self.cov_inv)
        return self._bound

    def pose_loglik(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """:func:`pose_loglik` of ``x`` under these places."""
        return pose_loglik(x, self)

    @property
    def n_places(self) -> int:
        return len(self.mu_p)

    def arrays(self) -> dict[str, np.ndarray]:
        return {"mu_p": self.mu_p, "cov_p": self.cov_p, "mu_d": self.mu_d, "sigma2_d": self.sigma2_d,
                "counts": self.counts}



def pose_loglik(x: NDArray[np.float64], places: PlaceModels) -> NDArray[np.float64]:
    """``log P(x | C_j)`` (N, M): normalised 3-D Gaussian of ``ξ = log(μ_j⁻¹ x)`` with ``Σ_j^p`` (DESIGN §6).

    Written out for speed (the filter's hot path): ``t = R_jᵀ (p − p_j)``, ``φ = wrap(θ − θ_j)``,
    ``u = V(φ)⁻¹ t`` with ``V⁻¹ = (φ/2) cot(φ/2) I − (φ/2) J``, and the quadratic form from the six entries of
    each place's inverse covariance. Equal to ``se2.log(se2.between(μ_j, x))`` and the full Mahalanobis form.
    """
    x = np.asarray(x, np.float64)
    mu = places.mu_p
    c, s = places._cs
    dx = x[:, 0:1] - mu[None, :, 0]
    dy = x[:, 1:2] - mu[None, :, 1]
    tx = c * dx + s * dy
    ty = c * dy - s * dx
    phi = (x[:, 2:3] - mu[None, :, 2] + np.pi) % (2 * np.pi) - np.pi
    half = 0.5 * phi
    small = np.abs(half) < 1e-6
    a = np.where(small, 1.0 - half * half / 3.0, half / np.tan(np.where(small, 1.0, half)))
    ux = a * tx + half * ty
    uy = a * ty - half * tx
    q = places._q
    maha = (q[0] * ux * ux + q[1] * uy * uy + q[2] * phi * phi + q[3] * ux * uy + q[4] * ux * phi
            + q[5] * uy * phi)
    return places.log_norm[None, :] - 0.5 * maha


def place_bound_coeffs(cov_inv: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per place: a lower bound of ``λ_min(Σ_j⁻¹)`` (the computed eigenvalue less 64 ulp of the largest one and
    1e-9 of itself, eigvalsh's error being a few ulp of the largest), or −1 where that is not positive (no
    pruning for that place: its quadratic form is not provably positive); and ``Σ_ab |Σ_j⁻¹[a, b]|``, the
    scale of the quadratic form's rounding error. The bound itself: :mod:`topobench.localization.kernels`
    (re-exported there)."""
    ev = np.linalg.eigvalsh(0.5 * (cov_inv + np.swapaxes(cov_inv, 1, 2)))
    lam, top = ev[:, 0], np.abs(ev).max(axis=1)
    lo = lam - 64 * np.finfo(np.float64).eps * top - 1e-9 * np.abs(lam)
    return np.where(lo > 0, lo, -1.0), np.abs(cov_inv).sum(axis=(1, 2))
