"""A global-optimality certificate for per-frame chain fits.

With the geometry fixed, a frame's cost (:mod:`spinedesign.kinematics.angles`)
is a quadratic in the unit vectors ``e_b = (cos psi_b, sin psi_b)`` of the
absolute ccw link angles ``psi = cumsum(u)`` (``u = -q``)::

    E(e) = const + e^T Q e + 2 b^T e,        |e_b| = 1,

with zero diagonal blocks, ``Q_ij = [[alpha, -beta], [beta, alpha]]`` for the
pair i < j (``Q_ji = Q_ij^T``) and ``b_b = (-gamma_b, delta_b)``
(:func:`_quadratic_form`). A joint range ``lo <= u_a <= hi`` (ccw) of width
below 2 pi is, on the circle, ``cos(u_a - m_a) >= cos h_a`` with the centre
``m = (lo + hi) / 2`` and half-width ``h = (hi - lo) / 2``, i.e. the quadratic
constraint ``e_{a-1}^T Rot(-m_a) e_a >= cos h_a`` (``e_{-1} = (1, 0)``: linear
for the first joint). Unbounded joints (``h >= pi``) add nothing.

Two proofs of a lower bound on a frame's global optimum, both by weak duality:

* **Dual check** (compiled, every frame): multipliers ``lambda_b`` of the
  unit-norm constraints and ``mu_a >= 0`` of the active bounds from the
  first-order conditions at the given angles; if the Hessian H of the
  Lagrangian is positive definite, its minimum is a lower bound
  (:mod:`spinedesign.kinematics._certify_kernels`). At a global optimum of
  a problem whose relaxation is tight the bound equals the cost; at a local
  minimum that is not global H is indefinite and the check is inconclusive.
* **Shor relaxation** (cvxpy with Clarabel, SCS as fallback; frames the
  dual check leaves open, at most ``max_sdp_frames`` per chain): the SDP in
  ``X ~ [e; s][e; s]^T`` (size 2n + 1) with ``tr X_bb = 1``, ``X_ss = 1`` and
  the bounds linear in X. Its bound is taken from the solver's dual
  multipliers ``(y, z)`` made rigorous: with ``S = C - sum y_i A_i - sum z_a G_a``
  and ``z >= 0``, every feasible X (trace n + 1) has
  ``<C, X> >= y.b + z.c + (n + 1) min(0, lambda_min(S))``; a rounding margin
  is subtracted. The SDP's leading eigenvector, when X is numerically rank
  one, is the global e; it is polished by the Newton solver and the dual
  check at the polished point adds a bound as accurate as the dual check's
  (multipliers may come from any point).

Tolerances (module constants): a frame is certified when
``cost - lower <= RTOL * cost + ATOL_M2`` with ``RTOL = 1e-6`` and
``ATOL_M2 = 1e-12 m^2``. In the frame's RMS marker error ``r = sqrt(cost / n)``
that is ``r - r_best <= r * RTOL / 2 + ATOL_M2 / (2 n r)``: 5e-7 mm plus
5.6e-8 mm for 9 markers at 1 mm RMS. ``ATOL_M2`` alone is (1 um)^2 summed
over the frame (an RMS of 3e-4 mm over 9 markers) and only matters for
frames fitted almost exactly.

"Proven" holds up to floating point: the bounds are computed in doubles
with margins that dominate the rounding of the arithmetic that forms them
(about 1e-13 m^2 for a frame whose constant term is 1 m^2, below ``ATOL_M2``).
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from spinedesign import interrupt
from spinedesign.kinematics import _certify_kernels, _kernels
from spinedesign.kinematics.angles import SolverOptions, _Batch, _coefficients, _pair_table, fit_chains
from spinedesign.kinematics.chain import Chain
from spinedesign.study.fitdata import FitData

log = logging.getLogger(__name__)

#: Relative tolerance of a certified frame: ``gap <= RTOL * cost + ATOL_M2``.
RTOL = 1e-6
#: Absolute tolerance of a certified frame, m^2 (a frame's summed squared
#: distance; 1e-12 m^2 is (1 um)^2).
ATOL_M2 = 1e-12
#: Every lambda is raised by ``EPS_REL`` times the problem's coefficient scale
#: (the mean absolute row sum of Q and |b|, m^2) plus ``EPS_ABS_M2``. Any
#: multipliers give a valid bound, so the shift costs nothing in rigour; it
#: makes a positive semidefinite H (singular at a tight optimum, or with a
#: rounding-sized negative eigenvalue) positive definite by a margin far
#: above the (L D L^*) factorisation's rounding (about 2n * 1e-16 * scale;
#: a pivot must exceed a tenth of the shift). At a stationary point it lowers
#: the bound by about ``n * eps^2 / lambda_min(H)``, at most ``n * eps``
#: (1e-12 of the scale) where H is singular.
EPS_REL = 1e-12
EPS_ABS_M2 = 1e-30
#: A joint within this of its bound may carry a bound multiplier, rad.
ACTIVE_TOL_RAD = 1e-9
#: The SDP solution is rank one when its second eigenvalue is below this
#: fraction of the first (an interior-point solution keeps eigenvalues of the
#: order of the solver's tolerance).
RANK_ONE_RATIO = 1e-4
#: Clarabel's tolerances: tighter than the defaults, since the bound is read
#: off the dual multipliers, whose accuracy it inherits.
_CLARABEL = {"tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11, "tol_feas": 1e-11, "max_iter": 200}
_SCS = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 20000}

# method codes
DUAL, SDP, NONE = 0, 1, 2


@dataclass(frozen=True)
class FrameCertificate:
    """Per-frame global-optimality certificate of one chain's fit.

    Attributes
    ----------
    cost_m2 : np.ndarray
        (T,) each frame's cost at the given angles (its weighted sum of
        squared marker distances), m^2.
    lower_m2 : np.ndarray
        (T,) a proven lower bound on the frame's global optimum within the
        joint bounds, m^2; -inf where none was found.
    method : np.ndarray
        (T,) int8: 0 = the dual check alone, 1 = the SDP relaxation was also
        solved (the bound is the best of the dual check's, the relaxation's
        and the dual check's at the relaxation's solution), 2 = none (dual
        check inconclusive and no SDP solved).
    n_samples : np.ndarray
        (T,) observed marker samples per frame.
    sdp_q : np.ndarray or None
        (T, n) the SDP's rank-one solution polished by the Newton solver,
        forward-positive rad; NaN where the SDP was not solved or not rank
        one; None if no frame needed the SDP. A start for :func:`repair`.
    """

    cost_m2: np.ndarray
    lower_m2: np.ndarray
    method: np.ndarray
    n_samples: np.ndarray
    sdp_q: np.ndarray | None = None

    @property
    def gap_m2(self) -> np.ndarray:
        """(T,) cost minus lower bound, m^2 (inf where there is no bound)."""
        return self.cost_m2 - self.lower_m2

    @property
    def certified(self) -> np.ndarray:
        """(T,) bool: the gap is within ``RTOL * cost + ATOL_M2``."""
        return self.gap_m2 <= RTOL * np.abs(self.cost_m2) + ATOL_M2

    @property
    def n_certified(self) -> int:
        return int(self.certified.sum())

    @property
    def all_certified(self) -> bool:
        return bool(self.certified.all())

    @property
    def sdp_frames(self) -> int:
        """Frames on which the SDP relaxation was solved."""
        return int((self.method == SDP).sum())

    @property
    def frame_gap_mm(self) -> np.ndarray:
        """(T,) per-frame RMS gap ``sqrt(cost / n) - sqrt(max(lower, 0) / n)``, mm
        (inf without a bound, 0 for a frame without samples)."""
        n = np.maximum(self.n_samples, 1)
        with np.errstate(invalid="ignore"):
            gap = np.sqrt(np.maximum(self.cost_m2, 0.0) / n) - np.sqrt(np.maximum(self.lower_m2, 0.0) / n)
        gap = np.where(np.isfinite(self.lower_m2), np.maximum(gap, 0.0), np.inf)
        return np.where(self.n_samples > 0, gap, np.where(np.isfinite(self.lower_m2), 0.0, np.inf)) * 1000.0

    @property
    def max_gap_mm(self) -> float:
        """The largest per-frame RMS gap, mm (inf if a frame has no bound)."""
        g = self.frame_gap_mm
        return float(g.max()) if g.size else 0.0

    @property
    def rms_gap_mm(self) -> float:
        """Fit-level RMS gap ``sqrt(sum cost / N) - sqrt(sum max(lower, 0) / N)``, mm:
        how far the fit's RMS error can be above the best possible with this
        geometry (inf if a frame has no bound)."""
        if not np.all(np.isfinite(self.lower_m2)):
            return float("inf")
        n = max(float(self.n_samples.sum()), 1.0)
        cost = float(np.maximum(self.cost_m2, 0.0).sum())
        low = float(np.minimum(np.maximum(self.lower_m2, 0.0), np.maximum(self.cost_m2, 0.0)).sum())
        return max(np.sqrt(cost / n) - np.sqrt(low / n), 0.0) * 1000.0


# --------------------------------------------------------------------------- #
# The quadratic form and the bound constraints.
# --------------------------------------------------------------------------- #
def _quadratic_form(bt: _Batch, problems: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Q, b, const)`` of problems (indices into ``bt.problems``; all by
    default): shapes (K, 2n, 2n), (K, 2n), (K,), with
    ``E = const + e^T Q e + 2 b^T e`` in ``e = (cos psi_0, sin psi_0, cos psi_1, ...)``."""
    n = bt.n
    probs = bt.problems if problems is None else bt.problems[np.asarray(problems)]
    col, t = probs // bt.n_frames, probs % bt.n_frames
    row = col * bt.n_patterns + bt.pattern[t]
    al, be = bt.alpha[row], bt.beta[row]  # (K, P)
    cols = col[:, None] * n + np.arange(n)[None]
    gam, dlt = bt.gamma[t[:, None], cols], bt.delta[t[:, None], cols]  # (K, n)
    k = len(probs)
    q = np.zeros((k, 2 * n, 2 * n))
    for p, (i, j) in enumerate(_pair_table(n)):
        blk = np.stack([np.stack([al[:, p], -be[:, p]], -1), np.stack([be[:, p], al[:, p]], -1)], -2)  # (K, 2, 2)
        q[:, 2 * i:2 * i + 2, 2 * j:2 * j + 2] = blk
        q[:, 2 * j:2 * j + 2, 2 * i:2 * i + 2] = np.swapaxes(blk, -1, -2)
    b = np.stack([-gam, dlt], -1).reshape(k, 2 * n)
    return q, b, bt.const[t, col]


def _ccw_ranges(lo_rad: np.ndarray, hi_rad: np.ndarray, n: int):
    """ccw bounds, range centres, half-widths and which joints constrain."""
    lo = np.broadcast_to(np.asarray(lo_rad, float), (n,))
    hi = np.broadcast_to(np.asarray(hi_rad, float), (n,))
    if np.any(hi < lo):
        raise ValueError("joint bounds with hi < lo")
    lo_ccw, hi_ccw = -hi, -lo
    bounded = np.isfinite(lo_ccw) & np.isfinite(hi_ccw) & ((hi_ccw - lo_ccw) < 2 * np.pi)
    lo_f, hi_f = np.where(bounded, lo_ccw, 0.0), np.where(bounded, hi_ccw, 0.0)
    mid = np.where(bounded, 0.5 * (lo_f + hi_f), 0.0)
    half = np.where(bounded, 0.5 * (hi_f - lo_f), np.pi)
    return lo_ccw, hi_ccw, mid, half, bounded


def _constraint_matrices(mid: np.ndarray, half: np.ndarray, bounded: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The bounds homogenised: symmetric G (n, 2n+1, 2n+1) and rhs (n,) with
    ``[e; 1]^T G_a [e; 1] = cos(u_a - m_a) >= rhs_a = cos h_a``. An unbounded
    joint has ``G_a = 0`` and ``rhs_a = -1`` (always satisfied).

    (The ranges of sums of consecutive joints, ``cos(psi_j - psi_i - M) >= cos H``,
    are valid too and linear in X as well; measured on planted paper-mode
    fits they certified no frame more, so the relaxation leaves them out.)"""
    n = len(mid)
    size = 2 * n + 1
    g = np.zeros((n, size, size))
    rhs = np.full(n, -1.0)
    for a in range(n):
        if not bounded[a]:
            continue
        cm, sm = np.cos(mid[a]), np.sin(mid[a])
        rhs[a] = np.cos(half[a])
        if a == 0:  # (cos m, sin m) . e_0, times s
            g[a, 0, -1] = g[a, -1, 0] = 0.5 * cm
            g[a, 1, -1] = g[a, -1, 1] = 0.5 * sm
        else:  # e_{a-1}^T Rot(-m) e_a
            rot = np.array([[cm, sm], [-sm, cm]])
            r0, r1 = 2 * (a - 1), 2 * a
            g[a, r0:r0 + 2, r1:r1 + 2] = 0.5 * rot
            g[a, r1:r1 + 2, r0:r0 + 2] = 0.5 * rot.T
    return g, rhs


def _wrap_into(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The representative of x modulo 2 pi within [lo, hi] where there is one;
    else the bound nearest on the circle."""
    x = np.asarray(x, float)
    lo_b, hi_b = np.broadcast_to(lo, x.shape), np.broadcast_to(hi, x.shape)
    base = np.where(np.isfinite(lo_b), lo_b, np.where(np.isfinite(hi_b), hi_b - 2 * np.pi, -np.pi))
    y = base + np.mod(x - base, 2 * np.pi)
    out = y.copy()
    over = y > hi_b
    if np.any(over):
        d_hi = y - hi_b
        d_lo = base + 2 * np.pi - y
        out = np.where(over, np.where(d_lo < d_hi, lo_b, hi_b), y)
    return out


# --------------------------------------------------------------------------- #
# The dual check.
# --------------------------------------------------------------------------- #
#: Problems per compiled call of the dual check (about 10 ms): a signal is
#: answered between calls. Fewer calls than the solver makes, since every
#: parallel call costs a wake-up of the threads and a check is short.
_DUAL_CALL_PROBLEMS = 65536


def _dual_calls(n_prob: int) -> list[tuple[int, int]]:
    """(first, end) kernel chunks of each call of the dual check."""
    total = int(_kernels.n_chunks(n_prob))
    per = max(1, min(total, (total * _DUAL_CALL_PROBLEMS) // max(n_prob, 1)))
    return [(a, min(a + per, total)) for a in range(0, total, per)]


def _dual(bt: _Batch, u: np.ndarray, mid: np.ndarray, half: np.ndarray, bounded: np.ndarray,
          keep: bool = False):
    """Cost and dual bound of every problem of ``bt`` at ccw angles u (K, n);
    with ``keep`` also the multipliers lambda, mu (K, n)."""
    u = np.ascontiguousarray(u, dtype=float)
    k, n = u.shape
    cost, lower = np.empty(k), np.empty(k)
    lam = np.zeros((k if keep else 0, n))
    mu = np.zeros((k if keep else 0, n))
    args = (_certify_kernels.range_table(mid, half, bounded), ACTIVE_TOL_RAD, EPS_REL, EPS_ABS_M2)
    for first, end in _dual_calls(k):
        with interrupt.deferred():
            _certify_kernels.dual_bounds(u, *bt._tables(), _pair_table(n), *args, cost, lower, lam, mu, first, end)
    return (cost, lower, lam, mu) if keep else (cost, lower)


def _certified(cost: np.ndarray, lower: np.ndarray) -> np.ndarray:
    return cost - lower <= RTOL * np.abs(cost) + ATOL_M2


# --------------------------------------------------------------------------- #
# The Shor relaxation.
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class _Sdp:
    problem: Any
    x: Any
    c: Any
    g: list
    rhs: Any
    eq: list
    ineq: list


@lru_cache(maxsize=None)
def _sdp_problem(n: int) -> _Sdp:
    """The parametrised Shor relaxation for n joints, built (and compiled by
    cvxpy on its first solve) once."""
    import cvxpy as cp  # slow to import; only needed when a frame needs the SDP

    size = 2 * n + 1
    x = cp.Variable((size, size), symmetric=True)
    c = cp.Parameter((size, size), symmetric=True)
    g = [cp.Parameter((size, size), symmetric=True) for _ in range(n)]
    rhs = cp.Parameter(n)
    eq = [x[2 * b, 2 * b] + x[2 * b + 1, 2 * b + 1] == 1 for b in range(n)] + [x[size - 1, size - 1] == 1]
    ineq = [cp.sum(cp.multiply(g[a], x)) >= rhs[a] for a in range(n)]
    problem = cp.Problem(cp.Minimize(cp.sum(cp.multiply(c, x))), [x >> 0] + eq + ineq)
    return _Sdp(problem, x, c, g, rhs, eq, ineq)


def _solve_sdp(sdp: _Sdp, cmat: np.ndarray) -> tuple[float, np.ndarray | None]:
    """Solve the relaxation with objective matrix ``cmat``; return its rigorous
    lower bound (-inf on failure) and the solution X (None on failure)."""
    import cvxpy as cp

    sdp.c.value = cmat
    for solver, opts in ((cp.CLARABEL, _CLARABEL), (cp.SCS, _SCS)):
        try:
            with warnings.catch_warnings():  # "may be inaccurate": the bound below is rigorous regardless
                warnings.simplefilter("ignore")
                sdp.problem.solve(solver=solver, **opts)
        except (cp.error.SolverError, ArithmeticError, ValueError) as exc:
            log.debug("SDP solver %s failed: %s", solver, exc)
            continue
        if sdp.problem.status in ("optimal", "optimal_inaccurate") and sdp.eq[0].dual_value is not None:
            break
    else:
        return -np.inf, None
    size = sdp.x.shape[0]
    n = (size - 1) // 2
    y = np.array([-float(np.asarray(e.dual_value)) for e in sdp.eq])  # cvxpy: L = f + y (expr - rhs)
    z = np.maximum(np.array([float(np.asarray(i.dual_value)) for i in sdp.ineq]), 0.0)
    rhs = np.asarray(sdp.rhs.value, float)
    s = np.array(cmat, float)
    idx = np.arange(n)
    s[2 * idx, 2 * idx] -= y[:n]
    s[2 * idx + 1, 2 * idx + 1] -= y[:n]
    s[size - 1, size - 1] -= y[n]
    for k in np.flatnonzero(z):
        s -= z[k] * np.asarray(sdp.g[k].value, float)
    lam_min = float(np.linalg.eigvalsh(s)[0])
    dual = float(y.sum() + z @ rhs)
    u = np.finfo(float).eps
    margin = (n + 1) * 10 * size * u * np.linalg.norm(s) + 10 * u * (np.abs(y).sum() + np.abs(z * rhs).sum())
    bound = dual + (n + 1) * min(lam_min, 0.0) - margin
    xv = sdp.x.value
    return (bound if np.isfinite(bound) else -np.inf), (None if xv is None else np.array(xv, float))


def _sdp_frames(bt: _Batch, idx: np.ndarray, u: np.ndarray, cost: np.ndarray, lo_ccw, hi_ccw, mid, half, bounded):
    """The SDP route for problems ``idx`` of ``bt`` at ccw angles u (len(idx), n)
    with costs ``cost``. Returns the relaxation's rigorous bounds, the dual
    check's bounds at the polished SDP solutions (-inf where none) and the
    rank-one solutions polished (ccw, NaN where none)."""
    n = bt.n
    sub = bt.take(idx)
    _, _, lam0, _ = _dual(sub, u, mid, half, bounded, keep=True)
    q, b, const = _quadratic_form(sub)
    sdp = _sdp_problem(n)
    gmat, rhs = _constraint_matrices(mid, half, bounded)
    for k in range(len(gmat)):
        sdp.g[k].value = gmat[k]
    sdp.rhs.value = rhs
    size = 2 * n + 1
    bounds = np.full(len(idx), -np.inf)
    cand = np.full((len(idx), n), np.nan)
    rank_one = np.zeros(len(idx), dtype=bool)
    ar = np.arange(n)
    eps = np.finfo(float).eps
    for k in range(len(idx)):
        # Shift by the equality constraints (a constant on the feasible set) so
        # that the objective is of the size of the gap, then scale to unit size.
        lam = np.where(np.isfinite(lam0[k]), lam0[k], 0.0)
        c = np.zeros((size, size))
        c[:-1, :-1] = q[k]
        c[2 * ar, 2 * ar] += lam
        c[2 * ar + 1, 2 * ar + 1] += lam
        c[:-1, -1] = c[-1, :-1] = b[k]
        c[-1, -1] = const[k] - lam.sum() - cost[k]
        sigma = float(np.abs(c).max()) or 1.0
        bound, xv = _solve_sdp(sdp, c / sigma)
        shift_err = 8 * eps * (abs(const[k]) + np.abs(lam).sum() + abs(cost[k]))
        bounds[k] = sigma * bound + cost[k] - shift_err
        if xv is None:
            continue
        w, v = np.linalg.eigh(xv)
        top = v[:, -1] * np.sqrt(max(w[-1], 0.0))
        rank_one[k] = w[-2] <= RANK_ONE_RATIO * w[-1] and abs(top[-1]) > 0.5
        # The global e when X is rank one; else the usual rounding of a Shor
        # solution, e_b along X[e_b, s] (a start, not a proof).
        e = (top[:-1] / top[-1] if rank_one[k] else xv[:-1, -1]).reshape(n, 2)
        if not np.all(np.isfinite(e)) or np.any(np.hypot(e[:, 0], e[:, 1]) == 0.0):
            continue
        psi = np.arctan2(e[:, 1], e[:, 0])
        cand[k] = _wrap_into(np.diff(psi, prepend=0.0), lo_ccw, hi_ccw)
    # Polish each candidate and read the dual bound at it: valid whatever the
    # point, and as accurate as the dual check.
    have = np.flatnonzero(np.all(np.isfinite(cand), axis=1))
    polished = np.full_like(cand, np.nan)
    at_polished = np.full(len(idx), -np.inf)
    if have.size:
        pol = sub.take(have)
        up, _, _, _ = pol.solve(cand[have], SolverOptions())
        _, at_polished[have] = _dual(pol, up, mid, half, bounded)
        polished[have] = up
    polished[~rank_one] = np.nan
    return bounds, at_polished, polished


# --------------------------------------------------------------------------- #
# Public API
# --------------------------------------------------------------------------- #
def certify(chain: Chain, data: FitData, q: np.ndarray, lo_rad: np.ndarray, hi_rad: np.ndarray, *,
            sdp: bool = True, max_sdp_frames: int = 200) -> FrameCertificate:
    """Certify per-frame angles of one chain.

    Parameters
    ----------
    chain : Chain
    data : FitData
    q : np.ndarray
        (T, n) forward-positive radians (as ``FitResult.q``), within the bounds.
    lo_rad, hi_rad : np.ndarray
        (n,) forward-positive joint bounds, rad (may be +-inf).
    sdp : bool
        Solve the Shor relaxation for frames the dual check leaves open.
    max_sdp_frames : int
        At most this many SDP solves (the frames with the largest gaps
        first); the others keep the dual check's bound (possibly -inf).
    """
    return certify_many([chain], data, [q], lo_rad, hi_rad, sdp=sdp, max_sdp_frames=max_sdp_frames)[0]


def certify_many(chains: list[Chain], data: FitData, qs: list[np.ndarray], lo_rad, hi_rad, *, sdp: bool = True,
                 max_sdp_frames: int = 200) -> list[FrameCertificate]:
    """:func:`certify` for chains of the same joint count, with one
    coefficient build and one compiled dual check for all of them.
    ``max_sdp_frames`` applies to each chain."""
    if not chains:
        return []
    n, t = chains[0].n_joints, data.n_frames
    if any(ch.n_joints != n for ch in chains) or len(qs) != len(chains):
        raise ValueError("certify_many needs one q per chain and chains of one joint count")
    lo_ccw, hi_ccw, mid, half, bounded = _ccw_ranges(lo_rad, hi_rad, n)
    n_chains = len(chains)
    # Frame-major order (problem t * S + s is frame t of chain s): the data
    # terms of one frame for all chains sit in one row of the coefficient
    # tables, so consecutive problems read neighbouring memory.
    u3 = np.empty((t, n_chains, n))
    for s, q in enumerate(qs):
        q = np.asarray(q, float)
        if q.shape != (t, n):
            raise ValueError(f"angles of shape {q.shape}, expected {(t, n)}")
        np.negative(q, out=u3[:, s])
    u = u3.reshape(t * n_chains, n)
    if not np.all(np.isfinite(u)):
        raise ValueError("angles must be finite")
    if np.any(u < lo_ccw - 1e-9) or np.any(u > hi_ccw + 1e-9):
        raise ValueError("angles outside the joint bounds: a certificate is for feasible angles")
    bt = _coefficients(chains, data, lo_ccw, hi_ccw)
    frame_major = (np.arange(n_chains)[None, :] * t + np.arange(t)[:, None]).ravel()
    cost, lower = _dual(bt.take(frame_major), u, mid, half, bounded)
    cost = np.ascontiguousarray(cost.reshape(t, n_chains).T)  # (S, T): row s is chain s
    lower = np.ascontiguousarray(lower.reshape(t, n_chains).T)
    method = np.where(np.isfinite(lower), DUAL, NONE).astype(np.int8)
    n_samples = np.rint(data.weights @ np.ones(data.n_markers)).astype(np.int64)
    n_samples.setflags(write=False)  # shared by the certificates
    open_ = ~_certified(cost, lower)
    out = []
    for s in range(n_chains):
        c, low, meth, sdp_q = cost[s], lower[s], method[s], None
        frames = np.flatnonzero(open_[s]) if sdp and max_sdp_frames > 0 else ()
        if len(frames):
            pick = frames[np.argsort(-(c[frames] - low[frames]), kind="stable")][:max_sdp_frames]
            pick.sort()
            relaxed, polished, cand = _sdp_frames(bt, s * t + pick, u3[pick, s], c[pick], lo_ccw, hi_ccw,
                                                  mid, half, bounded)
            low[pick] = np.maximum(low[pick], np.maximum(relaxed, polished))
            meth[pick] = SDP
            sdp_q = np.full((t, n), np.nan)
            sdp_q[pick] = -cand
        out.append(FrameCertificate(c, low, meth, n_samples, sdp_q))
    return out


def repair(chain: Chain, data: FitData, q: np.ndarray, lo_rad, hi_rad, certificate: FrameCertificate, *,
           n_random: int = 8, seed: int = 0, max_sdp_frames: int = 200) -> tuple[np.ndarray, FrameCertificate]:
    """Re-solve the frames ``certificate`` leaves uncertified and recertify.

    Each such frame restarts from the SDP's rank-one solution (where the
    certificate has one), from its angles with each joint in turn turned by
    pi (wrapped into the bounds), from the reference posture and from
    ``n_random`` random angles within the bounds; every start is polished by
    :func:`spinedesign.kinematics.angles.fit_chains` on those frames and
    the lowest cost is kept (never worse than the given angles).

    Returns the new q (T, n), forward-positive rad, and its certificate.
    """
    q = np.array(q, dtype=float)
    bad = np.flatnonzero(~certificate.certified)
    if not bad.size:
        return q, certificate
    n = chain.n_joints
    lo = np.broadcast_to(np.asarray(lo_rad, float), (n,))
    hi = np.broadcast_to(np.asarray(hi_rad, float), (n,))
    lo_ccw, hi_ccw, mid, half, bounded = _ccw_ranges(lo, hi, n)
    sub = data.subset(bad)
    bt = _coefficients([chain], sub, lo_ccw, hi_ccw)
    rng = np.random.default_rng(seed)
    q0 = q[bad]
    starts = []
    if certificate.sdp_q is not None:
        s = certificate.sdp_q[bad]
        if np.isfinite(s).all(axis=1).any():
            starts.append(np.where(np.isfinite(s).all(axis=1, keepdims=True), s, q0))
    for a in range(n):
        s = q0.copy()
        s[:, a] = _wrap_into(s[:, a] + np.pi, lo[a], hi[a])
        starts.append(s)
    starts.append(np.clip(np.zeros_like(q0), lo, hi))
    box_lo, box_hi = np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi)
    starts.extend(rng.uniform(box_lo, box_hi, size=q0.shape) for _ in range(n_random))
    best_q = q0.copy()
    best = bt.energy(-q0)
    for start in starts:
        qk = fit_chains([chain], sub, lo, hi, start_q=start)[0].q
        ek = bt.energy(-qk)
        better = ek < best
        best_q[better], best[better] = qk[better], ek[better]
    q_new = q.copy()
    q_new[bad] = _wrap_into(best_q, lo, hi)  # unbounded angles may have wandered by turns
    log.debug("repair: %d frames, %d improved", bad.size, int((best < certificate.cost_m2[bad]).sum()))
    return q_new, certify(chain, data, q_new, lo, hi, max_sdp_frames=max_sdp_frames)


# --------------------------------------------------------------------------- #
# What a fit reports.
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class CertificateSummary:
    """The certificate of one reported fit (pooled over its groups).

    ``rms_gap_mm``: how far the fit's RMS error can lie above the best any
    angles could reach with the same geometry; ``max_gap_mm``: the same for
    the worst single frame. Both are 0 to rounding when every frame is
    certified and inf when a frame has no bound.
    """

    frames: int
    certified: int
    max_gap_mm: float
    rms_gap_mm: float
    sdp_frames: int

    @property
    def all_certified(self) -> bool:
        return self.certified == self.frames

    @classmethod
    def pooled(cls, certificates: list[FrameCertificate]) -> "CertificateSummary":
        cost = np.concatenate([c.cost_m2 for c in certificates])
        lower = np.concatenate([c.lower_m2 for c in certificates])
        n = np.concatenate([c.n_samples for c in certificates])
        method = np.concatenate([c.method for c in certificates])
        both = FrameCertificate(cost, lower, method, n)
        return cls(int(cost.size), both.n_certified, both.max_gap_mm, both.rms_gap_mm, both.sdp_frames)

    def as_record(self) -> dict:
        """design.json's form: counts and gaps in mm (None for an unbounded gap)."""
        finite = lambda x: round(float(x), 9) if np.isfinite(x) else None  # noqa: E731
        return {"frames": self.frames, "certified_frames": self.certified, "all_certified": self.all_certified,
                "max_frame_gap_mm": finite(self.max_gap_mm), "rms_gap_mm": finite(self.rms_gap_mm),
                "sdp_frames": self.sdp_frames}
