"""Up, forward and base from the data, the way users call the tool: files on
the command line, problem files, other labs' recordings and hostile variants."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from _paths import SHARED
import pytest

from spinedesign.study import orientation
from spinedesign.recordings.readers import read_trial, write_trc
from spinedesign.study.markers import parse_markers, spine_positions
from spinedesign.study.plane import PlaneOptions, Recording
from spinedesign.study.study import orient_recordings
from spinedesign.synthetic.planted import planted_chain
from spinedesign.recordings.trial import Trial

from _cli import one_line_error, run

DATA = SHARED
TP = DATA / "third-party-samples"
MILLARD = DATA / "millard2017-stoop" / "VUA2UHEI" / "3D"
NAMES = ",".join(f"M{i}" for i in range(9))


def _yaw(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


def _person(facing_deg: float, n: int = 200, up: str = "+z", seed: int = 0) -> Trial:
    """A standing person with Plug-in Gait-like markers, facing ``facing_deg``
    from +x about +z (then the lab turned so that ``up`` is up), bowing."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, n)
    bow = 0.6 * np.sin(np.pi * t) ** 2  # rad
    # Body frame: x forward, y left, z up; the trunk pivots about the hip at 0.9 m.
    local = {"LASI": (0.07, 0.12, 0.95), "RASI": (0.07, -0.12, 0.95), "LPSI": (-0.08, 0.05, 1.0),
             "RPSI": (-0.08, -0.05, 1.0), "T10": (-0.12, 0, 1.3), "C7": (-0.09, 0, 1.55), "STRN": (0.1, 0, 1.3),
             "CLAV": (0.06, 0, 1.5), "LTOE": (0.15, 0.1, 0.03), "RTOE": (0.15, -0.1, 0.03),
             "LHEE": (-0.07, 0.1, 0.05), "RHEE": (-0.07, -0.1, 0.05), "LFHD": (0.08, 0.06, 1.75),
             "RFHD": (0.08, -0.06, 1.75), "LBHD": (-0.08, 0.06, 1.73), "RBHD": (-0.08, -0.06, 1.73)}
    labels = tuple(local)
    pos = np.empty((n, len(labels), 3))
    for k, lab in enumerate(labels):
        p = np.array(local[lab])
        if p[2] > 0.9 and lab not in ("LASI", "RASI", "LPSI", "RPSI"):
            rel = p - [0, 0, 0.9]
            c, s = np.cos(bow), np.sin(bow)
            p = np.stack([rel[0] * c + rel[2] * s, np.full(n, rel[1]), -rel[0] * s + rel[2] * c], 1) + [0, 0, 0.9]
        pos[:, k] = p
    pos = pos @ _yaw(facing_deg).T + rng.normal(0, 0.001, pos.shape)
    if up == "+y":  # a proper rotation taking +z to +y
        pos = pos @ np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0.0]]).T
    return Trial("person", labels, pos, 100.0)


def _orient(trial: Trial, markers: str = "SACR=mean(LPSI,RPSI),T10,C7", options: PlaneOptions = PlaneOptions()):
    spine = spine_positions(trial, parse_markers(markers))
    _, keys, frames = orient_recordings([Recording("t", trial, spine, 50)], ["S1"], "auto", options)
    return frames[keys[0]]


# --- cues -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("facing", [0.0, 30.0, 90.0, 180.0, -90.0, 137.0])
@pytest.mark.parametrize("up", ["+z", "+y"])
def test_forward_from_anatomy_wherever_the_person_faces(facing, up):
    frame = _orient(_person(facing, up=up))
    want = _yaw(facing) @ np.array([1.0, 0, 0])
    if up == "+y":
        want = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0.0]]) @ want
    assert frame.forward @ want > 0.97
    assert frame.up @ (np.array([0, 1.0, 0]) if up == "+y" else np.array([0, 0, 1.0])) == 1
    assert frame.forward_source == "pelvis"
    assert frame.orientation["agreement"] == "5 of 5 decisive cues agree" or "6 of 6" in frame.orientation["agreement"]


def test_each_anatomical_cue_alone_decides():
    base = _person(40.0)
    want = _yaw(40.0) @ np.array([1.0, 0, 0])
    spine = {"LPSI", "RPSI", "T10", "C7"}
    for cue, extra in (("chest", {"STRN", "CLAV"}), ("feet", {"LTOE", "RTOE", "LHEE", "RHEE"}),
                       ("head", {"LFHD", "RFHD", "LBHD", "RBHD"})):
        keep = [i for i, lab in enumerate(base.labels) if lab in spine | extra]
        # Without the PSIS pair the left-right cue cannot speak: use a midline sacrum.
        t = Trial("t", tuple(base.labels[i] for i in keep), base.positions[:, keep], 100.0)
        frame = _orient(t)
        assert frame.forward @ want > 0.97, cue
        assert frame.forward_source in (cue, "left-right") or cue == "chest"


def test_disagreeing_anatomy_stops_and_asks_for_forward(tmp_path, capsys):
    """A mirrored (left-handed) lab frame: front/back cues and left/right disagree."""
    t = _person(0.0)
    mirrored = Trial("m", t.labels, t.positions * np.array([1, -1, 1.0]), 100.0)
    path = tmp_path / "mirrored.trc"
    write_trc(path, mirrored)
    code, _, err = run(["optimize", path, "--markers", "SACR=mean(LPSI,RPSI),T10,C7", "--out", tmp_path / "o"],
                       capsys)
    line = one_line_error(code, err)
    assert "mirrored.trc" in line and "disagree" in line and "--forward" in line
    assert not (tmp_path / "o").exists()
    code, _, err = run(["optimize", path, "--markers", "SACR=mean(LPSI,RPSI),T10,C7", "--forward", "+x",
                        "--max-joints", "1", "--min-link", "50", "--joint-range=-60,60", "--mode", "paper",
                        "--out", tmp_path / "o", "--allow-shortfall"], capsys)
    assert code == 0, err


def test_a_person_who_turns_has_no_single_forward():
    t = _person(0.0, n=300)
    turn = np.linspace(0, np.pi, t.n_frames)
    c, s = np.cos(turn), np.sin(turn)
    p = t.positions.copy()
    x, y = p[..., 0].copy(), p[..., 1].copy()
    p[..., 0], p[..., 1] = c[:, None] * x - s[:, None] * y, s[:, None] * x + c[:, None] * y
    with pytest.raises(Exception, match="turn"):
        _orient(Trial("turning", t.labels, p, 100.0))


def test_up_from_the_data_overrules_a_wrong_header():
    t = _person(0.0)
    lying = Trial(t.name, t.labels, t.positions, t.rate_hz, up_axis="-z")  # a Qualisys-style Y_SCREEN = -Z
    frame = _orient(lying)
    assert frame.up.tolist() == [0.0, 0.0, 1.0] and frame.up_source == "data, not file"
    assert "file says up is -z" in frame.orientation["up_note"]


def test_spine_shape_decides_without_anatomy_and_motion_alone_never_does():
    pl = planted_chain(9, (0, 3, 6), duration_s=1.0, seed=1)
    for yaw in (0.0, 30.0, 180.0, -90.0):
        trials = pl.trials(yaw_deg=yaw)
        recs = [Recording(t.name, t, t.positions, 60) for t in trials]
        _, keys, frames = orient_recordings(recs, ["S1"] * len(recs), "auto", PlaneOptions())
        assert len(set(keys)) == 1
        frame = frames[keys[0]]
        assert frame.forward_source == "spine shape"
        assert frame.forward @ (_yaw(yaw) @ [1.0, 0, 0]) > 0.99
    # A straight spine that tilts forward: only motion points one way, and that is not enough.
    tilt = 0.5 * np.sin(np.linspace(0, np.pi, 100))[:, None]
    along = np.array([0.0, 0.2, 0.4])[None, :]
    straight = np.stack([along * np.sin(tilt), np.zeros((100, 3)), along * np.cos(tilt)], axis=-1)
    t = Trial("bow", ("A", "B", "C"), straight + np.random.default_rng(0).normal(0, 1e-4, straight.shape), 50.0)
    with pytest.raises(Exception, match="only the motion"):
        orient_recordings([Recording("bow", t, t.positions, 25)], ["S1"], "auto", PlaneOptions())


def test_mirror_alignment_of_rest_shapes():
    rest = np.c_[[0, -0.01, -0.02, -0.01, 0.0], np.arange(5) * 0.1]
    assert orientation.mirror_alignment(rest, rest)[0] == 1
    flipped = rest * [-1, 1]
    sign, clarity = orientation.mirror_alignment(rest, flipped)
    assert sign == -1 and clarity > 0.9


# --- planted studies given as files ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def planted_files(tmp_path_factory):
    """A planted 3-joint chain, four motions of one person (bow, back stretch,
    arm raise, typing), each written as its own TRC file, facing -y."""
    pl = planted_chain(9, (0, 3, 6), noise_m=0.001, duration_s=2.0, seed=0)
    folder = tmp_path_factory.mktemp("planted_files")
    paths = []
    for trial in pl.trials(yaw_deg=-90.0):
        path = folder / f"{trial.name}.trc"
        write_trc(path, trial)
        paths.append(path)
    problem = folder / "planted.toml"
    problem.write_text('name = "planted"\nmarkers = [' + ", ".join(f'"M{i}"' for i in range(9)) + ']\n'
                       '[plane]\nper = "study"\n'
                       + "".join(f'[[trials]]\nfile = "{p.name}"\n' for p in paths))
    return pl, paths, problem


@pytest.mark.parametrize("mode", ["paper", "design"])
@pytest.mark.slow
def test_planted_study_as_files_equals_one_plane_per_study(planted_files, mode, tmp_path, capsys):
    pl, paths, problem = planted_files
    common = ["--mode", mode, "--max-joints", "3", "--allow-shortfall", "--force"]
    if mode == "design":
        common += ["--joints", "M0+M3+M6"]
    code, _, err = run(["optimize", *paths, "--markers", NAMES, *common, "--out", tmp_path / "files"], capsys)
    assert code == 0, err
    code, _, err = run(["optimize", problem, *common, "--out", tmp_path / "problem"], capsys)
    assert code == 0, err
    files = json.loads((tmp_path / "files" / "design.json").read_text())
    prob = json.loads((tmp_path / "problem" / "design.json").read_text())
    assert files["plane"]["per_resolved"] == {"S1": "subject"}
    assert files["plane"]["base"]["kind"] == "fixed"
    for k in ("1", "2", "3"):
        if k in prob["best"]:
            assert files["best"][k]["rms_mm"] == pytest.approx(prob["best"][k]["rms_mm"], abs=1e-3)
            assert files["best"][k]["joints"] == prob["best"][k]["joints"]
    truth = pl.noise_m * np.sqrt(2) * 1000
    assert files["best"]["3"]["rms_mm"] < truth * 1.05
    if mode == "paper":
        assert files["best"]["3"]["joints"] == "M0+M3+M6"


@pytest.mark.slow
def test_trials_placed_differently_share_one_forward_sign(tmp_path, capsys):
    """One person's trials recorded facing different ways in the lab: each
    gets its own plane, all with the person's forward."""
    pl = planted_chain(9, (0, 3, 6), noise_m=0.001, duration_s=2.0, seed=0)
    paths = []
    for trial, yaw in zip(pl.trials(), (0.0, 90.0, 200.0, -45.0)):
        t = Trial(trial.name, trial.labels, trial.positions @ _yaw(yaw).T + [yaw / 100, 0, 0], trial.rate_hz)
        paths.append(tmp_path / f"{trial.name}.trc")
        write_trc(paths[-1], t)
    code, _, err = run(["optimize", *paths, "--markers", NAMES, "--mode", "paper", "--max-joints", "3",
                        "--allow-shortfall", "--out", tmp_path / "o"], capsys)
    assert code == 0, err
    d = json.loads((tmp_path / "o" / "design.json").read_text())
    assert d["plane"]["per_resolved"] == {"S1": "trial"}
    for (name, frame), yaw in zip(d["plane"]["frames"].items(), (0.0, 90.0, 200.0, -45.0)):
        assert np.dot(frame["forward"], _yaw(yaw) @ [1.0, 0, 0]) > 0.99, name
    assert d["best"]["3"]["joints"] == "M0+M3+M6"
    assert d["best"]["3"]["rms_mm"] < pl.noise_m * np.sqrt(2) * 1000 * 1.05


@pytest.mark.slow
def test_a_moving_pelvis_makes_the_base_follow(tmp_path, capsys):
    pl = planted_chain(9, (0, 3, 6), noise_m=0.001, duration_s=2.0, seed=0)
    paths = []
    for trial in pl.trials():
        drift = np.linspace(0, 0.4, trial.n_frames)[:, None, None] * np.array([0.0, 1.0, 0.0])  # walks sideways
        sway = 0.05 * np.sin(np.linspace(0, 6, trial.n_frames))[:, None, None] * np.array([1.0, 0, 0.3])
        paths.append(tmp_path / f"{trial.name}.trc")
        write_trc(paths[-1], Trial(trial.name, trial.labels, trial.positions + drift + sway, trial.rate_hz))
    code, _, err = run(["optimize", *paths, "--markers", NAMES, "--mode", "paper", "--max-joints", "3",
                        "--allow-shortfall", "--out", tmp_path / "o"], capsys)
    assert code == 0, err
    d = json.loads((tmp_path / "o" / "design.json").read_text())
    assert d["plane"]["base"]["kind"] == "follow" and d["plane"]["base"]["source"] == "auto"
    assert d["best"]["3"]["rms_mm"] < pl.noise_m * np.sqrt(2) * 1000 * 1.1
    code, out, err = run(["inspect", paths[0], "--markers", NAMES, "--json"], capsys)
    info = json.loads(out)[0]
    # Planarity is relative to the base: drifting 400 mm sideways is not out of plane.
    assert max(r["out_of_plane_rms_mm"] for r in info["planarity"]) < 5


# --- other labs' recordings -------------------------------------------------------------------------------


# File, spine markers, up, and the labels whose front-minus-back is the trunk's forward (checked by hand).
REAL = [
    ("btk_T.trc", "SACR=mean(LBWT,RBWT),T10,C7", [0, 1, 0], ("LFWT", "RFWT", "LBWT", "RBWT")),
    ("nimble_squat.c3d", "SACR=mean(SehoonVSK35:LBWT,SehoonVSK35:RBWT),SehoonVSK35:T10,SehoonVSK35:C7",
     [0, 1, 0], ("SehoonVSK35:LFWT", "SehoonVSK35:RFWT", "SehoonVSK35:LBWT", "SehoonVSK35:RBWT")),
    ("btk_shd01.c3d", "SACR=mean(AbcdeFghijk:LPSI,AbcdeFghijk:RPSI),AbcdeFghijk:T10,AbcdeFghijk:C7",
     [0, 0, 1], ("AbcdeFghijk:LASI", "AbcdeFghijk:RASI", "AbcdeFghijk:LPSI", "AbcdeFghijk:RPSI")),
    ("ktk_kinematics_tennis_serve.c3d", "SACR=mean(Derrick:LPSI,Derrick:RPSI),Derrick:T10,Derrick:C7",
     [0, 0, 1], ("Derrick:LTOE", "Derrick:RTOE", "Derrick:LHEE", "Derrick:RHEE")),
]


def _front_minus_back(path: Path, labels: tuple[str, ...], up) -> np.ndarray:
    t = read_trial(path)
    p = {lab: np.nanmean(t.marker(lab), axis=0) for lab in labels}
    v = (p[labels[0]] + p[labels[1]] - p[labels[2]] - p[labels[3]]) / 2
    v = v - (v @ np.asarray(up, float)) * np.asarray(up, float)
    return v / np.linalg.norm(v)


@pytest.mark.parametrize("name,markers,up,forward", REAL, ids=[r[0] for r in REAL])
def test_other_labs_recordings_are_oriented_by_anatomy(name, markers, up, forward, capsys):
    if not TP.is_dir():
        pytest.skip("shared third-party samples absent")
    code, out, err = run(["inspect", TP / name, "--markers", markers, "--json"], capsys)
    assert code == 0, err
    plane = json.loads(out)[0]["plane"]
    assert np.dot(plane["up"], up) > 0.99
    assert np.dot(plane["forward"], _front_minus_back(TP / name, forward, up)) > 0.9
    assert plane["forward_source"] in orientation.CUE_ORDER[:5]


def test_a_wrong_y_screen_in_a_c3d_is_overruled(tmp_path, capsys):
    import ezc3d
    if not MILLARD.is_dir():
        pytest.skip("shared Millard data absent")
    c = ezc3d.c3d(str(MILLARD / "stoop1_t169_f620f800.c3d"))
    c.add_parameter("POINT", "Y_SCREEN", ["-Z"])
    path = tmp_path / "qualisys_style.c3d"
    c.write(str(path))
    assert read_trial(path).up_axis == "-z"
    code, out, err = run(["inspect", path, "--markers", "SACR=mean(LPSI,RPSI),T10,C7", "--json"], capsys)
    assert code == 0, err
    plane = json.loads(out)[0]["plane"]
    assert plane["up"] == [0.0, 0.0, 1.0] and plane["up_source"] == "data, not file"
    assert "file says up is -z" in err


# --- plausibility ------------------------------------------------------------------------------------------


def _planted_files(folder: Path, transform=None, units: str = "mm") -> list[Path]:
    pl = planted_chain(9, (0, 3, 6), noise_m=0.001, duration_s=2.0, seed=0)
    paths = []
    for trial in pl.trials():
        pos = trial.positions if transform is None else transform(trial.positions)
        paths.append(folder / f"{trial.name}.trc")
        write_trc(paths[-1], Trial(trial.name, trial.labels, pos, trial.rate_hz), units=units)
    return paths


@pytest.mark.slow
def test_a_fixed_base_under_a_running_pelvis_is_refused_not_sized(tmp_path, capsys):
    """A sprint-like recording with --base fixed: the fit is no fit; nothing is written."""
    def run_away(p):
        t = np.arange(len(p))[:, None, None] / 120.0
        return p + np.array([3.0, 0.0, 0.0]) * t + 0.03 * np.sin(12 * t) * np.array([0, 0, 1.0])
    paths = _planted_files(tmp_path, run_away)
    code, _, err = run(["optimize", *paths, "--markers", NAMES, "--mode", "paper", "--max-joints", "2",
                        "--base", "fixed", "--forward", "+x", "--allow-shortfall", "--out", tmp_path / "o"], capsys)
    line = one_line_error(code, err)
    assert "of the" in line and "spine" in line and "base (now fixed" in line
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_too_few_frames_are_refused_and_missing_rest_frames_give_one_clean_line(tmp_path, capsys):
    pl = planted_chain(9, (0, 3, 6), noise_m=0.001, duration_s=2.0, seed=0)
    trial = pl.trials()[0]
    short = tmp_path / "short.trc"
    write_trc(short, Trial("short", trial.labels, trial.positions[:5], trial.rate_hz))
    code, _, err = run(["optimize", short, "--markers", NAMES, "--out", tmp_path / "o"], capsys)
    line = one_line_error(code, err)
    assert "short.trc" in line and "5 frame" in line
    gap = trial.positions.copy()
    gap[:120, 4] = np.nan  # M4 missing throughout the rest frames
    path = tmp_path / "gap.trc"
    write_trc(path, Trial("gap", trial.labels, gap, trial.rate_hz))
    code, _, err = run(["optimize", path, "--markers", NAMES, "--mode", "paper", "--forward", "+x",
                        "--out", tmp_path / "o2"], capsys)
    line = one_line_error(code, err)
    assert "M4" in line and "RuntimeWarning" not in err


def test_more_joints_than_fit_along_the_back_are_refused_at_once(tmp_path, capsys):
    code, _, err = run(["optimize", "--max-joints", "8", "--min-link", "100", "--out", tmp_path / "o"], capsys)
    line = one_line_error(code, err)
    assert "room for at most 5 joints" in line


def test_units_option_scales_the_files(tmp_path, capsys):
    paths = _planted_files(tmp_path, lambda p: p / 0.0254, units="m")  # says metres, holds inches
    code, out, err = run(["inspect", paths[0], "--markers", NAMES, "--units", "in", "--json"], capsys)
    assert code == 0, err
    assert 400 < json.loads(out)[0]["spine_length_mm"] < 480
    code, out, err = run(["inspect", paths[0], "--markers", NAMES, "--units", "0.0254", "--json"], capsys)
    assert code == 0, err
    assert 400 < json.loads(out)[0]["spine_length_mm"] < 480


@pytest.mark.slow
def test_design_search_on_planted_deep_joints_given_as_files(tmp_path, capsys):
    """Joints 40 mm inside the body, four motions of one person given as files
    facing 150 degrees: the design search finds the planted structure at the
    noise floor, and the very fit that one plane per study gives."""
    pl = planted_chain(9, (1, 4, 7), depth_m=0.04, noise_m=0.001, duration_s=2.0, seed=3)
    paths = []
    for trial in pl.trials(yaw_deg=150.0):
        paths.append(tmp_path / f"{trial.name}.trc")
        write_trc(paths[-1], trial)
    code, _, err = run(["optimize", *paths, "--markers", NAMES, "--max-joints", "3", "--allow-shortfall",
                        "--out", tmp_path / "files"], capsys)
    assert code == 0, err
    files = json.loads((tmp_path / "files" / "design.json").read_text())
    assert "+".join(files["joints"]) == "M1+M4+M7"
    assert files["rms_mm"] < pl.noise_m * np.sqrt(2) * 1000 * 1.01
    problem = tmp_path / "planted.toml"
    problem.write_text('name = "planted"\nmarkers = [' + ", ".join(f'"M{i}"' for i in range(9)) + ']\n'
                       '[plane]\nper = "study"\n' + "".join(f'[[trials]]\nfile = "{p.name}"\n' for p in paths))
    code, _, err = run(["optimize", problem, "--joints", "M1+M4+M7", "--allow-shortfall", "--out", tmp_path / "p"],
                       capsys)
    assert code == 0, err
    prob = json.loads((tmp_path / "p" / "design.json").read_text())
    assert prob["rms_mm"] == pytest.approx(files["rms_mm"], abs=1e-3)
    np.testing.assert_allclose(prob["centres_mm"], files["centres_mm"], atol=0.01)
    # Inside the body, where they were planted (the first joint, which moves least, within 8 mm).
    planted = (pl.chain.centres - pl.chain.shape[0]) * 1000
    assert np.abs(np.asarray(files["centres_mm"]) - planted).max() < 8


def test_subject_per_file_makes_each_file_a_person(tmp_path, capsys):
    paths = _planted_files(tmp_path)
    code, _, err = run(["optimize", *paths[:2], "--markers", NAMES, "--mode", "paper", "--max-joints", "2",
                        "--subject-per-file", "--allow-shortfall", "--out", tmp_path / "o"], capsys)
    assert code == 0, err
    d = json.loads((tmp_path / "o" / "design.json").read_text())
    assert sorted(d["plane"]["per_resolved"]) == sorted(p.stem for p in paths[:2])
    code, _, err = run(["optimize", "--subject-per-file", "--out", tmp_path / "x"], capsys)
    assert "--subject-per-file" in one_line_error(code, err)


@pytest.mark.slow
def test_a_sweep_over_files_orients_them_like_optimize(planted_files, tmp_path, capsys):
    """The sweep entry point on the planted files facing -y: every case sees
    the planted structure at the noise floor, as optimize does."""
    import pandas as pd

    pl, paths, _ = planted_files
    code, _, err = run(["sweep", *paths, "--markers", NAMES, "--mode", "paper", "--max-joints", "3",
                        "--min-link", "100,150", "--workers", "1", "--out", tmp_path / "sweep"], capsys)
    assert code == 0, err
    table = pd.read_csv(tmp_path / "sweep" / "sweep.csv")
    assert len(table) == 2 and (table.status == "ok").all()
    ok = table[table.min_link_mm == 100].iloc[0]
    assert ok.rms_mm_at_3 < pl.noise_m * np.sqrt(2) * 1000 * 1.05


def test_unalignable_trials_stop_unless_forward_is_given(tmp_path, capsys):
    """Straight spines placed differently: neither anatomy nor rest shapes tell
    whether the trials face the same way; a given forward settles it."""
    rng = np.random.default_rng(0)
    paths = []
    for k, yaw in enumerate((0.0, 120.0)):
        tilt = 0.4 * np.sin(np.linspace(0, np.pi, 200))[:, None] * (1 if k == 0 else 0.5)
        along = np.array([0.0, 0.15, 0.3, 0.45])[None, :]
        pos = np.stack([along * np.sin(tilt), np.zeros((200, 4)), 0.5 + along * np.cos(tilt)], axis=-1)
        pos = pos @ _yaw(yaw).T + [k * 1.0, 0, 0] + rng.normal(0, 2e-4, pos.shape)
        paths.append(tmp_path / f"t{k}.trc")
        write_trc(paths[-1], Trial(f"t{k}", ("A", "B", "C", "D"), pos, 100.0))
    args = ["optimize", *paths, "--markers", "A,B,C,D", "--mode", "paper", "--max-joints", "1",
            "--joint-range=-60,60", "--min-link", "50", "--allow-shortfall"]
    code, _, err = run([*args, "--out", tmp_path / "o"], capsys)
    assert "--forward" in one_line_error(code, err)
    code, _, err = run([*args, "--forward", "+x", "--out", tmp_path / "o2"], capsys)
    assert code == 0, err
