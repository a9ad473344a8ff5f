"""The 3D search: joint sites, and which axes each joint keeps.

A candidate is a structure (link starts, as in the planar search) with an
axis set per joint drawn from the offered axes. The design rule extends the
paper's: the joints by its rule with every offered axis free, then the
fewest actuated axes (not joints) for them whose error is within the
tolerance of the best with every axis free at the most joints searched.

1. **Sites, every axis free, per joint count: branch and bound.** Each
   structure's proven bound (:mod:`.bounds`: free rigid links, the base
   exact; it holds for every geometry and axis set) puts it in a heap; the
   top is fitted with every offered axis at every joint; once the top's bound
   is above the best fit of its count, the rest are bounded out. The best of
   the largest count sets the threshold ``tau = best (1 + tolerance)^2``
   (SSE, i.e. RMS within the tolerance), and the paper's rule picks the
   joints: the fewest whose best sites are within tau.
2. **Axis sets of those sites, top down.** Every candidate with one axis
   fewer is fitted, warm-started from its parent's fit (the dropped axis'
   angles removed), and expanded in turn while it stays within tau. Taking
   an axis away cannot lower the optimum (the smaller set is the larger one
   with an angle held at zero), so a candidate above tau has no subset within
   tau, and every candidate within tau is reached through its supersets.
3. **The choice**: the fewest actuated axes within tau, then the lowest
   error.

So, relative to the fits (each a local optimum from its start, as in planar
design mode), the sites of each joint count are exact with every axis free,
and for the chosen sites the fewest axes within tau and the best per axis
count at and above the chosen count are exact. Designs with more joints are
not searched for fewer axes: each joint is a module to build, so the joint
count is settled first, as in the paper. Below the chosen count every
candidate of the chosen sites is proven to exceed tau, and the best found on
the explored region's border is shown.
Ties within ``tie_tolerance`` go to the larger link starts, then to the
axis sets in the order (flexion, lateral, twist).
"""

from __future__ import annotations

import heapq
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from itertools import combinations

import numpy as np

from spinedesign.errors import InfeasibleError
from spinedesign.kinematics.chain import Structure
from spinedesign.kinematics.spatial import SpatialStructure
from spinedesign.modes.spatial.bounds import SpatialGroupBounds
from spinedesign.modes.spatial.fit import SpatialData, SpatialFit, feasible_start, fit_spatial
from spinedesign.modes.spatial.statement import SpatialBands, SpatialOptions


@dataclass(frozen=True)
class SpatialSearchOptions:
    """The 3D search's settings: the most joints, the axes offered at every
    joint, the choice tolerance (a fraction of RMS), the tie tolerance
    (relative SSE), restarts of the chosen fit, and an optional time limit, s."""

    fit: SpatialOptions = field(default_factory=SpatialOptions)
    max_joints: int = 4
    axes: tuple[str, ...] = ("flexion", "lateral", "twist")
    tolerance: float = 0.10
    tie_tolerance: float = 1e-6
    restarts: int = 2
    time_limit_s: float | None = None


@dataclass(frozen=True)
class SpatialScore:
    """One candidate: a structure with axis sets, how it was settled, its
    proven site bound (m^2) and its fit (None unless fitted)."""

    structure: SpatialStructure
    label: str
    status: str  # "fitted", "bounded out", "above threshold", "infeasible", "unsettled"
    bound_m2: float
    fit: SpatialFit | None = None
    parent: str = ""  # the candidate it was warm-started from
    restarts: tuple[float, ...] = ()  # SSE of each restart of a reported fit, m^2

    @property
    def n_joints(self) -> int:
        return self.structure.n_joints

    @property
    def n_axes(self) -> int:
        return self.structure.n_axes

    @property
    def sse_m2(self) -> float:
        return self.fit.sse_m2 if self.fit is not None else np.inf

    @property
    def key(self) -> float:
        """What the choice compares: the squared degrees-of-freedom corrected RMS, m^2."""
        return self.fit.rms_dof_m ** 2 if self.fit is not None else np.inf


@dataclass(frozen=True)
class SpatialSearchResult:
    """A finished 3D search (see the module docstring)."""

    scores: tuple[SpatialScore, ...]
    best: dict[int, SpatialScore]  # per joint count: the best fit with every axis free
    best_axes: dict[int, SpatialScore]  # per actuated-axis count: the best candidate fitted
    chosen: SpatialScore
    threshold_m2: float
    n_samples: int
    options: SpatialSearchOptions
    elapsed_s: float
    rest: np.ndarray
    names: tuple[str, ...]
    groups: tuple[str, ...]
    complete: bool  # False when a time limit left candidates unsettled

    def exact_axes(self, n_axes: int) -> bool:
        """Whether the best of ``n_axes`` over the explored sites is proven
    (relative to the fits): at and above the chosen count."""
        return self.complete and n_axes >= self.chosen.n_axes

    def subject_correlation(self) -> dict | None:
        return None


def axis_subsets(offered: tuple[str, ...]) -> list[tuple[str, ...]]:
    """Every non-empty subset of the offered axes, in canonical order."""
    out = []
    for r in range(len(offered), 0, -1):
        out.extend(combinations(offered, r))
    return out


def feasible(structure: Structure, rest: np.ndarray, options: SpatialOptions) -> bool:
    """Whether the centres can keep the minimum link: some point of a grid
    over the bands (each band's ends and middle, at the surface, half and
    full depth) keeps it (see :func:`.fit.feasible_start`). A structure
    feasible only off the grid is counted infeasible."""
    bands = SpatialBands.of(structure, rest, options.max_depth_m)
    try:
        feasible_start(bands, bands.middle(), options.min_link_m)
    except ValueError:
        return False
    return True


def _drop_axis(fit: SpatialFit, child: SpatialStructure) -> np.ndarray:
    """The parent's angles without the dropped axis (the child's angles in its order)."""
    parent = fit.chain.structure
    keep = [i for i, (j, a) in enumerate(zip(parent.angle_joint, parent.angle_axis))
            if a in child.axes[j]]
    return fit.q[:, keep]


def _tie_key(score: SpatialScore) -> tuple:
    """Among tied candidates: the larger link starts, then the axes in canonical order."""
    order = {"flexion": 0, "lateral": 1, "twist": 2}
    return (tuple(-g for g in score.structure.structure.starts),
            tuple(tuple(order[a] for a in ax) for ax in score.structure.axes))


def _best(scores: list[SpatialScore], tie: float) -> SpatialScore:
    low = min(s.key for s in scores)
    tied = [s for s in scores if s.key <= low * (1 + tie)]
    return min(tied, key=_tie_key)


class _Clock:
    def __init__(self, limit_s: float | None):
        self.deadline = None if limit_s is None else time.perf_counter() + limit_s

    @property
    def out(self) -> bool:
        return self.deadline is not None and time.perf_counter() > self.deadline


def search_spatial(data: SpatialData, rest: np.ndarray, names: tuple[str, ...], owners: tuple[int, ...],
                   options: SpatialSearchOptions, subjects: tuple[str, ...] = ("S1",),
                   structures: tuple[Structure, ...] | None = None,
                   progress: Callable[[int, int], None] | None = None) -> SpatialSearchResult:
    """Search sites and axis sets (see the module docstring). ``rest``: the
    reference posture (P, 3), m; ``owners``: the attached points' owning
    spine markers; ``structures``: search only these sites (``search.joints``)."""
    t0 = time.perf_counter()
    clock = _Clock(options.time_limit_s)
    m = len(names)
    fit_opts = options.fit
    bounds = SpatialGroupBounds(data.xyz, rest, m, owners)
    if structures is None:
        structures = tuple(Structure(m, s) for n in range(1, options.max_joints + 1)
                           for s in combinations(range(1, m), n))
    full_axes = tuple(a for a in ("flexion", "lateral", "twist") if a in options.axes)
    scores: dict[tuple, SpatialScore] = {}
    fits_done = [0]

    def fit(st: SpatialStructure, parent: SpatialScore | None, bound: float) -> SpatialScore:
        theta0 = q0 = None
        if parent is not None and parent.fit is not None:
            theta0, q0 = parent.fit.band_coords, _drop_axis(parent.fit, st)
        f = fit_spatial(st, data, rest, fit_opts, theta0=theta0, q0=q0)
        fits_done[0] += 1
        if progress:
            progress(fits_done[0], 0)
        return SpatialScore(st, st.label(names), "fitted", bound, f, parent.label if parent else "")

    # 1. Every axis free: branch and bound per joint count.
    feasible_structures, infeasible = [], []
    for s in structures:
        (feasible_structures if feasible(s, rest, fit_opts) else infeasible).append(s)
    if not feasible_structures:
        raise InfeasibleError("no structure meets the constraints (the minimum link between the bands)",
                              settings=("constraints.min_link_mm", "constraints.max_joints"))
    site_bound = {s.starts: bounds.structure(s.starts) for s in feasible_structures}
    full = {s.starts: SpatialStructure(s, tuple(full_axes for _ in s.starts), owners) for s in feasible_structures}
    best_full: dict[int, SpatialScore] = {}
    complete = True
    for n in sorted({s.n_joints for s in feasible_structures}):
        heap = [(site_bound[s.starts], s.starts) for s in feasible_structures if s.n_joints == n]
        heapq.heapify(heap)
        while heap:
            b, starts = heap[0]
            inc = best_full.get(n)
            if inc is not None and b > inc.sse_m2 * (1 + options.tie_tolerance):
                break
            if clock.out:
                complete = False
                break
            heapq.heappop(heap)
            score = fit(full[starts], None, b)
            scores[(starts, full[starts].axes)] = score
            if inc is None or score.sse_m2 < inc.sse_m2:
                best_full[n] = score
        for b, starts in heap:
            scores[(starts, full[starts].axes)] = SpatialScore(full[starts], full[starts].label(names),
                                                               "bounded out" if complete else "unsettled", b)
    top = best_full[max(best_full)]
    tau = top.key * (1 + options.tolerance) ** 2

    # 2. The root: the paper's rule on every-axis errors, the fewest joints within tau.
    roots = [best_full[min(n for n in best_full if best_full[n].key <= tau)]]
    n_obs = data.n_samples

    # 3. Axis sets, top down from every root within tau.
    frontier = list(roots)
    while frontier:
        parent = frontier.pop()
        st = parent.structure
        for j, ax in enumerate(st.axes):
            for drop in ax:
                kept = tuple(a for a in ax if a != drop)
                if not kept:
                    continue
                child_axes = st.axes[:j] + (kept,) + st.axes[j + 1:]
                key = (st.structure.starts, child_axes)
                if key in scores:
                    continue
                child = SpatialStructure(st.structure, child_axes, owners)
                if clock.out:
                    complete = False
                    scores[key] = SpatialScore(child, child.label(names), "unsettled", parent.bound_m2)
                    continue
                score = fit(child, parent, parent.bound_m2)
                if score.key > tau:
                    score = replace(score, status="above threshold")
                # Its subsets' SSE are at least its own, and their degrees of
                # freedom at most those of one axis per joint: below that floor
                # none can come within tau.
                floor_dof = 3 * n_obs - child.n_joints * data.n_frames - 2 * child.n_joints
                if 3 * score.sse_m2 / floor_dof <= tau:
                    frontier.append(score)
                scores[key] = score
    fitted = [s for s in scores.values() if s.fit is not None]
    best_axes: dict[int, SpatialScore] = {}
    for k in sorted({s.n_axes for s in fitted}):
        best_axes[k] = _best([s for s in fitted if s.n_axes == k], options.tie_tolerance)
    within = [k for k, s in best_axes.items() if s.key <= tau]
    chosen = best_axes[min(within)] if within else top
    chosen = _restarted(chosen, data, rest, options)
    best_axes[chosen.n_axes] = chosen
    scores[(chosen.structure.structure.starts, chosen.structure.axes)] = chosen
    fitted = [s for s in scores.values() if s.fit is not None]  # the chosen one as restarted
    best_full = {n: _best([s for s in fitted if s.n_joints == n and s.structure == full[s.structure.starts]],
                          options.tie_tolerance) for n in best_full}
    unfit = [SpatialStructure(s, tuple(full_axes for _ in s.starts), owners) for s in infeasible]
    rows = list(scores.values()) + [SpatialScore(st, st.label(names), "infeasible", np.inf) for st in unfit]
    rows.sort(key=lambda s: (s.n_joints, s.structure.structure.starts, -s.n_axes, _tie_key(s)))
    return SpatialSearchResult(tuple(rows), best_full, best_axes, chosen, tau, data.n_samples, options,
                               time.perf_counter() - t0, rest, names, subjects, complete)


def _restarted(score: SpatialScore, data: SpatialData, rest: np.ndarray, options: SpatialSearchOptions
               ) -> SpatialScore:
    """The chosen fit checked by restarts from other band points (a quarter
    and three quarters of the depth, the ends of the segments); a better
    restart replaces it. Each restart's SSE is kept."""
    if options.restarts <= 0:
        return score
    bands = SpatialBands.of(score.structure.structure, rest, options.fit.max_depth_m)
    up = bands.upper
    starts = [np.ravel(np.c_[0.5 * up[0::2], 0.25 * up[1::2]]), np.ravel(np.c_[0.5 * up[0::2], 0.75 * up[1::2]]),
              np.ravel(np.c_[0.25 * up[0::2], 0.5 * up[1::2]]), np.ravel(np.c_[0.75 * up[0::2], 0.5 * up[1::2]])]
    best, sses = score, []
    for theta0 in starts[: options.restarts]:
        try:
            f = fit_spatial(score.structure, data, rest, options.fit, theta0=theta0)
        except ValueError:
            continue
        sses.append(f.sse_m2)
        if f.sse_m2 < best.sse_m2 * (1 - 1e-9):
            best = replace(best, fit=f)
    return replace(best, restarts=tuple(sses))
