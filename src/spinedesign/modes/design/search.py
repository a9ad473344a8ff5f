"""Design mode's outer search: which markers ride on which link.

The discrete part of a design is its structure, the link starts
``g_1 < ... < g_n`` in 1..M-1; the continuous part (centres, shapes, angles)
is fitted by :func:`spinedesign.modes.design.fit.fit_design`.

Exact by branch and bound
-------------------------
A valid lower bound on any chain's error with a given structure: let each
link's group of markers move as a free rigid body in every frame, ignoring
that links share joints, and let the base markers be free fixed points. The
chain is the same fit with more constraints, so it can only do worse. For a
group whose markers are observed in frames ``t`` as complex numbers ``z_t``
(centred in each frame), the best rigid fit with a free shape errs by at least
``sum_t |z_t|^2 - lambda_max(sum_t z_t z_t^H)`` (Cauchy-Schwarz relaxes each
frame's unit rotation to a scaled one; the bound is tight for rigid data).
Frames where the group is incomplete are left out, which only lowers it.

Per joint count, structures are fitted in increasing order of their bound
until the next bound exceeds the best error found (plus the tie tolerance):
every structure left is "bounded out" because its error cannot beat the best.

Above 12 markers the bounds leave too many structures (with 25 markers and
4 joints there are 12,950), so the survivors are first ranked by a fast
fixed-geometry fit and only the best few per joint count are fitted in full;
the others are reported as "screened out", i.e. not proven.
The result is the structure that fitting all of them would return, at the
same error, as long as each fit finds its structure's optimum; ``--verify``
checks that with multi-starts, and the tests check the whole search against
exhaustive enumeration.

Ties
----
A joint exactly on marker k fits equally well whichever link carries k.
Structures whose errors lie within ``tie_tolerance`` (relative SSE) of the
best are tied; the tie goes to the lexicographically largest starts, i.e.
the marker on the joint stays on the lower link (the paper's convention of a
joint "at" marker k). Every tie is reported.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from itertools import combinations
from typing import Callable

import numpy as np

from spinedesign.errors import InfeasibleError, ProblemError
from spinedesign.kinematics.angles import fit_chains
from spinedesign.kinematics.chain import Chain, Structure
from spinedesign.modes.base import best_per_count, choose, subject_correlation
from spinedesign.modes.design.fit import (Bands, DesignFit, DesignOptions, feasible_start, fit_design,
                                          link_feasible, start_chain)
from spinedesign.study.fitdata import FitData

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
    screen : bool | None
        Rank the structures that the bounds cannot exclude by a fast
        fixed-geometry fit (the paper-mode solver, centres mid-band, on at
        most ``screen_frames`` frames) and fit only the ``screen_keep`` best
        of each joint count in full; the rest are "screened out" (not proven).
        None: on above 12 markers, where full enumeration is out of reach.
    screen_keep, screen_frames : int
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
    screen: bool | None = None
    screen_keep: int = 6
    screen_frames: int = 2000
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
    status: str  # "fitted", "bounded out", "screened out" or "infeasible"
    bound_m2: float  # lower bound on its SSE
    fit: DesignFit | None = None
    subject_mse_m2: dict[str, float] = field(default_factory=dict)
    tied_with: tuple[str, ...] = ()
    verification: Verification | None = None
    key_m2: float = float("nan")  # what the search ranks by (see search_key)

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

    def subject_correlation(self) -> dict | None:
        """Pearson and Spearman correlation of the per-structure errors of the
        first two subjects (the paper's Fig. 8b), over the fitted structures."""
        out = subject_correlation(self.groups, [s.subject_mse_m2 for s in self.scores if s.status == "fitted"])
        return None if out is None else {**out, "over": "fitted structures"}


# --------------------------------------------------------------------------- #
# Lower bounds.
# --------------------------------------------------------------------------- #
class GroupBounds:
    """Lower bounds on the SSE of contiguous marker groups, m^2.

    ``rigid(g, h)``: markers g..h-1 moving as one free rigid body with a free
    shape; ``fixed(h)``: markers 0..h-1 as free fixed points (the base).
    """

    def __init__(self, data: FitData):
        self.z = data.xy0[..., 0] + 1j * data.xy0[..., 1]  # (T, M)
        self.obs = data.observed
        self.complete = bool(self.obs.all())
        if self.complete:
            self.second = self.z.T @ self.z.conj()  # (M, M): sum_t z z^H
        w = data.weights
        n = np.maximum(w.sum(0), 1)
        mean = (self.z * w).sum(0) / n
        spread = (np.abs(self.z - mean) ** 2 * w).sum(0)
        self._fixed = np.r_[0.0, np.cumsum(spread)]
        self._cache: dict[tuple[int, int], float] = {}

    def fixed(self, stop: int) -> float:
        return float(self._fixed[stop])

    def rigid(self, first: int, stop: int) -> float:
        key = (first, stop)
        if key not in self._cache:
            self._cache[key] = self._rigid(first, stop)
        return self._cache[key]

    def _rigid(self, first: int, stop: int) -> float:
        m = stop - first
        if m < 2:
            return 0.0
        if self.complete:
            w = self.second[first:stop, first:stop]
        else:
            keep = self.obs[:, first:stop].all(1)
            zg = self.z[keep, first:stop]
            w = zg.T @ zg.conj()
        centre = np.eye(m) - 1.0 / m
        zz = centre @ w @ centre
        zz = 0.5 * (zz + zz.conj().T)
        return float(max(np.trace(zz).real - np.linalg.eigvalsh(zz)[-1], 0.0))

    def structure(self, s: Structure) -> float:
        bounds = list(s.starts) + [s.n_markers]
        return self.fixed(s.starts[0]) + sum(self.rigid(bounds[a], bounds[a + 1]) for a in range(s.n_joints))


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
    rest = np.asarray(rest, dtype=float)
    m = len(rest)
    bounds = GroupBounds(data)
    if structures is not None:
        per_count = [[s] for s in structures]
        options = replace(options, exhaustive=True)
        for s in structures:
            if not link_feasible(s, rest, options.design):
                raise InfeasibleError(f"search.joints {s.label(names)}: no centres in the bands are "
                                      f"{options.design.min_link_m * 1000:g} mm apart", settings=("search.joints",))
    else:
        check_joint_count(rest, names, options)
        per_count = [[Structure(m, s) for s in combinations(range(1, m), n)]
                     for n in range(1, options.max_joints + 1)]
    total = sum(len(c) for c in per_count)
    done = 0
    scores: list[DesignScore] = []
    for group in per_count:
        settled = _search_count(group, data, subject_of_frame, subjects, rest, names, bounds, options,
                                lambda k: progress(done + k, total) if progress else None, rate_hz)
        scores.extend(settled)
        done += len(group)
        if progress:
            progress(done, total)
    best = _best_per_count(scores, options.tie_tolerance)
    if options.verify:
        best = {n: verify_score(score, data, subject_of_frame, subjects, rest, options, rate_hz)
                for n, score in best.items()}
    scores = [_as_best(s, best) for s in scores]
    if not best:
        raise InfeasibleError("no structure meets the constraints")
    chosen = choose(best, options.tolerance, _key)
    return DesignSearchResult(tuple(scores), best, chosen, options, time.perf_counter() - t0, rest, subjects)


def _search_count(structures: list[Structure], data: FitData, subject_of_frame, subjects, rest, names,
                  bounds: GroupBounds, options: DesignSearchOptions, progress,
                  rate_hz: float | None = None) -> list[DesignScore]:
    feasible = [link_feasible(s, rest, options.design) for s in structures]
    lower = np.array([bounds.structure(s) if ok else np.inf for s, ok in zip(structures, feasible)])
    order = np.argsort(lower, kind="stable")
    screen = options.screen if options.screen is not None else rest.shape[0] > 12
    keep = None
    if screen and not options.exhaustive:
        candidates = [k for k in order if feasible[k]]
        upper = screening_errors([structures[k] for k in candidates], data, rest, options)
        keep = {candidates[j] for j in np.argsort(upper, kind="stable")[:options.screen_keep]}
        order = [candidates[j] for j in np.argsort(upper, kind="stable")] + [k for k in order if not feasible[k]]
    settled: dict[int, DesignScore] = {}
    incumbent = np.inf
    for rank, k in enumerate(order):
        s = structures[k]
        if not feasible[k]:
            settled[k] = DesignScore(s, s.label(names), "infeasible", float("inf"))
            continue
        if not options.exhaustive and lower[k] > incumbent * (1 + options.tie_tolerance):
            settled[k] = DesignScore(s, s.label(names), "bounded out", float(lower[k]))
            continue
        if keep is not None and k not in keep:
            settled[k] = DesignScore(s, s.label(names), "screened out", float(lower[k]))
            continue
        start = feasible_start(s, rest, options.design, start_chain(s, rest, options.design, 0.5, 0.5))
        if start is None:
            settled[k] = DesignScore(s, s.label(names), "infeasible", float(lower[k]))
            continue
        fit = fit_design(s, data, rest, options.design, starts=(start,), rate_hz=rate_hz)
        if fit.sse_m2 < lower[k] * (1 - 1e-9):
            log.warning("structure %s: fit %.6g below its bound %.6g", s.label(names), fit.sse_m2, lower[k])
        key = search_key(fit, options.design)
        settled[k] = DesignScore(s, s.label(names), "fitted", float(lower[k]), fit,
                                 subject_errors(fit, data, subject_of_frame, subjects), key_m2=key)
        incumbent = min(incumbent, key)
        if progress:
            progress(rank + 1)
    return [settled[k] for k in range(len(structures))]


def search_key(fit: DesignFit, options: DesignOptions) -> float:
    """What the search ranks by, as an SSE (m^2): the SSE, or for the
    worst-trial objective the worst trial's mean square times every sample
    (never below the SSE, so the SSE bounds still bound it)."""
    if options.objective == "worst_trial":
        return fit.objective * fit.n_samples
    return fit.sse_m2


def screening_errors(structures: list[Structure], data: FitData, rest: np.ndarray,
                     options: DesignSearchOptions) -> np.ndarray:
    """Each structure's SSE per sample with fixed geometry (rest shape,
    centres mid-band) on evenly spaced frames: the paper-mode solver, all
    structures of a joint count in one batch. A ranking, not a bound."""
    if not structures:
        return np.zeros(0)
    step = max(1, data.n_frames // options.screen_frames)
    sub = data.subset(np.arange(0, data.n_frames, step))
    n = structures[0].n_joints
    lo, hi = options.design.constraints.joint_bounds(n)
    chains = [start_chain(s, rest, options.design, 0.5, 0.5) for s in structures]
    out = []
    for k in range(0, len(chains), 512):  # bounded memory
        out.extend(f.mse_m2 for f in fit_chains([Chain(c.structure, c.centres, c.shape) for c in chains[k:k + 512]],
                                                sub, lo, hi))
    return np.array(out)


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
