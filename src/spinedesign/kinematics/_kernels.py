"""Compiled per-frame kernels of the reduced chain cost (see :mod:`spinedesign.kinematics.angles`).

Each problem (one frame of one structure) has the cost, in counter-clockwise
relative angles u (absolute angles psi = cumsum(u))::

    E(psi) = const + 2 sum_p (alpha_p cos(psi_j - psi_i) - beta_p sin(psi_j - psi_i))
                   - 2 sum_b (gamma_b cos psi_b - delta_b sin psi_b)

over the pairs p = (i, j), i < j. The kernels evaluate it with its gradient
and Hessian and minimise it within box bounds by Newton steps on the
box-constrained quadratic model. They are compiled with numba and run in
parallel over problems; a problem's arithmetic is O(n^2) for n <= 8 joints.

Inner functions take a few packed scratch arrays rather than many separate
ones: every array argument of a compiled call costs reference counting, which
at this scale dominated the arithmetic.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from spinedesign.files import numba_cache

numba_cache.install()  # a damaged cache file is a miss, not a traceback

# Rows of the per-problem vector scratch ``vec`` (shape (N_VEC, n)).
_C, _S, _G, _G2, _D, _RHS, _SOL, _TRIAL = range(8)
N_VEC = 8
# Matrices of the per-problem scratch ``mat`` (shape (N_MAT, n, n)).
_H, _H2, _RED, _LOW = range(4)
N_MAT = 4
# Damping beyond this (relative to the Hessian's trace) leaves a projected
# gradient step of negligible length.
_MAX_DAMP = 1e8


@njit(cache=True, fastmath=True)
def _evaluate(u, coef, pairs, vec, mat, grad_row, hess_row, want):
    """Cost of one problem at u (n,).

    ``coef`` packs the problem's coefficients as
    ``[alpha (P), beta (P), gamma (n), delta (n), const]``. With ``want``
    the gradient goes to ``vec[grad_row]`` and the Hessian to
    ``mat[hess_row]``, both in u coordinates.
    """
    n = u.shape[0]
    n_pairs = pairs.shape[0]
    o_beta, o_gamma = n_pairs, 2 * n_pairs
    o_delta, o_const = o_gamma + n, o_gamma + 2 * n
    c = vec[_C]
    s = vec[_S]
    acc = 0.0
    for a in range(n):
        acc += u[a]
        c[a] = np.cos(acc)
        s[a] = np.sin(acc)
    e = coef[o_const]
    g = vec[grad_row]
    h = mat[hess_row]
    if want:
        h[:, :] = 0.0
    for a in range(n):
        ga = coef[o_gamma + a]
        da = coef[o_delta + a]
        un = ga * c[a] - da * s[a]
        e -= 2.0 * un
        if want:
            g[a] = 2.0 * (ga * s[a] + da * c[a])
            h[a, a] = 2.0 * un
    for p in range(n_pairs):
        i = pairs[p, 0]
        j = pairs[p, 1]
        cd = c[j] * c[i] + s[j] * s[i]
        sd = s[j] * c[i] - c[j] * s[i]
        al = coef[p]
        be = coef[o_beta + p]
        off = 2.0 * (al * cd - be * sd)
        e += off
        if want:
            dp = 2.0 * (-al * sd - be * cd)
            g[j] += dp
            g[i] -= dp
            h[i, j] = off
            h[j, i] = off
            h[i, i] -= off
            h[j, j] -= off
    if want:
        # psi = L u with L lower-triangular ones: g_u = L^T g, H_u = L^T H L.
        for a in range(n - 2, -1, -1):
            g[a] += g[a + 1]
            for b in range(n):
                h[a, b] += h[a + 1, b]
        for b in range(n - 2, -1, -1):
            for a in range(n):
                h[a, b] += h[a, b + 1]
    return e


@njit(cache=True)
def _cholesky_solve(a, rhs, x, low):
    """Solve a x = rhs for small symmetric a by Cholesky; False if a is not
    positive definite."""
    n = a.shape[0]
    scale = 0.0
    for i in range(n):
        scale = max(scale, abs(a[i, i]))
    for j in range(n):
        d = a[j, j]
        for m in range(j):
            d -= low[j, m] * low[j, m]
        if not d > 1e-12 * scale:
            return False
        low[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            v = a[i, j]
            for m in range(j):
                v -= low[i, m] * low[j, m]
            low[i, j] = v / low[j, j]
    for i in range(n):
        v = rhs[i]
        for m in range(i):
            v -= low[i, m] * x[m]
        x[i] = v / low[i, i]
    for i in range(n - 1, -1, -1):
        v = x[i]
        for m in range(i + 1, n):
            v -= low[m, i] * x[m]
        x[i] = v / low[i, i]
    return True


@njit(cache=True)
def _box_qp(x, bounds, vec, mat, hess_row, state, damp):
    """Newton step within the box: minimise ``g.d + d.H.d / 2`` subject to
    ``lo <= x + d <= hi`` by a primal active-set method (finite for a positive
    definite H). g is ``vec[_G]``, H is ``mat[hess_row]``, bounds is (2, n)
    and the step goes to ``vec[_D]``. ``state`` is -1 / +1 for a variable
    held at its lower / upper bound, 0 if free, on entry the previous active
    set and on return the new one. Returns False if a reduced matrix is not
    positive definite."""
    n = x.shape[0]
    lo = bounds[0]
    hi = bounds[1]
    g = vec[_G]
    d = vec[_D]
    rhs = vec[_RHS]
    sol = vec[_SOL]
    hess = mat[hess_row]
    red = mat[_RED]
    tr = 0.0
    for a in range(n):
        tr += abs(hess[a, a])
    if not tr > 0.0:
        tr = 1.0  # an all-zero Hessian (no marker observed on a moving link)
    for a in range(n):
        d[a] = 0.0
        # Start from the last active set where it still holds: it rarely
        # changes between Newton steps, and a wrong guess is released below.
        if state[a] < 0 and x[a] <= lo[a]:
            continue
        if state[a] > 0 and x[a] >= hi[a]:
            continue
        if x[a] <= lo[a] and g[a] > 0.0:
            state[a] = -1
        elif x[a] >= hi[a] and g[a] < 0.0:
            state[a] = 1
        else:
            state[a] = 0
    for _ in range(4 * n + 4):
        # Minimiser on the current face, with held variables at their bounds.
        for a in range(n):
            if state[a] != 0:
                d[a] = (lo[a] if state[a] < 0 else hi[a]) - x[a]
        for a in range(n):
            if state[a] != 0:
                rhs[a] = d[a]
                for b in range(n):
                    red[a, b] = 1.0 if a == b else 0.0
                continue
            v = -g[a]
            for b in range(n):
                if state[b] != 0:
                    v -= hess[a, b] * d[b]
                    red[a, b] = 0.0
                else:
                    red[a, b] = hess[a, b]
            red[a, a] += damp * tr
            rhs[a] = v
        if not _cholesky_solve(red, rhs, sol, mat[_LOW]):
            return False
        # Walk from the feasible d toward it; stop at the first bound in the way.
        frac = 1.0
        block = -1
        side = 0
        for a in range(n):
            if state[a] != 0:
                continue
            p = sol[a] - d[a]
            if p < 0.0 and x[a] + sol[a] < lo[a]:
                r = (lo[a] - x[a] - d[a]) / p
                if r < frac:
                    frac, block, side = r, a, -1
            elif p > 0.0 and x[a] + sol[a] > hi[a]:
                r = (hi[a] - x[a] - d[a]) / p
                if r < frac:
                    frac, block, side = r, a, 1
        for a in range(n):
            if state[a] == 0:
                d[a] += max(frac, 0.0) * (sol[a] - d[a])
        if block >= 0:
            state[block] = side
            continue
        # Optimal on this face; release the held variable that most wants in.
        worst = 0.0
        release = -1
        for a in range(n):
            if state[a] == 0:
                continue
            r = g[a]
            for b in range(n):
                r += hess[a, b] * d[b]
            pull = r * state[a]  # > 0: the model falls if a moves inward
            if pull > worst:
                worst, release = pull, a
        if release < 0:
            break
        state[release] = 0
    return True


@njit(cache=True)
def _gather(k, problems, n_frames, n_patterns, pattern, alpha, beta, gamma, delta, const, coef):
    """Pack the coefficients of problem ``problems[k]`` (= col * n_frames + t)
    into ``coef``; return its frame t."""
    q = problems[k]
    col = q // n_frames
    t = q - col * n_frames
    row = col * n_patterns + pattern[t]
    n_pairs = alpha.shape[1]
    n = gamma.shape[1] // (const.shape[1])
    for p in range(n_pairs):
        coef[p] = alpha[row, p]
        coef[n_pairs + p] = beta[row, p]
    o = 2 * n_pairs
    for a in range(n):
        coef[o + a] = gamma[t, col * n + a]
        coef[o + n + a] = delta[t, col * n + a]
    coef[o + 2 * n] = const[t, col]
    return t


@njit(cache=True)
def _newton(x, coef, pairs, bounds, vec, mat, state, max_iter, step_tol):
    """Minimise one problem from x (feasible), in place. Returns (energy,
    iterations, converged)."""
    n = x.shape[0]
    trial = vec[_TRIAL]
    e = _evaluate(x, coef, pairs, vec, mat, _G, _H, 1)
    # E is a difference of O(const) terms: below this it is rounding.
    slack = 1e-13 * abs(coef[coef.shape[0] - 1]) + 1e-300
    it = 0
    done = False
    floor = 0.0  # least damping for this step; raised after a failed line search
    while it < max_iter and not done:
        it += 1
        # Where the Hessian is not positive definite, or the step the box QP
        # returns on an indefinite model does not descend, add a growing
        # multiple of the identity (Nocedal & Wright, Alg. 3.3): the step then
        # follows negative curvature instead of crawling along a flat valley,
        # and at the largest damping it is a short projected-gradient step.
        damp = floor
        small = False
        slope = 0.0
        while True:
            if _box_qp(x, bounds, vec, mat, _H, state, damp):
                small = True
                slope = 0.0
                for a in range(n):
                    small = small and abs(vec[_D, a]) < step_tol
                    slope += vec[_G, a] * vec[_D, a]
                if small or slope < 0.0 or damp >= _MAX_DAMP:
                    break
            elif damp >= _MAX_DAMP:
                for a in range(n):  # cannot happen with a finite Hessian; stay put
                    vec[_D, a] = 0.0
                small = True
                break
            damp = 1e-8 if damp == 0.0 else damp * 10.0
        if small and slope <= 0.0:
            # A Newton step this small lands within rounding of the minimum
            # (quadratic convergence); its cost is the model's to O(|d|^3).
            quad = 0.0
            for a in range(n):
                for b in range(n):
                    quad += vec[_D, a] * mat[_H, a, b] * vec[_D, b]
                x[a] = min(max(x[a] + vec[_D, a], bounds[0, a]), bounds[1, a])
            e = e + slope + 0.5 * quad
            done = True
            break
        frac = 1.0
        accepted = False
        e_new = e
        for _ in range(30):
            for a in range(n):
                trial[a] = min(max(x[a] + frac * vec[_D, a], bounds[0, a]), bounds[1, a])
            # Derivatives at the trial point too: it is usually accepted.
            e_new = _evaluate(trial, coef, pairs, vec, mat, _G2, _H2, 0 if small else 1)
            if e_new <= e + 1e-4 * frac * slope + slack:
                accepted = True
                break
            frac *= 0.5
        if not accepted:
            if damp >= _MAX_DAMP or small:
                done = True  # not even a tiny gradient step descends: stationary to rounding
                break
            floor = max(damp * 100.0, 1e-6)
            continue
        floor = 0.0
        for a in range(n):
            x[a] = trial[a]
        e = e_new
        if small:
            done = True
        else:
            vec[_G, :] = vec[_G2, :]
            mat[_H, :, :] = mat[_H2, :, :]
    return e, it, done


@njit(cache=True)
def n_chunks(n_prob):
    """How many chunks ``n_prob`` problems are split into (warm starts and
    scratch arrays are per chunk)."""
    return min(n_prob, 256)


@njit(cache=True)
def _sizes(n_prob, n, n_alpha):
    """Problems per chunk, and the length of one problem's coefficient vector."""
    return (n_prob + n_chunks(n_prob) - 1) // max(n_chunks(n_prob), 1), 2 * n_alpha + 2 * n + 1


@njit(cache=True)
def _scratch(n, n_coef):
    """One chunk's work arrays: vectors, matrices and coefficients of its problems."""
    return np.zeros((N_VEC, n)), np.zeros((N_MAT, n, n)), np.empty(n_coef)


@njit(cache=True, parallel=True)
def solve(u, problems, n_frames, n_patterns, pattern, alpha, beta, gamma, delta, const, bounds, pairs,
          max_iter, step_tol, segment, converged, iterations, energy, first_chunk, end_chunk):
    """Minimise problems ``problems`` (K,) from u (K, n), in place, within
    ``bounds`` (2, n).

    A problem has converged when its Newton step moves no angle more than
    ``step_tol`` or when no step lowers the cost beyond rounding. Warm start
    across frames: when problem k - 1 is the previous frame of the same chain
    and ``segment`` (T,) puts both in one trial, problem k starts from
    whichever costs less of u[k] and the previous optimum (linearly
    extrapolated from the two previous optima when both are at hand).
    Fills converged (K,) bool, iterations (K,) int and energy (K,).

    The problems are split into :func:`n_chunks` chunks (warm starts stay
    within one); a call solves chunks ``first_chunk`` to ``end_chunk - 1``,
    so that the caller can split the work into several calls, with the same
    results, and answer a signal between them."""
    n_prob, n = u.shape
    block, n_coef = _sizes(n_prob, n, alpha.shape[1])
    for c in prange(end_chunk - first_chunk):
        chunk = first_chunk + c
        vec, mat, coef = _scratch(n, n_coef)
        state = np.zeros(n, dtype=np.int64)
        x = np.empty(n)
        prev = np.empty(n)
        prev2 = np.empty(n)
        guess = np.empty(n)
        for k in range(chunk * block, min(n_prob, (chunk + 1) * block)):
            t = _gather(k, problems, n_frames, n_patterns, pattern, alpha, beta, gamma, delta, const, coef)
            for a in range(n):
                x[a] = min(max(u[k, a], bounds[0, a]), bounds[1, a])
            if k > chunk * block and problems[k - 1] == problems[k] - 1 and t > 0 and segment[t] == segment[t - 1]:
                # Frames follow each other closely: the previous optima,
                # extrapolated linearly when two are at hand, are usually the
                # better start (and keep the solution on one branch through a
                # motion).
                if k > chunk * block + 1 and problems[k - 2] == problems[k] - 2 and segment[t - 1] == segment[t - 2]:
                    for a in range(n):
                        guess[a] = min(max(2.0 * prev[a] - prev2[a], bounds[0, a]), bounds[1, a])
                else:
                    guess[:] = prev
                if _evaluate(guess, coef, pairs, vec, mat, _G, _H, 0) < _evaluate(x, coef, pairs, vec, mat, _G, _H, 0):
                    x[:] = guess
            e, it, ok = _newton(x, coef, pairs, bounds, vec, mat, state, max_iter, step_tol)
            u[k, :] = x
            prev2[:] = prev
            prev[:] = x
            converged[k] = ok
            iterations[k] = it
            energy[k] = e


@njit(cache=True, parallel=True)
def energies(u, problems, n_frames, n_patterns, pattern, alpha, beta, gamma, delta, const, pairs, out,
             first_chunk, end_chunk):
    """Cost of problems ``problems`` (K,) at u (K, n), into ``out`` (K,), for
    the chunks ``first_chunk`` to ``end_chunk - 1`` (see :func:`solve`)."""
    n_prob, n = u.shape
    block, n_coef = _sizes(n_prob, n, alpha.shape[1])
    for c in prange(end_chunk - first_chunk):
        chunk = first_chunk + c
        vec, mat, coef = _scratch(n, n_coef)
        x = np.empty(n)
        for k in range(chunk * block, min(n_prob, (chunk + 1) * block)):
            _gather(k, problems, n_frames, n_patterns, pattern, alpha, beta, gamma, delta, const, coef)
            x[:] = u[k]
            out[k] = _evaluate(x, coef, pairs, vec, mat, _G, _H, 0)
