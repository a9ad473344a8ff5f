"""Compiled Lagrangian-dual check of per-frame chain fits (see :mod:`spinedesign.kinematics.certificate`).

A problem's cost (the reduced cost of :mod:`spinedesign.kinematics._kernels`)
is, in the unit vectors ``e_b = (cos psi_b, sin psi_b)`` of the absolute link
angles, the quadratic ``E(e) = const + e^T Q e + 2 b^T e`` with, for each pair
i < j, the block ``Q_ij = [[alpha, -beta], [beta, alpha]]`` (``Q_ji = Q_ij^T``,
zero diagonal blocks) and ``b_b = (-gamma_b, delta_b)``. A bounded joint a
(ccw, ``|u_a - m_a| <= h_a``) is the constraint
``c_a(e) = e_{a-1}^T R_a e_a >= cos h_a`` with ``R_a = Rot(-m_a)`` and the fixed
``e_{-1} = (1, 0)`` below the first joint.

For multipliers ``lambda_b`` (free) and ``mu_a >= 0`` the Lagrangian
``L(e) = E(e) + sum lambda_b (|e_b|^2 - 1) + sum mu_a (cos h_a - c_a(e))
= e^T H e + 2 g^T e + const'`` bounds the constrained minimum from below by
its own unconstrained minimum whenever H is positive definite (weak
duality). The kernel takes the multipliers from the first-order conditions
at the given angles e*: each bound acts on its own relative angle, so the
tangential part of the KKT system is diagonal in mu,
``dE/du_a = -mu_a sin(u_a - m_a)`` for a joint within ``act_tol`` of its
bound (mu clipped at zero, zero for the others), and lambda_b then cancels
the normal part of the Lagrangian's gradient on link b. (That is the
least-squares solution of the KKT system in (lambda, mu) whenever it is
consistent; any multipliers give a valid bound.) It evaluates the minimum
as ``L(e*) - r^T H^{-1} r`` with the residual ``r = H e* + g``: identical to
``const' - g^T H^{-1} g`` in exact arithmetic, without its cancellation (at a
stationary point r is zero and the bound is the cost itself).

The 2x2 blocks of Q and H are scaled rotations, so the kernel works with the
n x n Hermitian matrix whose realification H is (see :func:`_dual_one`):
a complex L D L^* factorisation of n x n instead of a real one of 2n x 2n.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from spinedesign.kinematics._kernels import _gather, _sizes

from spinedesign.files import numba_cache

numba_cache.install()  # a damaged cache file is a miss, not a traceback


# Rows of the per-joint table ``ranges`` (N_RANGE, n).
MID, HALF, COS_MID, SIN_MID, COS_HALF, BOUNDED = range(6)
N_RANGE = 6


def range_table(mid: np.ndarray, half: np.ndarray, bounded: np.ndarray) -> np.ndarray:
    """The per-joint table the kernel reads: centre, half-width, their cosines
    and sines, and 1.0 where the range constrains."""
    return np.ascontiguousarray(np.stack([mid, half, np.cos(mid), np.sin(mid), np.cos(half),
                                          np.asarray(bounded, float)]))


@njit(cache=True, inline="always")
def _ldl_quad(a, r, low, y, floor):
    """``r^* a^{-1} r`` for a small Hermitian a (lower triangle read) by the
    factorisation ``a = L D L^*`` (unit L below the diagonal of ``low``, D on
    it), or -1.0 if a pivot of D is not above ``floor`` (a not positive
    definite to that margin)."""
    n = a.shape[0]
    for j in range(n):
        d = a[j, j].real
        for m in range(j):
            l = low[j, m]
            d -= (l.real * l.real + l.imag * l.imag) * low[m, m].real
        if not d > floor:
            return -1.0
        low[j, j] = d
        inv = 1.0 / d
        for i in range(j + 1, n):
            v = a[i, j]
            for m in range(j):
                v -= low[i, m] * low[j, m].conjugate() * low[m, m].real
            low[i, j] = v * inv
    quad = 0.0
    for i in range(n):
        v = r[i]
        for m in range(i):
            v -= low[i, m] * y[m]
        y[i] = v
        quad += (v.real * v.real + v.imag * v.imag) / low[i, i].real
    return quad


@njit(cache=True, inline="always")
def _dual_one(x, coef, pairs, ranges, act_tol, eps_rel, eps_abs, hc, low, sv, mult):
    """Cost at ccw relative angles x (n,) and the dual lower bound (-inf if
    the Lagrangian's Hessian is not positive definite).

    The 2x2 blocks of Q and H are scaled rotations ``[[p, -q], [q, p]]``, i.e.
    multiplications by the complex number ``p + i q``: the real 2n x 2n
    matrix H is the realification of an n x n Hermitian matrix (PD exactly
    when that is), and ``e_b`` is ``z_b = exp(i psi_b)``. The kernel works
    with those: ``Q_ij <-> alpha + i beta`` (i < j), ``b_b <-> -gamma_b + i delta_b``,
    ``Rot(-m) <-> exp(-i m)``.

    Scratch: ``hc``, ``low`` (n, n) complex (lower triangles); ``sv`` (4, n)
    complex for z, w = Qz + b (then the Lagrangian's residual), b and a work
    vector. The multipliers go to ``mult`` (2, n): lambda, mu.
    """
    n = x.shape[0]
    n_pairs = pairs.shape[0]
    o_beta, o_gamma = n_pairs, 2 * n_pairs
    o_delta, o_const = o_gamma + n, o_gamma + 2 * n
    z = sv[0]
    w = sv[1]
    g = sv[2]
    y = sv[3]
    acc = 0.0
    scale = 0.0
    for b in range(n):
        acc += x[b]
        z[b] = complex(np.cos(acc), np.sin(acc))
        gb = coef[o_gamma + b]
        db = coef[o_delta + b]
        g[b] = complex(-gb, db)
        w[b] = g[b]
        scale += np.sqrt(gb * gb + db * db)
    for p in range(n_pairs):
        i = pairs[p, 0]
        j = pairs[p, 1]
        q = complex(coef[p], coef[o_beta + p])
        scale += 2.0 * (abs(coef[p]) + abs(coef[o_beta + p]))
        w[i] += q * z[j]
        w[j] += q.conjugate() * z[i]
        hc[j, i] = q.conjugate()  # lower triangle: H_ji = conj(H_ij)
    scale /= n
    cost = coef[o_const]
    for b in range(n):
        cost += (z[b].conjugate() * (w[b] + g[b])).real  # e^T Q e + 2 b^T e
    lag = cost
    # Bound multipliers from the stationarity in u, g_u[a] = -mu_a sin(u_a - m_a),
    # with g_u[a] = sum_{b >= a} dE/dpsi_b and dE/dpsi_b = 2 Im(conj(z_b) w_b).
    gu = 0.0
    for a in range(n - 1, -1, -1):
        gu += 2.0 * (z[a].conjugate() * w[a]).imag
        mult[1, a] = 0.0
        if ranges[BOUNDED, a] == 0.0:
            continue
        d = x[a] - ranges[MID, a]
        if abs(d) < ranges[HALF, a] - act_tol:
            continue
        sd = np.sin(d)
        if abs(sd) > 1e-12 and -gu / sd > 0.0:
            mult[1, a] = -gu / sd
    for a in range(n):
        mu = mult[1, a]
        if mu == 0.0:
            continue
        lag += mu * (ranges[COS_HALF, a] - np.cos(x[a] - ranges[MID, a]))
        rot = 0.5 * mu * complex(ranges[COS_MID, a], -ranges[SIN_MID, a])  # mu / 2 exp(-i m)
        if a == 0:  # c_0(e) = Re(exp(-i m) z_0): linear (g is not needed any more)
            w[0] -= rot.conjugate()
        else:  # c_a(e) = Re(conj(z_{a-1}) exp(-i m) z_a): H_{a-1,a} -= mu/2 exp(-i m)
            hc[a, a - 1] -= rot.conjugate()
            w[a - 1] -= rot * z[a]
            w[a] -= rot.conjugate() * z[a - 1]
    # lambda cancels the normal part of the half gradient w of E - sum mu c.
    eps = eps_rel * scale + eps_abs
    for b in range(n):
        nb = z[b].real * z[b].real + z[b].imag * z[b].imag
        lb = -(z[b].conjugate() * w[b]).real / nb + eps
        mult[0, b] = lb
        hc[b, b] = lb
        w[b] += lb * z[b]
        lag += lb * (nb - 1.0)
    quad = _ldl_quad(hc, w, low, y, 0.1 * eps)
    if quad < 0.0:
        return cost, -np.inf
    return cost, lag - quad


@njit(cache=True, parallel=True)
def dual_bounds(u, problems, n_frames, n_patterns, pattern, alpha, beta, gamma, delta, const, pairs,
                ranges, act_tol, eps_rel, eps_abs, cost, lower, lam, mu, first_chunk, end_chunk):
    """Cost and dual lower bound of problems ``problems`` (K,) at ccw relative
    angles u (K, n), into ``cost`` and ``lower`` (K,).

    ``ranges`` is the :func:`range_table` of the joints (ccw); a joint within
    ``act_tol`` rad of its bound may carry a multiplier. The multipliers go
    to ``lam`` and ``mu`` (K, n) unless those have no rows.
    ``eps_rel * scale + eps_abs`` is added to every lambda (see
    :mod:`spinedesign.kinematics.certificate`). Chunks as in
    :func:`spinedesign.kinematics._kernels.solve`."""
    n_prob, n = u.shape
    block, n_coef = _sizes(n_prob, n, alpha.shape[1])
    keep = lam.shape[0] > 0
    for c in prange(end_chunk - first_chunk):
        chunk = first_chunk + c
        coef = np.empty(n_coef)
        hc = np.zeros((n, n), dtype=np.complex128)
        low = np.zeros((n, n), dtype=np.complex128)
        sv = np.zeros((4, n), dtype=np.complex128)
        mult = np.zeros((2, n))
        x = np.empty(n)
        for k in range(chunk * block, min(n_prob, (chunk + 1) * block)):
            _gather(k, problems, n_frames, n_patterns, pattern, alpha, beta, gamma, delta, const, coef)
            x[:] = u[k]
            e, lb = _dual_one(x, coef, pairs, ranges, act_tol, eps_rel, eps_abs, hc, low, sv, mult)
            cost[k] = e
            lower[k] = lb
            if keep:
                lam[k, :] = mult[0]
                mu[k, :] = mult[1]
