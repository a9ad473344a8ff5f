"""The loaded study: every trial read, in metres, projected to the sagittal
plane and checked, with its reference posture and base (:func:`load_study`)."""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np

from spinedesign.errors import DataError, ProblemError
from spinedesign.files.names import check_study_names
from spinedesign.recordings.readers import read_trial
from spinedesign.recordings.trial import Trial
from spinedesign.study.fitdata import FitData, Group
from spinedesign.study.glitches import drop_glitches
from spinedesign.study.markers import SpinePoint, parse_markers, spine_length, spine_positions
from spinedesign.study.plane import (Planarity, PlaneAxes, PlaneOptions, Recording, SagittalFrame,
                                     orient_frames, planarity, trial_axes)

from spinedesign.study.problem import ProblemSpec
from spinedesign.study.settings import Constraints

log = logging.getLogger(__name__)

#: A spine shorter or longer than this (bottom to top, along the markers) is
#: taken as data in the wrong units.
SPINE_LENGTH_RANGE_M = (0.10, 1.50)


@dataclass(frozen=True)
class LoadedTrial:
    """A trial of the study, projected.

    ``xy`` has shape (n_frames, M, 2), metres, x forward, y up, in the frame
    of the base (origin at the bottom marker's reference position, or at the
    bottom marker itself with a following base). NaN where missing.
    """

    name: str
    subject: str
    motion: str
    path: Path
    trial: Trial
    xy: np.ndarray
    frame: SagittalFrame
    #: 3D studies only (``search.axes``): body coordinates (forward, up,
    #: lateral to the right) of the spine markers then the attached ones,
    #: (n_frames, P, 3), m, in the base frame as ``xy``; None in a planar study.
    xyz: np.ndarray | None = None


@dataclass(frozen=True)
class Study:
    """A validated study, ready to fit."""

    spec: ProblemSpec
    points: tuple[SpinePoint, ...]
    trials: tuple[LoadedTrial, ...]
    frames: dict[str, SagittalFrame]  # per subject, trial or "study" (see PlaneSpec.per)
    planarity: Planarity
    references: dict[str, np.ndarray]  # per subject, (M, 2), m
    constraints: Constraints
    plane_per: dict[str, str]  # per subject: "subject", "trial" or "study" (plane.per = "auto" resolved)
    base: "BaseChoice"
    attached: "Attached | None" = None  # 3D studies: the off-midline points and their links
    references3d: dict[str, np.ndarray] | None = None  # 3D studies: per subject, (P, 3), m

    @property
    def name(self) -> str:
        return self.spec.name

    def with_settings(self, spec: ProblemSpec) -> "Study":
        """The same data under another problem's constraints, search and
        hardware settings (its markers, trials, plane and reference must be
        this study's)."""
        data = ("markers", "trials", "plane", "reference", "base_dir")
        if any(getattr(spec, k) != getattr(self.spec, k) for k in data):
            raise ValueError("with_settings: the problem reads other data")
        return replace(self, spec=spec, constraints=Constraints.from_spec(spec.constraints))

    @property
    def marker_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.points)

    @property
    def subjects(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(t.subject for t in self.trials))

    @property
    def reference(self) -> np.ndarray:
        """The robot's reference posture: the mean of the subjects', (M, 2), m."""
        return np.mean(list(self.references.values()), axis=0)

    def fit_data(self, subject: str | None = None) -> FitData:
        """All frames (of one subject, if given) as one FitData."""
        chosen = [t for t in self.trials if subject is None or t.subject == subject]
        return FitData.from_trials([t.xy for t in chosen], [t.name for t in chosen])

    def groups(self) -> list[Group]:
        """One search group per subject: its frames and its reference posture."""
        return [Group(s, self.fit_data(s), self.references[s]) for s in self.subjects]

    def pooled(self) -> tuple[FitData, np.ndarray]:
        """Every frame, subject by subject, as one FitData, and each frame's
        subject index (into ``subjects``)."""
        chosen = [t for s in self.subjects for t in self.trials if t.subject == s]
        data = FitData.from_trials([t.xy for t in chosen], [t.name for t in chosen])
        owner = np.concatenate([np.full(len(t.xy), self.subjects.index(t.subject)) for t in chosen])
        return data, owner

    def pooled3d(self) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
        """A 3D study's frames, subject by subject as :meth:`pooled`: body
        coordinates (T, P, 3), m, each frame's trial index and the trial names."""
        chosen = [t for s in self.subjects for t in self.trials if t.subject == s]
        xyz = np.concatenate([t.xyz for t in chosen])
        trial = np.concatenate([np.full(len(t.xyz), k) for k, t in enumerate(chosen)])
        return xyz, trial, tuple(t.name for t in chosen)

    @property
    def rate_hz(self) -> float:
        """The common sampling rate, Hz; ProblemError if the trials differ."""
        rates = sorted({round(float(t.trial.rate_hz), 6) for t in self.trials})
        if len(rates) > 1:
            raise ProblemError(f"constraints.max_speed_deg_s: the trials have different rates {rates} Hz; "
                               "resample them to one rate")
        return rates[0]


@dataclass(frozen=True)
class Attached:
    """Off-midline points of a 3D study: their names and, per point, the
    spine marker whose link carries it (0 for the base, M-1 for the top)."""

    points: tuple[SpinePoint, ...]
    owners: tuple[int, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.points)


def attached_points(spec: ProblemSpec, spine: tuple[SpinePoint, ...]) -> Attached:
    """The problem's attach table as points and owners; ProblemError naming
    the key on an unknown link, a marker given twice or a spine marker."""
    if spec.attach and not spec.search.spatial:
        raise ProblemError("problem.attach: off-midline markers take part in 3D spines only; offer lateral or twist "
                           "in search.axes, or leave attach out", settings=("problem.attach", "search.axes"))
    names = [p.name for p in spine]
    points, owners = [], []
    for link, markers in spec.attach.items():
        if link == "base":
            owner = 0
        elif link == "top":
            owner = len(names) - 1
        elif link in names:
            owner = names.index(link)
        else:
            raise ProblemError(f"problem.attach {link!r}: not a link; give base, top or a spine marker "
                               f"({', '.join(names)})", settings=("problem.attach",))
        for point in parse_markers(markers, option="problem.attach", min_points=1):
            points.append(point)
            owners.append(owner)
    # A pair that a spine point averages (SACR=mean(LPSI,RPSI)) may be
    # attached too: their spread about the midline is what shows the twist.
    seen = set(names)
    for p in points:
        if p.name in seen:
            raise ProblemError(f"problem.attach: marker {p.name!r} is given twice or is a spine point",
                               settings=("problem.attach",))
        seen.add(p.name)
    return Attached(tuple(points), tuple(owners))


def load_study(spec: ProblemSpec) -> Study:
    """Read every trial, project it to the sagittal plane and build the
    reference posture. Raises a SpineDesignError naming the file, marker or
    key on bad input."""
    points = parse_markers(spec.markers, option="markers")
    attached = attached_points(spec, points) if spec.search.spatial or spec.attach else None
    names, raws, spines = [], [], []
    for ts in spec.trials:
        path = spec.resolve(ts.file)
        trial = read_trial(path, fmt=ts.format, units=ts.units, rate_hz=ts.rate_hz)
        # Every label, not only the spine's: the plane's cues and attached
        # markers read the others. A dropped sample is a gap from here on.
        trial, _ = drop_glitches(trial, path.name)
        spine = spine_positions(trial, points)
        _check_length(path, spine, points)
        _check_duration(path, trial)
        names.append(ts.name or path.stem)
        raws.append(trial)
        spines.append(spine)
    check_study_names(names, [p.name for p in points])  # one file per trial, one model name per marker
    _check_bends([spec.resolve(ts.file) for ts in spec.trials], spines)
    static = None
    if spec.reference.kind == "static":
        spath = spec.resolve(spec.reference.static_file or "")
        strial, _ = drop_glitches(read_trial(spath), spath.name)
        static = spine_positions(strial, points)
        _check_length(spath, static, points)
    options = PlaneOptions(spec.plane.up, spec.plane.forward, spec.plane.planarity_warn_mm)
    recordings = [Recording(n, t, sp, rest_frames(spec.reference.rest_seconds, t.rate_hz)) for n, t, sp in zip(names, raws, spines)]
    # A 3D spine is fitted in one body frame per person: under "auto", the
    # per-trial planes that differing motions' spreads give would turn each
    # trial's frame about the vertical by a few degrees.
    per_option = "subject" if attached is not None and spec.plane.per == "auto" else spec.plane.per
    per, keys, frames = orient_recordings(recordings, [ts.subject for ts in spec.trials], per_option, options)
    plan = planarity([frames[k] for k in keys], spines, tuple(p.name for p in points), options.planarity_warn_mm)
    for row in plan.rows():
        # A 3D study fits the out-of-plane motion: no warning about it.
        if attached is None and row["out_of_plane_rms_mm"] > options.planarity_warn_mm:
            log.warning("marker %s moves %.1f mm RMS out of the sagittal plane relative to %s (warn above %.0f mm): "
                        "the motion is not planar", row["marker"], row["out_of_plane_rms_mm"], points[0].name,
                        options.planarity_warn_mm)
    base = resolve_base(spec.plane.base, recordings)
    loaded = []
    for ts, name, trial, spine, key in zip(spec.trials, names, raws, spines, keys):
        xy = frames[key].project(spine)
        xyz = None
        if attached is not None:
            lab = np.concatenate([spine, spine_positions(trial, attached.points)], axis=1) if attached.points \
                else spine
            xyz = frames[key].body(lab)
        if base.kind == "follow":
            xy = xy - xy[:, :1]
            if xyz is not None:
                xyz = xyz - xyz[:, :1]
        loaded.append(LoadedTrial(name, ts.subject, ts.motion or name, spec.resolve(ts.file), trial, xy,
                                  frames[key], xyz))
    static_key = keys[0]
    references = {subj: _reference(spec, frames[static_key], [t for t in loaded if t.subject == subj], static,
                                   base.kind)
                  for subj in dict.fromkeys(t.subject for t in loaded)}
    references3d = None
    if attached is not None:
        if spec.reference.kind == "static":
            raise ProblemError("reference.kind 'static' is planar only; 3D spines take the rest frames "
                               "(reference.kind = 'rest') or the mean", settings=("reference.kind", "search.axes"))
        names3 = [p.name for p in points] + list(attached.names)
        references3d = {subj: _average_posture(spec, [t for t in loaded if t.subject == subj], names3, "xyz")
                        for subj in dict.fromkeys(t.subject for t in loaded)}
    return Study(spec, points, tuple(loaded), frames, plan, references, Constraints.from_spec(spec.constraints),
                 per, base, attached, references3d)


def orient_recordings(recordings: list[Recording], subjects: list[str], per_option: str,
                      options: PlaneOptions) -> tuple[dict[str, str], list[str], dict[str, SagittalFrame]]:
    """The sagittal frames of a study's recordings: how plane.per resolved
    (per subject), each recording's plane key, and the frames by key."""
    known: dict[int, PlaneAxes] = {}
    per = resolve_plane_per(per_option, subjects, recordings, options, known)
    keys = [_plane_key(per[subj], subj, r.name) for subj, r in zip(subjects, recordings)]
    groups: dict[str, list[int]] = {}
    for i, key in enumerate(keys):
        groups.setdefault(key, []).append(i)
    return per, keys, orient_frames(groups, _people(keys, subjects), recordings, options, known)


#: The base follows the bottom marker when it travels further than this from
#: its rest position (95th percentile over frames, in any trial), m. A seated
#: person's sacrum marker moves a few millimetres with the skin; a standing
#: bow or a lift moves the pelvis by tens of millimetres.
BASE_TRAVEL_M = 0.030


@dataclass(frozen=True)
class BaseChoice:
    """Whether the base is fixed in the lab or follows the bottom marker, and why."""

    kind: Literal["fixed", "follow"]
    source: Literal["given", "auto"]
    travel_m: float  # the bottom marker's largest 95th-percentile travel from rest, m
    trial: str  # the trial where it travels most

    def to_dict(self) -> dict:
        return {"kind": self.kind, "source": self.source, "bottom_travel_mm": round(self.travel_m * 1000, 1),
                "threshold_mm": BASE_TRAVEL_M * 1000, "travels_most_in": self.trial}


def resolve_base(option: str, recordings: list[Recording]) -> BaseChoice:
    """The base setting, with "auto" decided by :data:`BASE_TRAVEL_M`."""
    travel = [_bottom_travel(r) for r in recordings]
    k = int(np.argmax(travel))
    if option != "auto":
        if option == "fixed" and travel[k] > 3 * BASE_TRAVEL_M:
            log.warning("%s: the bottom marker travels %.0f mm from its rest position but the base is fixed; "
                        "base = 'follow' (--base follow) may fit far better", recordings[k].name, travel[k] * 1000)
        return BaseChoice(option, "given", travel[k], recordings[k].name)  # type: ignore[arg-type]
    kind = "follow" if travel[k] > BASE_TRAVEL_M else "fixed"
    return BaseChoice(kind, "auto", travel[k], recordings[k].name)


def _bottom_travel(r: Recording) -> float:
    bottom = r.spine[:, 0]
    bottom = bottom[~np.isnan(bottom).any(axis=1)]
    if not len(bottom):
        return 0.0
    rest = np.median(bottom[: max(1, r.rest_frames)], axis=0)
    return float(np.percentile(np.linalg.norm(bottom - rest, axis=1), 95))


#: Trials of one subject share a plane under plane.per = "auto" when their
#: horizontal axes agree within this and their bottom markers rest within
#: PLACEMENT_M of each other.
PLACEMENT_DEG = 15.0
PLACEMENT_M = 0.10


def resolve_plane_per(option: str, subjects: list[str], recordings: list[Recording], options: PlaneOptions,
                      known: dict[int, PlaneAxes] | None = None) -> dict[str, str]:
    """Per subject, "subject", "trial" or "study"; "auto" gives "subject"
    when the subject's trials share one placement in the lab, else "trial".
    The single-trial axes it finds go into ``known`` (by recording index)."""
    if option != "auto":
        return {s: option for s in subjects}
    known = {} if known is None else known
    out = {}
    for subj in dict.fromkeys(subjects):
        mine = [i for i, s in enumerate(subjects) if s == subj]
        if len(mine) > 1:
            known.update({i: trial_axes(recordings[i], options) for i in mine})
        out[subj] = "subject" if len(mine) == 1 or _one_placement([recordings[i] for i in mine],
                                                                   [known[i] for i in mine]) else "trial"
        if out[subj] == "trial":
            log.info("subject %s: trials placed differently in the lab; one sagittal plane per trial", subj)
    return out


def _one_placement(recs: list[Recording], axes: list[PlaneAxes]) -> bool:
    rests = [np.nanmedian(r.spine[: max(1, r.rest_frames), 0], axis=0) for r in recs]
    for a, rest in zip(axes[1:], rests[1:]):
        if not np.array_equal(a.up, axes[0].up):
            return False
        if np.degrees(np.arccos(min(1.0, abs(float(a.axis @ axes[0].axis))))) > PLACEMENT_DEG:
            return False
        horizontal = (rest - rests[0]) - ((rest - rests[0]) @ a.up) * a.up
        if not np.isfinite(horizontal).all() or np.linalg.norm(horizontal) > PLACEMENT_M:
            return False
    return True


def _people(keys: list[str], subjects: list[str]) -> list[list[str]]:
    """Plane keys decided together: a subject's planes, merged where subjects
    share a plane (plane.per = "study")."""
    units: list[set[str]] = []
    for subj in dict.fromkeys(subjects):
        mine = {k for k, s in zip(keys, subjects) if s == subj}
        for u in [u for u in units if u & mine]:
            mine |= u
            units.remove(u)
        units.append(mine)
    order = list(dict.fromkeys(keys))
    return [sorted(u, key=order.index) for u in units]


def rest_frames(rest_seconds: float, rate_hz: float) -> int:
    """How many frames at a trial's start are its rest posture (at least one)."""
    return max(1, int(round(rest_seconds * rate_hz)))


def _plane_key(per: str, subject: str, trial: str) -> str:
    return {"subject": subject, "trial": trial, "study": "study"}[per]


def _check_length(path: Path, spine: np.ndarray, points: tuple[SpinePoint, ...]) -> None:
    length = spine_length(spine)
    lo, hi = SPINE_LENGTH_RANGE_M
    if not np.isfinite(length):
        raise DataError(f"{path}: no frame has two spine markers at once")
    if not lo <= length <= hi:
        raise DataError(
            f"{path}: the spine is {length:.3g} m long from {points[0].name} to {points[-1].name}, "
            f"outside {lo}-{hi} m; the file's units look wrong (set units = 'mm', 'cm' or 'm' for the trial)")


#: A study whose spine points all stay within this distance (m) of where
#: they are relative to the bottom point never bends: there is nothing to fit.
MIN_SHAPE_TRAVEL_M = 1e-3


def _check_bends(paths: list[Path], spines: list[np.ndarray]) -> None:
    """DataError if no trial's spine changes shape: every point stays within
    :data:`MIN_SHAPE_TRAVEL_M` of its median place relative to the bottom
    point (a frozen or only translating recording)."""
    travel = 0.0
    for spine in spines:
        rel = spine[:, 1:] - spine[:, :1]
        seen = ~np.isnan(rel).any(axis=2)
        if seen.any():
            with warnings.catch_warnings():  # a point never seen in this trial has no median: NaN, not a warning
                warnings.simplefilter("ignore", RuntimeWarning)
                dev = np.linalg.norm(rel - np.nanmedian(rel, axis=0), axis=2)
            travel = max(travel, float(np.nanmax(np.where(seen, dev, 0.0))))
    if travel < MIN_SHAPE_TRAVEL_M:
        shown = str(paths[0]) if len(paths) == 1 else f"{paths[0]} and {len(paths) - 1} more"
        raise DataError(f"{shown}: the spine never bends (its markers move at most {travel * 1000:.2f} mm relative "
                        "to the bottom one); a design needs a recording of motion")


#: A trial needs this many frames; one shorter than MIN_TRIAL_S is warned about.
MIN_TRIAL_FRAMES = 10
MIN_TRIAL_S = 1.0


def _check_duration(path: Path, trial: Trial) -> None:
    if trial.n_frames < MIN_TRIAL_FRAMES:
        raise DataError(f"{path}: only {trial.n_frames} frame(s); a trial needs at least {MIN_TRIAL_FRAMES} "
                        "to show any motion")
    if trial.n_frames / trial.rate_hz < MIN_TRIAL_S:
        log.warning("%s: only %.2f s long (%d frames at %g Hz); short trials say little about motion", path,
                    trial.n_frames / trial.rate_hz, trial.n_frames, trial.rate_hz)


def _reference(spec: ProblemSpec, frame: SagittalFrame, trials: list[LoadedTrial],
               static: np.ndarray | None, base: str) -> np.ndarray:
    """One subject's reference posture, shape (M, 2), in the base frame, from
    its trials. A static trial (one for the study) is projected with the
    first trial's plane."""
    kind = spec.reference.kind
    if kind == "static":
        xy = frame.project(static)
        if base == "follow":
            xy = xy - xy[:, :1]
        return _mean_posture(xy, kind, [p.name for p in parse_markers(spec.markers)])
    return _average_posture(spec, trials, [p.name for p in parse_markers(spec.markers)], "xy")


def _average_posture(spec: ProblemSpec, trials: list[LoadedTrial], names: list[str], field: str) -> np.ndarray:
    """The mean or rest posture of trials' ``field`` ("xy" or "xyz"), m."""
    kind = spec.reference.kind
    if kind == "mean":
        stack = np.concatenate([getattr(t, field) for t in trials])
    else:
        stack = np.concatenate([getattr(t, field)[:rest_frames(spec.reference.rest_seconds, t.trial.rate_hz)]
                                for t in trials])
    return _mean_posture(stack, kind, names)


def _mean_posture(stack: np.ndarray, kind: str, names: list[str]) -> np.ndarray:
    """The mean over frames of a stack of postures, NaN-aware; DataError
    naming the first marker missing in every frame."""
    observed = (~np.isnan(stack)).sum(axis=0)
    ref = np.nansum(stack, axis=0) / np.maximum(observed, 1)
    ref[observed == 0] = np.nan
    if np.isnan(ref).any():
        bad = [n for n, r in zip(names, ref) if np.isnan(r).any()]
        raise DataError(f"reference ({kind}): marker {bad[0]!r} is missing in every reference frame")
    return ref
