"""3D robot exports, each loaded by its real client (yourdfpy, MuJoCo,
OpenSim): every marker lands where :func:`spatial.forward` puts it, the
limits and masses are the model's, OpenSim's inverse kinematics recovers a
3D motion, and a flexion-only chain needs no intermediate bodies."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from spinedesign.files.names import model_name
from spinedesign.kinematics.chain import Structure
from spinedesign.kinematics.spatial import (
    SpatialChain,
    SpatialStructure,
    forward,
    joint_positions,
    link_rotations,
)
from spinedesign.outputs.spatial_exports import (
    SpatialModel,
    angle_names,
    mjcf_bytes,
    osim_bytes,
    trajectory_table,
    urdf_bytes,
)
from spinedesign.recordings.readers import write_trc
from spinedesign.recordings.trial import Trial

#: Body coordinates (x fwd, y up, z right) in the z-up frame of URDF/MJCF, as the writer documents: (x, -z, y).
Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

THREE_AXES = (("flexion", "lateral"), ("flexion", "lateral", "twist"), ("twist",))


def _model(axes=THREE_AXES, starts=(2, 5, 8), owners=(8,), base_on_joint=False, seed=0) -> SpatialModel:
    """A hand-built 9-marker chain (a gentle S in 3D) with attached points
    held off the midline, so that every axis moves some marker."""
    st = SpatialStructure(Structure(9, starts), axes, owners)
    y = np.linspace(0.0, 0.5, 9)
    spine = np.stack([0.03 * np.sin(5 * y), y, 0.01 * np.cos(4 * y)], axis=1)
    spine -= spine[0]  # the base marker at the origin, as the exports assume
    extra = np.array([[0.05, 0.52, 0.06], [-0.04, 0.2, -0.05]])[: len(owners)]
    shape = np.concatenate([spine, extra])
    centres = np.array([[spine[s - 1, 0] + 0.02, spine[s - 1, 1] + 0.01, 0.003 * (-1) ** s] for s in starts])
    if base_on_joint:
        centres[0] = 0.0  # the first joint on the base marker: a base link of no length
    chain = SpatialChain(st, centres, shape)
    rng = np.random.default_rng(seed)
    k, n = st.n_angles, st.n_joints
    names = tuple(f"M{i}" for i in range(8)) + ("T top",) + ("EXTRA/right", "EXTRA left")[: len(owners)]
    com = np.concatenate([shape[[0]], (centres + np.roll(centres, -1, axis=0)) / 2])
    com[-1] = shape[8]
    return SpatialModel(name="3D study/α", chain=chain, point_names=names,
                        joint_names=tuple(f"J{a + 1}" for a in range(n)),
                        lower_rad=-rng.uniform(0.3, 0.5, k), upper_rad=rng.uniform(0.3, 0.6, k),
                        link_mass_kg=rng.uniform(0.2, 1.0, n + 1), link_com_m=com,
                        damping_n_m_s=rng.uniform(0.05, 0.5, k))


MODELS = {
    "three_joints": lambda: _model(),
    "base_on_joint": lambda: _model((("lateral", "twist"), ("flexion", "twist"), ("flexion", "lateral")),
                                    owners=(3, 8), base_on_joint=True, seed=1),
    "flexion_only": lambda: _model((("flexion",),) * 3, owners=(), seed=2),
}


def _configs(model: SpatialModel, n: int = 6, seed: int = 3) -> np.ndarray:
    """Random angle vectors inside the limits, rad, (n, n_angles)."""
    return np.random.default_rng(seed).uniform(model.lower_rad, model.upper_rad, (n, len(model.lower_rad)))


def _names(model: SpatialModel) -> list[str]:
    return [model_name(p) for p in model.point_names]


def _moved_enough(model: SpatialModel, q: np.ndarray) -> None:
    """The configurations move markers by centimetres: a model that ignored its joints would fail."""
    rest = model.chain.shape
    assert np.abs(forward(model.chain, q) - rest).max() > 0.01


# --------------------------------------------------------------------------- #
# URDF
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("case", list(MODELS))
def test_urdf_markers_match_forward(case, tmp_path):
    import yourdfpy

    model = MODELS[case]()
    path = tmp_path / "robot.urdf"
    path.write_bytes(urdf_bytes(model))
    urdf = yourdfpy.URDF.load(str(path))
    q = _configs(model)
    _moved_enough(model, q)
    expected = forward(model.chain, q)
    for t in range(len(q)):
        urdf.update_cfg(dict(zip(angle_names(model), q[t])))
        for i, name in enumerate(_names(model)):
            p = urdf.get_transform(f"marker_{name}", "base_link")[:3, 3]
            assert np.abs(p - Z_UP @ expected[t, i]).max() < 1e-6, (t, name)
    for k, name in enumerate(angle_names(model)):
        joint = urdf.joint_map[name]
        assert joint.type == "revolute"
        assert joint.limit.lower == pytest.approx(model.lower_rad[k], abs=1e-9)
        assert joint.limit.upper == pytest.approx(model.upper_rad[k], abs=1e-9)
        assert float(joint.dynamics.damping) == pytest.approx(model.damping_n_m_s[k], rel=1e-5)
    for a in range(model.chain.n_joints + 1):
        inertial = urdf.link_map["base_link" if a == 0 else f"link_{a}"].inertial
        assert inertial.mass == pytest.approx(model.link_mass_kg[a], rel=1e-8)
        assert np.linalg.eigvalsh(inertial.inertia).min() > 0


def test_urdf_uses_intermediate_links_only_between_axes():
    three = urdf_bytes(MODELS["three_joints"]()).decode()
    flat = urdf_bytes(MODELS["flexion_only"]()).decode()
    # two axes then three then one: 1 + 2 + 0 massless links between them
    assert {"link_1_flexion", "link_2_flexion", "link_2_lateral"} <= set(_link_names(three))
    assert not [n for n in _link_names(flat) if n.startswith("link_") and n.count("_") > 1]
    assert sum(1 for n in _link_names(flat) if not n.startswith("marker_")) == 4  # base + one per joint
    assert flat.count('type="revolute"') == 3


def _link_names(urdf: str) -> list[str]:
    return [el.get("name") for el in ET.fromstring(urdf.encode()).iter("link")]


# --------------------------------------------------------------------------- #
# MJCF
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("case", list(MODELS))
def test_mjcf_sites_and_masses_match_forward(case):
    import mujoco

    model = MODELS[case]()
    mj = mujoco.MjModel.from_xml_string(mjcf_bytes(model).decode())
    data = mujoco.MjData(mj)
    n, k = model.chain.n_joints, len(model.lower_rad)
    assert mj.nq == k and mj.nsite == len(model.point_names)
    assert mj.nbody == n + 2  # world, base and one body per link: no intermediate bodies in MJCF
    q = _configs(model)
    expected = forward(model.chain, q)
    centres, rotations = joint_positions(model.chain, q), link_rotations(model.chain, q)
    for t in range(len(q)):
        data.qpos[:] = q[t]
        mujoco.mj_kinematics(mj, data)
        for i, name in enumerate(_names(model)):
            assert np.abs(data.site(name).xpos - Z_UP @ expected[t, i]).max() < 1e-6, (t, name)
        for a in range(1, n + 1):
            # the link's mass sits at its COM, carried by the link like any of its points
            com = centres[t, a - 1] + rotations[t, a - 1] @ (model.link_com_m[a] - model.chain.centres[a - 1])
            assert np.abs(data.body(f"link_{a}").xipos - Z_UP @ com).max() < 1e-6
    for j, name in enumerate(angle_names(model)):
        jnt = mj.joint(name)
        assert jnt.range == pytest.approx([model.lower_rad[j], model.upper_rad[j]], abs=1e-9)
        assert mj.dof_damping[jnt.dofadr[0]] == pytest.approx(model.damping_n_m_s[j], rel=1e-5)
    assert mj.body_mass[1:] == pytest.approx(model.link_mass_kg, rel=1e-8)
    inertia = mj.body_inertia[1:]  # principal moments, compiled (MuJoCo checks the triangle inequality)
    assert inertia.min() > 0
    assert (inertia.sum(1) - 2 * inertia.max(1) >= -1e-12).all()


def test_mjcf_limits_are_enforced_by_mujoco():
    """Stepping past a limit stops at it: the range is a live limit, not a label."""
    import mujoco

    model = MODELS["three_joints"]()
    mj = mujoco.MjModel.from_xml_string(mjcf_bytes(model).decode())
    mj.opt.gravity[:] = 0
    data = mujoco.MjData(mj)
    data.qpos[0] = model.upper_rad[0] - 1e-3
    data.qvel[0] = 5.0
    for _ in range(200):
        mujoco.mj_step(mj, data)
    assert data.qpos[0] < model.upper_rad[0] + 0.02


# --------------------------------------------------------------------------- #
# OpenSim (its own process: it cannot share one with CasADi)
# --------------------------------------------------------------------------- #
_OSIM_SCRIPT = textwrap.dedent("""
    import json, sys
    import opensim as osim
    model_path, configs_path, out_path, trc = sys.argv[1:5]
    model = osim.Model(model_path)
    state = model.initSystem()
    coords = model.getCoordinateSet()
    markers = model.getMarkerSet()
    out = {"coordinates": [coords.get(i).getName() for i in range(coords.getSize())],
           "ranges": [[coords.get(i).getRangeMin(), coords.get(i).getRangeMax()] for i in range(coords.getSize())],
           "bodies": [[model.getBodySet().get(i).getName(), model.getBodySet().get(i).getMass()]
                      for i in range(model.getBodySet().getSize())],
           "markers": [markers.get(i).getName() for i in range(markers.getSize())], "positions": []}
    for q in json.load(open(configs_path)):
        for i, name in enumerate(out["coordinates"]):
            coords.get(name).setValue(state, q[i], False)
        model.realizePosition(state)
        out["positions"].append([[markers.get(i).getLocationInGround(state).get(j) for j in range(3)]
                                 for i in range(markers.getSize())])
    if trc != "-":
        # Unclamped for IK: the motion is inside the ranges, and with bounds OpenSim's assembler switches to
        # an optimizer that stops short (millimetres of marker error on exact data).
        for i in range(coords.getSize()):
            coords.get(i).set_clamped(False)
        model.initSystem()
        ik = osim.InverseKinematicsTool()
        ik.setModel(model)
        ik.setMarkerDataFileName(trc)
        for i in range(markers.getSize()):
            task = osim.IKMarkerTask()
            task.setName(markers.get(i).getName())
            task.setWeight(1.0)
            task.setApply(True)
            ik.getIKTaskSet().cloneAndAppend(task)
        data = osim.MarkerData(trc)
        ik.setStartTime(data.getStartFrameTime())
        ik.setEndTime(data.getLastFrameTime())
        ik.setResultsDir(".")
        ik.setOutputMotionFileName("ik.mot")
        ik.set_accuracy(1e-9)
        ik.run()
    json.dump(out, open(out_path, "w"))
""")


def _run_opensim(tmp_path: Path, osim: bytes, configs: np.ndarray, trc: Path | None = None) -> dict:
    import importlib.util

    assert importlib.util.find_spec("opensim"), "opensim is a test dependency (pip install -e '.[test]')"
    (tmp_path / "robot.osim").write_bytes(osim)
    (tmp_path / "configs.json").write_text(json.dumps(configs.tolist()))
    (tmp_path / "check.py").write_text(_OSIM_SCRIPT)
    out = tmp_path / "out.json"
    done = subprocess.run([sys.executable, str(tmp_path / "check.py"), str(tmp_path / "robot.osim"),
                           str(tmp_path / "configs.json"), str(out), str(trc) if trc else "-"],
                          check=False, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(out.read_text())


def _read_mot(path: Path) -> tuple[list[str], np.ndarray]:
    """An OpenSim .mot/.sto table: its column labels and values."""
    lines = path.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.strip().lower() == "endheader") + 1
    return lines[start].split("\t"), np.loadtxt(lines[start + 1:], ndmin=2)


def _motion(model: SpatialModel, n_frames: int, rate_hz: float) -> np.ndarray:
    """A smooth 3D motion through every axis, inside the limits, rad (n_frames, n_angles)."""
    t = np.arange(n_frames)[:, None] / rate_hz
    lo, hi = model.lower_rad, model.upper_rad
    k = np.arange(len(lo))
    return (lo + hi) / 2 + 0.4 * (hi - lo) * np.sin(2 * np.pi * (1.0 + 0.3 * k) * t + 0.7 * k)


@pytest.mark.parametrize("case", ["base_on_joint", "flexion_only"])
def test_osim_markers_match_forward(case, tmp_path):
    model = MODELS[case]()
    q = _configs(model)
    out = _run_opensim(tmp_path, osim_bytes(model), q)
    _check_osim(model, q, out)


def test_osim_markers_and_inverse_kinematics_recover_a_3d_motion(tmp_path):
    """Markers where forward() puts them, and OpenSim's own IK on a .trc of a
    3D motion recovers every angle (OpenSim is y up like the body coordinates)."""
    model = MODELS["three_joints"]()
    rate = 100.0
    motion = _motion(model, 50, rate)
    _moved_enough(model, motion)
    trc = tmp_path / "markers.trc"
    write_trc(trc, Trial("motion", tuple(_names(model)), forward(model.chain, motion), rate), units="m")
    q = _configs(model)
    out = _run_opensim(tmp_path, osim_bytes(model), q, trc)
    _check_osim(model, q, out)
    labels, values = _read_mot(tmp_path / "ik.mot")
    assert len(values) == len(motion)
    table = trajectory_table(model, motion, rate)
    for k, name in enumerate(angle_names(model)):
        col = next(i for i, lab in enumerate(labels) if lab.split("/")[-1] in (name, f"{name}_value")
                   or lab.split("/")[-2:] == [name, "value"])
        assert np.abs(values[:, col] - table[f"{name}_deg"].to_numpy()).max() < 0.1, name


def _check_osim(model: SpatialModel, q: np.ndarray, out: dict) -> None:
    names = angle_names(model)
    assert out["coordinates"] == list(names)
    assert np.abs(np.array(out["ranges"]) - np.stack([model.lower_rad, model.upper_rad], 1)).max() < 1e-9
    bodies = dict(out["bodies"])
    n = model.chain.n_joints
    assert list(bodies) == ["base"] + [f"link_{a}" for a in range(1, n + 1)]  # no intermediate bodies
    assert list(bodies.values()) == pytest.approx(list(model.link_mass_kg), rel=1e-8)
    expected = forward(model.chain, q)  # OpenSim's ground is the body frame: y up, z right
    order = [_names(model).index(m) for m in out["markers"]]
    assert sorted(order) == list(range(len(model.point_names)))
    got = np.array(out["positions"])
    assert np.abs(got - expected[:, order]).max() < 1e-6


# --------------------------------------------------------------------------- #
# Replay table, names, bytes
# --------------------------------------------------------------------------- #
def test_trajectory_table_has_units_in_its_columns():
    model = MODELS["three_joints"]()
    q = _motion(model, 7, 50.0)
    table = trajectory_table(model, q, 50.0)
    assert list(table.columns) == ["time_s"] + [f"{a}_deg" for a in angle_names(model)]
    assert angle_names(model) == ("J1_flexion", "J1_lateral", "J2_flexion", "J2_lateral", "J2_twist", "J3_twist")
    assert table["time_s"].to_numpy() == pytest.approx(np.arange(7) / 50.0)
    assert table.iloc[:, 1:].to_numpy() == pytest.approx(np.rad2deg(q), abs=1e-6)
    with pytest.raises(ValueError):
        trajectory_table(model, q[:, :-1], 50.0)


def test_flexion_only_has_one_joint_per_link():
    model = MODELS["flexion_only"]()
    assert angle_names(model) == ("J1_flexion", "J2_flexion", "J3_flexion")
    assert list(trajectory_table(model, np.zeros((2, 3)), 10.0).columns) == [
        "time_s", "J1_flexion_deg", "J2_flexion_deg", "J3_flexion_deg"]
    osim = osim_bytes(model).decode()
    assert osim.count("<Coordinate ") == 3 and osim.count("<Body ") == 4


def test_files_are_deterministic_and_names_clean():
    model = MODELS["three_joints"]()
    for write in (urdf_bytes, mjcf_bytes, osim_bytes):
        data = write(model)
        assert data == write(MODELS["three_joints"]())
        assert data.startswith(b"<?xml") and "spinedesign_3D_study_α".encode() in data
        assert b"T_top" in data and b"EXTRA_right" in data and b"T top" not in data


def test_inconsistent_models_are_refused():
    good = MODELS["three_joints"]()
    fields = dict(good.__dict__)
    with pytest.raises(ValueError, match="names"):
        SpatialModel(**{**fields, "point_names": good.point_names[:-1]})
    with pytest.raises(ValueError, match="lower_rad"):
        SpatialModel(**{**fields, "lower_rad": good.lower_rad[:-1]})
    with pytest.raises(ValueError, match="above"):
        SpatialModel(**{**fields, "lower_rad": good.upper_rad + 0.1})
    with pytest.raises(ValueError, match="unique"):
        SpatialModel(**{**fields, "point_names": ("a b", "a_b") + good.point_names[2:]})
