"""Robot descriptions and motion files of a sized design.

* ``robot.urdf`` (ROS), ``robot.xml`` (MuJoCo MJCF) and ``robot.osim``
  (OpenSim 4): revolute joints with the design's limits, effort and velocity
  from the actuator sizing, link geometry and masses from the mass model, and
  the virtual markers (fixed frames in URDF, sites in MJCF, markers in OpenSim).
* ``trajectories/<trial>.csv``: time, joint angles and rod positions, so the
  prototype can replay each fitted motion.

Frames. URDF and MJCF use z up: the sagittal (x forward, y up) point
``(x, y)`` is ``(x, 0, y)`` and flexion is a positive turn about +y.
OpenSim uses y up: ``(x, y)`` is ``(x, y, 0)`` and each pin joint's frames are
turned half a turn about x so that flexion is a positive coordinate.
Every body's frame sits on its joint axis, parallel to the world's in the
rest posture (the base's on the base marker).

The XML files are written with :mod:`xml.etree`; OpenSim itself cannot be
imported beside CasADi, and the tests load every file with its real client
(yourdfpy, mujoco, opensim).
"""

from __future__ import annotations

import datetime
import re
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from spinedesign.files.transaction import OutputSet
from spinedesign.robot.sizing import Sizing, bom_lines, bom_summary, cut_lengths_m, joint_table
from spinedesign.files.names import csv_frame, file_stem, model_name, text_cells
from spinedesign.robot.description import Robot
from spinedesign.outputs.sheet import PLOT_FILES, build_spec, cut_table

_EXTRUSION_SIDE_M = 0.02  # 20x20 T-slot
_INERTIA_FLOOR = 1e-7  # kg m^2 on each principal axis, keeps every body's inertia positive definite


@dataclass(frozen=True)
class BodyMass:
    """One body's mass (kg), centre of mass (body frame, sagittal, m) and
    inertia about it (kg m^2, in the z-up axes)."""

    kg: float
    com: np.ndarray  # (2,)
    inertia: np.ndarray  # (3, 3) about the COM, axes of the z-up frame


def _origin(robot: Robot, a: int) -> np.ndarray:
    """The body frame origin of link a (0 = base) in the rest posture, m."""
    return np.zeros(2) if a == 0 else robot.centres[a - 1]


def body_masses(robot: Robot, sizing: Sizing) -> list[BodyMass]:
    """Lump the mass model per body: mass, COM and inertia (point masses, the
    extrusion as a thin rod, plus a small floor)."""
    cuts = cut_lengths_m(robot, sizing.hardware)
    out = []
    for a in range(robot.n_joints + 1):
        own = [m for m in sizing.masses if m.link == a]
        kg = sum(m.kg for m in own)
        o = _origin(robot, a)
        pts = np.array([m.point - o for m in own]) if own else np.zeros((0, 2))
        w = np.array([m.kg for m in own])
        com = (w[:, None] * pts).sum(0) / kg if kg > 0 else np.zeros(2)
        inertia = np.eye(3) * _INERTIA_FLOOR
        for m, p in zip(own, pts):
            r = _z_up(p - com)
            inertia += m.kg * (np.dot(r, r) * np.eye(3) - np.outer(r, r))
        start, end, p0, p1 = robot.link_ends[a]
        rod_kg = next((m.kg for m in own if m.name.startswith("extrusion")), 0.0)
        if rod_kg > 0 and cuts[a] > 0:
            u = _z_up((p1 - p0) / max(np.linalg.norm(p1 - p0), 1e-12))
            inertia += rod_kg * cuts[a] ** 2 / 12 * (np.eye(3) - np.outer(u, u))
        out.append(BodyMass(float(kg), com, inertia))
    return out


def _z_up(p: np.ndarray) -> np.ndarray:
    return np.array([p[0], 0.0, p[1]])


def _y_up(p: np.ndarray) -> np.ndarray:
    return np.array([p[0], p[1], 0.0])


def _f(values) -> str:
    return " ".join(f"{float(v):.9g}" for v in np.atleast_1d(values))


def _segment_pitch(p0: np.ndarray, p1: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Midpoint, length and the pitch (about +y, z-up) that points a z-axis box along p0->p1."""
    d = p1 - p0
    return (p0 + p1) / 2, float(np.linalg.norm(d)), float(np.arctan2(d[0], d[1]))


def _marker_names(robot: Robot) -> list[str]:
    """The markers' model names, unique: a design whose names clean to one is
    refused when it is read (:func:`.robot.design_from_dict`)."""
    return [model_name(m) for m in robot.marker_names]


def _xml_bytes(root: ET.Element) -> bytes:
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="utf-8", xml_declaration=True) + b"\n"


def _link_segment(robot: Robot, a: int) -> tuple[np.ndarray, np.ndarray]:
    """The link's extrusion ends in its own body frame."""
    _, _, p0, p1 = robot.link_ends[a]
    o = _origin(robot, a)
    return p0 - o, p1 - o


def _joint_limits(robot: Robot, sizing: Sizing, j: int) -> tuple[float, float]:
    """The joint's allowed range, narrowed to what its stroke reaches."""
    lo, hi = robot.allowed_rad[j]
    mlo, mhi = sizing.joints[j].mechanical_range_rad
    return max(float(lo), mlo), min(float(hi), mhi)


def _joint_damping(sizing: Sizing, j: int) -> float:
    """The parallel damper as joint damping at q = 0, N m s/rad."""
    s = sizing.joints[j]
    c = float(s.damper.get("damping_n_s_per_m", 0.0))
    return c * s.lever_arm_m ** 2


# --------------------------------------------------------------------------- #
# URDF
# --------------------------------------------------------------------------- #
def urdf_bytes(robot: Robot, sizing: Sizing) -> bytes:
    """The robot as URDF (z up, metres, radians)."""
    root = ET.Element("robot", name=model_name(f"spinedesign_{robot.study}"))
    ET.SubElement(ET.SubElement(root, "material", name="aluminium"), "color", rgba="0.75 0.76 0.78 1")
    bodies = body_masses(robot, sizing)
    names = ["base_link"] + [f"link_{a}" for a in range(1, robot.n_joints + 1)]
    for a, name in enumerate(names):
        link = ET.SubElement(root, "link", name=name)
        b = bodies[a]
        inertial = ET.SubElement(link, "inertial")
        ET.SubElement(inertial, "origin", xyz=_f(_z_up(b.com)), rpy="0 0 0")
        ET.SubElement(inertial, "mass", value=f"{max(b.kg, 1e-6):.9g}")
        i = b.inertia
        ET.SubElement(inertial, "inertia", ixx=f"{i[0, 0]:.9g}", ixy=f"{i[0, 1]:.9g}", ixz=f"{i[0, 2]:.9g}",
                      iyy=f"{i[1, 1]:.9g}", iyz=f"{i[1, 2]:.9g}", izz=f"{i[2, 2]:.9g}")
        p0, p1 = _link_segment(robot, a)
        mid, length, pitch = _segment_pitch(p0, p1)
        if length > 1e-6:
            for tag in ("visual", "collision"):
                el = ET.SubElement(link, tag)
                ET.SubElement(el, "origin", xyz=_f(_z_up(mid)), rpy=f"0 {pitch:.9g} 0")
                ET.SubElement(ET.SubElement(el, "geometry"), "box",
                              size=_f([_EXTRUSION_SIDE_M, _EXTRUSION_SIDE_M, length]))
                if tag == "visual":
                    ET.SubElement(el, "material", name="aluminium")
    for j in range(robot.n_joints):
        s = sizing.joints[j]
        joint = ET.SubElement(root, "joint", name=s.joint, type="revolute")
        ET.SubElement(joint, "parent", link=names[j])
        ET.SubElement(joint, "child", link=names[j + 1])
        ET.SubElement(joint, "origin", xyz=_f(_z_up(robot.centres[j] - _origin(robot, j))), rpy="0 0 0")
        ET.SubElement(joint, "axis", xyz="0 1 0")
        lo, hi = _joint_limits(robot, sizing, j)
        ET.SubElement(joint, "limit", lower=f"{lo:.9g}", upper=f"{hi:.9g}", effort=f"{s.effort_nm:.6g}",
                      velocity=f"{s.velocity_rad_s:.6g}")
        ET.SubElement(joint, "dynamics", damping=f"{_joint_damping(sizing, j):.6g}", friction="0")
    for i, marker in enumerate(_marker_names(robot)):
        a = int(robot.structure.link_of_marker[i])
        ET.SubElement(root, "link", name=f"marker_{marker}")
        fixed = ET.SubElement(root, "joint", name=f"marker_{marker}_fixed", type="fixed")
        ET.SubElement(fixed, "parent", link=names[a])
        ET.SubElement(fixed, "child", link=f"marker_{marker}")
        ET.SubElement(fixed, "origin", xyz=_f(_z_up(robot.markers[i] - _origin(robot, a))), rpy="0 0 0")
    return _xml_bytes(root)


# --------------------------------------------------------------------------- #
# MJCF
# --------------------------------------------------------------------------- #
def mjcf_bytes(robot: Robot, sizing: Sizing) -> bytes:
    """The robot as MuJoCo MJCF (z up, radians), one motor per joint limited
    to the actuator's effort, markers as sites."""
    root = ET.Element("mujoco", model=model_name(f"spinedesign_{robot.study}"))
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    ET.SubElement(root, "option", gravity="0 0 -9.80665", timestep="0.002", integrator="implicitfast")
    default = ET.SubElement(root, "default")
    ET.SubElement(default, "geom", type="box", rgba="0.75 0.76 0.78 1", contype="0", conaffinity="0")
    ET.SubElement(default, "site", size="0.006", rgba="0.1 0.1 0.1 1")
    world = ET.SubElement(root, "worldbody")
    ET.SubElement(world, "light", pos="0 -1.5 1.5", dir="0 1 -1")
    bodies = body_masses(robot, sizing)
    sites = _marker_names(robot)
    parent = world
    for a in range(robot.n_joints + 1):
        pos = _origin(robot, a) - (_origin(robot, a - 1) if a > 0 else np.zeros(2))
        body = ET.SubElement(parent, "body", name="base" if a == 0 else f"link_{a}", pos=_f(_z_up(pos)))
        if a > 0:
            j = a - 1
            s = sizing.joints[j]
            lo, hi = _joint_limits(robot, sizing, j)
            ET.SubElement(body, "joint", name=s.joint, type="hinge", axis="0 1 0", range=f"{lo:.9g} {hi:.9g}",
                          damping=f"{_joint_damping(sizing, j):.6g}",
                          actuatorfrcrange=f"{-s.effort_nm:.6g} {s.effort_nm:.6g}")
        b = bodies[a]
        i = b.inertia
        ET.SubElement(body, "inertial", pos=_f(_z_up(b.com)), mass=f"{max(b.kg, 1e-6):.9g}",
                      fullinertia=_f([i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]]))
        p0, p1 = _link_segment(robot, a)
        mid, length, pitch = _segment_pitch(p0, p1)
        if length > 1e-6:
            ET.SubElement(body, "geom", name=f"extrusion_{a}", pos=_f(_z_up(mid)), euler=f"0 {pitch:.9g} 0",
                          size=_f([_EXTRUSION_SIDE_M / 2, _EXTRUSION_SIDE_M / 2, length / 2]), mass="0")
        for i_m, marker in enumerate(sites):
            if int(robot.structure.link_of_marker[i_m]) == a:
                ET.SubElement(body, "site", name=marker, pos=_f(_z_up(robot.markers[i_m] - _origin(robot, a))))
        parent = body
    actuators = ET.SubElement(root, "actuator")
    for s in sizing.joints:
        ET.SubElement(actuators, "motor", name=f"{s.joint}_cylinder", joint=s.joint, gear="1",
                      ctrlrange=f"{-s.effort_nm:.6g} {s.effort_nm:.6g}")
    return _xml_bytes(root)


# --------------------------------------------------------------------------- #
# OpenSim
# --------------------------------------------------------------------------- #
def _sub(parent: ET.Element, tag: str, text: str | None = None, **attrs: str) -> ET.Element:
    el = ET.SubElement(parent, tag, **attrs)
    if text is not None:
        el.text = text
    return el


def _offset_frame(parent: ET.Element, name: str, socket: str, translation: np.ndarray) -> None:
    frame = _sub(parent, "PhysicalOffsetFrame", name=name)
    _sub(frame, "socket_parent", socket)
    _sub(frame, "translation", _f(translation))
    _sub(frame, "orientation", _f([np.pi, 0.0, 0.0]))  # z turned over: flexion is a positive pin angle


def osim_bytes(robot: Robot, sizing: Sizing) -> bytes:
    """The robot as an OpenSim 4 model (y up, metres): bodies with the mass
    model, pin joints with clamped ranges, a marker set of the virtual markers."""
    doc = ET.Element("OpenSimDocument", Version="40000")
    model = _sub(doc, "Model", name=model_name(f"spinedesign_{robot.study}"))
    _sub(model, "credits", "spinedesign")
    _sub(model, "length_units", "meters")
    _sub(model, "force_units", "N")
    _sub(model, "gravity", "0 -9.80665 0")
    _sub(model, "Ground", name="ground")
    bodies = body_masses(robot, sizing)
    bodyset = _sub(_sub(model, "BodySet", name="bodyset"), "objects")
    names = ["base"] + [f"link_{a}" for a in range(1, robot.n_joints + 1)]
    for a, name in enumerate(names):
        b = bodies[a]
        body = _sub(bodyset, "Body", name=name)
        _sub(body, "mass", f"{max(b.kg, 1e-6):.9g}")
        _sub(body, "mass_center", _f(_y_up(b.com)))
        i = _z_up_to_y_up(b.inertia)
        _sub(body, "inertia", _f([i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]]))
    joints = _sub(_sub(model, "JointSet", name="jointset"), "objects")
    weld = _sub(joints, "WeldJoint", name="base_weld")
    _sub(weld, "socket_parent_frame", "/ground")
    _sub(weld, "socket_child_frame", "/bodyset/base")
    for j in range(robot.n_joints):
        s = sizing.joints[j]
        parent, child = names[j], names[j + 1]
        pin = _sub(joints, "PinJoint", name=s.joint)
        _sub(pin, "socket_parent_frame", f"{parent}_offset")
        _sub(pin, "socket_child_frame", f"{child}_offset")
        coords = _sub(pin, "coordinates")
        coord = _sub(coords, "Coordinate", name=f"{s.joint}_flexion")
        lo, hi = _joint_limits(robot, sizing, j)
        _sub(coord, "default_value", "0")
        _sub(coord, "range", f"{lo:.9g} {hi:.9g}")
        _sub(coord, "clamped", "true")
        frames = _sub(pin, "frames")
        _offset_frame(frames, f"{parent}_offset", f"/bodyset/{parent}",
                      _y_up(robot.centres[j] - _origin(robot, j)))
        _offset_frame(frames, f"{child}_offset", f"/bodyset/{child}", np.zeros(3))
    markers = _sub(_sub(model, "MarkerSet", name="markerset"), "objects")
    for i, name in enumerate(_marker_names(robot)):
        a = int(robot.structure.link_of_marker[i])
        marker = _sub(markers, "Marker", name=name)
        _sub(marker, "socket_parent_frame", f"/bodyset/{names[a]}")
        _sub(marker, "location", _f(_y_up(robot.markers[i] - _origin(robot, a))))
        _sub(marker, "fixed", "true")
    return _xml_bytes(doc)


def _z_up_to_y_up(i: np.ndarray) -> np.ndarray:
    """An inertia tensor in the z-up axes (x, y=-normal, z=up) rewritten in the
    y-up axes (x, y=up, z=normal)."""
    m = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # y_up = m @ z_up
    return m @ i @ m.T


# --------------------------------------------------------------------------- #
# Motion files
# --------------------------------------------------------------------------- #
def trajectory_table(robot: Robot, sizing: Sizing, trial: int) -> pd.DataFrame:
    """One trial's replay table: time_s, each joint's angle (deg) and its
    cylinder's rod position (mm from fully retracted)."""
    m = robot.motions[trial]
    out = {"time_s": np.round(m.time_s, 6)}
    for j, s in enumerate(sizing.joints):
        out[f"{s.joint}_angle_deg"] = np.round(np.rad2deg(m.q[:, j]), 6)
    for j, s in enumerate(sizing.joints):
        out[f"{s.joint}_rod_mm"] = np.round(s.rod_position_m(m.q[:, j]) * 1000, 4)
    return pd.DataFrame(out)


def trajectory_file_name(trial: str) -> str:
    """The replay table's file name in ``trajectories/`` (see :func:`.names.file_stem`)."""
    return f"{file_stem(trial)}.csv"


# --------------------------------------------------------------------------- #
# Writing the outputs
# --------------------------------------------------------------------------- #
#: What each export kind writes ("trajectories" is a folder).
EXPORT_FILES: dict[str, tuple[str, ...]] = {
    "spec": ("spec.md", "spec.html") + PLOT_FILES,
    "bom": ("bom.csv", "bom.xlsx"),
    "links": ("links.csv",),
    "urdf": ("robot.urdf",),
    "mjcf": ("robot.xml",),
    "osim": ("robot.osim",),
    "trajectories": ("trajectories",),
}
EXPORT_KINDS = tuple(EXPORT_FILES) + ("all",)


def export_names(kinds: list[str] | tuple[str, ...]) -> list[str]:
    """The files (and folder) that ``kinds`` write, in a fixed order."""
    chosen = list(EXPORT_FILES) if "all" in kinds else [k for k in EXPORT_FILES if k in kinds]
    return [name for k in chosen for name in EXPORT_FILES[k]]


def _render(kind: str, robot: Robot, sizing: Sizing, scratch: Path) -> None:
    if kind == "spec":
        sheet = build_spec(robot, sizing)
        (scratch / "spec.md").write_text(sheet.markdown + "\n", encoding="utf-8")
        (scratch / "spec.html").write_text(sheet.html(), encoding="utf-8")
        for name, png in sheet.plots.items():
            (scratch / name).write_bytes(png)
    elif kind == "bom":
        lines = bom_lines(robot, sizing)
        csv_frame(lines).to_csv(scratch / "bom.csv", index=False)
        sheets = {"bom": lines, "summary": bom_summary(lines), "joints": joint_table(robot, sizing),
                  "links": cut_table(robot, sizing), "mass_model": mass_table(robot, sizing)}
        _write_xlsx(scratch / "bom.xlsx", sheets)
    elif kind == "links":
        csv_frame(cut_table(robot, sizing)).to_csv(scratch / "links.csv", index=False)
    elif kind == "urdf":
        (scratch / "robot.urdf").write_bytes(urdf_bytes(robot, sizing))
    elif kind == "mjcf":
        (scratch / "robot.xml").write_bytes(mjcf_bytes(robot, sizing))
    elif kind == "osim":
        (scratch / "robot.osim").write_bytes(osim_bytes(robot, sizing))
    elif kind == "trajectories":
        folder = scratch / "trajectories"
        folder.mkdir()
        names = [trajectory_file_name(m.trial) for m in robot.motions]
        for k, name in enumerate(names):
            csv_frame(trajectory_table(robot, sizing, k)).to_csv(folder / name, index=False)
    else:  # pragma: no cover - kinds are checked by the caller
        raise ValueError(kind)


def mass_table(robot: Robot, sizing: Sizing) -> pd.DataFrame:
    """The mass model: every lumped mass, its link and rest position (mm)."""
    names = ["base"] + [f"link_{a}" for a in range(1, robot.n_joints + 1)]
    return pd.DataFrame([{"mass": m.name, "kg": round(m.kg, 5), "link": names[m.link],
                          "x_mm": round(float(m.point[0]) * 1000, 2), "y_mm": round(float(m.point[1]) * 1000, 2)}
                         for m in sizing.masses])


def _write_xlsx(path: Path, sheets: dict[str, pd.DataFrame]) -> None:
    """An .xlsx workbook with fixed timestamps, so that the same design gives the same bytes."""
    fixed = datetime.datetime(2000, 1, 1)
    raw = path.with_suffix(".raw.xlsx")
    with pd.ExcelWriter(raw, engine="openpyxl") as writer:
        for name, df in sheets.items():
            df.to_excel(writer, sheet_name=name, index=False)
        text_cells(writer.book)  # a marker named "=HYPERLINK(...)" stays text, never a live formula
        writer.book.properties.created = fixed
        writer.book.properties.modified = fixed
    with zipfile.ZipFile(raw) as src, zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            data = src.read(info.filename)
            if info.filename == "docProps/core.xml":
                data = re.sub(rb"<dcterms:(created|modified)([^>]*)>[^<]*<",
                              rb"<dcterms:\1\2>2000-01-01T00:00:00Z<", data)
            dst.writestr(zipfile.ZipInfo(info.filename, date_time=(2000, 1, 1, 0, 0, 0)), data,
                         compress_type=zipfile.ZIP_DEFLATED)
    raw.unlink()


def render_exports(robot: Robot, sizing: Sizing, kinds: list[str] | tuple[str, ...], folder: Path) -> None:
    """Render ``kinds`` (or ``all``) into ``folder``."""
    chosen = list(EXPORT_FILES) if "all" in kinds else [k for k in EXPORT_FILES if k in kinds]
    for kind in chosen:
        _render(kind, robot, sizing, folder)


def write_exports(robot: Robot, sizing: Sizing, kinds: list[str] | tuple[str, ...], out: Path,
                  force: bool = False) -> list[Path]:
    """Write ``kinds`` into ``out`` as one set (see :mod:`spinedesign.files.transaction`)."""
    with OutputSet(out, export_names(kinds), force) as outputs:
        render_exports(robot, sizing, kinds, outputs.scratch)
        return outputs.commit()
