"""Which way is up, and which way the person faces: cues from anatomy first.

Every cue is measured on the data and reported; none is trusted blindly.

*Up* comes from the data: the head above the feet, else the top of the spine
above its bottom, over every frame. A file's stated axis (C3D ``Y_SCREEN``,
BVH's +y) is a hint that the data overrule.

*Forward* comes from the cues a recording has, in this order of priority:

1. ``pelvis``: the front of the pelvis (ASIS, front waist markers) is ahead of
   its back (PSIS, back waist markers, sacrum);
2. ``chest``: sternum and clavicle markers are ahead of C7 and the thoracic
   spine markers;
3. ``feet``: toes (and metatarsal heads) are ahead of the heels; in a skeleton
   the toe joints are ahead of the ankles;
4. ``head``: the front head markers (or a skeleton's eyes) are ahead of the back
   head markers (or the head joint);
5. ``left-right``: forward = (left - right) x up, from every pair of labels that
   differ only in a left/right prefix or suffix (LASI/RASI, LeftUpLeg/RightUpLeg,
   UpperLeg_L/UpperLeg_R); it assumes a right-handed lab frame;
6. ``spine shape``: the spine points bulge backward of the chord from the bottom
   to the top point (thoracic kyphosis at rest, and any flexion);
7. ``motion``: the top of the spine travels further forward than backward
   (people bow further than they arch), pooled over all of a person's trials.

Cues 1-5 give a direction in the lab (the mean over frames of the horizontal
front-minus-back vector); they are *decisive* when they are consistent over
frames (resultant ratio >= :data:`MIN_CONSISTENCY`) and large enough
(>= :data:`MIN_DIRECTION_M`). Cues 6 and 7 give only a sign along the plane's
axis. The first decisive cue in the order above decides. The run stops with
a request for ``--forward`` when two decisive anatomical cues disagree, when
anatomical markers turn during the recording (no single forward), when
without anatomy a decisive spine shape is contradicted by the motion, or when
only the motion decides (measured right on 6 of 26 third-party recordings, it
never decides alone).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from spinedesign.recordings.trial import Trial

#: Cue names in order of priority.
CUE_ORDER = ("pelvis", "chest", "feet", "head", "left-right", "spine shape", "motion")

#: A direction cue is decisive when the resultant of its per-frame horizontal
#: vectors is at least this fraction of their summed lengths...
MIN_CONSISTENCY = 0.7
#: ... and the mean vector is at least this long, m.
MIN_DIRECTION_M = 0.015
#: A spine-shape cue is decisive when the median bulge is at least this deep, m,
#: with the same sign in at least MIN_SIGN_FRACTION of the frames.
MIN_BULGE_M = 0.004
MIN_SIGN_FRACTION = 0.75
#: The motion cue is decisive when one excursion of the top point is at least
#: this many times the other.
MIN_EXCURSION_RATIO = 1.5
#: Below this travel of the top point relative to the bottom (m) the motion
#: cue has nothing to compare.
MIN_TOP_TRAVEL_M = 1e-3
#: Up from the data is decisive when the chosen axis points up in at least
#: this fraction of frames.
MIN_UP_FRACTION = 0.9
#: ... and its mean component is this many times the next largest one.
MIN_UP_DOMINANCE = 1.2

# Label patterns, matched against the label without any "Subject:" prefix,
# upper-cased, with spaces, dots, dashes and underscores removed.
_FRONT_BACK = {
    "pelvis": (r"[LR]?ASIS?|[LR]FWT|[LR]?ASI[SL]?|(LEFT|RIGHT)?ASIS", r"[LR]?PSIS?|[LR]BWT|SACR(UM)?|S1|[LR]?PSI"),
    "chest": (r"STRN|STERNUM|STER|CLAV|CLAVICLE|XIPH(OID)?|IJ|PX|JN|SJN|SXS|MAN(UBRIUM)?",
              r"C7|T[1-9]|T1[0-2]|TV[0-9]+|CV7"),
    "feet": (r"[LR](TOE|TOES|MT[1-5]|MTH[1-5]|FMH|VMH|SMH)|(LEFT|RIGHT)(TOE|TOEBASE|TOES)|TOES?[LR]|TOEBASE[LR]",
             r"[LR](HEE|HEEL|HEL|CAL|FCC)|(LEFT|RIGHT)(FOOT|HEEL|ANKLE)|FOOT[LR]"),
    "head": (r"[LR]FHD|FHD|(LEFT|RIGHT)EYE|EYE[LR]|NOSE|FOREHEAD", r"[LR]BHD|BHD|HEAD"),
}
_HEAD = re.compile(r"^([LR]?[FB]HD|HEAD|HEADTOP(END)?|VERTEX|TOPHEAD|ARIEL)$")
_FEET = re.compile(r"^([LR](TOE|HEE|HEEL|HEL|ANK|MT[1-5])|(LEFT|RIGHT)(FOOT|TOEBASE|TOE)|(FOOT|TOES?)[LR])$")
_PELVIS = re.compile(r"^([LR](ASIS?|PSIS?|FWT|BWT)|SACR(UM)?|HIPS|PELVIS)$")
# A skeleton's "Head" joint counts as the back of the head only when eyes are
# there to be its front (otherwise it is just the head).
_SIDE = [(re.compile(r"^LEFT"), "LEFT", "RIGHT"), (re.compile(r"^L(?=[A-Z])"), "L", "R"),
         (re.compile(r"L$"), "L", "R")]


def _key(label: str) -> str:
    """A label without a subject prefix, upper-case, without separators."""
    base = label.rsplit(":", 1)[-1]
    return re.sub(r"[\s._\-]", "", base).upper()


@dataclass(frozen=True)
class Cue:
    """One orientation cue measured on a recording (or pooled over several).

    Attributes
    ----------
    name : str
        One of :data:`CUE_ORDER`.
    vector : np.ndarray | None
        Lab direction of forward that the cue indicates (horizontal unit
        vector), for the anatomical cues; None for the sign cues.
    score : float
        Along the plane's axis: positive when the cue says the axis points
        forward. Metres for the anatomical and shape cues, the log excursion
        ratio for motion.
    consistency : float
        0..1: resultant ratio (direction cues), fraction of frames with the
        majority sign (spine shape), or 1 - smaller/larger excursion (motion).
    decisive : bool
    detail : str
        What was measured, for the report.
    """

    name: str
    vector: np.ndarray | None
    score: float
    consistency: float
    decisive: bool
    detail: str

    @property
    def sign(self) -> int:
        return int(np.sign(self.score)) if self.decisive else 0

    def to_dict(self) -> dict:
        return {"cue": self.name, "decisive": self.decisive, "consistency": round(float(self.consistency), 3),
                "detail": self.detail}


# --------------------------------------------------------------------------
# Up
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class UpEvidence:
    """Up as the data show it."""

    axis: np.ndarray | None  # signed lab unit axis, or None when not decisive
    fraction: float  # of frames in which it points up
    cue: str  # "head above feet", "head above pelvis" or "spine top above bottom"
    dominance: float = float("inf")  # its mean component over the next largest one

    def describe(self) -> str:
        return (f"{self.cue}: along the likeliest axis in {self.fraction:.0%} of frames, "
                f"{self.dominance:.2f} times more than along the next")


def up_from_data(trials: list[Trial], spines: list[np.ndarray]) -> UpEvidence:
    """The signed lab axis along which the head is above the feet (else the
    top spine point above the bottom one) in most frames of the trials."""
    vecs, cue = [], "spine top above bottom"
    for cue_name, low in (("head above feet", _FEET), ("head above pelvis", _PELVIS)):
        vecs = []
        for trial in trials:
            head = _mean_of(trial, lambda k: bool(_HEAD.match(k)))
            below = _mean_of(trial, lambda k, low=low: bool(low.match(k)))
            if head is None or below is None:
                vecs = []
                break
            vecs.append(head - below)
        if vecs:
            cue = cue_name
            break
    if not vecs:
        # The spine alone: a stoop lift keeps it near horizontal for long, so
        # the first tenth of each trial (usually at rest) must agree.
        whole = _up_along([sp[:, -1] - sp[:, 0] for sp in spines], "spine top above bottom")
        start = _up_along([sp[: max(1, len(sp) // 10), -1] - sp[: max(1, len(sp) // 10), 0] for sp in spines],
                          "spine top above bottom")
        if whole.axis is not None and (start.axis is None or not np.array_equal(whole.axis, start.axis)):
            return UpEvidence(None, whole.fraction, "spine top above bottom (its start disagrees)", whole.dominance)
        return whole
    return _up_along(vecs, cue)


def _up_along(vecs: list[np.ndarray], cue: str) -> UpEvidence:
    v = np.concatenate(vecs)
    v = v[~np.isnan(v).any(axis=1)]
    if not len(v):
        return UpEvidence(None, 0.0, cue, 0.0)
    unit = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    mean = unit.mean(axis=0)
    order = np.argsort(-np.abs(mean))
    k = int(order[0])
    axis = np.zeros(3)
    axis[k] = np.sign(mean[k]) or 1.0
    # A bent-over trunk points sideways in some frames; the axis must still
    # point up in nearly every frame, and clearly more than any other axis.
    fraction = float(np.mean(unit @ axis > 0))
    dominance = float(abs(mean[k]) / max(abs(mean[order[1]]), 1e-12))
    decisive = fraction >= MIN_UP_FRACTION and dominance >= MIN_UP_DOMINANCE
    return UpEvidence(axis if decisive else None, fraction, cue, dominance)


def _mean_of(trial: Trial, match) -> np.ndarray | None:
    """Per frame, the mean of the markers whose label key matches, or None without one."""
    idx = [i for i, lab in enumerate(trial.labels) if match(_key(lab))]
    return _mean_rows(trial.positions, idx) if idx else None


# --------------------------------------------------------------------------
# Forward: anatomical direction cues
# --------------------------------------------------------------------------


def anatomical_cues(trial: Trial, up: np.ndarray) -> list[Cue]:
    """The direction cues (pelvis, chest, feet, head, left-right) one trial's
    labels allow, each as a lab direction of forward (``score`` left 0: it is
    set against a plane's axis by :func:`along_axis`)."""
    keys = [_key(lab) for lab in trial.labels]
    cues = []
    for name, (front_pat, back_pat) in _FRONT_BACK.items():
        front = [i for i, k in enumerate(keys) if re.fullmatch(front_pat, k)]
        back = [i for i, k in enumerate(keys) if re.fullmatch(back_pat, k)]
        if name == "head" and not any(re.fullmatch(r"[LR]?BHD|BHD", keys[i]) for i in back):
            # A skeleton's head joint is behind its eyes; marker sets have back head markers.
            if not any("EYE" in keys[i] or keys[i] == "NOSE" for i in front):
                continue
        if not front or not back:
            continue
        h = _horizontal(_mean_rows(trial.positions, front) - _mean_rows(trial.positions, back), up)
        labels = f"{_short(trial, front)} vs {_short(trial, back)}"
        cues.append(_direction_cue(name, h, labels))
    pairs = _left_right_pairs(keys)
    if pairs:
        left = _mean_rows(trial.positions, [i for i, _ in pairs])
        right = _mean_rows(trial.positions, [j for _, j in pairs])
        h = _horizontal(np.cross(left - right, up), up)
        cues.append(_direction_cue("left-right", h, f"{len(pairs)} left/right label pair(s)"))
    return cues


def _left_right_pairs(keys: list[str]) -> list[tuple[int, int]]:
    index = {k: i for i, k in enumerate(keys)}
    pairs = []
    for i, k in enumerate(keys):
        for pat, left, right in _SIDE:
            if pat.search(k):
                other = pat.sub(right, k, count=1) if pat.pattern.startswith("^") else k[: -len(left)] + right
                j = index.get(other)
                if j is not None and j != i:
                    pairs.append((i, j))
                break
    return pairs


def _mean_rows(positions: np.ndarray, idx: list[int]) -> np.ndarray:
    """Per frame, the mean of the markers ``idx`` that are present (NaN where none is), (T, 3)."""
    p = positions[:, idx]
    with np.errstate(invalid="ignore"):
        count = (~np.isnan(p[..., 0])).sum(axis=1)
        out = np.nan_to_num(p, nan=0.0).sum(axis=1) / np.maximum(count, 1)[:, None]
    out[count == 0] = np.nan
    return out


def _horizontal(v: np.ndarray, up: np.ndarray) -> np.ndarray:
    return v - np.outer(v @ up, up)


def _direction_cue(name: str, h: np.ndarray, labels: str) -> Cue:
    h = h[~np.isnan(h).any(axis=1)]
    if not len(h):
        return Cue(name, None, 0.0, 0.0, False, f"{labels}: never observed together")
    total = np.linalg.norm(h, axis=1).sum()
    mean = h.mean(axis=0)
    size = float(np.linalg.norm(mean))
    consistency = float(np.linalg.norm(h.sum(axis=0)) / max(total, 1e-12))
    decisive = consistency >= MIN_CONSISTENCY and size >= MIN_DIRECTION_M
    vector = mean / size if size > 0 else None
    detail = f"{labels}: {size * 1000:.0f} mm, consistency {consistency:.2f} over {len(h)} frames"
    return Cue(name, vector, 0.0, consistency, decisive and vector is not None, detail)


def _short(trial: Trial, idx: list[int], most: int = 4) -> str:
    names = [trial.labels[i].rsplit(":", 1)[-1] for i in idx]
    return ",".join(names[:most]) + ("..." if len(names) > most else "")


def pool_directions(cues: list[list[Cue]]) -> list[Cue]:
    """One cue per name from several trials' direction cues (the trials must
    share a lab placement): vectors averaged, weighted by decisiveness."""
    out = []
    for name in CUE_ORDER[:5]:
        same = [c for group in cues for c in group if c.name == name and c.vector is not None]
        if not same:
            continue
        v = np.sum([c.vector * c.consistency for c in same], axis=0)
        n = float(np.linalg.norm(v))
        decisive = all(c.decisive for c in same) and n > 0
        agree = float(min(c.vector @ (v / n) for c in same)) if n > 0 else -1.0
        decisive = decisive and agree > np.cos(np.deg2rad(45))
        detail = same[0].detail if len(same) == 1 else f"{len(same)} trials, {same[0].detail.split(':')[0]}"
        out.append(Cue(name, v / n if n > 0 else None, 0.0, float(np.mean([c.consistency for c in same])),
                       decisive, detail))
    return out


def along_axis(cue: Cue, axis: np.ndarray) -> Cue:
    """A direction cue scored along a plane's (unsigned) forward axis. It is
    decisive only if it also points within 60 degrees of the axis."""
    if cue.vector is None:
        return cue
    cos = float(cue.vector @ axis)
    return Cue(cue.name, cue.vector, cos, cue.consistency, cue.decisive and abs(cos) >= 0.5,
               cue.detail + f", {np.degrees(np.arccos(min(1.0, abs(cos)))):.0f} deg from the plane")


# --------------------------------------------------------------------------
# Forward: sign cues on the sagittal data
# --------------------------------------------------------------------------


def spine_shape_cue(xy: list[np.ndarray]) -> Cue:
    """The spine points' bulge from the chord bottom-to-top, in sagittal
    coordinates (x along the axis). Backward bulge means +axis is forward.

    ``xy`` is per trial (n_frames, M, 2), metres; needs M >= 3."""
    p = np.concatenate(xy)
    if p.shape[1] < 3:
        return Cue("spine shape", None, 0.0, 0.0, False, "needs 3 or more spine points")
    chord = p[:, -1] - p[:, 0]
    length = np.linalg.norm(chord, axis=1)
    ok = (length > 1e-6) & ~np.isnan(p).any(axis=(1, 2))
    if not ok.any():
        return Cue("spine shape", None, 0.0, 0.0, False, "no frame with every spine point")
    p, chord, length = p[ok], chord[ok], length[ok]
    normal = np.stack([chord[:, 1], -chord[:, 0]], axis=1) / length[:, None]  # chord turned clockwise: +x when upright
    rel = p[:, 1:-1] - p[:, :1]
    # Signed area between the polyline and the chord per unit chord length (a mean depth), m.
    depth = np.einsum("tmk,tk->tm", rel, normal)
    along = np.einsum("tmk,tk->tm", rel, chord) / length[:, None]
    s = np.concatenate([np.zeros((len(p), 1)), along, length[:, None]], axis=1)
    d = np.concatenate([np.zeros((len(p), 1)), depth, np.zeros((len(p), 1))], axis=1)
    area = 0.5 * ((d[:, 1:] + d[:, :-1]) * np.diff(s, axis=1)).sum(axis=1) / length
    median = float(np.median(area))
    frac = float(np.mean(np.sign(area) == np.sign(median)))
    decisive = abs(median) >= MIN_BULGE_M and frac >= MIN_SIGN_FRACTION
    detail = (f"spine points bulge {abs(median) * 1000:.1f} mm (mean depth) to one side of the chord from "
              f"bottom to top, that side in {frac:.0%} of {len(p)} frames")
    return Cue("spine shape", None, -median, frac, decisive, detail)


def motion_cue(xy: list[np.ndarray]) -> Cue:
    """The top point's excursions along the axis about its median, pooled."""
    top = np.concatenate([x[:, -1, 0] - x[:, 0, 0] for x in xy])
    top = top[~np.isnan(top)]
    if len(top) < 2:
        return Cue("motion", None, 0.0, 0.0, False, "too few frames")
    mid = np.median(top)
    ahead, behind = float(top.max() - mid), float(mid - top.min())
    if max(ahead, behind) < MIN_TOP_TRAVEL_M:  # a still or only translating recording: no excursion to compare
        return Cue("motion", None, 0.0, 0.0, False,
                   f"the top point moves less than {MIN_TOP_TRAVEL_M * 1000:g} mm along the axis relative to the bottom")
    ratio = max(ahead, behind) / max(min(ahead, behind), 1e-9)
    score = float(np.log(max(ahead, 1e-9) / max(behind, 1e-9)))
    detail = (f"the top point's excursions are {max(ahead, behind) * 1000:.0f} mm one way and "
              f"{min(ahead, behind) * 1000:.0f} mm the other (ratio {min(ratio, 999):.2f})")
    return Cue("motion", None, score, 1.0 - 1.0 / ratio, ratio >= MIN_EXCURSION_RATIO, detail)


# --------------------------------------------------------------------------
# The decision
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class Decision:
    """The forward sign along the axis, and why.

    ``sign`` is +1 or -1 (forward = sign * axis), or 0 when the cues do not
    decide (then ``problem`` says why)."""

    sign: int
    decided_by: str | None
    cues: tuple[Cue, ...]
    problem: str | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def agreement(self) -> str:
        decisive = [c for c in self.cues if c.decisive]
        if not decisive or self.sign == 0:
            return "no decisive cue" if not decisive else "cues disagree"
        agree = [c.name for c in decisive if c.sign == self.sign]
        against = [c.name for c in decisive if c.sign != self.sign]
        text = f"{len(agree)} of {len(decisive)} decisive cues agree"
        return text + (f" ({', '.join(against)} against)" if against else "")

    def to_dict(self) -> dict:
        def verdict(c: Cue) -> str:
            if not c.decisive:
                return "not decisive"
            return "undecided" if self.sign == 0 else ("agrees" if c.sign == self.sign else "disagrees")

        return {"decided_by": self.decided_by, "agreement": self.agreement,
                "cues": [{**c.to_dict(), "verdict": verdict(c)} for c in self.cues], "notes": list(self.notes)}


def decide(cues: list[Cue]) -> Decision:
    """Apply the order of priority (module docstring) to scored cues."""
    ordered = sorted(cues, key=lambda c: CUE_ORDER.index(c.name))
    anatomy = [c for c in ordered if c.vector is not None and c.decisive]
    shape = next((c for c in ordered if c.name == "spine shape"), None)
    motion = next((c for c in ordered if c.name == "motion"), None)
    if anatomy:
        signs = {c.sign for c in anatomy}
        if len(signs) > 1:
            pro = [c.name for c in anatomy if c.sign > 0]
            con = [c.name for c in anatomy if c.sign < 0]
            return Decision(0, None, tuple(ordered),
                            f"the anatomical cues disagree ({', '.join(pro)} vs {', '.join(con)})")
        notes = []
        if shape is not None and shape.decisive and shape.sign != anatomy[0].sign:
            notes.append("the spine's shape points the other way (unusual curvature or marker placement)")
        return Decision(anatomy[0].sign, anatomy[0].name, tuple(ordered), None, tuple(notes))
    turning = [c for c in ordered if c.vector is not None and c.consistency < MIN_CONSISTENCY]
    if turning:
        return Decision(0, None, tuple(ordered), "the anatomical markers turn during the recording ("
                        + ", ".join(f"{c.name} consistency {c.consistency:.2f}" for c in turning)
                        + "), so it has no single forward")
    if shape is not None and shape.decisive:
        if motion is not None and motion.decisive and motion.sign != shape.sign:
            return Decision(0, None, tuple(ordered), "the spine's shape and its motion disagree and no "
                            "anatomical markers (pelvis, chest, feet, head, left/right) decide")
        return Decision(shape.sign, "spine shape", tuple(ordered))
    if motion is not None and motion.decisive:
        return Decision(0, None, tuple(ordered), "only the motion points one way (the top travels further "
                        "toward one side), and motion alone is often wrong (walking, squats, back stretches)")
    return Decision(0, None, tuple(ordered), "no cue is decisive (no anatomical markers, a straight spine and "
                    "motion that leans both ways)")


def mirror_alignment(rest_a: np.ndarray, rest_b: np.ndarray) -> tuple[int, float]:
    """Whether trial b's sagittal rest shape matches trial a's as it is (+1)
    or mirrored front to back (-1), and how clearly (0..1: 1 - the better
    match's RMS over the worse one's; 0 when either spine is too straight to
    tell, its points within :data:`MIN_BULGE_M` of the chord).

    Shapes are (M, 2); each is compared as its depth profile off the chord
    from its bottom to its top point, so that a trial that rests leaning
    further forward is not taken for a mirrored one."""
    da, db = _depth_profile(rest_a), _depth_profile(rest_b)
    if np.nanmax(np.abs(da)) < MIN_BULGE_M or np.nanmax(np.abs(db)) < MIN_BULGE_M:
        return 1, 0.0
    same = float(np.sqrt(np.nanmean((da - db) ** 2)))
    mirrored = float(np.sqrt(np.nanmean((da + db) ** 2)))
    better, worse = min(same, mirrored), max(same, mirrored)
    return (1 if same <= mirrored else -1), 1.0 - better / max(worse, 1e-12)


def _depth_profile(shape: np.ndarray) -> np.ndarray:
    """Each point's signed distance from the bottom-to-top chord, +x side positive, m."""
    rel = shape - shape[0]
    chord = rel[-1]
    length = float(np.linalg.norm(chord))
    if not np.isfinite(length) or length < 1e-9:
        return np.zeros(len(shape))
    normal = np.array([chord[1], -chord[0]]) / length
    return rel @ normal
