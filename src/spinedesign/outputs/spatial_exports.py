"""Robot descriptions and replay tables of a 3D spine chain.

The 3D counterpart of :mod:`.exports`: ``urdf_bytes``, ``mjcf_bytes`` and
``osim_bytes`` write a :class:`SpatialModel` (a :class:`SpatialChain` with
names, limits, masses and damping) as URDF, MuJoCo MJCF and OpenSim 4 XML,
and :func:`trajectory_table` writes its joint angles for replay.

Joints. Every axis of every joint is its own revolute degree of freedom,
named ``<joint>_<axis>`` (:func:`angle_names`) with its own limits, applied
in the order flexion, lateral, twist, so that ``R = R_flexion R_lateral
R_twist`` as in :mod:`spinedesign.kinematics.spatial`; setting the model's
joints to an angle vector q puts every marker where
:func:`spinedesign.kinematics.spatial.forward` puts it. Each format gets
the form it handles:

* URDF: a revolute joint per axis; between two axes of one joint a
  massless, zero-length intermediate link ``link_<a>_<axis>`` (the link the
  joint of that axis moves), the last axis moving the real link ``link_<a>``.
  A flexion-only joint is one revolute joint straight to its link.
* MJCF: a hinge per axis, the hinges of one joint in its link's body, in
  order (MuJoCo applies a body's joints in turn, each about its axis as
  turned by the ones before; it refuses massless moving bodies).
* OpenSim: a ``CustomJoint`` per joint with one coordinate per axis, its
  axes as rotation1, rotation2, ... in order (OpenSim applies them in turn
  the same way; Simbody cannot grow a tree through two massless bodies in a
  row, which a three-axis joint would need).

Frames. Every body's frame sits on its joint centre, parallel to the
world's in the rest posture (the base's on the base marker, the world
origin; the base is fixed to the world). Body coordinates are (x forward,
y up, z right).

* URDF and MJCF use z up: the body point ``(x, y, z)`` is ``(x, -z, y)``
  (the planar exports' ``(x, 0, y)`` for z = 0). The axes become flexion
  ``+y``, lateral ``+x``, twist ``+z``, all positive turns.
* OpenSim uses y up: the body coordinates unchanged, the joint frames
  parallel to the bodies and each axis given with its documented sign
  (flexion ``0 0 -1``, lateral ``1 0 0``, twist ``0 1 0``).

Markers are fixed child links ``marker_<name>`` in URDF, sites ``<name>``
in MJCF and markers ``<name>`` in OpenSim, each on the body of the link that
carries it. Each real link has its mass at its centre of mass and the
inertia of a thin uniform rod along the link (from its joint centre to the
next joint centre, or to its farthest point for the top link) plus a small
floor on every axis, so the inertia is positive definite and satisfies the
triangle inequality.

The XML is written with :mod:`xml.etree` like :mod:`.exports` (OpenSim
cannot be imported beside CasADi); names are cleaned by
:func:`spinedesign.files.names.model_name`.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
import pandas as pd

from spinedesign.files.names import model_name
from spinedesign.kinematics.spatial import AXIS_VECTORS, SpatialChain

_INERTIA_FLOOR = 1e-7  # kg m^2 on each principal axis, as in .exports
_MIN_MASS_KG = 1e-6  # a real link is never massless (MuJoCo and Simbody need mass on moving leaves)
_ROD_RADIUS_M = 0.01  # the drawn link, half a 20x20 extrusion

#: Body coordinates (x fwd, y up, z right) to the z-up frame of URDF/MJCF: (x, y, z) -> (x, -z, y).
_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class SpatialModel:
    """What the 3D model exports need (everything SI, body coords x fwd, y up,
    z right, relative to the base marker's rest position).

    Attributes
    ----------
    name : str
        Model name (a study name; cleaned for XML).
    chain : SpatialChain
        Geometry at rest, m; ``chain.shape`` has one row per point.
    point_names : tuple[str, ...]
        One per point of ``chain.shape`` (spine markers bottom to top, then
        attached points); unique after cleaning.
    joint_names : tuple[str, ...]
        One per joint, e.g. ``("J1", "J2")``.
    lower_rad, upper_rad : np.ndarray
        (n_angles,) each angle's limits, rad, in the structure's angle order.
    link_mass_kg : np.ndarray
        (n_joints + 1,) per link, kg, link 0 = base.
    link_com_m : np.ndarray
        (n_joints + 1, 3) each link's centre of mass at rest, m, body coords.
    damping_n_m_s : np.ndarray
        (n_angles,) joint damping, N m s / rad.
    """

    name: str
    chain: SpatialChain
    point_names: tuple[str, ...]
    joint_names: tuple[str, ...]
    lower_rad: np.ndarray
    upper_rad: np.ndarray
    link_mass_kg: np.ndarray
    link_com_m: np.ndarray
    damping_n_m_s: np.ndarray

    def __post_init__(self) -> None:
        s = self.chain.structure
        k, n = s.n_angles, s.n_joints
        if len(self.point_names) != s.n_points or len(self.joint_names) != n:
            raise ValueError(f"need {s.n_points} point names and {n} joint names")
        shapes = {"lower_rad": (k,), "upper_rad": (k,), "link_mass_kg": (n + 1,), "link_com_m": (n + 1, 3),
                  "damping_n_m_s": (k,)}
        for field, shape in shapes.items():
            value = np.asarray(getattr(self, field), dtype=float)
            if value.shape != shape or not np.isfinite(value).all():
                raise ValueError(f"{field} must be finite with shape {shape}, got {value.shape}")
        if np.any(np.asarray(self.lower_rad) > np.asarray(self.upper_rad)):
            raise ValueError("a lower limit is above its upper limit")
        if np.any(np.asarray(self.link_mass_kg) < 0) or np.any(np.asarray(self.damping_n_m_s) < 0):
            raise ValueError("masses and damping must not be negative")
        joints = tuple(model_name(j) for j in self.joint_names)
        for label, names in (("point", _point_names(self)), ("joint", joints), ("angle", angle_names(self))):
            if len(set(names)) != len(names):
                raise ValueError(f"{label} names are not unique once cleaned for the model files: {names}")


# --------------------------------------------------------------------------- #
# The kinematic tree, shared by the three writers
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class _Revolute:
    """One axis as a revolute joint: ``offset`` (m, body coords) is the child
    frame's origin in the parent's frame at rest."""

    name: str
    joint: int
    axis: str
    parent: str
    child: str
    offset: np.ndarray
    lower: float
    upper: float
    damping: float


def angle_names(model: SpatialModel) -> tuple[str, ...]:
    """One per angle, ``<joint>_<axis>`` (e.g. ``J1_flexion``), cleaned as in the
    model files: the revolute joints' (and OpenSim coordinates') names."""
    s = model.chain.structure
    return tuple(model_name(f"{model.joint_names[a]}_{axis}") for a, axis in zip(s.angle_joint, s.angle_axis))


def _point_names(model: SpatialModel) -> tuple[str, ...]:
    return tuple(model_name(p) for p in model.point_names)


def _link_name(a: int) -> str:
    return "base" if a == 0 else f"link_{a}"


def _origin(model: SpatialModel, a: int) -> np.ndarray:
    """Link a's body-frame origin at rest (its joint centre; the base's at the base marker), m."""
    return np.zeros(3) if a == 0 else np.asarray(model.chain.centres[a - 1], dtype=float)


def _revolutes(model: SpatialModel, base: str) -> list[_Revolute]:
    """Every axis as a revolute joint, in tree order; ``base`` names link 0."""
    s = model.chain.structure
    names = angle_names(model)
    out: list[_Revolute] = []
    k = 0
    for a, axes in enumerate(s.axes):
        parent = base if a == 0 else _link_name(a)
        offset = _origin(model, a + 1) - _origin(model, a)
        for i, axis in enumerate(axes):
            # Intermediate bodies are named after the axis that moves them; the last axis moves the real link.
            child = _link_name(a + 1) if i == len(axes) - 1 else f"{_link_name(a + 1)}_{axis}"
            out.append(_Revolute(names[k], a, axis, parent, child, offset if i == 0 else np.zeros(3),
                                 float(model.lower_rad[k]), float(model.upper_rad[k]),
                                 float(model.damping_n_m_s[k])))
            parent = child
            k += 1
    return out


def _points_of(model: SpatialModel, a: int) -> list[tuple[str, np.ndarray]]:
    """The (cleaned name, location in link a's frame, m) of every point link a carries."""
    s = model.chain.structure
    names = _point_names(model)
    o = _origin(model, a)
    return [(names[i], np.asarray(model.chain.shape[i], dtype=float) - o)
            for i in range(s.n_points) if int(s.link_of_point[i]) == a]


def _segment(model: SpatialModel, a: int) -> tuple[np.ndarray, np.ndarray]:
    """Link a's long axis in its own frame (m): from its origin to the next
    joint centre, or for the top link (and a base whose first joint sits on
    the base marker) to its farthest point."""
    o = _origin(model, a)
    if a < model.chain.n_joints:
        end = np.asarray(model.chain.centres[a], dtype=float) - o
        if np.linalg.norm(end) > 1e-9:
            return np.zeros(3), end
    pts = [p for _, p in _points_of(model, a)]
    far = max(pts, key=np.linalg.norm) if pts else np.zeros(3)
    return np.zeros(3), far


def _mass(model: SpatialModel, a: int) -> tuple[float, np.ndarray, np.ndarray]:
    """Link a's mass (kg), COM in its frame (m) and inertia about the COM
    (kg m^2, body axes): a thin rod of the link's mass and length along its
    segment, plus a floor."""
    kg = max(float(model.link_mass_kg[a]), _MIN_MASS_KG)
    com = np.asarray(model.link_com_m[a], dtype=float) - _origin(model, a)
    p0, p1 = _segment(model, a)
    length = float(np.linalg.norm(p1 - p0))
    inertia = np.eye(3) * _INERTIA_FLOOR
    if length > 1e-9:
        u = (p1 - p0) / length
        inertia += kg * length ** 2 / 12 * (np.eye(3) - np.outer(u, u))
    return kg, com, inertia


def _z_up(p: np.ndarray) -> np.ndarray:
    """A body-coordinate vector in the z-up frame of URDF/MJCF."""
    return _TO_Z_UP @ np.asarray(p, dtype=float)


def _z_up_tensor(i: np.ndarray) -> np.ndarray:
    """A tensor in body axes rewritten in the z-up axes."""
    return _TO_Z_UP @ i @ _TO_Z_UP.T


def _f(values) -> str:
    return " ".join(f"{float(v):.9g}" for v in np.atleast_1d(values))


def _xml_bytes(root: ET.Element) -> bytes:
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="utf-8", xml_declaration=True) + b"\n"


def _sub(parent: ET.Element, tag: str, text: str | None = None, **attrs: str) -> ET.Element:
    el = ET.SubElement(parent, tag, **attrs)
    if text is not None:
        el.text = text
    return el


def _rpy_of_z(u: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (rad) that points a frame's z axis along the unit
    vector u (z-up frame): a pitch then a yaw, no roll."""
    return 0.0, float(np.arctan2(np.hypot(u[0], u[1]), u[2])), float(np.arctan2(u[1], u[0]))


# --------------------------------------------------------------------------- #
# URDF
# --------------------------------------------------------------------------- #
def _urdf_link(root: ET.Element, model: SpatialModel, a: int, name: str) -> None:
    """A real link: inertial at its COM and a drawn rod (visual only)."""
    link = _sub(root, "link", name=name)
    kg, com, inertia = _mass(model, a)
    inertial = _sub(link, "inertial")
    _sub(inertial, "origin", xyz=_f(_z_up(com)), rpy="0 0 0")
    _sub(inertial, "mass", value=f"{kg:.9g}")
    i = _z_up_tensor(inertia)
    _sub(inertial, "inertia", ixx=f"{i[0, 0]:.9g}", ixy=f"{i[0, 1]:.9g}", ixz=f"{i[0, 2]:.9g}",
         iyy=f"{i[1, 1]:.9g}", iyz=f"{i[1, 2]:.9g}", izz=f"{i[2, 2]:.9g}")
    p0, p1 = (_z_up(p) for p in _segment(model, a))
    length = float(np.linalg.norm(p1 - p0))
    if length > 1e-6:
        visual = _sub(link, "visual")
        _sub(visual, "origin", xyz=_f((p0 + p1) / 2), rpy=_f(_rpy_of_z((p1 - p0) / length)))
        _sub(_sub(visual, "geometry"), "cylinder", radius=f"{_ROD_RADIUS_M:.9g}", length=f"{length:.9g}")
        _sub(visual, "material", name="aluminium")


def urdf_bytes(model: SpatialModel) -> bytes:
    """The chain as URDF (z up, metres, radians): one revolute joint per axis,
    massless intermediate links, markers as fixed links ``marker_<name>``."""
    root = ET.Element("robot", name=model_name(f"spinedesign_{model.name}"))
    _sub(_sub(root, "material", name="aluminium"), "color", rgba="0.75 0.76 0.78 1")
    n = model.chain.n_joints
    names = ["base_link"] + [_link_name(a) for a in range(1, n + 1)]
    for a, name in enumerate(names):
        _urdf_link(root, model, a, name)
    for r in _revolutes(model, "base_link"):
        if r.child not in names:
            _sub(root, "link", name=r.child)  # no inertial: a massless, zero-length intermediate link
        joint = _sub(root, "joint", name=r.name, type="revolute")
        _sub(joint, "parent", link=r.parent)
        _sub(joint, "child", link=r.child)
        _sub(joint, "origin", xyz=_f(_z_up(r.offset)), rpy="0 0 0")
        _sub(joint, "axis", xyz=_f(_z_up(AXIS_VECTORS[r.axis])))
        # URDF requires effort and velocity on a revolute limit; the model has no actuator sizing, so 0 (unset).
        _sub(joint, "limit", lower=f"{r.lower:.9g}", upper=f"{r.upper:.9g}", effort="0", velocity="0")
        _sub(joint, "dynamics", damping=f"{r.damping:.6g}", friction="0")
    for a, name in enumerate(names):
        for marker, p in _points_of(model, a):
            _sub(root, "link", name=f"marker_{marker}")
            fixed = _sub(root, "joint", name=f"marker_{marker}_fixed", type="fixed")
            _sub(fixed, "parent", link=name)
            _sub(fixed, "child", link=f"marker_{marker}")
            _sub(fixed, "origin", xyz=_f(_z_up(p)), rpy="0 0 0")
    return _xml_bytes(root)


# --------------------------------------------------------------------------- #
# MJCF
# --------------------------------------------------------------------------- #
def _mjcf_real_body(body: ET.Element, model: SpatialModel, a: int) -> None:
    """A real link's inertial, drawn rod and sites."""
    kg, com, inertia = _mass(model, a)
    i = _z_up_tensor(inertia)
    _sub(body, "inertial", pos=_f(_z_up(com)), mass=f"{kg:.9g}",
         fullinertia=_f([i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]]))
    p0, p1 = (_z_up(p) for p in _segment(model, a))
    if np.linalg.norm(p1 - p0) > 1e-6:
        # mass 0: the explicit inertial above is the link's whole mass model
        _sub(body, "geom", name=f"rod_{a}", type="capsule", fromto=_f(np.concatenate([p0, p1])),
             size=f"{_ROD_RADIUS_M:.9g}", mass="0")
    for marker, p in _points_of(model, a):
        _sub(body, "site", name=marker, pos=_f(_z_up(p)))


def mjcf_bytes(model: SpatialModel) -> bytes:
    """The chain as MuJoCo MJCF (z up, radians): a body per link, nested, and
    one hinge per axis limited to its range and damped; markers as sites.

    The hinges of one joint share their link's body: MuJoCo applies a body's
    joints in order, each about its axis in the body frame turned by the ones
    before, which is ``R_flexion R_lateral R_twist``; and MuJoCo refuses the
    massless intermediate bodies the other formats use. No actuators: the
    model carries no actuator sizing."""
    root = ET.Element("mujoco", model=model_name(f"spinedesign_{model.name}"))
    _sub(root, "compiler", angle="radian", autolimits="true")
    _sub(root, "option", gravity="0 0 -9.80665", timestep="0.002", integrator="implicitfast")
    default = _sub(root, "default")
    _sub(default, "geom", rgba="0.75 0.76 0.78 1", contype="0", conaffinity="0")
    _sub(default, "site", size="0.006", rgba="0.1 0.1 0.1 1")
    world = _sub(root, "worldbody")
    _sub(world, "light", pos="0 -1.5 1.5", dir="0 1 -1")
    parent = _sub(world, "body", name="base", pos="0 0 0")  # no joint: welded to the world
    _mjcf_real_body(parent, model, 0)
    revolutes = _revolutes(model, "base")
    for a in range(1, model.chain.n_joints + 1):
        body = _sub(parent, "body", name=_link_name(a), pos=_f(_z_up(_origin(model, a) - _origin(model, a - 1))))
        for r in (r for r in revolutes if r.joint == a - 1):
            _sub(body, "joint", name=r.name, type="hinge", axis=_f(_z_up(AXIS_VECTORS[r.axis])),
                 range=f"{r.lower:.9g} {r.upper:.9g}", damping=f"{r.damping:.6g}")
        _mjcf_real_body(body, model, a)
        parent = body
    return _xml_bytes(root)


# --------------------------------------------------------------------------- #
# OpenSim
# --------------------------------------------------------------------------- #
def _osim_body(bodyset: ET.Element, name: str, kg: float, com: np.ndarray, inertia: np.ndarray) -> None:
    body = _sub(bodyset, "Body", name=name)
    _sub(body, "mass", f"{kg:.9g}")
    _sub(body, "mass_center", _f(com))
    _sub(body, "inertia", _f([inertia[0, 0], inertia[1, 1], inertia[2, 2],
                              inertia[0, 1], inertia[0, 2], inertia[1, 2]]))


def _osim_offset_frame(parent: ET.Element, name: str, body: str, translation: np.ndarray) -> None:
    """An offset frame on ``body``, parallel to it (the joint's axes are in body axes)."""
    frame = _sub(parent, "PhysicalOffsetFrame", name=name)
    _sub(frame, "socket_parent", f"/bodyset/{body}")
    _sub(frame, "translation", _f(translation))
    _sub(frame, "orientation", "0 0 0")


def _transform_axis(parent: ET.Element, name: str, axis: tuple[float, ...], coordinate: str | None) -> None:
    """One of a CustomJoint's six axes: the identity map of its coordinate, or
    fixed at zero when it has none."""
    ax = _sub(parent, "TransformAxis", name=name)
    _sub(ax, "coordinates", coordinate or "")
    _sub(ax, "axis", _f(axis))
    if coordinate:
        _sub(_sub(ax, "LinearFunction", name="function"), "coefficients", "1 0")
    else:
        _sub(_sub(ax, "Constant", name="function"), "value", "0")


def _osim_joint(joints: ET.Element, model: SpatialModel, a: int, revolutes: list[_Revolute]) -> None:
    """Joint a as a CustomJoint from link a to link a+1: its axes as
    rotation1.. in the order flexion, lateral, twist, the axes it lacks
    after them, fixed at zero (OpenSim wants three independent rotations)."""
    own = [r for r in revolutes if r.joint == a]
    parent, child = _link_name(a), _link_name(a + 1)
    joint = _sub(joints, "CustomJoint", name=model_name(model.joint_names[a]))
    _sub(joint, "socket_parent_frame", f"{parent}_offset")
    _sub(joint, "socket_child_frame", f"{child}_offset")
    coords = _sub(joint, "coordinates")
    for r in own:
        coord = _sub(coords, "Coordinate", name=r.name)
        _sub(coord, "default_value", "0")
        _sub(coord, "range", f"{r.lower:.9g} {r.upper:.9g}")
        _sub(coord, "clamped", "true")
    frames = _sub(joint, "frames")
    _osim_offset_frame(frames, f"{parent}_offset", parent, _origin(model, a + 1) - _origin(model, a))
    _osim_offset_frame(frames, f"{child}_offset", child, np.zeros(3))
    transform = _sub(joint, "SpatialTransform")
    rotations = [(r.axis, r.name) for r in own] + [(x, None) for x in AXIS_VECTORS if x not in {r.axis for r in own}]
    for i, (axis, coordinate) in enumerate(rotations):
        _transform_axis(transform, f"rotation{i + 1}", AXIS_VECTORS[axis], coordinate)
    for i, axis in enumerate(np.eye(3)):
        _transform_axis(transform, f"translation{i + 1}", tuple(axis), None)


def osim_bytes(model: SpatialModel) -> bytes:
    """The chain as an OpenSim 4 model (y up, metres): a body per link, a
    CustomJoint per joint with one clamped coordinate per axis, and a marker
    set. OpenSim coordinates carry no damping, so none is written (as in the
    planar export)."""
    doc = ET.Element("OpenSimDocument", Version="40000")
    root = _sub(doc, "Model", name=model_name(f"spinedesign_{model.name}"))
    _sub(root, "credits", "spinedesign")
    _sub(root, "length_units", "meters")
    _sub(root, "force_units", "N")
    _sub(root, "gravity", "0 -9.80665 0")
    _sub(root, "Ground", name="ground")
    bodyset = _sub(_sub(root, "BodySet", name="bodyset"), "objects")
    n = model.chain.n_joints
    for a in range(n + 1):
        _osim_body(bodyset, _link_name(a), *_mass(model, a))
    joints = _sub(_sub(root, "JointSet", name="jointset"), "objects")
    weld = _sub(joints, "WeldJoint", name="base_weld")
    _sub(weld, "socket_parent_frame", "/ground")
    _sub(weld, "socket_child_frame", "/bodyset/base")
    revolutes = _revolutes(model, "base")
    for a in range(n):
        _osim_joint(joints, model, a, revolutes)
    markers = _sub(_sub(root, "MarkerSet", name="markerset"), "objects")
    for a in range(n + 1):
        for name, p in _points_of(model, a):
            marker = _sub(markers, "Marker", name=name)
            _sub(marker, "socket_parent_frame", f"/bodyset/{_link_name(a)}")
            _sub(marker, "location", _f(p))
            _sub(marker, "fixed", "true")
    return _xml_bytes(doc)


# --------------------------------------------------------------------------- #
# Replay table
# --------------------------------------------------------------------------- #
def trajectory_table(model: SpatialModel, q: np.ndarray, rate_hz: float) -> pd.DataFrame:
    """A motion's replay table: ``time_s`` (from 0 at ``rate_hz``, Hz) then
    each angle in degrees, ``<joint>_<axis>_deg``, for angles q
    (n_frames, n_angles), rad."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    names = angle_names(model)
    if q.ndim != 2 or q.shape[1] != len(names):
        raise ValueError(f"q must be (n_frames, {len(names)}), got {q.shape}")
    if not rate_hz > 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    out = {"time_s": np.round(np.arange(len(q)) / float(rate_hz), 6)}
    for k, name in enumerate(names):
        out[f"{name}_deg"] = np.round(np.rad2deg(q[:, k]), 6)
    return pd.DataFrame(out)
