"""Manufacturing outputs: catalogue, mass model, actuator sizing, BOM, robot
descriptions (checked with yourdfpy, MuJoCo and OpenSim), trajectories, the
spec sheet (checked in headless Chromium) and the export command."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from _cli import one_line_error, run
from spinedesign.pipeline import sized
from spinedesign.errors import DataError, SizingError
from spinedesign.outputs.exports import EXPORT_FILES
from spinedesign.robot.sizing import (PointMass, cylinder_forces_n, default_catalog_path, gravity_torque,
                                      load_catalog, size_robot, trial_speeds)
from spinedesign.recordings.readers import write_trc
from spinedesign.study.problem import problem_from_dict
from spinedesign.study.study import load_study
from spinedesign.recordings.trial import Trial
from spinedesign.robot.description import load_design

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

pytestmark = pytest.mark.slow  # nearly every test uses the bundled study's designs (conftest: made, paper_made)


@pytest.fixture(scope="module")
def robot(made):
    return load_design(made / "design.json")


@pytest.fixture(scope="module")
def sizing(robot):
    return size_robot(robot)


@pytest.fixture(scope="module")
def sample_q(robot) -> np.ndarray:
    q = robot.all_q()
    return q[np.linspace(0, len(q) - 1, 25).astype(int)]


# --------------------------------------------------------------------------- #
# Catalogue, forces, sizing
# --------------------------------------------------------------------------- #
def test_the_papers_cylinder_gives_101_and_86_newtons():
    cat = load_catalog()
    row = cat.of("cylinder").query("bore_mm == 16 and rod_mm == 6").iloc[0]
    advance, retract = cylinder_forces_n(row, 0.5)
    assert round(advance) == 101 or abs(advance - 101) < 1.0
    assert abs(retract - 86.0) < 0.6


def test_every_joint_is_sized_within_its_parts(robot, sizing):
    assert sizing.ok and len(sizing.joints) == robot.n_joints
    sf = sizing.hardware.safety_factor
    for j, s in enumerate(sizing.joints):
        assert s.cylinder.stroke_mm / 1000 >= s.stroke_needed_m
        r = s.lever_arm_m
        lo, hi = robot.needed_rad[j]
        assert s.stroke_needed_m == pytest.approx(r * (np.tan(hi) - np.tan(lo)))
        for need, have in zip(s.force_needed_n, s.force_available_n):
            assert have >= need
        # The safety factor is applied to the larger of the peak demands at q = 0 at least.
        assert max(s.force_needed_n) >= sf * max(s.peak_demand_nm) / r * np.cos(max(abs(lo), abs(hi))) ** 2 - 1e-9
        assert s.piston_speed_needed_mm_s <= s.cylinder.max_speed_mm_s
        assert s.guide.travel_mm >= s.cylinder.stroke_mm and s.damper.travel_mm >= s.cylinder.stroke_mm
        rod = s.rod_position_m(robot.all_q()[:, j])
        assert rod.min() >= -1e-9 and rod.max() <= s.stroke_m + 1e-9


def test_sizing_picks_the_cheapest_feasible_choice(robot, sizing):
    """Brute force over the catalogue with the same rules must not find a cheaper set."""
    cat = sizing.catalog
    hw = sizing.hardware
    q_all = robot.all_q()
    qdot_all = trial_speeds(robot)
    for j, s in enumerate(sizing.joints):
        tau = sizing.gravity_nm[:, j]
        lo, hi = robot.needed_rad[j]
        upper = robot.link_lengths_m[j + 1] - hw.module_allowance_mm / 1000
        chosen_cost = sum(float(p.unit_cost_eur) for p in (s.cylinder, s.lever, s.guide, s.damper))
        for _, lever in cat.of("lever").iterrows():
            r = lever.lever_arm_mm / 1000
            if r > upper:
                continue
            for _, cyl in cat.of("cylinder").iterrows():
                guide = cat.of("guide").query("travel_mm >= @cyl.stroke_mm").sort_values("travel_mm")
                damper = cat.of("damper").query("travel_mm >= @cyl.stroke_mm").sort_values("travel_mm")
                if guide.empty or damper.empty or cyl.stroke_mm / 1000 < r * (np.tan(hi) - np.tan(lo)):
                    continue
                c = damper.iloc[0].damping_n_s_per_m
                sec2 = 1 / np.cos(q_all[:, j]) ** 2
                force = (-tau + c * r ** 2 * sec2 ** 2 * qdot_all[:, j]) / (r * sec2)
                adv, ret = cylinder_forces_n(cyl, hw.pressure_mpa)
                flex, ext = hw.safety_factor * max(force.max(), 0), hw.safety_factor * max(-force.min(), 0)
                ok = (adv >= flex and ret >= ext) or (ret >= flex and adv >= ext)
                ok &= np.abs(r * sec2 * qdot_all[:, j]).max() * 1000 <= cyl.max_speed_mm_s
                if ok:
                    cost = lever.unit_cost_eur + cyl.unit_cost_eur + guide.iloc[0].unit_cost_eur + \
                        damper.iloc[0].unit_cost_eur
                    assert cost >= chosen_cost - 1e-9, (s.joint, lever.part, cyl.part)


def test_gravity_torque_of_a_known_mass(robot):
    """One kilogram 0.1 m in front of the top joint: 0.981 N m of flexion there,
    and its moment arm about every lower joint."""
    top = robot.centres[-1]
    mass = PointMass("probe", 1.0, robot.n_joints, top + np.array([0.1, 0.0]))
    q = np.zeros((1, robot.n_joints))
    tau = gravity_torque(robot, q, [mass])[0]
    assert tau[-1] == pytest.approx(9.80665 * 0.1)
    for j in range(robot.n_joints):
        assert tau[j] == pytest.approx(9.80665 * (top[0] + 0.1 - robot.centres[j, 0]))
    q = np.full((1, robot.n_joints), 0.0)
    q[0, -1] = np.pi / 2  # flexed a right angle: the probe swings below the axis, no moment
    assert gravity_torque(robot, q, [mass])[0][-1] == pytest.approx(0.0, abs=1e-12)


def test_a_weak_catalogue_is_a_clear_shortfall(robot, tmp_path, capsys, made):
    cat = pd.read_csv(default_catalog_path())
    weak = cat[(cat.kind != "cylinder") | (cat.bore_mm == 10)]
    path = tmp_path / "weak.csv"
    weak.to_csv(path, index=False)
    with pytest.raises(SizingError, match=r"joint J\d \(above \w+\): needs .* N m of (flexion|extension) torque"):
        sized(robot, load_catalog(path), allow_shortfall=False)
    out = tmp_path / "o"
    code, _, err = run(["export", "bom", made / "design.json", "--catalog", path, "--out", out], capsys)
    assert "torque" in one_line_error(code, err)
    assert not out.exists() or not any(out.iterdir())
    code, _, err = run(["export", "all", made / "design.json", "--catalog", path, "--out", out,
                        "--allow-shortfall"], capsys)
    assert code == 0, err
    assert "warning" in err
    assert not pd.read_csv(out / "bom.csv").meets_needs.all()
    assert "NOT BUILDABLE" in (out / "spec.md").read_text()


@pytest.mark.parametrize("edit, needle", [
    (lambda t: t.drop(columns=["bore_mm"]), "column 'bore_mm' is missing"),
    (lambda t: t[t.kind != "guide"], "no 'guide' part"),
    (lambda t: t.assign(kind=t.kind.replace("valve", "widget")), "unknown kind 'widget'"),
    (lambda t: t.assign(stroke_mm=t.stroke_mm.astype(object).where(t.kind != "cylinder", "long")),
     "column stroke_mm: 'long' is not a number"),
    (lambda t: pd.concat([t, t.iloc[[1]]]), "listed twice"),
])
def test_bad_catalogues_name_the_problem(tmp_path, capsys, made, edit, needle):
    path = tmp_path / "cat.csv"
    edit(pd.read_csv(default_catalog_path())).to_csv(path, index=False)
    with pytest.raises(DataError, match="cat.csv"):
        load_catalog(path)
    code, _, err = run(["export", "bom", made / "design.json", "--catalog", path, "--out", tmp_path / "o"], capsys)
    assert needle in one_line_error(code, err)


# --------------------------------------------------------------------------- #
# BOM
# --------------------------------------------------------------------------- #
def test_bom_lines_and_workbook_agree(robot, sizing, made):
    bom = pd.read_csv(made / "bom.csv")
    kinds = set(bom.kind)
    assert {"axle", "bearing", "bracket", "cylinder", "lever", "guide", "damper", "fitting", "valve", "fastener",
            "extrusion"} <= kinds
    assert (bom.kind == "cylinder").sum() == robot.n_joints
    assert np.allclose(bom.total_mass_kg, bom.unit_mass_kg * bom.quantity, atol=1e-4)
    ext = bom[bom.kind == "extrusion"]
    links = pd.read_csv(made / "links.csv")
    assert np.allclose(sorted(ext.cut_length_mm), sorted(links.cut_length_mm[links.cut_length_mm > 0]), atol=0.1)
    assert np.allclose(links.cut_length_mm, np.maximum(links.length_mm - 20 * np.r_[1, [2] * (len(links) - 2), 1],
                                                        0), atol=0.1)
    book = pd.read_excel(made / "bom.xlsx", sheet_name=None)
    assert set(book) == {"bom", "summary", "joints", "links", "mass_model"}
    assert book["bom"].total_cost_eur.sum() == pytest.approx(bom.total_cost_eur.sum())
    assert book["summary"].total_cost_eur.sum() == pytest.approx(bom.total_cost_eur.sum())
    model_kg = book["mass_model"].kg.sum()
    hw = sizing.hardware
    payload = hw.head_kg + hw.arms_kg + hw.skin_kg_per_m * robot.link_lengths_m.sum()
    valves = bom[bom.kind == "valve"].total_mass_kg.sum()  # on the base manifold, not on the spine
    assert model_kg == pytest.approx(bom.total_mass_kg.sum() - valves + payload, rel=1e-3)


# --------------------------------------------------------------------------- #
# Robot descriptions, loaded by their real clients
# --------------------------------------------------------------------------- #
def test_urdf_markers_match_the_design_kinematics(robot, sizing, made, sample_q):
    import yourdfpy
    urdf = yourdfpy.URDF.load(str(made / "robot.urdf"))
    expected = robot.marker_positions(sample_q)
    for t, q in enumerate(sample_q):
        urdf.update_cfg({s.joint: q[j] for j, s in enumerate(sizing.joints)})
        for i, name in enumerate(robot.marker_names):
            p = urdf.get_transform(f"marker_{name}", "base_link")[:3, 3]
            assert np.abs(p - [expected[t, i, 0], 0.0, expected[t, i, 1]]).max() < 1e-6
    for j, s in enumerate(sizing.joints):
        joint = urdf.joint_map[s.joint]
        assert joint.type == "revolute"
        assert joint.limit.lower <= robot.needed_rad[j, 0] + 1e-9 and joint.limit.upper >= robot.needed_rad[j, 1] - 1e-9
        assert joint.limit.lower >= robot.allowed_rad[j, 0] - 1e-9 and joint.limit.upper <= robot.allowed_rad[j, 1] + 1e-9
        assert joint.limit.effort == pytest.approx(s.effort_nm, rel=1e-5)
        assert joint.limit.velocity == pytest.approx(s.velocity_rad_s, rel=1e-5)


def test_mjcf_sites_and_gravity_match_the_design(robot, sizing, made, sample_q):
    import mujoco
    model = mujoco.MjModel.from_xml_path(str(made / "robot.xml"))
    data = mujoco.MjData(model)
    assert model.nq == robot.n_joints and model.nsite == len(robot.marker_names) and model.nu == robot.n_joints
    expected = robot.marker_positions(sample_q)
    tau = gravity_torque(robot, sample_q, list(sizing.masses))
    for t, q in enumerate(sample_q):
        data.qpos[:] = q
        data.qvel[:] = 0
        mujoco.mj_forward(model, data)
        for i, name in enumerate(robot.marker_names):
            assert np.abs(data.site(name).xpos - [expected[t, i, 0], 0.0, expected[t, i, 1]]).max() < 1e-6
        # MuJoCo's bias force at rest is minus gravity's generalised force: the same mass model, another engine.
        assert np.abs(data.qfrc_bias + tau[t]).max() < 1e-6
    total = sum(m.kg for m in sizing.masses if m.link > 0)
    assert model.body_mass[2:].sum() == pytest.approx(total, rel=1e-6)
    for j, s in enumerate(sizing.joints):
        assert model.jnt_range[j][0] <= robot.needed_rad[j, 0] + 1e-9
        assert model.actuator_ctrlrange[j][1] == pytest.approx(s.effort_nm, rel=1e-5)


def test_paper_mode_robot_loads_in_every_client(paper_made, tmp_path):
    """Paper mode puts the first joint on the base marker (a base link of no
    length); every client must still load the robot and place its markers."""
    import mujoco
    import yourdfpy

    robot = load_design(paper_made / "design.json")
    sizing = size_robot(robot)
    assert robot.link_lengths_m[0] < 1e-9 or robot.joint_names[0] != robot.marker_names[0]
    q = robot.all_q()[::700]
    expected = robot.marker_positions(q)
    urdf = yourdfpy.URDF.load(str(paper_made / "robot.urdf"))
    model = mujoco.MjModel.from_xml_path(str(paper_made / "robot.xml"))
    data = mujoco.MjData(model)
    for t in range(len(q)):
        urdf.update_cfg({s.joint: q[t, j] for j, s in enumerate(sizing.joints)})
        data.qpos[:] = q[t]
        mujoco.mj_kinematics(model, data)
        for i, name in enumerate(robot.marker_names):
            want = [expected[t, i, 0], 0.0, expected[t, i, 1]]
            assert np.abs(urdf.get_transform(f"marker_{name}", "base_link")[:3, 3] - want).max() < 1e-6
            assert np.abs(data.site(name).xpos - want).max() < 1e-6
    script = tmp_path / "load.py"
    script.write_text("import sys, opensim as osim\nm = osim.Model(sys.argv[1])\ns = m.initSystem()\n"
                      "print(m.getNumCoordinates(), m.getMarkerSet().getSize())\n")
    done = subprocess.run([sys.executable, str(script), str(paper_made / "robot.osim")], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split()[-2:] == [str(robot.n_joints), str(len(robot.marker_names))]


_IK_SCRIPT = textwrap.dedent("""
    import sys, opensim as osim
    model_path, trc, out, clamped = sys.argv[1:5]
    model = osim.Model(model_path)
    if clamped == "no":
        for i in range(model.getCoordinateSet().getSize()):
            model.updCoordinateSet().get(i).set_clamped(False)
    model.initSystem()
    ik = osim.InverseKinematicsTool()
    ik.setModel(model)
    ik.setMarkerDataFileName(trc)
    tasks = ik.getIKTaskSet()
    for i in range(model.getMarkerSet().getSize()):
        task = osim.IKMarkerTask()
        task.setName(model.getMarkerSet().get(i).getName())
        task.setWeight(1.0)
        task.setApply(True)
        tasks.cloneAndAppend(task)
    data = osim.MarkerData(trc)
    ik.setStartTime(data.getStartFrameTime())
    ik.setEndTime(data.getLastFrameTime())
    ik.setResultsDir(out)
    ik.setOutputMotionFileName(out + "/ik.mot")
    ik.set_accuracy(1e-8)
    ik.run()
""")


def _opensim_rms_mm(model: Path, trc: Path, out: Path, clamped: bool, n_markers: int) -> float:
    script = out / "ik.py"
    script.write_text(_IK_SCRIPT)
    # OpenSim and CasADi cannot share a process: run OpenSim in its own.
    done = subprocess.run([sys.executable, str(script), str(model), str(trc), str(out), "yes" if clamped else "no"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    errors = np.loadtxt(out / "_ik_marker_errors.sto", skiprows=7)
    return float(np.sqrt(errors[:, 1].sum() / (len(errors) * n_markers)) * 1000)


def test_opensim_inverse_kinematics_matches_the_design_error(robot, made, tmp_path):
    import importlib.util
    assert importlib.util.find_spec("opensim"), "opensim is a test dependency (pip install -e '.[test]')"
    study = load_study(problem_from_dict(robot.record["problem"]))
    trial = study.trials[0]
    assert not np.isnan(trial.xy).any()  # the RMS below counts every sample
    trc = tmp_path / "markers.trc"
    xy = trial.xy - robot.origin  # the robot's frame: base marker at the origin, y up as in OpenSim
    positions = np.concatenate([xy, np.zeros(xy.shape[:2] + (1,))], axis=2)
    write_trc(trc, Trial(trial.name, study.marker_names, positions, trial.trial.rate_hz), units="m")
    design_rms = robot.record["trial_rms_mm"][trial.name]
    (tmp_path / "clamped").mkdir()
    (tmp_path / "free").mkdir()
    m = len(study.marker_names)
    clamped = _opensim_rms_mm(made / "robot.osim", trc, tmp_path / "clamped", clamped=True, n_markers=m)
    free = _opensim_rms_mm(made / "robot.osim", trc, tmp_path / "free", clamped=False, n_markers=m)
    # OpenSim's IK on the design's own model reproduces its error; ours is the box-constrained optimum, so
    # OpenSim cannot beat it inside the limits, and without the limits it can only go lower.
    assert clamped == pytest.approx(design_rms, rel=0.01)
    assert clamped >= design_rms - 1e-3
    assert free <= design_rms + 1e-3


# --------------------------------------------------------------------------- #
# Trajectories
# --------------------------------------------------------------------------- #
def test_trajectories_replay_every_trial(robot, sizing, made):
    files = sorted((made / "trajectories").glob("*.csv"))
    assert {f.stem for f in files} == {m.trial for m in robot.motions}
    for m in robot.motions:
        t = pd.read_csv(made / "trajectories" / f"{m.trial}.csv")
        names = [s.joint for s in sizing.joints]
        assert list(t.columns) == ["time_s"] + [f"{j}_angle_deg" for j in names] + [f"{j}_rod_mm" for j in names]
        assert len(t) == len(m.q)
        assert np.allclose(np.diff(t.time_s), 1 / m.rate_hz, atol=1e-6)
        assert np.allclose(np.deg2rad(t[[f"{j}_angle_deg" for j in names]].to_numpy()), m.q, atol=1e-7)
        for j, s in enumerate(sizing.joints):
            rod = t[f"{s.joint}_rod_mm"].to_numpy()
            assert rod.min() >= -1e-3 and rod.max() <= s.cylinder.stroke_mm + 1e-3
            # Rod position maps back to the angle through x = r tan(q).
            sign = 1 if s.advance_flexes else -1
            x = sign * (rod / 1000 - (0 if s.advance_flexes else s.stroke_m))
            back = np.arctan(x / s.lever_arm_m + np.tan(s.mechanical_range_rad[0]))
            assert np.allclose(back, m.q[:, j], atol=1e-5)


# --------------------------------------------------------------------------- #
# Export from design.json, and its bad input
# --------------------------------------------------------------------------- #
def test_export_reproduces_the_optimize_outputs(made, tmp_path, capsys):
    out = tmp_path / "again"
    code, stdout, err = run(["export", "all", made / "design.json", "--out", out], capsys)
    assert code == 0, err
    for names in EXPORT_FILES.values():
        for name in names:
            if name == "trajectories":
                for f in (made / name).iterdir():
                    assert f.read_bytes() == (out / name / f.name).read_bytes()
            else:
                assert (made / name).read_bytes() == (out / name).read_bytes(), name
    code, _, err = run(["export", "urdf", made / "design.json", "--out", out], capsys)
    assert "--force" in one_line_error(code, err)
    code, _, err = run(["export", "urdf", made / "design.json", "--out", out, "--force"], capsys)
    assert code == 0, err
    code, _, err = run(["export", "gcode", made / "design.json"], capsys)
    assert "export kind 'gcode'" in one_line_error(code, err)


def _edited(made: Path, tmp_path: Path, edit) -> Path:
    d = json.loads((made / "design.json").read_text())
    edit(d)
    path = tmp_path / "design.json"
    path.write_text(json.dumps(d))
    return path


def _move_centre(d):
    d["robot"]["centres_mm"][2][1] += 30.0


def _out_of_range(d):
    d["motion"][0]["angles_deg"][5][1] = 40.0


def _drop_joint(d):
    d["joints"] = d["joints"][:-1]


@pytest.mark.parametrize("edit, needle", [
    (lambda d: d.pop("format_version"), "no format_version"),
    (lambda d: d.update(format_version=1), "format_version 1"),
    (lambda d: d.pop("motion"), "motion: Field required"),
    (_move_centre, "link_lengths_mm[1]"),
    (_out_of_range, "leave the allowed"),
    (_drop_joint, "joints has 3 entries for 4 joints"),
    (lambda d: d["robot"].update(starts=[1, 1, 3, 7]), "robot.starts"),
    (lambda d: d["motion"][0].update(angles_deg=[[0.0, "x", 0.0, 0.0]]), "angles_deg"),
])
def test_a_broken_design_file_is_refused(made, tmp_path, capsys, edit, needle):
    path = _edited(made, tmp_path, edit)
    code, _, err = run(["export", "all", path, "--out", tmp_path / "o"], capsys)
    line = one_line_error(code, err)
    assert "design.json" in line and needle in line
    assert not (tmp_path / "o").exists()


def test_not_json_and_missing_files(tmp_path, capsys):
    bad = tmp_path / "design.json"
    bad.write_text("{ nope")
    assert "not valid JSON" in one_line_error(*run(["export", "all", bad], capsys)[::2])
    assert "no such design file" in one_line_error(*run(["export", "all", tmp_path / "none.json"], capsys)[::2])


# --------------------------------------------------------------------------- #
# Spec sheet
# --------------------------------------------------------------------------- #
def test_spec_markdown_covers_the_sheet(made, robot):
    md = (made / "spec.md").read_text()
    for heading in ("## Study and data", "## Constraints", "## Why this joint count", "## Joints", "## Links",
                    "## Bill of materials (summary)", "## Plots"):
        assert heading in md
    for word in ("peak_gravity_torque_nm", "lever_arm_mm", "stroke_mm", "cylinder", "needed_max_deg",
                 "allowed_max_deg", "peak_speed_deg_s", "cut_length_mm", "Total:"):
        assert word in md
    for name in robot.joint_names:
        assert name in md


def test_spec_html_is_self_contained(made):
    html = (made / "spec.html").read_text()
    import re
    refs = re.findall(r'(?:src|href)="([^"]*)"', html)
    assert refs and all(r.startswith("data:image/png;base64,") for r in refs)
    assert "<script" not in html and "http://" not in html and "https://" not in html


def test_spec_html_renders_in_headless_chromium(made, tmp_path):
    from playwright import sync_api  # a test dependency: a broken install fails even without the browser
    if CHROMIUM is None:
        if os.environ.get("SPINEDESIGN_REQUIRE_BROWSER"):
            pytest.fail("chromium is not installed but SPINEDESIGN_REQUIRE_BROWSER is set")
        pytest.skip("Debian's chromium is not installed (.ci/run installs it)")
    requests = []
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=[
            "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
            "--disable-sync", "--no-first-run"])
        try:
            page = browser.new_page(viewport={"width": 1200, "height": 900})
            page.on("request", lambda r: requests.append(r.url))
            page.goto((made / "spec.html").resolve().as_uri())
            page.wait_for_load_state("load")
            images = page.evaluate("Array.from(document.images).map(i => [i.complete, i.naturalWidth])")
            tables = page.evaluate("document.querySelectorAll('table').length")
            headings = page.evaluate("Array.from(document.querySelectorAll('h2')).map(h => h.textContent)")
            width = page.evaluate("document.documentElement.scrollWidth")
            shot = tmp_path / "spec.png"
            page.screenshot(path=str(shot), full_page=True)
        finally:
            browser.close()
    assert len(images) == 4 and all(ok and w > 100 for ok, w in images)
    assert tables >= 6 and "Joints" in headings and "Bill of materials (summary)" in headings
    assert width <= 1200  # nothing runs off the page sideways
    assert [r for r in requests if not r.startswith(("file:", "data:"))] == []  # nothing fetched from outside
    from PIL import Image
    img = np.asarray(Image.open(shot).convert("L"))
    assert img.shape[1] == 1200 and img.shape[0] > 2000
    assert (img < 100).mean() > 0.005  # text and plots, not a blank page
