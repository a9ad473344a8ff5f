"""Per-axis sizing of 3D spines: gravity torques (against the potential
energy and the planar model), where lateral and twist torques come from,
part choice and shortfalls, and the BOM's universal joints and rotary
actuators."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from spinedesign.kinematics.chain import Structure
from spinedesign.kinematics.spatial import SpatialChain, SpatialStructure, joint_positions, link_rotations
from spinedesign.robot.description import Robot, TrialMotion
from spinedesign.robot.sizing import (G, Catalog, PointMass, bom_lines as planar_bom_lines, default_catalog_path,
                                      gravity_torque, load_catalog, size_robot, structure_masses)
from spinedesign.robot.spatial_sizing import (BOM_COLUMNS, axis_table, bom_lines, gravity_torques, size_spatial)
from spinedesign.study.problem import HardwareSpec

RATE = 120.0
FLEX, LAT, TWIST = "flexion", "lateral", "twist"


def _spine(axes, m: int = 7, starts=(2, 4), side_m: float = 0.0) -> SpatialChain:
    """A gently curved spine 0.5 m tall, base marker at the origin, joints above markers 1 and 3;
    its top ``side_m`` to the right."""
    y = np.linspace(0, 0.5, m)
    shape = np.stack([0.03 * np.sin(5 * y), y, side_m * y / 0.5], axis=1)
    centres = np.array([[0.01, 0.09, 0.0], [0.02, 0.26, 0.0]])[: len(starts)]
    return SpatialChain(SpatialStructure(Structure(m, tuple(starts)), tuple(axes)), centres, shape)


def _sines(n: int, amplitudes_deg, seed: int, seconds: float = 2.0) -> np.ndarray:
    """Smooth trunk-like angles (n_frames, n), rad, each within +-amplitude."""
    t = np.arange(int(seconds * RATE))[:, None] / RATE
    phase = np.random.default_rng(seed).uniform(0, 2 * np.pi, (2, n))
    wave = 0.7 * np.sin(2 * np.pi * 0.4 * t + phase[0]) + 0.3 * np.sin(2 * np.pi * 0.9 * t + phase[1])
    return np.deg2rad(np.asarray(amplitudes_deg, float)) * wave


def _trials(chain: SpatialChain, amplitudes_deg) -> list[tuple[np.ndarray, float]]:
    return [(_sines(chain.structure.n_angles, amplitudes_deg, seed), RATE) for seed in (0, 1)]


def _planar_robot(chain: SpatialChain, trials, hw: HardwareSpec) -> Robot:
    """The planar robot of a flexion-only chain (its x, y part) with the same trials."""
    st = chain.structure.structure
    names = tuple(f"M{i}" for i in range(st.n_markers))
    q = np.concatenate([t[0] for t in trials])
    needed = np.stack([q.min(axis=0), q.max(axis=0)], axis=1)
    return Robot(study="t", mode="design", marker_names=names, joint_names=tuple(names[k] for k in st.sites),
                 structure=st, centres=chain.centres[:, :2].copy(), markers=chain.shape[:, :2].copy(),
                 origin=np.zeros(2), allowed_rad=needed + np.array([-0.1, 0.1]), needed_rad=needed, min_link_m=0.0,
                 rms_m=0.0, motions=tuple(TrialMotion(f"t{i}", "S1", None, r, qt) for i, (qt, r) in enumerate(trials)),
                 hardware=hw, record={})


def _names(chain: SpatialChain) -> tuple[list[str], list[str]]:
    sites = [f"M{k}" for k in chain.structure.structure.sites]
    return [f"J{a + 1}" for a in range(chain.n_joints)], sites


def _positions(chain: SpatialChain, q: np.ndarray, masses) -> np.ndarray:
    """Where each mass is, (T, K, 3), from the chain's public kinematics: p = c'_a + Phi_a (r - c_a)."""
    c, rot = joint_positions(chain, q), link_rotations(chain, q)
    out = np.empty((len(q), len(masses), 3))
    for i, m in enumerate(masses):
        if m.link == 0:
            out[:, i] = m.point
        else:
            a = m.link - 1
            out[:, i] = c[:, a] + np.einsum("tij,j->ti", rot[:, a], m.point - chain.centres[a])
    return out


# --------------------------------------------------------------------------- #
# Gravity torques
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("axes", [((FLEX, LAT, TWIST), (LAT, TWIST)), ((TWIST,), (FLEX, LAT, TWIST)),
                                  ((FLEX, LAT), (FLEX,))])
def test_gravity_torques_are_minus_the_gradient_of_the_potential_energy(axes):
    """tau = -dV/dq, V = sum m g y: the torque gravity exerts, positive where it pulls the angle positive."""
    chain = _spine(axes)
    rng = np.random.default_rng(3)
    masses = [PointMass(f"m{i}", float(rng.uniform(0.1, 2.0)), int(rng.integers(0, 3)),
                        rng.uniform([-0.1, 0.0, -0.1], [0.1, 0.6, 0.1])) for i in range(8)]
    k = chain.structure.n_angles
    q = rng.uniform(-0.6, 0.6, (5, k))

    def energy(qq: np.ndarray) -> np.ndarray:
        return G * (_positions(chain, qq, masses)[..., 1] * np.array([m.kg for m in masses])).sum(axis=1)

    tau = gravity_torques(chain, q, masses)
    assert tau.shape == (5, k)
    h = 1e-6
    for i in range(k):
        dq = np.zeros(k)
        dq[i] = h
        np.testing.assert_allclose(tau[:, i], -(energy(q + dq) - energy(q - dq)) / (2 * h), atol=1e-7)
    assert np.abs(tau).max() > 0.1  # not trivially zero


def test_with_flexion_only_the_torques_are_the_planar_ones():
    chain = _spine([(FLEX,), (FLEX,)])
    hw = HardwareSpec()
    trials = _trials(chain, [15, 10])
    robot = _planar_robot(chain, trials, hw)
    planar = structure_masses(robot, load_catalog(), hw, np.array([0.12, 0.08]))
    rng = np.random.default_rng(4)
    # the same masses, pushed off the sagittal plane: a flexion torque does not depend on z
    spatial = [PointMass(m.name, m.kg, m.link, np.r_[m.point, rng.uniform(-0.05, 0.05)]) for m in planar]
    q = robot.all_q()
    np.testing.assert_allclose(gravity_torques(chain, q, spatial), gravity_torque(robot, q, planar), atol=1e-12)


def _column(chain: SpatialChain, joint: int, axis: str) -> int:
    s = chain.structure
    return int(np.flatnonzero((s.angle_joint == joint) & (np.array(s.angle_axis) == axis))[0])


def test_a_lateral_bend_makes_a_lateral_torque_and_twist_needs_a_bend_and_an_offset_load():
    """A straight upright chain, its loads on the midline: J1 has all three axes, J2 bends."""
    st = SpatialStructure(Structure(5, (2, 4)), ((FLEX, LAT, TWIST), (FLEX, LAT)))
    shape = np.stack([np.zeros(5), np.linspace(0, 0.6, 5), np.zeros(5)], axis=1)
    chain = SpatialChain(st, np.array([[0, 0.1, 0.0], [0, 0.35, 0.0]]), shape)
    masses = [PointMass("trunk", 1.5, 1, np.array([0, 0.25, 0.0])), PointMass("head", 3.0, 2, np.array([0, 0.6, 0.0]))]
    lat1, tw1, fl2 = _column(chain, 0, LAT), _column(chain, 0, TWIST), _column(chain, 1, FLEX)

    def tau(**angles: float) -> np.ndarray:
        q = np.zeros((1, st.n_angles))
        for col, value in angles.items():
            q[0, {"lat1": lat1, "tw1": tw1, "fl2": fl2}[col]] = value
        return gravity_torques(chain, q, masses)[0]

    np.testing.assert_allclose(tau(), 0, atol=1e-12)  # upright: every load on every axis's line
    np.testing.assert_allclose(tau(tw1=0.4), 0, atol=1e-12)  # twisting upright moves nothing sideways
    bent = tau(lat1=0.3)
    # bent to the right: gravity pulls further right, G sum m (z - z_c) about the forward axis
    expected = G * (1.5 * 0.15 + 3.0 * 0.5) * np.sin(0.3)
    assert bent[lat1] == pytest.approx(expected, rel=1e-12) and bent[lat1] > 0
    assert abs(bent[tw1]) < 1e-12  # the loads lie on the tilted twist axis
    assert abs(tau(fl2=0.4)[tw1]) < 1e-12  # off the axis, but the twist axis is vertical
    both = tau(lat1=0.3, fl2=0.4)  # tilted axis and a load off it (head forward of J1's twist axis)
    assert abs(both[tw1]) > 0.1
    assert tau(lat1=0.3, fl2=-0.4)[tw1] == pytest.approx(-both[tw1], rel=1e-9)


# --------------------------------------------------------------------------- #
# Sizing
# --------------------------------------------------------------------------- #
@pytest.fixture(scope="module")
def three_axis():
    """J1 at M1 with flexion, lateral and twist; J2 at M3 flexing: sized with the shipped catalogue."""
    chain = _spine([(FLEX, LAT, TWIST), (FLEX,)], side_m=0.01)
    hw, cat = HardwareSpec(), load_catalog()
    trials = _trials(chain, [20, 15, 30, 15])
    joints, sites = _names(chain)
    return chain, hw, cat, trials, size_spatial(chain, trials, hw, cat, joints, sites)


def test_every_axis_gets_a_part_when_the_catalogue_has_one(three_axis):
    chain, hw, cat, trials, sizing = three_axis
    assert sizing.ok, sizing.shortfalls
    assert [(a.joint, a.site, a.axis, a.mechanism) for a in sizing.axes] == [
        ("J1", "M1", FLEX, "cylinder"), ("J1", "M1", LAT, "cylinder"), ("J1", "M1", TWIST, "rotary"),
        ("J2", "M3", FLEX, "cylinder")]
    q = np.concatenate([t[0] for t in trials])
    for k, a in enumerate(sizing.axes):
        assert a.needs_met and a.part and a.torque_needed_n_m > 0
        assert a.range_needed_deg == pytest.approx(tuple(np.rad2deg([q[:, k].min(), q[:, k].max()])))
        kind = cat.table.set_index("part").loc[a.part, "kind"]
        assert kind == a.mechanism
        if a.mechanism == "cylinder":
            assert a.stroke_mm >= a.stroke_needed_mm > 0 and a.lever_mm > 0
        else:
            assert a.lever_mm is None and a.stroke_mm is None
            assert a.torque_available_n_m >= a.torque_needed_n_m
    assert [(m.bend, bool(m.part)) for m in sizing.modules] == [("ujoint", True), ("pin", False)]
    assert sizing.modules[0].torque_available_n_m >= sizing.modules[0].torque_needed_n_m
    assert sizing.link_mass_kg.shape == (3,) and sizing.link_com_m.shape == (3, 3)
    assert sizing.link_mass_kg.sum() == pytest.approx(sum(m.kg for m in sizing.masses))
    ends = np.concatenate([chain.shape[:1], chain.centres, chain.shape[-1:]])
    length = np.linalg.norm(np.diff(ends, axis=0), axis=1).sum()
    assert sizing.payload_kg == pytest.approx(hw.head_kg + hw.arms_kg + hw.skin_kg_per_m * length)
    table = axis_table(sizing)
    assert len(table) == 4 and table.range_needed_deg.str.fullmatch(r"-?\d+\.\d\.\.-?\d+\.\d").all()
    assert {"torque_needed_n_m", "torque_available_n_m", "speed_peak_deg_s", "stroke_mm", "lever_mm"} <= set(table)


def test_flexion_only_sizing_picks_the_planar_parts():
    chain = _spine([(FLEX,), (FLEX,)])
    hw, cat = HardwareSpec(), load_catalog()
    trials = _trials(chain, [15, 10])
    robot = _planar_robot(chain, trials, hw)
    planar = size_robot(robot, cat, hw)
    joints, sites = _names(chain)
    spatial = size_spatial(chain, trials, hw, cat, joints, sites)
    assert planar.ok and spatial.ok
    for a, s in zip(spatial.axes, planar.joints):
        assert a.parts == tuple(p.part for p in (s.lever, s.cylinder, s.guide, s.damper))
        assert a.torque_needed_n_m == pytest.approx(hw.safety_factor * s.peak_gravity_nm)
    ours, theirs = bom_lines(chain, spatial, hw, cat), planar_bom_lines(robot, planar)
    assert list(ours.columns) == list(theirs.columns) == list(BOM_COLUMNS)
    assert ours.total_mass_kg.sum() == pytest.approx(theirs.total_mass_kg.sum(), abs=1e-4)
    assert ours.total_cost_eur.sum() == pytest.approx(theirs.total_cost_eur.sum(), abs=0.02)
    assert not ours.kind.isin(["ujoint", "rotary"]).any()


def _tiny_catalogue(tmp_path, keep) -> Catalog:
    table = pd.read_csv(default_catalog_path())
    path = tmp_path / "tiny.csv"
    table[table.apply(keep, axis=1)].to_csv(path, index=False)
    return load_catalog(path)


def test_a_weak_catalogue_names_the_joint_and_axis_that_fall_short(tmp_path):
    chain = _spine([(FLEX, LAT, TWIST), (FLEX,)])
    hw = HardwareSpec(head_kg=6.0, arms_kg=6.0)
    weak = _tiny_catalogue(tmp_path, lambda r: r.kind not in ("cylinder", "rotary", "ujoint")
                           or r.part in ("CYL-10x60", "ROT-10-90", "UJ-16"))
    trials = _trials(chain, [25, 20, 50, 15])
    sizing = size_spatial(chain, trials, hw, weak, *_names(chain))
    assert not sizing.ok
    lines = "\n".join(sizing.shortfalls)
    assert "joint J1 (above M1), lateral axis: needs" in lines and "-bend torque" in lines
    assert "joint J1 (above M1), flexion axis: needs" in lines
    assert "joint J1 (above M1), twist axis: needs" in lines and "of twist torque" in lines
    twist = next(a for a in sizing.axes if a.axis == TWIST)
    assert not twist.needs_met and twist.part == "" and twist.parts == ("ROT-10-90",)
    assert twist.torque_available_n_m < twist.torque_needed_n_m
    assert all(line.startswith("joint J") for line in sizing.shortfalls)
    bom = bom_lines(chain, sizing, hw, weak)
    assert not bom[bom.part == "ROT-10-90"].meets_needs.any()
    # a twist range beyond the actuator's rotation is named too
    wide = [(np.c_[q[:, :2], 2.0 * q[:, 2:3], q[:, 3:]], r) for q, r in trials]
    lines = size_spatial(chain, wide, hw, weak, *_names(chain)).shortfalls
    assert any("twist axis: needs" in x and "deg of rotation" in x and "turns 90 deg" in x for x in lines)


def test_a_catalogue_without_3d_parts_still_sizes_planar_designs_and_says_what_a_3d_one_lacks(tmp_path):
    table = pd.read_csv(default_catalog_path())
    old = table[~table.kind.isin(["ujoint", "rotary"])].drop(columns=["rated_torque_n_m", "rated_pressure_mpa",
                                                                       "angle_deg"])
    path = tmp_path / "old.csv"
    old.to_csv(path, index=False)
    cat = load_catalog(path)
    flat = _spine([(FLEX,), (FLEX,)])
    trials = _trials(flat, [15, 10])
    robot = _planar_robot(flat, trials, HardwareSpec())
    a, b = size_robot(robot, cat), size_robot(robot, load_catalog())
    assert [s.cylinder.part for s in a.joints] == [s.cylinder.part for s in b.joints] and a.ok
    chain = _spine([(FLEX, LAT, TWIST), (FLEX,)])
    sizing = size_spatial(chain, _trials(chain, [20, 15, 30, 15]), HardwareSpec(), cat, *_names(chain))
    assert sizing.shortfalls == (
        "joint J1 (above M1), universal joint: the catalogue has no universal joint (kind ujoint)",
        "joint J1 (above M1), twist axis: the catalogue has no rotary actuator (kind rotary)")


# --------------------------------------------------------------------------- #
# BOM
# --------------------------------------------------------------------------- #
def test_the_bom_has_the_universal_joint_and_the_rotary_actuator(three_axis):
    chain, hw, cat, _, sizing = three_axis
    bom = bom_lines(chain, sizing, hw, cat)
    assert list(bom.columns) == list(BOM_COLUMNS) and bom.meets_needs.all()
    uj = bom[bom.kind == "ujoint"]
    assert list(uj["where"]) == ["J1 (M1)"] and list(uj.quantity) == [1]
    rot = bom[bom.kind == "rotary"]
    assert list(rot["where"]) == ["J1 (M1) twist"] and rot.part.iloc[0] == sizing.axes[2].part
    assert list(bom[bom.kind == "cylinder"]["where"]) == ["J1 (M1) flexion", "J1 (M1) lateral", "J2 (M3) flexion"]
    assert bom[bom.kind == "valve"].quantity.sum() == 4  # one per actuator
    # J1: the cross replaces the pin, the twist stage has its axle; J2 has the planar pin
    assert bom[(bom.kind == "axle")].groupby("where").quantity.sum().to_dict() == {"J1 (M1)": 1, "J2 (M3)": 1}
    assert (bom.kind == "extrusion").sum() == 3
    assert np.allclose(bom.total_mass_kg, bom.unit_mass_kg * bom.quantity, atol=1e-4)
    # the BOM's joint hardware is what the mass model carries
    parts = bom[bom.kind != "extrusion"]
    valves = parts[parts.kind == "valve"].total_mass_kg.sum()  # on the base manifold, not on the spine
    carried = sum(m.kg for m in sizing.masses if m.name.startswith(("joint ", "rotary ")))
    assert parts.total_mass_kg.sum() - valves == pytest.approx(carried, abs=1e-3)
