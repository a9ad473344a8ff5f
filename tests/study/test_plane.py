"""The sagittal plane (study.plane): lab axes, the projection, orienting a
planar motion in known lab placements, the orientation options and errors,
and planarity, on small hand-built motions whose answers are known."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from spinedesign.errors import ProblemError
from spinedesign.recordings.trial import Trial
from spinedesign.study.plane import (Planarity, PlaneOptions, Recording, SagittalFrame, axis_label, axis_name,
                                     orient_frames, parse_axis, planarity, trial_axes)

EX, EY, EZ = np.eye(3)
NAMES = ("SACR", "L3", "T10", "C7")
#: The spine in the body frame (x forward, y left, z up) about its bottom point,
#: metres: a thoracic curve that bulges backward of the chord SACR-C7.
BODY = np.array([[0.0, 0.0, 0.0], [-0.03, 0.0, 0.15], [-0.05, 0.0, 0.35], [-0.02, 0.0, 0.55]])
BASE = np.array([0.3, 0.2, 0.9])  # the bottom point stays at rot @ BASE in a lab turned by rot (see _lab)


def _yaw(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


#: A proper rotation taking +z to +y (and +x to +x): a y-up lab.
Y_UP = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0.0]])


def _body_motion(n: int = 200, bow_rad: float = 0.6, body: np.ndarray = BODY, both_ways: bool = False) -> np.ndarray:
    """(n, M, 3) body-frame positions: the trunk bows forward about the bottom
    point (about the body's y axis) from upright to ``bow_rad`` and back, or
    (``both_ways``) forward and backward alike. Planar: y stays 0."""
    t = np.linspace(0.0, 1.0, n)
    bow = bow_rad * (np.sin(2 * np.pi * t) if both_ways else np.sin(np.pi * t) ** 2)
    c, s = np.cos(bow)[:, None], np.sin(bow)[:, None]
    x, z = body[:, 0][None], body[:, 2][None]
    return np.stack([x * c + z * s, np.zeros_like(x * c), -x * s + z * c], axis=-1)


def _lab(body_motion: np.ndarray, rot: np.ndarray, base: np.ndarray = BASE) -> np.ndarray:
    """Body-frame positions placed in the lab: rotated by ``rot``, bottom point at ``base``."""
    return body_motion @ rot.T + rot @ base


def _recording(spine: np.ndarray, name: str = "bow", labels: tuple[str, ...] = NAMES, positions=None,
               up_axis: str | None = None) -> Recording:
    trial = Trial(name, labels, spine if positions is None else positions, 100.0, up_axis=up_axis)
    return Recording(name, trial, spine, 20)


def _orient(rec: Recording, options: PlaneOptions = PlaneOptions(), known=None) -> SagittalFrame:
    return orient_frames({"P": [0]}, [["P"]], [rec], options, known)["P"]


# --- axes --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("text, want", [("+z", EZ), ("-y", -EY), ("x", EX), (" +X ", EX), ("-Z", -EZ)])
def test_parse_axis(text, want):
    np.testing.assert_array_equal(parse_axis(text, "up"), want)


@pytest.mark.parametrize("text", ["", "w", "+", "xy", "auto", "++z1"])
def test_parse_axis_refuses_anything_else_naming_the_option(text):
    with pytest.raises(ProblemError) as excinfo:
        parse_axis(text, "forward")
    assert str(excinfo.value) == f"forward={text!r}: expected auto or a lab axis such as +x, -y, +z"


def test_axis_name_is_the_nearest_signed_lab_axis():
    assert axis_name(EX) == "+x"
    assert axis_name(np.array([0.1, -0.9, 0.3])) == "-y"
    assert axis_name(np.array([0.2, 0.1, -0.5])) == "-z"


def test_axis_label_says_how_far_off_the_axis():
    assert axis_label(EZ) == "+z"
    assert axis_label(_yaw(0.5) @ EX) == "+x"  # under a degree off: just the axis
    assert axis_label(_yaw(2.0) @ EX) == "+x (2 deg off)"
    assert axis_label(_yaw(10.0) @ EX) == "+x (10 deg off)"
    assert axis_label(-(_yaw(-40.0) @ EY)) == "-y (40 deg off)"


# --- the projection ----------------------------------------------------------------------------------


def _frame(origin=(0.0, 0.0, 0.0), forward=EX, up=EZ) -> SagittalFrame:
    forward, up = np.asarray(forward, float), np.asarray(up, float)
    return SagittalFrame(np.asarray(origin, float), forward, up, np.cross(forward, up), "given", "given")


def test_project_gives_forward_and_up_about_the_origin():
    f = _frame(origin=(1.0, 2.0, 0.5))
    np.testing.assert_allclose(f.project(np.array([1.3, 7.0, 1.5])), [0.3, 1.0])
    np.testing.assert_allclose(f.project(np.zeros((2, 4, 3))), np.tile([-1.0, -0.5], (2, 4, 1)))
    # normal = forward x up = -y: the subject's right when facing +x with z up.
    np.testing.assert_array_equal(f.normal, -EY)
    assert f.out_of_plane(np.array([1.0, 1.5, 0.0])) == pytest.approx(0.5)
    assert f.out_of_plane(np.array([[5.0, 2.0, 9.0]])) == pytest.approx([0.0])


def test_frame_to_dict():
    d = _frame(origin=(0.1, 0.2, 0.3), forward=EY).to_dict()
    assert d["origin_mm"] == pytest.approx([100.0, 200.0, 300.0])
    assert d["forward"] == [0.0, 1.0, 0.0] and d["up"] == [0.0, 0.0, 1.0] and d["normal"] == [1.0, 0.0, 0.0]
    assert (d["up_source"], d["forward_source"], d["axis_source"], d["orientation"]) == ("given", "given",
                                                                                        "spread", {})


# --- orienting a planar motion in known lab placements -----------------------------------------------


PLACEMENTS = {
    "z up, facing +x": (np.eye(3), EX, EZ),
    "z up, facing +y": (_yaw(90.0), EY, EZ),
    "z up, facing -x": (_yaw(180.0), -EX, EZ),
    "z up, facing 30 deg": (_yaw(30.0), np.array([np.cos(np.pi / 6), 0.5, 0.0]), EZ),
    "y up, facing +x": (Y_UP, EX, EY),
    "y up, facing -z": (Y_UP @ _yaw(90.0), -EZ, EY),
}


@pytest.mark.parametrize("placement", list(PLACEMENTS))
def test_a_planar_bow_gives_the_lab_axes_and_sagittal_coordinates(placement):
    rot, forward, up = PLACEMENTS[placement]
    body = _body_motion()
    rec = _recording(_lab(body, rot))
    frame = _orient(rec)
    np.testing.assert_allclose(frame.forward, forward, atol=1e-9)
    np.testing.assert_array_equal(frame.up, up)
    np.testing.assert_allclose(frame.normal, np.cross(forward, up), atol=1e-9)
    np.testing.assert_allclose(frame.origin, rot @ BASE, atol=1e-12)
    assert (frame.up_source, frame.forward_source, frame.axis_source) == ("data", "spine shape", "spread")
    assert frame.orientation["decided_by"] == "spine shape"
    assert frame.orientation["spread_ratio"] > 100
    # Sagittal coordinates (x forward, y up, m) are the body frame's x and z about the bottom point.
    xy = frame.project(rec.spine)
    np.testing.assert_allclose(xy, body[..., [0, 2]], atol=1e-9)
    np.testing.assert_allclose(xy[0], [[0, 0], [-0.03, 0.15], [-0.05, 0.35], [-0.02, 0.55]], atol=1e-9)
    np.testing.assert_allclose(frame.out_of_plane(rec.spine), 0.0, atol=1e-9)


def test_trial_axes_give_up_and_the_unsigned_axis():
    a = trial_axes(_recording(_lab(_body_motion(), _yaw(90.0))), PlaneOptions())
    np.testing.assert_array_equal(a.up, EZ)
    assert a.up_source == "data" and a.axis_source == "spread"
    assert abs(a.axis @ EY) == pytest.approx(1.0, abs=1e-9)
    assert a.axis @ a.up == pytest.approx(0.0, abs=1e-12)
    assert a.notes["spread_ratio"] > 100


def test_origin_is_the_mean_bottom_point_moved_into_the_plane():
    """A bottom marker placed 2 cm to the subject's left of the others: the
    origin is the bottom point's mean moved along the normal into the plane
    through the mean of all spine points."""
    body = _body_motion()
    body[:, 0, 1] += 0.02  # SACR 2 cm to the left (+y in the body frame)
    spine = _lab(body, np.eye(3))
    frame = _orient(_recording(spine))
    assert frame.forward @ EX > 0.99
    bottom, mean = spine[:, 0].mean(axis=0), spine.reshape(-1, 3).mean(axis=0)
    assert (frame.origin - mean) @ frame.normal == pytest.approx(0.0, abs=1e-12)
    shift = frame.origin - bottom
    np.testing.assert_allclose(shift - (shift @ frame.normal) * frame.normal, 0.0, atol=1e-12)
    # 3 of the 4 points are 2 cm to the right of SACR (-y): about 1.5 cm less the plane's slight turn.
    assert -0.015 < shift @ EY < -0.005


# --- orientation options -----------------------------------------------------------------------------


def test_given_up_is_used_as_given():
    frame = _orient(_recording(_lab(_body_motion(), Y_UP)), PlaneOptions(up="+y"))
    assert frame.up_source == "given"
    np.testing.assert_array_equal(frame.up, EY)
    np.testing.assert_allclose(frame.forward, EX, atol=1e-9)


def test_the_file_states_up_and_the_data_agree():
    frame = _orient(_recording(_lab(_body_motion(), Y_UP), up_axis="+y"))
    assert frame.up_source == "data" and "up_note" not in frame.orientation


def _capture_warnings(caplog, monkeypatch):
    """Warnings of study.plane in caplog, whatever an earlier CLI run did to the package logger."""
    monkeypatch.setattr(logging.getLogger("spinedesign"), "propagate", True)
    return caplog.at_level(logging.WARNING, logger="spinedesign.study.plane")


def test_the_data_overrule_the_files_up(caplog, monkeypatch):
    with _capture_warnings(caplog, monkeypatch):
        frame = _orient(_recording(_lab(_body_motion(), np.eye(3)), up_axis="+y"))
    assert frame.up_source == "data, not file"
    np.testing.assert_array_equal(frame.up, EZ)
    note = frame.orientation["up_note"]
    assert note.startswith("the file says up is +y, but the data (") and note.endswith("say +z; using +z")
    assert "the file says up is +y" in caplog.text


def _leaning(n: int = 200) -> np.ndarray:
    """A spine leaning 45 degrees between +x and +z: the data cannot tell up."""
    body = _body_motion(n, bow_rad=0.05, both_ways=True)
    return _lab(body, np.array([[np.cos(np.pi / 4), 0, np.sin(np.pi / 4)], [0, 1, 0],
                                [-np.sin(np.pi / 4), 0, np.cos(np.pi / 4)]]))


def test_when_the_data_cannot_tell_up_the_files_axis_is_used():
    a = trial_axes(_recording(_leaning(), up_axis="+z"), PlaneOptions())
    assert a.up_source == "file"
    np.testing.assert_array_equal(a.up, EZ)


def test_when_nothing_tells_up_the_error_asks_for_it():
    with pytest.raises(ProblemError) as excinfo:
        trial_axes(_recording(_leaning()), PlaneOptions())
    msg = str(excinfo.value)
    assert "\n" not in msg
    assert msg.startswith("bow: cannot tell which lab axis is up (spine top above bottom")
    assert msg.endswith("set plane.up, e.g. +z")


def test_given_forward_sets_the_sign(caplog, monkeypatch):
    rec = _recording(_lab(_body_motion(), np.eye(3)))
    frame = _orient(rec, PlaneOptions(forward="+x"))
    assert frame.forward_source == "given"
    np.testing.assert_allclose(frame.forward, EX, atol=1e-9)
    with _capture_warnings(caplog, monkeypatch):
        frame = _orient(rec, PlaneOptions(forward="-x"))
    assert frame.forward_source == "given"
    np.testing.assert_allclose(frame.forward, -EX, atol=1e-9)
    np.testing.assert_allclose(frame.normal, EY, atol=1e-9)
    np.testing.assert_allclose(frame.project(rec.spine[0, 3]), [0.02, 0.55], atol=1e-9)
    assert "the given forward -x is against the data's cues (spine shape says the other way)" in caplog.text


def test_given_forward_across_the_plane_is_refused():
    rec = _recording(_lab(_body_motion(), np.eye(3)))
    for forward in ("+y", "-z"):
        with pytest.raises(ProblemError) as excinfo:
            _orient(rec, PlaneOptions(forward=forward))
        assert str(excinfo.value) in (f"forward={forward}: that axis is nearly perpendicular to the sagittal plane "
                                      f"found in the data (forward is about {about})" for about in ("+x or -x",
                                                                                                  "-x or +x"))


def _straight_sway() -> Recording:
    """A straight spine swaying forward and backward alike: no cue tells forward."""
    straight = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.15], [0.0, 0.0, 0.35], [0.0, 0.0, 0.55]])
    return _recording(_lab(_body_motion(body=straight, bow_rad=0.3, both_ways=True), np.eye(3)))


def test_undecided_forward_stops_and_asks_for_it():
    with pytest.raises(ProblemError) as excinfo:
        _orient(_straight_sway())
    msg = str(excinfo.value)
    assert "\n" not in msg
    assert msg.startswith("bow: cannot tell which way the person faces: no cue is decisive")
    assert msg.endswith(("set plane.forward to the lab axis the person faces (about +x or -x)",
                         "set plane.forward to the lab axis the person faces (about -x or +x)"))


def test_undecided_forward_is_reported_when_not_stopping():
    frame = _orient(_straight_sway(), PlaneOptions(stop_if_undecided=False))
    assert frame.forward_source == "undecided"
    assert frame.orientation["problem"].startswith("no cue is decisive")
    assert abs(frame.forward @ EX) == pytest.approx(1.0, abs=1e-9)
    # A given forward decides where the data cannot.
    frame = _orient(_straight_sway(), PlaneOptions(forward="-x"))
    np.testing.assert_allclose(frame.forward, -EX, atol=1e-9)


def _standing_with_pelvis(facing_deg: float, n: int = 300, seed: int = 0) -> Recording:
    """Standing still (a straight spine with 2 mm noise: no clear spread) with
    pelvis markers: front (ASIS) 15 cm ahead of back (PSIS)."""
    rng = np.random.default_rng(seed)
    straight = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.15], [0.0, 0.0, 0.35], [0.0, 0.0, 0.55]])
    pelvis = np.array([[0.07, 0.12, 0.05], [0.07, -0.12, 0.05], [-0.08, 0.05, 0.1], [-0.08, -0.05, 0.1]])
    body = np.concatenate([straight, pelvis])[None] + rng.normal(0, 0.002, (n, 8, 3))
    pos = _lab(body, _yaw(facing_deg))
    return _recording(pos[:, :4], name="stand", labels=NAMES + ("LASI", "RASI", "LPSI", "RPSI"), positions=pos)


def test_without_a_clear_spread_the_anatomy_sets_the_axis():
    frame = _orient(_standing_with_pelvis(90.0))
    assert frame.axis_source == "anatomy"
    assert frame.forward_source == "pelvis"
    assert frame.orientation["spread_ratio"] < 2
    assert frame.forward @ EY > 0.99


def test_anatomy_overrules_a_spread_far_from_it():
    """The spine bows along lab x, but the pelvis faces lab +y: the axis is the anatomy's."""
    rec = _standing_with_pelvis(90.0)
    bow = _lab(_body_motion(n=300), np.eye(3), base=_yaw(90.0) @ BASE)  # SACR where the pelvis is
    pos = rec.trial.positions.copy()
    pos[:, :4] = bow
    rec = _recording(bow, name="stand", labels=rec.trial.labels, positions=pos)
    a = trial_axes(rec, PlaneOptions())
    assert a.axis_source == "anatomy"
    assert a.notes["spread_vs_anatomy_deg"] == pytest.approx(90.0, abs=2.0)
    assert abs(a.axis @ EY) > 0.99


def test_known_axes_are_reused():
    rec = _recording(_lab(_body_motion(), np.eye(3)))
    known = {0: trial_axes(rec, PlaneOptions(up="+z"))}
    assert _orient(rec, known=known).up_source == "given"
    assert _orient(rec).up_source == "data"


def test_one_person_facing_two_ways_gets_each_planes_forward():
    body = _body_motion()
    recs = [_recording(_lab(body, np.eye(3)), name="a"), _recording(_lab(body, _yaw(90.0)), name="b")]
    frames = orient_frames({"A": [0], "B": [1]}, [["A", "B"]], recs, PlaneOptions())
    np.testing.assert_allclose(frames["A"].forward, EX, atol=1e-9)
    np.testing.assert_allclose(frames["B"].forward, EY, atol=1e-9)
    assert frames["A"].forward_source == frames["B"].forward_source == "spine shape"
    assert "b: rest shape (as is" in frames["A"].orientation["alignment"] \
        or "b: rest shape (mirrored" in frames["A"].orientation["alignment"]


def test_two_trials_in_one_plane_share_its_origin():
    body = _body_motion()
    recs = [_recording(_lab(body, np.eye(3)), name="a"),
            _recording(_lab(body, np.eye(3), base=BASE + [0.1, 0.0, 0.0]), name="b")]
    frames = orient_frames({"P": [0, 1]}, [["P"]], recs, PlaneOptions())
    np.testing.assert_allclose(frames["P"].forward, EX, atol=1e-9)
    np.testing.assert_allclose(frames["P"].origin, BASE + [0.05, 0.0, 0.0], atol=1e-9)


# --- planarity ---------------------------------------------------------------------------------------


def _hand_spines(n: int = 6) -> np.ndarray:
    """(n, 3, 3) lab points for the frame facing +x with z up (normal -y): the
    whole body drifts sideways 1 cm per frame; point 1 sits 2 cm to the left
    of the base and steps 10 cm forward and back; point 2 wobbles 3 mm to
    either side, alternately."""
    sp = np.zeros((n, 3, 3))
    sp[:, 1] = [0.0, 0.02, 0.2]
    sp[1::2, 1, 0] = 0.1
    sp[:, 2] = [-0.02, 0.0, 0.5]
    sp[0::2, 2, 1] += 0.003
    sp[1::2, 2, 1] -= 0.003
    sp[..., 1] += 0.01 * np.arange(n)[:, None]
    return sp


def test_planarity_of_known_offsets():
    p = planarity([_frame()], [_hand_spines()], ("base", "mid", "top"), 15.0)
    assert isinstance(p, Planarity)
    assert p.names == ("base", "mid", "top")
    # Whole-body drift and a marker off the midline are not out of plane; the wobble is.
    np.testing.assert_allclose(p.out_of_plane_rms_m, [0.0, 0.0, 0.003], atol=1e-12)
    np.testing.assert_allclose(p.in_plane_range_m, [0.0, 0.05, 0.0], atol=1e-12)
    assert p.threshold_m == pytest.approx(0.015)
    assert p.planar
    assert not planarity([_frame()], [_hand_spines()], ("base", "mid", "top"), 2.9).planar
    assert p.rows() == [{"marker": "base", "out_of_plane_rms_mm": 0.0, "in_plane_range_mm": 0.0},
                        {"marker": "mid", "out_of_plane_rms_mm": 0.0, "in_plane_range_mm": 50.0},
                        {"marker": "top", "out_of_plane_rms_mm": 3.0, "in_plane_range_mm": 0.0}]


def test_planarity_skips_missing_samples():
    sp = _hand_spines()
    sp[0, 2] = np.nan  # one + and one - wobble missing: the rest still average to 0
    sp[3, 2] = np.nan
    sp[4, 0] = np.nan  # a missing base: that whole frame does not count
    sp[5, 0] = np.nan
    p = planarity([_frame()], [sp], ("base", "mid", "top"), 15.0)
    np.testing.assert_allclose(p.out_of_plane_rms_m, [0.0, 0.0, 0.003], atol=1e-12)


def test_planarity_takes_each_markers_mean_offset_per_frame():
    """Two trials whose top point sits 3 mm either side: about their pooled
    mean when they share one frame, about each trial's own mean when each
    has its own (equal) frame."""
    a, b = np.zeros((4, 2, 3)), np.zeros((4, 2, 3))
    a[:, 1], b[:, 1] = [0.0, 0.003, 0.5], [0.0, -0.003, 0.5]
    shared = _frame()
    p = planarity([shared, shared], [a, b], ("base", "top"), 15.0)
    np.testing.assert_allclose(p.out_of_plane_rms_m, [0.0, 0.003], atol=1e-12)
    p = planarity([_frame(), _frame()], [a, b], ("base", "top"), 15.0)
    np.testing.assert_allclose(p.out_of_plane_rms_m, [0.0, 0.0], atol=1e-12)


def test_planarity_of_a_marker_moved_out_of_an_estimated_plane():
    """The bow, with T10 moved 5 mm to either side of the plane in alternate
    frames: the plane is still found and T10's out-of-plane RMS is 5 mm."""
    body = _body_motion()
    body[0::2, 2, 1] += 0.005
    body[1::2, 2, 1] -= 0.005
    spine = _lab(body, _yaw(90.0))
    frame = _orient(_recording(spine))
    np.testing.assert_allclose(frame.forward, EY, atol=1e-4)
    p = planarity([frame], [spine], NAMES, 4.0)
    np.testing.assert_allclose(p.out_of_plane_rms_m, [0.0, 0.0, 0.005, 0.0], atol=1e-5)
    assert not p.planar
    assert p.rows()[2]["out_of_plane_rms_mm"] == pytest.approx(5.0, abs=0.01)
    # The top point's in-plane excursion about its mean: largest at the full bow.
    top = body[:, 3][:, [0, 2]]
    want = np.max(np.linalg.norm(top - top.mean(axis=0), axis=1))
    assert p.in_plane_range_m[3] == pytest.approx(want, abs=1e-6)
    assert p.in_plane_range_m[0] == pytest.approx(0.0, abs=1e-12)
