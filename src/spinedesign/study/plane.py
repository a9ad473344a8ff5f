"""The sagittal plane: estimated from the data, oriented from anatomy.

The plane contains lab up and the horizontal direction in which the spine
points spread most about the bottom marker: the back's curvature and its
flexion-extension both lie in the sagittal plane, while sway across it is
small. Where that spread is weak (sitting still, walking) or points more than
:data:`MAX_AXIS_DISAGREEMENT_DEG` away from the anatomical forward, the
anatomical forward is the axis instead. Up comes from the data, and which way
along the axis is forward from the cues of :mod:`spinedesign.study.orientation`,
decided once per person (all of a person's trials share one forward sign,
whether they share one plane or each has its own). Each marker's out-of-plane
RMS, relative to the bottom marker, measures how planar the motion is.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from spinedesign.study import orientation
from spinedesign.errors import ProblemError
from spinedesign.recordings.trial import Trial

log = logging.getLogger(__name__)

AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class PlaneOptions:
    """How to find the sagittal plane.

    Attributes
    ----------
    up : str
        Lab up axis ("+z", "-y", ...) or "auto": the file's stated axis, else
        the lab axis closest to the bottom-to-top direction of the spine.
    forward : str
        "auto", or a lab axis ("+x", "-y", ...) that forward should point
        toward (it sets the sign; the plane is still estimated).
    planarity_warn_mm : float
        Warn when a marker's out-of-plane RMS exceeds this.
    stop_if_undecided : bool
        Raise when the cues do not decide forward (``optimize``); otherwise
        keep the axis as found and report "undecided" (``inspect``).
    """

    up: str = "auto"
    forward: str = "auto"
    planarity_warn_mm: float = 15.0
    stop_if_undecided: bool = True


#: Without anatomy, the spread about the bottom marker must be this many times
#: larger along its main horizontal axis than across it (in standard
#: deviations) to set the axis; anatomy overrides a spread axis that points
#: further than this from the anatomical forward.
MIN_SPREAD_RATIO = 2.0
MAX_AXIS_DISAGREEMENT_DEG = 30.0
#: Two trials' rest shapes tell whether they face the same way when the
#: better of "as is" and "mirrored" fits at most half as badly as the other.
MIN_MIRROR_CLARITY = 0.5


@dataclass(frozen=True)
class SagittalFrame:
    """A lab-to-sagittal projection.

    Attributes
    ----------
    origin : np.ndarray
        Lab point that maps to (0, 0), metres, shape (3,).
    forward, up, normal : np.ndarray
        Unit lab vectors, shape (3,); ``normal = forward x up`` points to the
        subject's right.
    up_source : str
        How up was decided: "given", "data" (the data agree with the file's
        stated axis, or the file states none), "file" (the data do not
        decide) or "data, not file" (the data overrule the file).
    forward_source : str
        "given", or the cue that decided (:data:`orientation.CUE_ORDER`).
    axis_source : str
        Where the plane's horizontal axis came from: "spread" (of the spine
        points about the bottom marker) or "anatomy".
    orientation : dict
        The report: every cue, its verdict, how far they agree, notes.
    """

    origin: np.ndarray
    forward: np.ndarray
    up: np.ndarray
    normal: np.ndarray
    up_source: str
    forward_source: str
    axis_source: str = "spread"
    orientation: dict = field(default_factory=dict, compare=False)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Sagittal coordinates (x forward, y up) of lab points (..., 3) -> (..., 2), m."""
        rel = points - self.origin
        return np.stack([rel @ self.forward, rel @ self.up], axis=-1)

    def body(self, points: np.ndarray) -> np.ndarray:
        """Body coordinates (x forward, y up, z lateral to the right) of lab
        points (..., 3) -> (..., 3), m: the sagittal coordinates and the
        signed distance from the plane."""
        rel = points - self.origin
        return np.stack([rel @ self.forward, rel @ self.up, rel @ self.normal], axis=-1)

    def out_of_plane(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of lab points from the plane, (..., 3) -> (...), m."""
        return (points - self.origin) @ self.normal

    def to_dict(self) -> dict:
        return {
            "origin_mm": (self.origin * 1000).round(3).tolist(),
            "forward": self.forward.round(6).tolist(),
            "up": self.up.round(6).tolist(),
            "normal": self.normal.round(6).tolist(),
            "up_source": self.up_source,
            "forward_source": self.forward_source,
            "axis_source": self.axis_source,
            "orientation": self.orientation,
        }


def parse_axis(text: str, option: str) -> np.ndarray:
    """A signed lab axis such as "+z" or "-y" as a unit vector."""
    t = text.strip().lower()
    sign = -1.0 if t.startswith("-") else 1.0
    t = t.lstrip("+-")
    if t not in AXES:
        raise ProblemError(f"{option}={text!r}: expected auto or a lab axis such as +x, -y, +z")
    v = np.zeros(3)
    v[AXES[t]] = sign
    return v


def axis_name(v: np.ndarray) -> str:
    """The lab axis nearest to a direction, as "+x", "-y", ... ."""
    k = int(np.argmax(np.abs(v)))
    return ("+" if v[k] > 0 else "-") + "xyz"[k]


def axis_label(v: np.ndarray) -> str:
    """:func:`axis_name` of a unit direction, with the angle off that axis when it is 1 degree or more."""
    off = float(np.degrees(np.arccos(min(1.0, float(np.abs(v).max())))))
    return axis_name(v) if off < 1 else f"{axis_name(v)} ({off:.0f} deg off)"


@dataclass(frozen=True)
class Recording:
    """What orienting needs of one trial: the recording (every label, for the
    anatomical cues), its spine points (n_frames, M, 3) in metres, and the
    number of rest frames at its start."""

    name: str
    trial: Trial
    spine: np.ndarray
    rest_frames: int


def orient_frames(groups: dict[str, list[int]], people: list[list[str]], recordings: list[Recording],
                  options: PlaneOptions, known: dict[int, "PlaneAxes"] | None = None) -> dict[str, SagittalFrame]:
    """One sagittal frame per group of recordings (the trials that share a
    plane), with one forward sign per person.

    Parameters
    ----------
    groups : dict[str, list[int]]
        Plane key -> indices into ``recordings``.
    people : list[list[str]]
        Plane keys whose forward signs are decided together (one person's, or
        every group of a shared plane).
    recordings : list[Recording]
    options : PlaneOptions
    known : dict[int, PlaneAxes] | None
        :func:`trial_axes` already found for some recordings (by index),
        reused for planes of that one recording.

    Raises ProblemError when up or forward cannot be told (asking for
    ``up`` / ``forward``), or a given axis is perpendicular to the plane.
    """
    known = known or {}
    axes = {key: known[idx[0]] if len(idx) == 1 and idx[0] in known else
            _group_axes([recordings[i] for i in idx], options) for key, idx in groups.items()}
    frames = {}
    for keys in people:
        signs, report = _decide_person([axes[k] for k in keys], [[recordings[i] for i in groups[k]] for k in keys],
                                       options)
        for key, sign in zip(keys, signs):
            a = axes[key]
            forward = a.axis * sign
            normal = np.cross(forward, a.up)
            spines = [recordings[i].spine for i in groups[key]]
            allp = np.concatenate(spines, axis=0)
            origin = np.nanmean(allp[:, 0], axis=0)
            origin = origin - ((origin - np.nanmean(allp.reshape(-1, 3), axis=0)) @ normal) * normal
            frames[key] = SagittalFrame(origin, forward, a.up, normal, a.up_source, report["forward_source"],
                                        a.axis_source, {**report["orientation"], **a.notes})
    return frames


@dataclass(frozen=True)
class PlaneAxes:
    """A plane before its forward sign is decided."""

    up: np.ndarray
    up_source: str
    axis: np.ndarray  # unsigned horizontal unit vector
    axis_source: str
    cues: list  # direction cues of the group (pooled over its trials), scored along the axis
    notes: dict


def trial_axes(recording: Recording, options: PlaneOptions) -> PlaneAxes:
    """Up and the unsigned sagittal axis of one recording alone."""
    return _group_axes([recording], options)


def _group_axes(recs: list[Recording], options: PlaneOptions) -> PlaneAxes:
    names = _where(recs)
    up, up_source, up_note = _up_axis(recs, options.up, names)
    spines = [r.spine for r in recs]
    allp = np.concatenate(spines, axis=0)
    rel = allp - allp[:, :1]
    flat = rel.reshape(-1, 3)
    flat = flat[~np.isnan(flat).any(axis=1)]
    horiz = flat - np.outer(flat @ up, up)
    vals, vecs = np.linalg.eigh(horiz.T @ horiz / max(len(horiz), 1))
    spread = vecs[:, -1] - (vecs[:, -1] @ up) * up
    spread /= np.linalg.norm(spread)
    ratio = float(np.sqrt(vals[-1] / max(vals[-2], 1e-18)))
    cues = orientation.pool_directions([orientation.anatomical_cues(r.trial, up) for r in recs])
    anatomy = _anatomical_forward(cues)
    axis, source = spread, "spread"
    notes = {"spread_ratio": round(min(ratio, 1e6), 2)}
    if up_note:
        notes["up_note"] = up_note
    if anatomy is not None:
        angle = float(np.degrees(np.arccos(min(1.0, abs(anatomy @ spread)))))
        notes["spread_vs_anatomy_deg"] = round(angle, 1)
        if ratio < MIN_SPREAD_RATIO or angle > MAX_AXIS_DISAGREEMENT_DEG:
            axis, source = anatomy, "anatomy"
    elif ratio < MIN_SPREAD_RATIO:
        log.warning("%s: the spine hardly moves in any one horizontal direction (spread ratio %.2f) and no "
                    "anatomical markers give forward; the sagittal plane is uncertain", names, ratio)
    cues = [orientation.along_axis(c, axis) for c in cues]
    return PlaneAxes(up, up_source, axis, source, cues, notes)


def _anatomical_forward(cues: list) -> np.ndarray | None:
    """The trunk's forward: the mean direction of the decisive pelvis and
    chest cues (the head and feet may turn away from the trunk), else the
    first decisive anatomical cue; None without one."""
    decisive = [c for c in cues if c.decisive and c.vector is not None]
    if not decisive:
        return None
    first = decisive[0].vector
    trunk = [c.vector for c in decisive if c.name in ("pelvis", "chest") and c.vector @ first > 0]
    v = np.sum(trunk, axis=0) if trunk else first
    return v / np.linalg.norm(v)


def _up_axis(recs: list[Recording], option: str, names: str) -> tuple[np.ndarray, str, str | None]:
    if option != "auto":
        return parse_axis(option, "up"), "given", None
    stated = {r.trial.up_axis for r in recs if r.trial.up_axis}
    hint = parse_axis(stated.pop(), "up") if len(stated) == 1 else None
    data = orientation.up_from_data([r.trial for r in recs], [r.spine for r in recs])
    if data.axis is not None:
        if hint is not None and not np.array_equal(hint, data.axis):
            note = (f"the file says up is {axis_name(hint)}, but the data ({data.describe()}) say "
                    f"{axis_name(data.axis)}; using {axis_name(data.axis)}")
            log.warning("%s: %s", names, note)
            return data.axis, "data, not file", note
        return data.axis, "data", None
    if hint is not None:
        return hint, "file", None
    raise ProblemError(f"{names}: cannot tell which lab axis is up ({data.describe()}); "
                       "set plane.up, e.g. +z", keys=("plane.up",))


def _decide_person(axes: list[PlaneAxes], recs: list[list[Recording]], options: PlaneOptions) -> tuple[list[int], dict]:
    """Forward signs (+1/-1 along each group's axis) for one person's groups."""
    xy = [[_project_unsigned(a, r.spine) for r in group] for a, group in zip(axes, recs)]
    names = _where([r for group in recs for r in group])
    # A given forward or a report-only run need no alignment to decide; then
    # a plane that cannot be aligned keeps its own sign in the pooled report.
    strict = options.forward == "auto" and options.stop_if_undecided
    align, align_note = _align_groups(axes, xy, recs, strict)
    flipped = [x * np.array([s, 1.0]) for s, group in zip(align, xy) for x in group]
    cues = _pooled_direction_cues(axes, align) + [orientation.spine_shape_cue(flipped),
                                                  orientation.motion_cue(flipped)]
    decision = orientation.decide(cues)
    report = {"forward_source": "given" if options.forward != "auto" else decision.decided_by,
              "orientation": {**decision.to_dict(), **({"alignment": align_note} if align_note else {})}}
    if options.forward != "auto":
        want = parse_axis(options.forward, "forward")
        signs = []
        for a in axes:
            if abs(want @ a.axis) < 0.3:
                raise ProblemError(
                    f"forward={options.forward}: that axis is nearly perpendicular to the sagittal plane found in "
                    f"the data (forward is about {axis_name(a.axis)} or {axis_name(-a.axis)})")
            signs.append(int(np.sign(want @ a.axis)))
        if decision.sign and any(s != decision.sign * g for s, g in zip(signs, align)):
            log.warning("%s: the given forward %s is against the data's cues (%s says the other way)",
                        names, options.forward, decision.decided_by)
        return signs, report
    if decision.sign == 0 and not options.stop_if_undecided:
        report["forward_source"] = "undecided"
        report["orientation"]["problem"] = decision.problem
        return list(align), report
    if decision.sign == 0:
        raise ProblemError(f"{names}: cannot tell which way the person faces: {decision.problem}; "
                           f"set plane.forward to the lab axis the person faces "
                           f"(about {axis_name(axes[0].axis)} or {axis_name(-axes[0].axis)})", keys=("plane.forward",))
    for note in decision.notes:
        log.warning("%s: forward %s", names, note)
    return [decision.sign * s for s in align], report


def _where(recs: list[Recording], most: int = 3) -> str:
    """The files (else trial names) of recordings, for messages."""
    names = [str(r.trial.source) if r.trial.source else r.name for r in recs]
    return ", ".join(names[:most]) + (f" and {len(names) - most} more" if len(names) > most else "")


def _project_unsigned(a: PlaneAxes, spine: np.ndarray) -> np.ndarray:
    rel = spine - spine[:, :1]
    return np.stack([rel @ a.axis, rel @ a.up], axis=-1)


def _pooled_direction_cues(axes: list[PlaneAxes], align: list[int]) -> list:
    """Each anatomical cue over every group, its score along the first
    group's (aligned) axis: decisive only where every group that has it is."""
    out = []
    for name in orientation.CUE_ORDER[:5]:
        found = [(c, s) for a, s in zip(axes, align) for c in a.cues if c.name == name]
        if not found:
            continue
        scores = [c.score * s for c, s in found]
        signs = {int(np.sign(x)) for (c, _), x in zip(found, scores) if c.decisive}
        decisive = all(c.decisive for c, _ in found) and len(signs) == 1
        first = found[0][0]
        out.append(orientation.Cue(name, first.vector, float(np.mean(scores)),
                                   float(np.mean([c.consistency for c, _ in found])), decisive,
                                   first.detail if len(found) == 1 else f"{len(found)} planes; {first.detail}"))
    return out


def _anatomy_sign(a: PlaneAxes) -> int:
    """A plane's forward sign from its own anatomical cues, 0 if they do not decide."""
    decision = orientation.decide([c for c in a.cues if c.vector is not None])
    return decision.sign if decision.decided_by in orientation.CUE_ORDER[:5] else 0


def _align_groups(axes: list[PlaneAxes], xy: list[list[np.ndarray]], recs: list[list[Recording]],
                  strict: bool = True) -> tuple[list[int], str | None]:
    """Relative signs of a person's planes (+1 for the first): from anatomy
    where each plane's own cues decide, else from the mirror test of their
    rest shapes. When neither tells, raises ProblemError if ``strict``, else
    takes the plane as it is (+1) and says so."""
    if len(xy) == 1:
        return [1], None
    rests = [np.nanmedian(np.concatenate([x[: max(1, r.rest_frames)] for x, r in zip(group, rg)]), axis=0)
             for group, rg in zip(xy, recs)]
    own = [_anatomy_sign(a) for a in axes]
    signs, how = [1], []
    for g in range(1, len(xy)):
        s, clarity = orientation.mirror_alignment(rests[0], rests[g])
        if own[0] and own[g]:
            signs.append(own[0] * own[g])
            # Rest postures differ between motions (a drooping head, a slump), so the
            # anatomy wins over the shapes; the report keeps what the shapes said.
            mirror = clarity >= MIN_MIRROR_CLARITY and s != own[0] * own[g]
            how.append(f"{recs[g][0].name}: anatomy" + (" (its rest shape looks mirrored)" if mirror else ""))
        elif clarity >= MIN_MIRROR_CLARITY:
            signs.append(s)
            how.append(f"{recs[g][0].name}: rest shape ({'mirrored' if s < 0 else 'as is'}, clarity {clarity:.2f})")
        else:
            signs.append(0)
    if 0 in signs and not strict:
        how += [f"{recs[g][0].name}: not aligned" for g, s in enumerate(signs) if s == 0]
        signs = [s or 1 for s in signs]
    if 0 in signs:
        names = ", ".join(recs[g][0].name for g, s in enumerate(signs) if s == 0)
        raise ProblemError(f"{names}: cannot tell whether these trials face the same way as {recs[0][0].name} "
                           "(their rest shapes are nearly symmetric front to back); set plane.forward "
                           "or plane.per to subject", keys=("plane.forward", "plane.per"))
    return signs, "; ".join(how)


@dataclass(frozen=True)
class Planarity:
    """How planar the motion is, per spine point."""

    names: tuple[str, ...]
    out_of_plane_rms_m: np.ndarray  # (M,)
    in_plane_range_m: np.ndarray  # (M,) largest sagittal excursion about the mean
    threshold_m: float

    @property
    def planar(self) -> bool:
        return bool((self.out_of_plane_rms_m <= self.threshold_m).all())

    def rows(self) -> list[dict]:
        return [{"marker": n, "out_of_plane_rms_mm": round(float(o) * 1000, 2),
                 "in_plane_range_mm": round(float(r) * 1000, 1)}
                for n, o, r in zip(self.names, self.out_of_plane_rms_m, self.in_plane_range_m)]


def planarity(frames: list[SagittalFrame], spines: list[np.ndarray], names: tuple[str, ...],
              threshold_mm: float) -> Planarity:
    """Out-of-plane RMS of each spine point over all frames, each trial in its
    own frame, relative to the bottom point in the same frame (a planar fit
    ignores the whole body's sideways drift) and about the point's mean offset
    per frame group (a marker placed off the midline is not itself out of
    plane). The bottom point is 0 by construction."""
    groups: dict[int, list[int]] = {}
    for i, f in enumerate(frames):
        groups.setdefault(id(f), []).append(i)
    sq, count, span = np.zeros(len(names)), np.zeros(len(names)), np.zeros(len(names))
    for idx in groups.values():
        frame = frames[idx[0]]
        allp = np.concatenate([spines[i] for i in idx], axis=0)
        off = frame.out_of_plane(allp)
        off = off - off[:, :1]  # relative to the base: sideways drift of the whole body is not out of plane
        off = off - np.nanmean(off, axis=0)
        sq += np.nansum(off ** 2, axis=0)
        count += (~np.isnan(off)).sum(axis=0)
        xy = frame.project(allp)
        span = np.maximum(span, np.nanmax(np.linalg.norm(xy - np.nanmean(xy, axis=0), axis=-1), axis=0))
    return Planarity(names, np.sqrt(sq / np.maximum(count, 1)), span, threshold_mm / 1000.0)
