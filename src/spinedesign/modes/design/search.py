"""Design mode's outer search: which markers ride on which link.

The discrete part of a design is its structure, the link starts
``g_1 < ... < g_n`` in 1..M-1; the continuous part (centres, shapes, angles)
is fitted by :func:`spinedesign.modes.design.fit.fit_design`.

Exact by branch and bound
-------------------------
A structure's error is bounded below by relaxations of its chain, each of
which can only fit better than the chain (the chain is the same fit with more
constraints). Write each frame's markers as complex numbers ``z_t``; frames
where a group is incomplete are left out of its bound, which only lowers it.
All bounds hold for every geometry, so they bound the global optimum of the
design fit, not only what a local solver finds.

* **Base** (markers below the first joint): they are fixed to the world, so
  their best error is their spread about their mean (exact).
* **A link as a free rigid body.** Let the link's markers move as one rigid
  body with a free shape ``w`` in every frame, ignoring that links share
  joints. Centring each frame removes the free translation; for rotations
  ``|a_t| = 1`` the best shape is ``w = mean_t conj(a_t) z_t`` and the error is
  ``E = sum_t |z_t|^2 - S^2 / T`` with ``S = max_{|v|=1} sum_t |v^H z_t|``.
  - *Cheap tier*: ``S^2 <= T lambda_max(sum_t z_t z_t^H)`` (Cauchy-Schwarz;
    it relaxes each rotation to a rotation with scale).
  - *Tight tier*: for any ``mu_t > 0``, ``|x| <= (mu_t^2 + |x|^2) / (2 mu_t)``
    gives ``S <= sum_t mu_t / 2 + lambda_max(sum_t z_t z_t^H / mu_t) / 2``;
    with ``mu_t = |v^H z_t|`` at the ascent's ``v`` this is equal to ``S`` when
    ``v`` is the global maximiser (then ``v`` is the top eigenvector of that
    matrix), and an upper bound on ``S`` for any ``v``. The tight tier removes
    the scale from every frame, which matters most with many markers per link.
* **The first link** turns about a point fixed in the world: letting each of
  its markers have its own fixed point and relaxing the rotation to a scaled
  one gives the residual of the best rank-one approximation of its markers
  centred over time, ``tr(C) - lambda_max(C)`` with ``C`` their covariance
  over the frames. Its bound is the larger of this and the rigid bounds.

A structure's bound is the base's plus each link's: the chain's error is the
sum of its links' errors, and each is at least its link's bound.

Per joint count the search is best first: every structure sits in a heap
under its cheap bound (all of them computed from one table of group bounds);
the one on top gets its tight bound and goes back; one that comes to the top
with its tight bound is fitted. When the top's bound exceeds the best error
found (plus the tie tolerance), every structure left is "bounded out": its
error cannot beat the best. Nothing is screened: a search that finishes is
exact, in the sense that it returns the structure that fitting every
structure would return, with the same error, as long as each fit finds its
structure's optimum (``--verify`` checks that with multi-starts, and the
tests check the whole search against exhaustive enumeration). With a time
limit, the structures still in the heap when it passes are "unsettled", and
each joint count reports the proven gap between its best error and the
lowest bound left (:meth:`DesignSearchResult.gaps`).

Ties
----
A joint exactly on marker k fits equally well whichever link carries k.
Structures whose errors lie within ``tie_tolerance`` (relative SSE) of the
best are tied; the tie goes to the lexicographically largest starts, i.e.
the marker on the joint stays on the lower link (the paper's convention of a
joint "at" marker k). Every tie is reported.
"""

from __future__ import annotations

import heapq
import logging
import time
from dataclasses import dataclass, field, replace
from itertools import combinations
from typing import Callable

import numpy as np

from spinedesign.errors import InfeasibleError, ProblemError
from spinedesign.kinematics.certificate import CertificateSummary, certify
from spinedesign.kinematics.chain import Chain, Structure
from spinedesign.modes.base import best_per_count, choose, subject_correlation
from spinedesign.modes.design.fit import (Bands, DesignFit, DesignOptions, feasible_link_pairs, feasible_start,
                                          fit_design, link_feasible, start_chain)
from spinedesign.study.fitdata import FitData
from spinedesign.threads import one_blas_thread

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DesignSearchOptions:
    """What to search.

    Attributes
    ----------
    max_joints : int
    design : DesignOptions
        Constraints and solver settings of every fit.
    tolerance : float
        The design is the fewest joints whose best RMS is within this
        fraction of the best RMS at ``max_joints``.
    tie_tolerance : float
        Relative SSE within which two structures are tied.
    exhaustive : bool
        Fit every feasible structure (no bounding): for proofs and tests.
    time_limit_s : float | None
        Stop fitting when the search has run this long (after at least one
        fit per joint count); the structures left are "unsettled" and each
        joint count reports its certified gap (:meth:`DesignSearchResult.gaps`).
    verify : bool
        Multi-start check of each joint count's best structure.
    n_verify_starts : int
        Random starts of that check (plus the marker-line and deepest starts).
    seed : int
    """

    max_joints: int = 4
    design: DesignOptions = field(default_factory=DesignOptions)
    tolerance: float = 0.10
    tie_tolerance: float = 1e-3
    exhaustive: bool = False
    time_limit_s: float | None = None
    verify: bool = False
    n_verify_starts: int = 4
    seed: int = 0


@dataclass(frozen=True)
class Verification:
    """The multi-start check of one fitted structure."""

    n_starts: int
    best_start_sse_m2: float
    reported_sse_m2: float
    start_sse_m2: tuple[float, ...]

    @property
    def gap(self) -> float:
        """How much lower the best restart is, relative (<= 0 means none beat it)."""
        return (self.reported_sse_m2 - self.best_start_sse_m2) / self.reported_sse_m2


@dataclass(frozen=True)
class DesignScore:
    """One structure: how it was settled and, if fitted, its fit."""

    structure: Structure
    label: str
    status: str  # "fitted", "bounded out", "unsettled" (a time limit stopped the search) or "infeasible"
    bound_m2: float  # lower bound on its SSE
    fit: DesignFit | None = None
    subject_mse_m2: dict[str, float] = field(default_factory=dict)
    tied_with: tuple[str, ...] = ()
    verification: Verification | None = None
    key_m2: float = float("nan")  # what the search ranks by (see search_key)
    certificate: CertificateSummary | None = None  # the angles' per-frame optimality for the fitted geometry

    @property
    def n_joints(self) -> int:
        return self.structure.n_joints

    @property
    def sse_m2(self) -> float:
        return self.fit.sse_m2 if self.fit is not None else float("nan")


@dataclass(frozen=True)
class DesignSearchResult:
    """Every structure's settlement, the best per joint count and the design."""

    scores: tuple[DesignScore, ...]
    best: dict[int, DesignScore]
    chosen: DesignScore
    options: DesignSearchOptions
    elapsed_s: float
    rest: np.ndarray  # (M, 2): the rest posture the bands and the shape prior use
    groups: tuple[str, ...]
    per_subject: dict[str, DesignFit] = field(default_factory=dict)

    @property
    def n_samples(self) -> int:
        """Observed samples of the study (every fit sees the same ones)."""
        return self.chosen.fit.n_samples

    @property
    def n_fitted(self) -> int:
        return sum(s.status == "fitted" for s in self.scores)

    @property
    def exact(self) -> bool:
        """Whether every structure was fitted, bounded out or infeasible."""
        return not any(s.status == "unsettled" for s in self.scores)

    def gaps(self) -> dict[int, dict[str, float]]:
        """Per joint count: the best error found, the proven lower bound on
        any structure's error (the best found, or the lowest bound of an
        unsettled structure) and the gap between them, in RMS mm and relative
        SSE (0 when the count's search finished)."""
        out = {}
        for n, best in self.best.items():
            open_bounds = [s.bound_m2 for s in self.scores if s.n_joints == n and s.status == "unsettled"]
            lower = min([best.key_m2] + open_bounds)
            rms_best = np.sqrt(best.key_m2 / self.n_samples) * 1000
            out[n] = {"best_rms_mm": float(rms_best), "bound_rms_mm": float(np.sqrt(lower / self.n_samples) * 1000),
                      "gap_mm": float(rms_best - np.sqrt(lower / self.n_samples) * 1000),
                      "gap_rel": float((best.key_m2 - lower) / best.key_m2), "unsettled": len(open_bounds)}
        return out

    def subject_correlation(self) -> dict | None:
        """Pearson and Spearman correlation of the per-structure errors of the
        first two subjects (the paper's Fig. 8b), over the fitted structures."""
        out = subject_correlation(self.groups, [s.subject_mse_m2 for s in self.scores if s.status == "fitted"])
        return None if out is None else {**out, "over": "fitted structures"}


# --------------------------------------------------------------------------- #
# Lower bounds.
# --------------------------------------------------------------------------- #
#: Ascent steps of the rigid bound's rotation direction (each is one pass over
#: the group's frames; the bound is valid after any number of them).
EXACT_ASCENT_STEPS = 8


class GroupBounds:
    """Lower bounds on the SSE of contiguous marker groups, m^2.

    Two tiers, each a proven lower bound (see the module docstring):

    * the cheap tier, for every structure at once: ``rigid(g, h)`` (markers
      g..h-1 as a free rigid body whose rotation is relaxed to a rotation
      and scale) and ``pivot(g, h)`` (the first link, turning about a point
      fixed in the world, relaxed the same way);
    * the tight tier, for the structures the cheap tier cannot exclude:
      ``rigid_exact(g, h)``, the free rigid body with a true rotation, by a
      dual bound that is tight at the rigid fit's optimum.

    ``fixed(h)``: markers 0..h-1 as free fixed points (the base).
    """

    def __init__(self, data: FitData):
        self.z = data.xy0[..., 0] + 1j * data.xy0[..., 1]  # (T, M)
        self.obs = data.observed
        self.complete = bool(self.obs.all())
        if self.complete:
            self.second = self.z.T @ self.z.conj()  # (M, M): sum_t z z^H
            self.total = self.z.sum(0)  # (M,)
        w = data.weights
        n = np.maximum(w.sum(0), 1)
        mean = (self.z * w).sum(0) / n
        spread = (np.abs(self.z - mean) ** 2 * w).sum(0)
        self._fixed = np.r_[0.0, np.cumsum(spread)]
        self._cache: dict[tuple[str, int, int], float] = {}

    def fixed(self, stop: int) -> float:
        return float(self._fixed[stop])

    def _cached(self, kind: str, first: int, stop: int, fn) -> float:
        key = (kind, first, stop)
        if key not in self._cache:
            self._cache[key] = fn(first, stop)
        return self._cache[key]

    def rigid(self, first: int, stop: int) -> float:
        return self._cached("rigid", first, stop, self._rigid)

    def pivot(self, first: int, stop: int) -> float:
        return self._cached("pivot", first, stop, self._pivot)

    def rigid_exact(self, first: int, stop: int) -> float:
        return self._cached("exact", first, stop, self._rigid_exact)

    def _gram(self, first: int, stop: int) -> tuple[np.ndarray, np.ndarray, int]:
        """``sum_t z_t z_t^H`` and ``sum_t z_t`` of the group over the frames
        where all of it is observed, and how many frames those are."""
        if self.complete:
            return self.second[first:stop, first:stop], self.total[first:stop], self.z.shape[0]
        keep = self.obs[:, first:stop].all(1)
        zg = self.z[keep, first:stop]
        return zg.T @ zg.conj(), zg.sum(0), int(keep.sum())

    @staticmethod
    def _residual(w: np.ndarray) -> float:
        """Trace minus largest eigenvalue of a Hermitian matrix (>= 0)."""
        w = 0.5 * (w + w.conj().T)
        return float(max(np.trace(w).real - np.linalg.eigvalsh(w)[-1], 0.0))

    def _rigid(self, first: int, stop: int) -> float:
        m = stop - first
        if m < 2:
            return 0.0
        w, _, _ = self._gram(first, stop)
        centre = np.eye(m) - 1.0 / m
        return self._residual(centre @ w @ centre)

    def _pivot(self, first: int, stop: int) -> float:
        w, total, count = self._gram(first, stop)
        if count == 0:
            return 0.0
        return self._residual(w - np.outer(total, total.conj()) / count)

    def _rigid_exact(self, first: int, stop: int) -> float:
        if stop - first < 2:
            return 0.0
        keep = self.obs[:, first:stop].all(1)
        zg = self.z[keep, first:stop]
        if zg.shape[0] == 0:
            return 0.0
        zg = zg - zg.mean(1, keepdims=True)  # the free translation of each frame
        energy = float((np.abs(zg) ** 2).sum())
        v = np.linalg.eigh(zg.T @ zg.conj())[1][:, -1]  # the relaxed optimum starts the ascent
        for _ in range(EXACT_ASCENT_STEPS):
            p = zg @ v.conj()
            v = zg.T @ (p.conj() / np.maximum(np.abs(p), 1e-300))
            v = v / max(np.linalg.norm(v), 1e-300)
        mu = np.maximum(np.abs(zg @ v.conj()), 1e-12 * np.sqrt(energy / zg.shape[0]) + 1e-300)
        weighted = (zg.T / mu) @ zg.conj()
        weighted = 0.5 * (weighted + weighted.conj().T)
        s_max = 0.5 * mu.sum() + 0.5 * np.linalg.eigvalsh(weighted)[-1]
        return float(max(energy - s_max ** 2 / zg.shape[0], 0.0))

    def first_link(self, first: int, stop: int, tight: bool) -> float:
        """The first link's bound: the best of the free rigid body and the
        relaxed pivot (it turns about a point fixed in the world)."""
        out = max(self.rigid(first, stop), self.pivot(first, stop))
        return max(out, self.rigid_exact(first, stop)) if tight else out

    def link(self, first: int, stop: int, tight: bool) -> float:
        out = self.rigid(first, stop)
        return max(out, self.rigid_exact(first, stop)) if tight else out

    def structure(self, s: Structure, tight: bool = False) -> float:
        """A lower bound on the SSE of any chain with structure ``s``, m^2."""
        b = list(s.starts) + [s.n_markers]
        return (self.fixed(s.starts[0]) + self.first_link(b[0], b[1], tight)
                + sum(self.link(b[a], b[a + 1], tight) for a in range(1, s.n_joints)))

    def cheap(self, starts: np.ndarray, n_markers: int) -> np.ndarray:
        """The cheap tier of every structure at once: ``starts`` (S, n) -> (S,) m^2."""
        m = n_markers
        rigid = np.zeros((m + 1, m + 1))
        first = np.zeros((m + 1, m + 1))
        for g in range(1, m):
            for h in range(g + 1, m + 1):
                rigid[g, h] = self.rigid(g, h)
                first[g, h] = self.fixed(g) + max(rigid[g, h], self.pivot(g, h))
        ends = np.concatenate([starts, np.full((len(starts), 1), m)], axis=1)
        out = first[ends[:, 0], ends[:, 1]]
        for a in range(1, starts.shape[1]):
            out = out + rigid[ends[:, a], ends[:, a + 1]]
        return out


# --------------------------------------------------------------------------- #
# The search.
# --------------------------------------------------------------------------- #
def check_joint_count(rest: np.ndarray, names: tuple[str, ...], options: DesignSearchOptions) -> None:
    """Raise a one-line error when ``max_joints`` cannot be met at all."""
    m = len(rest)
    if m < 2:
        raise ProblemError("markers: need at least 2 spine markers")
    if options.max_joints > m - 1:
        raise InfeasibleError(f"constraints.max_joints {options.max_joints}: {m} markers give only {m - 1} joint "
                              "places", settings=("constraints.max_joints",))
    if options.max_joints < 1:
        raise InfeasibleError("constraints.max_joints must be at least 1", settings=("constraints.max_joints",))
    # Joints sit in bands along the back, so n of them span at least (n - 1)
    # minimum links along it. Depth could add distance only by zig-zagging
    # the centres in and out of the body, which no spine does: refuse at once.
    length = float(np.linalg.norm(np.diff(rest, axis=0), axis=1).sum())
    fit = int(np.floor(length / options.design.min_link_m + 1e-9)) + 1 if options.design.min_link_m > 0 else m - 1
    if options.max_joints > fit:
        raise InfeasibleError(
            f"constraints.max_joints {options.max_joints} with constraints.min_link_mm "
            f"{options.design.min_link_m * 1000:g} mm: the back is "
            f"{length * 1000:.0f} mm from {names[0]} to {names[-1]}, room for at most {fit} joints that far apart "
            "along it", settings=("constraints.max_joints", "constraints.min_link_mm"))
    if not any(link_feasible(Structure(m, s), rest, options.design)
               for s in combinations(range(1, m), options.max_joints)):
        length = float(np.linalg.norm(np.diff(rest, axis=0), axis=1).sum())
        raise InfeasibleError(
            f"constraints.max_joints {options.max_joints} with constraints.min_link_mm "
            f"{options.design.min_link_m * 1000:g} mm: the back is "
            f"{length * 1000:.0f} mm from {names[0]} to {names[-1]}; no {options.max_joints} joints fit that far apart",
            settings=("constraints.max_joints", "constraints.min_link_mm"))


def _structures_of(m: int, n: int) -> np.ndarray:
    """Every structure of n joints on m markers as link starts, (C(m-1, n), n), in lexicographic order."""
    return np.array(list(combinations(range(1, m), n)), dtype=np.int64).reshape(-1, n)


@one_blas_thread
def search_designs(data: FitData, subject_of_frame: np.ndarray, subjects: tuple[str, ...], rest: np.ndarray,
                   names: tuple[str, ...], options: DesignSearchOptions,
                   progress: Callable[[int, int], None] | None = None,
                   structures: tuple[Structure, ...] | None = None,
                   rate_hz: float | None = None) -> DesignSearchResult:
    """Find, for each joint count 1..max_joints, the structure with the lowest
    design-fit error, and choose the design.

    Parameters
    ----------
    data : FitData
        Every subject's frames, sagittal, metres.
    subject_of_frame : np.ndarray
        (T,) index into ``subjects``.
    rest : np.ndarray
        The rest posture (M, 2), metres.
    names : tuple[str, ...]
        Marker names, bottom to top.
    structures : tuple[Structure, ...], optional
        Fit only these (``search.joints``) instead of searching.
    rate_hz : float, optional
        The sampling rate, for a maximum joint speed.
    """
    t0 = time.perf_counter()
    deadline = None if options.time_limit_s is None else t0 + options.time_limit_s
    rest = np.asarray(rest, dtype=float)
    m = len(rest)
    bounds = GroupBounds(data)
    if structures is not None:
        for s in structures:
            if not link_feasible(s, rest, options.design):
                raise InfeasibleError(f"search.joints {s.label(names)}: no centres in the bands are "
                                      f"{options.design.min_link_m * 1000:g} mm apart", settings=("search.joints",))
        per_count = [np.array([s.starts]) for s in structures]
        options = replace(options, exhaustive=True)
    else:
        check_joint_count(rest, names, options)
        per_count = [_structures_of(m, n) for n in range(1, options.max_joints + 1)]
    pairs = feasible_link_pairs(rest, options.design)
    total = sum(len(c) for c in per_count)
    done = 0
    scores: list[DesignScore] = []
    for starts in per_count:
        settled = _search_count(starts, data, subject_of_frame, subjects, rest, names, bounds, pairs, options,
                                lambda k: progress(done + k, total) if progress else None, rate_hz, deadline)
        scores.extend(settled)
        done += len(starts)
        if progress:
            progress(done, total)
    best = _best_per_count(scores, options.tie_tolerance)
    if options.verify:
        best = {n: verify_score(score, data, subject_of_frame, subjects, rest, options, rate_hz)
                for n, score in best.items()}
    best = {n: replace(score, certificate=angle_certificate(score.fit, data, options.design, sdp=True))
            for n, score in best.items()}
    scores = [_as_best(s, best) for s in scores]
    if not best:
        raise InfeasibleError("no structure meets the constraints")
    chosen = choose(best, options.tolerance, _key)
    return DesignSearchResult(tuple(scores), best, chosen, options, time.perf_counter() - t0, rest, subjects)


def _search_count(starts: np.ndarray, data: FitData, subject_of_frame, subjects, rest, names,
                  bounds: GroupBounds, pairs: np.ndarray, options: DesignSearchOptions, progress,
                  rate_hz: float | None, deadline: float | None) -> list[DesignScore]:
    """Settle every structure of one joint count (rows of ``starts``).

    Best first: a heap holds each structure under its best bound so far; the
    cheap tier is known for all, the tight tier is computed when a structure
    first reaches the top, and a structure is fitted when it reaches the top
    with its tight bound. Once the top's bound exceeds the best error found
    (plus the tie tolerance) every structure left is bounded out. A passed
    deadline leaves the rest "unsettled" (after at least one fit).
    """
    m = int(rest.shape[0])
    structures = [Structure(m, tuple(int(g) for g in row)) for row in starts]
    n = starts.shape[1]
    feasible = pairs[starts[:, :-1], starts[:, 1:]].all(axis=1) if n > 1 else np.ones(len(starts), dtype=bool)
    cheap = np.full(len(starts), np.inf)
    cheap[feasible] = bounds.cheap(starts[feasible], m)
    status = {int(k): "infeasible" for k in np.flatnonzero(~feasible)}
    bound = cheap.copy()
    heap = [(float(cheap[k]), 0, int(k)) for k in np.flatnonzero(feasible)]
    heapq.heapify(heap)
    fits: dict[int, DesignFit] = {}
    incumbent = np.inf
    keys: dict[int, float] = {}
    while heap:
        value, tier, k = heapq.heappop(heap)
        if not options.exhaustive and value > incumbent * (1 + options.tie_tolerance):
            heapq.heappush(heap, (value, tier, k))
            break
        if tier == 0 and not options.exhaustive:
            bound[k] = max(value, bounds.structure(structures[k], tight=True))
            heapq.heappush(heap, (float(bound[k]), 1, k))
            continue
        if deadline is not None and fits and time.perf_counter() > deadline:
            heapq.heappush(heap, (value, tier, k))
            break
        s = structures[k]
        start = feasible_start(s, rest, options.design, start_chain(s, rest, options.design, 0.5, 0.5))
        if start is None:
            status[k] = "infeasible"
            bound[k] = np.inf
            continue
        fit = fit_design(s, data, rest, options.design, starts=(start,), rate_hz=rate_hz)
        if fit.sse_m2 < bound[k] * (1 - 1e-9):
            log.warning("structure %s: fit %.6g below its bound %.6g", s.label(names), fit.sse_m2, bound[k])
        fits[k] = fit
        keys[k] = search_key(fit, options.design)
        status[k] = "fitted"
        incumbent = min(incumbent, keys[k])
        if progress:
            progress(len(fits))
    for value, tier, k in heap:
        bound[k] = value
        status[k] = "bounded out" if value > incumbent * (1 + options.tie_tolerance) else "unsettled"
    out = []
    for k, s in enumerate(structures):
        if status[k] == "fitted":
            out.append(DesignScore(s, s.label(names), "fitted", float(bound[k]), fits[k],
                                   subject_errors(fits[k], data, subject_of_frame, subjects), key_m2=keys[k],
                                   certificate=angle_certificate(fits[k], data, options.design, sdp=False)))
        else:
            out.append(DesignScore(s, s.label(names), status[k], float(bound[k])))
    return out


def angle_certificate(fit: DesignFit, data: FitData, options: DesignOptions, sdp: bool) -> CertificateSummary | None:
    """The per-frame global-optimality certificate of a fit's angles for its
    fitted geometry (:mod:`spinedesign.kinematics.certificate`), or None when
    a speed limit or smoothness couples the frames (then no frame is a
    problem of its own)."""
    if options.smooth_weight > 0 or options.max_speed_rad_s is not None:
        return None
    lo, hi = options.constraints.joint_bounds(fit.structure.n_joints)
    # The fit meets its bounds to the solver's tolerance; the certificate
    # wants them exactly (a cost outside them could undercut the optimum).
    return CertificateSummary.pooled([certify(fit.chain, data, np.clip(fit.q, lo, hi), lo, hi, sdp=sdp)])


def search_key(fit: DesignFit, options: DesignOptions) -> float:
    """What the search ranks by, as an SSE (m^2): the SSE, or for the
    worst-trial objective the worst trial's mean square times every sample
    (never below the SSE, so the SSE bounds still bound it)."""
    if options.objective == "worst_trial":
        return fit.objective * fit.n_samples
    return fit.sse_m2


def subject_errors(fit: DesignFit, data: FitData, subject_of_frame: np.ndarray, subjects) -> dict[str, float]:
    """Each subject's mean squared marker distance under a pooled fit, m^2,
    from the fit's per-trial errors (every trial belongs to one subject)."""
    subject_of_trial = np.zeros(len(data.trial_names), dtype=int)
    subject_of_trial[data.trial_of_frame] = subject_of_frame
    return {name: float(fit.trial_sse_m2[subject_of_trial == k].sum()
                        / max(fit.trial_samples[subject_of_trial == k].sum(), 1))
            for k, name in enumerate(subjects)}


def _key(score: DesignScore) -> float:
    """What the choice of joint count compares: the search key (m^2)."""
    return score.key_m2


def _as_best(score: DesignScore, best: dict[int, DesignScore]) -> DesignScore:
    """The best-of-its-count version of a score (with its ties and
    verification), or the score itself."""
    top = best.get(score.n_joints)
    return top if top is not None and top.structure == score.structure else score


def _best_per_count(scores: list[DesignScore], tie_tolerance: float) -> dict[int, DesignScore]:
    """The best fitted structure per joint count, ranked by :func:`search_key`;
    a tie goes to the largest link starts and lists the others."""
    best = best_per_count(scores, lambda s: s.key_m2 if s.status == "fitted" else None, tie_tolerance,
                          lambda tied: max(tied, key=lambda s: s.structure.starts))
    return {n: replace(pick, tied_with=tuple(s.label for s in tied if s is not pick))
            for n, (pick, tied) in best.items()}


def restrict(result: DesignSearchResult, max_joints: int, tolerance: float) -> DesignSearchResult:
    """The search as if run with a smaller or equal ``max_joints`` and another
    ``tolerance``: each joint count is searched on its own, so its best
    structure does not depend on how many counts were searched."""
    best = {n: s for n, s in result.best.items() if n <= max_joints}
    if not best:
        raise InfeasibleError("no structure meets the constraints")
    options = replace(result.options, max_joints=max_joints, tolerance=tolerance)
    scores = tuple(s for s in result.scores if s.n_joints <= max_joints)
    return replace(result, scores=scores, best=best, chosen=choose(best, tolerance, _key), options=options,
                   per_subject={})


def verify_score(score: DesignScore, data: FitData, subject_of_frame, subjects, rest: np.ndarray,
                 options: DesignSearchOptions, rate_hz: float | None = None) -> DesignScore:
    """Refit a structure from the marker line, the deepest centres and random
    geometries (centres anywhere in their bands, shapes moved up to 5 mm,
    random angles as the first guess); keep the best and record the gap."""
    rng = np.random.default_rng(options.seed)
    s, opts = score.structure, options.design
    n = s.n_joints
    starts = [start_chain(s, rest, opts, 0.5, 0.0), start_chain(s, rest, opts, 0.5, 1.0)]
    bands = Bands.of(s, rest, opts.max_depth_m)
    for _ in range(options.n_verify_starts):
        centres = bands.point(rng.uniform(0, 1, n), rng.uniform(0, opts.max_depth_m, n))
        shape = rest + rng.uniform(-0.005, 0.005, rest.shape)
        starts.append(Chain(s, centres, shape))
    guesses = [None, None] + [rng.uniform(opts.joint_lo_rad, opts.joint_hi_rad, (data.n_frames, n))
                              for _ in range(options.n_verify_starts)]
    fits = [fit_design(s, data, rest, opts, starts=(ch,), q_guess=g, rate_hz=rate_hz)
            for ch, g in zip(starts, guesses)]
    sses = tuple(f.sse_m2 for f in fits)
    k = int(np.argmin([f.objective for f in fits]))
    ver = Verification(len(fits), sses[k], score.fit.sse_m2, sses)
    if fits[k].objective < score.fit.objective * (1 - 1e-9):
        log.warning("structure %s: a restart lowered the error by %.3g %%", score.label, 100 * ver.gap)
        return replace(score, fit=fits[k], verification=ver, key_m2=search_key(fits[k], opts),
                       subject_mse_m2=subject_errors(fits[k], data, subject_of_frame, subjects))
    return replace(score, verification=ver)
