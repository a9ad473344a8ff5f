"""Joint speeds for sizing and the spec sheet: low-pass filtered fitted
angles (4th-order Butterworth, zero lag), differentiated trial by trial."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from pydantic import ValidationError

from spinedesign.cli import main
from spinedesign.errors import ProblemError
from spinedesign.robot.sizing import joint_table, size_robot, trial_speeds
from spinedesign.recordings.readers import write_trc
from spinedesign.study.problem import HardwareSpec, problem_from_dict
from spinedesign.robot.description import (MIN_SPEED_FRAMES, TrialMotion, design_from_dict, joint_speed,
                                           load_design)
from spinedesign.outputs.sheet import build_spec
from spinedesign.synthetic.planted import planted_chain

RATE = 120.0
#: 1 mm of marker noise across a 100 mm lever, degrees.
NOISE_DEG = float(np.rad2deg(np.arctan(0.001 / 0.1)))


def _sines(duration_s: float = 10.0) -> np.ndarray:
    """A smooth trunk-like angle trajectory (0.2, 0.5 and 1 Hz), rad: true peak speed ~46 deg/s."""
    t = np.arange(int(duration_s * RATE)) / RATE
    deg = 10 * np.sin(2 * np.pi * 0.2 * t) + 6 * np.sin(2 * np.pi * 0.5 * t + 1) + 2.5 * np.sin(2 * np.pi * t + 2)
    return np.deg2rad(deg)


def _peak_deg_s(v: np.ndarray) -> np.ndarray:
    return np.rad2deg(np.abs(v).max(axis=0))


# --------------------------------------------------------------------------- #
# The estimator on a planted trajectory
# --------------------------------------------------------------------------- #
def test_filtered_peak_speed_matches_a_planted_trajectory():
    q = _sines()
    truth = float(_peak_deg_s(np.gradient(q, 1 / RATE)))
    assert 40 < truth < 50
    filtered, raw = [], []
    for seed in range(20):
        noisy = q + np.deg2rad(NOISE_DEG) * np.random.default_rng(seed).standard_normal(len(q))
        filtered.append(float(_peak_deg_s(joint_speed(noisy, RATE, 6.0))))
        raw.append(float(_peak_deg_s(np.gradient(noisy, 1 / RATE))))
    filtered, raw = np.array(filtered), np.array(raw)
    # A peak of signal + residual noise (~3.5 deg/s RMS) reads a little high: the typical error is
    # within 10 %, every draw within 25 %; unfiltered differences are several times too high.
    assert abs(np.median(filtered) / truth - 1) < 0.10, (truth, filtered)
    assert np.all(np.abs(filtered / truth - 1) < 0.25), (truth, filtered)
    assert np.all(raw > 3 * truth), (truth, raw)


def test_each_joint_is_filtered_on_its_own_and_the_filter_has_no_lag():
    q = np.c_[_sines(), 0.5 * _sines()[::-1], np.zeros(len(_sines()))]
    v = joint_speed(q, RATE, 6.0)
    true = np.gradient(q, 1 / RATE, axis=0)
    assert v.shape == q.shape
    # Noise-free: the filter leaves 0.2-1 Hz motion alone and shifts nothing in time. Within one
    # cut-off period of a trial's ends the padding (a line through the first/last 20 frames) trades
    # a few deg/s of bias where the motion accelerates hard for a far smaller noise.
    period = int(RATE / 6.0)
    assert np.abs(v - true)[period:-period].max() < np.deg2rad(0.5)
    assert np.abs(v - true).max() < np.deg2rad(10.0)
    assert np.all(v[:, 2] == 0)
    assert np.allclose(joint_speed(q[:, 0], RATE, 6.0), v[:, 0])


@pytest.mark.parametrize("n", range(0, MIN_SPEED_FRAMES))
def test_a_trial_too_short_to_estimate_has_zero_speed(n):
    v = joint_speed(np.ones((n, 2)) * np.arange(n)[:, None], RATE, 6.0)
    assert v.shape == (n, 2) and np.all(v == 0)


@pytest.mark.parametrize("n", [MIN_SPEED_FRAMES, 5, 7, 12, 20, 40, 61, 62, 300])
def test_short_trials_are_filtered_without_crashing(n):
    """Shorter than the pad (60 frames at 6 Hz, 120 Hz): the pad shrinks to the trial; a ramp
    keeps its speed (the end reflections keep the slope)."""
    slope = np.deg2rad(20.0)
    q = np.c_[np.arange(n) / RATE * slope, np.full(n, 0.1)]
    v = joint_speed(q, RATE, 6.0)
    assert v.shape == q.shape and np.isfinite(v).all()
    assert np.allclose(v[:, 0], slope, rtol=2e-3)
    assert np.allclose(v[:, 1], 0, atol=1e-9)


def test_a_cut_off_at_or_above_nyquist_leaves_the_trial_unfiltered():
    noisy = _sines(2.0) + np.deg2rad(NOISE_DEG) * np.random.default_rng(1).standard_normal(240)
    raw = np.gradient(noisy, 1 / RATE)
    assert np.array_equal(joint_speed(noisy, RATE, RATE / 2), raw)
    assert np.array_equal(joint_speed(noisy, RATE, 1000.0), raw)
    near = joint_speed(noisy, RATE, 0.45 * RATE)  # below Nyquist: filtered, barely
    assert np.isfinite(near).all() and not np.array_equal(near, raw)


def test_speed_cutoff_must_be_positive():
    assert HardwareSpec().speed_cutoff_hz == 6.0
    with pytest.raises(ValidationError):
        HardwareSpec(speed_cutoff_hz=0)
    raw = {"markers": ["A", "B"], "trials": [{"file": "x.trc"}], "hardware": {"speed_cutoff_hz": -1}}
    with pytest.raises(ProblemError, match=r"hardware\.speed_cutoff_hz"):
        problem_from_dict(raw)


# --------------------------------------------------------------------------- #
# End to end: a planted study through optimize, sizing and the spec sheet
# --------------------------------------------------------------------------- #
@pytest.fixture(scope="module")
def planted_design(tmp_path_factory):
    """The planted 3-joint chain (sites M0, M3, M6; 1 mm noise; four 2 s motions at 120 Hz)
    designed at its own joints, and the true peak speed of each joint."""
    folder = tmp_path_factory.mktemp("speeds")
    pl = planted_chain(9, (0, 3, 6), noise_m=0.001, duration_s=2.0, seed=0)
    files = []
    for trial in pl.trials():
        path = folder / f"{trial.name}.trc"
        write_trc(path, trial)
        files.append(str(path))
    out = folder / "design"
    markers = ",".join(f"M{i}" for i in range(9))
    assert main(["optimize", *files, "--markers", markers, "--joints", "M0+M3+M6", "--plane-per", "study",
                 "--out", str(out)]) == 0
    truth = np.max([_peak_deg_s(np.gradient(pl.q[pl.trial_of_frame == k], 1 / pl.rate_hz, axis=0))
                    for k in range(len(pl.motions))], axis=0)
    return out, truth, pl


@pytest.mark.slow
def test_planted_peak_speeds_in_the_sizing_and_spec_are_the_true_ones(planted_design):
    out, truth, _ = planted_design
    robot = load_design(out / "design.json")
    assert robot.joint_names == ("M0", "M3", "M6")
    sizing = size_robot(robot)
    table = joint_table(robot, sizing)
    peak = table["peak_speed_deg_s"].to_numpy(float)
    raw = np.max([_peak_deg_s(np.gradient(m.q, 1 / m.rate_hz, axis=0)) for m in robot.motions], axis=0)
    # True peaks ~34, 24 and 18 deg/s. The fastest joint's is within 10 %; the residual noise adds a
    # few deg/s, most on the top joint (its fitted angle has ~0.9 deg of noise, ~6 deg/s RMS after
    # the filter). Unfiltered differences read 3-14 times too high.
    assert abs(peak[0] / truth[0] - 1) < 0.10, (peak, truth)
    assert np.all(np.abs(peak - truth) < 10.0), (peak, truth)
    assert np.all(raw > 3 * truth), (raw, truth)
    for s, p in zip(sizing.joints, peak):
        # The piston speed is the lever's: r qdot / cos^2 q, at these speeds.
        r_mm = float(s.lever.lever_arm_mm)
        assert s.piston_speed_needed_mm_s >= r_mm * np.deg2rad(p) * 0.99
        assert s.piston_speed_needed_mm_s <= r_mm * np.deg2rad(p) / np.cos(np.deg2rad(20.0)) ** 2
    md = (out / "spec.md").read_text()
    assert ("Joint speeds: fitted angles of each trial low-pass filtered (4th-order Butterworth, forward and "
            "backward for zero lag, 6 Hz cut-off), then central differences.") in md
    assert "| speed_cutoff_hz" in md
    shown = [ln for ln in md.splitlines() if ln.startswith("| peak_speed_deg_s")][0]
    assert [float(x) for x in shown.strip("|").split("|")[1:]] == pytest.approx(peak, abs=0.05)
    assert "Joint speeds:" in (out / "spec.html").read_text()


@pytest.mark.slow
def test_trials_are_filtered_separately(planted_design):
    """A step between two trials is not a motion: no speed spike at the boundary."""
    out, _, _ = planted_design
    robot = load_design(out / "design.json")
    n = robot.n_joints
    still = TrialMotion("a", "S1", None, RATE, np.zeros((240, n)))
    moved = TrialMotion("b", "S1", None, RATE, np.full((240, n), np.deg2rad(10.0)))
    stepped = dataclasses.replace(robot, motions=(still, moved))
    assert np.abs(trial_speeds(stepped)).max() < 1e-9
    sizing = size_robot(stepped)
    assert all(s.peak_speed_rad_s < 1e-9 for s in sizing.joints)
    # Filtering across the boundary would have made one:
    across = joint_speed(np.concatenate([still.q, moved.q]), RATE, 6.0)
    assert np.rad2deg(np.abs(across).max()) > 30


@pytest.mark.slow
def test_the_cut_off_setting_round_trips_and_drives_the_sizing(planted_design, tmp_path):
    out, _, _ = planted_design
    raw = json.loads((out / "design.json").read_text())
    assert raw["format_version"] == 2
    assert raw["hardware"]["speed_cutoff_hz"] == 6.0
    robot = load_design(out / "design.json")
    assert robot.hardware.speed_cutoff_hz == 6.0
    assert np.array_equal(trial_speeds(robot), np.concatenate([joint_speed(m.q, m.rate_hz, 6.0)
                                                               for m in robot.motions]))
    at_6 = size_robot(robot)

    raw["hardware"]["speed_cutoff_hz"] = 3.0
    (tmp_path / "three.json").write_text(json.dumps(raw))
    three = load_design(tmp_path / "three.json")
    assert three.hardware.speed_cutoff_hz == 3.0
    sized = size_robot(three)
    assert all(a.peak_speed_rad_s <= b.peak_speed_rad_s + 1e-9 for a, b in zip(sized.joints, at_6.joints))
    assert "3 Hz cut-off" in build_spec(three, sized).markdown
    assert np.array_equal(trial_speeds(three), np.concatenate([joint_speed(m.q, m.rate_hz, 3.0)
                                                               for m in three.motions]))

    # At or above Nyquist: the raw central differences, stated on the sheet.
    raw["hardware"]["speed_cutoff_hz"] = 60.0
    (tmp_path / "raw.json").write_text(json.dumps(raw))
    unfiltered = load_design(tmp_path / "raw.json")
    sized = size_robot(unfiltered)
    rawpeak = np.max([np.abs(np.gradient(m.q, 1 / m.rate_hz, axis=0)).max(axis=0) for m in robot.motions], axis=0)
    assert [s.peak_speed_rad_s for s in sized.joints] == pytest.approx(rawpeak)
    assert "Not filtered, the cut-off being at or above their Nyquist frequency" in build_spec(unfiltered, sized).markdown

    # A design.json from before the setting existed loads with the default.
    del raw["hardware"]["speed_cutoff_hz"]
    (tmp_path / "old.json").write_text(json.dumps(raw))
    old = load_design(tmp_path / "old.json")
    assert old.hardware.speed_cutoff_hz == 6.0
    assert [s.peak_speed_rad_s for s in size_robot(old).joints] == pytest.approx(
        [s.peak_speed_rad_s for s in at_6.joints])

    # An explicit hardware override is what sizing uses.
    hw = robot.hardware.model_copy(update={"speed_cutoff_hz": 3.0})
    assert [s.peak_speed_rad_s for s in size_robot(robot, hw=hw).joints] == pytest.approx(
        [s.peak_speed_rad_s for s in size_robot(three).joints])


@pytest.mark.slow
def test_the_sheet_states_the_exceptions_to_the_rule(planted_design):
    out, _, _ = planted_design
    raw = json.loads((out / "design.json").read_text())
    raw["problem"]["constraints"]["max_speed_deg_s"] = 60.0
    robot = design_from_dict(raw)
    n = robot.n_joints
    tiny = TrialMotion("tiny", "S1", None, RATE, np.zeros((MIN_SPEED_FRAMES - 1, n)))
    robot = dataclasses.replace(robot, motions=robot.motions + (tiny,))
    md = build_spec(robot, size_robot(robot)).markdown
    assert f"Speeds taken as 0, fewer than {MIN_SPEED_FRAMES} frames: tiny." in md
    assert "max_speed_deg_s constraint bounds the unfiltered frame-to-frame differences" in md
