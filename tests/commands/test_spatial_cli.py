"""3D spines the way users run them: planted 3D recordings written as TRC
files in two lab conventions, given on the command line with --axes and
--attach; the outputs and their robot models; a saved design exported again;
bad 3D settings answered in one line; flexion alone unchanged."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from _cli import one_line_error, run
from spinedesign.synthetic.planted3d import planted_chain3d, write_trc_files

NAMES = "SACR,L4,L2,T12,T10,T8,T6,T3,C7"
ATTACH = "LPSI,RPSI:base; LSHO,RSHO:top"


@pytest.fixture(scope="module")
def planted3d():
    return planted_chain3d(seed=0, attach=True, seconds_per_motion=3.0)


@pytest.mark.slow
@pytest.mark.parametrize("lab", ["z-up", "y-up"])
def test_files_on_the_command_line_recover_the_planted_3d_spine(planted3d, lab, tmp_path, capsys):
    files = write_trc_files(planted3d, tmp_path / "trc", lab=lab)
    out = tmp_path / "out"
    code, stdout, err = run(["optimize", *files, "--markers", NAMES, "--axes", "flexion,lateral,twist",
                             "--attach", ATTACH, "--max-joints", "3", "--tolerance", "3", "--out", out], capsys)
    assert code == 0, err
    record = json.loads((out / "design.json").read_text())
    truth = planted3d.chain.structure
    assert record["dimensions"] == 3
    assert record["joints"] == [planted3d.names[k] for k in truth.structure.sites]
    assert record["axes"] == [list(a) for a in truth.axes]  # SACR without twist, T6 without lateral
    centres = np.array(record["centres_mm"])
    true = (planted3d.chain.centres - planted3d.chain.shape[0]) * 1000
    assert np.abs(centres - true).max() < 5.0  # forward, up, lateral, mm
    for joint, ranges in zip(record["axes"], record["range_needed_deg"]):
        assert list(ranges) == joint  # a range per axis the joint has
    table = (out / "structures.csv").read_text().splitlines()[0].split(",")
    assert {"axes", "n_axes", "rms_mm", "rms_dof_mm"} <= set(table)
    for name in ("robot.urdf", "robot.xml", "robot.osim", "bom.csv", "spec.html", "postures.png",
                 "error_vs_axes.png", "links.csv"):
        assert (out / name).is_file(), name
    import mujoco
    import yourdfpy
    model = mujoco.MjModel.from_xml_path(str(out / "robot.xml"))
    assert model.njnt == sum(len(a) for a in record["axes"])  # one revolute per axis
    urdf = yourdfpy.URDF.load(str(out / "robot.urdf"))
    assert len(urdf.actuated_joint_names) == model.njnt
    code, _, err = run(["export", "urdf", out / "design.json", "--out", tmp_path / "again"], capsys)
    assert code == 0, err
    assert (tmp_path / "again" / "robot.urdf").read_bytes() == (out / "robot.urdf").read_bytes()
    code, _, err = run(["animate", out / "design.json", "--out", tmp_path / "anim"], capsys)
    assert "a 3D design" in one_line_error(code, err)  # the animations are planar: refused, not garbled


@pytest.mark.parametrize("args,names", [
    (["--axes", "flexion,roll"], "--axes"),
    (["--axes", "twist", "--mode", "paper"], "--axes"),
    (["--axes", "twist", "--attach", "LPSI:nowhere"], "--attach"),
    (["--attach", "LPSI,RPSI:base"], "--attach"),
    (["--axes", "twist", "--lateral-range", "5,10"], "--lateral-range"),
    (["--axes", "twist", "--smooth", "1"], "--smooth"),
])
def test_bad_3d_settings_get_one_line(planted3d, args, names, tmp_path, capsys):
    files = write_trc_files(planted3d, tmp_path / "trc")
    code, _, err = run(["optimize", *files[:1], "--markers", NAMES, *args, "--out", tmp_path / "o"], capsys)
    line = one_line_error(code, err)
    assert names in line
    assert not (tmp_path / "o").exists()  # nothing half-written


def test_an_attached_marker_missing_from_the_file_is_named(planted3d, tmp_path, capsys):
    files = write_trc_files(planted3d, tmp_path / "trc")
    code, _, err = run(["optimize", *files[:1], "--markers", NAMES, "--axes", "twist", "--attach", "LASI:base",
                        "--out", tmp_path / "o"], capsys)
    assert "LASI" in one_line_error(code, err)


def test_flexion_alone_is_the_planar_run_byte_for_byte(tmp_path, capsys):
    """--axes flexion is the default: the same files, byte for byte (design.json
    up to its wall times), and no 3D key in design.json."""
    outs = []
    for extra in ([], ["--axes", "flexion"]):
        out = tmp_path / f"o{len(outs)}"
        code, _, err = run(["optimize", "--mode", "paper", "--max-joints", "2", "--out", out, *extra], capsys)
        assert code == 0, err
        outs.append(out)
    a = sorted(p.relative_to(outs[0]) for p in outs[0].rglob("*") if p.is_file())
    b = sorted(p.relative_to(outs[1]) for p in outs[1].rglob("*") if p.is_file())
    assert a == b and "error_vs_axes.png" not in {p.name for p in a}
    for rel in a:
        if rel.name != "design.json":
            assert (outs[0] / rel).read_bytes() == (outs[1] / rel).read_bytes(), rel
    timeless = [(o / "design.json").read_text() for o in outs]
    timeless = [re.sub(r'"(search|fit)_seconds": [0-9.e-]+', "", t) for t in timeless]
    assert timeless[0] == timeless[1]
    record = json.loads((outs[0] / "design.json").read_text())
    assert "dimensions" not in record and "axes" not in record["problem"]["search"]
    assert "lateral_range_deg" not in record["problem"]["constraints"] and "attach" not in record["problem"]
