"""Real recordings from other vendors and tools (../shared/data/third-party-samples, see SOURCE.txt there).

Each file must open with the rate its SOURCE.txt entry states, in plausible units (a human marker
cloud roughly 0.3-2.5 m across), with its trunk markers present under their labels as written in
the file (subject prefixes kept) and seen in at least some frames. The files are read in place,
never copied into the project; the tests skip when the folder is absent.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from _paths import SHARED
import pytest

from spinedesign.recordings.readers import read_trial
from spinedesign.study.markers import parse_markers, spine_positions

SAMPLES = SHARED / "third-party-samples"

#: file -> (rate in Hz, file units, up axis, trunk labels as written in the file)
EXPECTED = {
    "ktk_kinematics_tennis_serve.c3d": (50.0, "m", None, [f"Derrick:{m}" for m in
                                                          ("C7", "T10", "CLAV", "STRN", "RBAK", "LPSI", "RPSI")]),
    "nimble_squat.c3d": (120.0, "mm", None, [f"SehoonVSK35:{m}" for m in ("C7", "T10", "LBWT", "RBWT")]),
    "btk_shd01.c3d": (250.0, "mm", "+z", [f"AbcdeFghijk:{m}" for m in
                                          ("C7", "T10", "CLAV", "STRN", "RBAK", "LPSI", "RPSI")]),
    "btk_T.trc": (30.0, "mm", None, ["C7", "T10", "LBWT", "RBWT"]),
    "bvhpython_test_freebvh_mixamo.bvh": (30.0, "cm", "+y", [f"mixamorig:{j}" for j in
                                                             ("Hips", "Spine", "Spine1", "Spine2", "Neck", "Head")]),
    "cmuphyscomp_sample_optitrack_take.csv": (120.0, "m", None, []),  # a rigid body, not a person
}


def sample(name: str) -> Path:
    if not SAMPLES.is_dir():
        pytest.skip(f"third-party samples folder {SAMPLES} is not available")
    path = SAMPLES / name
    if not path.is_file():
        pytest.skip(f"{path} is not available")
    return path


def cloud_extent(positions: np.ndarray) -> float:
    """Median over frames of the largest per-axis extent of the markers, metres."""
    extent = np.nanmax(positions, axis=1) - np.nanmin(positions, axis=1)
    return float(np.nanmedian(extent.max(axis=1)))


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_vendor_file_opens(name: str) -> None:
    rate, units, up_axis, trunk = EXPECTED[name]
    trial = read_trial(sample(name))
    assert trial.rate_hz == pytest.approx(rate)
    assert trial.file_units == units
    assert trial.up_axis == up_axis
    assert trial.positions.shape == (trial.n_frames, len(trial.labels), 3) and trial.n_frames > 10
    assert len(set(trial.labels)) == len(trial.labels)
    assert all(lab == lab.strip() and lab for lab in trial.labels)
    for label in trunk:
        assert label in trial.labels, f"{label} not in {trial.labels}"
        seen = ~np.isnan(trial.marker(label)).any(axis=1)
        assert seen.mean() > 0.5, f"{label} is seen in only {seen.mean():.0%} of the frames"
    if trunk:
        assert 0.3 < cloud_extent(trial.positions) < 2.5
        # first and last trunk labels (C7 to the pelvis, or hips to head): tens of centimetres, never metres
        back = np.nanmedian(np.linalg.norm(trial.marker(trunk[0]) - trial.marker(trunk[-1]), axis=1))
        assert 0.3 < back < 1.0


def test_vendor_c3d_with_spine_spec() -> None:
    """A prefixed label is used as written in a marker spec."""
    trial = read_trial(sample("nimble_squat.c3d"))
    points = parse_markers("SACR=mean(SehoonVSK35:LBWT,SehoonVSK35:RBWT),SehoonVSK35:T10,SehoonVSK35:C7")
    spine = spine_positions(trial, points)
    assert spine.shape == (trial.n_frames, 3, 3)
    length = np.nanmedian(np.linalg.norm(spine[:, 2] - spine[:, 0], axis=1))
    assert 0.3 < length < 0.8
    assert trial.meta["non_marker_points"] == 0


def test_motive_121_sample_markers_and_units() -> None:
    """Format Version 1.21 (no Type/Name row labels): measured rigid-body and unlabelled markers, in metres."""
    trial = read_trial(sample("cmuphyscomp_sample_optitrack_take.csv"))
    assert trial.meta["format"] == "motive"
    assert trial.meta["motive_header"]["Format Version"] == "1.21"
    assert trial.n_frames == 250
    assert trial.meta["motive_marker_types"] == ["Marker"]
    rigid = [f"Rigid Body 1:Marker{i}" for i in (1, 2, 3)]
    for label in rigid + ["Unlabeled:108", "Unlabeled:110", "Unlabeled:111"]:
        assert label in trial.labels
        assert not np.isnan(trial.marker(label)).any()
    # the rigid body's own pose and its "Rigid Body Marker" (expected position) columns are not markers here
    assert not any(lab.startswith("Rigid Body 1_") or lab == "Rigid Body 1" for lab in trial.labels)
    m1, m2, m3 = (trial.marker(label) for label in rigid)
    assert np.median(np.linalg.norm(m2 - m1, axis=1)) == pytest.approx(0.200, abs=0.005)
    assert np.median(np.linalg.norm(m3 - m1, axis=1)) == pytest.approx(0.150, abs=0.005)
    assert np.nanmax(np.abs(trial.positions)) < 5.0  # metres inside a capture volume


def test_btk_trc_is_in_metres_inside() -> None:
    trial = read_trial(sample("btk_T.trc"))
    head = trial.marker("C7")
    assert 1.0 < np.nanmedian(head[:, 1]) < 1.8  # C7 height, FiLMBOX y up, millimetres converted to metres
