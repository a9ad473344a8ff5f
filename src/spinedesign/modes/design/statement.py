"""Design mode: the statement of the whole-trajectory problem of one structure.

This module owns what the problem is, not how it is solved: its options
(:class:`DesignOptions`), the bands of the centres (:class:`Bands`,
:func:`link_feasible`), the layout of the decision vector
(:class:`ParameterLayout`), the one per-frame residual both solvers are built
from (:func:`frame_residual`), the CasADi NLP with its Lagrangian's Hessian
(:func:`casadi_problem`), and the checks of a solution
(:func:`design_violations_of_centres`, :func:`joint_speeds`). SI units
throughout: lengths in metres, angles in radians, time in seconds (speeds in
rad/s). The solvers are in :mod:`spinedesign.modes.design.solvers`, the fit
itself (starts, result) in :mod:`spinedesign.modes.design.fit`.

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
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from spinedesign.kinematics.chain import Chain, Structure, casadi_structure_forward, forward
from spinedesign.study.fitdata import FitData
from spinedesign.study.settings import Constraints


@dataclass(frozen=True)
class DesignOptions:
    """Constraints and settings of the design fit, SI units.

    Attributes
    ----------
    constraints : Constraints
        The study's constraints: minimum distance between consecutive joint
        centres, joint range (forward positive, zero at the rest posture),
        how far in front of the marker line (into the body) a centre may lie,
        maximum joint speed within a trial (None for no limit). Read through
        the properties below.
    smooth_weight : float
        Weight ``lambda`` of the temporal-smoothness term (0 for none).
    shape_weight : float
        Weight of the shape prior per frame: ``rho = shape_weight * n_frames``.
    objective : "sum" or "worst_trial"
        Sum of squares over every sample, or the worst trial's mean square
        (:func:`spinedesign.modes.design.solvers.solve_worst_trial`; not with
        options that couple frames).
    solver : "auto", "schur-gn" or "ipopt"
        ``auto`` takes ``schur-gn`` unless an option couples frames.
    max_iter : int
        Iterations of the Gauss-Newton solver.
    rel_tol : float
        It stops when an accepted step lowers the objective by less than this
        fraction and moves no angle or centre appreciably.
    """

    constraints: Constraints = field(default_factory=Constraints)
    smooth_weight: float = 0.0
    shape_weight: float = 0.01
    objective: Literal["sum", "worst_trial"] = "sum"
    solver: Literal["auto", "schur-gn", "ipopt"] = "auto"
    max_iter: int = 200
    rel_tol: float = 1e-10

    @property
    def min_link_m(self) -> float:
        return self.constraints.min_link_m

    @property
    def joint_lo_rad(self) -> float:
        return self.constraints.joint_lo_rad

    @property
    def joint_hi_rad(self) -> float:
        return self.constraints.joint_hi_rad

    @property
    def max_depth_m(self) -> float:
        return self.constraints.max_depth_m

    @property
    def max_speed_rad_s(self) -> float | None:
        return self.constraints.max_speed_rad_s

    @property
    def backend(self) -> str:
        if self.solver != "auto":
            return self.solver
        coupled = self.smooth_weight > 0 or self.max_speed_rad_s is not None
        return "ipopt" if coupled else "schur-gn"


# --------------------------------------------------------------------------- #
# The decision vector.
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class ParameterLayout:
    """Where each variable sits in the decision vector ``x = [theta, vec(Q)]``.

    ``theta`` (``n_geometry`` long) is the centres (n, 2) row-major,
    ``c_1x, c_1y, ..., c_nx, c_ny``, then the link shape (M, 2) row-major,
    ``r_0x, r_0y, ..., r_(M-1)y``, metres. The angles follow, rad, frame by
    frame: the (T, n) array row-major, which is CasADi's column-major vec of
    the n x T matrix ``Q``. A geometry vector is the first ``n_geometry``
    elements of ``x``: the slices ``centres``, ``shape`` and ``geometry`` apply
    to both, and the layout with ``n_frames=0`` describes it whole.

    ``pack``, ``unpack`` and ``split_geometry`` are for numpy arrays (unpack
    gives views); the ``casadi_*`` methods take the same pieces of a CasADi
    SX or MX column vector.
    """

    n_joints: int
    n_markers: int
    n_frames: int = 0

    @classmethod
    def of(cls, structure: Structure, n_frames: int = 0) -> "ParameterLayout":
        return cls(structure.n_joints, structure.n_markers, n_frames)

    @property
    def n_geometry(self) -> int:
        """Length of ``theta``: 2n centre and 2M shape coordinates."""
        return 2 * self.n_joints + 2 * self.n_markers

    @property
    def n_angles(self) -> int:
        return self.n_joints * self.n_frames

    @property
    def size(self) -> int:
        return self.n_geometry + self.n_angles

    @property
    def centres(self) -> slice:
        return slice(0, 2 * self.n_joints)

    @property
    def shape(self) -> slice:
        return slice(2 * self.n_joints, self.n_geometry)

    @property
    def geometry(self) -> slice:
        return slice(0, self.n_geometry)

    @property
    def angles(self) -> slice:
        return slice(self.n_geometry, self.size)

    def centre(self, joint: int) -> slice:
        """The x and y of one joint's centre (0-based)."""
        return slice(2 * joint, 2 * joint + 2)

    def angle_index(self, frame, joint: int):
        """Index in ``x`` of ``joint``'s angle (0-based) in ``frame`` (an int
        or an integer array)."""
        return self.n_geometry + self.n_joints * frame + joint

    def pack(self, centres: np.ndarray, shape: np.ndarray, q: np.ndarray) -> np.ndarray:
        """``x`` from the centres (n, 2), the shape (M, 2) and the angles (T, n)."""
        self._check(centres, 2 * self.n_joints, "centres")
        self._check(shape, 2 * self.n_markers, "shape")
        self._check(q, self.n_angles, "angles")
        return np.r_[centres.ravel(), shape.ravel(), q.ravel()]

    def pack_geometry(self, centres: np.ndarray, shape: np.ndarray) -> np.ndarray:
        """``theta`` from the centres (n, 2) and the shape (M, 2)."""
        self._check(centres, 2 * self.n_joints, "centres")
        self._check(shape, 2 * self.n_markers, "shape")
        return np.r_[centres.ravel(), shape.ravel()]

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Views of ``x``: centres (n, 2), shape (M, 2) and angles (T, n)."""
        self._check(x, self.size, "x")
        centres, shape = self.split_geometry(x[self.geometry])
        return centres, shape, x[self.angles].reshape(self.n_frames, self.n_joints)

    def split_geometry(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Views of ``theta``: centres (n, 2) and shape (M, 2)."""
        self._check(theta, self.n_geometry, "theta")
        return theta[self.centres].reshape(self.n_joints, 2), theta[self.shape].reshape(self.n_markers, 2)

    def casadi_centres(self, v):
        """The n x 2 centres of a CasADi ``theta`` or ``x``."""
        import casadi as ca

        return ca.reshape(v[self.centres], 2, self.n_joints).T

    def casadi_shape(self, v):
        """The M x 2 shape of a CasADi ``theta`` or ``x``."""
        import casadi as ca

        return ca.reshape(v[self.shape], 2, self.n_markers).T

    def casadi_angles(self, x):
        """The n x T angles ``Q`` of a CasADi ``x``: one column per frame."""
        import casadi as ca

        return ca.reshape(x[self.angles], self.n_joints, self.n_frames)

    @staticmethod
    def _check(a: np.ndarray, size: int, what: str) -> None:
        if np.size(a) != size:
            raise ValueError(f"{what}: {np.size(a)} values where the layout has {size}")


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


def feasible_link_pairs(rest: np.ndarray, options: DesignOptions) -> np.ndarray:
    """``ok[g, h]``: whether joints whose links start at markers g < h can be
    consecutive, i.e. their bands have points ``min_link`` apart (the test of
    :func:`link_feasible` for every pair at once), shape (M, M)."""
    m = len(rest)
    starts = tuple(range(1, m))
    bands = Bands.of(Structure(m, starts), rest, options.max_depth_m)
    corners = np.stack([bands.point(np.full(m - 1, s), np.full(m - 1, d))
                        for s in (0.0, 1.0) for d in (0.0, options.max_depth_m)], axis=1)  # (M-1, 4, 2)
    gap = np.linalg.norm(corners[:, None, :, None, :] - corners[None, :, None, :, :], axis=-1).max(axis=(2, 3))
    ok = np.zeros((m, m), dtype=bool)
    ok[1:, 1:] = gap >= options.min_link_m - 1e-12
    return ok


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
# The CasADi statement of the problem.
# --------------------------------------------------------------------------- #
def frame_residual(structure: Structure):
    """The design problem's one statement: CasADi SX function
    ``e = w * (p(q, theta) - y)`` of one frame, with q (n) the angles, theta
    (P) the geometry ``[c_1x, c_1y, ..., r_0x, r_0y, ...]`` (see
    :class:`ParameterLayout`), y (2M) the markers ``x0, y0, x1, ...`` and w
    (M) the 0/1 weights; e (2M) in the order of y, metres. Both solvers are
    built from it."""
    import casadi as ca

    layout = ParameterLayout.of(structure)
    n, m = structure.n_joints, structure.n_markers
    fk = casadi_structure_forward(structure)
    q, th = ca.SX.sym("q", n), ca.SX.sym("theta", layout.n_geometry)
    y, w = ca.SX.sym("y", 2 * m), ca.SX.sym("w", m)
    centres, shape = layout.casadi_centres(th), layout.casadi_shape(th)
    p = fk(q, centres, shape)
    e = ca.vec(((p - ca.reshape(y, 2, m).T) * ca.repmat(w, 1, 2)).T)
    return ca.Function("frame_residual", [q, th, y, w], [e], ["q", "theta", "y", "w"], ["e"])


def casadi_problem(structure: Structure, data: FitData, rest: np.ndarray, options: DesignOptions,
                   rate_hz: float | None = None):
    """The design NLP in CasADi: ``(nlp, bounds, frame_sse)``.

    The per-frame squared error is the square of :func:`frame_residual`,
    mapped over the frames. Decision vector: ``[theta, vec(Q)]`` laid out as
    :class:`ParameterLayout` says, lengths in metres, angles in radians; the
    data are the parameter ``p``. ``nlp["hess_lag"]`` is the Hessian of the
    Lagrangian. The objective is scaled to mm^2 per sample because IPOPT's
    tolerances are absolute.
    """
    import casadi as ca

    layout = ParameterLayout.of(structure, data.n_frames)
    n, m, t_frames = structure.n_joints, structure.n_markers, data.n_frames
    q1, th1 = ca.SX.sym("q", n), ca.SX.sym("theta", layout.n_geometry)
    y1, w1 = ca.SX.sym("y", 2 * m), ca.SX.sym("w", m)
    frame_sse = ca.Function("frame_sse", [q1, th1, y1, w1], [ca.sumsqr(frame_residual(structure)(q1, th1, y1, w1))])

    x = ca.MX.sym("x", layout.size)  # one symbol: building the NLP is much faster
    theta = x[layout.geometry]
    qs = layout.casadi_angles(x)
    # The data enter as parameters, not constants: building the NLP (and its
    # Hessian's sparsity) is then independent of their values and much faster.
    y_par, w_par = ca.MX.sym("Y", 2 * m, t_frames), ca.MX.sym("W", m, t_frames)
    per_frame = frame_sse.map(t_frames, "thread", 2)(qs, theta, y_par, w_par)  # (1, T)
    r = layout.casadi_shape(theta)
    c = layout.casadi_centres(theta)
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
    gmat, h = bands.linear(layout.n_geometry)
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
    terms = _LagrangianTerms(layout, frame_sse, qs, theta, y_par, w_par, alpha=alpha, sigma=lam_f * scale, rho=rho,
                             link_lam=link_rows, smooth=options.smooth_weight * length ** 2, same_trial=same_trial)
    nlp_hess = _lagrangian_hessian(terms)
    nlp["hess_lag"] = ca.Function("nlp_hess_l", [x, nlp["p"], lam_f, lam_g], [nlp_hess],
                                  ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
    lo, hi = options.joint_lo_rad, options.joint_hi_rad
    lbx = np.r_[np.full(layout.n_geometry, -np.inf), np.full(layout.n_angles, lo)]
    ubx = np.r_[np.full(layout.n_geometry, np.inf), np.full(layout.n_angles, hi)]
    par = np.r_[data.xy0.reshape(t_frames, 2 * m).ravel(), data.weights.ravel()]  # column-major (2M, T), (M, T)
    return nlp, {"lbx": lbx, "ubx": ubx, "lbg": np.array(lbg), "ubg": np.array(ubg), "p": par}, frame_sse


@dataclass(frozen=True)
class _LagrangianTerms:
    """The pieces of :func:`casadi_problem` its Lagrangian's Hessian is
    assembled from; CasADi MX expressions unless typed otherwise."""

    layout: ParameterLayout
    frame_sse: Any  # CasADi Function (q, theta, y, w) -> one frame's squared error, m^2
    qs: Any  # n x T angles
    theta: Any  # the geometry
    y_par: Any  # 2M x T markers
    w_par: Any  # M x T weights
    alpha: Any  # 1 x T weight of each frame's Hessian
    sigma: Any  # weight of the prior and smoothness terms (the objective's multiplier times its scale)
    rho: float  # the shape prior's weight
    link_lam: Any | None  # multipliers of the min-link circles; None for one joint
    smooth: float  # the smoothness weight times l^2
    same_trial: np.ndarray  # the steps t whose frames t and t+1 share a trial


def _lagrangian_hessian(terms: _LagrangianTerms):
    """Upper triangle of the Lagrangian's Hessian in ``x = [theta, vec(Q)]``:
    per-frame Hessians of ``frame_sse`` weighted by ``alpha`` (1, T), the
    shape prior, the min-link circles and the smoothness term."""
    import casadi as ca

    layout, sigma, rho, smooth, same_trial = terms.layout, terms.sigma, terms.rho, terms.smooth, terms.same_trial
    n, p_theta, t_frames = layout.n_joints, layout.n_geometry, layout.n_frames
    q1, th1 = ca.SX.sym("q", n), ca.SX.sym("theta", p_theta)
    y1, w1 = ca.SX.sym("y", terms.y_par.size1()), ca.SX.sym("w", terms.w_par.size1())
    hess, _ = ca.hessian(terms.frame_sse(q1, th1, y1, w1), ca.vertcat(q1, th1))
    hess = ca.densify(hess)
    hf = ca.Function("frame_hess", [q1, th1, y1, w1],
                     [ca.vertcat(ca.vec(hess[:n, :n]), ca.vec(hess[:n, n:]), ca.vec(hess[n:, n:]))])
    blocks = (hf.map(t_frames, "thread", 2)(terms.qs, terms.theta, terms.y_par, terms.w_par)
              * ca.repmat(terms.alpha, hf.size1_out(0), 1))
    nn, nt = n * n, n * p_theta
    h_qq, h_qt = blocks[:nn, :], blocks[nn:nn + nt, :]
    h_tt = ca.reshape(ca.sum2(blocks[nn + nt:, :]), p_theta, p_theta)
    on_shape = np.zeros(p_theta)
    on_shape[layout.shape] = 1.0
    h_tt = h_tt + sigma * 2 * rho * ca.DM(np.diag(on_shape))
    if terms.link_lam is not None:
        for a in range(n - 1):
            pat = np.zeros((p_theta, p_theta))
            blk = np.kron(np.array([[1.0, -1.0], [-1.0, 1.0]]), np.eye(2)) * 2.0
            pair = slice(layout.centre(a).start, layout.centre(a + 1).stop)  # centres a and a+1
            pat[pair, pair] = blk
            h_tt = h_tt + terms.link_lam[a] * ca.DM(pat)
    diag_extra = np.zeros((n, t_frames))
    off_rows, off_cols, off_vals = [], [], []
    if smooth > 0 and len(same_trial):
        for a in range(n):
            np.add.at(diag_extra[a], same_trial, 2 * smooth)
            np.add.at(diag_extra[a], same_trial + 1, 2 * smooth)
            off_rows.append(layout.angle_index(same_trial, a))
            off_cols.append(layout.angle_index(same_trial + 1, a))
            off_vals.append(np.full(len(same_trial), -2 * smooth))
    rows, cols, vals = [], [], []
    iu, ju = np.triu_indices(p_theta)
    rows.append(iu), cols.append(ju), vals.append(ca.vec(h_tt)[list(ju * p_theta + iu)])
    t_idx = np.arange(t_frames)
    for a in range(n):  # theta-q cross terms: rows theta j, column q_(t, a)
        for j in range(p_theta):
            rows.append(np.full(t_frames, j))
            cols.append(layout.angle_index(t_idx, a))
            vals.append(h_qt[j * n + a, :].T)
    for a in range(n):
        for b in range(a, n):
            rows.append(layout.angle_index(t_idx, a))
            cols.append(layout.angle_index(t_idx, b))
            v = h_qq[b * n + a, :].T
            if a == b and smooth > 0:
                v = v + sigma * ca.DM(diag_extra[a])
            vals.append(v)
    for r_, c_, v_ in zip(off_rows, off_cols, off_vals):
        rows.append(r_), cols.append(c_), vals.append(sigma * ca.DM(v_))
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    values = ca.vertcat(*vals)
    order = np.lexsort((rows, cols))
    sp = ca.Sparsity.triplet(layout.size, layout.size, list(rows[order]), list(cols[order]))
    hess_full = ca.MX(sp, values[list(order)])
    return hess_full


# --------------------------------------------------------------------------- #
# Checks of a solution.
# --------------------------------------------------------------------------- #
def squared_errors(chain: Chain, q: np.ndarray, data: FitData) -> np.ndarray:
    """The weighted squared distance of every sample, (T, M), m^2 (zero
    where a marker is missing): the data term of the objective."""
    res = forward(chain, q) - data.xy0
    return (res * res).sum(-1) * data.weights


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


def same_trial_steps(trial_of_frame: np.ndarray) -> np.ndarray:
    """Indices t whose frames t and t+1 belong to the same trial."""
    return np.flatnonzero(trial_of_frame[1:] == trial_of_frame[:-1])


def joint_speeds(q: np.ndarray, trial_of_frame: np.ndarray, rate_hz: float) -> np.ndarray:
    """``|q_(t+1) - q_t| * rate`` over the steps within a trial, (steps, n), rad/s."""
    steps = same_trial_steps(trial_of_frame)
    return np.abs(q[steps + 1] - q[steps]) * rate_hz
