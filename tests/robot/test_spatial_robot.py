"""Reading a 3D design.json back: the geometry and angles it holds, one
clear line naming the key for every way a file can disagree with itself,
and sizing the robot read."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from spinedesign.errors import DataError
from spinedesign.kinematics.spatial import forward, joint_positions
from spinedesign.robot.sizing import load_catalog
from spinedesign.robot.spatial import (SpatialRobot, is_spatial_design, load_spatial_design, size,
                                       spatial_robot_from_dict)
from spinedesign.study.problem import HardwareSpec
from spinedesign.synthetic.planted3d import Planted3D, planted_chain3d

RATE = 60.0
SITES = (0, 3, 6)
#: Three joints with mixed axes: a universal joint, a pin, and all three axes.
AXES = (("flexion", "lateral"), ("flexion",), ("flexion", "lateral", "twist"))
MOTIONS = ("bow", "side_bend", "look_behind")
ALLOWED_DEG = {"flexion": [-3.0, 17.0], "lateral": [-10.0, 10.0], "twist": [-15.0, 15.0]}
WHERE = "design.json"


def planted3d() -> Planted3D:
    """A 9-marker spine with LPSI, RPSI on the base and LSHO, RSHO on the top link, noise-free."""
    return planted_chain3d(9, SITES, AXES, attach=True, noise_m=0.0, rate_hz=RATE, seconds_per_motion=3.0,
                           motions=MOTIONS, seed=4)


def spatial_design_dict(data: Planted3D | None = None) -> dict:
    """The planted chain as a 3D design.json dict (mm and degrees, rounded as the writer rounds)."""
    data = data or planted3d()
    chain, s = data.chain, data.chain.structure
    m = s.n_markers
    names = list(data.names)
    owners = {"base": names[0], "top": names[m - 1]}
    centres = np.round(chain.centres * 1000, 6)
    points = np.round(chain.shape * 1000, 6)
    joints = [f"J{a + 1}" for a in range(s.n_joints)]
    q_deg = np.rad2deg(data.q)

    def per_joint(values) -> list[dict]:
        out = [{} for _ in range(s.n_joints)]
        for k, (a, axis) in enumerate(zip(s.angle_joint, s.angle_axis)):
            out[a][axis] = values(k, axis)
        return out

    ends = [names[0], *joints, names[m - 1]]
    link_points = [points[0], *centres, points[m - 1]]
    return {
        "format_version": 2, "study": "planted 3D", "mode": "design", "dimensions": 3,
        "markers": names[:m],
        "attached": [{"name": n, "owner": owners[data.attached[n]]} for n in names[m:]],
        "joints": [names[k] for k in s.structure.sites], "n_joints": s.n_joints,
        "axes": [list(a) for a in s.axes],
        "angle_names": [f"{joints[a]}_{axis}" for a, axis in zip(s.angle_joint, s.angle_axis)],
        "rms_mm": 1.25, "mse_m2": 1.6e-6, "max_mm": 3.5,
        "centres_mm": centres.tolist(),
        "link_lengths_mm": np.round(np.linalg.norm(np.diff(centres, axis=0), axis=1), 2).tolist(),
        "links": [{"link": a, "kind": "base" if a == 0 else ("top" if a == s.n_joints else "link"), "from": ends[a],
                   "to": ends[a + 1], "length_mm": round(float(np.linalg.norm(link_points[a + 1] - link_points[a])), 2),
                   "markers": ""} for a in range(s.n_joints + 1)],
        "range_needed_deg": per_joint(lambda k, axis: [round(float(q_deg[:, k].min()), 3),
                                                       round(float(q_deg[:, k].max()), 3)]),
        "range_allowed_deg": per_joint(lambda k, axis: list(ALLOWED_DEG[axis])),
        "origin_mm": [12.5, 830.0, -4.0],
        "robot": {"centres_mm": centres.tolist(), "markers_mm": points.tolist(),
                  "starts": list(s.structure.starts), "axes": [list(a) for a in s.axes],
                  "owners": list(s.owners), "point_names": names},
        "motion": [{"trial": f"S1_{motion}", "subject": "S1", "motion": motion, "rate_hz": RATE,
                    "n_frames": int((data.trial_of_frame == i).sum()),
                    "angles_deg": np.round(q_deg[data.trial_of_frame == i], 6).tolist()}
                   for i, motion in enumerate(data.motions)],
        "problem": {"constraints": {"min_link_mm": 50.0, "max_joints": 3}},
        "hardware": HardwareSpec().model_dump(mode="json"),
        "best": {"3": {"joints": "x"}}, "search": {"anything": 1},  # ignored by the reader
    }


@pytest.fixture(scope="module")
def data() -> Planted3D:
    return planted3d()


@pytest.fixture(scope="module")
def design(data) -> dict:
    return spatial_design_dict(data)


@pytest.fixture(scope="module")
def robot(design) -> SpatialRobot:
    return spatial_robot_from_dict(design, WHERE)


# --------------------------------------------------------------------------- #
# Reading back
# --------------------------------------------------------------------------- #
def test_reading_gives_back_the_geometry(robot, data):
    assert robot.study == "planted 3D" and robot.mode == "design"
    assert robot.marker_names == data.names[:9] and robot.point_names == data.names
    assert robot.joint_names == ("J1", "J2", "J3")
    assert robot.site_names == tuple(data.names[k] for k in SITES)
    assert robot.structure.axes == AXES and robot.structure.owners == data.chain.structure.owners
    assert robot.n_joints == 3 and robot.n_angles == 6
    assert robot.angle_names == ("J1_flexion", "J1_lateral", "J2_flexion", "J3_flexion", "J3_lateral", "J3_twist")
    assert np.abs(robot.centres - data.chain.centres).max() < 1e-9
    assert np.abs(robot.chain.shape - data.chain.shape).max() < 1e-9
    assert np.allclose(robot.origin, [0.0125, 0.83, -0.004])
    assert robot.min_link_m == pytest.approx(0.05) and robot.rms_m == pytest.approx(0.00125)
    np.testing.assert_allclose(robot.link_lengths_m[1:-1], np.linalg.norm(np.diff(data.chain.centres, axis=0), axis=1),
                               atol=1e-9)
    assert [e[:2] for e in robot.link_ends] == [("SACR", "J1"), ("J1", "J2"), ("J2", "J3"), ("J3", "C7")]
    assert robot.link_lengths_m[-1] == pytest.approx(np.linalg.norm(data.chain.shape[8] - data.chain.centres[2]))


def test_reading_gives_back_the_angles_and_ranges(robot, data):
    assert [m.trial for m in robot.motions] == [f"S1_{m}" for m in MOTIONS]
    q = robot.all_q()
    assert q.shape == data.q.shape and np.abs(q - data.q).max() < 1e-7  # 1e-6 deg rounding
    for i, m in enumerate(robot.motions):
        assert m.rate_hz == RATE and np.array_equal(m.q, q[data.trial_of_frame == i])
    expect_allowed = np.deg2rad([ALLOWED_DEG[a] for a in robot.structure.angle_axis])
    np.testing.assert_allclose(robot.allowed_rad, expect_allowed)
    np.testing.assert_allclose(robot.needed_rad, np.stack([data.q.min(0), data.q.max(0)], axis=1), atol=1e-4)
    # the kinematics of the chain read are the planted one's
    sample = data.q[::40]
    np.testing.assert_allclose(robot.marker_positions(sample), forward(data.chain, sample), atol=1e-8)
    np.testing.assert_allclose(robot.joint_positions(sample), joint_positions(data.chain, sample), atol=1e-8)


def test_load_spatial_design_reads_a_file(design, tmp_path):
    path = tmp_path / "design.json"
    path.write_text(json.dumps(design))
    robot = load_spatial_design(path)
    assert robot.record == json.loads(path.read_text()) and robot.n_angles == 6
    assert is_spatial_design(design) and not is_spatial_design({**design, "dimensions": 2})
    path.write_text("{ nope")
    with pytest.raises(DataError, match="not valid JSON"):
        load_spatial_design(path)


def test_angles_within_the_rounding_tolerance_are_accepted(design):
    d = copy.deepcopy(design)
    d["motion"][0]["angles_deg"][3][0] = 17.0 + 5e-5  # the writer's 1e-6 deg rounding, well inside 1e-4
    assert spatial_robot_from_dict(d, WHERE).all_q().max() == pytest.approx(np.deg2rad(17.0 + 5e-5))


def test_a_spine_without_attached_points_reads(data):
    d = spatial_design_dict(data)
    d["attached"], d["robot"]["owners"] = [], []
    d["robot"]["point_names"] = d["robot"]["point_names"][:9]
    d["robot"]["markers_mm"] = d["robot"]["markers_mm"][:9]
    robot = spatial_robot_from_dict(d, WHERE)
    assert robot.chain.shape.shape == (9, 3) and robot.structure.owners == ()


def test_size_sizes_every_axis(robot):
    sizing = size(robot, load_catalog())
    assert [(a.joint, a.site, a.axis) for a in sizing.axes] == [
        (robot.joint_names[j], robot.site_names[j], axis)
        for j, axis in zip(robot.structure.angle_joint, robot.structure.angle_axis)]
    assert [m.bend for m in sizing.modules] == ["ujoint", "pin", "ujoint"]
    assert [a.mechanism for a in sizing.axes][-1] == "rotary"
    assert sizing.link_mass_kg.shape == (4,) and sizing.link_com_m.shape == (4, 3)
    heavier = size(robot, load_catalog(), HardwareSpec(head_kg=3.0))
    assert heavier.link_mass_kg[-1] > sizing.link_mass_kg[-1]


# --------------------------------------------------------------------------- #
# Refusals: one line naming the file and the key
# --------------------------------------------------------------------------- #
def _set(path: str, value):
    """An edit setting ``path`` (dotted, integer parts index lists) to ``value``."""
    def edit(d: dict) -> None:
        *parents, last = [int(p) if p.lstrip("-").isdigit() else p for p in path.split(".")]
        for p in parents:
            d = d[p]
        d[last] = value(d[last]) if callable(value) else value
    return edit


def _top_on_last_joint(d: dict) -> None:
    d["robot"]["markers_mm"][8] = list(d["robot"]["centres_mm"][-1])


def _twin_trials(d: dict) -> None:
    d["motion"][1]["trial"] = d["motion"][0]["trial"]


BROKEN = {
    "bad version": (_set("format_version", 1), "format_version 1"),
    "no version": (lambda d: d.pop("format_version"), "no format_version"),
    "planar": (_set("dimensions", 2), "dimensions: 2"),
    "dropped joint": (_set("joints", lambda v: v[:2]), "joints has 2 entries for 3 joints"),
    "n_joints": (_set("n_joints", 4), "n_joints has 4 entries for 3 joints"),
    "axes count": (_set("axes", lambda v: v[:2]), "axes has 2 entries for 3 joints"),
    "centres count": (_set("robot.centres_mm", lambda v: v[:2]), "robot.centres_mm has 2 entries"),
    "ranges count": (_set("range_allowed_deg", lambda v: v[:2]), "range_allowed_deg has 2 entries"),
    "unknown axis": (_set("axes.1", ["bend"]), "axes[1]: unknown axis 'bend'"),
    "axes out of order": (_set("axes.0", ["lateral", "flexion"]), "axes[0]: ['lateral', 'flexion'] must be"),
    "no axes": (_set("axes.0", []), "axes[0]: [] must be a non-empty subset"),
    "robot axes": (_set("robot.axes.1", ["lateral"]), "robot.axes[1]"),
    "angle outside": (_set("motion.0.angles_deg.5.0", 40.0),
                      "motion[0] ('S1_bow'): angles_deg of J1_flexion"),
    "twist outside": (_set("motion.2.angles_deg.7.5", -20.0), "leave range_allowed_deg[2].twist -15..15 deg"),
    "short link": (_set("problem.constraints.min_link_mm", 200.0), "link_lengths_mm[0]: link J1-J2 is"),
    "wrong link length": (_set("link_lengths_mm.1", 99.0), "link_lengths_mm[1] = 99.0 mm"),
    "link count": (_set("link_lengths_mm", lambda v: v[:1]), "link_lengths_mm has 1 entries for 2 links"),
    "range axes": (_set("range_allowed_deg.1.twist", [-5.0, 5.0]), "range_allowed_deg[1] has the axes"),
    "needed axes": (lambda d: d["range_needed_deg"][0].pop("lateral"), "range_needed_deg[0] has the axes"),
    "empty range": (_set("range_allowed_deg.0.lateral", [4.0, 4.0]), "range_allowed_deg[0].lateral is empty"),
    "angle names": (_set("angle_names.2", "J2_twist"), "angle_names[2] is 'J2_twist'"),
    "angle count": (_set("angle_names", lambda v: v[:5]), "angle_names has 5 entries for 6 angles"),
    "not a number": (_set("motion.0.angles_deg.3.1", "x"), "motion.0.angles_deg.3.1:"),
    "missing key": (lambda d: d["robot"].pop("point_names"), "robot.point_names: Field required"),
    "unknown hardware": (_set("hardware.pressure_mpa", -1.0), "hardware.pressure_mpa:"),
    "n_frames": (_set("motion.1.n_frames", 3), "motion[1] ('S1_side_bend'): 180 rows of angles_deg for n_frames 3"),
    "short rows": (_set("motion.0.angles_deg.2", [0.0] * 5), "angles_deg rows must have 6 angles each"),
    "NaN angle": (_set("motion.0.angles_deg.2.2", float("nan")), "motion.0.angles_deg.2.2: Input should be a finite number"),
    "NaN centre": (_set("robot.centres_mm.1.2", float("nan")), "robot.centres_mm.1.2: Input should be a finite number"),
    "inf point": (_set("robot.markers_mm.3.0", float("inf")), "robot.markers_mm.3.0: Input should be a finite number"),
    "owner": (_set("attached.0.owner", "PELVIS"), "attached[0].owner 'PELVIS' is not a spine marker"),
    "robot owners": (_set("robot.owners", [0, 0, 8, 0]), "robot.owners"),
    "point names": (_set("robot.point_names.9", "LASI"), "robot.point_names"),
    "point count": (_set("robot.markers_mm", lambda v: v[:12]), "robot.markers_mm has 12 points for 13"),
    "centres disagree": (_set("centres_mm.1.0", lambda v: v + 5.0),
                         "centres_mm[1] is 5.00 mm from robot.centres_mm[1]"),
    "site": (_set("joints.1", "T10"), "joints[1] is 'T10' but robot.starts puts joint 2 above marker"),
    "starts": (_set("robot.starts", [1, 1, 7]), "robot.starts:"),
    "top on joint": (_top_on_last_joint, "robot.markers_mm: the top marker sits on the last joint centre"),
    "twin trials": (_twin_trials, "motion: trial names repeat"),
}


@pytest.mark.parametrize("case", list(BROKEN))
def test_a_broken_design_is_one_line_naming_the_key(design, case):
    edit, needle = BROKEN[case]
    d = copy.deepcopy(design)
    edit(d)
    with pytest.raises(DataError) as info:
        spatial_robot_from_dict(d, WHERE)
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"{WHERE}: "), message
    assert needle in message, message


def test_names_that_clash_in_the_model_files_are_refused(design):
    d = copy.deepcopy(design)
    d["attached"][1]["name"] = d["robot"]["point_names"][10] = "LPSI?"  # LPSI? and LPSI_ both clean to LPSI_
    d["attached"][0]["name"] = d["robot"]["point_names"][9] = "LPSI_"
    with pytest.raises(DataError, match=r"^design\.json: .*markers") as info:
        spatial_robot_from_dict(d, WHERE)
    assert "\n" not in str(info.value)


def test_not_an_object_is_refused():
    with pytest.raises(DataError, match=r"^design\.json: expected a JSON object$"):
        spatial_robot_from_dict([], WHERE)  # type: ignore[arg-type]
