"""The whole-trajectory fit of a 3D chain, by variable projection.

The statement (:mod:`.statement`): the joint centres ``c_a`` are shared by
every frame, each in its band (along the segment between rest markers g-1
and g, up to ``max_depth`` in front of the marker line, on the midsagittal
line laterally), consecutive centres at least ``min_link`` apart; the links
are rigid copies of the 3D reference posture (spine markers and attached
points); every frame has its own angles, one per axis of every joint, each
within its axis' range. The objective is the sum of squared point distances
over every observed sample.

Variable projection: the angles are always the exact per-frame optimum for
the current centres (a batched, box-constrained Levenberg-Marquardt over
all frames at once, warm-started), so the outer problem is over the 2n band
coordinates only. Its gradient is the envelope theorem's; its Gauss-Newton
Hessian is the Schur complement of the per-frame angle blocks
``sum_t J_c' J_c - J_c' J_q (J_q' J_q)^-1 J_q' J_c`` over free angles. Each
outer step solves a small QP (bands as bounds, the minimum link
linearised: a linearised distance is a lower bound of the distance, so a
step that keeps it keeps the true constraint) and backtracks on the true
reduced cost.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.optimize import minimize

from spinedesign.kinematics.spatial import SpatialChain, SpatialStructure, forward, link_rotations
from spinedesign.modes.spatial._kernels import reduced_terms, solve_frames
from spinedesign.modes.spatial.statement import SpatialBands, SpatialOptions


@dataclass(frozen=True)
class SpatialData:
    """3D points to fit: ``xyz`` (T, P, 3), m, body coordinates, NaN where
    missing; each frame's trial index and the trial names."""

    xyz: np.ndarray
    trial_of_frame: np.ndarray
    trial_names: tuple[str, ...]

    @property
    def n_frames(self) -> int:
        return int(self.xyz.shape[0])

    @cached_property
    def observed(self) -> np.ndarray:
        """(T, P) True where a point is present."""
        return ~np.isnan(self.xyz).any(axis=-1)

    @cached_property
    def weights(self) -> np.ndarray:
        """``observed`` as 0.0 / 1.0, (T, P)."""
        return self.observed.astype(float)

    @cached_property
    def xyz0(self) -> np.ndarray:
        """``xyz`` with missing samples set to zero, (T, P, 3), m."""
        return np.nan_to_num(self.xyz)

    @property
    def n_samples(self) -> int:
        return int(self.observed.sum())


@dataclass(frozen=True)
class SpatialFit:
    """A fitted 3D chain: geometry, per-frame angles (T, n_angles) rad,
    errors (sum of squares m^2, mean square per observed point m^2, largest
    point distance m), convergence and uncertainty."""

    chain: SpatialChain
    q: np.ndarray
    sse_m2: float
    mse_m2: float
    max_m: float
    n_unconverged: int
    iterations: int
    angle_se_rad: np.ndarray  # (n_angles,): RMS over frames of each angle's standard error
    dof: int  # residual degrees of freedom: 3 x observed points - angles x frames - band coordinates
    centre_se_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (n, 3): each centre's standard error, m
    band_coords: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))  # (2n,) along, depth

    @property
    def rms_m(self) -> float:
        return float(np.sqrt(self.mse_m2))

    @property
    def converged(self) -> bool:
        return self.n_unconverged == 0

    @property
    def rms_dof_m(self) -> float:
        """The RMS point distance corrected for the fitted degrees of freedom,
        ``sqrt(3 SSE / dof)``, m: pure noise of sigma per coordinate gives
        sigma sqrt(3) whatever the number of axes, so an axis that only fits
        noise does not lower it (the plain RMS falls with every axis)."""
        return float(np.sqrt(3 * self.sse_m2 / max(self.dof, 1)))


# --------------------------------------------------------------------------- #
# The inner problem (every frame's angles for fixed centres) and the reduced
# derivatives, compiled (:mod:`._kernels`).
# --------------------------------------------------------------------------- #
_CODES = {"flexion": 0, "lateral": 1, "twist": 2}


def _kernel_args(chain: SpatialChain, data: SpatialData) -> tuple:
    s = chain.structure
    return (np.ascontiguousarray(chain.centres, float), np.ascontiguousarray(chain.shape, float),
            s.link_of_point.astype(np.int64), s.angle_joint.astype(np.int64),
            np.array([_CODES[a] for a in s.angle_axis], dtype=np.int64), data.xyz0, data.weights)


def solve_angles(chain: SpatialChain, data: SpatialData, lo: np.ndarray, hi: np.ndarray,
                 q0: np.ndarray | None = None, max_iter: int = 50, tol: float = 1e-12
                 ) -> tuple[np.ndarray, np.ndarray, int]:
    """Every frame's optimal angles within [lo, hi] for fixed geometry:
    projected Levenberg-Marquardt per frame, compiled and parallel over
    frames. Returns angles (T, k), per-frame SSE (T,), m^2, and how many
    frames did not converge."""
    k = chain.structure.n_angles
    q0 = np.zeros((data.n_frames, k)) if q0 is None else np.ascontiguousarray(q0, float)
    q, cost, ok = solve_frames(*_kernel_args(chain, data), np.asarray(lo, float), np.asarray(hi, float), q0,
                               max_iter, tol)
    return q, cost, int((~ok).sum())


def _reduced(chain: SpatialChain, q: np.ndarray, data: SpatialData, bands: SpatialBands, lo, hi
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Gradient (2n,) and Gauss-Newton Hessian (2n, 2n) of the reduced cost
    in band coordinates, and the per-frame angle information (T, k, k) and
    the free-angle mask (T, k) it used."""
    grad, hess, info, free = reduced_terms(*_kernel_args(chain, data), np.asarray(lo, float),
                                           np.asarray(hi, float), np.ascontiguousarray(q, float),
                                           np.ascontiguousarray(bands.jacobian))
    return grad.sum(axis=0), hess.sum(axis=0), info, free


def centre_jacobian(chain: SpatialChain, q: np.ndarray) -> np.ndarray:
    """d p_i / d c_b, (T, P, 3, n, 3): ``Phi_(b-1) - Phi_b`` for b at or below
    point i's link (Phi_0 the identity), zero above (numpy; the kernels'
    reference)."""
    t = len(q)
    n = chain.n_joints
    rot = link_rotations(chain, q)  # (T, n, 3, 3)
    below = np.concatenate([np.broadcast_to(np.eye(3), (t, 1, 3, 3)), rot[:, :-1]], axis=1)
    per_joint = below - rot
    link = chain.structure.link_of_point
    on = (np.arange(n)[None, :] < link[:, None]).astype(float)
    return np.einsum("pb,tbij->tpibj", on, per_joint)


def _link_rows(bands: SpatialBands, theta: np.ndarray) -> list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]:
    """Per consecutive pair: distance, unit direction, d(c_(a+1) - c_a)/d theta (3, 2n) and the
    distance's gradient in theta (2n,)."""
    centres = bands.centres(theta)
    out = []
    for a in range(len(centres) - 1):
        d = centres[a + 1] - centres[a]
        dist = float(np.linalg.norm(d))
        u = d / max(dist, 1e-12)
        b = bands.jacobian[a + 1] - bands.jacobian[a]
        out.append((dist, u, b, u @ b))
    return out


def _link_curvature(bands: SpatialBands, theta: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """The minimum-link constraints' term of the Lagrangian Hessian,
    ``-sum_a lam_a B_a' (I - u u') B_a / |d_a|`` (the distance is convex, so
    this lowers the curvature along the constraint: SQP, not a plain
    linearisation, which converges only linearly while a link is at its minimum)."""
    out = np.zeros((bands.n_params, bands.n_params))
    for lam_a, (dist, u, b, _) in zip(lam, _link_rows(bands, theta)):
        if lam_a > 0:
            out -= lam_a * b.T @ (np.eye(3) - np.outer(u, u)) @ b / max(dist, 1e-12)
    return out


def _qp_step(theta: np.ndarray, grad: np.ndarray, hess: np.ndarray, bands: SpatialBands, min_link_m: float,
             damping: float) -> tuple[np.ndarray, np.ndarray]:
    """The step minimising the quadratic model within the bands and the
    linearised minimum link (a linearised distance is a lower bound of the
    distance, so the step keeps the true constraint), and the links'
    multipliers at the QP's solution (least squares on its stationarity)."""
    n = bands.n_params
    h = hess + damping * np.diag(np.maximum(np.diag(hess), 1e-12 * max(1.0, np.abs(hess).max())))
    w, v = np.linalg.eigh(0.5 * (h + h.T))
    h = (v * np.maximum(w, 1e-12 * max(1.0, w.max()))) @ v.T  # the Lagrangian term may leave it indefinite
    rows = _link_rows(bands, theta)
    cons = [{"type": "ineq", "fun": lambda s, r=r: r[0] + r[3] @ s - min_link_m, "jac": lambda s, r=r: r[3]}
            for r in rows]
    lo, hi = bands.lower - theta, bands.upper - theta
    x0 = np.zeros(n)
    try:
        x_unc = np.clip(np.linalg.solve(h, -grad), lo, hi)
    except np.linalg.LinAlgError:
        x_unc = x0
    start = x_unc if all(c["fun"](x_unc) >= 0 for c in cons) else x0
    out = minimize(lambda s: 0.5 * s @ h @ s + grad @ s, start, jac=lambda s: h @ s + grad, method="SLSQP",
                   bounds=list(zip(lo, hi)), constraints=cons, options={"ftol": 1e-15, "maxiter": 200})
    step = np.clip(out.x, lo, hi)
    lam = np.zeros(len(rows))
    if any(c["fun"](step) < -1e-12 for c in cons):
        return np.zeros(n), lam
    active = [a for a, c in enumerate(cons) if c["fun"](step) < 1e-9]
    free = (step > lo + 1e-12) & (step < hi - 1e-12)
    if active and free.any():
        a_mat = np.array([rows[a][3] for a in active]).T[free]
        sol = np.linalg.lstsq(a_mat, (h @ step + grad)[free], rcond=None)[0]
        lam[active] = np.maximum(sol, 0.0)
    return step, lam


def _sr1(correction: np.ndarray, gn: np.ndarray, s: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The symmetric rank-one update of the correction so that
    ``(gn + correction) s = y`` (skipped when ill-conditioned)."""
    r = y - (gn + correction) @ s
    denom = float(r @ s)
    if abs(denom) <= 1e-8 * np.linalg.norm(r) * np.linalg.norm(s) or not np.isfinite(denom):
        return correction
    return correction + np.outer(r, r) / denom


def min_link_gaps(bands: SpatialBands, theta: np.ndarray, min_link_m: float) -> np.ndarray:
    """Distance between consecutive centres minus the minimum link, (n-1,), m."""
    return np.linalg.norm(np.diff(bands.centres(theta), axis=0), axis=1) - min_link_m


def feasible_start(bands: SpatialBands, theta0: np.ndarray, min_link_m: float) -> np.ndarray:
    """``theta0`` if its centres keep the minimum link, else the nearest of a
    grid of band points (ends, middles; surface, half depth, full depth)
    that does, moved toward theta0 as far as the constraint allows;
    ValueError if no grid point keeps it."""
    theta0 = np.clip(np.asarray(theta0, float), bands.lower, bands.upper)
    if np.all(min_link_gaps(bands, theta0, min_link_m) >= 0):
        return theta0
    n = bands.n_params // 2
    levels = np.array([[s, d] for s in (0.0, 0.5, 1.0) for d in (0.0, 0.5, 1.0)])  # (9, 2) fractions
    grid = np.stack(np.meshgrid(*[np.arange(9)] * n, indexing="ij"), -1).reshape(-1, n)
    theta = (levels[grid] * bands.upper.reshape(n, 2)).reshape(len(grid), -1)
    cent = bands.offset[None] + np.einsum("aij,gj->gai", bands.jacobian, theta)
    gaps = np.linalg.norm(np.diff(cent, axis=1), axis=-1).min(axis=1) - min_link_m if n > 1 else np.zeros(len(grid))
    ok = gaps >= 0
    if not ok.any():
        raise ValueError("no start keeps the minimum link between the bands")
    cand = theta[ok]
    start = cand[np.argmin(((cand - theta0) ** 2).sum(axis=1))]
    lo_f, hi_f = 0.0, 1.0  # bisect toward theta0 on the segment from the feasible grid point
    for _ in range(30):
        mid = 0.5 * (lo_f + hi_f)
        if np.all(min_link_gaps(bands, start + mid * (theta0 - start), min_link_m) >= 0):
            lo_f = mid
        else:
            hi_f = mid
    return start + lo_f * (theta0 - start)


def fit_spatial(structure: SpatialStructure, data: SpatialData, rest: np.ndarray, options: SpatialOptions,
                theta0: np.ndarray | None = None, q0: np.ndarray | None = None) -> SpatialFit:
    """Fit a 3D chain's centres and every frame's angles to the data (see the
    module docstring). ``rest``: the reference posture (P, 3), m, the links'
    shape. ``theta0``: a start in band coordinates (default: the middle of
    each band, half the depth in). Raises ValueError if the start breaks the
    minimum link."""
    bands = SpatialBands.of(structure.structure, rest, options.max_depth_m)
    lo, hi = options.constraints.angle_bounds(structure.angle_axis)
    theta = feasible_start(bands, bands.middle() if theta0 is None else np.asarray(theta0, float),
                           options.min_link_m)
    chain = SpatialChain(structure, bands.centres(theta), rest)
    q, cost, unconverged = solve_angles(chain, data, lo, hi, q0)
    f = float(cost.sum())
    damping, iterations = 1e-3, 0
    lam = np.zeros(max(structure.n_joints - 1, 0))
    # A secant (SR1) correction of the Gauss-Newton Hessian: angles that come
    # to and leave their bounds across frames curve the reduced cost in ways
    # the Gauss-Newton model, which holds each frame's active set, misses;
    # without it a fit whose angles press on their ranges converges linearly.
    correction = np.zeros((bands.n_params, bands.n_params))
    previous: tuple[np.ndarray, np.ndarray] | None = None
    for iterations in range(1, options.max_iter + 1):
        grad, hess, _, _ = _reduced(chain, q, data, bands, lo, hi)
        if previous is not None:
            correction = _sr1(correction, hess, theta - previous[0], grad - previous[1])
        step, lam_new = _qp_step(theta, grad, hess + correction + _link_curvature(bands, theta, lam), bands,
                                 options.min_link_m, damping)
        predicted = -(grad @ step + 0.5 * step @ (hess + correction) @ step)
        if predicted <= options.rel_tol * f:
            break  # the model sees nothing left to gain: converged (no line search to spend)
        accepted = False
        for alpha in (1.0, 0.5, 0.25, 0.1):
            cand = theta + alpha * step
            c_chain = SpatialChain(structure, bands.centres(cand), rest)
            c_q, c_cost, c_bad = solve_angles(c_chain, data, lo, hi, q)
            c_f = float(c_cost.sum())
            if c_f < f:
                accepted = True
                break
        if not accepted:
            if damping > 1e6:
                break
            damping *= 10
            continue
        small = f - c_f <= options.rel_tol * f
        previous = (theta, grad)
        theta, chain, q, cost, f, lam, unconverged = cand, c_chain, c_q, c_cost, c_f, lam_new, c_bad
        damping = max(damping / 10, 1e-9)
        if small:
            break
    if unconverged:
        q, cost, unconverged = solve_angles(chain, data, lo, hi, q, max_iter=200)
    return _result(chain, q, cost, data, bands, lo, hi, theta, unconverged, iterations)


def _result(chain: SpatialChain, q: np.ndarray, cost: np.ndarray, data: SpatialData, bands: SpatialBands,
            lo: np.ndarray, hi: np.ndarray, theta: np.ndarray, unconverged: int, iterations: int) -> SpatialFit:
    """The fit with its errors and standard errors (noise variance from the
    residual: SSE / (samples*3 - parameters))."""
    sse = float(cost.sum())
    n_obs = data.n_samples
    d = np.linalg.norm(forward(chain, q) - data.xyz, axis=-1)
    k = chain.structure.n_angles
    dof = max(3 * n_obs - k * data.n_frames - bands.n_params, 1)
    sigma2 = sse / dof
    _, hess, a, free = _reduced(chain, q, data, bands, lo, hi)
    cov_q = np.linalg.inv(a)
    angle_se = np.sqrt(np.mean(sigma2 * np.einsum("tkk->tk", cov_q) * free, axis=0))
    try:
        cov_theta = sigma2 * 2 * np.linalg.pinv(hess)
        jac = bands.jacobian.reshape(-1, bands.n_params)
        centre_se = np.sqrt(np.maximum(np.einsum("in,no,io->i", jac, cov_theta, jac), 0)).reshape(-1, 3)
    except np.linalg.LinAlgError:
        centre_se = np.full((chain.n_joints, 3), np.nan)
    return SpatialFit(chain, q, sse, sse / max(n_obs, 1), float(np.nanmax(d)), unconverged, iterations,
                      angle_se, int(dof), centre_se, theta)
