"""Tests for spinedesign.recordings.readers: readers, writers, validation and summaries."""

from __future__ import annotations

from pathlib import Path

import importlib.util
import logging
import subprocess
import sys

import numpy as np
from _paths import SHARED
import pytest

from spinedesign.errors import DataError, MarkerError, ProblemError, SpineDesignError
from spinedesign.recordings.readers import read_trial, summarize, write_trc, write_wide_csv
from spinedesign.study.markers import parse_markers, spine_positions
from spinedesign.recordings.trial import Trial

# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------


def shared_data_dir() -> Path:
    """The shared (read-only) data folder next to the repository."""
    return SHARED


def require_dir(*parts: str) -> Path:
    """The shared data sub-folder, or skip the test when it is absent."""
    folder = shared_data_dir().joinpath(*parts)
    if not folder.is_dir():
        pytest.skip(f"shared data folder {folder} is not available")
    return folder


def assert_error(exc_info: pytest.ExceptionInfo, path: Path, *words: str) -> None:
    """The error message is one line, names the file and contains the given words."""
    message = str(exc_info.value)
    assert "\n" not in message, message
    assert path.name in message, message
    for word in words:
        assert word.lower() in message.lower(), message


def make_trial(n_frames: int = 20, labels=("C7", "T10", "LPSI"), rate_hz: float = 100.0) -> Trial:
    """A small trial in metres with a few NaN gaps."""
    rng = np.random.default_rng(0)
    pos = rng.uniform(-1.0, 2.0, size=(n_frames, len(labels), 3))
    pos[3:6, 0, :] = np.nan  # a 3-frame gap in the first marker
    pos[n_frames - 1, len(labels) - 1, :] = np.nan  # last cell of the last row missing
    return Trial(name="synthetic", labels=tuple(labels), positions=pos, rate_hz=rate_hz)


def write_small_c3d(path: Path, n_frames: int = 10, labels=(" C7 ", "Subj:T10", "LPSI"), units: str = "mm",
                    extra: dict | None = None) -> np.ndarray:
    """Write a C3D with ezc3d; returns the (frames, markers, 3) coordinates written (file units).
    ``extra`` adds POINT parameters (name -> list of strings)."""
    import ezc3d
    rng = np.random.default_rng(1)
    xyz = rng.uniform(100.0, 1500.0, size=(n_frames, len(labels), 3))
    xyz[4, 2, :] = 0.0  # all-zero sample -> missing
    residuals = np.zeros((1, len(labels), n_frames))
    residuals[0, 1, 2] = -1.0  # invalid sample -> missing
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [200.0]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = tuple(labels)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = [units]
    points = np.ones((4, len(labels), n_frames))
    points[:3] = np.transpose(xyz, (2, 1, 0))
    c3d["data"]["points"] = points
    c3d["data"]["meta_points"] = {
        "residuals": residuals,
        "camera_masks": np.zeros((7, len(labels), n_frames), dtype=bool),
    }
    for name, value in (extra or {}).items():
        c3d.add_parameter("POINT", name, list(value))
    c3d.write(str(path))
    return xyz


def motive_text(n_frames: int = 5, timecode: bool = False, units: str = "Millimeters", total: int | None = None) -> str:
    """A small Motive CSV export with a rigid body, rigid-body markers and two markers."""
    lead = ["", ""] + ([""] if timecode else [])
    cols_type = ["Rigid Body"] * 7 + ["Rigid Body Marker"] * 4 + ["Marker"] * 6
    cols_name = ["Torso"] * 7 + ["Torso:Marker1"] * 4 + ["Skel:C7"] * 3 + ["Skel:T10"] * 3
    cols_id = ["1"] * 7 + ["1:1"] * 4 + ["A1"] * 3 + ["A2"] * 3
    cols_comp = ["Rotation"] * 4 + ["Position"] * 3 + ["Position"] * 3 + ["Marker Quality"] + ["Position"] * 6
    cols_axis = ["X", "Y", "Z", "W", "X", "Y", "Z", "X", "Y", "Z", ""] + ["X", "Y", "Z"] * 2
    total = n_frames if total is None else total
    lines = [
        "Format Version,1.23,Take Name,bow,Take Notes,,Capture Frame Rate,240.000000,"
        f"Export Frame Rate,120.000000,Capture Start Time,2024-01-01,Total Frames in Take,{total},"
        f"Total Exported Frames,{total},Rotation Type,Quaternion,Length Units,{units},Coordinate Space,Global",
        "",
        ",".join(["", "Type"] + ([""] if timecode else []) + cols_type),
        ",".join(["", "Name"] + ([""] if timecode else []) + cols_name),
        ",".join(["", "ID"] + ([""] if timecode else []) + cols_id),
        ",".join(lead + cols_comp),
        ",".join(["Frame", "Time (Seconds)"] + (["TimeCode"] if timecode else []) + cols_axis),
    ]
    for k in range(n_frames):
        cells = [str(k), f"{k / 120:.6f}"] + ([f"00:00:00:{k:02d}.00"] if timecode else [])
        cells += ["0", "0", "0", "1", "9", "9", "9", "8", "8", "8", "0.5"]
        c7 = [f"{10.0 + k}", "1400.0", "-20.0"]
        t10 = [f"{12.0 + k}", "1150.0", "-40.0"]
        if k == 1:
            c7 = ["", "", ""]  # occluded
        if k == 2:
            t10 = ["0", "0", "0"]  # all-zero fill value
        lines.append(",".join(cells + c7 + t10))
    return "\n".join(lines) + "\n"


BVH_SMALL = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
    JOINT Neck
    {
      OFFSET 0 20 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 5 0
      }
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
1 2 3 0 0 0   0 30 0 0 0 0   0 0 0
0 100 0 90 90 0   0 30 0 0 0 0   0 -90 0
"""


# --------------------------------------------------------------------------
# real files (skipped when the shared data folder is absent)
# --------------------------------------------------------------------------


@pytest.mark.parametrize("variant", ["3D", "2D"])
def test_real_c3d_loads_in_metres(variant: str) -> None:
    folder = require_dir("millard2017-stoop", "VUA2UHEI", variant)
    files = sorted(folder.glob("stoop1*.c3d"))
    if not files:
        pytest.skip(f"no stoop1 C3D in {folder}")
    trial = read_trial(files[0])
    for label in ("C7", "T10", "LPSI", "RPSI"):
        assert label in trial.labels
    assert trial.file_units == "mm"
    assert trial.rate_hz == pytest.approx(50.0)
    assert trial.positions.dtype == np.float64
    assert trial.positions.shape == (trial.n_frames, len(trial.labels), 3)
    mid_psi = 0.5 * (trial.marker("LPSI") + trial.marker("RPSI"))
    dist = np.linalg.norm(trial.marker("C7") - mid_psi, axis=1)
    assert np.nanmin(dist) > 0.3 and np.nanmax(dist) < 0.8


def test_real_bvh_offset_trap() -> None:
    folder = require_dir("bandai-motion", "Bandai-Namco-Research-Motiondataset-1", "data")
    files = sorted(folder.glob("dataset-1_bow_*_001.bvh"))
    if not files:
        pytest.skip(f"no bow BVH in {folder}")
    trial = read_trial(files[0])
    assert trial.file_units == "cm" and trial.up_axis == "+y"
    assert trial.rate_hz == pytest.approx(30.0)
    for label in ("Hips", "Spine", "Chest", "Neck", "Head", "Head_end"):
        assert label in trial.labels
    dist = np.linalg.norm(trial.marker("Head") - trial.marker("Hips"), axis=1)
    assert 0.3 < dist.min() and dist.max() < 0.9  # doubled offsets would give ~0.95 m
    assert 1.0 < np.median(trial.marker("Head")[:, 1]) < 2.0  # head height, Y up
    assert not np.isnan(trial.positions).any()


# --------------------------------------------------------------------------
# round trips and synthetic files
# --------------------------------------------------------------------------


@pytest.mark.parametrize("units", ["mm", "m"])
def test_trc_round_trip(tmp_path: Path, units: str) -> None:
    trial = make_trial()
    path = tmp_path / "walk.trc"
    write_trc(path, trial, units=units)
    lines = path.read_text().splitlines()
    assert lines[0].startswith("PathFileType\t4\t(X/Y/Z)")
    assert lines[1].split("\t")[:5] == ["DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units"]
    assert lines[3].split("\t")[:3] == ["Frame#", "Time", "C7"]
    assert not list(tmp_path.glob("*.tmp"))
    back = read_trial(path)
    assert back.labels == trial.labels
    assert back.file_units == units
    assert back.rate_hz == pytest.approx(100.0)
    np.testing.assert_allclose(back.positions, trial.positions, rtol=0, atol=1e-9)
    assert np.isnan(back.positions[3:6, 0]).all()


_OPENSIM_TRC_CHECK = """
import sys, math, opensim
ours, theirs, expected = sys.argv[1], sys.argv[2], float(sys.argv[3])
table = opensim.TimeSeriesTableVec3(ours)
assert (table.getNumRows(), table.getNumColumns()) == (8, 3), (table.getNumRows(), table.getNumColumns())
assert list(table.getColumnLabels()) == ["C7", "T10", "L PSI"], list(table.getColumnLabels())
assert math.isnan(table.getRowAtIndex(3)[0][0])  # blank cells -> NaN in OpenSim
assert math.isnan(table.getRowAtIndex(7)[2][0])  # missing last marker of the last row
assert abs(table.getRowAtIndex(0)[1][2] - expected) < 1e-6
opensim.TRCFileAdapter().write(table, theirs)  # writes literal "nan"
"""


def test_trc_interoperates_with_opensim(tmp_path: Path) -> None:
    """OpenSim reads our TRC and we read OpenSim's. OpenSim runs in its own
    process: its wheel bundles a libcasadi that clashes with the casadi package."""
    assert importlib.util.find_spec("opensim"), "opensim is a test dependency (pip install -e '.[test]')"
    trial = make_trial(n_frames=8, labels=("C7", "T10", "L PSI"))
    ours = tmp_path / "ours.trc"
    write_trc(ours, trial)
    theirs = tmp_path / "theirs.trc"
    proc = subprocess.run([sys.executable, "-c", _OPENSIM_TRC_CHECK, str(ours), str(theirs),
                           repr(float(trial.positions[0, 1, 2] * 1000.0))], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    back = read_trial(theirs)
    assert back.labels == trial.labels and back.file_units == "mm"
    np.testing.assert_allclose(back.positions, trial.positions, rtol=0, atol=1e-9)


def test_wide_csv_round_trip(tmp_path: Path) -> None:
    trial = make_trial(labels=("C7", "T_10", "LPSI"))
    path = tmp_path / "walk.csv"
    write_wide_csv(path, trial)
    assert path.read_text().splitlines()[1].startswith("time,C7_x,C7_y,C7_z,T_10_x")
    back = read_trial(path)
    assert back.labels == trial.labels
    assert back.rate_hz == pytest.approx(100.0)
    assert back.file_units == "m"
    np.testing.assert_allclose(back.positions, trial.positions, rtol=0, atol=1e-9)


def test_wide_csv_units_comment_and_override(tmp_path: Path) -> None:
    path = tmp_path / "mm.csv"
    path.write_text("# units: mm\ntime,A_x,A_y,A_z\n0.0,1000,0,0\n0.5,,,\n1.0,0,0,0\n1.5,0,2000,0\n")
    trial = read_trial(path)
    assert trial.file_units == "mm" and trial.rate_hz == pytest.approx(2.0)
    np.testing.assert_allclose(trial.positions[0, 0], [1.0, 0.0, 0.0])
    assert np.isnan(trial.positions[1:3, 0]).all()  # blank row and all-zero row
    assert read_trial(path, units="cm").positions[0, 0, 0] == pytest.approx(10.0)


@pytest.mark.parametrize("timecode", [False, True])
def test_motive_csv_markers_only(tmp_path: Path, timecode: bool) -> None:
    path = tmp_path / "take.csv"
    path.write_text(motive_text(timecode=timecode))
    trial = read_trial(path)
    assert trial.meta["format"] == "motive"
    assert trial.labels == ("Skel:C7", "Skel:T10")
    assert trial.file_units == "mm"
    assert trial.rate_hz == pytest.approx(120.0)
    assert trial.n_frames == 5
    np.testing.assert_allclose(trial.positions[0, 0], [0.010, 1.4, -0.020])
    np.testing.assert_allclose(trial.positions[4, 1], [0.016, 1.15, -0.040])
    assert np.isnan(trial.positions[1, 0]).all()  # blank cells
    assert np.isnan(trial.positions[2, 1]).all()  # all-zero sample
    assert not np.isnan(trial.positions[1, 1]).any()


def test_motive_meters_and_forced_format(tmp_path: Path) -> None:
    path = tmp_path / "take.txt"
    path.write_text(motive_text(units="Meters"))
    trial = read_trial(path, fmt="motive")
    assert trial.file_units == "m"
    assert trial.positions[0, 0, 1] == pytest.approx(1400.0)


def test_bvh_forward_kinematics(tmp_path: Path) -> None:
    path = tmp_path / "small.bvh"
    path.write_text(BVH_SMALL)
    trial = read_trial(path)
    assert trial.labels == ("Hips", "Spine", "Neck", "Neck_end")
    assert trial.rate_hz == pytest.approx(30.0)
    assert trial.up_axis == "+y" and trial.file_units == "cm"
    cm = trial.positions * 100.0
    # frame 0: Spine position channels (0, 30, 0) replace its OFFSET (0, 10, 0)
    np.testing.assert_allclose(cm[0], [[1, 2, 3], [1, 32, 3], [1, 52, 3], [1, 57, 3]], atol=1e-9)
    # frame 1: Hips Z90 then X90 (intrinsic), Neck X-90
    np.testing.assert_allclose(cm[1], [[0, 100, 0], [0, 100, 30], [0, 100, 50], [-5, 100, 50]], atol=1e-9)
    # units override
    assert read_trial(path, units="m").positions[0, 1, 1] == pytest.approx(32.0)


def test_c3d_written_with_ezc3d(tmp_path: Path) -> None:
    path = tmp_path / "small.c3d"
    xyz = write_small_c3d(path)
    trial = read_trial(path)
    assert trial.labels == ("C7", "Subj:T10", "LPSI")
    assert trial.file_units == "mm"
    assert trial.rate_hz == pytest.approx(200.0)
    assert trial.n_frames == 10
    assert np.isnan(trial.positions[2, 1]).all()  # residual -1
    assert np.isnan(trial.positions[4, 2]).all()  # all-zero sample
    ok = ~np.isnan(trial.positions).any(axis=2)
    assert ok.sum() == 30 - 2
    np.testing.assert_allclose(trial.positions[ok], xyz[ok] / 1000.0, rtol=1e-6)


def test_c3d_units_in_metres(tmp_path: Path) -> None:
    path = tmp_path / "metres.c3d"
    xyz = write_small_c3d(path, units="m")
    trial = read_trial(path)
    assert trial.file_units == "m"
    assert trial.positions[0, 0, 0] == pytest.approx(xyz[0, 0, 0], rel=1e-6)


def test_summarize_gaps(tmp_path: Path) -> None:
    summary = summarize(make_trial())
    assert summary["labels"] == ["C7", "T10", "LPSI"]
    assert summary["n_frames"] == 20 and summary["rate_hz"] == 100.0
    assert summary["duration_s"] == pytest.approx(0.19)
    assert summary["markers"]["C7"]["missing_fraction"] == pytest.approx(3 / 20)
    assert summary["markers"]["C7"]["longest_gap_s"] == pytest.approx(0.03)
    assert summary["markers"]["T10"]["longest_gap_s"] == 0.0
    assert summary["markers"]["LPSI"]["longest_gap_s"] == pytest.approx(0.01)


# --------------------------------------------------------------------------
# bad input
# --------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["nothere.c3d", "nothere.trc", "nothere.csv", "nothere.bvh"])
def test_missing_file(tmp_path: Path, name: str) -> None:
    path = tmp_path / name
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path, "no such file")


def test_truncated_c3d(tmp_path: Path) -> None:
    full = tmp_path / "full.c3d"
    write_small_c3d(full, n_frames=200)
    data = full.read_bytes()
    cut = tmp_path / "stoop1.c3d"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError) as exc:
        read_trial(cut)
    assert_error(exc, cut, "truncated")


@pytest.mark.parametrize("content", [bytes(range(256)) * 8, b"hello\n" * 100, b"", b"\x02\x50" + b"\x00" * 100])
def test_garbage_c3d(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "junk.c3d"
    path.write_bytes(content)
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path)


def test_truncated_trc(tmp_path: Path) -> None:
    path = tmp_path / "walk.trc"
    write_trc(path, make_trial(n_frames=50))
    text = path.read_text()
    path.write_text(text[: len(text) // 2])  # cut in the middle of a row
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path)
    lines = text.splitlines(keepends=True)
    path.write_text("".join(lines[:20]))  # cut at a line boundary: fewer rows than NumFrames
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path, "truncated")
    path.write_text("".join(lines[:3]))  # header only
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path, "truncated")


def test_trc_row_of_wrong_length(tmp_path: Path) -> None:
    path = tmp_path / "walk.trc"
    write_trc(path, make_trial(n_frames=10))
    lines = path.read_text().splitlines()
    lines[8] = "\t".join(lines[8].split("\t")[:7])  # line 9: too few values
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path, "line 9", "expected 11")


def test_trc_not_a_number(tmp_path: Path) -> None:
    path = tmp_path / "walk.trc"
    write_trc(path, make_trial(n_frames=10))
    path.write_text(path.read_text().replace("\n3\t0.02\t", "\n3\t0.02\tabc", 1))
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path, "line 9", "abc")


def test_duplicate_labels_read_but_cannot_be_used(tmp_path: Path) -> None:
    """A repeated label does not stop the file from reading; asking for it by name is a one-line MarkerError."""
    points = parse_markers("T10,C7")
    trc = tmp_path / "dup.trc"
    write_trc(trc, make_trial(labels=("C7", "T10", "C7")))
    trial = read_trial(trc)
    assert trial.labels == ("C7", "T10", "C7")
    assert trial.marker("T10").shape == (20, 3)
    with pytest.raises(MarkerError) as exc:
        trial.marker("C7")
    assert_error(exc, trc, "'C7' appears 2 times")
    with pytest.raises(MarkerError) as exc:
        spine_positions(trial, points)
    assert_error(exc, trc, "'C7' appears 2 times")
    summary = summarize(trial)
    assert summary["duplicate_labels"] == ["C7"] and set(summary["markers"]) == {"C7", "T10", "C7 [2]"}

    csv_path = tmp_path / "dup.csv"
    csv_path.write_text("time,A_x,A_y,A_z,A_x,A_y,A_z,B_x,B_y,B_z\n0,1,2,3,4,5,6,7,8,9\n0.1,1,2,3,4,5,6,7,8,9\n")
    trial = read_trial(csv_path)
    assert trial.labels == ("A", "A", "B")
    np.testing.assert_allclose(trial.positions[0], [[1, 2, 3], [4, 5, 6], [7, 8, 9]])
    with pytest.raises(MarkerError) as exc:
        spine_positions(trial, parse_markers("A,B"))
    assert_error(exc, csv_path, "'A' appears 2 times")

    c3d = tmp_path / "dup.c3d"
    write_small_c3d(c3d, labels=("C7", "RKNE", "T10", "RKNE "))
    trial = read_trial(c3d)
    assert trial.labels == ("C7", "RKNE", "T10", "RKNE")
    assert spine_positions(trial, parse_markers("T10,C7")).shape == (10, 2, 3)  # unused duplicates are harmless
    with pytest.raises(MarkerError) as exc:
        spine_positions(trial, parse_markers("RKNE,C7"))
    assert_error(exc, c3d, "'RKNE' appears 2 times")

    motive = tmp_path / "dup_take.csv"
    motive.write_text(motive_text().replace("Skel:T10", "Skel:C7"))
    assert read_trial(motive).labels == ("Skel:C7", "Skel:C7")


def test_empty_labels_get_a_placeholder(tmp_path: Path) -> None:
    c3d = tmp_path / "empty_label.c3d"
    write_small_c3d(c3d, labels=("C7", "  ", "T10"))
    trial = read_trial(c3d)
    assert trial.labels == ("C7", "(unnamed 2)", "T10")
    points = parse_markers('"(unnamed 2)",C7')
    assert spine_positions(trial, points).shape == (10, 2, 3)

    trc = tmp_path / "empty_label.trc"
    write_trc(trc, make_trial(labels=("C7", "T10", "LPSI")))
    text = trc.read_text().replace("\tT10\t", "\t\t", 1)
    trc.write_text(text)
    assert read_trial(trc).labels == ("C7", "(unnamed 2)", "LPSI")


@pytest.mark.parametrize("content", ["", "\n\n", "# units: mm\n", "time,A_x,A_y,A_z\n"])
def test_empty_csv(tmp_path: Path, content: str) -> None:
    path = tmp_path / "empty.csv"
    path.write_text(content)
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path)


def test_csv_time_not_increasing(tmp_path: Path) -> None:
    path = tmp_path / "time.csv"
    path.write_text("time,A_x,A_y,A_z\n0.0,1,2,3\n0.1,1,2,3\n0.1,1,2,3\n0.3,1,2,3\n")
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path, "not strictly increasing", "line 4")


def test_csv_bad_columns(tmp_path: Path) -> None:
    path = tmp_path / "cols.csv"
    path.write_text("time,A_x,A_y\n0.0,1,2\n0.1,1,2\n")
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path, "A_z")
    path.write_text("frame,A_x,A_y,A_z\n0,1,2,3\n")
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path, "time")


def test_truncated_motive(tmp_path: Path) -> None:
    path = tmp_path / "take.csv"
    path.write_text(motive_text(n_frames=5, total=8))
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path, "truncated")
    path.write_text("\n".join(motive_text().splitlines()[:4]))
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path)


def test_truncated_bvh(tmp_path: Path) -> None:
    path = tmp_path / "small.bvh"
    path.write_text(BVH_SMALL.replace("Frames: 2", "Frames: 3"))
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path, "truncated")
    path.write_text(BVH_SMALL.split("MOTION")[0][:-20])
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path)
    path.write_text(BVH_SMALL.replace("0 -90 0\n", "0 -90\n"))
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path, "line 25")


def test_unknown_extension_and_format(tmp_path: Path) -> None:
    path = tmp_path / "walk.xyz"
    path.write_text("1 2 3\n")
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path, ".xyz")
    with pytest.raises(ProblemError):
        read_trial(path, fmt="fbx")
    with pytest.raises(SpineDesignError):
        read_trial(path, fmt="trc")


def test_write_into_missing_folder(tmp_path: Path) -> None:
    with pytest.raises(SpineDesignError) as exc:
        write_wide_csv(tmp_path / "nope" / "out.csv", make_trial())
    assert "out.csv" in str(exc.value)


# --------------------------------------------------------------------------
# other vendors' conventions and hostile files
# --------------------------------------------------------------------------


def motive_121_text(n_frames: int = 4) -> str:
    """A Motive 1.21 export: the Type/Name/ID rows have no row labels (they start ',,')."""
    types = ["Rigid Body"] * 8 + ["Rigid Body Marker"] * 4 + ["Marker"] * 6
    names = ["Rigid Body 1"] * 8 + ["Rigid Body 1_1"] * 4 + ["Rigid Body 1:Marker1"] * 3 + ["Unlabeled 1036"] * 3
    ids = ["CF51"] * 8 + ["CF51"] * 4 + ["8392A"] * 3 + ["8392B"] * 3
    comps = ["Rotation"] * 4 + ["Position"] * 3 + ["Error Per Marker"] + ["Position"] * 3 + ["Marker Quality"] \
        + ["Position"] * 6
    axes = ["X", "Y", "Z", "W", "X", "Y", "Z", "", "X", "Y", "Z", "", "X", "Y", "Z", "X", "Y", "Z"]
    lines = [
        "Format Version,1.21,Take Name,Take 2016-01-05,Capture Frame Rate,120.000000,Export Frame Rate,120.000000,"
        f"Capture Start Time,2016-01-05,Total Frames in Take,{n_frames},Total Exported Frames,{n_frames},"
        "Rotation Type,Quaternion,Length Units,Meters,Coordinate Space,Global",
        "",
        ",," + ",".join(types),
        ",," + ",".join(names),
        ",," + ",".join(f'"{i}"' for i in ids),
        ",," + ",".join(comps),
        "Frame,Time," + ",".join(axes),
    ]
    for k in range(n_frames):
        body = ["0", "0", "0", "-1", "0.06", "0.02", "0.08", "0.00001", "0.010", "0.019", "0.0098", "0.999"]
        body += [f"{0.0099 + 0.001 * k:.6f}", "0.0192", "0.0098", "-0.724", "0.717", "2.824"]
        if k == 2:
            body[-3:] = ["", "", ""]
        lines.append(f"{k},{k / 120:.6f}," + ",".join(body) + ",,,")
    return "\n".join(lines) + "\n"


def test_motive_121_without_row_labels(tmp_path: Path) -> None:
    path = tmp_path / "take.csv"
    path.write_text(motive_121_text())
    trial = read_trial(path)
    # measured markers only: the rigid body's pose and its "Rigid Body Marker" (expected) columns are left out
    assert trial.labels == ("Rigid Body 1:Marker1", "Unlabeled 1036")
    assert trial.rate_hz == pytest.approx(120.0) and trial.file_units == "m"
    assert trial.n_frames == 4 and trial.meta["first_frame"] == 0
    np.testing.assert_allclose(trial.positions[1, 0], [0.0109, 0.0192, 0.0098])
    np.testing.assert_allclose(trial.positions[0, 1], [-0.724, 0.717, 2.824])
    assert np.isnan(trial.positions[2, 1]).all()


def test_motive_expected_marker_positions_are_a_fallback(tmp_path: Path) -> None:
    path = tmp_path / "take.csv"
    text = motive_121_text().replace(",Marker,Marker,Marker,Marker,Marker,Marker", ",Bone,Bone,Bone,Bone,Bone,Bone")
    path.write_text(text)
    trial = read_trial(path)
    assert trial.labels == ("Rigid Body 1_1",)
    assert trial.meta["motive_marker_types"] == ["Rigid Body Marker", "Bone Marker"]


def test_motive_header_without_types_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "take.csv"
    lines = motive_121_text().splitlines()
    lines[2] = ",," + ",".join(["Thing"] * 18)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path, "no 'Type' row")


@pytest.mark.parametrize("frame, time", [("Frame#", "Times"), ("Frame#", "time"), ("Frame", "Time"), ("frame#", "TIMES")])
def test_trc_frame_and_time_titles(tmp_path: Path, frame: str, time: str) -> None:
    """Spellings of the first two titles seen in the wild (OpenSim itself insists on 'Frame#' 'Time', which we write)."""
    trial = make_trial()
    path = tmp_path / "walk.trc"
    write_trc(path, trial)
    path.write_text(path.read_text().replace("Frame#\tTime\t", f"{frame}\t{time}\t", 1))
    back = read_trial(path)
    assert back.labels == trial.labels
    np.testing.assert_allclose(back.positions, trial.positions, rtol=0, atol=1e-9)


LABELS_WITH_SPACES = ("r should", "Unlabeled 1036", "Skel 1:L4")


def test_labels_keep_inner_spaces(tmp_path: Path) -> None:
    trial = make_trial(labels=LABELS_WITH_SPACES)
    trc = tmp_path / "spaces.trc"
    write_trc(trc, trial)
    assert read_trial(trc).labels == LABELS_WITH_SPACES
    csv_path = tmp_path / "spaces.csv"
    write_wide_csv(csv_path, trial)
    assert read_trial(csv_path).labels == LABELS_WITH_SPACES
    c3d = tmp_path / "spaces.c3d"
    write_small_c3d(c3d, labels=(" r should ", "Unlabeled 1036 ", "Skel 1:L4"))
    assert read_trial(c3d).labels == LABELS_WITH_SPACES
    motive = tmp_path / "spaces_take.csv"
    motive.write_text(motive_text().replace("Skel:C7", " r should ").replace("Skel:T10", "Skel 1:L4"))
    assert read_trial(motive).labels == ("r should", "Skel 1:L4")
    points = parse_markers('"r should",Skel 1:L4')
    assert spine_positions(read_trial(trc), points).shape == (20, 2, 3)


def test_parse_markers_quotes_and_spaces() -> None:
    assert [(p.name, p.labels) for p in parse_markers("r should,T10")] == [("r should", ("r should",)), ("T10", ("T10",))]
    assert [(p.name, p.labels) for p in parse_markers(' "r should" , T10 ')] == [("r should", ("r should",)),
                                                                                 ("T10", ("T10",))]
    points = parse_markers('SACR=mean("l asis","r asis"),"a,b",Unlabeled 1036')
    assert [(p.name, p.labels) for p in points] == [("SACR", ("l asis", "r asis")), ("a,b", ("a,b",)),
                                                    ("Unlabeled 1036", ("Unlabeled 1036",))]
    assert parse_markers('"x=(y)",mean( LPSI , RPSI )')[0].labels == ("x=(y)",)
    assert parse_markers('"x=(y)",mean( LPSI , RPSI )')[1].labels == ("LPSI", "RPSI")
    assert parse_markers(["SACR=mean(LPSI,RPSI)", '"a,b"'])[1].labels == ("a,b",)
    with pytest.raises(MarkerError, match="expected LABEL, mean"):
        parse_markers("A=B=C,D")
    with pytest.raises(MarkerError, match="not closed"):
        parse_markers('A,"B')
    with pytest.raises(MarkerError, match="expected LABEL, mean"):
        parse_markers('a"b",C')
    with pytest.raises(MarkerError, match="appears twice"):
        parse_markers('"A",A')


@pytest.mark.parametrize("last_frame", [30, 80])
def test_c3d_header_frame_count_disagrees(tmp_path: Path, last_frame: int) -> None:
    """The header's last frame is stale; POINT:FRAMES (50) is what the file holds: not truncated."""
    path = tmp_path / "stale.c3d"
    write_small_c3d(path, n_frames=50)
    data = bytearray(path.read_bytes())
    data[8:10] = last_frame.to_bytes(2, "little")  # header word 5: last frame
    path.write_bytes(bytes(data))
    trial = read_trial(path)
    assert trial.n_frames == 50
    assert trial.meta["n_frames_header"] == last_frame


def test_c3d_truncated_by_size_only(tmp_path: Path) -> None:
    path = tmp_path / "cut.c3d"
    write_small_c3d(path, n_frames=50)
    data = path.read_bytes()
    frame_bytes = 3 * 4 * 4  # 3 points x (x, y, z, residual) x float32
    data_start = int.from_bytes(data[16:18], "little")  # header word 9
    assert len(data) >= (data_start - 1) * 512 + 50 * frame_bytes
    path.write_bytes(data[:(data_start - 1) * 512 + 49 * frame_bytes])  # one frame short of POINT:FRAMES
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path, "truncated", "50 frames", "room for only 49")


def _c3d_records(data: bytes, endian: str = "<"):
    """(start, group id, name, offset position, offset) of each parameter record."""
    pos = (data[0] - 1) * 512 + 4
    while True:
        n = int.from_bytes(data[pos:pos + 1], "little", signed=True)
        if n == 0:
            return
        gid = int.from_bytes(data[pos + 1:pos + 2], "little", signed=True)
        name = data[pos + 2:pos + 2 + abs(n)].decode()
        at = pos + 2 + abs(n)
        offset = int(np.frombuffer(data[at:at + 2], dtype=endian + "i2")[0])
        yield pos, gid, name, at, offset
        if offset == 0:
            return
        pos = at + offset


def convert_c3d(src: bytes, endian: str, int16_scale: float | None) -> bytes:
    """Rewrite an ezc3d (little-endian, float) C3D byte by byte in another byte order
    ('>' gives processor 86, SGI/MIPS), optionally as int16 data with the given POINT:SCALE."""
    out = bytearray(src)
    processor = 86 if endian == ">" else 84

    def put(at: int, dtype: str, count: int, values=None) -> None:
        old = np.frombuffer(src[at:at + np.dtype(dtype).itemsize * count], dtype="<" + dtype)
        new = old if values is None else np.asarray(values, dtype="<" + dtype)
        out[at:at + new.nbytes] = new.astype(endian + dtype).tobytes()

    header = np.frombuffer(src[:512], dtype="<u2")
    n_points, analog = int(header[1]), int(header[2])
    scale = float(np.frombuffer(src[12:16], dtype="<f4")[0])
    for word in list(range(1, 6)) + [8, 9] + list(range(10, 153)):
        if word not in (6, 7, 10, 11):  # 16-bit words; floats below
            put(2 * word, "u2", 1)
    for word in [6, 10] + list(range(153, 189, 2)):
        put(2 * word, "f4", 1)
    if int16_scale is not None:
        put(12, "f4", 1, [int16_scale])
    # parameters
    start = (src[0] - 1) * 512
    out[start + 3] = processor
    data_start = None
    for pos, gid, name, at, offset in _c3d_records(src):
        put(at, "i2", 1)
        if gid <= 0:
            continue
        body = at + 2
        kind = int.from_bytes(src[body:body + 1], "little", signed=True)
        dims = list(src[body + 2:body + 2 + src[body + 1]])
        count = int(np.prod(dims)) if dims else 1
        first = body + 2 + len(dims)
        if kind == 2:
            put(first, "i2", count)
        elif kind == 4:
            values = None
            if name == "SCALE" and gid == 1 and int16_scale is not None:
                values = [int16_scale]
            put(first, "f4", count, values)
        if name == "DATA_START" and gid == 1:
            data_start = int(np.frombuffer(src[first:first + 2], dtype="<i2")[0])
    # data
    words = 4 * n_points + analog
    offset = (data_start - 1) * 512
    assert scale < 0
    frames = np.frombuffer(src[offset:], dtype="<f4")
    frames = frames[:frames.size // words * words].reshape(-1, words)
    if int16_scale is None:
        body = frames.astype(endian + "f4").tobytes()
    else:
        cells = frames.copy()
        cells[:, :4 * n_points].reshape(len(frames), n_points, 4)[..., :3] /= int16_scale
        body = np.round(cells).astype(endian + "i2").tobytes()
    return bytes(out[:offset]) + body


@pytest.mark.parametrize("int16_scale", [0.1, None])
def test_c3d_big_endian(tmp_path: Path, int16_scale: float | None) -> None:
    little = tmp_path / "little.c3d"
    xyz = write_small_c3d(little, n_frames=12, labels=("C7", "T10", "r should"))
    reference = read_trial(little)
    big = tmp_path / "sgi.c3d"
    big.write_bytes(convert_c3d(little.read_bytes(), ">", int16_scale))
    assert big.read_bytes()[512 + 3] == 86
    trial = read_trial(big)
    assert trial.meta["byte_order"] == "big-endian"
    assert trial.labels == reference.labels and trial.n_frames == 12
    assert trial.rate_hz == pytest.approx(200.0) and trial.file_units == "mm"
    assert np.array_equal(np.isnan(trial.positions), np.isnan(reference.positions))
    atol = 0.5 * int16_scale * 1e-3 if int16_scale else 1e-9
    np.testing.assert_allclose(trial.positions, reference.positions, rtol=1e-6, atol=atol)
    ok = ~np.isnan(trial.positions).any(axis=2)
    np.testing.assert_allclose(trial.positions[ok], xyz[ok] / 1000.0, rtol=1e-6, atol=atol)
    if int16_scale:  # the same int16 data in Intel byte order, read by ezc3d, agrees
        intel = tmp_path / "intel16.c3d"
        intel.write_bytes(convert_c3d(little.read_bytes(), "<", int16_scale))
        np.testing.assert_allclose(read_trial(intel).positions, trial.positions, rtol=0, atol=1e-12)


class _Warnings(logging.Handler):
    """Collects the warnings of spinedesign.recordings.readers (however the CLI tests configured logging)."""

    def __enter__(self) -> list[str]:
        self.messages: list[str] = []
        self.logger = logging.getLogger("spinedesign.recordings.readers")
        self.setLevel(logging.WARNING)
        self.logger.addHandler(self)
        return self.messages

    def __exit__(self, *exc) -> None:
        self.logger.removeHandler(self)

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def test_c3d_nonstandard_parameter_section(tmp_path: Path) -> None:
    path = tmp_path / "odd.c3d"
    write_small_c3d(path, labels=("C7", "T10", "LPSI"))
    good = read_trial(path)
    data = bytearray(path.read_bytes())
    record = next(r for r in _c3d_records(bytes(data)) if r[2] == "LABELS" and r[1] == 1)
    _, _, _, at, offset = record
    data[at:at + 2] = (offset + 3).to_bytes(2, "little", signed=True)  # next record no longer where it should be
    path.write_bytes(bytes(data))
    with _Warnings() as warnings:
        trial = read_trial(path)
    assert trial.labels == good.labels
    np.testing.assert_allclose(trial.positions, good.positions)
    assert any("does not follow the C3D standard" in w for w in warnings), warnings
    # unreadable even tolerantly: one line in C3D terms, no reader internals
    data[at + offset] = 0x7F  # the next record's name length is now nonsense
    path.write_bytes(bytes(data))
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path, "parameter section is malformed", "re-export")
    assert "ignoreBadFormatting" not in str(exc.value) and "ezc3d" not in str(exc.value)


def test_c3d_unknown_processor(tmp_path: Path) -> None:
    path = tmp_path / "odd.c3d"
    write_small_c3d(path)
    data = bytearray(path.read_bytes())
    data[512 + 3] = 99
    path.write_bytes(bytes(data))
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path, "processor type")


def test_c3d_non_marker_points_are_dropped(tmp_path: Path) -> None:
    path = tmp_path / "model.c3d"
    labels = ("C7", "Subj:LKneeAngles", "T10", "LHipForce", "LHipMoment", "LHipPower", "CentreOfMass")
    write_small_c3d(path, labels=labels, extra={"ANGLES": ["LKneeAngles"], "FORCES": ["LHipForce"],
                                                "MOMENTS": ["LHipMoment"], "POWERS": ["LHipPower"],
                                                "SCALARS": ["CentreOfMass"]})
    trial = read_trial(path)
    assert trial.labels == ("C7", "T10")
    assert trial.meta["non_marker_points"] == 5
    assert read_trial(tmp_path / "model.c3d").marker("T10").shape == (10, 3)
    plain = tmp_path / "plain.c3d"
    write_small_c3d(plain)
    assert read_trial(plain).meta["non_marker_points"] == 0


@pytest.mark.parametrize("units, metres, label", [
    ("in", 0.0254, "in"), ("ft", 0.3048, "ft"), ("inches", 0.0254, "in"),
    (0.056444, 0.056444, "0.056444 m"), ("0.0254", 0.0254, "0.0254 m"), ("0.056444", 0.056444, "0.056444 m"),
    (2, 2.0, "2 m"), ("mm", 1e-3, "mm"),
])
def test_units_option(tmp_path: Path, units, metres: float, label: str) -> None:
    path = tmp_path / "a.csv"
    path.write_text("time,A_x,A_y,A_z,B_x,B_y,B_z\n0.0,1,0,0,0,2,0\n0.5,1,1,0,0,3,0\n")
    trial = read_trial(path, units=units)
    assert trial.file_units == label
    np.testing.assert_allclose(trial.positions[0, 1], [0.0, 2.0 * metres, 0.0])
    bvh = tmp_path / "small.bvh"
    bvh.write_text(BVH_SMALL)
    trial = read_trial(bvh, units=units)
    assert trial.file_units == label
    assert trial.positions[0, 1, 1] == pytest.approx(32.0 * metres)


def test_units_stated_in_inches(tmp_path: Path) -> None:
    path = tmp_path / "walk.trc"
    write_trc(path, make_trial())
    path.write_text(path.read_text().replace("\tmm\t", "\tinches\t", 1))
    trial = read_trial(path)
    assert trial.file_units == "in"
    np.testing.assert_allclose(trial.positions, make_trial().positions * 1000.0 * 0.0254, rtol=1e-9)


@pytest.mark.parametrize("units", ["furlong", "", "-1", 0, -0.5, float("nan"), float("inf"), True, "0.0254 mm", [1]])
def test_bad_units_option(tmp_path: Path, units) -> None:
    path = tmp_path / "walk.trc"
    write_trc(path, make_trial())
    with pytest.raises(ProblemError) as exc:
        read_trial(path, units=units)
    message = str(exc.value)
    assert message.startswith("units=") and "\n" not in message
    assert "expected" in message or "positive" in message


def _cloud(n_frames: int = 200, n_markers: int = 10) -> Trial:
    """A marker cloud about 0.5 m across, 1 m above the floor, moving slowly."""
    rng = np.random.default_rng(2)
    base = rng.uniform(-0.25, 0.25, size=(n_markers, 3)) + [0.0, 0.0, 1.0]
    drift = np.linspace(0, 0.3, n_frames)[:, None, None] * [1.0, 0.0, 0.0]
    pos = base[None] + drift + rng.normal(0, 0.002, size=(n_frames, n_markers, 3))
    return Trial("cloud", tuple(f"M{i}" for i in range(n_markers)), pos, 100.0)


@pytest.mark.parametrize("fmt", ["trc", "csv", "c3d"])
def test_mixed_units_are_refused(tmp_path: Path, fmt: str) -> None:
    trial = _cloud()
    pos = trial.positions.copy()
    pos[100:120] /= 1000.0  # 20 rows written in metres among millimetre rows
    bad = Trial("bad", trial.labels, pos, 100.0)
    path = tmp_path / f"mixed.{fmt}"
    if fmt == "trc":
        write_trc(path, bad)
    elif fmt == "csv":
        write_wide_csv(path, bad)
    else:
        import ezc3d
        c3d = ezc3d.c3d()
        c3d["parameters"]["POINT"]["RATE"]["value"] = [100.0]
        c3d["parameters"]["POINT"]["LABELS"]["value"] = trial.labels
        c3d["parameters"]["POINT"]["UNITS"]["value"] = ["m"]
        points = np.ones((4, trial.n_markers, trial.n_frames))
        points[:3] = np.transpose(pos, (2, 1, 0))
        c3d["data"]["points"] = points
        c3d.write(str(path))
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path, "frames 101-120 are about 1000x smaller than the rest", "mixes length units")


def test_mixed_units_larger_and_several_ranges(tmp_path: Path) -> None:
    trial = _cloud()
    pos = trial.positions.copy()
    pos[5:9] *= 1000.0
    pos[50] *= 1000.0
    path = tmp_path / "mixed.trc"
    write_trc(path, Trial("bad", trial.labels, pos, 100.0), units="m")
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path, "frames 6-9 and 51 are about 1000x larger than the rest")


def test_sparse_frames_are_not_mixed_units(tmp_path: Path) -> None:
    """Frames where only a few (close) markers are seen, or a single one, are not judged."""
    trial = _cloud()
    pos = trial.positions.copy()
    pos[10:20, 2:] = np.nan  # two markers left
    pos[10:20, 1] = pos[10:20, 0] + 0.005  # ... 5 mm apart
    pos[30:40, 1:] = np.nan  # a single marker
    pos[60] = pos[60, :1]  # every marker at the same point: no size
    path = tmp_path / "sparse.trc"
    write_trc(path, Trial("sparse", trial.labels, pos, 100.0))
    assert read_trial(path).n_frames == 200


def test_c3d_longer_than_65535_frames(tmp_path: Path) -> None:
    """POINT:FRAMES is a 16-bit word; ezc3d writes -1 for longer files and reads back only 65535 frames."""
    import ezc3d
    n_frames = 70_000
    rng = np.random.default_rng(3)
    xyz = rng.uniform(100.0, 900.0, size=(n_frames, 2, 3))
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [1000.0]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = ("C7", "T10")
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    points = np.ones((4, 2, n_frames))
    points[:3] = np.transpose(xyz, (2, 1, 0))
    c3d["data"]["points"] = points
    path = tmp_path / "long.c3d"
    c3d.write(str(path))
    trial = read_trial(path)
    assert trial.n_frames == n_frames
    np.testing.assert_allclose(trial.positions, xyz / 1000.0, rtol=1e-6)


def test_markers_that_meet_are_not_mixed_units(tmp_path: Path) -> None:
    """Two hands that clap: the cloud shrinks 500x, but nothing moved towards the origin."""
    t = np.linspace(0, 2 * np.pi, 300)
    gap = 0.25 * (1 + np.cos(t)) + 0.001  # 0.5 m apart down to 1 mm
    pos = np.zeros((300, 2, 3))
    pos[:, 0] = np.stack([-gap / 2, np.full_like(t, 0.4), np.full_like(t, 1.3)], axis=1)
    pos[:, 1] = np.stack([gap / 2, np.full_like(t, 0.4), np.full_like(t, 1.3)], axis=1)
    path = tmp_path / "clap.trc"
    write_trc(path, Trial("clap", ("LHAND", "RHAND"), pos, 100.0))
    assert read_trial(path).n_frames == 300


def test_blank_and_whitespace_lines_between_rows(tmp_path: Path) -> None:
    path = tmp_path / "gaps.csv"
    path.write_text("# units: mm\ntime,A_x,A_y,A_z\n0,1,2,3\n \t \n0.1,1,2,3,,\n\n0.2,4,5,6\r\n")
    trial = read_trial(path)
    assert trial.n_frames == 3 and trial.rate_hz == pytest.approx(10.0)
    np.testing.assert_allclose(trial.positions[2, 0], [0.004, 0.005, 0.006])
    path.write_text("time,A_x,A_y,A_z\n0,1,2,3\n0.1,1,2,3,,7\n")
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path, "line 3 has 6 values, expected 4")


def test_c3d_with_fewer_labels_than_points(tmp_path: Path) -> None:
    path = tmp_path / "short_labels.c3d"
    write_small_c3d(path, labels=("C7", "T10", "LPSI"))
    data = bytearray(path.read_bytes())
    _, _, _, at, offset = next(r for r in _c3d_records(bytes(data)) if r[2] == "LABELS" and r[1] == 1)
    dims_at = at + 2 + 2  # after the offset: data type, number of dimensions, then the dimensions
    assert list(data[dims_at:dims_at + 2]) == [4, 3]
    values_at = dims_at + 2
    data[dims_at + 1] = 2  # POINT:LABELS now names two of the three points ...
    del data[values_at + 8:values_at + 12]  # ... without "LPSI"
    data[at:at + 2] = (offset - 4).to_bytes(2, "little", signed=True)
    data_start = int.from_bytes(data[16:18], "little")
    data[(data_start - 1) * 512 - 4:(data_start - 1) * 512 - 4] = bytes(4)  # the data stays where it was
    path.write_bytes(bytes(data))
    trial = read_trial(path)
    assert trial.labels == ("C7", "T10", "(unnamed 3)")
    assert trial.n_frames == 10


def test_c3d_corrupt_parameter_section_fails_fast(tmp_path: Path) -> None:
    """A parameter record whose size is wrong (ezc3d's tolerant reading loops forever on this one)."""
    path = tmp_path / "corrupt.c3d"
    write_small_c3d(path, labels=("C7", "T10", "LPSI"))
    data = bytearray(path.read_bytes())
    _, _, _, at, _ = next(r for r in _c3d_records(bytes(data)) if r[2] == "LABELS" and r[1] == 1)
    data[at + 2 + 2 + 1] = 2  # LABELS claims 2 labels but still holds 3: every later record is misread
    path.write_bytes(bytes(data))
    with pytest.raises(DataError) as exc:
        read_trial(path)
    assert_error(exc, path, "parameter section is malformed", "re-export it from the capture software")
