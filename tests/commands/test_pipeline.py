"""End to end: files on disk -> the search -> outputs, and every bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
from _paths import REPO, SHARED
import pytest
from _cli import run

from spinedesign.robot.sizing import default_catalog_path

from spinedesign.recordings.readers import write_trc
from spinedesign.synthetic.planted import planted_chain
from spinedesign.recordings.trial import Trial

MILLARD = SHARED / "millard2017-stoop" / "VUA2UHEI" / "3D"
BANDAI = SHARED / "bandai-motion" / "Bandai-Namco-Research-Motiondataset-1" / "data"
KERAAL = SHARED / "keraal-sample" / "draw_skeleton" / "dataSampleKeraal"


def assert_clean_failure(code: int, err: str, out_dir: Path, *needles: str) -> None:
    """Exit 2, one line naming the problem, no traceback, nothing written."""
    assert code == 2
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("warning:")]
    assert len(lines) == 1, err
    assert lines[0].startswith("spinedesign: error:")
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], lines[0]
    assert not out_dir.exists() or not any(out_dir.iterdir())


@pytest.fixture(scope="module")
def planted_files(tmp_path_factory) -> tuple[Path, list[Path]]:
    """A known 3-joint chain (sites M0, M3, M6) plus 1 mm noise, as TRC files
    in a lab frame turned 30 degrees, one file per motion."""
    folder = tmp_path_factory.mktemp("planted")
    pl = planted_chain(9, (0, 3, 6), noise_m=0.001, duration_s=4.0, seed=3)
    files = []
    for trial in pl.trials(yaw_deg=30.0, lateral_m=0.2):
        path = folder / f"{trial.name}.trc"
        write_trc(path, trial)
        files.append(path)
    return folder, files


@pytest.mark.slow
def test_planted_chain_is_found_at_the_noise_floor(planted_files, tmp_path, capsys):
    _, files = planted_files
    out = tmp_path / "out"
    markers = ",".join(f"M{i}" for i in range(9))
    code, stdout, err = run(["optimize", "--mode", "paper", *files, "--markers", markers, "--max-joints", "4", "--plane-per",
                             "study", "--out", out], capsys)
    assert code == 0, err
    design = json.loads((out / "design.json").read_text())
    assert design["best"]["3"]["joints"] == "M0+M3+M6"
    table = pd.read_csv(out / "structures.csv")
    three = table[table.n_joints == 3].sort_values("rms_mm")
    assert three.iloc[0].joints == "M0+M3+M6"
    # The truth's own residual RMS is sigma * sqrt(2) = 1.414 mm; a fit absorbs a little.
    assert 1.2 < three.iloc[0].rms_mm < 1.45
    assert three.iloc[1].rms_mm > 1.05 * three.iloc[0].rms_mm  # the nearest rival moves one joint by one marker
    assert design["joints"] == ["M0", "M3", "M6"]
    assert len(table) == 8 + 28 + 56 + 70
    for name in ("structures.csv", "design.json", "links.csv", "error_vs_joints.png", "postures.png"):
        assert (out / name).stat().st_size > 0
    assert "M0+M3+M6" in stdout


@pytest.mark.slow
def test_default_study_runs_and_respects_its_constraints(tmp_path, capsys):
    out = tmp_path / "default"
    code, stdout, err = run(["optimize", "--mode", "paper", "--max-joints", "3", "--out", out], capsys)
    assert code == 0, err
    d = json.loads((out / "design.json").read_text())
    assert d["study"] == "default"
    assert set(d["best"]) == {"1", "2", "3"}
    lo, hi = d["problem"]["constraints"]["joint_range_deg"]
    for need, allowed in zip(d["range_needed_deg"], d["range_allowed_deg"]):
        assert allowed == [lo, hi]
        assert lo - 1e-6 <= need[0] <= need[1] <= hi + 1e-6
    assert all(length >= 100 - 1e-6 for length in d["link_lengths_mm"])
    assert len(d["centres_mm"]) == d["n_joints"] == len(d["joints"])
    assert d["centres_mm"][0] == [0.0, 0.0] or d["joints"][0] != "SACR"
    assert d["subject_correlation"]["pearson"] > 0.9
    links = pd.read_csv(out / "links.csv")
    assert list(links.columns) == ["link", "kind", "from", "to", "length_mm", "cut_length_mm", "markers"]
    table = pd.read_csv(out / "structures.csv")
    assert {"n_joints", "joints", "rms_mm", "mse_m2", "max_mm", "feasible"} <= set(table.columns)
    assert math.isclose(table.rms_mm.min(), table[table.n_joints == 3].rms_mm.min())


@pytest.mark.slow
def test_same_input_gives_the_same_output(planted_files, tmp_path, capsys):
    _, files = planted_files
    markers = ",".join(f"M{i}" for i in range(9))
    outs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        code, _, err = run(["optimize", "--mode", "paper", *files[:2], "--markers", markers, "--max-joints", "2", "--out", out], capsys)
        assert code == 0, err
        outs.append(out)
    for name in ("structures.csv", "links.csv", "spec.md", "spec.html", "bom.csv", "bom.xlsx", "robot.urdf",
                 "robot.xml", "robot.osim", "spec_robot.png"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes(), name
    for f in sorted((outs[0] / "trajectories").iterdir()):
        assert f.read_bytes() == (outs[1] / "trajectories" / f.name).read_bytes()
    a, b = (json.loads((o / "design.json").read_text()) for o in outs)
    for key in ("joints", "rms_mm", "centres_mm", "range_needed_deg", "best"):
        assert a[key] == b[key]


@pytest.mark.slow
def test_existing_outputs_need_force(planted_files, tmp_path, capsys):
    _, files = planted_files
    out = tmp_path / "o"
    args = ["optimize", files[0], "--markers", ",".join(f"M{i}" for i in range(9)), "--max-joints", "1",
            "--out", out]
    assert run(args, capsys)[0] == 0
    before = (out / "structures.csv").read_bytes()
    code, _, err = run(args, capsys)
    assert code == 2 and "--force" in err and "structures.csv" in err
    assert (out / "structures.csv").read_bytes() == before
    assert run(args + ["--force"], capsys)[0] == 0
    assert not [p for p in out.iterdir() if p.name.startswith(".spinedesign-") and p.name != ".spinedesign-manifest.json"]


# --------------------------------------------------------------------------- #
# Bad input: one line, exit 2, nothing written.
# --------------------------------------------------------------------------- #
def _trc(tmp_path: Path, name: str, positions: np.ndarray, labels: tuple[str, ...], units: str = "mm") -> Path:
    path = tmp_path / name
    write_trc(path, Trial(name, labels, positions, 100.0), units=units)
    return path


@pytest.fixture()
def back(tmp_path) -> tuple[Path, tuple[str, ...], np.ndarray]:
    """A small still back of 9 markers, 45 cm long, 50 frames."""
    labels = tuple(f"M{i}" for i in range(9))
    pos = np.zeros((50, 9, 3))
    pos[..., 2] = np.linspace(0.0, 0.45, 9)
    pos[..., 0] = 0.01 * np.sin(np.linspace(0, 3, 9))
    pos += np.random.default_rng(0).normal(0, 0.0005, pos.shape)
    pos[:, :, 0] += np.linspace(0, 0.05, 50)[:, None] * np.linspace(0, 1, 9)[None]
    return _trc(tmp_path, "back.trc", pos, labels), labels, pos


def test_missing_file(tmp_path, capsys):
    out = tmp_path / "out"
    code, _, err = run(["optimize", "--mode", "paper", tmp_path / "nope.c3d", "--markers", "A,B", "--out", out], capsys)
    assert_clean_failure(code, err, out, "nope.c3d")


def test_unknown_marker(back, tmp_path, capsys):
    path, _, _ = back
    out = tmp_path / "out"
    code, _, err = run(["optimize", "--mode", "paper", path, "--markers", "M0,M4,T99", "--out", out], capsys)
    assert_clean_failure(code, err, out, "T99", "back.trc")


def test_duplicate_marker(back, tmp_path, capsys):
    path, _, _ = back
    out = tmp_path / "out"
    code, _, err = run(["optimize", "--mode", "paper", path, "--markers", "M0,M4,M4", "--out", out], capsys)
    assert_clean_failure(code, err, out, "M4", "twice")


def test_truncated_file(back, tmp_path, capsys):
    path, _, _ = back
    cut = tmp_path / "cut.trc"
    text = path.read_text()
    cut.write_text(text[: len(text) // 2])
    out = tmp_path / "out"
    code, _, err = run(["optimize", "--mode", "paper", cut, "--markers", "M0,M4,M8", "--out", out], capsys)
    assert_clean_failure(code, err, out, "cut.trc")


def test_corrupt_c3d(tmp_path, capsys):
    bad = tmp_path / "bad.c3d"
    bad.write_bytes(b"\x00\x01garbage" * 100)
    out = tmp_path / "out"
    code, _, err = run(["optimize", "--mode", "paper", bad, "--markers", "A,B", "--out", out], capsys)
    assert_clean_failure(code, err, out, "bad.c3d")


def test_marker_missing_in_every_frame(back, tmp_path, capsys):
    _, labels, pos = back
    pos = pos.copy()
    pos[:, 4] = np.nan
    path = _trc(tmp_path, "gap.trc", pos, labels)
    out = tmp_path / "out"
    code, _, err = run(["optimize", "--mode", "paper", path, "--markers", "M0,M4,M8", "--out", out], capsys)
    assert_clean_failure(code, err, out, "M4", "every frame")


def test_wrong_units(back, tmp_path, capsys):
    _, labels, pos = back
    path = _trc(tmp_path, "units.trc", pos * 1000.0, labels, units="m")  # mm values labelled as metres
    out = tmp_path / "out"
    code, _, err = run(["optimize", "--mode", "paper", path, "--markers", ",".join(labels), "--out", out], capsys)
    assert_clean_failure(code, err, out, "units.trc", "units")


def test_infeasible_constraint(back, tmp_path, capsys):
    path, labels, _ = back
    out = tmp_path / "out"
    code, _, err = run(["optimize", "--mode", "paper", path, "--markers", ",".join(labels), "--max-joints", "8", "--min-link", "100",
                        "--out", out], capsys)
    assert_clean_failure(code, err, out, "--max-joints 8", "100 mm", "at most 4")


@pytest.mark.parametrize("option, value, needle", [
    ("--mode", "fancy", "--mode"),
    ("--reference", "median", "--reference"),
    ("--joint-range", "17", "--joint-range"),
    ("--joint-range", "10,-3", "joint_range"),
    ("--base", "floating", "--base"),
    ("--up", "+w", "up"),
    ("--max-joints", "zero", "max-joints"),
    ("--min-link", "-5", "min_link"),
])
def test_unknown_option_value(back, tmp_path, capsys, option, value, needle):
    path, labels, _ = back
    out = tmp_path / "out"
    code, _, err = run(["optimize", "--mode", "paper", path, "--markers", ",".join(labels), f"{option}={value}", "--out", out], capsys)
    assert_clean_failure(code, err, out, needle)


def test_bad_problem_file(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nmarkers = ["A", "B"]\n[[trials]]\nfile = "a.trc"\nsubjekt = "S1"\n')
    out = tmp_path / "out"
    code, _, err = run(["optimize", "--mode", "paper", bad, "--out", out], capsys)
    assert_clean_failure(code, err, out, "bad.toml", "subjekt")
    broken = tmp_path / "broken.toml"
    broken.write_text("name = \n")
    code, _, err = run(["optimize", "--mode", "paper", broken, "--out", out], capsys)
    assert_clean_failure(code, err, out, "broken.toml", "TOML")


# --------------------------------------------------------------------------- #
# Real recordings.
# --------------------------------------------------------------------------- #
def test_millard_problem_runs(tmp_path, capsys):
    if not MILLARD.is_dir():
        pytest.skip("shared Millard data absent")
    problem = REPO / "problems" / "millard_stoop.toml"
    out = tmp_path / "millard"
    # A stoop lift flexes far past what the prototype's lever actuators reach: refused, then written flagged.
    code, _, err = run(["optimize", "--mode", "paper", problem, "--out", out], capsys)
    assert code == 2 and "joint J1" in err and "--allow-shortfall" in err
    assert not out.exists() or not any(out.iterdir())
    code, stdout, err = run(["optimize", "--mode", "paper", problem, "--out", out, "--allow-shortfall"], capsys)
    assert code == 0, err
    assert "warning" in err and "beyond" in err
    assert "NOT BUILDABLE" in (out / "spec.md").read_text()
    assert not pd.read_csv(out / "bom.csv").meets_needs.all()
    d = json.loads((out / "design.json").read_text())
    frame = d["plane"]["frames"]["study"]
    assert frame["up"] == [0.0, 0.0, 1.0]  # Vicon: Z up
    assert frame["forward_source"] == "pelvis"  # ASIS ahead of PSIS decides
    assert 5 < d["best"]["1"]["rms_mm"] < 60


@pytest.mark.slow
def test_bandai_bows_run(tmp_path, capsys):
    if not BANDAI.is_dir():
        pytest.skip("shared Bandai data absent")
    files = sorted(BANDAI.glob("dataset-1_bow_*_001.bvh"))[:4]
    out = tmp_path / "bandai"
    args = ["optimize", "--mode", "paper", *files, "--markers", "Hips,Spine,Chest,Neck,Head", "--base", "follow",
            "--max-joints", "3", "--min-link", "50", "--joint-range=-30,60", "--out", out]
    # Deep bows need more torque and stroke than the shipped prototype parts give ...
    code, _, err = run(args, capsys)
    assert code == 2 and "torque" in err and "--catalog" in err
    # ... so a user catalogue adds larger cylinders, guides and dampers.
    catalog = tmp_path / "big.csv"
    rows = ["cylinder,CYL-{b}x{s},bore {b} stroke {s},{m},{c},,,,{b},{r},{s},1000,1.0,,,".format(
                b=b, r=r, s=st, m=0.3 + 0.004 * st, c=60 + st / 5) for b, r in ((32, 12), (40, 16)) for st in (100, 125, 150)]
    rows += [f"{kind},{kind.upper()}-{t},{kind} {t} mm,0.1,30,,,,,,,,,,{t},{'40' if kind == 'damper' else ''}"
             for kind in ("guide", "damper") for t in (125, 150)]
    text = default_catalog_path().read_text().rstrip("\n") + "\n" + "\n".join(rows) + "\n"
    catalog.write_text(text)
    code, stdout, err = run([*args, "--catalog", catalog], capsys)
    assert code == 0, err
    bom = pd.read_csv(out / "bom.csv")
    assert bom.meets_needs.all() and bom.part.str.match(r"CYL-(32|40)x").any()
    d = json.loads((out / "design.json").read_text())
    assert d["best"]["3"]["rms_mm"] < d["best"]["1"]["rms_mm"]
    for frame in d["plane"]["frames"].values():
        assert frame["up"] == [0.0, 1.0, 0.0]  # BVH: Y up


def test_inspect_real_c3d(capsys):
    if not MILLARD.is_dir():
        pytest.skip("shared Millard data absent")
    code, out, err = run(["inspect", MILLARD / "stoop1_t169_f620f800.c3d", "--markers",
                          "SACR=mean(LPSI,RPSI),T10,C7", "--json"], capsys)
    assert code == 0, err
    info = json.loads(out)[0]
    assert info["rate_hz"] == 50 and info["n_frames"] == 181 and info["file_units"] == "mm"
    assert info["planar"] is True
    assert 400 < info["spine_length_mm"] < 600


def test_non_planar_motion_is_flagged(tmp_path, capsys):
    """Keraal's trunk-rotation exercise is far from sagittal: inspect says so."""
    if not KERAAL.is_dir():
        pytest.skip("shared Keraal data absent")
    raw = np.loadtxt(KERAAL / "G3-Kinect-RTK-P1T1-Unknown-C-0.txt")
    joints = raw.reshape(len(raw), 25, 7)[:, :, :3]
    # Kinect v2 joints: SpineBase 0, SpineMid 1, SpineShoulder 20, Neck 2, Head 3; no rate is stated.
    trial = Trial("rtk", ("SpineBase", "SpineMid", "SpineShoulder", "Neck", "Head"), joints[:, [0, 1, 20, 2, 3]],
                  30.0, up_axis="+y")
    path = tmp_path / "rtk.trc"
    write_trc(path, trial, units="m")
    code, out, err = run(["inspect", path, "--markers", "SpineBase,SpineMid,SpineShoulder,Neck,Head", "--json"],
                         capsys)
    assert code == 0, err
    info = json.loads(out)[0]
    assert info["planar"] is False
    assert max(r["out_of_plane_rms_mm"] for r in info["planarity"]) > 15
