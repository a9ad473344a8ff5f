"""The search over structures: which marker sites carry the joints.

Paper mode (Sec. II.C): every structure of 1..N joints among the M-1 sites
(markers 0..M-2) is fitted to every frame, each subject with links copied from
its own reference posture (as the paper fits each subject); a structure is
feasible when every joint-to-joint distance in the mean reference posture is
at least the minimum link length. For each joint count the feasible structure with the lowest error is
the best; the design is the fewest joints whose best RMS lies within
``tolerance`` of the best RMS with the most joints allowed.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from itertools import combinations
from typing import Callable

import numpy as np

from spinedesign.kinematics.chain import Chain, Structure
from spinedesign.errors import InfeasibleError, ProblemError
from spinedesign.modes.base import best_per_count, choose, subject_correlation
from spinedesign.kinematics.angles import (ErrorSummary, FitResult, GroupRotations, SolverOptions, fit_chains,
                                           with_angles)
from spinedesign.kinematics.certificate import CertificateSummary, certify, certify_many, repair
from spinedesign.study.fitdata import Group
from spinedesign.study.settings import Constraints
from spinedesign.threads import one_blas_thread

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SearchOptions:
    """What to search.

    Attributes
    ----------
    constraints : Constraints
        Joint count, minimum link (between consecutive joint centres in the
        reference posture) and joint range, SI units.
    tolerance : float
        Choose the fewest joints whose best RMS is within this fraction of the
        best RMS at ``max_joints``.
    verify_best : bool
        Certify the best structure of each joint count, and every contender
        within ``verify_margin`` of it, frame by frame, and re-solve the
        frames the certificate does not prove from several starts
        (:func:`_verified`). Re-solving only lowers an error, so a structure
        further than the margin above the best cannot overtake it unless it
        gains more than that.
    verify_margin : float
        Relative SSE margin of the contenders.
    solver : SolverOptions
    """

    constraints: Constraints = field(default_factory=Constraints)
    tolerance: float = 0.10
    verify_best: bool = True
    verify_margin: float = 0.05
    solver: SolverOptions = field(default_factory=SolverOptions)

    @property
    def max_joints(self) -> int:
        return self.constraints.max_joints

    @property
    def min_link_m(self) -> float:
        return self.constraints.min_link_m


@dataclass(frozen=True)
class PooledFit(ErrorSummary):
    """One structure fitted to every group, each with its own reference
    posture; errors pool every observed sample of every group."""

    parts: tuple[FitResult, ...]

    @property
    def sse_m2(self) -> float:
        return float(sum(p.sse_m2 for p in self.parts))

    @property
    def n_samples(self) -> int:
        return int(sum(p.n_samples for p in self.parts))

    @property
    def max_m(self) -> float:
        return float(max(p.max_m for p in self.parts))

    @property
    def n_unconverged(self) -> int:
        return int(sum(p.n_unconverged for p in self.parts))

    @property
    def restart_improved_frames(self) -> int:
        return int(sum(p.restart_improved_frames for p in self.parts))

    @property
    def restart_gain_m2(self) -> float:
        return float(sum(p.restart_gain_m2 for p in self.parts))


@dataclass(frozen=True)
class StructureScore:
    """One structure's fit and feasibility."""

    structure: Structure
    label: str
    feasible: bool
    shortest_link_m: float
    fit: PooledFit
    subject_mse_m2: dict[str, float]
    verified: bool = False
    certificate: CertificateSummary | None = None  # per-frame global optimality of the angles

    @property
    def n_joints(self) -> int:
        return self.structure.n_joints


@dataclass(frozen=True)
class SearchResult:
    """Every structure's score, the best per joint count, and the design."""

    scores: tuple[StructureScore, ...]
    best: dict[int, StructureScore]
    chosen: StructureScore
    options: SearchOptions
    elapsed_s: float
    max_feasible_joints: int
    reference: np.ndarray  # (M, 2) the robot's: the mean of the groups' reference postures
    groups: tuple[str, ...]

    def subject_correlation(self) -> dict | None:
        """Pearson and Spearman correlation of the per-structure errors of the
        first two subjects (the paper's Fig. 8b), over every structure."""
        return subject_correlation(self.groups, [s.subject_mse_m2 for s in self.scores])


def joint_spacing(reference: np.ndarray, sites: tuple[int, ...]) -> float:
    """Shortest distance between consecutive joint sites, metres (inf for one joint)."""
    if len(sites) < 2:
        return float("inf")
    pts = reference[list(sites)]
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).min())


def max_feasible_joints(reference: np.ndarray, min_link_m: float) -> int:
    """The most joints that fit on the M-1 sites with every consecutive pair at
    least ``min_link_m`` apart (dynamic programming over the sites)."""
    n_sites = len(reference) - 1
    most = np.ones(n_sites, dtype=int)
    for k in range(n_sites):
        for j in range(k):
            if np.linalg.norm(reference[k] - reference[j]) >= min_link_m:
                most[k] = max(most[k], most[j] + 1)
    return int(most.max()) if n_sites else 0


def check_feasible(reference: np.ndarray, names: tuple[str, ...], options: SearchOptions) -> int:
    """Raise InfeasibleError if ``max_joints`` cannot be met; return the most
    joints the minimum link length allows."""
    if len(reference) < 2:
        raise ProblemError("markers: need at least 2 spine markers")
    if options.max_joints > len(reference) - 1:
        raise InfeasibleError(
            f"constraints.max_joints {options.max_joints}: {len(reference)} markers give only {len(reference) - 1} "
            "joint sites", settings=("constraints.max_joints",))
    most = max_feasible_joints(reference, options.min_link_m)
    if options.max_joints > most:
        length = float(np.linalg.norm(np.diff(reference, axis=0), axis=1).sum())
        raise InfeasibleError(
            f"constraints.max_joints {options.max_joints} with constraints.min_link_mm {options.min_link_m * 1000:g} "
            f"mm: the back is {length * 1000:.0f} mm from {names[0]} to {names[-1]} and fits at most {most} joint(s) "
            f"{options.min_link_m * 1000:g} mm apart", settings=("constraints.max_joints", "constraints.min_link_mm"))
    return most


@one_blas_thread
def search_structures(groups: list[Group], names: tuple[str, ...], options: SearchOptions,
                      progress: Callable[[int, int], None] | None = None) -> SearchResult:
    """Fit every structure of 1..max_joints joints (paper mode) and pick the design.

    Each group (subject) is fitted with links copied from its own reference
    posture; a structure's error pools every group. Feasibility and the
    robot's dimensions use the mean of the groups' reference postures.

    Parameters
    ----------
    groups : list[Group]
    names : tuple[str, ...]
        Marker names, bottom to top.
    options : SearchOptions
    progress : callable, optional
        Called as ``progress(done, total)`` in structures.
    """
    start = time.perf_counter()
    reference = np.mean([g.reference for g in groups], axis=0)
    most = check_feasible(reference, names, options)
    n_markers = len(reference)
    rotations = [GroupRotations(g.reference, g.data) for g in groups]
    counts = [[Structure.at_sites(s, n_markers) for s in combinations(range(n_markers - 1), n)]
              for n in range(1, options.max_joints + 1)]
    total = sum(len(c) for c in counts)
    done = 0
    scores: list[StructureScore] = []
    for structures in counts:
        n = structures[0].n_joints
        lo, hi = options.constraints.joint_bounds(n)
        per_group = [fit_chains([Chain.paper(s, g.reference) for s in structures], g.data, lo, hi, options.solver,
                                rotations=rot) for g, rot in zip(groups, rotations)]
        # The dual check alone for every structure; the reported ones get the SDP too (_verified).
        certs = [certify_many([f.chain for f in fits], g.data, [f.q for f in fits], lo, hi, sdp=False)
                 for g, fits in zip(groups, per_group)]
        for k, structure in enumerate(structures):
            parts = tuple(fits[k] for fits in per_group)
            summary = CertificateSummary.pooled([c[k] for c in certs])
            scores.append(_score(structure, parts, groups, names, reference, options, certificate=summary))
        done += len(structures)
        if progress:
            progress(done, total)
    best = _best_per_count(scores)
    if options.verify_best:
        contenders = [s for s in scores if s.feasible and
                      s.fit.sse_m2 <= best[s.n_joints].fit.sse_m2 * (1 + options.verify_margin)]
        verified = {s.structure: _verified(s, groups, names, reference, options) for s in contenders}
        scores = [verified.get(s.structure, s) for s in scores]
        best = _best_per_count(scores)
    chosen = choose(best, options.tolerance, lambda s: s.fit.mse_m2)
    return SearchResult(tuple(scores), best, chosen, options, time.perf_counter() - start, most, reference,
                        tuple(g.name for g in groups))


def _score(structure: Structure, parts: tuple[FitResult, ...], groups: list[Group], names, reference: np.ndarray,
           options: SearchOptions, verified: bool = False,
           certificate: CertificateSummary | None = None) -> StructureScore:
    spacing = joint_spacing(reference, structure.sites)
    feasible = spacing >= options.min_link_m - 1e-12
    per_subject = {g.name: p.mse_m2 for g, p in zip(groups, parts)}
    return StructureScore(structure, structure.label(names), bool(feasible), spacing, PooledFit(parts), per_subject,
                          verified, certificate)


def _best_per_count(scores: list[StructureScore]) -> dict[int, StructureScore]:
    """The feasible structure of lowest error per joint count; ties (to
    rounding) go to the structure listed first: the lowest sites."""
    best = best_per_count(scores, lambda s: s.fit.sse_m2 if s.feasible else None, 1e-12, lambda tied: tied[0])
    return {n: pick for n, (pick, _) in best.items()}


def _verified(score: StructureScore, groups: list[Group], names, reference, options: SearchOptions) -> StructureScore:
    """Prove or repair a contender's angles frame by frame: the certificate
    (dual check, the SDP on at most ``VERIFY_SDP_FRAMES`` frames it leaves
    open) settles a frame for good; every frame it does not certify is
    re-solved from the relaxation's solution, each joint turned by pi, the
    reference posture and random starts (:func:`repair`), and the lowest
    angles are kept."""
    lo, hi = options.constraints.joint_bounds(score.n_joints)
    parts, certs = zip(*(_certified_part(part, g, lo, hi) for part, g in zip(score.fit.parts, groups)))
    fit = PooledFit(parts)
    if fit.restart_improved_frames:
        log.warning("structure %s: the certificate rejected %d frame(s); re-solving lowered the SSE by %.3g m^2",
                    score.label, fit.restart_improved_frames, fit.restart_gain_m2)
    return _score(score.structure, parts, groups, names, reference, options, verified=True,
                  certificate=CertificateSummary.pooled(list(certs)))


#: Frames per fit on which verification solves the SDP relaxation (each a few ms).
VERIFY_SDP_FRAMES = 20


def _certified_part(part: FitResult, group: Group, lo: np.ndarray, hi: np.ndarray):
    """One group's fit, certified, with its rejected frames repaired where
    that lowers them (the count and gain go to ``restart_improved_frames``
    and ``restart_gain_m2``)."""
    cert = certify(part.chain, group.data, part.q, lo, hi, max_sdp_frames=VERIFY_SDP_FRAMES)
    if cert.all_certified:
        return replace(part, restart_improved_frames=0, restart_gain_m2=0.0), cert
    q, fixed = repair(part.chain, group.data, part.q, lo, hi, cert, max_sdp_frames=VERIFY_SDP_FRAMES)
    lower = fixed.cost_m2 < cert.cost_m2 * (1 - 1e-12) - 1e-18
    if not lower.any():
        return replace(part, restart_improved_frames=0, restart_gain_m2=0.0), cert
    repaired = with_angles(part, group.data, q)
    gain = float((cert.cost_m2 - fixed.cost_m2)[lower].sum())
    return replace(repaired, restart_improved_frames=int(lower.sum()), restart_gain_m2=gain), fixed


def rescore(result: SearchResult, groups: list[Group], names: tuple[str, ...],
            options: SearchOptions, verified_cache: dict | None = None) -> SearchResult:
    """The search as if run with ``options`` (a smaller or equal max_joints,
    any min_link_m and tolerance; the same joint range and solver): the fits
    do not depend on the minimum link, so feasibility is flagged again from
    each structure's joint spacing, the best per count picked again, and any
    new contender verified as :func:`search_structures` would.
    ``verified_cache`` (structure -> verified score) saves verifying a
    structure again for another minimum link of the same search."""
    cache = {} if verified_cache is None else verified_cache
    most = check_feasible(result.reference, names, options)
    scores = [replace(s, feasible=bool(s.shortest_link_m >= options.min_link_m - 1e-12))
              for s in result.scores if s.n_joints <= options.max_joints]
    best = _best_per_count(scores)
    if options.verify_best:
        contenders = [s for s in scores if s.feasible and
                      s.fit.sse_m2 <= best[s.n_joints].fit.sse_m2 * (1 + options.verify_margin)]
        for s in contenders:
            if not s.verified and s.structure not in cache:
                cache[s.structure] = _verified(s, groups, names, result.reference, options)
        verified = {s.structure: s if s.verified else cache[s.structure] for s in contenders}
        scores = [verified.get(s.structure, s) for s in scores]
        best = _best_per_count(scores)
    chosen = choose(best, options.tolerance, lambda s: s.fit.mse_m2)
    return SearchResult(tuple(scores), best, chosen, options, result.elapsed_s, most, result.reference,
                        result.groups)
