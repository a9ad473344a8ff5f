"""Design mode: the solvers of the whole-trajectory problem.

This module owns how the problem of :mod:`spinedesign.modes.design.statement`
is solved; each solver returns a :class:`Solution` (geometry in metres, angles
in radians, the objective in m^2 unless it says otherwise), which
:mod:`spinedesign.modes.design.fit` scores and reports. Three solvers:

* ``schur-gn`` (:func:`solve_schur`, the default): variable projection with
  Levenberg-Marquardt damped Newton steps on the geometry, exploiting the
  bundle-adjustment structure. Each frame's angle block is eliminated (a
  batched n x n solve) and the geometry step is a small QP in the Schur
  complement with the linear band constraints and the min-link constraint
  linearised at the current centres (``u . (c_{a+1} - c_a) >= L`` with ``u``
  the current unit direction, which implies the true constraint). The QP
  eliminates the unconstrained shape and solves the 2n centre coordinates
  exactly with a dense primal active-set method (:func:`dense_qp`, numpy).
  Angle bounds are handled by projection with an active set. Every
  derivative is the chain's exact Hessian and gradient from CasADi
  (:func:`frame_kernel`, compiled to C), checked against finite differences
  in the tests.
* ``ipopt`` (:func:`solve_ipopt`): the CasADi NLP over one SX function per
  frame, mapped over the frames, with the exact Hessian of its Lagrangian
  assembled from per-frame blocks. It is needed for the options that couple
  frames (smoothness, maximum speed), and it is the baseline of the
  benchmarks.
* the worst-trial objective (:func:`solve_worst_trial`): multiplicative
  weights on the trials around ``schur-gn``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from spinedesign.errors import SolverError
from spinedesign.kinematics.angles import SolverOptions, fit_chains
from spinedesign.kinematics.chain import Chain, Structure
from spinedesign.modes.design._compiled import BufferCall, compiled
from spinedesign.modes.design._schur_kernels import schur_accumulate
from spinedesign.modes.design.statement import (Bands, DesignOptions, ParameterLayout, casadi_problem,
                                                frame_residual, squared_errors)
from spinedesign.study.fitdata import FitData

# Frames per call of the compiled derivative blocks, mapped serially. Measured
# on the bundled study (6,115 frames, 4 joints, 2 cores): building map(2048)
# takes ~55 ms per structure and map(256) ~3 ms; a pass over the frames takes
# 4.7 ms in blocks of 2048 and 3.4 ms in blocks of 256 (the rows stay in
# cache for the elimination), and a 2-thread map is slower at any block size
# (the angle fits and numba already use both cores).
_CHUNK = 256


@dataclass(frozen=True)
class Solution:
    """What a solver found, before it is scored and reported.

    ``chain`` holds the centres and shape (metres), ``q`` the angles (T, n),
    rad; ``objective`` is the solver's own (m^2, or IPOPT's scaled mm^2 per
    sample); ``hess`` the reduced Hessian in theta for the centres'
    uncertainty, or None to compute it from ``chain`` and ``q``.
    """

    chain: Chain
    q: np.ndarray
    objective: float
    iterations: int
    status: str
    solver: str
    hess: np.ndarray | None
    elapsed_s: float


# --------------------------------------------------------------------------- #
# IPOPT on the CasADi statement.
# --------------------------------------------------------------------------- #
def solve_ipopt(structure: Structure, data: FitData, rest: np.ndarray, options: DesignOptions,
                start: Chain, q0: np.ndarray, rate_hz: float | None = None,
                ipopt: dict | None = None) -> Solution:
    """Solve :func:`~spinedesign.modes.design.statement.casadi_problem` with
    IPOPT (exact Hessian) from ``start``."""
    import casadi as ca

    t0 = time.perf_counter()
    layout = ParameterLayout.of(structure, data.n_frames)
    nlp, bounds, _ = casadi_problem(structure, data, rest, options, rate_hz)
    hess_lag = nlp.pop("hess_lag")
    opts = {"hess_lag": hess_lag, "ipopt.print_level": 0, "print_time": 0, "ipopt.tol": 1e-9, "ipopt.max_iter": 1000,
            "ipopt.sb": "yes", "ipopt.bound_relax_factor": 0.0, "ipopt.mu_strategy": "adaptive",
            **(ipopt or {})}
    solver = ca.nlpsol("design", "ipopt", nlp, opts)
    x0 = layout.pack(start.centres, start.shape, np.clip(q0, options.joint_lo_rad, options.joint_hi_rad))
    sol = solver(x0=x0, **bounds)
    stats = solver.stats()
    centres, shape, q = layout.unpack(np.asarray(sol["x"]).ravel())
    status = "converged" if stats["success"] else f"ipopt: {stats['return_status']}"
    chain = Chain(structure, centres.copy(), shape.copy())
    return Solution(chain, q, float(sol["f"]), int(stats["iter_count"]), status, "ipopt", None,
                    time.perf_counter() - t0)


# --------------------------------------------------------------------------- #
# The structured Gauss-Newton solver.
# --------------------------------------------------------------------------- #
COMPILE_FROM_FRAMES = 3000  # below this, CasADi's virtual machine is cheaper than compiling


@lru_cache(maxsize=256)
def frame_kernel(structure: Structure, compile_c: bool = True):
    """The per-frame derivative blocks of the design problem, from CasADi.

    One SX function of a frame's angles q (n), the geometry theta (P), the
    markers y (2M: x0, y0, x1, ...) and the weights w (M) gives, for the
    weighted residual ``e`` of
    :func:`~spinedesign.modes.design.statement.frame_residual`::

        [vec(H_qq), vec([H_qt  g_q]), nonzeros(H_tt), g_t]

    with ``H`` the exact Hessian and ``g`` the gradient of ``1/2 |e|^2``.

    It is compiled (see :mod:`spinedesign.modes.design._compiled`) and mapped serially
    over blocks of ``_CHUNK`` frames. Returns ``(call, pattern)`` with the
    row and column indices of the ``H_tt`` nonzeros.
    """
    import casadi as ca

    n, m = structure.n_joints, structure.n_markers
    p_dim = ParameterLayout.of(structure).n_geometry
    q, th = ca.SX.sym("q", n), ca.SX.sym("theta", p_dim)
    y, w = ca.SX.sym("y", 2 * m), ca.SX.sym("w", m)
    e = frame_residual(structure)(q, th, y, w)
    # Exact second derivatives of 1/2 |e|^2: near the optimum the Gauss-Newton
    # matrix alone converges only linearly along the weakly determined
    # directions of the centres, where the residual curvature matters.
    half = 0.5 * ca.sumsqr(e)
    hess, grad = ca.hessian(half, ca.vertcat(q, th))
    h_qq, h_qt, h_tt = hess[:n, :n], hess[:n, n:], hess[n:, n:]
    g_q, g_t = grad[:n], grad[n:]
    rows, cols = h_tt.sparsity().get_triplet()
    out = ca.vertcat(ca.vec(ca.densify(h_qq)), ca.vec(ca.densify(ca.horzcat(h_qt, g_q))),
                     ca.vertcat(*h_tt.nonzeros()), ca.densify(g_t))
    tag = "s" + "_".join(map(str, structure.starts)) + f"_m{m}"
    frame = ca.Function(f"design_frame_{tag}", [q, th, y, w], [out])
    if compile_c:
        frame = compiled(frame)
    qs, ths = ca.MX.sym("Q", n, _CHUNK), ca.MX.sym("theta", p_dim)
    ys, ws = ca.MX.sym("Y", 2 * m, _CHUNK), ca.MX.sym("W", m, _CHUNK)
    mapped = ca.Function("design_block", [qs, ths, ys, ws], [frame.map(_CHUNK)(qs, ths, ys, ws)])
    return BufferCall(mapped), (np.asarray(rows, dtype=int), np.asarray(cols, dtype=int))


class _Model:
    """The design problem of one structure on one data set, for the solver.

    ``theta`` is the geometry of :class:`ParameterLayout`:
    ``[c_1x, c_1y, ..., c_nx, c_ny, r_0x, r_0y, ..., r_(M-1)y]``, metres.
    Derivatives come from :func:`frame_kernel`; the cost from the chain's
    forward kinematics (scored by the per-frame fit).
    """

    def __init__(self, structure: Structure, data: FitData, rest: np.ndarray, options: DesignOptions,
                 trial_weight: np.ndarray | None = None):
        self.s = structure
        self.layout = ParameterLayout.of(structure)
        self.n, self.m = structure.n_joints, structure.n_markers
        self.p = self.layout.n_geometry
        self.rest = rest
        self.rho = options.shape_weight * data.n_frames
        self.lo, self.hi = options.joint_lo_rad, options.joint_hi_rad
        self.kernel, self.pattern = frame_kernel(structure, data.n_frames >= COMPILE_FROM_FRAMES)
        t = data.n_frames
        padded = -(-t // _CHUNK) * _CHUNK
        self.y_rows = np.zeros((padded, 2 * self.m))
        self.y_rows[:t] = data.xy0.reshape(t, 2 * self.m)
        self.w_rows = np.zeros((padded, self.m))
        self.w_rows[:t] = data.weights
        self.trial_weight = np.ones(len(data.trial_names)) if trial_weight is None else trial_weight
        # A trial's weight scales every residual of its frames; the per-frame
        # angle optima do not change, only the geometry's balance.
        self.w_rows[:t] *= np.sqrt(self.trial_weight[data.trial_of_frame])[:, None]

    def split(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.layout.split_geometry(theta)

    def chain(self, theta: np.ndarray) -> Chain:
        c, r = self.split(theta)
        return Chain(self.s, c.copy(), r.copy())

    def prior(self, theta: np.ndarray) -> float:
        """The shape prior's share of the objective, m^2."""
        return self.rho * float(((self.split(theta)[1] - self.rest) ** 2).sum())

    def normal_equations(self, q: np.ndarray, theta: np.ndarray):
        """The Newton system of the reduced cost at angles ``q`` that are
        optimal for ``theta``: the Schur complement ``S`` of the angle blocks
        in the exact Hessian, the gradient ``s`` in theta, the per-frame
        back-substitution ``K`` (T, n, P+1) and the free mask of the angles
        (T, n). Angles at a bound whose gradient points out of the box are
        held there."""
        n, pdim, t_all = self.n, self.p, len(q)
        ngram = len(self.pattern[0])
        gram = np.zeros(ngram)
        s_aug = np.zeros((pdim, pdim + 1))  # [S  s]
        b_buf = np.empty((_CHUNK * n, pdim))
        k_all = np.empty((t_all, n, pdim + 1))
        free_all = np.empty((t_all, n), dtype=bool)
        q_pad = np.zeros((len(self.y_rows), n))
        q_pad[:t_all] = q
        for lo in range(0, t_all, _CHUNK):
            hi = min(lo + _CHUNK, t_all)
            out = self.kernel(q_pad[lo:lo + _CHUNK], theta, self.y_rows[lo:lo + _CHUNK], self.w_rows[lo:lo + _CHUNK])[0]
            # Per frame (numba, see _schur_kernels): hold the angles at an
            # active bound, K = H_qq^-1 [H_qt g_q], S -= H_tq K_t, s -= H_tq K_g,
            # and sum the H_tt nonzeros and g_t.
            schur_accumulate(out[:hi - lo], q_pad[lo:hi], float(self.lo), float(self.hi), n, pdim, ngram,
                             s_aug, gram, b_buf, k_all[lo:hi], free_all[lo:hi])
        s_mat, s_vec = s_aug[:, :pdim].copy(), s_aug[:, pdim].copy()
        np.add.at(s_mat, self.pattern, gram)
        r_block = self.layout.shape
        _, r = self.split(theta)
        s_mat[r_block, r_block] += self.rho * np.eye(2 * self.m)
        s_vec[r_block] += self.rho * (r - self.rest).ravel()
        return 0.5 * (s_mat + s_mat.T), s_vec, k_all, free_all

    def reduced_hessian(self, q: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """The Hessian of the cost in theta with the angles re-optimised (for
        the centres' uncertainty)."""
        return self.normal_equations(q, theta)[0]


class _GeometryQP:
    """The geometry step ``min 1/2 d'Sd + s'd`` s.t. ``G (theta + d) >= h``.

    Only the centres are constrained, so the unconstrained shape is
    eliminated first (a second Schur complement) and the QP in the 2n (<= 8)
    centre coordinates is solved exactly by a primal active-set method
    (:func:`dense_qp`). Measured: CasADi's qrqp fails at the degenerate band
    corners, OSQP needs 10^5 iterations for an exact active set there, and
    qpOASES prints a banner into the command line's output.
    """

    def __init__(self, layout: ParameterLayout, bands: Bands, min_link_m: float):
        self.layout = layout
        self.n, self.min_link = layout.n_joints, min_link_m
        self.g, self.h = bands.linear(2 * layout.n_joints)
        self.link_lam: np.ndarray | None = None  # min-link multipliers of the last step

    def constraints(self, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Band rows and min-link rows linearised at ``centres`` (row-major)."""
        c = centres.reshape(self.n, 2)
        rows, h = [self.g], [self.h]
        for a in range(self.n - 1):
            v = c[a + 1] - c[a]
            u = v / max(np.linalg.norm(v), 1e-12)
            row = np.zeros(2 * self.n)
            row[self.layout.centre(a)], row[self.layout.centre(a + 1)] = -u, u
            rows.append(row[None, :])
            h.append(np.array([self.min_link]))
        return np.vstack(rows), np.concatenate(h)

    def step(self, s_mat: np.ndarray, s_vec: np.ndarray, theta: np.ndarray) -> np.ndarray:
        c, r = self.layout.centres, self.layout.shape
        g, h = self.constraints(theta[c])
        slack = g @ theta[c] - h
        bent = self.link_lam is not None and bool(np.any(self.link_lam > 0))
        if not bent:
            try:
                d = np.linalg.solve(s_mat, -s_vec)
            except np.linalg.LinAlgError:
                raise SolverError("singular geometry step") from None
            if np.all(g @ d[c] + slack >= -1e-12):
                self.link_lam = None
                return d
        scc, scr, srr = s_mat[c, c], s_mat[c, r], s_mat[r, r]
        elim = np.linalg.solve(srr, np.c_[scr.T, s_vec[r]])
        h_c = scc - scr @ elim[:, :-1]
        g_c = s_vec[c] - scr @ elim[:, -1]
        if bent:
            # SQP: the Lagrangian's Hessian includes the curvature of the
            # active min-link circles; with only their tangents the centres
            # would creep along the circle at a linear rate.
            curved = h_c - self._link_curvature(theta[c])
            if _positive_definite(curved):
                h_c = curved
        unit = np.sqrt(np.abs(np.diag(h_c))) + 1e-300  # scale the centres to a well-conditioned QP
        x, lam = dense_qp(h_c / np.outer(unit, unit), g_c / unit, g / unit[None, :], -slack)
        d_c = x / unit
        if np.min(g @ d_c + slack) < -1e-9:
            raise SolverError("geometry QP: the step leaves the feasible set")
        self.link_lam = lam[len(self.h):]
        d_r = -(elim[:, -1] + elim[:, :-1] @ d_c)
        return self.layout.pack_geometry(d_c, d_r)

    def _link_curvature(self, centres: np.ndarray) -> np.ndarray:
        """``sum_a lambda_a * Hessian of |c_(a+1) - c_a|`` in the centres."""
        c = centres.reshape(self.n, 2)
        out = np.zeros((2 * self.n, 2 * self.n))
        for a, lam in enumerate(self.link_lam):
            if lam <= 0:
                continue
            v = c[a + 1] - c[a]
            dist = np.linalg.norm(v)
            u = v / dist
            kk = lam * (np.eye(2) - np.outer(u, u)) / dist
            i, j = self.layout.centre(a), self.layout.centre(a + 1)
            out[i, i] += kk
            out[j, j] += kk
            out[i, j] -= kk
            out[j, i] -= kk
        return out


def solve_schur(structure: Structure, data: FitData, rest: np.ndarray, options: DesignOptions,
                start: Chain, q0: np.ndarray, trial_weight: np.ndarray | None = None) -> Solution:
    """Solve the frame-separable design problem (see the module docstring).

    Variable projection: the angles are always the exact per-frame optimum
    for the current geometry (the compiled box-constrained Newton solver of
    :mod:`spinedesign.kinematics.angles`, warm-started), and the geometry takes damped
    Newton steps on that reduced cost, whose Hessian is the Schur
    complement of the angle blocks in the exact Hessian (angles at an active
    bound held; negative curvature flipped), damped Levenberg-Marquardt style
    when a step fails to descend. The objective is m^2, each trial's share
    weighted by ``trial_weight``.
    """
    t0 = time.perf_counter()
    model = _Model(structure, data, rest, options, trial_weight)
    bands = Bands.of(structure, rest, options.max_depth_m)
    qp = _GeometryQP(model.layout, bands, options.min_link_m)
    lo, hi = options.constraints.joint_bounds(structure.n_joints)
    inner = SolverOptions()

    def angles(theta: np.ndarray, guess: np.ndarray) -> tuple[np.ndarray, float]:
        """The optimal angles for ``theta`` and the objective there (the
        per-frame fit scores itself with the chain's forward kinematics)."""
        fit = fit_chains([model.chain(theta)], data, lo, hi, inner, start_q=guess)[0]
        return fit.q, float(fit.trial_sse_m2 @ model.trial_weight) + model.prior(theta)

    theta = model.layout.pack_geometry(start.centres, start.shape)
    q, cost = angles(theta, np.asarray(q0, dtype=float))
    mu, status, it = 0.0, "max_iter", 0
    s_mat = s_vec = k = free = None
    for it in range(1, options.max_iter + 1):
        if s_mat is None:
            s_mat, s_vec, k, free = model.normal_equations(q, theta)
            if not _positive_definite(s_mat):
                # Away from the optimum an over-jointed structure's reduced
                # cost can curve down: flip the negative curvature (the
                # step then still descends) rather than damp every direction.
                lam, vec = np.linalg.eigh(s_mat)
                s_mat = (vec * np.maximum(np.abs(lam), 1e-9 * np.abs(lam).max())) @ vec.T
            scale = np.abs(np.diag(s_mat)) + 1e-12 * np.abs(np.diag(s_mat)).max()
        damped = s_mat + mu * np.diag(scale)
        d_theta = qp.step(damped, s_vec, theta)
        guess = np.clip(q - (k[..., -1] + k[..., :-1] @ d_theta) * free, options.joint_lo_rad, options.joint_hi_rad)
        th_new = theta + d_theta
        q_new, new = angles(th_new, guess)
        if new <= cost:
            gain = cost - new
            q, theta, cost = q_new, th_new, new
            s_mat = None
            mu = mu / 10.0 if mu > 1e-8 else 0.0
            if gain <= options.rel_tol * cost or np.abs(d_theta).max() < 1e-10:
                status = "converged"
                break
        else:
            mu = max(mu * 10.0, 1e-8)
            if mu > 1e8:
                status = "converged"  # no descent at any damping: a stationary point
                break
    chain = model.chain(theta)
    hess = model.reduced_hessian(q, theta)
    return Solution(chain, q, cost, it, status, "schur-gn", hess, time.perf_counter() - t0)


def solve_worst_trial(structure: Structure, data: FitData, rest: np.ndarray, options: DesignOptions,
                      start: Chain, q0: np.ndarray, rounds: int = 40, rate: float = 4.0) -> Solution:
    """Minimise the worst trial's mean squared error by multiplicative
    weights on the trials: each round solves the weighted sum exactly
    (:func:`solve_schur`, warm-started) and raises the weight of the trials
    whose error is near the worst. Returns the round with the lowest worst
    error; ``objective`` is that error, m^2. A heuristic for the minimax,
    not a certificate: ``status`` says whether the last rounds stopped
    improving it (by < 0.01 %)."""
    t0 = time.perf_counter()
    k = len(data.trial_names)
    samples = np.bincount(data.trial_of_frame, data.observed.sum(1), minlength=k).astype(float)
    active = samples > 0
    share = np.where(active, 1.0, 0.0)
    share /= share.sum()
    best, stalled, its = None, 0, 0
    chain, q = start, q0
    for _ in range(rounds):
        weight = np.where(active, share * samples.sum() / np.maximum(samples, 1), 0.0)
        sol = solve_schur(structure, data, rest, options, chain, q, weight)
        its += sol.iterations
        trial_sse = np.bincount(data.trial_of_frame, squared_errors(sol.chain, sol.q, data).sum(1), minlength=k)
        mse = np.where(active, trial_sse / np.maximum(samples, 1), 0.0)
        worst = float(mse.max())
        if best is None or worst < best.objective * (1 - 1e-4):
            stalled = 0
        else:
            stalled += 1
        if best is None or worst < best.objective:
            best = replace(sol, objective=worst)
        if stalled >= 3:
            break
        chain, q = sol.chain, sol.q
        share = share * np.exp(rate * (mse / worst - 1.0))
        share = np.where(active, share, 0.0) / share[active].sum()
    status = "converged" if stalled >= 3 and best.status == "converged" else "max_iter"
    return replace(best, iterations=its, status=status, solver="schur-gn, multiplicative trial weights",
                   elapsed_s=time.perf_counter() - t0)


def dense_qp(h: np.ndarray, g: np.ndarray, a: np.ndarray, b: np.ndarray,
             max_iter: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """``argmin 1/2 x'hx + g'x`` s.t. ``a x >= b`` for positive definite ``h``,
    from the feasible point x = 0 (``b <= 0``): the primal active-set method
    (Nocedal & Wright, Alg. 16.3). Returns x and the multipliers (>= 0)."""
    n = len(g)
    x = np.zeros(n)
    work: list[int] = []
    for _ in range(max_iter):
        grad = h @ x + g
        if work:
            # The step stays exactly in the null space of the active rows
            # (an SVD basis), so that dependent rows at a vertex do no harm.
            aw = a[work]
            _, sv, vt = np.linalg.svd(aw)
            rank = int((sv > 1e-10 * sv.max()).sum())
            z = vt[rank:].T
        else:
            aw, z = np.zeros((0, n)), np.eye(n)
        p = z @ np.linalg.solve(z.T @ h @ z, -z.T @ grad) if z.shape[1] else np.zeros(n)
        if np.abs(p).max(initial=0.0) <= 1e-14 * (1 + np.abs(x).max(initial=0.0)):
            if not work:
                return x, np.zeros(len(b))
            lam = np.linalg.lstsq(aw.T, h @ p + grad, rcond=None)[0]
            if lam.min() >= -1e-12:
                full = np.zeros(len(b))
                full[work] = lam
                return x, full
            work.pop(int(np.argmin(lam)))
            continue
        ap = a @ p
        slack = a @ x - b
        alpha, block = 1.0, -1
        for i in np.flatnonzero(ap < -1e-300):
            if i in work:
                continue
            step = max(slack[i], 0.0) / -ap[i]
            if step < alpha:
                alpha, block = step, int(i)
        x = x + alpha * p
        if block >= 0:
            work.append(block)
        elif len(work) == 0:
            return x, np.zeros(len(b))  # the unconstrained minimiser is feasible
    raise SolverError("geometry QP: active-set iterations exhausted")


def _positive_definite(a: np.ndarray) -> bool:
    try:
        np.linalg.cholesky(a)
        return True
    except np.linalg.LinAlgError:
        return False
