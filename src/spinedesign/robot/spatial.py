"""The designed 3D robot as the exports see it, read back from ``design.json``.

The 3D counterpart of :mod:`.description`: a design.json marked
``"dimensions": 3`` is checked and read into a :class:`SpatialRobot`, from
which every 3D manufacturing output is made
(:mod:`spinedesign.outputs.spatial_outputs`), so an export from a saved
design and the outputs of the run that made it are the same files.

The robot's frame is the study's body frame moved to the base marker's rest
position: x forward, y up, z to the subject's right, metres
(:mod:`spinedesign.kinematics.spatial`). Angles are radians, zero at the rest
posture, one per axis of every joint in the structure's angle order
(``structure.angle_joint`` / ``structure.angle_axis``: per joint, flexion,
lateral, twist). design.json holds mm and degrees.

Reading refuses, with one line naming the file and the key, a file whose
fields disagree: counts, names, axes, ranges, link lengths against the
joint centres, the minimum link, angles outside their allowed ranges,
non-finite values.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, ValidationError

from spinedesign.errors import DataError
from spinedesign.files.names import check_file_names, check_model_names
from spinedesign.kinematics.chain import Structure
from spinedesign.kinematics.spatial import AXES, SpatialChain, SpatialStructure, forward, joint_positions
from spinedesign.robot.description import (_ANGLE_TOL_DEG, _LENGTH_TOL_MM, FORMAT_VERSION, TrialMotion, _Loose,
                                           _MotionBlock, _ProblemBlock, check_design_names, read_design_json)
from spinedesign.robot.sizing import Catalog, load_catalog
from spinedesign.robot.spatial_sizing import SpatialSizing, size_spatial
from spinedesign.study.problem import MAX_JOINTS, HardwareSpec

#: The value of design.json's ``dimensions`` key that this reader reads.
DIMENSIONS = 3

_Point3 = tuple[float, float, float]
_Ranges = list[dict[str, tuple[float, float]]]


class _AttachedPoint(_Loose):
    name: str
    owner: str


class _SpatialRobotBlock(_Loose):
    centres_mm: list[_Point3] = Field(min_length=1)
    markers_mm: list[_Point3] = Field(min_length=2)
    starts: list[int] = Field(min_length=1)
    axes: list[list[str]] = Field(min_length=1)
    owners: list[int] = Field(default_factory=list)
    point_names: list[str] = Field(min_length=2)


class _SpatialDesignFile(_Loose):
    format_version: int
    dimensions: Literal[3]
    study: str
    mode: str
    markers: list[str] = Field(min_length=2)
    attached: list[_AttachedPoint] = Field(default_factory=list)
    joints: list[str] = Field(min_length=1, max_length=MAX_JOINTS)
    n_joints: int = Field(ge=1, le=MAX_JOINTS)
    axes: list[list[str]] = Field(min_length=1)
    angle_names: list[str] = Field(min_length=1)
    rms_mm: float = Field(ge=0)
    centres_mm: list[_Point3] = Field(min_length=1)
    link_lengths_mm: list[float]
    range_needed_deg: _Ranges
    range_allowed_deg: _Ranges
    origin_mm: _Point3
    robot: _SpatialRobotBlock
    motion: list[_MotionBlock] = Field(min_length=1)
    problem: _ProblemBlock
    hardware: HardwareSpec = HardwareSpec()


@dataclass(frozen=True)
class SpatialRobot:
    """A checked 3D design: geometry in metres, angles in radians.

    ``chain`` holds the joint centres (n_joints, 3) and every point in the
    rest posture (spine markers bottom to top, then the attached points),
    relative to the base marker; ``origin`` (3,), m, is where that is in the
    study's body frame. ``joint_names`` are "J1", "J2", ...; ``site_names``
    the marker each joint sits above (design.json's ``joints``).
    ``allowed_rad`` and ``needed_rad`` (n_angles, 2) are each angle's
    permitted and fitted ranges, in the structure's angle order.
    ``record`` keeps the whole design.json for the spec sheet.
    """

    study: str
    mode: str
    marker_names: tuple[str, ...]
    point_names: tuple[str, ...]
    joint_names: tuple[str, ...]
    site_names: tuple[str, ...]
    chain: SpatialChain
    origin: np.ndarray
    allowed_rad: np.ndarray
    needed_rad: np.ndarray
    min_link_m: float
    rms_m: float
    motions: tuple[TrialMotion, ...]
    hardware: HardwareSpec
    record: dict

    @property
    def structure(self) -> SpatialStructure:
        return self.chain.structure

    @property
    def n_joints(self) -> int:
        return self.chain.n_joints

    @property
    def n_angles(self) -> int:
        return self.chain.structure.n_angles

    @property
    def centres(self) -> np.ndarray:
        """Joint centres at rest, (n_joints, 3), m."""
        return self.chain.centres

    @property
    def markers(self) -> np.ndarray:
        """The spine markers at rest, (M, 3), m (without the attached points)."""
        return self.chain.shape[:self.chain.structure.n_markers]

    @cached_property
    def angle_names(self) -> tuple[str, ...]:
        """One per angle, ``<joint>_<axis>`` (e.g. ``J1_flexion``), in angle order."""
        s = self.chain.structure
        return tuple(f"{self.joint_names[a]}_{axis}" for a, axis in zip(s.angle_joint, s.angle_axis))

    @cached_property
    def link_ends(self) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
        """Each link from the base up: (start name, end name, start point,
        end point) in the rest posture, m. The base runs from the base
        marker to J1, the top link from the last joint to the top marker."""
        n, markers = self.n_joints, self.markers
        names = [self.marker_names[0], *self.joint_names, self.marker_names[-1]]
        points = [markers[0], *self.centres, markers[-1]]
        return [(names[a], names[a + 1], np.asarray(points[a], float), np.asarray(points[a + 1], float))
                for a in range(n + 1)]

    @property
    def link_lengths_m(self) -> np.ndarray:
        """Lengths of every link, base and top included, (n_joints + 1,), m."""
        return np.array([float(np.linalg.norm(p1 - p0)) for _, _, p0, p1 in self.link_ends])

    def all_q(self) -> np.ndarray:
        """Every fitted frame of every trial, (n_frames, n_angles), rad."""
        return np.concatenate([m.q for m in self.motions], axis=0)

    def marker_positions(self, q: np.ndarray) -> np.ndarray:
        """Every point (spine markers, then attached) for angles q (T, n_angles), rad: (T, P, 3), m."""
        return forward(self.chain, q)

    def joint_positions(self, q: np.ndarray) -> np.ndarray:
        """Joint centres for angles q (T, n_angles), rad: (T, n_joints, 3), m."""
        return joint_positions(self.chain, q)


# --------------------------------------------------------------------------- #
# Reading
# --------------------------------------------------------------------------- #
def is_spatial_design(raw: object) -> bool:
    """Whether a design dict (design.json's content) is a 3D design."""
    return isinstance(raw, dict) and raw.get("dimensions") == DIMENSIONS


def load_spatial_design(path: str | Path) -> SpatialRobot:
    """Read and check a 3D design.json. Raises DataError with one line naming
    the file and what is wrong."""
    return spatial_robot_from_dict(read_design_json(path), where=str(path))


def spatial_robot_from_dict(raw: dict, where: str = "design") -> SpatialRobot:
    """Check a 3D design dict (as written to design.json) and build the robot."""
    if not isinstance(raw, dict):
        raise DataError(f"{where}: expected a JSON object")
    version = raw.get("format_version")
    if version != FORMAT_VERSION:
        said = "no format_version" if version is None else f"format_version {version!r}"
        raise DataError(f"{where}: {said}, this spinedesign reads format_version {FORMAT_VERSION} "
                        "(made by an older version?); rerun spinedesign optimize")
    if raw.get("dimensions") != DIMENSIONS:
        raise DataError(f"{where}: dimensions: {raw.get('dimensions')!r}, this reader reads 3D designs "
                        f"(dimensions {DIMENSIONS}); a planar design is read as a planar robot")
    try:
        d = _SpatialDesignFile.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = ".".join(str(x) for x in err["loc"]) or "(top level)"
        raise DataError(f"{where}: {key}: {err['msg']}") from None
    check_design_names(d.study, [*d.markers, *(p.name for p in d.attached)], d.motion, where)

    def bad(text: str) -> DataError:
        return DataError(f"{where}: {text}")

    structure = _structure(d, bad)
    robot = _build(d, structure, raw)
    _check(robot, d, bad)
    # a hand edit may bring back names the study would have refused
    check_file_names([m.trial for m in robot.motions], "trials", DataError, where)
    check_model_names(robot.point_names, "markers", DataError, where)
    return robot


def _structure(d: _SpatialDesignFile, bad) -> SpatialStructure:
    """The chain's structure from the checked counts, axes and owners (each
    disagreement is refused before the structure could raise)."""
    m, n = len(d.markers), len(d.robot.starts)
    try:
        planar = Structure(m, tuple(d.robot.starts))
    except ValueError as exc:
        raise bad(f"robot.starts: {exc}") from None
    for key, count in (("n_joints", d.n_joints), ("joints", len(d.joints)), ("axes", len(d.axes)),
                       ("centres_mm", len(d.centres_mm)), ("robot.centres_mm", len(d.robot.centres_mm)),
                       ("robot.axes", len(d.robot.axes)), ("range_allowed_deg", len(d.range_allowed_deg)),
                       ("range_needed_deg", len(d.range_needed_deg))):
        if count != n:
            raise bad(f"{key} has {count} entries for {n} joints (robot.starts)")
    for a, axes in enumerate(d.axes):
        _check_axes(f"axes[{a}]", axes, bad)
        if list(d.robot.axes[a]) != list(axes):
            raise bad(f"robot.axes[{a}] is {d.robot.axes[a]} but axes[{a}] is {axes}")
    return SpatialStructure(planar, tuple(tuple(a) for a in d.axes), _owners(d, bad))


def _check_axes(key: str, axes: Sequence[str], bad) -> None:
    """A joint's axes: a non-empty subset of :data:`AXES`, in that order, each once."""
    unknown = [a for a in axes if a not in AXES]
    if unknown:
        raise bad(f"{key}: unknown axis {unknown[0]!r} (axes: {', '.join(AXES)})")
    if not axes or tuple(a for a in AXES if a in axes) != tuple(axes):
        raise bad(f"{key}: {list(axes)} must be a non-empty subset of {', '.join(AXES)}, in that order, "
                  "each once")


def _owners(d: _SpatialDesignFile, bad) -> tuple[int, ...]:
    """The spine marker index carrying each attached point, agreeing between ``attached`` and ``robot``."""
    index = {name: k for k, name in enumerate(d.markers)}
    owners = []
    for i, point in enumerate(d.attached):
        if point.owner not in index:
            raise bad(f"attached[{i}].owner {point.owner!r} is not a spine marker (markers)")
        owners.append(index[point.owner])
    if list(d.robot.owners) != owners:
        raise bad(f"robot.owners is {d.robot.owners} but attached names the owners {owners}")
    names = list(d.markers) + [p.name for p in d.attached]
    if list(d.robot.point_names) != names:
        raise bad("robot.point_names must be markers then attached names, in order")
    if len(d.robot.markers_mm) != len(names):
        raise bad(f"robot.markers_mm has {len(d.robot.markers_mm)} points for {len(names)} points "
                  "(markers and attached)")
    return tuple(owners)


def _per_angle(ranges: _Ranges, axes: tuple[tuple[str, ...], ...]) -> np.ndarray:
    """Per-joint ``{axis: [lo, hi]}`` ranges (deg) as (n_angles, 2) rad in angle order
    (a missing axis is NaN; the checks name it)."""
    return np.deg2rad(np.array([ranges[a].get(axis, (np.nan, np.nan)) for a, ax in enumerate(axes)
                                for axis in ax], float))


def _build(d: _SpatialDesignFile, structure: SpatialStructure, raw: dict) -> SpatialRobot:
    centres = np.asarray(d.robot.centres_mm, float) / 1000
    shape = np.asarray(d.robot.markers_mm, float) / 1000
    motions = tuple(TrialMotion(m.trial, m.subject, m.motion, m.rate_hz, _angles(m)) for m in d.motion)
    return SpatialRobot(
        study=d.study, mode=d.mode, marker_names=tuple(d.markers), point_names=tuple(d.robot.point_names),
        joint_names=tuple(f"J{a + 1}" for a in range(structure.n_joints)), site_names=tuple(d.joints),
        chain=SpatialChain(structure, centres, shape), origin=np.asarray(d.origin_mm, float) / 1000,
        allowed_rad=_per_angle(d.range_allowed_deg, structure.axes),
        needed_rad=_per_angle(d.range_needed_deg, structure.axes),
        min_link_m=d.problem.constraints.min_link_mm / 1000, rms_m=d.rms_mm / 1000, motions=motions,
        hardware=d.hardware, record=raw)


def _angles(m: _MotionBlock) -> np.ndarray:
    """A trial's angles (n_frames, width of its rows), rad; ragged rows are left to the checks as NaN."""
    width = max((len(row) for row in m.angles_deg), default=0)
    out = np.full((len(m.angles_deg), width), np.nan)
    for t, row in enumerate(m.angles_deg):
        out[t, :len(row)] = row
    return np.deg2rad(out)


def _check(r: SpatialRobot, d: _SpatialDesignFile, bad) -> None:
    """Every field agrees with every other: names, ranges, geometry, lengths, motions."""
    _check_names(r, d, bad)
    _check_ranges(r, d, bad)
    _check_geometry(r, d, bad)
    _check_links(r, d, bad)
    _check_motions(r, d, bad)


def _check_names(r: SpatialRobot, d: _SpatialDesignFile, bad) -> None:
    for a, g in enumerate(r.structure.structure.starts):
        if r.site_names[a] != r.marker_names[g - 1]:
            raise bad(f"joints[{a}] is {r.site_names[a]!r} but robot.starts puts joint {a + 1} above "
                      f"marker {r.marker_names[g - 1]!r}")
    given, made = list(d.angle_names), list(r.angle_names)
    if len(given) != len(made):
        raise bad(f"angle_names has {len(given)} entries for {len(made)} angles (the joints' axes)")
    for k, (a, b) in enumerate(zip(given, made)):
        if a != b:
            raise bad(f"angle_names[{k}] is {a!r} but the joints' axes make angle {k + 1} {b!r}")


def _check_ranges(r: SpatialRobot, d: _SpatialDesignFile, bad) -> None:
    for key, ranges in (("range_allowed_deg", d.range_allowed_deg), ("range_needed_deg", d.range_needed_deg)):
        for a, (given, axes) in enumerate(zip(ranges, r.structure.axes)):
            if sorted(given) != sorted(axes):
                raise bad(f"{key}[{a}] has the axes {sorted(given)} but joint {r.joint_names[a]} has {list(axes)}")
    for key, rad in (("range_allowed_deg", r.allowed_rad), ("range_needed_deg", r.needed_rad)):
        if not np.isfinite(rad).all():
            raise bad(f"{key} has non-finite values")
    lo, hi = np.rad2deg(r.allowed_rad).T
    s = r.structure
    for k in range(r.n_angles):
        if not lo[k] < hi[k]:
            raise bad(f"range_allowed_deg[{s.angle_joint[k]}].{s.angle_axis[k]} is empty: {lo[k]:g}..{hi[k]:g}")


def _check_geometry(r: SpatialRobot, d: _SpatialDesignFile, bad) -> None:
    for key, value in (("robot.centres_mm", r.centres), ("robot.markers_mm", r.chain.shape),
                       ("origin_mm", r.origin), ("centres_mm", np.asarray(d.centres_mm, float))):
        if not np.isfinite(value).all():
            raise bad(f"{key} has non-finite values")
    stated = np.asarray(d.centres_mm, float)
    for a in range(r.n_joints):
        gap = float(np.abs(stated[a] - r.centres[a] * 1000).max())
        if gap > _LENGTH_TOL_MM:
            raise bad(f"centres_mm[{a}] is {gap:.2f} mm from robot.centres_mm[{a}]")
    if np.linalg.norm(r.markers[-1] - r.centres[-1]) <= 1e-9:
        raise bad("robot.markers_mm: the top marker sits on the last joint centre (the head's direction is "
                  "undefined)")


def _check_links(r: SpatialRobot, d: _SpatialDesignFile, bad) -> None:
    lengths_mm = r.link_lengths_m[1:-1] * 1000
    if len(d.link_lengths_mm) != len(lengths_mm):
        raise bad(f"link_lengths_mm has {len(d.link_lengths_mm)} entries for {len(lengths_mm)} links")
    for k, (stated, actual) in enumerate(zip(d.link_lengths_mm, lengths_mm)):
        if not abs(stated - actual) <= _LENGTH_TOL_MM:  # also refuses a NaN
            raise bad(f"link_lengths_mm[{k}] = {stated} mm but the joint centres are {actual:.2f} mm apart")
        if actual < r.min_link_m * 1000 - _LENGTH_TOL_MM:
            raise bad(f"link_lengths_mm[{k}]: link J{k + 1}-J{k + 2} is {actual:.2f} mm, shorter than the "
                      f"minimum {r.min_link_m * 1000:g} mm (problem.constraints.min_link_mm)")


def _check_motions(r: SpatialRobot, d: _SpatialDesignFile, bad) -> None:
    k = r.n_angles
    lo, hi = np.rad2deg(r.allowed_rad).T
    s = r.structure
    for i, (mo, block) in enumerate(zip(r.motions, d.motion)):
        key = f"motion[{i}] ({mo.trial!r})"
        if len(block.angles_deg) != block.n_frames:
            raise bad(f"{key}: {len(block.angles_deg)} rows of angles_deg for n_frames {block.n_frames}")
        if any(len(row) != k for row in block.angles_deg):
            raise bad(f"{key}: angles_deg rows must have {k} angles each (angle_names)")
        if not np.isfinite(mo.q).all():
            raise bad(f"{key}: angles_deg are not all finite")
        deg = np.rad2deg(mo.q)
        for j in range(k):
            if deg[:, j].min() < lo[j] - _ANGLE_TOL_DEG or deg[:, j].max() > hi[j] + _ANGLE_TOL_DEG:
                raise bad(f"{key}: angles_deg of {r.angle_names[j]} {deg[:, j].min():.3f}..{deg[:, j].max():.3f} "
                          f"deg leave range_allowed_deg[{s.angle_joint[j]}].{s.angle_axis[j]} "
                          f"{lo[j]:g}..{hi[j]:g} deg")
    if len({mo.trial for mo in r.motions}) != len(r.motions):
        raise bad("motion: trial names repeat")


# --------------------------------------------------------------------------- #
# Sizing
# --------------------------------------------------------------------------- #
def size(robot: SpatialRobot, catalog: Catalog | None = None, hw: HardwareSpec | None = None) -> SpatialSizing:
    """Size every joint axis over every frame of every trial
    (:func:`~spinedesign.robot.spatial_sizing.size_spatial`), with the
    design's hardware settings unless ``hw`` is given and the design's
    catalogue (or the bundled one) unless ``catalog`` is given."""
    catalog = catalog or load_catalog(robot.hardware.catalog)
    trials = [(m.q, m.rate_hz) for m in robot.motions]
    return size_spatial(robot.chain, trials, hw or robot.hardware, catalog, robot.joint_names, robot.site_names)
