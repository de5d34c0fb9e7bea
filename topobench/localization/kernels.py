"""Compiled kernels of the filter's hot path (optional numba), each with a pure-numpy twin that gives the
same result bit for bit.

Only the O(N_p × M) place assignment (``eq:particle_cluster_assignment``) is compiled: its output is an
integer per particle, and the kernel evaluates exactly the floating-point expression of
:func:`~topobench.localization.topomap.pose_loglik` (same operations, same order, no fast-math, no FMA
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
runs); without numba installed the twin runs too. Compiled code is cached on disk (numba's ``cache=True``,
in ``__pycache__`` or ``NUMBA_CACHE_DIR``), so only the first process on a machine pays the JIT compilation.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # pragma: no cover
    from topobench.localization.topomap import PlaceModels

__all__ = ["HAVE_NUMBA", "numba_enabled", "set_enabled", "assign_places_numpy", "assign_places_compiled",
           "assign_places", "place_bound_coeffs", "mode_members", "mode_members_numpy", "mode_members_compiled",
           "propagate_compiled", "weighted_mean_compiled"]

try:  # numba is an optional dependency (extra "fast"); the numpy twin gives the same result
    import numba as _numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - depends on the environment
    _numba = None
    HAVE_NUMBA = False

_TOL = 1e-9     # relative tolerance of the pruning bound (see the module docstring)
_V_GAIN = 2.5   # ≥ max (h / sin h)² = π² / 4 over |h| ≤ π / 2: bounds ‖u_xy‖² by ‖t‖² in the rounding tolerance


_ENABLED = os.environ.get("TOPOBENCH_NUMBA", "1") != "0"   # read once (a per-call environ lookup costs ~1 µs)


def numba_enabled() -> bool:
    """Whether the compiled kernels run: numba importable, ``TOPOBENCH_NUMBA`` not ``0`` at import and not
    switched off by :func:`set_enabled`."""
    return HAVE_NUMBA and _ENABLED


def set_enabled(enabled: bool) -> bool:
    """Switch the compiled path on or off for this process (tests, ``bench perf filter``); returns the
    previous setting. Without numba the numpy path runs regardless."""
    global _ENABLED
    old, _ENABLED = _ENABLED, bool(enabled)
    return old


def place_bound_coeffs(cov_inv: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per place: a lower bound of ``λ_min(Σ_j⁻¹)`` (the computed eigenvalue less 64 ulp of the largest one and
    1e-9 of itself, eigvalsh's error being a few ulp of the largest), or −1 where that is not positive (no
    pruning for that place: its quadratic form is not provably positive); and ``Σ_ab |Σ_j⁻¹[a, b]|``, the
    scale of the quadratic form's rounding error."""
    ev = np.linalg.eigvalsh(0.5 * (cov_inv + np.swapaxes(cov_inv, 1, 2)))
    lam, top = ev[:, 0], np.abs(ev).max(axis=1)
    lo = lam - 64 * np.finfo(np.float64).eps * top - 1e-9 * np.abs(lam)
    return np.where(lo > 0, lo, -1.0), np.abs(cov_inv).sum(axis=(1, 2))


def assign_places_numpy(x: NDArray[np.float64], places: PlaceModels) -> NDArray[np.int64]:
    """The reference: ``argmax_j log P(x | C_j)`` over the full (N, M) matrix."""
    return np.argmax(places.pose_loglik(x), axis=1)


if HAVE_NUMBA:
    @_numba.njit(cache=True, fastmath=False, nogil=True, inline="always")
    def _wrap(a):  # pragma: no cover - compiled
        """``(a + π) % 2π − π`` exactly as numpy's ``np.remainder`` (fmod, then + 2π when the signs differ,
        +0 for a zero remainder), without calling fmod on the two common turns: there fmod's exact result is
        a Sterbenz-exact subtraction."""
        w = 2.0 * np.pi
        v = a + np.pi
        if 0.0 <= v < w:
            r = v
        elif w <= v < 2.0 * w:
            r = v - w
        elif -w <= v < 0.0:
            r = v + w
        elif -2.0 * w <= v < -w:
            r = (v + w) + w
        else:
            r = v % w
        return r - np.pi

    @_numba.njit(cache=True, fastmath=False, nogil=True)
    def _assign_kernel(x, mu, cs, q, log_norm, lam, kappa, out):  # pragma: no cover - compiled
        n = x.shape[0]
        m = mu.shape[0]
        ub = np.empty(m)
        phis = np.empty(m)
        order = np.empty(m, np.int64)
        tol = np.empty(m)
        for i in range(n):
            px = x[i, 0]
            py = x[i, 1]
            pt = x[i, 2]
            tol_max = 0.0
            for j in range(m):
                dx = px - mu[j, 0]
                dy = py - mu[j, 1]
                phi = _wrap(pt - mu[j, 2])
                phis[j] = phi
                d2 = dx * dx + dy * dy
                ph2 = phi * phi
                ub[j] = log_norm[j] - 0.5 * lam[j] * (d2 + ph2) if lam[j] > 0.0 else np.inf
                tol[j] = _TOL * (abs(log_norm[j]) + kappa[j] * (_V_GAIN * d2 + ph2) + 1.0)
                tol_max = max(tol_max, tol[j])
                # insertion sort of the places by decreasing bound
                k = j
                while k > 0 and ub[order[k - 1]] < ub[j]:
                    order[k] = order[k - 1]
                    k -= 1
                order[k] = j
            best = -np.inf
            best_j = -1
            for r in range(m):
                j = order[r]
                if ub[j] < best - tol[j]:
                    # every later place has a bound no higher, hence (its tolerance aside) below the best too
                    if ub[j] + tol_max < best:
                        break
                    continue
                # exactly pose_loglik's expression, operation by operation
                c = cs[0, j]
                s = cs[1, j]
                dx = px - mu[j, 0]
                dy = py - mu[j, 1]
                tx = c * dx + s * dy
                ty = c * dy - s * dx
                phi = phis[j]
                half = 0.5 * phi
                if abs(half) < 1e-6:
                    a = 1.0 - half * half / 3.0
                else:
                    a = half / np.tan(half)
                ux = a * tx + half * ty
                uy = a * ty - half * tx
                maha = (q[0, j] * ux * ux + q[1, j] * uy * uy + q[2, j] * phi * phi + q[3, j] * ux * uy
                        + q[4, j] * ux * phi + q[5, j] * uy * phi)
                v = log_norm[j] - 0.5 * maha
                if v > best or (v == best and j < best_j):
                    best = v
                    best_j = j
            out[i] = best_j
        return out


    @_numba.njit(cache=True, fastmath=False, nogil=True)
    def _find(parent, i):  # pragma: no cover - compiled
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    @_numba.njit(cache=True, fastmath=False, nogil=True)
    def _argsort_stable(a):  # pragma: no cover - compiled
        """Stable argsort of an int64 array (bottom-up merge sort; plain loops compile far faster than numba's
        generic np.argsort)."""
        n = a.shape[0]
        idx = np.arange(n)
        tmp = np.empty(n, np.int64)
        width = 1
        while width < n:
            for lo in range(0, n, 2 * width):
                mid = min(lo + width, n)
                hi = min(lo + 2 * width, n)
                i, j, k = lo, mid, lo
                while i < mid and j < hi:
                    if a[idx[j]] < a[idx[i]]:
                        tmp[k] = idx[j]
                        j += 1
                    else:
                        tmp[k] = idx[i]
                        i += 1
                    k += 1
                while i < mid:
                    tmp[k] = idx[i]
                    i += 1
                    k += 1
                while j < hi:
                    tmp[k] = idx[j]
                    j += 1
                    k += 1
            idx, tmp = tmp, idx
            width *= 2
        return idx

    @_numba.njit(cache=True, fastmath=False, nogil=True)
    def _search_left(a, v):  # pragma: no cover - compiled
        """np.searchsorted(a, v, side="left") on a sorted int64 array."""
        lo, hi = 0, a.shape[0]
        while lo < hi:
            mid = (lo + hi) >> 1
            if a[mid] < v:
                lo = mid + 1
            else:
                hi = mid
        return lo

    @_numba.njit(cache=True, fastmath=False, nogil=True)
    def _mode_kernel(xs, ws, cell, nth, off):  # pragma: no cover - compiled
        n = xs.shape[0]
        cx = np.empty(n, np.int64)
        cy = np.empty(n, np.int64)
        ct = np.empty(n, np.int64)
        two_pi = 2.0 * np.pi
        for i in range(n):
            cx[i] = np.int64(np.floor(xs[i, 0] / cell))
            cy[i] = np.int64(np.floor(xs[i, 1] / cell))
            ct[i] = np.int64(np.floor((xs[i, 2] + np.pi) / two_pi * nth)) % nth
        keep = np.ones(n, np.bool_)
        x0, x1, y0, y1 = cx[0], cx[0], cy[0], cy[0]
        for i in range(n):
            x0, x1 = min(x0, cx[i]), max(x1, cx[i])
            y0, y1 = min(y0, cy[i]), max(y1, cy[i])
        if x1 - x0 <= 1 and y1 - y0 <= 1:
            return keep
        span = np.int64(1) << 20
        code = np.empty(n, np.int64)
        for i in range(n):
            code[i] = ((cx[i] - x0) * span + (cy[i] - y0)) * nth + ct[i]
        order = _argsort_stable(code)
        inv = np.empty(n, np.int64)
        uniq = np.empty(n, np.int64)
        u = -1
        for k in range(n):
            i = order[k]
            if u < 0 or code[i] != uniq[u]:
                u += 1
                uniq[u] = code[i]
            inv[i] = u
        nu = u + 1
        uniq = uniq[:nu]
        parent = np.arange(nu)
        for a in range(nu):
            ux = (uniq[a] // nth) // span
            uy = (uniq[a] // nth) % span
            ut = uniq[a] % nth
            for o in range(off.shape[0]):
                nb = ((ux + off[o, 0]) * span + (uy + off[o, 1])) * nth + (ut + off[o, 2]) % nth
                pos = _search_left(uniq, nb)
                if pos > nu - 1:
                    pos = nu - 1
                if uniq[pos] == nb:
                    ra = _find(parent, a)
                    rb = _find(parent, pos)
                    if ra < rb:
                        parent[rb] = ra
                    elif rb < ra:
                        parent[ra] = rb
        lab = np.empty(nu, np.int64)
        for a in range(nu):
            lab[a] = _find(parent, a)        # the smallest cell index of the component, as label propagation
        mass = np.zeros(nu)
        for i in range(n):                   # np.bincount's order: particle by particle
            mass[lab[inv[i]]] += ws[i]
        best = 0
        for a in range(1, nu):
            if mass[a] > mass[best]:
                best = a
        for i in range(n):
            keep[i] = lab[inv[i]] == best
        return keep


if HAVE_NUMBA:
    @_numba.njit(cache=True, fastmath=False, nogil=True)
    def _compose_kernel(a, c, s, b, out):  # pragma: no cover - compiled
        """``a ⊕ b`` of :func:`topobench.geometry.se2.compose` with ``c, s = cos, sin(a[:, 2])`` given; ``b`` is
        one pose (broadcast) or one per row."""
        one = b.shape[0] == 1
        for i in range(a.shape[0]):
            k = 0 if one else i
            out[i, 0] = a[i, 0] + c[i] * b[k, 0] - s[i] * b[k, 1]
            out[i, 1] = a[i, 1] + s[i] * b[k, 0] + c[i] * b[k, 1]
            out[i, 2] = _wrap(a[i, 2] + b[k, 2])
        return out

    @_numba.njit(cache=True, fastmath=False, nogil=True)
    def _compose_exp_kernel(y, c, s, va, vb, xi, out):  # pragma: no cover - compiled
        """``y ⊕ exp(ξ)`` (:func:`~topobench.geometry.se2.exp`'s ``V(φ) u`` with its coefficients ``va``,
        ``vb`` given, then :func:`~topobench.geometry.se2.compose` with ``c, s = cos, sin(y[:, 2])``)."""
        for i in range(y.shape[0]):
            e0 = va[i] * xi[i, 0] - vb[i] * xi[i, 1]
            e1 = vb[i] * xi[i, 0] + va[i] * xi[i, 1]
            e2 = _wrap(xi[i, 2])
            out[i, 0] = y[i, 0] + c[i] * e0 - s[i] * e1
            out[i, 1] = y[i, 1] + s[i] * e0 + c[i] * e1
            out[i, 2] = _wrap(y[i, 2] + e2)
        return out


def propagate_compiled(x: NDArray[np.float64], u: NDArray[np.float64], eta: NDArray[np.float64]
                       ) -> NDArray[np.float64]:
    """``x ⊕ u ⊕ exp(η)`` exactly as ``se2.compose(se2.compose(x, u), se2.exp(η))``: numpy evaluates every
    sine and cosine (the same calls on the same arrays), the kernels do the arithmetic in the same order."""
    from topobench.geometry.se2 import _v_coeffs

    if not HAVE_NUMBA:
        raise RuntimeError("numba is not installed (pip install 'topobench[fast]')")
    x = np.ascontiguousarray(x, dtype=np.float64)
    eta = np.ascontiguousarray(eta, dtype=np.float64)
    u = np.ascontiguousarray(np.asarray(u, np.float64).reshape(-1, 3))
    y = _compose_kernel(x, np.cos(x[..., 2]), np.sin(x[..., 2]), u, np.empty_like(x))
    phi = eta[..., 2]
    if (np.abs(phi) < 1e-6).any():          # the series branch somewhere: the reference coefficients
        va, vb = _v_coeffs(phi)
    else:                                   # = _v_coeffs where no φ is small (np.where picks these), on
        safe = np.ascontiguousarray(phi)    # the same contiguous copy of φ that np.where makes
        va, vb = np.sin(safe) / safe, (1.0 - np.cos(safe)) / safe
    return _compose_exp_kernel(y, np.cos(y[..., 2]), np.sin(y[..., 2]), va, vb, eta, np.empty_like(x))


if HAVE_NUMBA:
    @_numba.njit(cache=True, fastmath=False, nogil=True)
    def _mean_residual_kernel(p, mx, my, mt, c, s, tx, ty, phi):  # pragma: no cover - compiled
        small = False
        for i in range(p.shape[0]):
            dx = p[i, 0] - mx
            dy = p[i, 1] - my
            tx[i] = c * dx + s * dy
            ty[i] = c * dy - s * dx
            phi[i] = _wrap(p[i, 2] - mt)
            small |= abs(phi[i]) < 1e-6
        return small

    @_numba.njit(cache=True, fastmath=False, nogil=True)
    def _mean_step_kernel(va, vb, tx, ty, gx, gy):  # pragma: no cover - compiled
        for i in range(va.shape[0]):
            det = va[i] * va[i] + vb[i] * vb[i]
            gx[i] = (va[i] * tx[i] + vb[i] * ty[i]) / det
            gy[i] = (va[i] * ty[i] - vb[i] * tx[i]) / det


def weighted_mean_compiled(poses: NDArray[np.float64], weights: NDArray[np.float64] | None, *,
                           max_iter: int = 20, tol: float = 1e-12) -> NDArray[np.float64]:
    """:func:`topobench.geometry.se2.weighted_mean` (no ``init``) with the same numbers: the same numpy calls
    for every sine, cosine and weighted sum (BLAS dots on the same arrays), the per-pose arithmetic between
    them in two kernels."""
    from topobench.geometry.se2 import _as, _normalised_weights, _v_coeffs

    if not HAVE_NUMBA:
        raise RuntimeError("numba is not installed (pip install 'topobench[fast]')")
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
    # the scalar tail in Python floats: the same IEEE double operations as on numpy scalars, without their
    # per-operation overhead (sines and cosines stay numpy's)
    for _ in range(max_iter):
        c, s = float(np.cos(mt)), float(np.sin(mt))
        if _mean_residual_kernel(p, mx, my, mt, c, s, tx, ty, phi):  # some φ takes the series
            va, vb = _v_coeffs(phi)
        else:                                # = _v_coeffs where no φ is small (phi is already contiguous)
            va, vb = np.sin(phi) / phi, (1.0 - np.cos(phi)) / phi
        _mean_step_kernel(va, vb, tx, ty, gx, gy)
        sx, sy, sp = float(w @ gx), float(w @ gy), float(w @ phi)
        if abs(sp) < 1e-6:
            ea, eb = 1.0 - sp * sp / 6.0, float(sp / 2.0 - np.float64(sp) ** 3 / 24.0)
        else:
            ea, eb = float(np.sin(sp)) / sp, (1.0 - float(np.cos(sp))) / sp
        ex, ey = ea * sx - eb * sy, eb * sx + ea * sy
        mx, my = mx + c * ex - s * ey, my + s * ex + c * ey
        mt = (mt + sp + np.pi) % (2.0 * np.pi) - np.pi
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
        raise RuntimeError("numba is not installed (pip install 'topobench[fast]')")
    return _mode_kernel(np.ascontiguousarray(xs, dtype=np.float64), np.ascontiguousarray(ws, dtype=np.float64),
                        float(cell), int(nth), off)


def assign_places_compiled(x: NDArray[np.float64], places: PlaceModels) -> NDArray[np.int64]:
    """The numba kernel (pruned exact argmax); raises ``RuntimeError`` without numba. Rows with a non-finite
    coordinate go to the numpy reference (its NaN semantics)."""
    if not HAVE_NUMBA:
        raise RuntimeError("numba is not installed (pip install 'topobench[fast]')")
    x = np.ascontiguousarray(x, dtype=np.float64)
    if not np.isfinite(x).all():
        return assign_places_numpy(x, places)
    lam, kappa = places.bound_coeffs
    out = np.empty(len(x), np.int64)
    mu = np.ascontiguousarray(places.mu_p, dtype=np.float64)
    return _assign_kernel(x, mu, places._cs, places._q, places.log_norm, lam, kappa, out)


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
