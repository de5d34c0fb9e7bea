"""Compiled kernels of the filter's hot path (optional numba), each with a pure-numpy twin that gives the
same result bit for bit.

Only the O(N_p × M) place assignment (``eq:particle_cluster_assignment``) is compiled: its output is an
integer per particle, and the kernel evaluates exactly the floating-point expression of
:func:`~topobench.localization.places.pose_loglik` (same operations, same order, no fast-math, no FMA
contraction, libm's ``tan``) wherever it evaluates it. Everything continuous that reaches an estimate
(propagation, likelihoods, fusion, weights, the mode's weighted mean, resampling) stays in numpy, whose
summation orders (pairwise sums, BLAS dots) a compiled loop would not reproduce.

The kernel skips places by an exact bound. With ``u = (V(φ)⁻¹ t, φ)`` the tangent vector of the place
Gaussian, ``‖V(φ)⁻¹ t‖² = (h / sin h)² ‖t‖² ≥ ‖t‖²`` (``h = φ / 2``) and ``‖t‖ = ‖p − p_j‖``, so
``uᵀ Σ_j⁻¹ u ≥ λ_min(Σ_j⁻¹) (‖p − p_j‖² + φ²)`` and

    log P(x | C_j) ≤ log_norm_j − ½ λ_min(Σ_j⁻¹) (‖p − p_j‖² + φ²).

A place whose bound lies below the best value found so far, by more than a tolerance that dominates the
rounding error of both expressions (1e-9 relative, about 4.5·10⁶ ulp), cannot be the argmax and is not
evaluated. Ties resolve to the lowest index, as ``np.argmax`` does.

``TOPOBENCH_NUMBA=0`` (read at import) or :func:`set_enabled` turns the compiled path off (the numpy twin
runs); without numba installed the twin runs too. The ``@njit`` kernels themselves are in
:mod:`topobench.localization.kernels_jit`; this module holds the numpy references, the wrappers and the switch.
Compiled code is cached on disk (numba's ``cache=True``,
in ``__pycache__`` or ``NUMBA_CACHE_DIR``), so only the first process on a machine pays the JIT compilation.
"""

from __future__ import annotations

import importlib.util
import os
from typing import Any

import numpy as np
from numpy.typing import NDArray

from topobench.localization.places import PlaceModels, place_bound_coeffs

#: numba is installed (a default dependency where it supports the interpreter). It is imported, and the kernels
#: of :mod:`kernels_jit` defined, on the first compiled call, not here: a process that never runs the filter (the
#: parent of a grid, a warm rerun) does not pay numba's import (~0.5 s).
HAVE_NUMBA = importlib.util.find_spec("numba") is not None
_JIT: Any = None


def _jit() -> Any:
    """:mod:`topobench.localization.kernels_jit`, imported on first use (numba installed but not importable:
    ``HAVE_NUMBA`` becomes False and the numpy path runs, as without numba)."""
    global _JIT, HAVE_NUMBA
    if _JIT is None:
        from topobench.localization import kernels_jit

        if not kernels_jit.HAVE_NUMBA:
            HAVE_NUMBA = False
            raise RuntimeError("numba is not importable (pip install numba)")
        _JIT = kernels_jit
    return _JIT


__all__ = ["HAVE_NUMBA", "numba_enabled", "set_enabled", "assign_places_numpy", "assign_places_compiled",
           "assign_places", "place_bound_coeffs", "mode_members", "mode_members_numpy", "mode_members_compiled",
           "propagate_compiled", "weighted_mean_compiled"]


_ENABLED = os.environ.get("TOPOBENCH_NUMBA", "1") != "0"   # read once (a per-call environ lookup costs ~1 µs)


def numba_enabled() -> bool:
    """Whether the compiled kernels run: numba importable, ``TOPOBENCH_NUMBA`` not ``0`` at import and not
    switched off by :func:`set_enabled`."""
    if not (HAVE_NUMBA and _ENABLED):
        return False
    if _JIT is None:
        try:
            _jit()
        except RuntimeError:
            return False
    return True


def set_enabled(enabled: bool) -> bool:
    """Switch the compiled path on or off for this process (tests, ``bench perf filter``); returns the
    previous setting. Without numba the numpy path runs regardless."""
    global _ENABLED
    old, _ENABLED = _ENABLED, bool(enabled)
    return old


def assign_places_numpy(x: NDArray[np.float64], places: PlaceModels) -> NDArray[np.int64]:
    """The reference: ``argmax_j log P(x | C_j)`` over the full (N, M) matrix."""
    return np.argmax(places.pose_loglik(x), axis=1)


def propagate_compiled(x: NDArray[np.float64], u: NDArray[np.float64], eta: NDArray[np.float64]
                       ) -> NDArray[np.float64]:
    """``x ⊕ u ⊕ exp(η)`` exactly as ``se2.compose(se2.compose(x, u), se2.exp(η))``: numpy evaluates every
    sine and cosine (the same calls on the same arrays), the kernels do the arithmetic in the same order."""
    from topobench.geometry.se2 import _v_coeffs

    if not HAVE_NUMBA:
        raise RuntimeError("numba is not installed (pip install numba)")
    x = np.ascontiguousarray(x, dtype=np.float64)
    eta = np.ascontiguousarray(eta, dtype=np.float64)
    u = np.ascontiguousarray(np.asarray(u, np.float64).reshape(-1, 3))
    y = _jit()._compose_kernel(x, np.cos(x[..., 2]), np.sin(x[..., 2]), u, np.empty_like(x))
    phi = eta[..., 2]
    if (np.abs(phi) < 1e-6).any():          # the series branch somewhere: the reference coefficients
        va, vb = _v_coeffs(phi)
    else:                                   # = _v_coeffs where no φ is small (np.where picks these), on
        safe = np.ascontiguousarray(phi)    # the same contiguous copy of φ that np.where makes
        va, vb = np.sin(safe) / safe, (1.0 - np.cos(safe)) / safe
    return _jit()._compose_exp_kernel(y, np.cos(y[..., 2]), np.sin(y[..., 2]), va, vb, eta, np.empty_like(x))


def weighted_mean_compiled(poses: NDArray[np.float64], weights: NDArray[np.float64] | None, *,
                           max_iter: int = 20, tol: float = 1e-12) -> NDArray[np.float64]:
    """:func:`topobench.geometry.se2.weighted_mean` (no ``init``) with the same numbers: the same numpy calls
    for every sine, cosine and weighted sum (BLAS dots on the same arrays), the per-pose arithmetic between
    them in two kernels."""
    from topobench.geometry.se2 import _as, _normalised_weights, _oplus_exp_scalar, _v_coeffs

    if not HAVE_NUMBA:
        raise RuntimeError("numba is not installed (pip install numba)")
    p = _as(poses).reshape(-1, 3)
    if p.shape[0] == 0:
        raise ValueError("weighted_mean of an empty pose set")
    p = np.ascontiguousarray(p)
    w = _normalised_weights(p.shape[0], weights)
    theta = np.arctan2(w @ np.sin(p[:, 2]), w @ np.cos(p[:, 2]))
    mu = np.array([w @ p[:, 0], w @ p[:, 1], theta])
    mx, my, mt = (float(v) for v in mu)
    n = p.shape[0]
    tx, ty, phi, gx, gy = (np.empty(n) for _ in range(5))
    # the scalar tail in Python floats, shared with se2.weighted_mean (se2._oplus_exp_scalar)
    for _ in range(max_iter):
        c, s = float(np.cos(mt)), float(np.sin(mt))
        if _jit()._mean_residual_kernel(p, mx, my, mt, c, s, tx, ty, phi):  # some φ takes the series
            va, vb = _v_coeffs(phi)
        else:                                # = _v_coeffs where no φ is small (phi is already contiguous)
            va, vb = np.sin(phi) / phi, (1.0 - np.cos(phi)) / phi
        _jit()._mean_step_kernel(va, vb, tx, ty, gx, gy)
        sx, sy, sp = float(w @ gx), float(w @ gy), float(w @ phi)
        mx, my, mt = _oplus_exp_scalar(mx, my, mt, c, s, sx, sy, sp)
        if sx * sx + sy * sy + sp * sp < tol:
            break
    return np.array([mx, my, mt])


def mode_members_numpy(xs: NDArray[np.float64], ws: NDArray[np.float64], cell: float, nth: int,
                       off: NDArray[np.int64]) -> NDArray[np.bool_]:
    """The reference: which of ``xs`` (weights ``ws``) form the heaviest connected group of occupied cells of
    a (x, y, θ) grid (26-neighbourhood of ``off``'s 13 positive offsets, θ wraps over ``nth`` bins): all of
    them when they span at most two cells in x and in y; else the connected components by label propagation
    with pointer jumping (labels = smallest cell index), the component masses by ``np.bincount``."""
    cx = np.floor(xs[:, 0] / cell).astype(np.int64)
    cy = np.floor(xs[:, 1] / cell).astype(np.int64)
    ct = np.floor((xs[:, 2] + np.pi) / (2 * np.pi) * nth).astype(np.int64) % nth
    if np.ptp(cx) <= 1 and np.ptp(cy) <= 1:  # compact: one mode (the common case, cheap)
        return np.ones(len(xs), bool)
    span = 1 << 20
    code = ((cx - cx.min()) * span + (cy - cy.min())) * nth + ct
    uniq, inv = np.unique(code, return_inverse=True)
    ux, uy = np.divmod(uniq // nth, span)
    ut = uniq % nth
    # the 13 "positive" neighbour offsets of the 26-neighbourhood, all cells at once
    nbx, nby, nbt = (ux[None] + off[:, :1]), (uy[None] + off[:, 1:2]), (ut[None] + off[:, 2:3]) % nth
    nb = ((nbx * span + nby) * nth + nbt).ravel()
    pos = np.minimum(np.searchsorted(uniq, nb), len(uniq) - 1)
    hit = uniq[pos] == nb
    r = np.tile(np.arange(len(uniq)), len(off))[hit]
    cc = pos[hit]
    # connected components by label propagation with pointer jumping (a handful of passes)
    lab = np.arange(len(uniq))
    while True:
        new = lab.copy()
        np.minimum.at(new, r, lab[cc])
        np.minimum.at(new, cc, lab[r])
        new = new[new]
        if np.array_equal(new, lab):
            break
        lab = new
    mass = np.bincount(lab[inv], weights=ws, minlength=len(uniq))
    return lab[inv] == int(np.argmax(mass))


def mode_members_compiled(xs: NDArray[np.float64], ws: NDArray[np.float64], cell: float, nth: int,
                          off: NDArray[np.int64]) -> NDArray[np.bool_]:
    """The compiled twin of :func:`mode_members_numpy` (a discrete result: the same cells, the same components
    (union-find, roots = smallest cell index), the component masses summed in the same particle order)."""
    if not HAVE_NUMBA:
        raise RuntimeError("numba is not installed (pip install numba)")
    return _jit()._mode_kernel(np.ascontiguousarray(xs, dtype=np.float64), np.ascontiguousarray(ws, dtype=np.float64),
                        float(cell), int(nth), off)


def assign_places_compiled(x: NDArray[np.float64], places: PlaceModels) -> NDArray[np.int64]:
    """The numba kernel (pruned exact argmax); raises ``RuntimeError`` without numba. Rows with a non-finite
    coordinate go to the numpy reference (its NaN semantics)."""
    if not HAVE_NUMBA:
        raise RuntimeError("numba is not installed (pip install numba)")
    x = np.ascontiguousarray(x, dtype=np.float64)
    if not np.isfinite(x).all():
        return assign_places_numpy(x, places)
    lam, kappa = places.bound_coeffs
    out = np.empty(len(x), np.int64)
    mu = np.ascontiguousarray(places.mu_p, dtype=np.float64)
    return _jit()._assign_kernel(x, mu, places._cs, places._q, places.log_norm, lam, kappa, out)


def mode_members(xs: NDArray[np.float64], ws: NDArray[np.float64], cell: float, nth: int,
                 off: NDArray[np.int64]) -> NDArray[np.bool_]:
    """The dominant mode's members among ``xs`` (see :func:`mode_members_numpy`), compiled when enabled."""
    if numba_enabled() and len(xs):
        return mode_members_compiled(xs, ws, cell, nth, off)
    return mode_members_numpy(xs, ws, cell, nth, off)


def assign_places(x: NDArray[np.float64], places: PlaceModels) -> NDArray[np.int64]:
    """``argmax_j P(x | C_j)`` by the compiled kernel when enabled, else the numpy reference (same result)."""
    if numba_enabled() and places.n_places > 0:
        return assign_places_compiled(x, places)
    return assign_places_numpy(x, places)
