"""Per-axis actuator sizing of a 3D spine (a :class:`SpatialChain`).

Body coordinates as in :mod:`spinedesign.kinematics.spatial`: x forward, y
up, z to the subject's right, metres; angles in radians in the structure's
angle order. SI units inside; mm, degrees and N m at the tables' edges.

The mechanisms, and why:

* **Flexion or lateral bend: a pneumatic cylinder with a lever** (the
  planar prototype's Scotch-yoke: the rod, on a linear guide with a damper in
  parallel, moves ``r tan q``), sized by the planar rules of
  :mod:`spinedesign.robot.sizing` (stroke, force each way with the damper,
  piston speed, lever fit). The bend axes carry the large gravity moments
  (the trunk's weight times its lean), and a small-bore cylinder on a lever
  gives them cheaply at the supply pressure (a 16 mm bore on a 30 mm lever:
  about 3 N m at 0.5 MPa), with the parts the prototype already uses. A joint
  with one bend axis has the planar module (axle, two bearings, two
  brackets) turned to that axis.
* **Flexion and lateral bend at one joint: a universal joint (cardan cross)
  and two cylinders**, sized independently about each axis. The model's two
  bend axes cross at one centre with ``R = R_flexion R_lateral``: the
  flexion axis is fixed in the lower link and the lateral axis rides on the
  flexion yoke, as a cross's two pins do. The lateral cylinder is mounted on
  the flexion yoke, so each cylinder sees its own angle alone and the
  ``r tan q`` lever law holds for each. The cross is free about both bend
  axes (the cylinders hold them); what it carries is the moment about the
  upper link's long axis, so it is checked against that moment (rated
  torque >= safety factor x peak) and against the largest angle between its
  shafts, ``arccos(cos q_flexion cos q_lateral)``.
* **Twist: a rotary actuator about the link's long axis** (double-acting
  pneumatic rack-and-pinion or vane). A lever and slider cannot follow an
  axial rotation without a second linkage, and the lever law stops at
  +-80 deg; a rotary actuator turns 90-180 deg directly. Gravity makes a
  twist moment only when the trunk is bent and its load sits off the twist
  axis, so twist torques are small and a 0.3-2 N m actuator serves. Its
  output torque scales with pressure (``rated_torque_n_m`` at
  ``rated_pressure_mpa``); its rotation must span the fitted range. Its
  shaft turns a twist bearing (axle and two bearings on the long axis) that
  carries the weight and bending moments above, so the actuator gives torque
  only. Its speed is reported but not checked (the catalogue rates none).
* **Three axes: universal joint, two cylinders and the rotary actuator on
  the upper side.** ``R = R_flexion R_lateral R_twist`` applies the twist
  last, about the upper link's own long axis, so the rotary actuator sits
  above the cross and turns with the bend; the cross then carries the
  actuator's reaction into the lower link (its long-axis check above).

Every pneumatic actuator (cylinder or rotary) takes the planar joint's
per-joint set: its fittings, its 5/2 valve (on the base manifold) and its
fasteners. The two brackets are per joint.

The mass model is the planar one (:func:`~spinedesign.robot.sizing.structure_masses`:
extrusion cut lengths and skin at link midpoints, head and arms at the top),
with each joint's hardware at its centre: module and cylinders on the lower
link, as in the planar model, the rotary actuator on the upper link. Joints
are sized from the top down, each carrying the hardware above it.

Gravity torques (:func:`gravity_torques`): g along -y; the torque gravity
exerts about each axis, positive in that angle's positive direction, which is
``-dV/dq`` (V the masses' potential energy): a positive torque pulls the
angle up, and the actuator holds ``-tau``. ``AxisSizing.torque_needed_n_m``
is the peak ``|tau|`` over all trials times ``hardware.safety_factor``.
Joint speeds come from :func:`~spinedesign.robot.description.joint_speed`,
each trial on its own.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from collections.abc import Sequence

import numpy as np
import pandas as pd

from spinedesign.kinematics.spatial import (SpatialChain, SpatialStructure, forward_and_jacobian, joint_positions,
                                            link_rotations)
from spinedesign.robot.description import joint_speed
from spinedesign.robot.sizing import (G, MAX_LEVER_ANGLE_RAD, _MODULE_KINDS, _PER_JOINT_KINDS, Catalog, PointMass,
                                      _Need, _size_joint, actuator_set_kg, cut_lengths_m, payload_kg,
                                      structure_masses)
from spinedesign.study.problem import HardwareSpec

#: Gravity's acceleration in body coordinates, m/s^2.
GRAVITY = np.array([0.0, -G, 0.0])

#: The bend axes a cylinder drives; the twist axis takes a rotary actuator.
BEND_AXES = ("flexion", "lateral")

#: Frames per block when the gravity torques are evaluated (bounds the Jacobian's memory).
_BLOCK_FRAMES = 1024

#: The planar BOM's columns, in its order.
BOM_COLUMNS = ("where", "kind", "part", "description", "quantity", "cut_length_mm", "unit_mass_kg",
               "unit_cost_eur", "total_mass_kg", "total_cost_eur", "meets_needs")


# --------------------------------------------------------------------------- #
# Results
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class AxisSizing:
    """The actuator of one joint axis and what it must and can do.

    ``part`` is the cylinder or rotary actuator chosen, "" when no catalogue
    choice meets the needs; the other fields then describe the closest
    choice, whose parts (``parts``: lever, cylinder, guide, damper, or the
    rotary actuator) the BOM lists as not meeting the needs. Cylinder axes
    have ``lever_mm`` and strokes (mm), rotary ones None.
    ``torque_available_n_m`` is what the actuator gives against gravity at the
    frame of peak gravity torque: a cylinder, its force on that side times
    ``r / cos^2 q``; a rotary actuator, its rated torque at the supply
    pressure. A cylinder is judged by the planar rules (gravity and damper,
    frame by frame), so a damper helping to lower a load can leave its
    available torque a little under the needed one.
    """

    joint: str
    site: str
    axis: str
    mechanism: str
    part: str
    lever_mm: float | None
    stroke_needed_mm: float | None
    stroke_mm: float | None
    torque_needed_n_m: float
    torque_available_n_m: float
    range_needed_deg: tuple[float, float]
    speed_peak_deg_s: float
    needs_met: bool
    parts: tuple[str, ...] = ()
    shortfalls: tuple[str, ...] = ()


@dataclass(frozen=True)
class JointModule:
    """The joint's bearing module: ``bend`` is "pin" (one bend axis), "ujoint"
    (both) or "" (twist only). For a universal joint: the part chosen ("" if
    none fits; ``parts``, what the BOM lists), the torque it must carry about
    the upper link's long axis (safety factor included) and its rating, N m,
    and the largest angle between the links' long axes from the bend, deg.
    A pin is not rated: its ``torque_available_n_m`` is 0."""

    joint: str
    site: str
    axes: tuple[str, ...]
    bend: str
    part: str
    torque_needed_n_m: float
    torque_available_n_m: float
    angle_needed_deg: float
    needs_met: bool
    parts: tuple[str, ...] = ()
    shortfalls: tuple[str, ...] = ()


@dataclass(frozen=True)
class SpatialSizing:
    """Every joint axis sized, and the mass model.

    ``link_mass_kg`` (n_joints + 1,), link 0 the base: structure, skin, head,
    arms and the joint hardware and actuators each link carries;
    ``link_com_m`` (n_joints + 1, 3) their centres of mass at rest, body
    coordinates (a massless link's midpoint). ``payload_kg``: head, arms and
    skin. ``shortfalls``: one line each, naming joint, axis (or the
    universal joint) and what is short."""

    axes: tuple[AxisSizing, ...]
    link_mass_kg: np.ndarray
    link_com_m: np.ndarray
    payload_kg: float
    shortfalls: tuple[str, ...]
    modules: tuple[JointModule, ...] = ()
    masses: tuple[PointMass, ...] = field(default=(), repr=False)

    @property
    def ok(self) -> bool:
        """Every axis and every universal joint meets its needs."""
        return not self.shortfalls


# --------------------------------------------------------------------------- #
# Gravity
# --------------------------------------------------------------------------- #
def _mass_chain(chain: SpatialChain, masses: Sequence[PointMass]) -> SpatialChain:
    """The chain with the masses as its attached points (each owned by the
    first spine marker of its link), the chain's own attached points dropped."""
    s = chain.structure
    first = (0,) + s.structure.starts
    if any(not 0 <= m.link <= s.n_joints for m in masses):
        raise ValueError(f"a mass rides on a link outside 0..{s.n_joints}")
    owners = tuple(first[m.link] for m in masses)
    points = np.array([np.asarray(m.point, float) for m in masses]).reshape(-1, 3)
    return SpatialChain(SpatialStructure(s.structure, s.axes, owners), chain.centres,
                        np.concatenate([chain.shape[:s.n_markers], points]))


def _moments(chain: SpatialChain, q: np.ndarray, masses: Sequence[PointMass],
             long_axes: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """Gravity's torque about every angle's axis (T, n_angles), N m, and, with
    ``long_axes``, about each joint's upper-link long axis through its
    centre (T, n_joints) (else None). Both for the masses above each joint."""
    q = np.atleast_2d(np.asarray(q, float))
    k, n = chain.structure.n_angles, chain.n_joints
    if q.shape[1] != k:
        raise ValueError(f"q has {q.shape[1]} angles per frame, the chain {k}")
    tau = np.zeros((len(q), k))
    long = np.zeros((len(q), n)) if long_axes else None
    if not masses:
        return tau, long
    helper = _mass_chain(chain, masses)
    m0 = chain.structure.n_markers
    weight = np.array([m.kg for m in masses])[:, None] * GRAVITY  # (K, 3) N
    link = np.array([m.link for m in masses])
    for start in range(0, len(q), _BLOCK_FRAMES):
        block = slice(start, start + _BLOCK_FRAMES)
        p, jac = forward_and_jacobian(helper, q[block])
        tau[block] = np.einsum("tmik,mi->tk", jac[:, m0:], weight)  # generalised force: F . dp/dq
        if long is not None:
            long[block] = _long_axis_moments(chain, q[block], p[:, m0:], weight, link)
    return tau, long


def _long_axis_moments(chain: SpatialChain, q: np.ndarray, p: np.ndarray, weight: np.ndarray,
                       link: np.ndarray) -> np.ndarray:
    """Moment of the weights above each joint about its upper link's long
    (up) axis through the moved centre, (T, n_joints), N m."""
    centres = joint_positions(chain, q)  # (T, n, 3)
    up = link_rotations(chain, q)[..., :, 1]  # Phi_a e_y, (T, n, 3)
    out = np.empty((len(q), chain.n_joints))
    for j in range(chain.n_joints):
        above = link > j
        moment = np.cross(p[:, above] - centres[:, j, None], weight[above]).sum(axis=1)
        out[:, j] = np.einsum("ti,ti->t", moment, up[:, j])
    return out


def gravity_torques(chain: SpatialChain, q: np.ndarray, masses: list[PointMass]) -> np.ndarray:
    """Gravity's torque about each axis, (T, n_angles), N m, angles q (T, n_angles), rad.

    ``tau_k = w_k . sum_m (p_m - c'_b) x (m_m g)`` over the masses above
    angle k's joint b, w_k its axis in the world, g = (0, -9.80665, 0): the
    generalised gravity force ``-dV/dq_k``, positive where gravity pulls the
    angle positive (a mass forward of a joint pulls it into flexion, one to
    the right of it into right lateral bend). The actuator holds ``-tau``.
    Masses ride on their links (``PointMass.link``, 0 = base) at their rest
    positions ``point`` (3,), body coordinates."""
    return _moments(chain, q, masses)[0]


# --------------------------------------------------------------------------- #
# The mass model
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class _Links:
    """The chain's links as the planar mass model and BOM read a Robot
    (3D points instead of 2D): base from the base marker to the first joint,
    the top link from the last joint to the top marker."""

    n_joints: int
    centres: np.ndarray
    markers: np.ndarray
    link_ends: list[tuple[str, str, np.ndarray, np.ndarray]]

    @property
    def link_lengths_m(self) -> np.ndarray:
        return np.array([float(np.linalg.norm(p1 - p0)) for _, _, p0, p1 in self.link_ends])


def _links(chain: SpatialChain, joint_names: Sequence[str]) -> _Links:
    markers = np.asarray(chain.shape[:chain.structure.n_markers], float)
    if np.linalg.norm(markers[-1] - chain.centres[-1]) <= 1e-9:
        raise ValueError("the top marker sits on the last joint centre: the head's direction is undefined")
    names = ["base", *joint_names, "top"]
    points = [markers[0], *np.asarray(chain.centres, float), markers[-1]]
    ends = [(names[a], names[a + 1], points[a], points[a + 1]) for a in range(chain.n_joints + 1)]
    return _Links(chain.n_joints, np.asarray(chain.centres, float), markers, ends)


def _structure_masses(links: _Links, catalog: Catalog, hw: HardwareSpec) -> list[PointMass]:
    """The planar mass model's links, skin, head and arms; its per-joint
    modules are left out (a 3D joint's module depends on its axes)."""
    return [m for m in structure_masses(links, catalog, hw, np.zeros(links.n_joints))
            if not m.name.startswith("module ")]


def _pins(axes: Sequence[str]) -> int:
    """Axle-and-bearing sets a joint takes: a pin for a single bend axis, a twist bearing for twist."""
    bends = sum(a in axes for a in BEND_AXES)
    return int(bends == 1) + int("twist" in axes)


def _module_kg(axes: Sequence[str], ujoint: pd.Series | None, catalog: Catalog) -> float:
    """Brackets, pins or universal joint, and each actuator's fittings and fasteners, kg."""
    kg = catalog.per_joint_kg(("bracket",)) + _pins(axes) * catalog.per_joint_kg(("axle", "bearing"))
    kg += len(axes) * catalog.per_joint_kg(("fitting", "fastener"))
    return kg + (float(ujoint.unit_mass_kg) if ujoint is not None else 0.0)


def _hardware_masses(links: _Links, joint_names: Sequence[str], lower_kg: np.ndarray,
                     upper_kg: np.ndarray) -> list[PointMass]:
    """Each joint's hardware at its centre: module and cylinders on the lower link, rotary on the upper."""
    out = []
    for j, name in enumerate(joint_names):
        c = links.centres[j]
        out.append(PointMass(f"joint {name}", float(lower_kg[j]), j, c))
        out.append(PointMass(f"rotary {name}", float(upper_kg[j]), j + 1, c))
    return [m for m in out if m.kg > 0]


def _link_masses(links: _Links, masses: Sequence[PointMass]) -> tuple[np.ndarray, np.ndarray]:
    kg = np.zeros(links.n_joints + 1)
    moment = np.zeros((links.n_joints + 1, 3))
    for m in masses:
        kg[m.link] += m.kg
        moment[m.link] += m.kg * np.asarray(m.point, float)
    mid = np.array([(p0 + p1) / 2 for _, _, p0, p1 in links.link_ends])
    com = np.where(kg[:, None] > 0, moment / np.where(kg > 0, kg, 1.0)[:, None], mid)
    return kg, com


# --------------------------------------------------------------------------- #
# Choosing parts
# --------------------------------------------------------------------------- #
def _who(joint: str, site: str, what: str) -> str:
    return f"joint {joint} (above {site}), {what}"


def _axis_lines(lines: Sequence[str], joint: str, site: str, axis: str) -> tuple[str, ...]:
    """The planar sizing's shortfall lines, naming the axis (and, for lateral, its directions)."""
    planar = f"joint {joint} (above {site})"
    out = []
    for line in lines:
        line = line.replace(planar, _who(joint, site, f"{axis} axis"), 1)
        if axis == "lateral":
            line = line.replace("of flexion torque", "of right-bend torque").replace(
                "of extension torque", "of left-bend torque")
        out.append(line)
    return tuple(out)


def _rotary_torque_n_m(row: pd.Series, hw: HardwareSpec) -> float:
    """A rotary actuator's torque at the supply pressure (proportional to pressure), N m."""
    return float(row.rated_torque_n_m) * hw.pressure_mpa / float(row.rated_pressure_mpa)


def _pick_rotary(who: str, peak: float, span_deg: float, catalog: Catalog,
                 hw: HardwareSpec) -> tuple[pd.Series | None, list[str]]:
    """The cheapest rotary actuator rated for the pressure, turning ``span_deg``
    and giving the safety factor times ``peak`` (N m); else the closest one and what it lacks."""
    rows = catalog.rows("rotary", ("unit_cost_eur", "unit_mass_kg", "part"))
    if not rows:
        return None, [f"{who}: the catalogue has no rotary actuator (kind rotary)"]
    need = hw.safety_factor * peak
    rated = [r for r in rows if r.max_pressure_mpa >= hw.pressure_mpa]
    turns = [r for r in rated if r.angle_deg >= span_deg - 1e-9]
    good = [r for r in turns if _rotary_torque_n_m(r, hw) >= need - 1e-9]
    if good:
        return good[0], []
    lines = []
    if not rated:
        lines.append(f"{who}: no catalogue rotary actuator is rated for {hw.pressure_mpa:g} MPa")
    elif not turns:
        lines.append(f"{who}: needs {span_deg:.1f} deg of rotation; the largest catalogue rotary actuator turns "
                     f"{max(float(r.angle_deg) for r in rated):g} deg")
    best = max(turns or rated or rows, key=lambda r: (_rotary_torque_n_m(r, hw), -float(r.unit_cost_eur)))
    if _rotary_torque_n_m(best, hw) < need - 1e-9:
        lines.append(f"{who}: needs {need:.2f} N m of twist torque (peak {peak:.2f} N m x safety factor "
                     f"{hw.safety_factor:g}); the strongest catalogue choice, {best.part}, gives "
                     f"{_rotary_torque_n_m(best, hw):.2f} N m at {hw.pressure_mpa:g} MPa")
    return best, lines


def _pick_ujoint(who: str, peak: float, angle_deg: float, catalog: Catalog,
                 hw: HardwareSpec) -> tuple[pd.Series | None, list[str]]:
    """The cheapest universal joint bending ``angle_deg`` and rated for the
    safety factor times ``peak`` (N m); else the closest one and what it lacks."""
    rows = catalog.rows("ujoint", ("unit_cost_eur", "unit_mass_kg", "part"))
    if not rows:
        return None, [f"{who}: the catalogue has no universal joint (kind ujoint)"]
    need = hw.safety_factor * peak
    bends = [r for r in rows if r.angle_deg >= angle_deg - 1e-9]
    good = [r for r in bends if r.rated_torque_n_m >= need - 1e-9]
    if good:
        return good[0], []
    lines = []
    if not bends:
        lines.append(f"{who}: bends {angle_deg:.1f} deg between its shafts; the largest catalogue universal "
                     f"joint angle is {max(float(r.angle_deg) for r in rows):g} deg")
    best = max(bends or rows, key=lambda r: (float(r.rated_torque_n_m), -float(r.unit_cost_eur)))
    if best.rated_torque_n_m < need - 1e-9:
        lines.append(f"{who}: must carry {need:.2f} N m about the upper link's long axis (peak {peak:.2f} N m x "
                     f"safety factor {hw.safety_factor:g}); the strongest catalogue universal joint, {best.part}, "
                     f"is rated {float(best.rated_torque_n_m):g} N m")
    return best, lines


# --------------------------------------------------------------------------- #
# Sizing
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class _Motion:
    """Every frame of every trial: angles q and filtered speeds qdot, (T, n_angles), rad and rad/s."""

    q: np.ndarray
    qdot: np.ndarray


def _motion(chain: SpatialChain, trials: Sequence[tuple[np.ndarray, float]], hw: HardwareSpec) -> _Motion:
    k = chain.structure.n_angles
    qs = [np.asarray(q, float) for q, _ in trials]
    for q in qs:
        if q.ndim != 2 or q.shape[1] != k:
            raise ValueError(f"a trial's angles are {q.shape}; expected (n_frames, {k})")
    if not sum(len(q) for q in qs):
        raise ValueError("no frames to size the actuators for")
    speeds = [joint_speed(q, float(rate), hw.speed_cutoff_hz) for q, (_, rate) in zip(qs, trials)]
    return _Motion(np.concatenate(qs), np.concatenate(speeds))


def _range(q: np.ndarray) -> tuple[float, float]:
    return float(np.rad2deg(q.min())), float(np.rad2deg(q.max()))


def _cylinder_axis(joint: str, site: str, axis: str, q: np.ndarray, qdot: np.ndarray, tau: np.ndarray,
                   upper_link_m: float, catalog: Catalog, hw: HardwareSpec) -> tuple[AxisSizing, float]:
    """A bend axis sized by the planar rules; the sizing and the actuator set's mass, kg."""
    need = _Need(float(q.min()), float(q.max()), q, qdot, tau, upper_link_m)
    s = _size_joint(joint, site, need, catalog, hw)
    i = int(np.argmax(np.abs(tau)))
    against = s.force_available_n[1 if tau[i] > 0 else 0]  # gravity pulls positive: the negative side holds it
    sec2 = 1.0 / np.cos(np.clip(q[i], -MAX_LEVER_ANGLE_RAD, MAX_LEVER_ANGLE_RAD)) ** 2
    sized = AxisSizing(
        joint=joint, site=site, axis=axis, mechanism="cylinder", part=str(s.cylinder.part) if s.ok else "",
        lever_mm=float(s.lever.lever_arm_mm), stroke_needed_mm=s.stroke_needed_m * 1000,
        stroke_mm=float(s.cylinder.stroke_mm), torque_needed_n_m=hw.safety_factor * float(np.abs(tau[i])),
        torque_available_n_m=float(against * s.lever_arm_m * sec2), range_needed_deg=_range(q),
        speed_peak_deg_s=float(np.rad2deg(s.peak_speed_rad_s)), needs_met=s.ok,
        parts=tuple(str(p.part) for p in (s.lever, s.cylinder, s.guide, s.damper) if "part" in p),
        shortfalls=_axis_lines(s.shortfalls, joint, site, axis))
    return sized, actuator_set_kg(s, catalog)


def _rotary_axis(joint: str, site: str, q: np.ndarray, qdot: np.ndarray, tau: np.ndarray, catalog: Catalog,
                 hw: HardwareSpec) -> tuple[AxisSizing, float]:
    """The twist axis's rotary actuator; the sizing and its mass, kg."""
    lo, hi = _range(q)
    peak = float(np.abs(tau).max())
    row, lines = _pick_rotary(_who(joint, site, "twist axis"), peak, hi - lo, catalog, hw)
    found = row is not None
    sized = AxisSizing(
        joint=joint, site=site, axis="twist", mechanism="rotary", part=str(row.part) if found and not lines else "",
        lever_mm=None, stroke_needed_mm=None, stroke_mm=None, torque_needed_n_m=hw.safety_factor * peak,
        torque_available_n_m=_rotary_torque_n_m(row, hw) if found else 0.0, range_needed_deg=(lo, hi),
        speed_peak_deg_s=float(np.rad2deg(np.abs(qdot).max())), needs_met=not lines,
        parts=(str(row.part),) if found else (), shortfalls=tuple(lines))
    return sized, float(row.unit_mass_kg) if row is not None else 0.0


def _module(joint: str, site: str, axes: tuple[str, ...], q: np.ndarray, long: np.ndarray, catalog: Catalog,
            hw: HardwareSpec) -> tuple[JointModule, pd.Series | None]:
    """The joint's module (``q`` its angles (T, len(axes)), ``long`` the
    long-axis moment (T,)): a universal joint is chosen for two bend axes."""
    bends = [i for i, a in enumerate(axes) if a in BEND_AXES]
    cos = np.prod(np.cos(q[:, bends]), axis=1) if bends else np.ones(len(q))
    angle = float(np.rad2deg(np.arccos(np.clip(cos, -1.0, 1.0)).max()))
    peak = float(np.abs(long).max())
    if len(bends) < 2:
        return JointModule(joint, site, axes, "pin" if bends else "", "", hw.safety_factor * peak, 0.0, angle,
                           True), None
    row, lines = _pick_ujoint(_who(joint, site, "universal joint"), peak, angle, catalog, hw)
    module = JointModule(joint, site, axes, "ujoint", str(row.part) if row is not None and not lines else "",
                         hw.safety_factor * peak, float(row.rated_torque_n_m) if row is not None else 0.0, angle,
                         not lines, (str(row.part),) if row is not None else (), tuple(lines))
    return module, row


def _size_one(chain: SpatialChain, j: int, names: tuple[str, str], motion: _Motion, tau: np.ndarray,
              long: np.ndarray, upper_link_m: float, catalog: Catalog,
              hw: HardwareSpec) -> tuple[JointModule, tuple[AxisSizing, ...], float, float]:
    """Joint j's module and axes, and the hardware kg on its lower and upper link."""
    joint, site = names
    s = chain.structure
    idx = np.flatnonzero(s.angle_joint == j)
    axes = s.axes[j]
    module, ujoint = _module(joint, site, axes, motion.q[:, idx], long[:, j], catalog, hw)
    lower, upper = _module_kg(axes, ujoint, catalog), 0.0
    sized = []
    for k in idx:
        q, qdot, t = motion.q[:, k], motion.qdot[:, k], tau[:, k]
        if s.angle_axis[k] == "twist":
            axis, kg = _rotary_axis(joint, site, q, qdot, t, catalog, hw)
            upper += kg
        else:
            axis, kg = _cylinder_axis(joint, site, s.angle_axis[k], q, qdot, t, upper_link_m, catalog, hw)
            lower += kg
        sized.append(axis)
    return module, tuple(sized), lower, upper


def size_spatial(chain: SpatialChain, trials: Sequence[tuple[np.ndarray, float]], hw: HardwareSpec,
                 catalog: Catalog, joint_names: Sequence[str], sites: Sequence[str]) -> SpatialSizing:
    """Size every joint axis, top joint first (each joint carries the
    hardware above it), over every frame of every trial.

    ``trials``: per trial its angles q (n_frames, n_angles), rad, and its
    frame rate, Hz. ``joint_names`` (e.g. "J1") and ``sites`` (the marker
    each joint sits above) name the joints in the results."""
    n = chain.n_joints
    if len(joint_names) != n or len(sites) != n:
        raise ValueError(f"{len(joint_names)} joint names and {len(sites)} sites for {n} joints")
    motion = _motion(chain, trials, hw)
    links = _links(chain, joint_names)
    base = _structure_masses(links, catalog, hw)
    upper_links = links.link_lengths_m[1:]
    lower_kg, upper_kg = np.zeros(n), np.zeros(n)
    modules: list[JointModule | None] = [None] * n
    axes: list[tuple[AxisSizing, ...]] = [()] * n
    for j in range(n - 1, -1, -1):
        masses = base + _hardware_masses(links, joint_names, lower_kg, upper_kg)
        tau, long = _moments(chain, motion.q, masses, long_axes=True)
        modules[j], axes[j], lower_kg[j], upper_kg[j] = _size_one(
            chain, j, (joint_names[j], sites[j]), motion, tau, long, float(upper_links[j]), catalog, hw)
    masses = base + _hardware_masses(links, joint_names, lower_kg, upper_kg)
    kg, com = _link_masses(links, masses)
    done = tuple(m for m in modules if m is not None)
    flat = tuple(a for group in axes for a in group)
    lines = tuple(x for m, group in zip(done, axes) for x in m.shortfalls + tuple(y for a in group
                                                                                   for y in a.shortfalls))
    return SpatialSizing(flat, kg, com, payload_kg(links, hw), lines, done, tuple(masses))


# --------------------------------------------------------------------------- #
# Bill of materials and the axis table
# --------------------------------------------------------------------------- #
def _line(where: str, part: pd.Series, qty: float, cut_mm: float | None = None, ok: bool = True) -> dict:
    """One BOM line in the planar BOM's format (a cut extrusion priced by length)."""
    if cut_mm is not None:
        unit_mass = float(part.mass_per_m_kg) * cut_mm / 1000
        unit_cost = float(part.cost_per_m_eur) * cut_mm / 1000
    else:
        unit_mass, unit_cost = float(part.unit_mass_kg), float(part.unit_cost_eur)
    return {"where": where, "kind": part.kind, "part": part.part, "description": part.description,
            "quantity": int(qty), "cut_length_mm": round(cut_mm, 1) if cut_mm is not None else np.nan,
            "unit_mass_kg": round(unit_mass, 5), "unit_cost_eur": round(unit_cost, 2),
            "total_mass_kg": round(unit_mass * qty, 5), "total_cost_eur": round(unit_cost * qty, 2),
            "meets_needs": bool(ok)}


def _kind_lines(where: str, catalog: Catalog, kind: str, times: int, ok: bool) -> list[dict]:
    """Every part of a per-joint kind, ``times`` its quantity per joint."""
    return [_line(where, part, part.qty_per_joint * times, ok=ok) for _, part in catalog.of(kind).iterrows()]


def _part_row(catalog: Catalog, part: str) -> pd.Series:
    return catalog.table[catalog.table["part"] == part].iloc[0]


def _joint_lines(module: JointModule, axes: Sequence[AxisSizing], catalog: Catalog) -> list[dict]:
    """A joint's module (brackets, pins or universal joint) and each axis's actuator set."""
    where = f"{module.joint} ({module.site})"
    ok = module.needs_met and all(a.needs_met for a in axes)
    rows = _kind_lines(where, catalog, "bracket", 1, ok)
    pins = _pins(module.axes)
    if pins:
        rows += [r for kind in _MODULE_KINDS if kind != "bracket" for r in _kind_lines(where, catalog, kind, pins, ok)]
    rows += [_line(where, _part_row(catalog, p), 1, ok=module.needs_met) for p in module.parts]
    for a in axes:
        here = f"{where} {a.axis}"
        rows += [_line(here, _part_row(catalog, p), 1, ok=a.needs_met) for p in a.parts]
        rows += [r for kind in _PER_JOINT_KINDS for r in _kind_lines(here, catalog, kind, 1, a.needs_met)]
    return rows


def bom_lines(chain: SpatialChain, sizing: SpatialSizing, hw: HardwareSpec, catalog: Catalog) -> pd.DataFrame:
    """One line per part and place, in the planar BOM's columns: each joint's
    module, each axis's actuator set (with its fittings, valve and
    fasteners, ``where`` naming the axis) and the extrusion cuts."""
    rows = []
    for module in sizing.modules:
        rows += _joint_lines(module, [a for a in sizing.axes if a.joint == module.joint], catalog)
    links = _links(chain, [m.joint for m in sizing.modules])
    ext = catalog.of("extrusion").iloc[0]
    for (start, end, _, _), cut in zip(links.link_ends, cut_lengths_m(links, hw)):
        if cut > 0:
            rows.append(_line(f"link {start}-{end}", ext, 1, cut_mm=cut * 1000))
    return pd.DataFrame(rows, columns=list(BOM_COLUMNS))


def axis_table(sizing: SpatialSizing) -> pd.DataFrame:
    """One row per joint axis: its actuator, what it must and can do; mm, deg and N m."""

    def mm(x: float | None) -> float:
        return round(x, 2) if x is not None else np.nan

    rows = [{
        "joint": a.joint, "above_marker": a.site, "axis": a.axis, "mechanism": a.mechanism, "part": a.part,
        "lever_mm": mm(a.lever_mm), "stroke_needed_mm": mm(a.stroke_needed_mm), "stroke_mm": mm(a.stroke_mm),
        "torque_needed_n_m": round(a.torque_needed_n_m, 3), "torque_available_n_m": round(a.torque_available_n_m, 3),
        "range_needed_deg": f"{a.range_needed_deg[0]:.1f}..{a.range_needed_deg[1]:.1f}",
        "speed_peak_deg_s": round(a.speed_peak_deg_s, 1), "meets_needs": a.needs_met,
    } for a in sizing.axes]
    return pd.DataFrame(rows)
