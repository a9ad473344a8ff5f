"""The manufacturing outputs of a sized 3D design.

The 3D counterpart of :func:`spinedesign.outputs.exports.render_exports`:
:func:`render_spatial_exports` writes, per export kind, the files of
:data:`~spinedesign.outputs.exports.EXPORT_FILES` (the same names, so the
output transaction admits them; the spec writes two of the four plots):

* ``spec``: ``spec.md`` and a self-contained ``spec.html`` (the planar
  sheet's :class:`~spinedesign.outputs.sheet.SpecSheet`), with
  ``spec_robot.png`` (three views of postures of the first trial) and
  ``spec_angles.png`` (every angle over every trial);
* ``bom``: ``bom.csv`` and ``bom.xlsx`` (sheets bom, summary, axes, links, masses);
* ``links``: ``links.csv`` (link, kind, from, to, length_mm, markers);
* ``urdf``, ``mjcf``, ``osim``: ``robot.urdf``, ``robot.xml``, ``robot.osim``
  (:mod:`.spatial_exports`: one revolute joint per axis, limits the allowed
  ranges, link masses and centres of mass from the sizing, each cylinder
  axis damped by its damper);
* ``trajectories``: ``trajectories/<trial>.csv``, time and every angle in degrees.

Body coordinates: x forward, y up, z to the subject's right, relative to the
base marker; mm, degrees and N m in the tables. Nothing depends on the clock:
the same design gives the same bytes.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from spinedesign import __version__
from spinedesign.dimension.spine import link_kind
from spinedesign.files.names import csv_frame, markdown_code, markdown_text, plot_text
from spinedesign.files.transaction import OutputSet
from spinedesign.kinematics.spatial import AXES
from spinedesign.outputs.exports import EXPORT_FILES, _write_xlsx, export_names, trajectory_file_name
from spinedesign.outputs.sheet import SpecSheet, _names, _png, _table, _text_table
from spinedesign.outputs.spatial_exports import SpatialModel, mjcf_bytes, osim_bytes, trajectory_table, urdf_bytes
from spinedesign.outputs.spatial_views import views_figure
from spinedesign.robot.description import speed_method
from spinedesign.robot.sizing import Catalog, bom_summary, cut_lengths_m, load_catalog
from spinedesign.robot.spatial import SpatialRobot
from spinedesign.robot.spatial_sizing import AxisSizing, JointModule, SpatialSizing, axis_table, bom_lines
from spinedesign.study.problem import HardwareSpec

#: The plots the 3D sheet writes (names of :data:`~spinedesign.outputs.sheet.PLOT_FILES`).
SPATIAL_PLOT_FILES = ("spec_robot.png", "spec_angles.png")

_MECHANISMS = {
    "cylinder": "pneumatic cylinder on a lever",
    "rotary": "pneumatic rotary actuator",
}


# --------------------------------------------------------------------------- #
# Models and tables
# --------------------------------------------------------------------------- #
def axis_damping(sizing: SpatialSizing, catalog: Catalog) -> np.ndarray:
    """Each angle's joint damping, (n_angles,), N m s/rad: a cylinder axis's
    parallel damper as joint damping at q = 0, ``c r^2`` (c the damper's
    N s/m, r the lever arm, m; as the planar exports); a rotary axis, or a
    cylinder axis without a damper, 0."""
    dampers = catalog.of("damper").set_index("part")
    out = np.zeros(len(sizing.axes))
    for k, a in enumerate(sizing.axes):
        found = [p for p in a.parts if p in dampers.index]
        if a.mechanism == "cylinder" and found and a.lever_mm is not None:
            c = float(dampers.loc[found[0], "damping_n_s_per_m"])
            out[k] = (c if np.isfinite(c) else 0.0) * (a.lever_mm / 1000) ** 2
    return out


def spatial_model(robot: SpatialRobot, sizing: SpatialSizing, catalog: Catalog) -> SpatialModel:
    """The model files' description of the robot: its chain and names, the
    allowed ranges as limits, the sizing's link masses and centres of mass
    and each axis's damping (:func:`axis_damping`)."""
    return SpatialModel(name=robot.study, chain=robot.chain, point_names=robot.point_names,
                        joint_names=robot.joint_names, lower_rad=robot.allowed_rad[:, 0].copy(),
                        upper_rad=robot.allowed_rad[:, 1].copy(), link_mass_kg=np.asarray(sizing.link_mass_kg),
                        link_com_m=np.asarray(sizing.link_com_m), damping_n_m_s=axis_damping(sizing, catalog))


def _link_points(robot: SpatialRobot, a: int) -> str:
    """The points (markers and attached points) link a carries, joined by "+"."""
    link_of = robot.structure.link_of_point
    return "+".join(name for name, k in zip(robot.point_names, link_of) if k == a)


def link_table(robot: SpatialRobot) -> pd.DataFrame:
    """``links.csv``: every link from the base up, its ends, length (mm) and
    the points it carries."""
    return pd.DataFrame([{"link": a, "kind": link_kind(a, robot.n_joints), "from": start, "to": end,
                          "length_mm": round(float(length) * 1000, 2), "markers": _link_points(robot, a)}
                         for a, ((start, end, _, _), length) in enumerate(zip(robot.link_ends, robot.link_lengths_m))])


def cut_table(robot: SpatialRobot, hw: HardwareSpec) -> pd.DataFrame:
    """The link table with each link's extrusion cut (mm), for the sheet and the workbook."""
    out = link_table(robot)
    out.insert(5, "cut_length_mm", np.round(cut_lengths_m(robot, hw) * 1000, 1))
    return out


def _link_label(a: int) -> str:
    return "base" if a == 0 else f"link_{a}"


def mass_table(sizing: SpatialSizing) -> pd.DataFrame:
    """The mass model: every lumped mass, its link and rest position (mm)."""
    return pd.DataFrame([{"mass": m.name, "kg": round(m.kg, 5), "link": _link_label(m.link),
                          **{f"{c}_mm": round(float(m.point[i]) * 1000, 2) for i, c in enumerate("xyz")}}
                         for m in sizing.masses], columns=["mass", "kg", "link", "x_mm", "y_mm", "z_mm"])


def link_mass_table(robot: SpatialRobot, sizing: SpatialSizing) -> pd.DataFrame:
    """Each link's mass (kg) and centre of mass at rest (mm), as the model files carry them."""
    com_mm = np.round(np.asarray(sizing.link_com_m, float) * 1000, 1)
    return pd.DataFrame([{"link": _link_label(a), "from": start, "to": end,
                          "mass_kg": round(float(sizing.link_mass_kg[a]), 4),
                          **{f"com_{c}_mm": float(com_mm[a, i]) for i, c in enumerate("xyz")}}
                         for a, (start, end, _, _) in enumerate(robot.link_ends)])


# --------------------------------------------------------------------------- #
# The joint table: one column per joint, one block of rows per axis
# --------------------------------------------------------------------------- #
def _deg_range(lo_hi: np.ndarray | Sequence[float]) -> str:
    lo, hi = np.rad2deg(np.asarray(lo_hi, float))
    return f"{lo:.2f}..{hi:.2f}"


def _mm(x: float | None) -> str:
    return "" if x is None else f"{x:.1f}"


def _axis_rows(axis: str, robot: SpatialRobot, sizing: SpatialSizing) -> list[dict[str, str]]:
    """The rows of one axis's block: per joint that has it, its ranges, actuator and demands."""
    rows: dict[str, list[str]] = {key: [] for key in (
        "range needed (deg)", "range allowed (deg)", "mechanism", "part", "lever (mm)", "stroke needed / stroke (mm)",
        "torque needed (N m)", "torque available (N m)", "peak speed (deg/s)", "meets needs")}
    s = robot.structure
    for j in range(robot.n_joints):
        ks = [k for k in range(robot.n_angles) if s.angle_joint[k] == j and s.angle_axis[k] == axis]
        if not ks:
            for values in rows.values():
                values.append("")
            continue
        k = ks[0]
        a: AxisSizing = sizing.axes[k]
        cells = (_deg_range(robot.needed_rad[k]), _deg_range(robot.allowed_rad[k]), _MECHANISMS[a.mechanism],
                 a.part or _closest_text(a), _mm(a.lever_mm),
                 "" if a.stroke_mm is None else f"{a.stroke_needed_mm:.1f} / {a.stroke_mm:.0f}",
                 f"{a.torque_needed_n_m:.3f}", f"{a.torque_available_n_m:.3f}", f"{a.speed_peak_deg_s:.1f}",
                 "yes" if a.needs_met else "NO")
        for values, cell in zip(rows.values(), cells):
            values.append(cell)
    # a row no joint fills (lever and stroke of a twist block) is left out
    return [{"quantity": f"{axis}: {key}", **dict(enumerate(values))} for key, values in rows.items() if any(values)]


def _closest_text(a: AxisSizing) -> str:
    """An axis no catalogue choice serves: the closest choice's parts (the BOM lists them as short)."""
    return f"none fits (closest: {', '.join(a.parts)})" if a.parts else "none fits"


def _module_text(m: JointModule) -> str:
    """The joint's module in words: its bend module, and the twist bearing a twist axis takes."""
    bend = {"ujoint": f"universal joint {m.part or 'none fits'}", "pin": "pin (axle, two bearings)",
            "": ""}[m.bend]
    twist = "twist bearing (axle, two bearings)" if "twist" in m.axes else ""
    return " + ".join(x for x in (bend, twist) if x)


def joint_sheet_table(robot: SpatialRobot, sizing: SpatialSizing) -> pd.DataFrame:
    """The sheet's joint table: column ``quantity`` then one column per joint
    (``J1 (site)``), the joint's rows (site, centre, axes, module) then one
    block of rows per axis any joint has (flexion, lateral, twist), blank for
    joints without that axis. mm, deg, N m, deg/s; text cells."""
    head = []
    c = robot.centres * 1000
    for key, values in (
            ("above marker", list(robot.site_names)),
            ("centre x, y, z (mm)", [f"{x:.1f}, {y:.1f}, {z:.1f}" for x, y, z in c]),
            ("axes", ["+".join(ax) for ax in robot.structure.axes]),
            ("module", [_module_text(m) for m in sizing.modules]),
            ("universal joint: long-axis torque needed / rated (N m)",
             [f"{m.torque_needed_n_m:.3f} / {m.torque_available_n_m:g}" if m.bend == "ujoint" else ""
              for m in sizing.modules]),
            ("universal joint: bend between shafts (deg)",
             [f"{m.angle_needed_deg:.1f}" if m.bend == "ujoint" else "" for m in sizing.modules])):
        if any(values):  # the universal joint's rows only when the design has one
            head.append({"quantity": key, **dict(enumerate(values))})
    present = [axis for axis in AXES if any(axis in ax for ax in robot.structure.axes)]
    rows = head + [r for axis in present for r in _axis_rows(axis, robot, sizing)]
    columns = {j: f"{name} ({site})" for j, (name, site) in enumerate(zip(robot.joint_names, robot.site_names))}
    return pd.DataFrame(rows).rename(columns=columns)


# --------------------------------------------------------------------------- #
# Figures
# --------------------------------------------------------------------------- #
def _skeleton(robot: SpatialRobot, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points (T, P, 3), joint centres (T, n, 3) and links (T, n + 2, 3: base
    marker, joint centres, top marker), m, for angles q (T, n_angles)."""
    points = robot.marker_positions(q)
    joints = robot.joint_positions(q)
    m = robot.structure.n_markers
    links = np.concatenate([points[:, :1], joints, points[:, m - 1:m]], axis=1)
    return points, joints, links


def view_frames(q: np.ndarray, robot: SpatialRobot) -> list[int]:
    """Frames of one trial's angles q (T, n_angles) to draw: the first (a
    trial starts at rest), the one whose top marker is farthest from its rest
    position, and the first on the way there to have moved half as far."""
    top = robot.structure.n_markers - 1
    moved = np.linalg.norm(robot.marker_positions(q)[:, top] - robot.markers[top], axis=1)
    far = int(np.argmax(moved))
    half = int(np.argmax(moved[:far + 1] >= moved[far] / 2))
    return sorted({0, half, far})


def robot_views_figure(robot: SpatialRobot) -> Figure:
    """``spec_robot.png``: the robot (links, spine, attached points, joints)
    at a few frames of the first trial (:func:`view_frames`), side, front
    and above (:func:`~spinedesign.outputs.spatial_views.views_figure`)."""
    motion = robot.motions[0]
    points, joints, links = _skeleton(robot, motion.q)
    nothing = np.full_like(points, np.nan)  # no recording here: the measured markers are not drawn
    fig = views_figure(nothing, points, joints, view_frames(motion.q, robot),
                       title=f"Trial {motion.trial}: the robot", links=links, n_spine=robot.structure.n_markers)
    _drop_measured(fig)
    return fig


def _drop_measured(fig: Figure) -> None:
    """Remove the (empty) measured-marker lines, gid ``measured <frame>``, and their legend entry."""
    for ax in fig.axes:
        for line in list(ax.lines):
            if str(line.get_gid() or "").startswith("measured"):
                line.remove()
        legend = ax.get_legend()
        if legend is not None:
            ax.legend(loc="best", fontsize=6, title=legend.get_title().get_text(), title_fontsize=6)


def angles_figure(robot: SpatialRobot) -> Figure:
    """``spec_angles.png``: one panel per angle, its value (deg) over every
    trial one after another, its allowed range shaded."""
    k = robot.n_angles
    fig = Figure(figsize=(7.5, 1.2 * k + 0.8), dpi=100)
    axes = fig.subplots(k, 1, sharex=True, squeeze=False)[:, 0]
    offset = 0.0
    for m in robot.motions:
        t = offset + m.time_s
        for i, ax in enumerate(axes):
            ax.plot(t, np.rad2deg(m.q[:, i]), lw=0.8, color="C0")
        offset = float(t[-1]) + 0.5
        for ax in axes:
            ax.axvline(offset - 0.25, color="0.8", lw=0.6)
    for i, ax in enumerate(axes):
        lo, hi = np.rad2deg(robot.allowed_rad[i])
        ax.axhspan(lo, hi, color="C2", alpha=0.08)
        ax.set_ylabel(plot_text(f"{robot.angle_names[i]}\n(deg)"), fontsize=7)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time over the trials, one after another (s)")
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- #
# The spec sheet
# --------------------------------------------------------------------------- #
_MECHANISM_NOTES = {
    "pin": ("One bend axis: the planar module (axle, two bearings, two brackets) turned to that axis, and a "
            "pneumatic cylinder on a lever (Scotch yoke: the rod, on a linear guide with a damper in parallel, "
            "moves r tan q), sized by the planar rules."),
    "ujoint": ("Flexion and lateral bend: a universal joint (cardan cross) and two cylinders on levers, the "
               "lateral cylinder riding on the flexion yoke so that each sees its own angle alone. The cross is "
               "free about both bend axes; it is rated for the moment about the upper link's long axis and "
               "for the largest angle between its shafts, arccos(cos q_flexion cos q_lateral)."),
    "twist": ("Twist: a double-acting pneumatic rotary actuator (rack-and-pinion) on the upper side, turning a "
              "twist bearing on the link's long axis that carries the weight and bending moments above; its "
              "torque scales with the supply pressure and its rotation must span the fitted range. Its speed "
              "is reported, not checked (the catalogue rates none)."),
}


def _mechanism_section(robot: SpatialRobot, sizing: SpatialSizing) -> list[str]:
    """A note per mechanism the design uses, naming the joints that use it."""
    users = {"pin": [], "ujoint": [], "twist": []}
    for m in sizing.modules:
        if m.bend:
            users[m.bend].append(m.joint)
        if "twist" in m.axes:
            users["twist"].append(m.joint)
    out = ["## Mechanisms", "", "Every pneumatic actuator (cylinder or rotary) has its own fittings, 5/2 valve "
           "(on the base manifold) and fasteners; every joint has two brackets. With three axes the rotary "
           "actuator sits above the cross, so it turns with the bend.", ""]
    for key, note in _MECHANISM_NOTES.items():
        if users[key]:
            out.append(f"* {note} Joints: {_names(users[key])}.")
    return out + [""]


def _study_section(robot: SpatialRobot) -> list[str]:
    rows = [{"trial": m.trial, "subject": m.subject, "motion": m.motion or "", "frames": len(m.q),
             "rate_hz": m.rate_hz, "duration_s": round(len(m.q) / m.rate_hz, 2)} for m in robot.motions]
    attached = robot.point_names[robot.structure.n_markers:]
    return ["## Study and data", "",
            f"Study {markdown_code(robot.study)}: {len(rows)} trial(s), {sum(r['frames'] for r in rows)} frames; "
            f"spine markers {_names(robot.marker_names)} (bottom to top)"
            + (f", attached points {_names(attached)}" if attached else "") + ", fitted in 3D.", "",
            _text_table(pd.DataFrame(rows)), ""]


def _constraints_section(robot: SpatialRobot, catalog: Catalog, hw: HardwareSpec) -> list[str]:
    c = robot.record.get("problem", {}).get("constraints", {})
    rows = [("max_joints", c.get("max_joints")), ("min_link_mm", c.get("min_link_mm")),
            ("pressure_mpa", hw.pressure_mpa), ("safety_factor", hw.safety_factor),
            ("speed_cutoff_hz", hw.speed_cutoff_hz), ("catalogue", markdown_text(catalog.path.name))]
    df = pd.DataFrame([{"constraint": k, "value": str(v)} for k, v in rows if v is not None])
    return ["## Constraints", "", _table(df), ""]


def _blank_missing(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with its missing values (a part with no cut length) as empty cells."""
    return df.astype(object).mask(df.isna(), "")  # "", not None: the sheet's escaping maps None back to NaN


def _escaped_columns(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with its column names escaped for Markdown (they carry marker names)."""
    return df.rename(columns={col: markdown_text(str(col)) for col in df.columns})


def build_spatial_spec(robot: SpatialRobot, sizing: SpatialSizing, catalog: Catalog, hw: HardwareSpec) -> SpecSheet:
    """The whole sheet of a sized 3D design: its Markdown and its plots."""
    lines = bom_lines(robot.chain, sizing, hw, catalog)
    structure_kg = float(lines["total_mass_kg"].sum())
    cost = float(lines["total_cost_eur"].sum())
    n, k = robot.n_joints, robot.n_angles
    max_mm = robot.record.get("max_mm")
    worst = f" (max {float(max_mm):.2f} mm)" if isinstance(max_mm, (int, float)) else ""
    md = [f"# Robotic spine spec sheet (3D): {markdown_text(robot.study)}", ""]
    md += [f"{n} movable joint{'s' if n > 1 else ''} above {_names(robot.site_names)} with {k} actuated "
           f"ax{'es' if k > 1 else 'is'} ({markdown_text(robot.structure.axes_label())}); RMS marker error "
           f"{robot.rms_m * 1000:.2f} mm{worst}; structure {structure_kg:.3f} kg (+ {sizing.payload_kg:.3f} kg "
           f"payload); parts {cost:.2f} EUR. "
           f"Made by spinedesign {__version__} ({markdown_text(robot.mode)} mode, 3D).", ""]
    if not sizing.ok:
        md += ["> **NOT BUILDABLE WITH THIS CATALOGUE.** "
               + " ".join(f"{markdown_text(s)}." for s in sizing.shortfalls), ""]
    md += _study_section(robot) + _constraints_section(robot, catalog, hw)
    md += ["## Joints", "",
           "Centres are in the rest posture, relative to the base marker (x forward, y up, z to the subject's "
           "right). Each joint turns about its axes in the order flexion (positive forward), lateral bend "
           "(positive to the right), twist (positive turning left), each relative to the link below. Torques "
           "needed are the peak quasi-static gravity torques over every fitted frame times the safety factor "
           f"{hw.safety_factor:g}; available is what the actuator gives against gravity at the frame of peak "
           "demand.", "", speed_method(hw.speed_cutoff_hz), "",
           _text_table(_escaped_columns(joint_sheet_table(robot, sizing))), ""]
    md += _mechanism_section(robot, sizing)
    md += ["## Links", "", "Cut length = link length minus the joint modules' allowance "
           f"({hw.module_allowance_mm:g} mm per joint end).", "", _text_table(cut_table(robot, hw)), ""]
    md += ["## Bill of materials (summary)", "", _text_table(_blank_missing(bom_summary(lines).round(4))), "",
           f"Total: {structure_kg:.3f} kg, {cost:.2f} EUR. Full lines in `bom.csv` / `bom.xlsx`.", ""]
    md += ["## Masses", "", "Each link's mass and centre of mass at rest, as the model files carry them: "
           "structure, skin, the joint hardware on it (module and cylinders on the lower link, rotary actuator on "
           f"the upper), head and arms on the top link. Payload: head {hw.head_kg:g} kg, arms {hw.arms_kg:g} kg, "
           f"skin {hw.skin_kg_per_m:g} kg/m. The valves sit on the base manifold, off the spine, and are not "
           "in it.", "",
           _text_table(link_mass_table(robot, sizing)), "",
           f"Total: {float(np.sum(sizing.link_mass_kg)):.3f} kg.", ""]
    md += ["## Plots", "", "![The robot at frames of the first trial, side, front and above](spec_robot.png)", "",
           "![Every angle over every trial](spec_angles.png)", ""]
    md += ["## Files", "", "`robot.urdf` (z up), `robot.xml` (MuJoCo, z up), `robot.osim` (OpenSim, y up): one "
           "revolute joint per axis, named `<joint>_<axis>`; `trajectories/<trial>.csv` (time_s, every angle in "
           "deg); `bom.csv`, `bom.xlsx`, `links.csv`.", ""]
    plots = dict(zip(SPATIAL_PLOT_FILES, map(_png, (robot_views_figure(robot), angles_figure(robot)))))
    return SpecSheet("\n".join(md), plots)


# --------------------------------------------------------------------------- #
# Writing
# --------------------------------------------------------------------------- #
def _render(kind: str, robot: SpatialRobot, sizing: SpatialSizing, catalog: Catalog, hw: HardwareSpec,
            folder: Path) -> None:
    if kind == "spec":
        sheet = build_spatial_spec(robot, sizing, catalog, hw)
        (folder / "spec.md").write_text(sheet.markdown + "\n", encoding="utf-8")
        (folder / "spec.html").write_text(sheet.html(), encoding="utf-8")
        for name, png in sheet.plots.items():
            (folder / name).write_bytes(png)
    elif kind == "bom":
        lines = bom_lines(robot.chain, sizing, hw, catalog)
        csv_frame(lines).to_csv(folder / "bom.csv", index=False)
        _write_xlsx(folder / "bom.xlsx", {"bom": lines, "summary": bom_summary(lines), "axes": axis_table(sizing),
                                          "links": cut_table(robot, hw), "masses": mass_table(sizing)})
    elif kind == "links":
        csv_frame(link_table(robot)).to_csv(folder / "links.csv", index=False)
    elif kind in ("urdf", "mjcf", "osim"):
        write = {"urdf": urdf_bytes, "mjcf": mjcf_bytes, "osim": osim_bytes}[kind]
        (folder / EXPORT_FILES[kind][0]).write_bytes(write(spatial_model(robot, sizing, catalog)))
    elif kind == "trajectories":
        model = spatial_model(robot, sizing, catalog)
        out = folder / "trajectories"
        out.mkdir()
        for m in robot.motions:
            csv_frame(trajectory_table(model, m.q, m.rate_hz)).to_csv(out / trajectory_file_name(m.trial),
                                                                  index=False)
    else:  # pragma: no cover - _kinds refuses it first
        raise ValueError(kind)


def _kinds(kinds: Sequence[str]) -> list[str]:
    """The export kinds asked for (``all``: every one), in the fixed order of EXPORT_FILES."""
    unknown = [k for k in kinds if k not in EXPORT_FILES and k != "all"]
    if unknown:
        raise ValueError(f"unknown export kind {unknown[0]!r} (kinds: {', '.join(EXPORT_FILES)}, all)")
    return list(EXPORT_FILES) if "all" in kinds else [k for k in EXPORT_FILES if k in kinds]


def render_spatial_exports(robot: SpatialRobot, sizing: SpatialSizing, kinds: Sequence[str], folder: Path,
                           *, catalog: Catalog | None = None, hw: HardwareSpec | None = None) -> None:
    """Render ``kinds`` (or ``all``) of a sized 3D design into ``folder``.

    ``catalog`` and ``hw`` must be the ones ``sizing`` was made with (the BOM
    prices its parts and cuts its extrusions with them); by default the
    design's hardware settings and catalogue, as
    :func:`spinedesign.robot.spatial.size` uses."""
    catalog = catalog or load_catalog(robot.hardware.catalog)
    hw = hw or robot.hardware
    for kind in _kinds(kinds):
        _render(kind, robot, sizing, catalog, hw, Path(folder))


def write_spatial_exports(robot: SpatialRobot, sizing: SpatialSizing, kinds: Sequence[str], out: Path,
                          force: bool = False, *, catalog: Catalog | None = None,
                          hw: HardwareSpec | None = None) -> list[Path]:
    """Write ``kinds`` into ``out`` as one set (see :mod:`spinedesign.files.transaction`)."""
    _kinds(kinds)
    with OutputSet(out, export_names(list(kinds)), force) as outputs:
        render_spatial_exports(robot, sizing, kinds, outputs.scratch, catalog=catalog, hw=hw)
        return outputs.commit()
