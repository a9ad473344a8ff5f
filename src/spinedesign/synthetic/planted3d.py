"""Planted 3D chains: data made by a known spatial chain plus noise.

The 3D counterpart of :mod:`.planted`, for testing 3D spine fitting: a known
:class:`~spinedesign.kinematics.spatial.SpatialChain` (sites, per-joint axes,
joint centres inside the body) drives seated motions, and isotropic Gaussian
noise of ``noise_m`` per coordinate is added, so a right fit leaves an RMS
point distance of ``noise_m * sqrt(3)``.

Body coordinates ``(x, y, z)`` = (forward, up, lateral to the subject's
right), metres; angles in radians with the signs of :mod:`.spatial`
(flexion forward, lateral bend to the right, twist turning to the left
positive). :func:`write_trc_files` writes the data in a lab frame (z-up or
y-up, the subject facing off the lab axes, offset from the lab origin) as
TRC files in millimetres.

Motions (``MOTIONS_3D``), each starting with ``REST_LEAD_S`` at rest and
ending at rest, with minimum-jerk transitions:

* ``bow``, ``back_stretch``, ``arm_raise``, ``typing``: the paper's four
  seated motions (flexion; small extensions; small extension rising toward
  the top; a slight forward lean with small oscillations, including a little
  twist and side sway);
* ``side_bend``: lateral bend right then left (with a little coupled twist);
* ``look_behind``: turn to look over the left shoulder then the right (twist,
  with some lateral bend the same way and a slight lean);
* ``reach_across``: reach forward and across to the left (flexion, twist to
  the left and lateral bend to the left together).

Every axis a joint can have is clearly excited by at least one motion
(flexion by ``bow``, lateral by ``side_bend``, twist by ``look_behind``), so
the planted axes are identifiable.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spinedesign.kinematics.chain import Structure
from spinedesign.kinematics.spatial import (
    AXES,
    SpatialChain,
    SpatialStructure,
    forward,
    normalise_axes,
)
from spinedesign.recordings.readers import write_trc
from spinedesign.recordings.trial import Trial
from spinedesign.synthetic.planted import rest_posture
from spinedesign.synthetic.vertebral import MARKERS

#: The paper's four seated motions, then three that move out of the sagittal plane.
MOTIONS_3D: tuple[str, ...] = ("bow", "back_stretch", "arm_raise", "typing",
                               "side_bend", "look_behind", "reach_across")

#: Per axis, the angle range the motions stay within, degrees: the fitting
#: tool's default ranges (flexion -3..17, lateral -10..10, twist -15..15)
#: shrunk by 1 degree so that the truth is never on a bound.
RANGES_DEG: dict[str, tuple[float, float]] = {
    "flexion": (-2.0, 16.0), "lateral": (-9.0, 9.0), "twist": (-14.0, 14.0)}

#: Seconds at rest at the start of every motion (the tools take the rest
#: posture from the first 0.5 s) and at its end.
REST_LEAD_S = 1.0
REST_TAIL_S = 0.5

#: Lab frames for :func:`write_trc_files`: the lab's up axis and the subject's facing.
LAB_FRAMES: tuple[str, ...] = ("z-up", "y-up")

#: Subject's heading in the z-up lab, degrees from lab +x about lab z.
Z_UP_YAW_DEG = 30.0

#: Lab position of the bottom marker, metres: (first, second) horizontal
#: lab axis, then up; keeps the origin off the body.
LAB_HORIZONTAL_M = (1.2, 0.4)
LAB_UP_M = 0.5

#: Attached (off-midline) points in the rest posture, relative to their
#: owner marker (bottom marker for "base", top marker for "top"), metres
#: (forward, up, lateral to the right).
ATTACHED_POINTS: dict[str, tuple[str, tuple[float, float, float]]] = {
    "LPSI": ("base", (-0.01, 0.0, -0.05)),
    "RPSI": ("base", (-0.01, 0.0, 0.05)),
    "LSHO": ("top", (0.03, 0.0, -0.15)),
    "RSHO": ("top", (0.03, 0.0, 0.15)),
}


@dataclass(frozen=True)
class Planted3D:
    """A planted spatial chain and the noisy points it made.

    Attributes
    ----------
    chain : SpatialChain
        The true chain; its shape is the rest posture (spine markers, then
        attached points), body coordinates, metres.
    q : np.ndarray
        True angles, shape (n_frames, chain.structure.n_angles), radians, in
        the structure's angle order.
    xyz : np.ndarray
        Noisy points in body coordinates, shape (n_frames, n_points, 3), m.
    clean : np.ndarray
        Noise-free points, same shape (``forward(chain, q)``).
    trial_of_frame : np.ndarray
        Shape (n_frames,), index into ``motions`` of each frame.
    motions : tuple[str, ...]
    rate_hz : float
    noise_m : float
        Gaussian noise per coordinate, metres.
    names : tuple[str, ...]
        Point names: spine markers bottom to top, then attached points.
    attached : dict[str, str]
        Attached point name -> owner: "base", "top" or a spine marker name.
    """

    chain: SpatialChain
    q: np.ndarray
    xyz: np.ndarray
    clean: np.ndarray
    trial_of_frame: np.ndarray
    motions: tuple[str, ...]
    rate_hz: float
    noise_m: float
    names: tuple[str, ...]
    attached: dict[str, str]

    @property
    def n_markers(self) -> int:
        """Spine markers (the first ``n_markers`` points)."""
        return self.chain.structure.n_markers


# --------------------------------------------------------------------------- #
# Geometry
# --------------------------------------------------------------------------- #
def rest_posture3d(n_markers: int, spacing_m: float = 0.055, curve_m: float = 0.03) -> np.ndarray:
    """The seated back of :func:`.planted.rest_posture` in 3D, shape (M, 3), m.

    Midsagittal (lateral coordinate 0), bottom marker at the origin,
    ``spacing_m`` between neighbours along up and ``curve_m`` peak depth.
    """
    xy = rest_posture(n_markers, spacing_m, curve_m)
    return np.c_[xy, np.zeros(n_markers)]


def marker_names(n_markers: int) -> tuple[str, ...]:
    """Spine marker names, bottom to top: the bundled study's nine
    (SACR .. C7) for 9 markers, else ``M0 .. M{M-1}``."""
    if n_markers == len(MARKERS):
        return MARKERS
    return tuple(f"M{i}" for i in range(n_markers))


def joint_centres(rest: np.ndarray, sites: tuple[int, ...], depth_m: float, along: float = 0.5) -> np.ndarray:
    """Joint centres inside the body, shape (n_joints, 3), m.

    Joint a sits ``along`` of the way from rest marker ``sites[a]`` to
    ``sites[a] + 1`` and ``depth_m`` in front of that segment (perpendicular
    to it in the sagittal plane, toward +x), midsagittal.
    """
    lower, upper = rest[list(sites)], rest[[k + 1 for k in sites]]
    d = upper[:, :2] - lower[:, :2]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    front = np.c_[d[:, 1], -d[:, 0]]  # the segment's direction turned clockwise: +x for an upright segment
    centres = lower + along * (upper - lower)
    centres[:, :2] += depth_m * front
    centres[:, 2] = 0.0
    return centres


def _attached_shape(rest: np.ndarray) -> tuple[np.ndarray, dict[str, str], tuple[int, ...]]:
    """Rest positions (4, 3), owners by name and by spine marker index of the attached points."""
    top = len(rest) - 1
    index = {"base": 0, "top": top}
    points = np.array([rest[index[owner]] + np.asarray(offset) for owner, offset in ATTACHED_POINTS.values()])
    owners = {name: owner for name, (owner, _) in ATTACHED_POINTS.items()}
    return points, owners, tuple(index[o] for o in owners.values())


# --------------------------------------------------------------------------- #
# Motions
# --------------------------------------------------------------------------- #
def _min_jerk(u: np.ndarray) -> np.ndarray:
    """The minimum-jerk ramp 0 -> 1 over u in [0, 1] (clipped outside)."""
    u = np.clip(u, 0.0, 1.0)
    return 10 * u**3 - 15 * u**4 + 6 * u**5


def _keyframes(t: np.ndarray, keys: list[tuple[float, float]], duration_s: float) -> np.ndarray:
    """A smooth profile through ``keys`` (fraction of the moving time, value),
    minimum-jerk between consecutive keys, zero during the rest lead and tail.

    Each segment has zero velocity and acceleration at its keys, so the
    profile is smooth (C2) everywhere.
    """
    moving = duration_s - REST_LEAD_S - REST_TAIL_S
    times = REST_LEAD_S + moving * np.array([k[0] for k in keys])
    values = np.array([k[1] for k in keys])
    seg = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(keys) - 2)
    u = (t - times[seg]) / (times[seg + 1] - times[seg])
    return values[seg] + (values[seg + 1] - values[seg]) * _min_jerk(u)


def _bell(t: np.ndarray, duration_s: float) -> np.ndarray:
    """Rest -> 1 -> hold -> rest."""
    return _keyframes(t, [(0.0, 0.0), (0.33, 1.0), (0.55, 1.0), (0.88, 0.0), (1.0, 0.0)], duration_s)


def _swing(t: np.ndarray, duration_s: float) -> np.ndarray:
    """Rest -> +1 -> hold -> -1 -> hold -> rest (one side, then the other)."""
    return _keyframes(t, [(0.0, 0.0), (0.2, 1.0), (0.3, 1.0), (0.6, -1.0), (0.7, -1.0), (0.92, 0.0), (1.0, 0.0)],
                      duration_s)


#: A motion: (time s, duration s, a draw of fresh per-joint shares in 0.6..1,
#: joint rank 0 (bottom) .. 1 (top))
#: -> per axis, degrees, shape (n_frames, n_joints). Axes not returned stay 0.
_Share = Callable[[], np.ndarray]
_Motion = Callable[[np.ndarray, float, _Share, np.ndarray], dict[str, np.ndarray]]


def _bow(t: np.ndarray, dur: float, share: _Share, w: np.ndarray) -> dict[str, np.ndarray]:
    return {"flexion": _bell(t, dur)[:, None] * 14.5 * share()}


def _back_stretch(t: np.ndarray, dur: float, share: _Share, w: np.ndarray) -> dict[str, np.ndarray]:
    return {"flexion": _bell(t, dur)[:, None] * -1.8 * share()}


def _arm_raise(t: np.ndarray, dur: float, share: _Share, w: np.ndarray) -> dict[str, np.ndarray]:
    # Raising the arms extends the spine slightly, the upper back most.
    return {"flexion": _bell(t, dur)[:, None] * -1.8 * (0.3 + 0.7 * w) * share()}


def _typing(t: np.ndarray, dur: float, share: _Share, w: np.ndarray) -> dict[str, np.ndarray]:
    bell = _bell(t, dur)[:, None]

    def wobble(hz: float) -> np.ndarray:
        return np.sin(2 * np.pi * hz * t)[:, None]

    return {"flexion": bell * (4.0 * share() + 1.2 * wobble(1.5) * share()),
            "lateral": bell * 0.8 * wobble(0.9) * share(),
            "twist": bell * 1.2 * wobble(0.6) * share()}


def _side_bend(t: np.ndarray, dur: float, share: _Share, w: np.ndarray) -> dict[str, np.ndarray]:
    swing = _swing(t, dur)[:, None]
    # Lateral bending couples with a little axial rotation in the real spine.
    return {"lateral": swing * 8.0 * share(), "twist": swing * 2.0 * share()}


def _look_behind(t: np.ndarray, dur: float, share: _Share, w: np.ndarray) -> dict[str, np.ndarray]:
    swing = _swing(t, dur)[:, None]
    # Positive twist turns to the left (over the left shoulder); the trunk
    # leans a little toward the side it turns to (left = negative lateral).
    return {"twist": swing * 13.0 * share(), "lateral": swing * -3.0 * share(),
            "flexion": swing**2 * 1.5 * share()}  # squared, not abs: stays smooth through 0


def _reach_across(t: np.ndarray, dur: float, share: _Share, w: np.ndarray) -> dict[str, np.ndarray]:
    bell = _bell(t, dur)[:, None]
    # Reaching forward to the left: lean forward, turn left, bend left; the
    # twist lags the lean a little so the axes are not exactly proportional.
    late = _keyframes(t, [(0.0, 0.0), (0.1, 0.0), (0.4, 1.0), (0.55, 1.0), (0.85, 0.0), (1.0, 0.0)], dur)[:, None]
    return {"flexion": bell * 9.0 * share(), "twist": late * 9.0 * share(), "lateral": bell * -5.0 * share()}


_MOTIONS: dict[str, _Motion] = {
    "bow": _bow, "back_stretch": _back_stretch, "arm_raise": _arm_raise, "typing": _typing,
    "side_bend": _side_bend, "look_behind": _look_behind, "reach_across": _reach_across}


def motion_angles(structure: SpatialStructure, motion: str, rate_hz: float, duration_s: float,
                  rng: np.random.Generator) -> np.ndarray:
    """One motion's angles, shape (n_frames, structure.n_angles), radians.

    Each joint moves only the axes it has; every joint gets its own share
    (0.6..1) of each axis' amplitude, drawn from ``rng``. The result is kept
    within :data:`RANGES_DEG` (the amplitudes are chosen so that clipping
    never acts; it is only a guard).
    """
    if motion not in _MOTIONS:
        raise ValueError(f"unknown motion {motion!r} (motions: {', '.join(MOTIONS_3D)})")
    n = structure.n_joints
    t = np.arange(round(duration_s * rate_hz)) / rate_hz
    height = np.linspace(0.0, 1.0, n) if n > 1 else np.ones(1)
    per_axis = _MOTIONS[motion](t, duration_s, lambda: rng.uniform(0.6, 1.0, size=n), height)
    q = np.zeros((len(t), structure.n_angles))
    for k, (joint, axis) in enumerate(zip(structure.angle_joint, structure.angle_axis)):
        if axis in per_axis:
            lo, hi = RANGES_DEG[axis]
            q[:, k] = np.deg2rad(np.clip(per_axis[axis][:, joint], lo, hi))
    return q


# --------------------------------------------------------------------------- #
# The planted chain
# --------------------------------------------------------------------------- #
def planted_chain3d(n_markers: int = 9, sites: tuple[int, ...] = (0, 3, 6),
                    axes: tuple[tuple[str, ...], ...] = (("flexion", "lateral"), ("flexion", "lateral", "twist"),
                                                         ("flexion", "twist")),
                    *, attach: bool = False, depth_m: float = 0.03, noise_m: float = 0.001,
                    rate_hz: float = 120.0, seconds_per_motion: float = 6.0, seed: int = 0,
                    motions: tuple[str, ...] = MOTIONS_3D) -> Planted3D:
    """Make 3D data from a known spatial chain.

    Parameters
    ----------
    n_markers : int
        Spine markers M (midline, bottom to top, 55 mm apart).
    sites : tuple[int, ...]
        Joint sites (0..M-2): joint a's upper link starts at marker
        ``sites[a] + 1`` (``Structure.at_sites``).
    axes : tuple[tuple[str, ...], ...]
        Per joint, its axes (any order; stored canonically).
    attach : bool
        Add the off-midline points LPSI, RPSI (on the base) and LSHO, RSHO
        (on the top link).
    depth_m : float
        Joint centres' depth in front of the marker line, metres.
    noise_m : float
        Gaussian noise per coordinate, metres.
    rate_hz, seconds_per_motion : float
        Sampling rate (Hz) and length of each motion (s, at least 3).
    seed : int
        Seeds the per-joint amplitude shares and the noise.
    motions : tuple[str, ...]
        Which of :data:`MOTIONS_3D`, in this order.
    """
    if seconds_per_motion < 3.0:
        raise ValueError(f"seconds_per_motion={seconds_per_motion}: need at least 3 s "
                         f"({REST_LEAD_S} s rest, the motion, {REST_TAIL_S} s rest)")
    rng = np.random.default_rng(seed)
    rest = rest_posture3d(n_markers)
    planar = Structure.at_sites(tuple(sites), n_markers)
    names, attached, owners, shape = marker_names(n_markers), {}, (), rest
    if attach:
        extra, attached, owners = _attached_shape(rest)
        names, shape = names + tuple(attached), np.concatenate([rest, extra])
    structure = SpatialStructure(planar, tuple(normalise_axes(a) for a in axes), owners)
    chain = SpatialChain(structure, joint_centres(rest, planar.sites, depth_m), shape)
    parts = [motion_angles(structure, m, rate_hz, seconds_per_motion, rng) for m in motions]
    q = np.concatenate(parts)
    trial_of_frame = np.concatenate([np.full(len(p), k) for k, p in enumerate(parts)])
    clean = forward(chain, q)
    xyz = clean + rng.normal(0.0, noise_m, size=clean.shape)
    return Planted3D(chain, q, xyz, clean, trial_of_frame, tuple(motions), float(rate_hz), float(noise_m),
                     tuple(names), dict(attached))


# --------------------------------------------------------------------------- #
# Lab frames and files
# --------------------------------------------------------------------------- #
def lab_transform(lab: str = "z-up") -> tuple[np.ndarray, np.ndarray]:
    """The lab frame: ``(R, offset)`` with ``p_lab = R @ p_body + offset``.

    R's columns are the body's forward, up and right in the lab.
    ``"z-up"``: up = lab z, the subject faces :data:`Z_UP_YAW_DEG` from lab +x
    about z. ``"y-up"``: up = lab y, the subject faces lab -z (right = lab
    +x). ``offset`` (m) puts the bottom marker at :data:`LAB_HORIZONTAL_M` on
    the two horizontal lab axes and :data:`LAB_UP_M` up.
    """
    if lab == "z-up":
        yaw = np.deg2rad(Z_UP_YAW_DEG)
        fwd, up = np.array([np.cos(yaw), np.sin(yaw), 0.0]), np.array([0.0, 0.0, 1.0])
        offset = np.array([*LAB_HORIZONTAL_M, LAB_UP_M])
    elif lab == "y-up":
        fwd, up = np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0])
        offset = np.array([LAB_HORIZONTAL_M[0], LAB_UP_M, LAB_HORIZONTAL_M[1]])
    else:
        raise ValueError(f"lab={lab!r}: expected one of {', '.join(LAB_FRAMES)}")
    # Body (forward, up, right) is right-handed: right = forward x up.
    return np.column_stack([fwd, up, np.cross(fwd, up)]), offset


def to_lab(xyz: np.ndarray, lab: str = "z-up") -> np.ndarray:
    """Body-coordinate points (..., 3), m, in the lab frame of :func:`lab_transform`, m."""
    rot, offset = lab_transform(lab)
    return np.asarray(xyz) @ rot.T + offset


def lab_trials(data: Planted3D, lab: str = "z-up") -> list[Trial]:
    """The noisy data as lab-frame trials (metres), one per motion, named by the motion."""
    xyz = to_lab(data.xyz, lab)
    up_axis = "+z" if lab == "z-up" else "+y"
    return [Trial(name=motion, labels=data.names, positions=xyz[data.trial_of_frame == k].copy(),
                  rate_hz=data.rate_hz, file_units="m", up_axis=up_axis)
            for k, motion in enumerate(data.motions)]


def write_trc_files(data: Planted3D, folder: Path, lab: str = "z-up") -> list[Path]:
    """Write one TRC file per motion, ``<folder>/<motion>.trc``, in mm, lab
    coordinates (see :func:`lab_transform`), time from 0; returns the paths."""
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for trial in lab_trials(data, lab):
        path = out / f"{trial.name}.trc"
        write_trc(path, trial, units="mm")
        paths.append(path)
    return paths


def truth_record(data: Planted3D) -> dict:
    """The planted truth as plain JSON-able data (lengths in mm, angles in degrees).

    Keys: ``names``, ``n_markers``, ``sites``, ``starts``, ``axes`` (per
    joint), ``centres_mm`` (per joint: forward, up, lateral), ``rest_mm``
    (per point, same order), ``attached`` (name -> owner), ``owners`` (owner
    marker index per attached point), ``noise_mm``, ``rate_hz``,
    ``motions``, ``frames_per_motion``, ``ranges_deg`` (per axis) and
    ``angles`` (per angle: joint, axis, min_deg, max_deg over the data).
    """
    s = data.chain.structure
    q_deg = np.rad2deg(data.q)
    return {
        "names": list(data.names),
        "n_markers": s.n_markers,
        "sites": [int(k) for k in s.structure.sites],
        "starts": [int(k) for k in s.structure.starts],
        "axes": [list(a) for a in s.axes],
        "centres_mm": (data.chain.centres * 1000.0).tolist(),
        "rest_mm": (data.chain.shape * 1000.0).tolist(),
        "attached": dict(data.attached),
        "owners": [int(k) for k in s.owners],
        "noise_mm": data.noise_m * 1000.0,
        "rate_hz": data.rate_hz,
        "motions": list(data.motions),
        "frames_per_motion": [int(np.sum(data.trial_of_frame == k)) for k in range(len(data.motions))],
        "ranges_deg": {a: list(RANGES_DEG[a]) for a in AXES},
        "angles": [{"joint": int(j), "axis": a, "min_deg": float(q_deg[:, k].min()),
                    "max_deg": float(q_deg[:, k].max())}
                   for k, (j, a) in enumerate(zip(s.angle_joint, s.angle_axis))],
    }
