"""The manufacturing outputs of a 3D design read from its design.json: only
the planar export file names, the model files loaded by their clients
(yourdfpy, MuJoCo) with every marker where the design's kinematics put it,
a self-contained spec sheet with a column per joint, the workbook's sheets,
one replay table per trial, and the same bytes every time."""

from __future__ import annotations

import io
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from robot.test_spatial_robot import MOTIONS, RATE, SITES, spatial_design_dict
from spinedesign.outputs.exports import EXPORT_FILES, export_names, trajectory_file_name
from spinedesign.outputs.spatial_exports import urdf_bytes
from spinedesign.outputs.spatial_outputs import (axis_damping, joint_sheet_table, render_spatial_exports,
                                                 spatial_model, view_frames, write_spatial_exports)
from spinedesign.robot.sizing import load_catalog
from spinedesign.robot.spatial import SpatialRobot, size, spatial_robot_from_dict
from spinedesign.robot.spatial_sizing import bom_lines
from spinedesign.synthetic.planted3d import planted_chain3d

#: Body coordinates (x fwd, y up, z right) in the z-up frame of URDF/MJCF: (x, -z, y).
Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

#: What each kind must write at least (the spec may leave plots out).
REQUIRED = {"spec": {"spec.md", "spec.html"}, "bom": {"bom.csv", "bom.xlsx"}, "links": {"links.csv"},
            "urdf": {"robot.urdf"}, "mjcf": {"robot.xml"}, "osim": {"robot.osim"},
            "trajectories": {"trajectories"}}


@pytest.fixture(scope="module")
def catalog():
    return load_catalog()


@pytest.fixture(scope="module")
def robot() -> SpatialRobot:
    return spatial_robot_from_dict(spatial_design_dict(), "design.json")


@pytest.fixture(scope="module")
def sizing(robot, catalog):
    return size(robot, catalog)


@pytest.fixture(scope="module")
def made(robot, sizing, catalog, tmp_path_factory) -> Path:
    """Every kind rendered once."""
    out = tmp_path_factory.mktemp("spatial_all")
    render_spatial_exports(robot, sizing, ["all"], out, catalog=catalog)
    return out


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _sample_q(robot: SpatialRobot, n: int = 12) -> np.ndarray:
    q = robot.all_q()
    return q[np.linspace(0, len(q) - 1, n).astype(int)]


# --------------------------------------------------------------------------- #
# File names
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("kind", list(EXPORT_FILES))
def test_each_kind_writes_only_its_export_names(robot, sizing, catalog, tmp_path, kind):
    render_spatial_exports(robot, sizing, [kind], tmp_path, catalog=catalog)
    written = {p.name for p in tmp_path.iterdir()}
    assert REQUIRED[kind] <= written <= set(EXPORT_FILES[kind])


def test_all_writes_every_kind_and_nothing_else(made):
    top = {p.name for p in made.iterdir()}
    assert set().union(*REQUIRED.values()) <= top <= set(export_names(["all"]))
    assert {"spec_robot.png", "spec_angles.png"} <= top


def test_the_same_design_gives_the_same_bytes(robot, sizing, catalog, made, tmp_path):
    render_spatial_exports(robot, sizing, ["all"], tmp_path, catalog=catalog)
    first, again = _tree(made), _tree(tmp_path)
    assert sorted(first) == sorted(again)
    assert [name for name in first if first[name] != again[name]] == []


def test_an_unknown_kind_is_refused(robot, sizing, catalog, tmp_path):
    with pytest.raises(ValueError, match="unknown export kind 'stl'"):
        render_spatial_exports(robot, sizing, ["urdf", "stl"], tmp_path, catalog=catalog)
    assert not any(tmp_path.iterdir())


def test_write_spatial_exports_is_one_transaction(robot, sizing, catalog, tmp_path):
    paths = write_spatial_exports(robot, sizing, ["urdf", "trajectories"], tmp_path / "out", catalog=catalog)
    assert [p.name for p in paths] == ["robot.urdf", "trajectories"]
    assert (tmp_path / "out" / "robot.urdf").read_bytes() == urdf_bytes(spatial_model(robot, sizing, catalog))


# --------------------------------------------------------------------------- #
# Model files
# --------------------------------------------------------------------------- #
def test_model_limits_masses_and_damping_come_from_the_design(robot, sizing, catalog):
    model = spatial_model(robot, sizing, catalog)
    assert np.array_equal(model.lower_rad, robot.allowed_rad[:, 0])
    assert np.array_equal(model.upper_rad, robot.allowed_rad[:, 1])
    assert np.array_equal(model.link_mass_kg, sizing.link_mass_kg)
    damping = axis_damping(sizing, catalog)
    cylinders = np.array([a.mechanism == "cylinder" for a in sizing.axes])
    assert (damping[cylinders] > 0).all() and (damping[~cylinders] == 0).all()
    # a cylinder axis's damper c (N s/m) on its lever r (m): c r^2
    a = sizing.axes[0]
    dampers = catalog.of("damper").set_index("part")
    (damper,) = [p for p in a.parts if p in dampers.index]
    c = float(dampers.loc[damper, "damping_n_s_per_m"])
    assert damping[0] == pytest.approx(c * (a.lever_mm / 1000) ** 2)


def test_urdf_loads_in_yourdfpy_with_the_design_kinematics(robot, sizing, made):
    import yourdfpy

    urdf = yourdfpy.URDF.load(str(made / "robot.urdf"))
    assert sorted(j.name for j in urdf.robot.joints if j.type == "revolute") == sorted(robot.angle_names)
    for k, name in enumerate(robot.angle_names):
        limit = urdf.joint_map[name].limit
        assert (limit.lower, limit.upper) == pytest.approx(tuple(robot.allowed_rad[k]), abs=1e-9)
    q = _sample_q(robot)
    expected = robot.marker_positions(q)
    assert np.abs(expected - robot.chain.shape).max() > 0.01  # the configurations move the markers
    for t in range(len(q)):
        urdf.update_cfg(dict(zip(robot.angle_names, q[t])))
        for i, name in enumerate(robot.point_names):
            p = urdf.get_transform(f"marker_{name}", "base_link")[:3, 3]
            assert np.abs(p - Z_UP @ expected[t, i]).max() < 1e-6, (t, name)
    for a, kg in enumerate(sizing.link_mass_kg):
        assert urdf.link_map["base_link" if a == 0 else f"link_{a}"].inertial.mass == pytest.approx(kg, rel=1e-8)


def test_mjcf_loads_in_mujoco_with_the_design_kinematics(robot, sizing, catalog, made):
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(made / "robot.xml"))
    d = mujoco.MjData(m)
    assert m.njnt == robot.n_angles and m.nsite == len(robot.point_names)
    for k, name in enumerate(robot.angle_names):
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert m.jnt_range[j] == pytest.approx(robot.allowed_rad[k], abs=1e-9)
        assert m.dof_damping[m.jnt_dofadr[j]] == pytest.approx(axis_damping(sizing, catalog)[k], rel=1e-5, abs=1e-9)
    for a, kg in enumerate(sizing.link_mass_kg):
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "base" if a == 0 else f"link_{a}")
        assert m.body_mass[b] == pytest.approx(kg, rel=1e-8)
    q = _sample_q(robot)
    expected = robot.marker_positions(q)
    order = [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in robot.angle_names]
    for t in range(len(q)):
        d.qpos[order] = q[t]
        mujoco.mj_kinematics(m, d)
        for i, name in enumerate(robot.point_names):
            s = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)
            assert np.abs(d.site_xpos[s] - Z_UP @ expected[t, i]).max() < 1e-6, (t, name)


def test_osim_has_a_clamped_coordinate_per_axis(robot, made):
    root = ET.parse(made / "robot.osim").getroot()
    coords = root.findall(".//Coordinate")
    assert [c.get("name") for c in coords] == list(robot.angle_names)
    for c, (lo, hi) in zip(coords, robot.allowed_rad):
        assert [float(x) for x in c.find("range").text.split()] == pytest.approx([lo, hi], abs=1e-9)
        assert c.find("clamped").text == "true"
    assert {m.get("name") for m in root.findall(".//Marker")} == set(robot.point_names)


# --------------------------------------------------------------------------- #
# Tables
# --------------------------------------------------------------------------- #
def test_links_csv_lists_every_link_and_its_points(robot, made):
    links = pd.read_csv(made / "links.csv", keep_default_na=False)
    assert list(links.columns) == ["link", "kind", "from", "to", "length_mm", "markers"]
    assert list(links["kind"]) == ["base", "link", "link", "top"]
    assert list(links["from"]) == ["SACR", "J1", "J2", "J3"] and list(links["to"]) == ["J1", "J2", "J3", "C7"]
    np.testing.assert_allclose(links["length_mm"], robot.link_lengths_m * 1000, atol=0.005)
    carried = [m.split("+") for m in links["markers"]]
    assert sorted(name for names in carried for name in names) == sorted(robot.point_names)
    assert {"LPSI", "RPSI"} <= set(carried[0]) and {"LSHO", "RSHO", "C7"} <= set(carried[-1])


def test_bom_csv_and_workbook_agree(robot, sizing, catalog, made):
    import openpyxl

    lines = pd.read_csv(made / "bom.csv")
    expected = bom_lines(robot.chain, sizing, robot.hardware, catalog)
    assert list(lines.columns) == list(expected.columns) and len(lines) == len(expected)
    assert lines["total_cost_eur"].sum() == pytest.approx(expected["total_cost_eur"].sum())
    assert {"UJ-16", "ROT-15-180"} & set(lines["part"]) and "rotary" in set(lines["kind"])
    book = openpyxl.load_workbook(made / "bom.xlsx")
    assert {"bom", "axes", "links", "masses"} <= set(book.sheetnames)
    sheets = pd.read_excel(made / "bom.xlsx", sheet_name=None)
    assert len(sheets["bom"]) == len(lines)
    assert list(sheets["axes"]["axis"]) == list(robot.structure.angle_axis)
    assert len(sheets["links"]) == robot.n_joints + 1 and "cut_length_mm" in sheets["links"]
    assert sheets["masses"]["kg"].sum() == pytest.approx(float(np.sum(sizing.link_mass_kg)), abs=1e-3)


def test_trajectories_replay_every_trial(robot, made):
    files = sorted(p.name for p in (made / "trajectories").iterdir())
    assert files == sorted(trajectory_file_name(m.trial) for m in robot.motions)
    for m in robot.motions:
        table = pd.read_csv(made / "trajectories" / trajectory_file_name(m.trial))
        assert list(table.columns) == ["time_s"] + [f"{n}_deg" for n in robot.angle_names]
        assert len(table) == len(m.q)
        np.testing.assert_allclose(table["time_s"], m.time_s, atol=1e-6)
        np.testing.assert_allclose(table.iloc[:, 1:].to_numpy(), np.rad2deg(m.q), atol=1e-6)


# --------------------------------------------------------------------------- #
# Spec sheet
# --------------------------------------------------------------------------- #
def test_the_joint_table_has_a_column_per_joint_and_a_block_per_axis(robot, sizing):
    table = joint_sheet_table(robot, sizing)
    assert list(table.columns) == ["quantity", "J1 (SACR)", "J2 (T12)", "J3 (T6)"]
    rows = list(table["quantity"])
    for axis in ("flexion", "lateral", "twist"):
        block = [r for r in rows if r.startswith(f"{axis}: ")]
        assert {f"{axis}: range needed (deg)", f"{axis}: range allowed (deg)", f"{axis}: part",
                f"{axis}: torque needed (N m)", f"{axis}: torque available (N m)",
                f"{axis}: peak speed (deg/s)"} <= set(block)
        assert rows.index(block[-1]) - rows.index(block[0]) == len(block) - 1  # one contiguous block
    twist = table.set_index("quantity").loc["twist: part"]
    assert list(twist) == ["", "", sizing.axes[-1].part]  # blank where a joint lacks the axis
    needed = table.set_index("quantity").loc["lateral: torque needed (N m)", "J1 (SACR)"]
    assert float(needed) == pytest.approx(sizing.axes[1].torque_needed_n_m, abs=1e-3)


def test_spec_markdown_covers_the_sheet(robot, made):
    md = (made / "spec.md").read_text()
    assert md.startswith("# Robotic spine spec sheet (3D): planted 3D")
    for heading in ("## Study and data", "## Joints", "## Mechanisms", "## Links", "## Bill of materials (summary)",
                    "## Masses", "## Plots"):
        assert heading in md
    for text in ("6 actuated axes", "RMS marker error 1.25 mm", "universal joint", "rotary actuator",
                 "| J1 (SACR)", "twist: torque available (N m)", "cut_length_mm", "com_z_mm", "Total:"):
        assert text in md, text
    assert "nan" not in md


def test_spec_html_is_self_contained(made):
    html = (made / "spec.html").read_text()
    refs = re.findall(r'(?:src|href)="([^"]*)"', html)
    assert len(refs) == 2 and all(r.startswith("data:image/png;base64,") for r in refs)
    assert "<script" not in html and "http://" not in html and "https://" not in html
    assert "<table>" in html and "J3 (T6)" in html


def test_spec_plots_show_the_first_trial(robot, made):
    from PIL import Image

    for name in ("spec_robot.png", "spec_angles.png"):
        with Image.open(io.BytesIO((made / name).read_bytes())) as image:
            assert image.width > 500 and image.height > 300
    frames = view_frames(robot.motions[0].q, robot)
    assert frames[0] == 0 and len(frames) == 3
    top = robot.marker_positions(robot.motions[0].q[frames])[:, 8]
    assert np.linalg.norm(top[-1] - robot.markers[-1]) > np.linalg.norm(top[1] - robot.markers[-1]) > 0


def test_a_weak_catalogue_is_not_buildable_on_the_sheet(robot, catalog, tmp_path):
    table = catalog.table[~catalog.table["part"].isin(["ROT-15-180", "ROT-20-180"])]
    table.to_csv(tmp_path / "weak.csv", index=False)
    weak = load_catalog(tmp_path / "weak.csv")
    sizing = size(robot, weak)
    assert not sizing.ok and sizing.axes[-1].part == ""
    (tmp_path / "out").mkdir()
    render_spatial_exports(robot, sizing, ["spec", "bom"], tmp_path / "out", catalog=weak)
    md = (tmp_path / "out" / "spec.md").read_text()
    assert "**NOT BUILDABLE WITH THIS CATALOGUE.**" in md and "none fits (closest: ROT-10-90)" in md
    lines = pd.read_csv(tmp_path / "out" / "bom.csv")
    assert not lines.loc[lines["part"] == "ROT-10-90", "meets_needs"].any()


def test_a_flexion_only_design_has_no_universal_joint_or_lateral_rows(catalog, tmp_path):
    data = planted_chain3d(9, SITES, (("flexion",),) * 3, attach=False, noise_m=0.0, rate_hz=RATE,
                           seconds_per_motion=3.0, motions=MOTIONS, seed=1)
    robot = spatial_robot_from_dict(spatial_design_dict(data), "design.json")
    sizing = size(robot, catalog)
    rows = list(joint_sheet_table(robot, sizing)["quantity"])
    assert not [r for r in rows if r.startswith(("lateral", "twist", "universal joint"))]
    render_spatial_exports(robot, sizing, ["spec", "mjcf"], tmp_path, catalog=catalog)
    assert "## Mechanisms" in (tmp_path / "spec.md").read_text()
    assert (tmp_path / "robot.xml").read_bytes().count(b'type="hinge"') == 3
