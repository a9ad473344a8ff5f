"""Design mode: the whole-trajectory fit of one structure with free geometry.

Decision variables
------------------
* the geometry ``theta`` shared by every frame, trial and subject: the joint
  centres ``c_a`` (n x 2) anywhere in the sagittal plane within their bands,
  and the link shape ``r_i`` (M x 2), the place of every virtual marker on its
  link, pulled toward the measured rest posture ``R``;
* the joint angles ``q_t`` (n) of every frame, within the joint range.

Objective (metres squared)::

    sum_t sum_i w_ti |p_i(q_t, theta) - y_ti|^2  +  rho * sum_i |r_i - R_i|^2
        [+ lambda * l^2 * sum_t |q_{t+1} - q_t|^2]

with ``w_ti`` = 0 for a missing sample, ``rho = shape_weight * n_frames`` and
``l`` the spine length of ``R``. The prior also fixes the angle gauge: with
free shapes, turning every link above joint a about ``c_a`` and shifting
``q_a`` back changes no marker, so "zero at the rest posture" needs it.

Hard constraints
----------------
* every angle within ``[lo, hi]`` (forward positive, relative to the lower link);
* joint a, whose link starts at marker ``g``, has its centre in the band
  between rest markers ``g-1`` and ``g``: along the segment between them and
  from the marker line to ``max_depth`` in front of it (into the body);
* consecutive centres at least ``min_link`` apart;
* optionally ``|q_{t+1} - q_t| * rate <= max_speed`` within each trial.

The problem is stated once in CasADi (:func:`casadi_problem`) from the chain's
kinematics. Two solvers take it:

* ``schur-gn`` (the default): Levenberg-Marquardt Gauss-Newton on all
  variables at once, exploiting the bundle-adjustment structure. Each frame's
  angle block is eliminated (a batched n x n solve) and the geometry step is a
  small QP (OSQP through CasADi) in the Schur complement with the linear
  band constraints and the min-link constraint linearised at the current
  centres (``u . (c_{a+1} - c_a) >= L`` with ``u`` the current unit direction,
  which implies the true constraint). Angle bounds are handled by projection
  with an active set. Every derivative is the chain's analytic Jacobian,
  checked against CasADi and finite differences in the tests.
* ``ipopt``: the CasADi NLP over one SX function per frame, mapped over the
  frames, with the exact Hessian of its Lagrangian assembled from per-frame
  blocks. It is needed for the options that couple frames (smoothness,
  maximum speed), and it is the baseline of the benchmarks.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Literal

import numpy as np

from spinedesign.kinematics.chain import Chain, Structure, casadi_structure_forward, forward
from spinedesign.errors import InfeasibleError, SolverError
from spinedesign.kinematics.angles import ErrorSummary, FitData, SolverOptions, fit_chains

log = logging.getLogger(__name__)

_CHUNK = 2048  # frames per call of the compiled derivative blocks


@dataclass(frozen=True)
class DesignOptions:
    """Constraints and settings of the design fit, SI units.

    Attributes
    ----------
    min_link_m : float
        Minimum distance between consecutive joint centres.
    joint_lo_rad, joint_hi_rad : float
        Joint range, forward positive, zero at the rest posture.
    max_depth_m : float
        How far in front of the marker line (into the body) a centre may lie.
    max_speed_rad_s : float | None
        Maximum joint speed within a trial; None for no limit.
    smooth_weight : float
        Weight ``lambda`` of the temporal-smoothness term (0 for none).
    shape_weight : float
        Weight of the shape prior per frame: ``rho = shape_weight * n_frames``.
    objective : "sum" or "worst_trial"
        Sum of squares over every sample, or the worst trial's mean square
        (:func:`solve_worst_trial`; not with options that couple frames).
    solver : "auto", "schur-gn" or "ipopt"
        ``auto`` takes ``schur-gn`` unless an option couples frames.
    max_iter : int
        Iterations of the Gauss-Newton solver.
    rel_tol : float
        It stops when an accepted step lowers the objective by less than this
        fraction and moves no angle or centre appreciably.
    """

    min_link_m: float = 0.1
    joint_lo_rad: float = float(np.deg2rad(-3.0))
    joint_hi_rad: float = float(np.deg2rad(17.0))
    max_depth_m: float = 0.08
    max_speed_rad_s: float | None = None
    smooth_weight: float = 0.0
    shape_weight: float = 0.01
    objective: Literal["sum", "worst_trial"] = "sum"
    solver: Literal["auto", "schur-gn", "ipopt"] = "auto"
    max_iter: int = 200
    rel_tol: float = 1e-10

    @property
    def backend(self) -> str:
        if self.solver != "auto":
            return self.solver
        coupled = self.smooth_weight > 0 or self.max_speed_rad_s is not None
        return "ipopt" if coupled else "schur-gn"


# --------------------------------------------------------------------------- #
# Geometry bands: the linear constraints on the centres.
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class Bands:
    """Each joint's band in the rest posture, metres.

    Joint a's centre is ``origin[a] + s * tangent[a] + d * normal[a]`` with
    ``0 <= s <= length[a]`` and ``0 <= d <= max_depth``; ``normal`` points
    forward (into the body).
    """

    origin: np.ndarray  # (n, 2): rest marker g-1
    tangent: np.ndarray  # (n, 2): unit, up the spine
    normal: np.ndarray  # (n, 2): unit, forward
    length: np.ndarray  # (n,)
    max_depth_m: float

    @classmethod
    def of(cls, structure: Structure, rest: np.ndarray, max_depth_m: float) -> "Bands":
        lower = rest[[g - 1 for g in structure.starts]]
        upper = rest[list(structure.starts)]
        seg = upper - lower
        length = np.linalg.norm(seg, axis=1)
        if np.any(length <= 0):
            raise ValueError("two consecutive rest markers coincide")
        tangent = seg / length[:, None]
        normal = np.c_[tangent[:, 1], -tangent[:, 0]]  # clockwise: forward for an upright back
        return cls(lower, tangent, normal, length, float(max_depth_m))

    def local(self, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Along (s) and depth (d) coordinates of centres (n, 2), metres."""
        rel = centres - self.origin
        return (rel * self.tangent).sum(1), (rel * self.normal).sum(1)

    def point(self, along_frac: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        """Centres at fractions of each segment and depths, (n, 2)."""
        return (self.origin + (np.asarray(along_frac) * self.length)[:, None] * self.tangent
                + np.asarray(depth_m)[:, None] * self.normal)

    def linear(self, n_theta: int) -> tuple[np.ndarray, np.ndarray]:
        """Rows ``G theta >= h`` of the band constraints (theta starts with
        the centres, row-major): along >= 0, along <= length, depth >= 0 and
        depth <= max_depth for each joint."""
        n = len(self.length)
        rows, h = [], []
        for a in range(n):
            for vec, sign, bound in ((self.tangent[a], 1, 0.0), (self.tangent[a], -1, -self.length[a]),
                                     (self.normal[a], 1, 0.0), (self.normal[a], -1, -self.max_depth_m)):
                g = np.zeros(n_theta)
                g[2 * a:2 * a + 2] = sign * vec
                rows.append(g)
                h.append(bound + sign * float(vec @ self.origin[a]))
        return np.array(rows).reshape(-1, n_theta), np.array(h)


def link_feasible(structure: Structure, rest: np.ndarray, options: DesignOptions) -> bool:
    """Whether the min-link constraint can be met between every pair of
    consecutive bands (a necessary condition, exact for 2 joints): the largest
    distance between two bands is reached at their corners."""
    bands = Bands.of(structure, rest, options.max_depth_m)
    corners = np.stack([bands.point(np.full(structure.n_joints, s), np.full(structure.n_joints, d))
                        for s in (0.0, 1.0) for d in (0.0, options.max_depth_m)], axis=1)  # (n, 4, 2)
    for a in range(structure.n_joints - 1):
        gap = np.linalg.norm(corners[a][:, None, :] - corners[a + 1][None, :, :], axis=-1).max()
        if gap < options.min_link_m - 1e-12:
            return False
    return True


# --------------------------------------------------------------------------- #
# Results.
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class DesignFit(ErrorSummary):
    """The design fit of one structure.

    ``chain`` holds the fitted centres and shape (metres, rest posture, origin
    at the base marker); ``q`` the angles (rad, forward positive); errors are
    over every observed sample.
    """

    structure: Structure
    chain: Chain
    q: np.ndarray
    sse_m2: float
    n_samples: int
    max_m: float
    trial_sse_m2: np.ndarray
    trial_samples: np.ndarray
    objective: float
    iterations: int
    status: str
    solver: str
    centre_sd_m: np.ndarray  # (n,) standard error of each centre (largest axis)
    active_constraints: tuple[str, ...]
    elapsed_s: float
    start: str = ""

    @property
    def n_unconverged(self) -> int:
        return 0 if self.status == "converged" else 1

    @property
    def trial_rms_m(self) -> np.ndarray:
        return np.sqrt(self.trial_sse_m2 / np.maximum(self.trial_samples, 1))


# --------------------------------------------------------------------------- #
# The CasADi statement of the problem.
# --------------------------------------------------------------------------- #
def frame_residual(structure: Structure):
    """The design problem's one statement: CasADi SX function
    ``e = w * (p(q, theta) - y)`` of one frame, with q (n) the angles, theta
    (P) the geometry ``[c_1x, c_1y, ..., r_0x, r_0y, ...]``, y (2M) the
    markers ``x0, y0, x1, ...`` and w (M) the 0/1 weights; e (2M) in the
    order of y. Both solvers are built from it."""
    import casadi as ca

    n, m = structure.n_joints, structure.n_markers
    fk = casadi_structure_forward(structure)
    q, th = ca.SX.sym("q", n), ca.SX.sym("theta", 2 * n + 2 * m)
    y, w = ca.SX.sym("y", 2 * m), ca.SX.sym("w", m)
    centres, shape = ca.reshape(th[:2 * n], 2, n).T, ca.reshape(th[2 * n:], 2, m).T
    p = fk(q, centres, shape)
    e = ca.vec(((p - ca.reshape(y, 2, m).T) * ca.repmat(w, 1, 2)).T)
    return ca.Function("frame_residual", [q, th, y, w], [e], ["q", "theta", "y", "w"], ["e"])


def casadi_problem(structure: Structure, data: FitData, rest: np.ndarray, options: DesignOptions,
                   rate_hz: float | None = None):
    """The design NLP in CasADi: ``(nlp, bounds, frame_sse)``.

    The per-frame squared error is the square of :func:`frame_residual`,
    mapped over the frames. Decision vector: ``[theta, vec(Q)]``, lengths in
    metres; the data are the parameter ``p``. ``nlp["hess_lag"]`` is the
    Hessian of the Lagrangian. The objective is scaled to mm^2 per sample
    because IPOPT's tolerances are absolute.
    """
    import casadi as ca

    n, m, t_frames = structure.n_joints, structure.n_markers, data.n_frames
    p_theta = 2 * n + 2 * m
    q1, th1 = ca.SX.sym("q", n), ca.SX.sym("theta", p_theta)
    y1, w1 = ca.SX.sym("y", 2 * m), ca.SX.sym("w", m)
    frame_sse = ca.Function("frame_sse", [q1, th1, y1, w1], [ca.sumsqr(frame_residual(structure)(q1, th1, y1, w1))])

    x = ca.MX.sym("x", p_theta + n * t_frames)  # one symbol: building the NLP is much faster
    theta = x[:p_theta]
    qs = ca.reshape(x[p_theta:p_theta + n * t_frames], n, t_frames)
    # The data enter as parameters, not constants: building the NLP (and its
    # Hessian's sparsity) is then independent of their values and much faster.
    y_par, w_par = ca.MX.sym("Y", 2 * m, t_frames), ca.MX.sym("W", m, t_frames)
    per_frame = frame_sse.map(t_frames, "thread", 2)(qs, theta, y_par, w_par)  # (1, T)
    r = ca.reshape(theta[2 * n:], 2, m).T
    c = ca.reshape(theta[:2 * n], 2, n).T
    scale = 1e6 / max(int(data.observed.sum()), 1)
    rho = options.shape_weight * t_frames
    prior = rho * ca.sumsqr(r - ca.DM(rest))
    length = float(np.linalg.norm(np.diff(rest, axis=0), axis=1).sum())
    smooth = 0
    same_trial = same_trial_steps(data.trial_of_frame)
    if options.smooth_weight > 0 and len(same_trial):
        dq = qs[:, same_trial + 1] - qs[:, same_trial]
        smooth = options.smooth_weight * length ** 2 * ca.sumsqr(dq)
    g_parts, lbg, ubg = [], [], []
    bands = Bands.of(structure, rest, options.max_depth_m)
    gmat, h = bands.linear(p_theta)
    # IPOPT meets inequalities only to its tolerance: state them a hair
    # inside, so that its solution passes the exact checks of every output.
    inside = 1e-7
    g_parts.append(ca.mtimes(ca.DM(gmat), theta))
    lbg += list(h + inside)
    ubg += [np.inf] * len(h)
    for a in range(n - 1):
        g_parts.append(ca.sumsqr(c[a + 1, :] - c[a, :]))
        lbg.append((options.min_link_m + inside) ** 2)
        ubg.append(np.inf)
    if options.max_speed_rad_s is not None and len(same_trial):
        if rate_hz is None:
            raise ValueError("max_speed_rad_s needs rate_hz")
        step = options.max_speed_rad_s / rate_hz * (1 - 1e-6)
        g_parts.append(ca.vec(qs[:, same_trial + 1] - qs[:, same_trial]))
        lbg += [-step] * (n * len(same_trial))
        ubg += [step] * (n * len(same_trial))
    f = scale * (ca.sum2(per_frame) + prior + smooth)
    nlp = {"x": x, "f": f, "g": ca.vertcat(*g_parts), "p": ca.veccat(y_par, w_par)}
    # The Hessian of the Lagrangian, assembled from the per-frame Hessians of
    # the same statement: CasADi's symbolic Hessian of the whole mapped graph
    # costs O(T^2) to build (24 s at 2,000 frames), this O(T).
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", int(sum(gp.numel() for gp in g_parts)))
    alpha = ca.repmat(lam_f * scale, 1, t_frames)
    link_rows = lam_g[len(h):len(h) + max(n - 1, 0)] if n > 1 else None
    nlp_hess = _lagrangian_hessian(frame_sse, n, p_theta, t_frames, x.numel(), qs, theta, y_par, w_par, alpha,
                                   lam_f * scale, rho, link_rows, options.smooth_weight * length ** 2, same_trial)
    nlp["hess_lag"] = ca.Function("nlp_hess_l", [x, nlp["p"], lam_f, lam_g], [nlp_hess],
                                  ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
    lo, hi = options.joint_lo_rad, options.joint_hi_rad
    lbx = np.r_[np.full(p_theta, -np.inf), np.full(n * t_frames, lo)]
    ubx = np.r_[np.full(p_theta, np.inf), np.full(n * t_frames, hi)]
    par = np.r_[data.xy0.reshape(t_frames, 2 * m).ravel(), data.weights.ravel()]  # column-major (2M, T), (M, T)
    return nlp, {"lbx": lbx, "ubx": ubx, "lbg": np.array(lbg), "ubg": np.array(ubg), "p": par}, frame_sse


def _lagrangian_hessian(frame_sse, n: int, p_theta: int, t_frames: int, n_x: int, qs, theta, y_par, w_par, alpha,
                        sigma, rho: float, link_lam, smooth: float, same_trial: np.ndarray):
    """Upper triangle of the Lagrangian's Hessian in ``x = [theta, vec(Q)]``:
    per-frame Hessians of ``frame_sse`` weighted by ``alpha`` (1, T), the
    shape prior, the min-link circles and the smoothness term."""
    import casadi as ca

    q1, th1 = ca.SX.sym("q", n), ca.SX.sym("theta", p_theta)
    y1, w1 = ca.SX.sym("y", y_par.size1()), ca.SX.sym("w", w_par.size1())
    hess, _ = ca.hessian(frame_sse(q1, th1, y1, w1), ca.vertcat(q1, th1))
    hess = ca.densify(hess)
    hf = ca.Function("frame_hess", [q1, th1, y1, w1],
                     [ca.vertcat(ca.vec(hess[:n, :n]), ca.vec(hess[:n, n:]), ca.vec(hess[n:, n:]))])
    blocks = hf.map(t_frames, "thread", 2)(qs, theta, y_par, w_par) * ca.repmat(alpha, hf.size1_out(0), 1)
    nn, nt = n * n, n * p_theta
    h_qq, h_qt = blocks[:nn, :], blocks[nn:nn + nt, :]
    h_tt = ca.reshape(ca.sum2(blocks[nn + nt:, :]), p_theta, p_theta)
    m2 = p_theta - 2 * n
    h_tt = h_tt + sigma * 2 * rho * ca.DM(np.diag(np.r_[np.zeros(2 * n), np.ones(m2)]))
    if link_lam is not None:
        for a in range(n - 1):
            pat = np.zeros((p_theta, p_theta))
            blk = np.kron(np.array([[1.0, -1.0], [-1.0, 1.0]]), np.eye(2)) * 2.0
            pat[2 * a:2 * a + 4, 2 * a:2 * a + 4] = blk
            h_tt = h_tt + link_lam[a] * ca.DM(pat)
    diag_extra = np.zeros((n, t_frames))
    off_rows, off_cols, off_vals = [], [], []
    if smooth > 0 and len(same_trial):
        for a in range(n):
            np.add.at(diag_extra[a], same_trial, 2 * smooth)
            np.add.at(diag_extra[a], same_trial + 1, 2 * smooth)
            off_rows.append(p_theta + n * same_trial + a)
            off_cols.append(p_theta + n * (same_trial + 1) + a)
            off_vals.append(np.full(len(same_trial), -2 * smooth))
    rows, cols, vals = [], [], []
    iu, ju = np.triu_indices(p_theta)
    rows.append(iu), cols.append(ju), vals.append(ca.vec(h_tt)[list(ju * p_theta + iu)])
    t_idx = np.arange(t_frames)
    for a in range(n):  # theta-q cross terms: rows theta j, column q_(t, a)
        for j in range(p_theta):
            rows.append(np.full(t_frames, j))
            cols.append(p_theta + n * t_idx + a)
            vals.append(h_qt[j * n + a, :].T)
    for a in range(n):
        for b in range(a, n):
            rows.append(p_theta + n * t_idx + a)
            cols.append(p_theta + n * t_idx + b)
            v = h_qq[b * n + a, :].T
            if a == b and smooth > 0:
                v = v + sigma * ca.DM(diag_extra[a])
            vals.append(v)
    for r_, c_, v_ in zip(off_rows, off_cols, off_vals):
        rows.append(r_), cols.append(c_), vals.append(sigma * ca.DM(v_))
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    values = ca.vertcat(*vals)
    order = np.lexsort((rows, cols))
    sp = ca.Sparsity.triplet(n_x, n_x, list(rows[order]), list(cols[order]))
    hess_full = ca.MX(sp, values[list(order)])
    return hess_full


def _pack(centres: np.ndarray, shape: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``[theta, vec(Q)]`` with CasADi's column-major vec of Q (n x T)."""
    return np.r_[centres.ravel(), shape.ravel(), q.ravel()]


def solve_ipopt(structure: Structure, data: FitData, rest: np.ndarray, options: DesignOptions,
                start: Chain, q0: np.ndarray, rate_hz: float | None = None,
                ipopt: dict | None = None) -> DesignFit:
    """Solve :func:`casadi_problem` with IPOPT (exact Hessian) from ``start``."""
    import casadi as ca

    t0 = time.perf_counter()
    n, m, t_frames = structure.n_joints, structure.n_markers, data.n_frames
    nlp, bounds, _ = casadi_problem(structure, data, rest, options, rate_hz)
    hess_lag = nlp.pop("hess_lag")
    opts = {"hess_lag": hess_lag, "ipopt.print_level": 0, "print_time": 0, "ipopt.tol": 1e-9, "ipopt.max_iter": 1000,
            "ipopt.sb": "yes", "ipopt.bound_relax_factor": 0.0, "ipopt.mu_strategy": "adaptive",
            **(ipopt or {})}
    solver = ca.nlpsol("design", "ipopt", nlp, opts)
    x0 = _pack(start.centres, start.shape, np.clip(q0, options.joint_lo_rad, options.joint_hi_rad))
    sol = solver(x0=x0, **bounds)
    stats = solver.stats()
    x = np.asarray(sol["x"]).ravel()
    centres = x[:2 * n].reshape(n, 2).copy()
    shape = x[2 * n:2 * n + 2 * m].reshape(m, 2).copy()
    q = x[2 * n + 2 * m:2 * n + 2 * m + n * t_frames].reshape(t_frames, n)
    status = "converged" if stats["success"] else f"ipopt: {stats['return_status']}"
    chain = Chain(structure, centres, shape)
    return _result(chain, data, rest, options, q, float(sol["f"]), int(stats["iter_count"]), status, "ipopt",
                   None, time.perf_counter() - t0, rate_hz)


# --------------------------------------------------------------------------- #
# The structured Gauss-Newton solver.
# --------------------------------------------------------------------------- #
COMPILE_FROM_FRAMES = 3000  # below this, CasADi's virtual machine is cheaper than compiling


@lru_cache(maxsize=256)
def frame_kernel(structure: Structure, compile_c: bool = True):
    """The per-frame derivative blocks of the design problem, from CasADi.

    One SX function of a frame's angles q (n), the geometry theta (P), the
    markers y (2M: x0, y0, x1, ...) and the weights w (M) gives, for the
    weighted residual ``e`` of :func:`frame_residual`::

        [vec(H_qq), vec([H_qt  g_q]), nonzeros(H_tt), g_t]

    with ``H`` the exact Hessian and ``g`` the gradient of ``1/2 |e|^2``.

    It is compiled (see :mod:`spinedesign.modes.design._compiled`) and mapped over blocks
    of ``_CHUNK`` frames on two threads. Returns ``(call, pattern)`` with the
    row and column indices of the ``H_tt`` nonzeros.
    """
    import casadi as ca

    from spinedesign.modes.design._compiled import BufferCall, compiled

    n, m = structure.n_joints, structure.n_markers
    p_dim = 2 * n + 2 * m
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
    mapped = ca.Function("design_block", [qs, ths, ys, ws], [frame.map(_CHUNK, "thread", 2)(qs, ths, ys, ws)])
    return BufferCall(mapped), (np.asarray(rows, dtype=int), np.asarray(cols, dtype=int))


class _Model:
    """The design problem of one structure on one data set, for the solver.

    ``theta = [c_1x, c_1y, ..., c_nx, c_ny, r_0x, r_0y, ..., r_(M-1)y]``.
    Derivatives come from :func:`frame_kernel`; the cost from the chain's
    forward kinematics (scored by the per-frame fit).
    """

    def __init__(self, structure: Structure, data: FitData, rest: np.ndarray, options: DesignOptions,
                 trial_weight: np.ndarray | None = None):
        self.s = structure
        self.n, self.m = structure.n_joints, structure.n_markers
        self.p = 2 * self.n + 2 * self.m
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
        return theta[:2 * self.n].reshape(self.n, 2), theta[2 * self.n:].reshape(self.m, 2)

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
        nn, nb = n * n, n * (pdim + 1)
        gram = np.zeros(len(self.pattern[0]))
        s_vec = np.zeros(pdim)
        s_mat = np.zeros((pdim, pdim))
        k_all = np.empty((t_all, n, pdim + 1))
        free_all = np.empty((t_all, n), dtype=bool)
        q_block = np.zeros((_CHUNK, n))
        idx = np.arange(n)
        for lo in range(0, t_all, _CHUNK):
            hi = min(lo + _CHUNK, t_all)
            v = hi - lo
            q_block[:v] = q[lo:hi]
            q_block[v:] = 0.0
            out = self.kernel(q_block, theta, self.y_rows[lo:lo + _CHUNK], self.w_rows[lo:lo + _CHUNK])[0][:v]
            a = out[:, :nn].reshape(v, n, n)
            rhs = out[:, nn:nn + nb].reshape(v, pdim + 1, n).transpose(0, 2, 1)
            gram += out[:, nn + nb:nn + nb + len(gram)].sum(0)
            s_vec += out[:, nn + nb + len(gram):nn + nb + len(gram) + pdim].sum(0)
            qs, gq = q[lo:hi], rhs[..., pdim]
            fixed = ((qs <= self.lo + 1e-12) & (gq > 0)) | ((qs >= self.hi - 1e-12) & (gq < 0))
            free = ~fixed
            a = a * (free[:, :, None] & free[:, None, :])
            a[:, idx, idx] += 1e-12 + fixed
            rhs = rhs * free[:, :, None]
            k = np.linalg.inv(a) @ rhs  # 4x faster than a batched solve; a is well conditioned
            b2 = rhs[..., :pdim].reshape(-1, pdim)
            s_mat -= b2.T @ k[..., :pdim].reshape(-1, pdim)
            s_vec -= b2.T @ k[..., pdim].ravel()
            k_all[lo:hi] = k
            free_all[lo:hi] = free
        np.add.at(s_mat, self.pattern, gram)
        r_block = slice(2 * n, pdim)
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

    def __init__(self, n_joints: int, bands: Bands, min_link_m: float):
        self.n, self.min_link = n_joints, min_link_m
        self.g, self.h = bands.linear(2 * n_joints)
        self.link_lam: np.ndarray | None = None  # min-link multipliers of the last step

    def constraints(self, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Band rows and min-link rows linearised at ``centres`` (row-major)."""
        c = centres.reshape(self.n, 2)
        rows, h = [self.g], [self.h]
        for a in range(self.n - 1):
            v = c[a + 1] - c[a]
            u = v / max(np.linalg.norm(v), 1e-12)
            row = np.zeros(2 * self.n)
            row[2 * a:2 * a + 2], row[2 * a + 2:2 * a + 4] = -u, u
            rows.append(row[None, :])
            h.append(np.array([self.min_link]))
        return np.vstack(rows), np.concatenate(h)

    def step(self, s_mat: np.ndarray, s_vec: np.ndarray, theta: np.ndarray) -> np.ndarray:
        k = 2 * self.n
        g, h = self.constraints(theta[:k])
        slack = g @ theta[:k] - h
        bent = self.link_lam is not None and bool(np.any(self.link_lam > 0))
        if not bent:
            try:
                d = np.linalg.solve(s_mat, -s_vec)
            except np.linalg.LinAlgError:
                raise SolverError("singular geometry step") from None
            if np.all(g @ d[:k] + slack >= -1e-12):
                self.link_lam = None
                return d
        scc, scr, srr = s_mat[:k, :k], s_mat[:k, k:], s_mat[k:, k:]
        elim = np.linalg.solve(srr, np.c_[scr.T, s_vec[k:]])
        h_c = scc - scr @ elim[:, :-1]
        g_c = s_vec[:k] - scr @ elim[:, -1]
        if bent:
            # SQP: the Lagrangian's Hessian includes the curvature of the
            # active min-link circles; with only their tangents the centres
            # would creep along the circle at a linear rate.
            curved = h_c - self._link_curvature(theta[:k])
            if _positive_definite(curved):
                h_c = curved
        unit = np.sqrt(np.abs(np.diag(h_c))) + 1e-300  # scale the centres to a well-conditioned QP
        x, lam = dense_qp(h_c / np.outer(unit, unit), g_c / unit, g / unit[None, :], -slack)
        d_c = x / unit
        if np.min(g @ d_c + slack) < -1e-9:
            raise SolverError("geometry QP: the step leaves the feasible set")
        self.link_lam = lam[len(self.h):]
        d_r = -(elim[:, -1] + elim[:, :-1] @ d_c)
        return np.r_[d_c, d_r]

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
            i, j = slice(2 * a, 2 * a + 2), slice(2 * a + 2, 2 * a + 4)
            out[i, i] += kk
            out[j, j] += kk
            out[i, j] -= kk
            out[j, i] -= kk
        return out


def solve_schur(structure: Structure, data: FitData, rest: np.ndarray, options: DesignOptions,
                start: Chain, q0: np.ndarray, trial_weight: np.ndarray | None = None) -> DesignFit:
    """Solve the frame-separable design problem (see the module docstring).

    Variable projection: the angles are always the exact per-frame optimum
    for the current geometry (the compiled box-constrained Newton solver of
    :mod:`spinedesign.kinematics.angles`, warm-started), and the geometry takes damped
    Newton steps on that reduced cost, whose Hessian is the Schur
    complement of the angle blocks in the exact Hessian (angles at an active
    bound held; negative curvature flipped), damped Levenberg-Marquardt style
    when a step fails to descend.
    """
    t0 = time.perf_counter()
    model = _Model(structure, data, rest, options, trial_weight)
    bands = Bands.of(structure, rest, options.max_depth_m)
    qp = _GeometryQP(structure.n_joints, bands, options.min_link_m)
    lo = np.full(structure.n_joints, options.joint_lo_rad)
    hi = np.full(structure.n_joints, options.joint_hi_rad)
    inner = SolverOptions()

    def angles(theta: np.ndarray, guess: np.ndarray) -> tuple[np.ndarray, float]:
        """The optimal angles for ``theta`` and the objective there (the
        per-frame fit scores itself with the chain's forward kinematics)."""
        fit = fit_chains([model.chain(theta)], data, lo, hi, inner, start_q=guess)[0]
        return fit.q, float(fit.trial_sse_m2 @ model.trial_weight) + model.prior(theta)

    theta = np.r_[start.centres.ravel(), start.shape.ravel()]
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
    return _result(chain, data, rest, options, q, cost, it, status, "schur-gn", hess, time.perf_counter() - t0)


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


# --------------------------------------------------------------------------- #
# Starts, the public entry point and the result.
# --------------------------------------------------------------------------- #
def start_chain(structure: Structure, rest: np.ndarray, options: DesignOptions, along_frac: float = 0.0,
                depth_frac: float = 0.0) -> Chain:
    """A starting geometry: the rest shape, each centre at a fraction along its
    band and a fraction of the maximum depth; projected so that consecutive
    centres respect the minimum link length where the band allows."""
    bands = Bands.of(structure, rest, options.max_depth_m)
    n = structure.n_joints
    centres = bands.point(np.full(n, along_frac), np.full(n, depth_frac * options.max_depth_m))
    return Chain(structure, centres, rest.copy())


GRID = (21, 17)  # points along and in depth of each band for the placement search


def feasible_centres(structure: Structure, rest: np.ndarray, options: DesignOptions,
                     target: np.ndarray) -> np.ndarray | None:
    """Centres that meet the band and min-link constraints, as close to
    ``target`` (n, 2) as a grid over each band allows (dynamic programming
    along the chain), or None when no grid placement exists. The grid has
    ``GRID`` points per band (5 mm steps in depth for an 80 mm band)."""
    bands = Bands.of(structure, rest, options.max_depth_m)
    n = structure.n_joints
    s_frac, d_frac = np.meshgrid(np.linspace(0, 1, GRID[0]), np.linspace(0, 1, GRID[1]), indexing="ij")
    s_frac, d_frac = s_frac.ravel(), d_frac.ravel()
    pts = [bands.origin[a] + np.outer(s_frac * bands.length[a], bands.tangent[a])
           + np.outer(d_frac * options.max_depth_m, bands.normal[a]) for a in range(n)]
    need = options.min_link_m + 1e-6
    cost = ((pts[0] - target[0]) ** 2).sum(1)
    back = []
    for a in range(1, n):
        ok = np.linalg.norm(pts[a][:, None, :] - pts[a - 1][None, :, :], axis=-1) >= need  # (new, old)
        total = np.where(ok, cost[None, :], np.inf)
        arg = total.argmin(1)
        cost = total[np.arange(len(arg)), arg] + ((pts[a] - target[a]) ** 2).sum(1)
        back.append(arg)
    if not np.isfinite(cost).any():
        return None
    k = int(cost.argmin())
    picks = [k]
    for arg in reversed(back):
        k = int(arg[k])
        picks.append(k)
    picks.reverse()
    return np.array([pts[a][picks[a]] for a in range(n)])


def feasible_start(structure: Structure, rest: np.ndarray, options: DesignOptions, chain: Chain) -> Chain | None:
    """``chain`` if its centres meet the constraints, else with them moved to
    the nearest feasible grid placement; None when there is none."""
    if not design_violations_of_centres(structure, rest, options, chain.centres):
        return chain
    centres = feasible_centres(structure, rest, options, chain.centres)
    return None if centres is None else Chain(structure, centres, chain.shape)


def fit_design(structure: Structure, data: FitData, rest: np.ndarray, options: DesignOptions | None = None,
               starts: tuple[Chain, ...] | None = None, rate_hz: float | None = None,
               q_guess: np.ndarray | None = None) -> DesignFit:
    """Fit one structure's free geometry and every frame's angles.

    Parameters
    ----------
    structure : Structure
    data : FitData
        Sagittal markers, metres.
    rest : np.ndarray
        The measured rest posture (M, 2), metres: the shape prior and the
        bands' marker line.
    options : DesignOptions
    starts : tuple[Chain, ...], optional
        Starting geometries; by default the rest shape with every centre in
        the middle of its band, half the maximum depth in. The fit with the
        lowest objective is returned.
    rate_hz : float, optional
        Sampling rate, needed for ``max_speed_rad_s``.
    q_guess : np.ndarray, optional
        First guess of the angles (T, n), rad; by default each link's
        Procrustes rotation.
    """
    options = options or DesignOptions()
    rest = np.asarray(rest, dtype=float)
    if starts is None:
        starts = (start_chain(structure, rest, options, 0.5, 0.5),)
    best: DesignFit | None = None
    for k, chain in enumerate(starts):
        fit = replace(_fit_from(structure, data, rest, options, chain, rate_hz, q_guess), start=f"start {k}")
        if best is None or fit.objective < best.objective * (1 - 1e-9):
            best = fit
    assert best is not None
    return best


def _fit_from(structure: Structure, data: FitData, rest: np.ndarray, options: DesignOptions, chain: Chain,
              rate_hz: float | None, q_guess: np.ndarray | None = None) -> DesignFit:
    feasible = feasible_start(structure, rest, options, chain)
    if feasible is None:
        raise InfeasibleError(f"structure {structure.starts}: no centres meet the band and min-link constraints")
    chain = feasible
    lo = np.full(structure.n_joints, options.joint_lo_rad)
    hi = np.full(structure.n_joints, options.joint_hi_rad)
    q0 = fit_chains([chain], data, lo, hi, SolverOptions(), start_q=q_guess)[0].q
    if options.objective == "worst_trial":
        if options.backend == "ipopt":
            raise ValueError("the worst-trial objective cannot be combined with smoothness or a speed limit")
        return solve_worst_trial(structure, data, rest, options, chain, q0)
    if options.backend == "ipopt":
        return solve_ipopt(structure, data, rest, options, chain, q0, rate_hz)
    return solve_schur(structure, data, rest, options, chain, q0)


def solve_worst_trial(structure: Structure, data: FitData, rest: np.ndarray, options: DesignOptions,
                      start: Chain, q0: np.ndarray, rounds: int = 40, rate: float = 4.0) -> DesignFit:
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
        fit = solve_schur(structure, data, rest, options, chain, q, weight)
        its += fit.iterations
        mse = np.where(active, fit.trial_sse_m2 / np.maximum(samples, 1), 0.0)
        worst = float(mse.max())
        if best is None or worst < best.objective * (1 - 1e-4):
            stalled = 0
        else:
            stalled += 1
        if best is None or worst < best.objective:
            best = replace(fit, objective=worst)
        if stalled >= 3:
            break
        chain, q = fit.chain, fit.q
        share = share * np.exp(rate * (mse / worst - 1.0))
        share = np.where(active, share, 0.0) / share[active].sum()
    status = "converged" if stalled >= 3 and best.status == "converged" else "max_iter"
    return replace(best, iterations=its, status=status, solver="schur-gn, multiplicative trial weights",
                   elapsed_s=time.perf_counter() - t0)


def design_violations_of_centres(structure: Structure, rest: np.ndarray, options: DesignOptions,
                                 centres: np.ndarray, tol_m: float = 1e-9) -> list[str]:
    """The band and min-link constraints that ``centres`` break, as text."""
    bands = Bands.of(structure, rest, options.max_depth_m)
    along, depth = bands.local(centres)
    out = []
    for a in range(structure.n_joints):
        if along[a] < -tol_m or along[a] > bands.length[a] + tol_m:
            out.append(f"J{a + 1} centre {along[a] * 1000:.2f} mm along a {bands.length[a] * 1000:.2f} mm segment")
        if depth[a] < -tol_m or depth[a] > options.max_depth_m + tol_m:
            out.append(f"J{a + 1} centre {depth[a] * 1000:.2f} mm deep (allowed 0..{options.max_depth_m * 1000:g})")
    gaps = np.linalg.norm(np.diff(centres, axis=0), axis=1)
    for a, gap in enumerate(gaps):
        if gap < options.min_link_m - tol_m:
            out.append(f"J{a + 1}-J{a + 2} {gap * 1000:.2f} mm apart (min {options.min_link_m * 1000:g})")
    return out


def _result(chain: Chain, data: FitData, rest: np.ndarray, options: DesignOptions, q: np.ndarray,
            objective: float, iterations: int, status: str, solver: str, hess: np.ndarray | None,
            elapsed: float, rate_hz: float | None = None) -> DesignFit:
    res = forward(chain, q) - data.xy0
    d2 = (res * res).sum(-1) * data.weights
    per = d2.sum(1)
    k = len(data.trial_names)
    trial_sse = np.bincount(data.trial_of_frame, per, minlength=k)
    trial_n = np.bincount(data.trial_of_frame, data.observed.sum(1), minlength=k).astype(int)
    n_samples = int(data.observed.sum())
    sse = float(per.sum())
    if hess is None:
        hess = _Model(chain.structure, data, rest, options).reduced_hessian(q, np.r_[chain.centres.ravel(),
                                                                                     chain.shape.ravel()])
    sd = _centre_sd(hess, chain.n_joints, sse, n_samples * 2, q.size + hess.shape[0])
    active = _active(chain, rest, options, q, data.trial_of_frame, rate_hz)
    return DesignFit(chain.structure, chain, q, sse, n_samples, float(np.sqrt(d2.max(initial=0.0))), trial_sse,
                     trial_n, objective, iterations, status, solver, sd, active, elapsed)


def _centre_sd(hess: np.ndarray, n: int, sse: float, n_res: int, n_par: int) -> np.ndarray:
    """Standard error of each centre along its worst axis, metres: from the
    Gauss-Newton covariance ``sigma^2 S^-1`` of the reduced problem."""
    sigma2 = sse / max(n_res - n_par, 1)
    try:
        cov = sigma2 * np.linalg.pinv(hess, rcond=1e-12)
    except np.linalg.LinAlgError:
        return np.full(n, np.inf)
    return np.array([np.sqrt(max(np.linalg.eigvalsh(cov[2 * a:2 * a + 2, 2 * a:2 * a + 2]).max(), 0.0))
                     for a in range(n)])


def same_trial_steps(trial_of_frame: np.ndarray) -> np.ndarray:
    """Indices t whose frames t and t+1 belong to the same trial."""
    return np.flatnonzero(trial_of_frame[1:] == trial_of_frame[:-1])


def joint_speeds(q: np.ndarray, trial_of_frame: np.ndarray, rate_hz: float) -> np.ndarray:
    """``|q_(t+1) - q_t| * rate`` over the steps within a trial, (steps, n), rad/s."""
    steps = same_trial_steps(trial_of_frame)
    return np.abs(q[steps + 1] - q[steps]) * rate_hz


def _active(chain: Chain, rest: np.ndarray, options: DesignOptions, q: np.ndarray, trial_of_frame: np.ndarray,
            rate_hz: float | None, tol: float = 1e-6) -> tuple:
    """The constraints that hold with equality at the solution, as text."""
    out = []
    bands = Bands.of(chain.structure, rest, options.max_depth_m)
    along, depth = bands.local(chain.centres)
    for a in range(chain.n_joints):
        if along[a] < tol:
            out.append(f"J{a + 1} centre at the lower marker")
        if along[a] > bands.length[a] - tol:
            out.append(f"J{a + 1} centre at the upper marker")
        if depth[a] < tol:
            out.append(f"J{a + 1} centre on the marker line")
        if depth[a] > options.max_depth_m - tol:
            out.append(f"J{a + 1} centre at max depth")
    gaps = np.linalg.norm(np.diff(chain.centres, axis=0), axis=1)
    for a, gap in enumerate(gaps):
        if gap < options.min_link_m + tol:
            out.append(f"J{a + 1}-J{a + 2} at min link")
    for a in range(chain.n_joints):
        lo = float(np.mean(q[:, a] <= options.joint_lo_rad + 1e-9)) * 100
        hi = float(np.mean(q[:, a] >= options.joint_hi_rad - 1e-9)) * 100
        if lo > 0:
            out.append(f"J{a + 1} at lower angle limit in {lo:.1f}% of frames")
        if hi > 0:
            out.append(f"J{a + 1} at upper angle limit in {hi:.1f}% of frames")
    if options.max_speed_rad_s is not None and rate_hz is not None:
        speed = joint_speeds(q, trial_of_frame, rate_hz)
        for a in range(chain.n_joints):
            share = float(np.mean(speed[:, a] >= options.max_speed_rad_s * (1 - 1e-4))) * 100 if len(speed) else 0.0
            if share > 0:
                out.append(f"J{a + 1} at max speed in {share:.1f}% of frame steps")
    return tuple(out)
