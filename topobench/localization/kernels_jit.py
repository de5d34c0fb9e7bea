"""The numba kernels of :mod:`topobench.localization.kernels` (compiled, ``cache=True``); that module holds the
numpy twins, the Python wrappers that call these and the switch between the two paths. Every kernel here
evaluates exactly the floating-point expressions of its numpy reference (same operations, same order, no
fast-math, no FMA contraction); see :mod:`topobench.localization.kernels` for the pruning bound of
``_assign_kernel`` and what may and may not be compiled. Without numba installed ``HAVE_NUMBA`` is False and
this module defines no kernel."""

from __future__ import annotations

import numpy as np

try:  # numba: a default dependency where it supports this Python; the numpy twin gives the same result
    import numba as _numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - depends on the environment
    _numba = None
    HAVE_NUMBA = False

_TOL = 1e-9     # relative tolerance of the pruning bound (see the module docstring)
_V_GAIN = 2.5   # ≥ max (h / sin h)² = π² / 4 over |h| ≤ π / 2: bounds ‖u_xy‖² by ‖t‖² in the rounding tolerance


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

