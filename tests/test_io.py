"""Tests for spinedesign.io: readers, writers, validation and summaries."""

from __future__ import annotations

from pathlib import Path

import importlib.util
import subprocess
import sys

import numpy as np
import pytest

from spinedesign.errors import DataError, MarkerError, ProblemError, SpineDesignError
from spinedesign.io import read_trial, summarize, write_trc, write_wide_csv
from spinedesign.trial import Trial

# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------


def shared_data_dir() -> Path:
    """The shared (read-only) data folder next to the repository."""
    return Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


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


def write_small_c3d(path: Path, n_frames: int = 10, labels=(" C7 ", "Subj:T10", "LPSI"), units: str = "mm") -> np.ndarray:
    """Write a C3D with ezc3d; returns the (frames, markers, 3) coordinates written (file units)."""
    ezc3d = pytest.importorskip("ezc3d")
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
    if importlib.util.find_spec("opensim") is None:
        pytest.skip("opensim is not installed")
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


def test_duplicate_labels(tmp_path: Path) -> None:
    trc = tmp_path / "dup.trc"
    write_trc(trc, make_trial(labels=("C7", "T10", "C7")))
    with pytest.raises(MarkerError) as exc:
        read_trial(trc)
    assert_error(exc, trc, "duplicate", "C7")

    csv_path = tmp_path / "dup.csv"
    csv_path.write_text("time,A_x,A_y,A_z,A_x,A_y,A_z\n0,1,2,3,4,5,6\n0.1,1,2,3,4,5,6\n")
    with pytest.raises(MarkerError) as exc:
        read_trial(csv_path)
    assert_error(exc, csv_path, "duplicate", "A")

    c3d = tmp_path / "dup.c3d"
    write_small_c3d(c3d, labels=("C7", "T10", "C7 "))
    with pytest.raises(MarkerError) as exc:
        read_trial(c3d)
    assert_error(exc, c3d, "duplicate", "C7")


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
