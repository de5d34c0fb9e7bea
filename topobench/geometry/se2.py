"""SE(2) Lie-group operations, vectorised over arrays of poses of shape ``(..., 3)``.

Every function accepts any leading shape and broadcasts like numpy. Angles are radians and are returned
wrapped to ``[-π, π)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "wrap",
    "compose",
    "inverse",
    "between",
    "exp",
    "log",
    "distance",
    "weighted_mean",
    "tangent_covariance",
    "identity",
]

_SMALL = 1e-9


def _as(a: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape[-1:] != (3,):
        raise ValueError(f"SE(2) arrays must have a trailing dimension of 3, got shape {arr.shape}")
    return arr


def identity(shape: tuple[int, ...] = ()) -> NDArray[np.float64]:
    """Identity pose(s) of the given leading shape."""
    return np.zeros((*shape, 3))


def wrap(angle: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles to ``[-π, π)``."""
    a = np.asarray(angle, dtype=np.float64)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def compose(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """``a ⊕ b = (R_a t_b + t_a, θ_a + θ_b)``."""
    a, b = _as(a), _as(b)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, wrap(a[..., 2] + b[..., 2])], axis=-1)


def inverse(a: ArrayLike) -> NDArray[np.float64]:
    """``a⁻¹ = (−R_aᵀ t_a, −θ_a)``."""
    a = _as(a)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -(c * a[..., 0] + s * a[..., 1])
    y = -(-s * a[..., 0] + c * a[..., 1])
    return np.stack([x, y, wrap(-a[..., 2])], axis=-1)


def between(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Relative pose ``a⁻¹ ⊕ b`` (b expressed in the frame of a)."""
    return compose(inverse(a), b)


def _v_coeffs(phi: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Coefficients of ``V(φ) = [[A, −B], [B, A]]``: ``A = sin φ / φ``, ``B = (1 − cos φ) / φ``."""
    small = np.abs(phi) < 1e-6
    safe = np.where(small, 1.0, phi)
    a = np.where(small, 1.0 - phi**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, phi / 2.0 - phi**3 / 24.0, (1.0 - np.cos(safe)) / safe)
    return a, b


def exp(xi: ArrayLike) -> NDArray[np.float64]:
    """Exponential map ``(u_x, u_y, φ) ↦ (V(φ) u, φ)``."""
    xi = _as(xi)
    phi = xi[..., 2]
    a, b = _v_coeffs(phi)
    x = a * xi[..., 0] - b * xi[..., 1]
    y = b * xi[..., 0] + a * xi[..., 1]
    return np.stack([x, y, wrap(phi)], axis=-1)


def log(x: ArrayLike) -> NDArray[np.float64]:
    """Logarithm map, the inverse of :func:`exp` for ``φ ∈ [-π, π)``: ``(V(φ)⁻¹ t, φ)``."""
    x = _as(x)
    phi = wrap(x[..., 2])
    a, b = _v_coeffs(phi)
    det = a * a + b * b
    ux = (a * x[..., 0] + b * x[..., 1]) / det
    uy = (-b * x[..., 0] + a * x[..., 1]) / det
    return np.stack([ux, uy, phi], axis=-1)


def distance(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """``d_SE(2)(a, b) = ‖t_a − t_b‖ + |wrap(θ_a − θ_b)|`` (metres + radians; paper ``eq:met_lik``)."""
    a, b = _as(a), _as(b)
    return np.hypot(a[..., 0] - b[..., 0], a[..., 1] - b[..., 1]) + np.abs(wrap(a[..., 2] - b[..., 2]))


def _normalised_weights(n: int, weights: ArrayLike | None) -> NDArray[np.float64]:
    if weights is None:
        return np.full(n, 1.0 / n)
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.shape[0] != n:
        raise ValueError(f"{w.shape[0]} weights for {n} poses")
    if np.any(w < 0) or not np.all(np.isfinite(w)):
        raise ValueError("weights must be finite and non-negative")
    total = w.sum()
    if total <= 0:
        raise ValueError("weights sum to zero")
    return w / total


def _oplus_exp_scalar(mx: float, my: float, mt: float, c: float, s: float, sx: float, sy: float, sp: float
                     ) -> tuple[float, float, float]:
    """``(mx, my, mt) ⊕ exp((sx, sy, sp))`` on Python floats, with ``c, s = cos, sin(mt)`` given: the scalar step
    of :func:`weighted_mean` (and of its compiled twin). The same IEEE double operations, in the same order, as
    on numpy scalars (``sp³`` by numpy's power, sines and cosines by numpy), without their per-operation cost."""
    if abs(sp) < 1e-6:
        ea, eb = 1.0 - sp * sp / 6.0, float(sp / 2.0 - np.float64(sp) ** 3 / 24.0)
    else:
        ea, eb = float(np.sin(sp)) / sp, (1.0 - float(np.cos(sp))) / sp
    ex, ey = ea * sx - eb * sy, eb * sx + ea * sy
    return mx + c * ex - s * ey, my + s * ex + c * ey, (mt + sp + np.pi) % (2.0 * np.pi) - np.pi


def weighted_mean(
    poses: ArrayLike,
    weights: ArrayLike | None = None,
    *,
    init: ArrayLike | None = None,
    max_iter: int = 20,
    tol: float = 1e-12,
) -> NDArray[np.float64]:
    """Weighted (Karcher) mean on SE(2), DESIGN §6.

    Iterates ``μ ← μ ⊕ exp(Σ_i w_i log(μ⁻¹ ⊕ x_i))`` until the step is below ``tol``. The starting point is
    ``init`` or the weighted arithmetic position with the weighted circular-mean heading.
    """
    p = _as(poses).reshape(-1, 3)
    if p.shape[0] == 0:
        raise ValueError("weighted_mean of an empty pose set")
    w = _normalised_weights(p.shape[0], weights)
    if init is None:
        theta = np.arctan2(w @ np.sin(p[:, 2]), w @ np.cos(p[:, 2]))
        mu = np.array([w @ p[:, 0], w @ p[:, 1], theta])
    else:
        mu = _as(init).astype(np.float64).copy()
    px, py, pt = p[:, 0], p[:, 1], p[:, 2]
    mx, my, mt = (float(v) for v in mu)
    for _ in range(max_iter):
        # step = w · log(μ⁻¹ ⊕ x_i), fused (no intermediate pose arrays): t = R_μᵀ (p − p_μ), φ = wrap(θ − θ_μ)
        c, s = np.cos(mt), np.sin(mt)
        dx, dy = px - mx, py - my
        tx, ty = c * dx + s * dy, c * dy - s * dx
        phi = (pt - mt + np.pi) % (2.0 * np.pi) - np.pi
        a, b = _v_coeffs(phi)
        det = a * a + b * b
        sx, sy, sp = (float(w @ ((a * tx + b * ty) / det)), float(w @ ((a * ty - b * tx) / det)),
                      float(w @ phi))
        mx, my, mt = _oplus_exp_scalar(mx, my, mt, float(c), float(s), sx, sy, sp)   # μ ← μ ⊕ exp(step)
        if sx * sx + sy * sy + sp * sp < tol:
            break
    return np.array([mx, my, mt])


def tangent_covariance(
    poses: ArrayLike, weights: ArrayLike | None, mean: ArrayLike
) -> NDArray[np.float64]:
    """Weighted tangent-space covariance ``Σ_i w_i ξ_i ξ_iᵀ`` with ``ξ_i = log(μ⁻¹ ⊕ x_i)`` (``eq:cluster_covariance``).

    Weights are normalised to sum to one (the maximum-likelihood form).
    """
    p = _as(poses).reshape(-1, 3)
    w = _normalised_weights(p.shape[0], weights)
    xi = log(between(_as(mean), p))
    return (xi * w[:, None]).T @ xi
