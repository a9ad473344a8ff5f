"""Design mode: the whole-trajectory fit of one structure with free geometry.

This module is the fit's front: the starting geometries (:func:`start_chain`,
:func:`feasible_centres`, :func:`feasible_start`), the entry point
:func:`fit_design` that runs a solver from each start, and the result
(:class:`DesignFit`: centres and shape in metres, angles in radians, errors in
metres, times in seconds). What the problem is (variables, objective,
constraints, the CasADi statement) lives in
:mod:`spinedesign.modes.design.statement`; how it is solved (the Schur
complement Gauss-Newton solver with its dense active-set QP, IPOPT, the
worst-trial weights) in :mod:`spinedesign.modes.design.solvers`. The names
other modules import from here are re-exported (``__all__``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from spinedesign.errors import InfeasibleError
from spinedesign.kinematics.angles import ErrorSummary, SolverOptions, fit_chains
from spinedesign.kinematics.chain import Chain, Structure
from spinedesign.modes.design.solvers import (Solution, _Model, dense_qp, frame_kernel, solve_ipopt, solve_schur,
                                              solve_worst_trial)
from spinedesign.modes.design.statement import (Bands, DesignOptions, ParameterLayout, casadi_problem,
                                                design_violations_of_centres, feasible_link_pairs, frame_residual,
                                                joint_speeds, link_feasible, same_trial_steps, squared_errors)
from spinedesign.study.fitdata import FitData
from spinedesign.threads import one_blas_thread

__all__ = [
    "GRID", "Bands", "DesignFit", "DesignOptions", "ParameterLayout", "Solution", "_Model", "casadi_problem",
    "dense_qp", "design_violations_of_centres", "feasible_centres", "feasible_link_pairs", "feasible_start", "fit_design",
    "frame_kernel", "frame_residual", "joint_speeds", "link_feasible", "same_trial_steps", "solve_ipopt",
    "solve_schur", "solve_worst_trial", "start_chain",
]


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


@one_blas_thread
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
    lo, hi = options.constraints.joint_bounds(structure.n_joints)
    q0 = fit_chains([chain], data, lo, hi, SolverOptions(), start_q=q_guess)[0].q
    if options.objective == "worst_trial":
        if options.backend == "ipopt":
            raise ValueError("the worst-trial objective cannot be combined with smoothness or a speed limit")
        return _result(solve_worst_trial(structure, data, rest, options, chain, q0), data, rest, options)
    if options.backend == "ipopt":
        return _result(solve_ipopt(structure, data, rest, options, chain, q0, rate_hz), data, rest, options, rate_hz)
    return _result(solve_schur(structure, data, rest, options, chain, q0), data, rest, options)


def _result(solution: Solution, data: FitData, rest: np.ndarray, options: DesignOptions,
            rate_hz: float | None = None) -> DesignFit:
    """Score and report a solver's solution: errors over every observed
    sample, the centres' uncertainty and the active constraints (the speed
    limit's only when ``rate_hz`` is given)."""
    chain, q, hess = solution.chain, solution.q, solution.hess
    d2 = squared_errors(chain, q, data)
    per = d2.sum(1)
    k = len(data.trial_names)
    trial_sse = np.bincount(data.trial_of_frame, per, minlength=k)
    trial_n = np.bincount(data.trial_of_frame, data.observed.sum(1), minlength=k).astype(int)
    n_samples = int(data.observed.sum())
    sse = float(per.sum())
    layout = ParameterLayout.of(chain.structure)
    if hess is None:
        hess = _Model(chain.structure, data, rest, options).reduced_hessian(
            q, layout.pack_geometry(chain.centres, chain.shape))
    sd = _centre_sd(hess, layout, sse, n_samples * 2, q.size + hess.shape[0])
    active = _active(chain, rest, options, q, data.trial_of_frame, rate_hz)
    return DesignFit(chain.structure, chain, q, sse, n_samples, float(np.sqrt(d2.max(initial=0.0))), trial_sse,
                     trial_n, solution.objective, solution.iterations, solution.status, solution.solver, sd, active,
                     solution.elapsed_s)


def _centre_sd(hess: np.ndarray, layout: ParameterLayout, sse: float, n_res: int, n_par: int) -> np.ndarray:
    """Standard error of each centre along its worst axis, metres: from the
    Gauss-Newton covariance ``sigma^2 S^-1`` of the reduced problem (``hess``
    in the geometry of ``layout``)."""
    n = layout.n_joints
    sigma2 = sse / max(n_res - n_par, 1)
    try:
        cov = sigma2 * np.linalg.pinv(hess, rcond=1e-12)
    except np.linalg.LinAlgError:
        return np.full(n, np.inf)
    return np.array([np.sqrt(max(np.linalg.eigvalsh(cov[layout.centre(a), layout.centre(a)]).max(), 0.0))
                     for a in range(n)])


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
