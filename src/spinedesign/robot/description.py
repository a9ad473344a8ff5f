"""The designed robot as the exports see it, read back from ``design.json``.

``spinedesign optimize`` writes ``design.json``; every manufacturing output
(spec sheet, BOM, URDF, MJCF, OpenSim model, trajectories) is made from the
:class:`Robot` read from it, so an export from a saved design and the
outputs of the run that made it are the same files.

The robot's frame is the study's sagittal frame moved to the base marker's
rest position: x forward, y up, metres. Angles are radians, flexion positive,
zero at the rest posture.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from spinedesign.kinematics.chain import Chain, Structure, forward, joint_positions
from spinedesign.errors import DataError
from spinedesign.files.reading import read_bounded
from spinedesign.files.names import check_file_names, check_model_names, unshowable
from spinedesign.recordings.readers import RATE_RANGE_HZ
from spinedesign.study.problem import MAX_JOINTS, HardwareSpec

#: The design.json layout: written by :mod:`spinedesign.outputs.record`, the only one these readers understand.
FORMAT_VERSION = 2

#: Slack for values that design.json rounds (angles to 1e-6 deg, lengths to 0.01 mm).
_ANGLE_TOL_DEG = 1e-4
_LENGTH_TOL_MM = 0.02

#: Order of the Butterworth low-pass applied, forward and backward, before joint speeds are differentiated.
SPEED_FILTER_ORDER = 4

#: A trial with fewer frames than this has no speed estimate: its speeds are 0.
MIN_SPEED_FRAMES = 4


def joint_speed(q: np.ndarray, rate_hz: float, cutoff_hz: float) -> np.ndarray:
    """Joint speeds of ONE trial, rad/s, shape of ``q`` (n_frames, n_joints).

    ``q`` are the trial's fitted angles (rad, frames at ``rate_hz`` Hz). Each
    joint's angles are low-pass filtered with a 4th-order Butterworth filter
    of cut-off ``cutoff_hz`` Hz applied forward and backward (zero lag; the
    combined response is the filter's squared magnitude, -6 dB at the cut-off,
    no correction for the two passes), then differentiated by central
    differences (one-sided at the ends). Never call it on several trials at
    once: the filter would smear one trial's end into the next one's start.

    Why filter: per-frame fitted angles carry the marker noise (1 mm over a
    ~100 mm lever is ~0.6 deg), and differencing at 120 Hz turns it into
    noise of ~50 deg/s RMS, several times the trunk's true speeds. Why 6 Hz
    (the default of ``hardware.speed_cutoff_hz``): voluntary trunk and spine
    motion has nearly all its power below a few hertz (the seated motions
    here, below ~1.5 Hz), and 6 Hz is the cut-off motion analysis commonly
    uses for such kinematics (Winter, Biomechanics and Motor Control of
    Human Movement, uses it for gait marker data), so the motion passes
    nearly unchanged while the noise above 6 Hz, most of the band at
    100-200 Hz capture rates, is removed.

    Rules:

    * fewer than :data:`MIN_SPEED_FRAMES` frames: zeros (no estimate);
    * ``cutoff_hz`` at or above the Nyquist frequency ``rate_hz / 2``: no
      filtering (a low-pass there passes every frequency the samples hold),
      central differences of the angles as they are;
    * padding: each end is extended by a point reflection of the trial
      (``2 a - q``) about ``a``, the end value of a straight line fitted by
      least squares to the first (last) ``ceil(rate / cutoff)`` frames (one
      cut-off period, 20 at 120 Hz and 6 Hz; all frames of a shorter trial),
      so the extension keeps the end's slope but not the noise of its single
      end sample (scipy's plain odd padding reflects about that sample, and
      a trial's first and last speeds then come out ~4 times noisier than
      the rest; with the line, ~1.2 times, at the price of a few deg/s of
      bias where a trial starts or ends accelerating hard); the pad is ``ceil(3 rate / cutoff)`` frames (three cut-off
      periods, 60 at 120 Hz and 6 Hz) whatever the trial's length: a trial
      shorter than that is reflected again and again (numpy's odd
      ``reflect`` padding), so the filter's start-up transient dies out in
      the pad, not in the trial. The filter starts from its steady state at
      the first padded value.

    The speed noise left from white angle noise ``sigma_q`` is at most
    ``sigma_q * 2 pi fc * sqrt(2 fc / (3 rate))`` RMS (an ideal low-pass at
    ``fc``; 3.9 deg/s for 0.57 deg at 6 Hz and 120 Hz, 3.5 deg/s measured,
    against 48 deg/s unfiltered), so a peak speed still reads a few deg/s
    high, relatively more for a joint that hardly moves.
    """
    q = np.asarray(q, float)
    n = len(q)
    if n < MIN_SPEED_FRAMES:
        return np.zeros_like(q)
    if cutoff_hz >= rate_hz / 2:
        return np.gradient(q, 1.0 / rate_hz, axis=0)
    from scipy.signal import butter, sosfiltfilt  # here: importing scipy.signal costs every command 0.5 s

    sos = butter(SPEED_FILTER_ORDER, cutoff_hz, fs=rate_hz, output="sos")
    pad = int(np.ceil(3 * rate_hz / cutoff_hz))
    w = min(n, int(np.ceil(rate_hz / cutoff_hz)))
    t = np.arange(w, dtype=float)

    def anchor(end: np.ndarray) -> np.ndarray:  # w frames from the end inwards -> the fitted line at the end
        return np.polynomial.polynomial.polyfit(t, end, 1)[0]

    wide = [(pad, pad)] + [(0, 0)] * (q.ndim - 1)
    ext = np.pad(q, wide, mode="reflect", reflect_type="odd")  # about q[0] and q[-1], repeated if needed
    ext[:pad] += 2 * (anchor(q[:w]) - q[0])  # ... moved to be about the fitted lines' ends
    ext[pad + n:] += 2 * (anchor(q[::-1][:w]) - q[-1])
    smooth = sosfiltfilt(sos, ext, axis=0, padtype=None)[pad:pad + n]
    return np.gradient(smooth, 1.0 / rate_hz, axis=0)


def speed_method(cutoff_hz: float) -> str:
    """One sentence saying how :func:`joint_speed` estimated the speeds."""
    return (f"Joint speeds: fitted angles of each trial low-pass filtered ({SPEED_FILTER_ORDER}th-order "
            f"Butterworth, forward and backward for zero lag, {cutoff_hz:g} Hz cut-off), then central "
            "differences.")


class _Loose(BaseModel):
    # A hand-edited NaN or Infinity would reach the plots, the filters and the
    # sizing as silently wrong numbers: refused here, as in problem files.
    model_config = ConfigDict(extra="ignore", frozen=True, allow_inf_nan=False)


class _RobotBlock(_Loose):
    centres_mm: list[tuple[float, float]] = Field(min_length=1)
    markers_mm: list[tuple[float, float]] = Field(min_length=2)
    starts: list[int] = Field(min_length=1)


class _MotionBlock(_Loose):
    trial: str
    subject: str
    motion: str | None = None
    rate_hz: float = Field(ge=RATE_RANGE_HZ[0], le=RATE_RANGE_HZ[1])
    n_frames: int = Field(ge=1)
    angles_deg: list[list[float]]


class _ConstraintsBlock(_Loose):
    min_link_mm: float = Field(ge=0)


class _ProblemBlock(_Loose):
    constraints: _ConstraintsBlock


class _DesignFile(_Loose):
    format_version: int
    study: str
    mode: str
    markers: list[str] = Field(min_length=2)
    joints: list[str] = Field(min_length=1, max_length=MAX_JOINTS)
    rms_mm: float = Field(ge=0)
    link_lengths_mm: list[float]
    range_needed_deg: list[tuple[float, float]]
    range_allowed_deg: list[tuple[float, float]]
    origin_mm: tuple[float, float]
    robot: _RobotBlock
    motion: list[_MotionBlock] = Field(min_length=1)
    problem: _ProblemBlock
    hardware: HardwareSpec = HardwareSpec()


@dataclass(frozen=True)
class TrialMotion:
    """The fitted joint angles of one trial: ``q`` (n_frames, n_joints), rad."""

    trial: str
    subject: str
    motion: str | None
    rate_hz: float
    q: np.ndarray

    @property
    def time_s(self) -> np.ndarray:
        return np.arange(len(self.q)) / self.rate_hz


@dataclass(frozen=True)
class Robot:
    """A checked design: geometry in metres, angles in radians.

    ``centres`` are the joint axes and ``markers`` the virtual markers, both
    in the rest posture, relative to the base marker. ``allowed_rad`` and
    ``needed_rad`` are each joint's permitted and fitted ranges. ``record``
    keeps the whole design.json for the spec sheet.
    """

    study: str
    mode: str
    marker_names: tuple[str, ...]
    joint_names: tuple[str, ...]
    structure: Structure
    centres: np.ndarray
    markers: np.ndarray
    origin: np.ndarray
    allowed_rad: np.ndarray
    needed_rad: np.ndarray
    min_link_m: float
    rms_m: float
    motions: tuple[TrialMotion, ...]
    hardware: HardwareSpec
    record: dict

    @property
    def n_joints(self) -> int:
        return self.structure.n_joints

    @cached_property
    def chain(self) -> Chain:
        return Chain(self.structure, self.centres, self.markers)

    @cached_property
    def link_ends(self) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
        """Each link from the base up: (start name, end name, start point,
        end point) in the rest posture, metres. The base runs from the base
        marker to the first joint, the top link from the last joint to the
        top marker."""
        n = self.n_joints
        names = ["base"] + [f"J{a + 1}" for a in range(n)]
        out = []
        for a in range(n + 1):
            start = self.marker_names[0] if a == 0 else names[a]
            end = names[a + 1] if a < n else self.marker_names[-1]
            p0 = np.zeros(2) if a == 0 else self.centres[a - 1]
            p1 = self.centres[a] if a < n else self.markers[-1]
            out.append((start, end, p0, p1))
        return out

    @property
    def link_lengths_m(self) -> np.ndarray:
        """Lengths of every link, base and top included, (n_joints + 1,), m."""
        return np.array([float(np.linalg.norm(p1 - p0)) for _, _, p0, p1 in self.link_ends])

    def all_q(self) -> np.ndarray:
        """Every fitted frame of every trial, (n_frames, n_joints), rad."""
        return np.concatenate([m.q for m in self.motions], axis=0)

    def marker_positions(self, q: np.ndarray) -> np.ndarray:
        """Virtual markers for angles ``q`` (T, n): (T, M, 2), m."""
        return forward(self.chain, q)

    def joint_positions(self, q: np.ndarray) -> np.ndarray:
        """Joint axes for angles ``q`` (T, n): (T, n, 2), m."""
        return joint_positions(self.chain, q)


#: Largest design.json read, bytes (256 MiB): its angles take about 22 bytes
#: per joint and frame, so this holds some two million frames of a six-joint spine.
MAX_DESIGN_BYTES = 256 * 1024 ** 2


def read_design_json(path: str | Path) -> object:
    """A design.json's content, not yet checked; DataError naming the file
    if it is no regular file, too large or not JSON."""
    p = Path(path)
    data = read_bounded(p, "design file", MAX_DESIGN_BYTES)  # a regular file, never a FIFO
    try:
        raw = json.loads(data.decode("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise DataError(f"{p}: not valid JSON ({exc})") from None
    lone = _lone_surrogate(data)
    if lone is not None:  # JSON may escape one; no file or terminal can take it
        raise DataError(f"{p}: the text {lone} is half of a UTF-16 pair (a lone surrogate), no character")
    return raw


#: A UTF-16 surrogate escaped in JSON text, with the low half that may follow a high one.
_SURROGATE = re.compile(rb"\\u[dD][89a-fA-F][0-9a-fA-F]{2}(\\u[dD][c-fC-F][0-9a-fA-F]{2})?")


def _lone_surrogate(data: bytes) -> str | None:
    """The first escape in JSON text ``data`` that leaves a lone surrogate
    (a high half without its low half, or a low half alone), or None."""
    for match in _SURROGATE.finditer(data):
        high = match[0][3:4].lower() in b"89ab"
        if not (high and match[1]):
            return match[0][:6].decode("ascii")
    return None


def check_design_names(study: str, markers: Sequence[str], motions: Sequence, where: str) -> None:
    """DataError if a hand edit put a name in design.json that could not be
    shown: the study, a marker, or a motion's trial, subject or motion name
    with a control character, a bidirectional override or a lone surrogate."""
    named = [("study", study), *[("marker", m) for m in markers]]
    for m in motions:
        named += [("trial", m.trial), ("subject", m.subject)] + ([("motion", m.motion)] if m.motion else [])
    for what, name in named:
        fault = unshowable(name, what)
        if fault is not None:
            raise DataError(f"{where}: {fault}")


def load_design(path: str | Path) -> Robot:
    """Read and check a design.json. Raises DataError with one line naming
    the file and what is wrong (an older layout, a hand edit that broke it)."""
    return design_from_dict(read_design_json(path), where=str(path))


def design_from_dict(raw: dict, where: str = "design") -> Robot:
    """Check a design dict (as written to design.json) and build the robot."""
    if not isinstance(raw, dict):
        raise DataError(f"{where}: expected a JSON object")
    if raw.get("dimensions") == 3:
        raise DataError(f"{where}: a 3D design (search.axes); animate, study and the impression workflow "
                        "take planar designs only (export takes both)")
    version = raw.get("format_version")
    if version != FORMAT_VERSION:
        said = "no format_version" if version is None else f"format_version {version!r}"
        raise DataError(f"{where}: {said}, this spinedesign reads format_version {FORMAT_VERSION} "
                        "(made by an older version?); rerun spinedesign optimize")
    try:
        d = _DesignFile.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = ".".join(str(x) for x in err["loc"]) or "(top level)"
        raise DataError(f"{where}: {key}: {err['msg']}") from None
    check_design_names(d.study, d.markers, d.motion, where)
    robot = _build(d, raw, where)
    _check(robot, d, where)
    # a hand edit may bring back names the study would have refused
    check_file_names([m.trial for m in robot.motions], "trials", DataError, where)
    check_model_names(robot.marker_names, "markers", DataError, where)
    return robot


def _build(d: _DesignFile, raw: dict, where: str) -> Robot:
    names = tuple(d.markers)
    centres = np.asarray(d.robot.centres_mm, float) / 1000
    markers = np.asarray(d.robot.markers_mm, float) / 1000
    for m in d.motion:
        if len(m.angles_deg) != m.n_frames:
            raise DataError(f"{where}: motion {m.trial!r}: {len(m.angles_deg)} rows of angles_deg for "
                            f"n_frames {m.n_frames}")
        if len({len(row) for row in m.angles_deg}) > 1:
            raise DataError(f"{where}: motion {m.trial!r}: angles_deg rows differ in length")
    motions = tuple(TrialMotion(m.trial, m.subject, m.motion, m.rate_hz,
                                np.deg2rad(np.asarray(m.angles_deg, float).reshape(len(m.angles_deg), -1)))
                    for m in d.motion)
    try:
        structure = Structure(len(names), tuple(d.robot.starts))
    except ValueError as exc:
        raise DataError(f"{where}: robot.starts: {exc}") from None
    return Robot(
        study=d.study, mode=d.mode, marker_names=names, joint_names=tuple(d.joints), structure=structure,
        centres=centres, markers=markers, origin=np.asarray(d.origin_mm, float) / 1000,
        allowed_rad=np.deg2rad(np.asarray(d.range_allowed_deg, float)),
        needed_rad=np.deg2rad(np.asarray(d.range_needed_deg, float)),
        min_link_m=d.problem.constraints.min_link_mm / 1000, rms_m=d.rms_mm / 1000, motions=motions,
        hardware=d.hardware, record=raw)


def _check(r: Robot, d: _DesignFile, where: str) -> None:
    """Every field agrees with every other: counts, names, lengths, ranges."""
    n, m = r.n_joints, len(r.marker_names)

    def bad(text: str) -> DataError:
        return DataError(f"{where}: {text}")

    if r.markers.shape != (m, 2):
        raise bad(f"robot.markers_mm has {len(r.markers)} points for {m} markers")
    for key, count in (("joints", len(r.joint_names)), ("robot.centres_mm", len(r.centres)),
                       ("range_allowed_deg", len(r.allowed_rad)), ("range_needed_deg", len(r.needed_rad))):
        if count != n:
            raise bad(f"{key} has {count} entries for {n} joints (robot.starts)")
    for a, g in enumerate(r.structure.starts):
        if r.joint_names[a] != r.marker_names[g - 1]:
            raise bad(f"joints[{a}] is {r.joint_names[a]!r} but robot.starts puts joint {a + 1} above "
                      f"marker {r.marker_names[g - 1]!r}")
    if not (np.isfinite(r.centres).all() and np.isfinite(r.markers).all()):
        raise bad("robot geometry has non-finite values")
    lengths_mm = r.link_lengths_m[1:-1] * 1000
    if len(d.link_lengths_mm) != len(lengths_mm):
        raise bad(f"link_lengths_mm has {len(d.link_lengths_mm)} entries for {len(lengths_mm)} links")
    for k, (stated, actual) in enumerate(zip(d.link_lengths_mm, lengths_mm)):
        if abs(stated - actual) > _LENGTH_TOL_MM:
            raise bad(f"link_lengths_mm[{k}] = {stated} mm but the joint centres are {actual:.2f} mm apart")
        if actual < r.min_link_m * 1000 - _LENGTH_TOL_MM:
            raise bad(f"link J{k + 1}-J{k + 2} is {actual:.2f} mm, shorter than the minimum "
                      f"{r.min_link_m * 1000:g} mm")
    lo, hi = np.rad2deg(r.allowed_rad).T
    for a in range(n):
        if not lo[a] < hi[a]:
            raise bad(f"range_allowed_deg[{a}] is empty: {lo[a]:g}..{hi[a]:g}")
    tol = _ANGLE_TOL_DEG
    for mo in r.motions:
        if mo.q.shape != (len(mo.q), n) or len(mo.q) == 0:
            raise bad(f"motion {mo.trial!r}: angles_deg rows must have {n} angles each")
        if not np.isfinite(mo.q).all():
            raise bad(f"motion {mo.trial!r}: angles are not all finite")
        deg = np.rad2deg(mo.q)
        for a in range(n):
            if deg[:, a].min() < lo[a] - tol or deg[:, a].max() > hi[a] + tol:
                raise bad(f"motion {mo.trial!r}, joint {r.joint_names[a]}: angles "
                          f"{deg[:, a].min():.3f}..{deg[:, a].max():.3f} deg leave the allowed "
                          f"{lo[a]:g}..{hi[a]:g} deg")
    if len({mo.trial for mo in r.motions}) != len(r.motions):
        raise bad("motion: trial names repeat")
