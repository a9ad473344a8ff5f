"""A model vertebral column of a seated adult, and the synthetic study made with it.

The study in the paper (9 skin markers on the spinous processes from the
sacrum to C7, seated subject, OptiTrack at 120 Hz; bowing, stretching the back,
raising an arm and typing a key, with a rest posture between motions) is not
public. This module generates a stand-in: marker trajectories of two model
subjects doing the four motions, made by a documented planar (sagittal) model
of the vertebral column, embedded in a 3D lab frame with a little out-of-plane
motion and measurement noise.

**All numbers below are typical textbook / literature-average values, rounded,
for a generic adult. They make the data plausible, not subject-specific; they
are not a measurement.**

Model
-----
*Column.* 19 rigid vertebrae, bottom to top ``S1, L5..L1, T12..T1, C7``
(``VERTEBRAE``), linked by 18 revolute motion segments ``L5-S1 .. C7-T1``
(``JOINTS``) acting in the sagittal plane. The sacrum (S1) is part of the
pelvis. Each vertebra has a local frame: axis ``u`` (cranial, along the body)
and ``n`` (anterior). The centre of rotation of a motion segment is fixed in
both vertebrae; it lies inside the lower vertebral body, 0.2 of its height
below the upper endplate and 5 mm (lumbar) / 4 mm (thoracic, C7) posterior to
the body's mid-line -- the instantaneous axis of rotation in flexion-extension
is found in the posterior half of the lower body near its upper endplate
(Pearcy & Bogduk 1988, Spine 13:1033; White & Panjabi 1990, ch. 2).

*Dimensions* (reference adult of stature 1.75 m; scaled per subject by
stature / 1.75 and a trunk-proportion factor):

============  ===========  ==========  ===============================
level         body height  body depth  disc above (to the next level)
============  ===========  ==========  ===============================
S1            30 mm        45 mm       L5-S1 11 mm
L5..L1        27..25 mm    35..33 mm   11.5..10 mm
T12..T1       24..15 mm    31..17 mm   7 (T12-L1) .. 4.5 mm
C7            14.5 mm      16 mm       C7-T1 5 mm
============  ===========  ==========  ===============================

Vertebral body heights and depths follow the quantitative anatomy of Panjabi
et al. (cervical: Spine 1991;16:861; thoracic: Spine 1991;16:888; lumbar:
Spine 1992;17:299), rounded; disc heights are typical textbook radiographic
values (lumbar ~ 10-12 mm, thoracic ~ 4-7 mm). A lumbar level (body + disc)
is therefore ~ 36-39 mm, a thoracic level ~ 20-30 mm, and the body-centre
curve length S1-C7 ~ 503 mm for the reference stature (495 mm for S1 at
1.72 m, 469 mm for S2 at 1.60 m with a relatively long trunk), within the
450-520 mm usually quoted for the seated adult trunk.

*Neutral seated curvature.* Sitting retroverts the pelvis by ~ 20 degrees and
roughly halves the lumbar lordosis compared with standing (Lord et al. 1997,
Spine 22:2571; Endo et al. 2012, J Orthop Sci 17:682). The model uses a seated sacral slope of 18-21 degrees
(standing ~ 40), a seated lordosis (sum of the neutral extension of L5-S1 ..
L1-L2) of 28-33 degrees, two thirds of it at L4-S1 (Bernhardt & Bridwell
1989, Spine 14:717; Been & Kalichman 2014, Spine J 14:87), and a thoracic kyphosis (sum of
T1-T2 .. T11-T12) of 36-40 degrees with its apex near T7 (Fon et al. 1980,
AJR 134:979; Bernhardt & Bridwell 1989). The hip axis is 85 mm above the
seat and the S1 endplate centre ~ 120 mm from it, up and back (the "pelvic
radius", Jackson et al. 1998, Spine 23:1750).

*Ranges of motion.* Flexion+extension per motion segment are the
"representative" values of White & Panjabi (1990), Clinical Biomechanics of
the Spine, 2nd ed., ch. 2 (the brief's "L5-S1 ~ 20" is their upper range;
the representative value is 17):

=========  ======  =========  ======  =========  ======
segment    degree  segment    degree  segment    degree
=========  ======  =========  ======  =========  ======
L5-S1      17      T12-L1     12      T5-T6      4
L4-L5      16      T11-T12    12      T4-T5      4
L3-L4      15      T10-T11     9      T3-T4      4
L2-L3      14      T9-T10      6      T2-T3      4
L1-L2      12      T8-T9       6      T1-T2      4
C7-T1       9      T7-T8       6
                   T6-T7       5
=========  ======  =========  ======  =========  ======

The split into flexion and extension is an assumption of this model (in vivo
lumbar data, e.g. Pearcy et al. 1984, Spine 9:294, show flexion dominating):
flexion share 0.70 lumbar, 0.55 thoracic, 0.60 at C7-T1. Subject S2 has
larger lumbar and cervicothoracic and smaller thoracic mobility than S1.

*Skin markers.* A marker sits on the skin over a spinous process, posterior to
its vertebral body centre by half the body depth plus the distance from the
posterior wall of the body to the skin: 45 mm bone (canal, lamina, spinous
process) + 12 mm soft tissue in the lumbar spine, 38 + 10 mm thoracic, 42 + 10
mm at C7 -- i.e. 50-60 mm behind the posterior wall, ~ 73 mm (lumbar) and
~ 58-63 mm (thoracic) behind the body centre at the reference stature. On
the sacrum the marker is on the S1 tubercle of the median sacral crest, 30 mm
behind the posterior wall of S1 and 12 mm below its centre. Spinous processes
slope caudally, most in the mid-thoracic spine, so the skin point is also
3 mm (lumbar) to 12 mm (T6) below the body centre. Vertebral depths follow
Panjabi et al. (above); soft-tissue thickness over the spinous processes is
~ 10-20 mm at normal body mass (typical ultrasound/MRI values).

The 9 markers (``MARKERS``, bottom to top) are on ``SACR (S1), L4, L2, T12,
T10, T8, T6, T3, C7``: "from the sacrum to C7", evenly spaced along the skin
(50-80 mm apart at rest; the skin of the back is ~ 500 mm long, the lumbar
lordosis compresses the skin spacing to ~ 30 mm per level, the kyphosis
stretches it to ~ 26 mm per thoracic level). A set like ``L5, L3, L1, T11, T9,
T7, T4`` would leave a T4-C7 gap of ~ 95 mm, so it is not used.

*Pelvis.* Seated, the pelvis is nearly fixed on the chair: it tilts about the
hip axis by ``pelvic_coupling`` (0.06 S1, 0.08 S2) times the total spinal
flexion (~ 2 degrees anteriorly in the bow, ~ 0.5 degree posteriorly when
arching), and the hip axis slides forward 3.5 mm and down 1 mm per radian of
total spinal flexion (~ 2 mm in the bow). The sacral marker so moves ~ 6-7
mm in the bow and <= 3 mm otherwise.

*Motions.* Each motion is a per-segment angle distribution times a smooth
activation: rest (> 1 s), a minimum-jerk rise, a hold with slow +-3 % wobble,
a minimum-jerk return and rest (~ 1 s). Regions start with small lags
(upper trunk first in a bow). Amplitudes, as fractions of the segment's
flexion (+) or extension (-) range, for (lumbar, lower thoracic T12-L1..T9-T10,
upper thoracic T8-T9..T1-T2, C7-T1):

* ``bow``: +(0.25, 0.50, 0.20, 0.30) -- a polite seated bow, mostly lumbar
  and lower thoracic flexion with ~ 2 degrees of pelvic tilt.
* ``back_stretch``: -(0.08, 0.13, 0.17, 0.12) -- an upward stretch with
  slight arching, the thoracic spine extending most.
* ``arm_raise``: -(0.04, 0.08, 0.12, 0.06) -- a small thoracic extension
  and lean, plus ~ 2 degrees of lateral bending over T10-T11..T1-T2 (out of
  plane, ~ 3-10 mm at C7 with the sway).
* ``typing``: +(0.05, 0.08, 0.15, 0.50) -- a slight forward lean toward the
  screen, most at the upper thoracic and cervicothoracic levels, with
  ~ 2.2 Hz key-press nods at the upper levels.

*Calibration.* The paper's motions are everyday seated gestures (its Fig.
3), and the prototype built from them (Sec. IV) needs each of its 4 joints,
at least 100 mm apart, to reach only -3..17 degrees relative to the lower
link. The amplitudes above are set so that the model's motions are consistent
with those requirements, i.e. they are far inside the segments' ranges of
motion: summed over the motion segments between the sites of a 4-joint chain
at SACR, L2, T10 and T6 (L5-S1..L2-L3 plus the pelvic tilt, L1-L2..T10-T11,
T9-T10..T6-T7, T5-T6..C7-T1; each group spans 100-150 mm of the back), the
flexion stays within -2.5..+15.5 degrees in every trial. Seed 0, (S1, S2):

==============  ==================  =========================================
motion          C7 excursion (mm)   C7 inclination change (spine + pelvis)
==============  ==================  =========================================
bow             +175, +179 forward  +31, +32 deg (spine 29-30, pelvis 2);
                                    the SACR-C7 line tilts 20, 21 deg
back_stretch    -37, -34 (back)     -8, -7 deg
arm_raise       -22, -20 (back)     -5, -4 deg
typing          +47, +47 forward    +12, +12 deg
==============  ==================  =========================================

(An earlier version used bow +(0.72, 0.68, 0.40, 0.50), back_stretch
-(0.45, 0.60, 0.55, 0.35), arm_raise -(0.10, 0.20, 0.30, 0.15) with 4
degrees of lateral bending, and the same typing: C7 moved 360-385 mm forward
in the bow (63-66 degrees of spinal flexion), 155-170 mm back in the back
stretch and ~ 50 mm back raising an arm, which a 4-joint chain limited to
-3..17 degrees cannot follow.)

Because the markers sit ~ 50-70 mm behind the joint centres, flexion
lengthens the back's skin line: by ~ 30 mm (6 %) SACR-C7 at the height of
the bow, ~ 10 mm when typing; arching shortens it by < 10 mm. No chain of
rigid links can follow that, whatever its joints. S2's back is ~ 35 mm
shorter along the skin than S1's, so one rest posture cannot fit both subjects
exactly either.

Phase durations (s, rest/rise/hold/return/rest): bow 1/1.4/1.5/1.4/1,
back_stretch 1/1.3/1.5/1.3/1, arm_raise 1/1.2/1.5/1.2/1, typing
1/0.8/2.5/0.8/1; per trial the first rest is lengthened by 0.05-0.25 s and
the other phases jittered by +-10 % (seeded), so trials last ~ 6-7 s and the
first second is always at rest.

*Subjects* (``SUBJECTS``): ``S1`` male 1.72 m, lordosis 28, kyphosis 40,
sacral slope 18 degrees, reference mobility; ``S2`` female 1.60 m, trunk
factor 1.02, lordosis 33, kyphosis 36, sacral slope 21 degrees, mobility
x(1.10, 0.90, 0.85, 1.15) and effort x(1.05, 0.90, 0.90, 1.15) per region,
rises and returns 8 % quicker. So the motions are alike but not identical
between subjects.

*Lab frame and noise.* The sagittal model (forward, up) is embedded in a lab
frame with Z up; the subject faces ``forward_axis``, yawed ``yaw_deg`` (25
degrees for S1, -20 for S2) from +X, so the sagittal plane has to be
estimated. Out-of-plane motion: lateral bending (``arm_raise``) and a lateral
postural sway of the trunk about the hip axis (~ 1 mm at C7 at rest, a few mm
in motion). Measurement noise: isotropic Gaussian, 0.5 mm per coordinate.
Everything random comes from ``numpy.random.default_rng((seed, subject,
motion))``: the study is fully deterministic for a seed.

Not modelled: axial rotation, skin sliding over the bone, breathing, marker
dropout (no NaN is produced).

Public API
----------
``MOTIONS``, ``MARKERS``, ``SUBJECTS`` (name -> ``Subject``), ``VERTEBRAE``,
``JOINTS``; ``column_geometry(subject)``, ``level_angles(motion, t,
subject)``, ``column_posture(angles, geometry)``, ``embed(...)``,
``generate_trial(subject, motion, seed)``, ``default_study(seed)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from spinedesign.recordings.trial import Trial

__all__ = [
    "JOINTS",
    "MARKERS",
    "MOTIONS",
    "SUBJECTS",
    "VERTEBRAE",
    "ColumnGeometry",
    "Kinematics",
    "Subject",
    "Timing",
    "column_geometry",
    "column_posture",
    "default_study",
    "embed",
    "generate_trial",
    "level_angles",
    "nominal_timing",
]

# --------------------------------------------------------------------------
# Anatomy tables (reference adult, stature 1.75 m). Index order: bottom to top.
# --------------------------------------------------------------------------

REFERENCE_STATURE_M = 1.75

VERTEBRAE: tuple[str, ...] = (
    "S1", "L5", "L4", "L3", "L2", "L1",
    "T12", "T11", "T10", "T9", "T8", "T7", "T6", "T5", "T4", "T3", "T2", "T1",
    "C7",
)  # fmt: skip

JOINTS: tuple[str, ...] = tuple(
    f"{VERTEBRAE[i + 1]}-{VERTEBRAE[i]}" for i in range(len(VERTEBRAE) - 1)
)  # "L5-S1", "L4-L5", ..., "T1-T2", "C7-T1"

# Vertebral body height (cranio-caudal), mm. Panjabi et al. 1991/1992.
_BODY_HEIGHT_MM = (
    30.0, 27.0, 27.0, 27.0, 26.0, 25.0,
    24.0, 22.5, 21.0, 20.0, 19.5, 19.0, 18.5, 18.0, 17.5, 17.0, 16.5, 15.0,
    14.5,
)  # fmt: skip
# Vertebral body depth (antero-posterior, mid-body), mm. Panjabi et al.
_BODY_DEPTH_MM = (
    45.0, 35.0, 35.0, 34.5, 34.0, 33.0,
    31.0, 29.0, 28.0, 27.0, 26.0, 25.0, 24.0, 23.0, 22.0, 20.0, 18.5, 17.0,
    16.0,
)  # fmt: skip
# Disc height of each motion segment in JOINTS order, mm.
_DISC_HEIGHT_MM = (
    11.0, 11.5, 11.0, 10.5, 10.0,
    7.0, 6.5, 6.0, 5.5, 5.0, 4.5, 4.5, 4.5, 4.5, 4.5, 4.5, 4.5,
    5.0,
)  # fmt: skip
# Flexion + extension range per motion segment, degrees. White & Panjabi 1990,
# representative values.
_ROM_DEG = (
    17.0, 16.0, 15.0, 14.0, 12.0,
    12.0, 12.0, 9.0, 6.0, 6.0, 6.0, 5.0, 4.0, 4.0, 4.0, 4.0, 4.0,
    9.0,
)  # fmt: skip

_LUMBAR = slice(0, 5)  # L5-S1 .. L1-L2
_LOWER_T = slice(5, 9)  # T12-L1 .. T9-T10
_UPPER_T = slice(9, 17)  # T8-T9 .. T1-T2
_CERV = slice(17, 18)  # C7-T1
_REGIONS = (_LUMBAR, _LOWER_T, _UPPER_T, _CERV)
_KYPHOSIS = slice(6, 17)  # T11-T12 .. T1-T2 (Cobb T1-T12)

# Flexion share of the flexion+extension range (model assumption).
_FLEXION_SHARE = np.array([0.70] * 5 + [0.55] * 12 + [0.60])

# Distribution of the neutral lordosis over L5-S1..L1-L2, and of the kyphosis
# over T11-T12..T1-T2 (apex near T7).
_LORDOSIS_WEIGHTS = np.array([0.35, 0.27, 0.18, 0.12, 0.08])
_KYPHOSIS_WEIGHTS = np.array([0.70, 0.90, 1.00, 1.10, 1.15, 1.15, 1.10, 1.00, 0.90, 0.70, 0.50])
_NEUTRAL_T12_L1_DEG = 0.0
_NEUTRAL_C7_T1_DEG = 2.0

# Joint centre inside the lower body: below its upper endplate by this
# fraction of the body height, and posterior to the body mid-line by (m).
_JOINT_BELOW_ENDPLATE = 0.2
_JOINT_POSTERIOR_MM = np.array([5.0] * 6 + [4.0] * 13)  # per lower vertebra

# Posterior-wall-to-skin distance over the spinous process (bone + soft
# tissue), mm, and the caudal offset of the skin point, mm, per vertebra.
_WALL_TO_SKIN_MM = np.array(
    [30.0]  # S1: canal + median sacral crest + soft tissue (+ half depth 22.5)
    + [45.0 + 12.0] * 5  # lumbar: bone + soft tissue
    + [38.0 + 10.0] * 12  # thoracic
    + [42.0 + 10.0]  # C7
)
_CAUDAL_MM = np.array(
    [12.0]  # sacral marker over the S1 tubercle of the median sacral crest
    + [3.0] * 5
    + [6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 12.0, 11.0, 10.0, 8.0, 7.0]  # T12..T1
    + [5.0]
)

# Pelvis (seated), mm: hip axis above the seat, S1 endplate centre relative to
# the hip axis (up ~ 100, back ~ 65: pelvic radius ~ 120 mm).
_HIP_HEIGHT_MM = 85.0
_S1_FROM_HIP_MM = (-65.0, 100.0)
# Hip-axis slide on the seat per radian of total spinal flexion (forward, down).
_PELVIC_SLIDE_M_PER_RAD = (0.0035, 0.001)

MOTIONS: tuple[str, ...] = ("bow", "back_stretch", "arm_raise", "typing")
MARKERS: tuple[str, ...] = ("SACR", "L4", "L2", "T12", "T10", "T8", "T6", "T3", "C7")
_MARKER_VERTEBRA: tuple[str, ...] = ("S1", "L4", "L2", "T12", "T10", "T8", "T6", "T3", "C7")

# Motion definitions: amplitude per region as a fraction of the flexion (+)
# or extension (-) range; start lag per region (s).
_MOTION_FRACTIONS = {
    "bow": (0.25, 0.50, 0.20, 0.30),
    "back_stretch": (-0.08, -0.13, -0.17, -0.12),
    "arm_raise": (-0.04, -0.08, -0.12, -0.06),
    "typing": (0.05, 0.08, 0.15, 0.50),
}
_MOTION_LAGS_S = {
    "bow": (0.12, 0.06, 0.0, 0.0),
    "back_stretch": (0.05, 0.0, 0.0, 0.08),
    "arm_raise": (0.10, 0.05, 0.0, 0.05),
    "typing": (0.15, 0.10, 0.05, 0.0),
}
# Lateral bending (deg, total) over T10-T11..T1-T2, and lateral sway amplitude
# (deg about the hip axis) in motion on top of the resting sway.
_LATERAL_BEND_DEG = {"bow": 0.3, "back_stretch": 0.3, "arm_raise": 2.0, "typing": 0.2}
_LATERAL_BEND = slice(7, 17)
_SWAY_REST_DEG = 0.08
_SWAY_MOTION_DEG = {"bow": 0.15, "back_stretch": 0.2, "arm_raise": 0.35, "typing": 0.1}
# Typing: key-press nods, fraction of the region amplitude.
_TYPING_NOD = (0.0, 0.05, 0.15, 0.12)
_TYPING_NOD_HZ = 2.2


@dataclass(frozen=True)
class Timing:
    """Phases of one trial, seconds: rest, rise, hold, return, final rest."""

    rest: float
    rise: float
    hold: float
    fall: float
    rest_end: float

    @property
    def duration(self) -> float:
        return self.rest + self.rise + self.hold + self.fall + self.rest_end


_NOMINAL_TIMING = {
    "bow": Timing(1.0, 1.4, 1.5, 1.4, 1.0),
    "back_stretch": Timing(1.0, 1.3, 1.5, 1.3, 1.0),
    "arm_raise": Timing(1.0, 1.2, 1.5, 1.2, 1.0),
    "typing": Timing(1.0, 0.8, 2.5, 0.8, 1.0),
}


@dataclass(frozen=True)
class Subject:
    """One model subject.

    Attributes
    ----------
    name, sex : str
    stature_m : float
    trunk_factor : float
        Trunk length relative to stature-scaled reference (sitting-height ratio).
    lordosis_deg, kyphosis_deg, sacral_slope_deg : float
        Seated neutral curvature.
    rom_scale : tuple[float, float, float, float]
        Mobility per region (lumbar, lower thoracic, upper thoracic, C7-T1),
        multiplies the White & Panjabi ranges.
    effort : tuple[float, float, float, float]
        Per-region multiplier of the motion amplitudes (how this subject moves).
    pelvic_coupling : float
        Pelvic tilt per unit of total spinal flexion.
    tempo : float
        Multiplies the rise/return durations.
    yaw_deg : float
        Facing direction in the lab, from +X towards +Y.
    origin_m : tuple[float, float, float]
        Lab position of the seat point under the hip axis.
    arm_side : int
        +1: the raised arm makes the trunk bend towards the subject's left.
    """

    name: str
    sex: str
    stature_m: float
    trunk_factor: float
    lordosis_deg: float
    kyphosis_deg: float
    sacral_slope_deg: float
    rom_scale: tuple[float, float, float, float]
    effort: tuple[float, float, float, float]
    pelvic_coupling: float
    tempo: float
    yaw_deg: float
    origin_m: tuple[float, float, float]
    arm_side: int = 1


SUBJECTS = MappingProxyType(
    {
        "S1": Subject(
            name="S1",
            sex="M",
            stature_m=1.72,
            trunk_factor=1.0,
            lordosis_deg=28.0,
            kyphosis_deg=40.0,
            sacral_slope_deg=18.0,
            rom_scale=(1.0, 1.0, 1.0, 1.0),
            effort=(1.0, 1.0, 1.0, 1.0),
            pelvic_coupling=0.06,
            tempo=1.0,
            yaw_deg=25.0,
            origin_m=(0.40, 0.15, 0.46),
            arm_side=1,
        ),
        "S2": Subject(
            name="S2",
            sex="F",
            stature_m=1.60,
            trunk_factor=1.02,
            lordosis_deg=33.0,
            kyphosis_deg=36.0,
            sacral_slope_deg=21.0,
            rom_scale=(1.10, 0.90, 0.85, 1.15),
            effort=(1.05, 0.90, 0.90, 1.15),
            pelvic_coupling=0.08,
            tempo=0.92,
            yaw_deg=-20.0,
            origin_m=(-0.20, 0.50, 0.44),
            arm_side=-1,
        ),
    }
)


def _subject(subject: Subject | str) -> Subject:
    if isinstance(subject, Subject):
        return subject
    try:
        return SUBJECTS[subject]
    except KeyError:
        raise ValueError(f"unknown subject {subject!r}; known: {tuple(SUBJECTS)}") from None


def _check_motion(motion: str) -> None:
    if motion not in MOTIONS:
        raise ValueError(f"unknown motion {motion!r}; known: {MOTIONS}")


# --------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class ColumnGeometry:
    """The column of one subject, in metres and radians (sagittal plane).

    Per vertebra (19, bottom to top): ``body_height``, ``body_depth``.
    Per motion segment (18): ``disc_height``, ``neutral`` (seated neutral
    relative angle, + = flexion), ``rom_flexion``, ``rom_extension`` (both
    positive), ``lower_arm`` (joint centre in the lower vertebra's frame,
    (along u, along n)), ``upper_arm`` (upper vertebra centre from the joint,
    in the upper vertebra's frame).
    Pelvis: ``hip`` (sagittal position of the hip axis at rest, (forward,
    up) from the seat point), ``s1_from_hip`` (S1 body centre relative to the
    hip axis at rest), ``sacral_slope`` (forward tilt of the S1 axis at rest).
    Markers (9): ``marker_vertebra`` (index into VERTEBRAE), ``marker_offset``
    ((along u, along n) in the vertebra's frame; n < 0 = posterior).
    """

    subject: Subject
    scale: float
    body_height: np.ndarray
    body_depth: np.ndarray
    disc_height: np.ndarray
    neutral: np.ndarray
    rom_flexion: np.ndarray
    rom_extension: np.ndarray
    lower_arm: np.ndarray
    upper_arm: np.ndarray
    hip: np.ndarray
    s1_from_hip: np.ndarray
    sacral_slope: float
    marker_vertebra: np.ndarray
    marker_offset: np.ndarray

    @property
    def centre_spacing(self) -> np.ndarray:
        """Distance between consecutive body centres along the column, (18,) m."""
        return np.hypot(self.lower_arm[:, 0] + self.upper_arm[:, 0],
                        self.lower_arm[:, 1] + self.upper_arm[:, 1])

    @property
    def length(self) -> float:
        """S1-C7 curve length through the body centres, m."""
        return float(self.centre_spacing.sum())


def column_geometry(subject: Subject | str) -> ColumnGeometry:
    """The sagittal column model of ``subject`` (a ``Subject`` or its name)."""
    s = _subject(subject)
    scale = s.stature_m / REFERENCE_STATURE_M * s.trunk_factor
    mm = 1e-3 * scale
    h = np.array(_BODY_HEIGHT_MM) * mm
    depth = np.array(_BODY_DEPTH_MM) * mm
    disc = np.array(_DISC_HEIGHT_MM) * mm

    neutral = np.zeros(len(JOINTS))
    neutral[_LUMBAR] = -math.radians(s.lordosis_deg) * _LORDOSIS_WEIGHTS / _LORDOSIS_WEIGHTS.sum()
    neutral[5] = math.radians(_NEUTRAL_T12_L1_DEG)
    neutral[_KYPHOSIS] = math.radians(s.kyphosis_deg) * _KYPHOSIS_WEIGHTS / _KYPHOSIS_WEIGHTS.sum()
    neutral[17] = math.radians(_NEUTRAL_C7_T1_DEG)

    rom = np.radians(np.array(_ROM_DEG))
    for region, k in zip(_REGIONS, s.rom_scale):
        rom[region] *= k
    rom_flex = rom * _FLEXION_SHARE
    rom_ext = rom * (1.0 - _FLEXION_SHARE)

    below = _JOINT_BELOW_ENDPLATE * h[:-1]
    post = _JOINT_POSTERIOR_MM[:-1] * mm
    lower_arm = np.stack([0.5 * h[:-1] - below, -post], axis=1)
    upper_arm = np.stack([below + disc + 0.5 * h[1:], post], axis=1)

    hip = np.array([0.0, _HIP_HEIGHT_MM * mm])
    endplate = np.array(_S1_FROM_HIP_MM) * mm
    ss = math.radians(s.sacral_slope_deg)
    u0 = np.array([math.sin(ss), math.cos(ss)])
    s1_from_hip = endplate - 0.5 * h[0] * u0

    vidx = np.array([VERTEBRAE.index(v) for v in _MARKER_VERTEBRA])
    wall = _WALL_TO_SKIN_MM * mm
    posterior = 0.5 * depth + wall  # body centre to skin
    caudal = _CAUDAL_MM * mm
    marker_offset = np.stack([-caudal[vidx], -posterior[vidx]], axis=1)

    return ColumnGeometry(
        subject=s,
        scale=scale,
        body_height=h,
        body_depth=depth,
        disc_height=disc,
        neutral=neutral,
        rom_flexion=rom_flex,
        rom_extension=rom_ext,
        lower_arm=lower_arm,
        upper_arm=upper_arm,
        hip=hip,
        s1_from_hip=s1_from_hip,
        sacral_slope=ss,
        marker_vertebra=vidx,
        marker_offset=marker_offset,
    )


# --------------------------------------------------------------------------
# Motions
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class Kinematics:
    """Time courses of the model's degrees of freedom.

    Attributes
    ----------
    t : np.ndarray
        (n,) s.
    flexion : np.ndarray
        (n, 18) rad, per motion segment, relative to the neutral posture,
        + = flexion.
    lateral : np.ndarray
        (n, 18) rad, lateral bending per motion segment, + = towards the
        subject's left.
    pelvic_tilt : np.ndarray
        (n,) rad about the hip axis, + = anterior (forward).
    pelvic_shift : np.ndarray
        (n, 2) m, hip-axis translation (forward, up).
    sway : np.ndarray
        (n,) rad, lateral roll of the trunk about the hip, + = to the left.
    activation : np.ndarray
        (n,) 0..1, the nominal (no-lag) motion profile.
    rest_frames : int
        Frames at the start before any degree of freedom leaves rest (sway
        excepted).
    """

    t: np.ndarray
    flexion: np.ndarray
    lateral: np.ndarray
    pelvic_tilt: np.ndarray
    pelvic_shift: np.ndarray
    sway: np.ndarray
    activation: np.ndarray
    rest_frames: int


def nominal_timing(motion: str, subject: Subject | str) -> Timing:
    """The phase durations of ``motion`` for ``subject``, without jitter."""
    _check_motion(motion)
    s = _subject(subject)
    n = _NOMINAL_TIMING[motion]
    return Timing(n.rest, n.rise * s.tempo, n.hold, n.fall * s.tempo, n.rest_end)


def _min_jerk(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


def _profile(t: np.ndarray, timing: Timing, lag: float = 0.0) -> np.ndarray:
    """Rest - minimum-jerk rise - hold - minimum-jerk return - rest, in 0..1."""
    t0 = timing.rest + lag
    t_fall = t0 + timing.rise + timing.hold
    return _min_jerk((t - t0) / timing.rise) - _min_jerk((t - t_fall) / timing.fall)


def level_angles(
    motion: str,
    t: np.ndarray,
    subject: Subject | str,
    *,
    timing: Timing | None = None,
    rng: np.random.Generator | None = None,
) -> Kinematics:
    """Per-segment angle time courses of ``motion`` at times ``t`` (s).

    ``timing`` defaults to ``nominal_timing(motion, subject)``. ``rng`` draws
    the phases of the hold wobble and of the sway; without it they are fixed,
    so the result is deterministic either way.
    """
    _check_motion(motion)
    s = _subject(subject)
    geom = column_geometry(s)
    timing = timing or nominal_timing(motion, s)
    t = np.asarray(t, dtype=float)
    n = t.shape[0]
    phases = rng.uniform(0.0, 2.0 * math.pi, size=8) if rng is not None else np.linspace(0.3, 5.0, 8)
    wobble_hz = rng.uniform(0.3, 0.6, size=2) if rng is not None else np.array([0.4, 0.55])

    fractions = _MOTION_FRACTIONS[motion]
    lags = _MOTION_LAGS_S[motion]
    activation = _profile(t, timing)
    flexion = np.zeros((n, len(JOINTS)))
    for k, (region, frac, lag, eff) in enumerate(zip(_REGIONS, fractions, lags, s.effort)):
        rng_range = geom.rom_flexion[region] if frac > 0 else geom.rom_extension[region]
        amp = frac * eff * rng_range  # (levels,)
        a = _profile(t, timing, lag)
        wobble = 1.0 + 0.03 * np.sin(2 * math.pi * wobble_hz[k % 2] * t + phases[k])
        course = a * wobble
        if motion == "typing" and _TYPING_NOD[k] > 0:
            hold_env = a**4  # nods only near the hold
            course = course + _TYPING_NOD[k] * hold_env * np.sin(
                2 * math.pi * _TYPING_NOD_HZ * t + phases[4]
            )
        flexion[:, region] = course[:, None] * amp[None, :]

    # Lateral bending, spread evenly over the upper thoracic levels.
    lateral = np.zeros_like(flexion)
    n_lat = _LATERAL_BEND.stop - _LATERAL_BEND.start
    bend = math.radians(_LATERAL_BEND_DEG[motion]) * s.arm_side / n_lat
    lateral[:, _LATERAL_BEND] = (_profile(t, timing, 0.05) * bend)[:, None]

    total = flexion.sum(axis=1)
    pelvic_tilt = s.pelvic_coupling * total
    shift = np.zeros((n, 2))
    shift[:, 0] = _PELVIC_SLIDE_M_PER_RAD[0] * geom.scale * total  # ~ 2 mm in a bow
    shift[:, 1] = -_PELVIC_SLIDE_M_PER_RAD[1] * geom.scale * np.abs(total)  # ~ 1 mm down

    sway_amp = math.radians(_SWAY_REST_DEG) + math.radians(_SWAY_MOTION_DEG[motion]) * activation
    sway = sway_amp * (
        0.7 * np.sin(2 * math.pi * 0.17 * t + phases[5]) + 0.3 * np.sin(2 * math.pi * 0.31 * t + phases[6])
    )

    rest_frames = int(np.searchsorted(t, timing.rest, side="right"))
    return Kinematics(
        t=t,
        flexion=flexion,
        lateral=lateral,
        pelvic_tilt=pelvic_tilt,
        pelvic_shift=shift,
        sway=sway,
        activation=activation,
        rest_frames=rest_frames,
    )


# --------------------------------------------------------------------------
# Posture
# --------------------------------------------------------------------------


def _rot(phi: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate local (along u, along n) offsets into sagittal (forward, up).

    A frame tilted forward by ``phi`` has u = (sin, cos), n = (cos, -sin).
    ``phi`` (n,), ``v`` (2,) or (n, 2) -> (n, 2).
    """
    c, s_ = np.cos(phi), np.sin(phi)
    v = np.broadcast_to(v, (phi.shape[0], 2))
    return np.stack([v[:, 0] * s_ + v[:, 1] * c, v[:, 0] * c - v[:, 1] * s_], axis=1)


def _chain(kin_or_angles, geometry: ColumnGeometry):
    """Centres (n,19,2), joints (n,18,2), tilts (n,19), markers (n,9,2)."""
    if isinstance(kin_or_angles, Kinematics):
        flexion = kin_or_angles.flexion
        tilt = kin_or_angles.pelvic_tilt
        shift = kin_or_angles.pelvic_shift
    else:
        flexion = np.atleast_2d(np.asarray(kin_or_angles, dtype=float))
        tilt = np.zeros(flexion.shape[0])
        shift = np.zeros((flexion.shape[0], 2))
    n, nj = flexion.shape
    if nj != len(JOINTS):
        raise ValueError(f"angles must have {len(JOINTS)} columns (one per motion segment), got {nj}")
    g = geometry
    centres = np.empty((n, nj + 1, 2))
    joints = np.empty((n, nj, 2))
    phis = np.empty((n, nj + 1))
    hip = g.hip[None, :] + shift
    # The pelvis tilts forward by ``tilt`` about the hip axis: rotate the S1
    # offset (a forward rotation is the same map as a forward-tilted frame).
    c, s_ = np.cos(tilt), np.sin(tilt)
    r = g.s1_from_hip
    centres[:, 0] = hip + np.stack([r[0] * c + r[1] * s_, -r[0] * s_ + r[1] * c], axis=1)
    phis[:, 0] = g.sacral_slope + tilt
    for j in range(nj):
        joints[:, j] = centres[:, j] + _rot(phis[:, j], g.lower_arm[j])
        phis[:, j + 1] = phis[:, j] + g.neutral[j] + flexion[:, j]
        centres[:, j + 1] = joints[:, j] + _rot(phis[:, j + 1], g.upper_arm[j])
    markers = np.empty((n, len(MARKERS), 2))
    for m, (v, off) in enumerate(zip(g.marker_vertebra, g.marker_offset)):
        markers[:, m] = centres[:, v] + _rot(phis[:, v], off)
    return centres, joints, phis, markers


def column_posture(angles, geometry: ColumnGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Sagittal positions of the vertebral body centres and the skin markers.

    ``angles`` is a ``Kinematics`` (flexion, pelvic tilt and shift are used)
    or an array (n, 18) / (18,) of segment flexion relative to neutral, rad
    (pelvis at rest). Returns ``(centres (n, 19, 2), markers (n, 9, 2))`` in
    metres, coordinates (forward, up) from the seat point under the hip axis.
    """
    centres, _, _, markers = _chain(angles, geometry)
    return centres, markers


# --------------------------------------------------------------------------
# 3D lab frame
# --------------------------------------------------------------------------


def lab_axes(subject: Subject | str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(forward, left, up) unit vectors of the subject's frame in the lab."""
    s = _subject(subject)
    yaw = math.radians(s.yaw_deg)
    fwd = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    left = np.cross(up, fwd)
    return fwd, left, up


def _lateral(kin: Kinematics, points_v, points, joints, phis, hip_up):
    """Small-angle lateral (leftward) offsets of points on given vertebrae.

    A lateral bend ``b`` at segment j (axis along the lower vertebra's n)
    moves a point above it by ``b * ((p - J_j) . u_j)``; the sway rolls the
    trunk about the forward axis through the hip.
    """
    out = np.zeros(points.shape[:2])
    u = np.stack([np.sin(phis), np.cos(phis)], axis=-1)  # (n, 19, 2)
    for j in range(len(JOINTS)):
        b = kin.lateral[:, j]
        if not np.any(b):
            continue
        above = points_v > j
        if not np.any(above):
            continue
        lever = np.einsum("nmk,nk->nm", points[:, above] - joints[:, j, None, :], u[:, j])
        out[:, above] += b[:, None] * lever
    out += kin.sway[:, None] * (points[..., 1] - hip_up[:, None])
    return out


def embed(sagittal: np.ndarray, lateral: np.ndarray, subject: Subject | str) -> np.ndarray:
    """Lab positions (…, 3) of sagittal (…, 2) points with lateral offsets (…), m."""
    s = _subject(subject)
    fwd, left, up = lab_axes(s)
    origin = np.asarray(s.origin_m, dtype=float)
    return (
        origin
        + sagittal[..., 0, None] * fwd
        + lateral[..., None] * left
        + sagittal[..., 1, None] * up
    )


# --------------------------------------------------------------------------
# Trials and the study
# --------------------------------------------------------------------------


def _jittered_timing(motion: str, s: Subject, rng: np.random.Generator) -> Timing:
    n = nominal_timing(motion, s)
    max_lag = max(_MOTION_LAGS_S[motion] + (0.05,))
    return Timing(
        rest=n.rest + rng.uniform(0.05, 0.25),
        rise=n.rise * rng.uniform(0.9, 1.1),
        hold=n.hold * rng.uniform(0.9, 1.1),
        fall=n.fall * rng.uniform(0.9, 1.1),
        rest_end=n.rest_end + max_lag + rng.uniform(0.0, 0.2),
    )


def generate_trial(
    subject: Subject | str,
    motion: str,
    seed: int = 0,
    rate_hz: float = 120.0,
    *,
    noise_mm: float = 0.5,
) -> Trial:
    """One synthetic trial: 9 skin markers, metres, lab frame (Z up).

    ``meta`` holds the truth: ``forward_axis``, ``lateral_axis`` (subject's
    left), ``up_vector``, ``plane_origin`` (lab point of the sagittal origin;
    the true sagittal plane passes through it with normal ``lateral_axis``),
    ``rest_frames``, ``timing``, ``joint_names``, ``joint_flexion_deg`` (n,
    18, relative to neutral), ``joint_neutral_deg`` (18,),
    ``joint_centres`` (n, 18, 3, lab, noise-free), ``pelvic_tilt_deg`` (n,),
    ``true_positions`` (n, 9, 3, noise-free), ``marker_levels``, ``noise_mm``.
    """
    s = _subject(subject)
    _check_motion(motion)
    if rate_hz <= 0:
        raise ValueError("rate_hz must be positive")
    subject_index = list(SUBJECTS).index(s.name) if s.name in SUBJECTS else 99
    rng = np.random.default_rng((int(seed), subject_index, MOTIONS.index(motion)))
    timing = _jittered_timing(motion, s, rng)
    n_frames = int(round(timing.duration * rate_hz))
    t = np.arange(n_frames) / rate_hz
    kin = level_angles(motion, t, s, timing=timing, rng=rng)
    geom = column_geometry(s)
    centres, joints, phis, markers = _chain(kin, geom)
    hip_up = geom.hip[1] + kin.pelvic_shift[:, 1]
    lat_m = _lateral(kin, geom.marker_vertebra, markers, joints, phis, hip_up)
    # Joint j is carried by vertebra j (it is fixed in the lower body).
    lat_j = _lateral(kin, np.arange(len(JOINTS)), joints, joints, phis, hip_up)
    clean = embed(markers, lat_m, s)
    joints_lab = embed(joints, lat_j, s)
    noisy = clean + rng.normal(0.0, noise_mm * 1e-3, size=clean.shape)
    fwd, left, up = lab_axes(s)
    meta = {
        "format": "synthetic-vertebral",
        "subject": s.name,
        "motion": motion,
        "seed": int(seed),
        "stature_m": s.stature_m,
        "forward_axis": fwd,
        "lateral_axis": left,
        "up_vector": up,
        "plane_origin": np.asarray(s.origin_m, dtype=float),
        "rest_frames": kin.rest_frames,
        "timing": timing,
        "joint_names": JOINTS,
        "joint_flexion_deg": np.degrees(kin.flexion),
        "joint_neutral_deg": np.degrees(geom.neutral),
        "joint_centres": joints_lab,
        "pelvic_tilt_deg": np.degrees(kin.pelvic_tilt),
        "true_positions": clean,
        "marker_levels": dict(zip(MARKERS, _MARKER_VERTEBRA)),
        "noise_mm": float(noise_mm),
    }
    return Trial(
        name=f"{s.name}_{motion}",
        labels=MARKERS,
        positions=noisy,
        rate_hz=float(rate_hz),
        source=None,
        file_units="m",
        up_axis="+z",
        meta=meta,
    )


def default_study(
    seed: int = 0, rate_hz: float = 120.0, *, noise_mm: float = 0.5
) -> list[tuple[str, str, Trial]]:
    """The bundled synthetic study: 2 subjects x 4 motions.

    Returns ``[(subject, motion, Trial), ...]``, subjects in ``SUBJECTS``
    order, motions in ``MOTIONS`` order.
    """
    return [
        (name, motion, generate_trial(name, motion, seed, rate_hz, noise_mm=noise_mm))
        for name in SUBJECTS
        for motion in MOTIONS
    ]
