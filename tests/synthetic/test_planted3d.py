"""The planted 3D generator: its data are the chain's kinematics plus seeded
noise, its angles stay in the tool's ranges and excite every planted axis,
its joints sit inside the body, attached points ride on their links, and its
TRC files read back in both lab conventions."""

from __future__ import annotations

import json

import numpy as np
import pytest

from spinedesign.kinematics.spatial import forward
from spinedesign.recordings.readers import read_trial
from spinedesign.synthetic.planted3d import (
    MOTIONS_3D,
    RANGES_DEG,
    REST_LEAD_S,
    Planted3D,
    lab_transform,
    planted_chain3d,
    rest_posture3d,
    to_lab,
    truth_record,
    write_trc_files,
)


@pytest.fixture(scope="module")
def data() -> Planted3D:
    """The default planted chain with attached points: 9 markers, sites (0, 3, 6), 7 motions of 6 s."""
    return planted_chain3d(attach=True, seed=3)


def test_deterministic_with_a_seed(data):
    again = planted_chain3d(attach=True, seed=3)
    assert np.array_equal(again.xyz, data.xyz) and np.array_equal(again.q, data.q)
    other = planted_chain3d(attach=True, seed=4)
    assert not np.array_equal(other.xyz, data.xyz)


def test_clean_is_the_chain_and_noise_is_as_stated(data):
    assert np.array_equal(data.clean, forward(data.chain, data.q))
    assert data.xyz.shape == (len(data.q), 13, 3)
    rms = np.sqrt(np.mean(np.sum((data.xyz - data.clean) ** 2, axis=-1)))
    assert rms == pytest.approx(data.noise_m * np.sqrt(3), rel=0.03)


def test_names_and_layout(data):
    assert data.names == ("SACR", "L4", "L2", "T12", "T10", "T8", "T6", "T3", "C7", "LPSI", "RPSI", "LSHO", "RSHO")
    assert data.attached == {"LPSI": "base", "RPSI": "base", "LSHO": "top", "RSHO": "top"}
    assert data.chain.structure.owners == (0, 0, 8, 8)
    assert data.motions == MOTIONS_3D
    assert planted_chain3d(7, (1, 4), (("flexion",), ("flexion", "twist")),
                           seconds_per_motion=3.0).names == tuple(f"M{i}" for i in range(7))
    per_motion = np.bincount(data.trial_of_frame)
    assert np.all(per_motion == int(6.0 * data.rate_hz))


def test_motions_start_and_end_at_rest_smoothly(data):
    lead = int(REST_LEAD_S * data.rate_hz)
    for k in range(len(data.motions)):
        q = data.q[data.trial_of_frame == k]
        assert np.all(q[:lead] == 0.0) and np.allclose(q[-1], 0.0)
        # Smooth: no jump larger than 60 deg/s between frames.
        assert np.abs(np.diff(q, axis=0)).max() * data.rate_hz < np.deg2rad(60)


def test_angles_stay_in_range_and_excite_every_axis(data):
    s = data.chain.structure
    q_deg = np.rad2deg(data.q)
    for k, axis in enumerate(s.angle_axis):
        lo, hi = RANGES_DEG[axis]
        assert lo <= q_deg[:, k].min() and q_deg[:, k].max() <= hi, (k, axis)
        assert np.ptp(q_deg[:, k]) > 4.0, f"angle {k} ({axis}) barely moves"
    # Each axis is clearly excited by its own motion.
    for motion, axis in (("bow", "flexion"), ("side_bend", "lateral"), ("look_behind", "twist")):
        sel = data.trial_of_frame == data.motions.index(motion)
        cols = [k for k, a in enumerate(s.angle_axis) if a == axis]
        assert np.abs(q_deg[sel][:, cols]).max(axis=0).min() > 4.0, (motion, axis)


def test_a_joint_without_twist_has_no_twist_angle(data):
    s = data.chain.structure
    assert s.axes == (("flexion", "lateral"), ("flexion", "lateral", "twist"), ("flexion", "twist"))
    assert s.n_angles == data.q.shape[1] == 7
    assert "twist" not in [a for j, a in zip(s.angle_joint, s.angle_axis) if j == 0]
    assert "lateral" not in [a for j, a in zip(s.angle_joint, s.angle_axis) if j == 2]


def test_centres_are_in_front_of_the_marker_line_and_midsagittal(data):
    rest, s = data.chain.shape, data.chain.structure.structure
    assert np.allclose(rest[:9], rest_posture3d(9)) and np.all(rest[:9, 2] == 0.0)
    assert np.all(rest[0] == 0.0)
    for a, k in enumerate(s.sites):
        lower, upper, c = rest[k], rest[k + 1], data.chain.centres[a]
        d = (upper - lower)[:2] / np.linalg.norm((upper - lower)[:2])
        rel = (c - lower)[:2]
        front = d[1] * rel[0] - d[0] * rel[1]  # distance toward +x, perpendicular to the segment
        along = rel @ d / np.linalg.norm((upper - lower)[:2])
        assert front == pytest.approx(0.03) and 0.0 < along < 1.0
        assert c[2] == 0.0
        assert c[0] > lower[0] + (upper[0] - lower[0]) * along  # in front of the line at that height


def test_attached_points_ride_rigidly_on_their_owner_link(data):
    s = data.chain.structure
    link = s.link_of_point
    clean = data.clean
    for i in range(s.n_markers, s.n_points):
        mates = [j for j in range(s.n_markers) if link[j] == link[i]]
        assert mates
        dist = np.linalg.norm(clean[:, [i]] - clean[:, mates], axis=-1)
        assert np.ptp(dist, axis=0).max() < 1e-12
    # The base points stay put; the shoulders really move.
    assert np.ptp(clean[:, 9:11], axis=0).max() < 1e-12
    assert np.ptp(clean[:, 11:13], axis=0).max() > 0.05
    # Lateral offsets: left is -z, right is +z.
    assert data.chain.shape[9, 2] == -0.05 and data.chain.shape[12, 2] == 0.15


def test_lab_frames_are_right_handed_with_the_stated_directions():
    for lab in ("z-up", "y-up"):
        rot, offset = lab_transform(lab)
        assert np.allclose(rot.T @ rot, np.eye(3)) and np.linalg.det(rot) == pytest.approx(1.0)
        assert np.linalg.norm(offset) > 0.5
    rot, _ = lab_transform("z-up")
    yaw = np.deg2rad(30.0)
    assert np.allclose(rot[:, 0], [np.cos(yaw), np.sin(yaw), 0]) and np.allclose(rot[:, 1], [0, 0, 1])
    rot, _ = lab_transform("y-up")
    assert np.allclose(rot[:, 0], [0, 0, -1]) and np.allclose(rot[:, 1], [0, 1, 0])
    assert np.allclose(rot[:, 2], [1, 0, 0])
    with pytest.raises(ValueError):
        lab_transform("x-up")


@pytest.mark.parametrize("lab", ["z-up", "y-up"])
def test_trc_files_read_back(data, tmp_path, lab):
    paths = write_trc_files(data, tmp_path, lab=lab)
    assert [p.name for p in paths] == [f"{m}.trc" for m in data.motions]
    assert "\tmm\t" in paths[0].read_text().splitlines()[2]
    lab_xyz = to_lab(data.xyz, lab)
    for k, path in enumerate(paths):
        trial = read_trial(path)
        assert trial.labels == data.names and trial.rate_hz == data.rate_hz and trial.file_units == "mm"
        assert np.abs(trial.positions - lab_xyz[data.trial_of_frame == k]).max() < 1e-6
    # In the lab, the bow moves C7 forward along the subject's facing.
    bow = read_trial(paths[0]).positions[:, 8]
    rot, _ = lab_transform(lab)
    assert (bow[len(bow) // 2] - bow[0]) @ rot[:, 0] > 0.05


def test_truth_record_is_json_and_matches(data):
    rec = json.loads(json.dumps(truth_record(data)))
    assert rec["names"] == list(data.names) and rec["motions"] == list(MOTIONS_3D)
    assert rec["sites"] == [0, 3, 6] and rec["starts"] == [1, 4, 7]
    assert rec["axes"] == [["flexion", "lateral"], ["flexion", "lateral", "twist"], ["flexion", "twist"]]
    assert np.allclose(rec["centres_mm"], data.chain.centres * 1000)
    assert np.allclose(rec["rest_mm"], data.chain.shape * 1000)
    assert rec["noise_mm"] == pytest.approx(1.0)
    assert len(rec["angles"]) == 7


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError):
        planted_chain3d(motions=("juggling",), seconds_per_motion=3.0)
    with pytest.raises(ValueError):
        planted_chain3d(seconds_per_motion=2.0)
    with pytest.raises(ValueError):
        planted_chain3d(sites=(0, 3), seconds_per_motion=3.0)  # three axis sets for two joints
