"""Compiled per-frame kernels of the 3D fit (numba, parallel over frames).

The kinematics are those of :mod:`spinedesign.kinematics.spatial` (tested
against it): per frame, link rotations ``Phi_a``, moved centres ``c'_a``,
every angle's world axis ``w``, point positions, ``d p / d q = w x (p - c'_b)``
and ``d p / d c_b = Phi_(b-1) - Phi_b``. Axis codes: 0 flexion (about -z),
1 lateral (about +x), 2 twist (about +y).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from spinedesign.kinematics._kernels import _D, _G, _H, _box_qp

from spinedesign.files import numba_cache

numba_cache.install()  # a damaged cache file is a miss, not a traceback

_AXIS = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


@njit(cache=True, inline="always")
def _rot(code: int, a: float, out: np.ndarray) -> None:
    c, s = np.cos(a), np.sin(a)
    out[:, :] = 0.0
    if code == 0:
        out[0, 0] = c; out[0, 1] = s; out[1, 0] = -s; out[1, 1] = c; out[2, 2] = 1.0  # noqa: E702
    elif code == 1:
        out[0, 0] = 1.0; out[1, 1] = c; out[1, 2] = -s; out[2, 1] = s; out[2, 2] = c  # noqa: E702
    else:
        out[0, 0] = c; out[0, 2] = s; out[1, 1] = 1.0; out[2, 0] = -s; out[2, 2] = c  # noqa: E702


@njit(cache=True)
def _frame(q, centres, shape, link, joint_of, code, phi, moved, waxis, p):
    """One frame's kinematics into the work arrays: phi (n+1, 3, 3) with
    phi[0] the identity, moved (n, 3), waxis (k, 3), p (P, 3)."""
    n = centres.shape[0]
    r = np.empty((3, 3))
    cur = np.eye(3)
    tmp = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            phi[0, i, j] = cur[i, j]
    kk = 0
    for a in range(n):
        for i in range(3):
            if a == 0:
                moved[0, i] = centres[0, i]
            else:
                moved[a, i] = moved[a - 1, i] + (phi[a, i, 0] * (centres[a, 0] - centres[a - 1, 0])
                                                 + phi[a, i, 1] * (centres[a, 1] - centres[a - 1, 1])
                                                 + phi[a, i, 2] * (centres[a, 2] - centres[a - 1, 2]))
        while kk < len(joint_of) and joint_of[kk] == a:
            ax = _AXIS[code[kk]]
            for i in range(3):
                waxis[kk, i] = cur[i, 0] * ax[0] + cur[i, 1] * ax[1] + cur[i, 2] * ax[2]
            _rot(code[kk], q[kk], r)
            for i in range(3):
                for j in range(3):
                    tmp[i, j] = cur[i, 0] * r[0, j] + cur[i, 1] * r[1, j] + cur[i, 2] * r[2, j]
            for i in range(3):
                for j in range(3):
                    cur[i, j] = tmp[i, j]
            kk += 1
        for i in range(3):
            for j in range(3):
                phi[a + 1, i, j] = cur[i, j]
    for i in range(shape.shape[0]):
        la = link[i]
        if la == 0:
            for j in range(3):
                p[i, j] = shape[i, j]
        else:
            d0 = shape[i, 0] - centres[la - 1, 0]
            d1 = shape[i, 1] - centres[la - 1, 1]
            d2 = shape[i, 2] - centres[la - 1, 2]
            for j in range(3):
                p[i, j] = moved[la - 1, j] + phi[la, j, 0] * d0 + phi[la, j, 1] * d1 + phi[la, j, 2] * d2


@njit(cache=True)
def _frame_cost(q, centres, shape, link, joint_of, code, x, w, phi, moved, waxis, p) -> float:
    _frame(q, centres, shape, link, joint_of, code, phi, moved, waxis, p)
    s = 0.0
    for i in range(shape.shape[0]):
        if w[i] > 0:
            for j in range(3):
                e = p[i, j] - x[i, j]
                s += e * e
    return s


@njit(cache=True)
def _frame_jac(centres, shape, link, joint_of, waxis, moved, p, w, jac):
    """jac (3P, k) = w x (p - c'_b) for points above joint b, weighted."""
    k = len(joint_of)
    jac[:, :] = 0.0
    for i in range(shape.shape[0]):
        if w[i] == 0:
            continue
        for kk in range(k):
            b = joint_of[kk]
            if link[i] > b:
                rx = p[i, 0] - moved[b, 0]
                ry = p[i, 1] - moved[b, 1]
                rz = p[i, 2] - moved[b, 2]
                ax, ay, az = waxis[kk, 0], waxis[kk, 1], waxis[kk, 2]
                jac[3 * i, kk] = ay * rz - az * ry
                jac[3 * i + 1, kk] = az * rx - ax * rz
                jac[3 * i + 2, kk] = ax * ry - ay * rx


@njit(cache=True, parallel=True)
def solve_frames(centres, shape, link, joint_of, code, x, w, lo, hi, q0, max_iter, tol):
    """Every frame's box-constrained least-squares angles: Levenberg-Marquardt
    whose steps solve the box-constrained model exactly (the planar kernels'
    active-set ``_box_qp``). A frame stops when the model predicts a decrease
    below ``tol`` times its cost or below 1e-13 m^2 (1e-7 mm^2: a flat valley: three axes
    about one observed point), or its step moves no angle by 1e-12 rad.
    Returns q (T, k), cost (T,), converged (T,)."""
    t_frames = x.shape[0]
    n = centres.shape[0]
    k = len(joint_of)
    m = shape.shape[0]
    q_out = np.empty((t_frames, k))
    cost = np.empty(t_frames)
    ok = np.zeros(t_frames, dtype=np.bool_)
    bounds = np.empty((2, k))
    bounds[0] = lo
    bounds[1] = hi
    for t in prange(t_frames):
        phi = np.empty((n + 1, 3, 3))
        moved = np.empty((n, 3))
        waxis = np.empty((k, 3))
        p = np.empty((m, 3))
        phi2 = np.empty((n + 1, 3, 3))
        moved2 = np.empty((n, 3))
        waxis2 = np.empty((k, 3))
        p2 = np.empty((m, 3))
        jac = np.empty((3 * m, k))
        vec = np.zeros((8, k))
        mat = np.zeros((4, k, k))
        state = np.zeros(k, dtype=np.int64)
        trial = np.empty(k)
        q = np.minimum(np.maximum(q0[t].copy(), lo), hi)
        f = _frame_cost(q, centres, shape, link, joint_of, code, x[t], w[t], phi, moved, waxis, p)
        mu = 1e-9
        done = False
        fresh = True  # whether the gradient and Gauss-Newton matrix belong to the current q
        g = vec[_G]
        h = mat[_H]
        for _ in range(max_iter):
            if fresh:
                _frame_jac(centres, shape, link, joint_of, waxis, moved, p, w[t], jac)
                g[:] = 0.0
                h[:, :] = 0.0
                for i in range(m):
                    if w[t, i] > 0:
                        for j in range(3):
                            row = 3 * i + j
                            e = p[i, j] - x[t, i, j]
                            for kk in range(k):
                                v = jac[row, kk]
                                if v != 0.0:
                                    g[kk] += v * e
                                    for ll in range(kk + 1):
                                        h[kk, ll] += v * jac[row, ll]
                for kk in range(k):
                    for ll in range(kk):
                        h[ll, kk] = h[kk, ll]
                    h[kk, kk] += 1e-14  # an angle no point observes has a zero column
                fresh = False
            if not _box_qp(q, bounds, vec, mat, _H, state, mu):
                mu = mu * 10 + 1e-9
                continue
            d = vec[_D]
            predicted = 0.0
            moved_most = 0.0
            for kk in range(k):
                trial[kk] = min(max(q[kk] + d[kk], lo[kk]), hi[kk])
                predicted -= 2.0 * g[kk] * d[kk]
                moved_most = max(moved_most, abs(d[kk]))
                for ll in range(k):
                    predicted -= d[kk] * h[kk, ll] * d[ll]
            if moved_most < 1e-12 or predicted <= tol * f or predicted <= 1e-13:
                done = True
                break
            f_new = _frame_cost(trial, centres, shape, link, joint_of, code, x[t], w[t], phi2, moved2, waxis2, p2)
            if f_new <= f:
                q[:] = trial
                f = f_new
                phi, phi2 = phi2, phi
                moved, moved2 = moved2, moved
                waxis, waxis2 = waxis2, waxis
                p, p2 = p2, p
                mu = max(mu / 10, 1e-12)
                fresh = True
            else:
                mu = mu * 10
                if mu > 1e6:
                    done = True
                    break
        q_out[t] = q
        cost[t] = f
        ok[t] = done
    return q_out, cost, ok


@njit(cache=True, parallel=True)
def reduced_terms(centres, shape, link, joint_of, code, x, w, lo, hi, q, band_jac):
    """Per frame: the reduced gradient (2n,) and Gauss-Newton Hessian
    (2n, 2n) contributions of the centres (band coordinates, through
    band_jac (n, 3, 2n)), and the free-angle information matrix (k, k) with
    fixed (active) angles on the identity; plus the free mask (T, k)."""
    t_frames = x.shape[0]
    n = centres.shape[0]
    k = len(joint_of)
    m = shape.shape[0]
    npar = band_jac.shape[2]
    grad = np.zeros((t_frames, npar))
    hess = np.zeros((t_frames, npar, npar))
    info = np.zeros((t_frames, k, k))
    free_out = np.ones((t_frames, k), dtype=np.bool_)
    for t in prange(t_frames):
        phi = np.empty((n + 1, 3, 3))
        moved = np.empty((n, 3))
        waxis = np.empty((k, 3))
        p = np.empty((m, 3))
        jac = np.empty((3 * m, k))
        _frame(q[t], centres, shape, link, joint_of, code, phi, moved, waxis, p)
        _frame_jac(centres, shape, link, joint_of, waxis, moved, p, w[t], jac)
        jt = np.zeros((3 * m, npar))
        e = np.zeros(3 * m)
        for i in range(m):
            if w[t, i] == 0:
                continue
            for j in range(3):
                e[3 * i + j] = p[i, j] - x[t, i, j]
            for b in range(link[i]):
                dmat = phi[b] - phi[b + 1]
                jt[3 * i:3 * i + 3, :] += dmat @ band_jac[b]
        g_q = jac.T @ e
        for kk in range(k):
            if (q[t, kk] <= lo[kk] + 1e-12 and g_q[kk] > 0) or (q[t, kk] >= hi[kk] - 1e-12 and g_q[kk] < 0):
                free_out[t, kk] = False
                jac[:, kk] = 0.0
        a = jac.T @ jac
        for kk in range(k):
            if not free_out[t, kk]:
                a[kk, kk] = 1.0
            else:
                # An angle no point observes (a twist about a line of points) has a zero column.
                a[kk, kk] += 1e-12 + 1e-10 * a[kk, kk]
        b_mat = jac.T @ jt
        grad[t] = 2.0 * (jt.T @ e)
        hess[t] = 2.0 * (jt.T @ jt - b_mat.T @ np.linalg.solve(a, b_mat))
        info[t] = a
    return grad, hess, info, free_out
