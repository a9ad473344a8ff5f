"""What every mode offers the rest of the pipeline.

A mode decides how a chain's geometry is fitted and how the structures (which
markers ride on which link) are searched. Paper mode copies each link from
the reference posture and fits the angles frame by frame (the paper's
Sec. II.C); design mode fits the geometry to the whole trajectory with the
robot's constraints. Everything downstream (dimensioning, design.json, the
plots, the sweep, the impression study) talks to a mode only through
:class:`Mode`, so nothing outside ``modes/`` asks which mode it is; a new mode
is a new subpackage with one object that satisfies it, registered in
:mod:`spinedesign.modes`.

Lengths are metres and angles radians throughout; the records and tables a
mode returns for the outputs are in mm and degrees, named in every key.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

import numpy as np
import pandas as pd

from spinedesign.dimension.spine import SpineDesign
from spinedesign.errors import ProblemError
from spinedesign.kinematics.certificate import CertificateSummary
from spinedesign.kinematics.chain import Chain, Structure
from spinedesign.study.problem import ProblemSpec
from spinedesign.study.study import Study

Progress = Callable[[int, int], None]


class Score(Protocol):
    """One structure of a search."""

    structure: Structure
    label: str

    @property
    def n_joints(self) -> int: ...


class ModeResult(Protocol):
    """A finished search: every structure's score, the best per joint count
    and the chosen one (the design), the subjects it pooled, and its time."""

    scores: tuple[Score, ...]
    best: dict[int, Score]
    chosen: Score
    elapsed_s: float
    groups: tuple[str, ...]

    def subject_correlation(self) -> dict | None: ...


@dataclass(frozen=True)
class PointSet:
    """Structures drawn as points of the error plot: x is the joint count
    (jittered), y the RMS error in mm; ``role`` picks the style."""

    role: str  # "structures", "infeasible" or "bounds"
    label: str
    x: np.ndarray
    y_mm: np.ndarray


@dataclass(frozen=True)
class ErrorPlot:
    """What the error-against-joints plot (the paper's Fig. 8a) shows."""

    title: str
    points: tuple[PointSet, ...]
    best_label: str
    counts: tuple[int, ...]
    best_mm: tuple[float, ...]
    subject_best_mm: dict[str, tuple[float, ...]]  # per subject: its best per count ({} for one subject)
    chosen_label: str
    chosen_n: int
    chosen_mm: float
    x_label: str = "number of movable joints"
    y_label: str = "RMS marker error (mm)"


class Mode(Protocol):
    """One way of fitting and searching chains (see the module docstring)."""

    name: str
    #: What the spec sheet says about how this mode's error relates to the robot ("" for nothing).
    sheet_note: str
    #: Problem keys applied after the fit: sweep cases that differ only in
    #: these share one search (see :mod:`spinedesign.sweep.run`).
    post_fit_keys: tuple[str, ...]

    def check(self, spec: ProblemSpec) -> None:
        """ProblemError if the problem's settings ask for what this mode does not do."""

    def most_joints(self, study: Study) -> int:
        """The most joints, at most ``constraints.max_joints``, that the
        constraints admit on the study's spine (0 if not even one)."""

    def search(self, study: Study, progress: Progress | None = None) -> ModeResult:
        """Search the structures of the study (or fit the one its settings name) and choose the design."""

    def restrict(self, result: ModeResult, study: Study, shared: dict) -> ModeResult:
        """The search as if run under ``study``'s settings (at most as many
        joints; another minimum link or choice tolerance); ``shared`` keeps
        work that the cases of one sweep unit can reuse."""

    def dimension(self, study: Study, result: ModeResult) -> SpineDesign:
        """The chosen structure as a dimensioned spine (metres, radians)."""

    def structures_table(self, result: ModeResult) -> pd.DataFrame:
        """structures.csv: one row per structure (mm in the column names)."""

    def record(self, study: Study, result: ModeResult, design: SpineDesign) -> dict:
        """design.json's mode-specific part: the fit, the search, the choice."""

    def reference_record(self, study: Study, result: ModeResult) -> dict:
        """design.json's reference posture(s), mm."""

    def robot_motion(self, study: Study, result: ModeResult, design: SpineDesign
                     ) -> tuple[Chain, np.ndarray, list[np.ndarray]]:
        """The robot's chain, its origin (the base marker's rest place, m) and
        each trial's fitted angles (study order, rad)."""

    def settled(self, result: ModeResult) -> dict[str, int]:
        """How many structures were settled in each way ({} where every one is fitted)."""

    def optimality(self, result: ModeResult) -> dict:
        """What is proven about the chosen design: ``claim`` (one line for
        the summary), ``angles`` (its certificate, or None) and ``search``
        (how the structure choice is settled)."""

    #: The error plot's file name.
    error_plot_file: str

    def error_plot(self, result: ModeResult) -> ErrorPlot:
        """The error-against-joints plot's content."""

    def posture_fit(self, result: ModeResult, n_joints: int, group: int) -> Any:
        """The best fit of ``n_joints`` seen from subject ``group``: it has
        ``chain`` and ``q`` for the posture plot."""

    def replay(self, study: Study, structure: Structure, centres_m: np.ndarray | None) -> dict[str, np.ndarray]:
        """Fit a recorded structure again (from its recorded centres,
        relative to the base marker, m, where the mode records them) and
        return each trial's robot marker positions, (n_frames, M, 2), m."""


S = TypeVar("S")


def certificate_columns(c: CertificateSummary | None) -> dict:
    """structures.csv's certificate columns of one structure's fit: whether
    every frame's angles are certified globally optimal, how many are, and
    the largest per-frame RMS gap (mm) to the best possible angles; blank
    where the fit has no certificate."""
    if c is None:
        return {"certified": "", "certified_frames": np.nan, "certificate_gap_mm": np.nan}
    return {"certified": c.all_certified, "certified_frames": c.certified, "certificate_gap_mm": c.max_gap_mm}


def optimality_claim(c: CertificateSummary | None, geometry: str, missing: str = "") -> str:
    """The summary's line on the chosen fit's angles: "certified optimal"
    only when every frame is."""
    if c is None:
        return f"angles not certified: {missing}"
    how = "Lagrangian dual check" + (f", SDP relaxation on {c.sdp_frames} frame(s)" if c.sdp_frames else "")
    if c.all_certified:
        return f"angles certified optimal in all {c.frames} frames for {geometry} ({how})"
    gap = f"{c.rms_gap_mm:.3g} mm" if np.isfinite(c.rms_gap_mm) else "unbounded"
    return (f"angles certified in {c.certified} of {c.frames} frames for {geometry}: the RMS is at most {gap} "
            f"above the optimum ({how})")


def best_per_count(scores: Iterable[S], key: Callable[[S], float | None], tie_tolerance: float,
                   prefer: Callable[[list[S]], S]) -> dict[int, tuple[S, list[S]]]:
    """Per joint count, the best score and the scores tied with it.

    ``key`` is what the choice ranks by (a sum or mean of squares, m^2; None
    for a structure that cannot be chosen). Scores within ``tie_tolerance``
    (relative) of the lowest are tied and ``prefer`` picks one of them.
    """
    by_count: dict[int, list[S]] = {}
    for s in scores:
        if key(s) is not None:
            by_count.setdefault(s.n_joints, []).append(s)
    out = {}
    for n in sorted(by_count):
        low = min(key(s) for s in by_count[n])
        tied = [s for s in by_count[n] if key(s) <= low * (1 + tie_tolerance)]
        out[n] = (prefer(tied), tied)
    return out


def choose(best: Mapping[int, S], tolerance: float, key: Callable[[S], float]) -> S:
    """The paper's rule: the fewest joints whose best RMS is within
    ``tolerance`` (a fraction) of the best RMS at the largest joint count
    searched. ``key`` is a mean square (m^2), so RMS within the tolerance is
    a key within ``(1 + tolerance)^2``."""
    top = best[max(best)]
    for n in sorted(best):
        if key(best[n]) <= key(top) * (1.0 + tolerance) ** 2:
            return best[n]
    return top


def parse_joints(text: str, names: Sequence[str]) -> Structure:
    """The structure a ``search.joints`` setting names, ``A+B+C``: each name
    is the top marker of the link below a joint (as ``design.json`` lists
    them), bottom to top."""
    names = tuple(names)
    parts = [p.strip() for p in text.split("+")]
    starts = []
    for p in parts:
        if p not in names:
            raise ProblemError(f"search.joints {text!r}: {p!r} is not a spine marker (markers: {', '.join(names)})",
                               settings=("search.joints",))
        k = names.index(p)
        if k == len(names) - 1:
            raise ProblemError(f"search.joints {text!r}: {p!r} is the top marker; no link above it",
                               settings=("search.joints",))
        starts.append(k + 1)
    if any(b <= a for a, b in zip(starts, starts[1:])):
        raise ProblemError(f"search.joints {text!r}: give each joint once, bottom to top", settings=("search.joints",))
    return Structure(len(names), tuple(starts))


def trial_angles(q: np.ndarray, trial_of_frame: np.ndarray, names: Sequence[str]) -> dict[str, np.ndarray]:
    """A fit's angles (n_frames, n) split by trial name."""
    return {name: q[trial_of_frame == k] for k, name in enumerate(names)}


def subject_rms_columns(subject_mse_m2: Mapping[str, float]) -> dict[str, float]:
    """structures.csv's per-subject columns, ``rms_mm_<subject>``."""
    return {f"rms_mm_{subj}": float(np.sqrt(mse)) * 1000 for subj, mse in subject_mse_m2.items()}


def subject_correlation(subjects: Sequence[str], errors: list[Mapping[str, float]]) -> dict | None:
    """Pearson and Spearman correlation between the first two subjects' errors
    over structures (``errors``: per structure, subject -> MSE), as in the
    paper's Fig. 8b; None with fewer than 2 subjects or 3 finite pairs."""
    subjects = list(subjects)
    if len(subjects) < 2 or len(errors) < 3:
        return None
    a = np.array([e[subjects[0]] for e in errors])
    b = np.array([e[subjects[1]] for e in errors])
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3:
        return None
    return {"subjects": subjects[:2], "n_structures": int(ok.sum()),
            "pearson": float(np.corrcoef(a[ok], b[ok])[0, 1]),
            "spearman": float(np.corrcoef(average_ranks(a[ok]), average_ranks(b[ok]))[0, 1])}


def average_ranks(x: np.ndarray) -> np.ndarray:
    """1-based ranks of ``x``, ties sharing their average rank (Spearman's
    ranks; numpy here, as importing scipy.stats cost every command 0.5-0.7 s)."""
    _, index, counts = np.unique(np.asarray(x), return_inverse=True, return_counts=True)
    last = np.cumsum(counts)
    return (last - (counts - 1) / 2.0)[index.ravel()]
