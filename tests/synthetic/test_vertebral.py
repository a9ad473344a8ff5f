"""Plausibility of the synthetic vertebral-column study."""

from __future__ import annotations

import numpy as np
import pytest

from spinedesign.synthetic import vertebral as V
from spinedesign.recordings.trial import Trial


@pytest.fixture(scope="module")
def study():
    return V.default_study(seed=0)


@pytest.fixture(scope="module")
def trials(study):
    return {(s, m): tr for s, m, tr in study}


def _rest_mean(tr: Trial, clean: bool = True) -> np.ndarray:
    p = tr.meta["true_positions"] if clean else tr.positions
    return p[: tr.meta["rest_frames"]].mean(axis=0)


def _smooth(x: np.ndarray, w: int = 12) -> np.ndarray:
    k = np.ones(w) / w
    return np.apply_along_axis(lambda c: np.convolve(c, k, mode="valid"), 0, x)


# --- structure -------------------------------------------------------------


def test_study_structure(study):
    assert len(study) == 8
    assert {(s, m) for s, m, _ in study} == {(s, m) for s in V.SUBJECTS for m in V.MOTIONS}
    assert V.MOTIONS == ("bow", "back_stretch", "arm_raise", "typing")
    assert len(V.MARKERS) == 9 and V.MARKERS[0] == "SACR" and V.MARKERS[-1] == "C7"
    assert len(V.SUBJECTS) == 2
    for s, m, tr in study:
        assert isinstance(tr, Trial)
        assert tr.name == f"{s}_{m}"
        assert tr.labels == V.MARKERS
        assert tr.positions.ndim == 3 and tr.positions.shape[1:] == (9, 3)
        assert tr.rate_hz == 120.0
        assert tr.file_units == "m" and tr.up_axis == "+z"
        assert 5.0 <= tr.n_frames / tr.rate_hz <= 8.0
        assert np.all(np.isfinite(tr.positions))
        assert tr.meta["rest_frames"] >= 120
        assert tr.meta["joint_flexion_deg"].shape == (tr.n_frames, 18)
        assert tr.meta["joint_centres"].shape == (tr.n_frames, 18, 3)
        assert tr.meta["true_positions"].shape == tr.positions.shape


def test_deterministic_for_seed():
    a = V.default_study(seed=3)
    b = V.default_study(seed=3)
    c = V.default_study(seed=4)
    for (_, _, ta), (_, _, tb), (_, _, tc) in zip(a, b, c):
        np.testing.assert_array_equal(ta.positions, tb.positions)
        assert ta.positions.shape != tc.positions.shape or not np.array_equal(ta.positions, tc.positions)


def test_rate_parameter():
    tr = V.generate_trial("S1", "bow", seed=0, rate_hz=60.0)
    assert tr.rate_hz == 60.0
    assert 5.0 <= tr.n_frames / 60.0 <= 8.0


def test_unknown_names_rejected():
    with pytest.raises(ValueError):
        V.generate_trial("S9", "bow")
    with pytest.raises(ValueError):
        V.generate_trial("S1", "dance")


# --- geometry --------------------------------------------------------------


@pytest.mark.parametrize("subject", list(V.SUBJECTS))
def test_column_geometry(subject):
    g = V.column_geometry(subject)
    assert len(V.VERTEBRAE) == 19 and len(V.JOINTS) == 18
    assert V.JOINTS[0] == "L5-S1" and V.JOINTS[-1] == "C7-T1"
    assert 0.44 <= g.length <= 0.52
    lumbar = g.centre_spacing[:5] * 1000
    thoracic = g.centre_spacing[6:17] * 1000
    assert np.all((lumbar > 32) & (lumbar < 42))
    assert np.all((thoracic > 17) & (thoracic < 32))
    # Seated neutral: reduced lordosis, kyphosis ~ 40 degrees.
    lordosis = -np.degrees(g.neutral[:5].sum())
    kyphosis = np.degrees(g.neutral[6:17].sum())
    assert 20 <= lordosis <= 40
    assert 30 <= kyphosis <= 45
    rom = np.degrees(g.rom_flexion + g.rom_extension)
    assert 14 <= rom[0] <= 22  # L5-S1
    assert np.all(rom[12:17] < 5)  # upper thoracic


def test_posture_neutral_is_upright():
    g = V.column_geometry("S1")
    centres, markers = V.column_posture(np.zeros(18), g)
    assert centres.shape == (1, 19, 2) and markers.shape == (1, 9, 2)
    # C7 is above the sacrum, not far in front of or behind it.
    assert abs(centres[0, -1, 0] - centres[0, 0, 0]) < 0.08
    assert centres[0, -1, 1] - centres[0, 0, 1] > 0.4
    # Markers are behind the vertebral bodies.
    assert np.all(markers[0, :, 0] < centres[0, g.marker_vertebra, 0] - 0.04)


def test_level_angles_within_range():
    for subject in V.SUBJECTS:
        g = V.column_geometry(subject)
        t = np.arange(0, 7, 1 / 120)
        for motion in V.MOTIONS:
            k = V.level_angles(motion, t, subject)
            assert np.all(k.flexion <= g.rom_flexion + 1e-12)
            assert np.all(-k.flexion <= g.rom_extension + 1e-12)
            assert np.all(k.flexion[: k.rest_frames] == 0)
        # An everyday bow: lumbar and lower thoracic flexion well inside the range.
        bow = V.level_angles("bow", t, subject).flexion.max(axis=0) / g.rom_flexion
        assert np.all(bow[:9] > 0.2) and np.all(bow[:9] < 0.6)


# --- plausibility of the trials -------------------------------------------


def test_sacr_c7_distance_at_rest(study):
    for _, _, tr in study:
        rest = _rest_mean(tr, clean=False)
        d = np.linalg.norm(rest[-1] - rest[0])
        assert 0.40 <= d <= 0.60, tr.name


def test_consecutive_marker_spacing_at_rest(study):
    for _, _, tr in study:
        rest = _rest_mean(tr, clean=False)
        gaps = np.linalg.norm(np.diff(rest, axis=0), axis=1)
        assert np.all((gaps > 0.035) & (gaps < 0.080)), (tr.name, gaps)


def test_bow_moves_c7_forward(trials):
    for s in V.SUBJECTS:
        tr = trials[(s, "bow")]
        fwd = tr.meta["forward_axis"]
        x = (tr.marker("C7") - _rest_mean(tr, clean=False)[-1]) @ fwd
        assert 0.12 < x.max() < 0.25  # a polite seated bow, not a full flexion
        assert x.min() > -0.01


def test_back_stretch_moves_c7_backward(trials):
    for s in V.SUBJECTS:
        tr = trials[(s, "back_stretch")]
        fwd = tr.meta["forward_axis"]
        x = (tr.marker("C7") - _rest_mean(tr, clean=False)[-1]) @ fwd
        assert -0.06 < x.min() < -0.01  # extension is small (prototype: -3 deg per joint)
        assert x.max() < 0.01


def test_typing_and_arm_raise_are_small(trials):
    for s in V.SUBJECTS:
        fwd = trials[(s, "bow")].meta["forward_axis"]
        reach = {}
        for m in V.MOTIONS:
            tr = trials[(s, m)]
            reach[m] = np.abs((tr.meta["true_positions"][:, -1] - _rest_mean(tr)[-1]) @ fwd).max()
        assert 0.01 < reach["typing"] < 0.5 * reach["bow"]
        assert 0.01 < reach["arm_raise"] < 0.5 * reach["bow"]
        assert 0.025 < reach["typing"] < 0.065
        assert 0.008 < reach["arm_raise"] < 0.035


def test_c7_inclination_of_everyday_motions(trials):
    """The C7 vertebra's inclination change (spinal flexion + pelvic tilt)."""
    for s in V.SUBJECTS:
        total = {m: trials[(s, m)].meta["joint_flexion_deg"].sum(axis=1) + trials[(s, m)].meta["pelvic_tilt_deg"]
                 for m in V.MOTIONS}
        assert 25 <= total["bow"].max() <= 35 and total["bow"].min() > -0.5
        assert -12 <= total["back_stretch"].min() <= -3 and total["back_stretch"].max() < 0.5


# Motion segments between the sites of a 4-joint chain at SACR, L2, T10, T6
# (the pelvic tilt goes with the first): L5-S1..L2-L3, L1-L2..T10-T11,
# T9-T10..T6-T7, T5-T6..C7-T1.
_CHAIN_GROUPS = (slice(0, 4), slice(4, 8), slice(8, 12), slice(12, 18))


def test_motions_fit_the_prototype_range(study):
    """Paper Sec. IV: 4 joints, each -3..17 deg relative to the lower link,
    suffice for these everyday motions; here summed over the segments a joint
    of such a chain stands for."""
    for _, _, tr in study:
        f = tr.meta["joint_flexion_deg"]
        groups = np.stack([f[:, g].sum(axis=1) for g in _CHAIN_GROUPS], axis=1)
        groups[:, 0] += tr.meta["pelvic_tilt_deg"]
        assert groups.min() >= -3.0 and groups.max() <= 17.0, (tr.name, groups.min(), groups.max())


def test_pelvis_nearly_fixed(trials):
    for (s, m), tr in trials.items():
        p = tr.meta["true_positions"][:, 0]
        assert np.linalg.norm(p - p[0], axis=1).max() < 0.025, tr.name
        tilt = tr.meta["pelvic_tilt_deg"]
        assert np.abs(tilt).max() < 8
    assert trials[("S1", "bow")].meta["pelvic_tilt_deg"].max() > 1  # tilts forward in a bow


def test_out_of_plane_small(study):
    rms = {}
    for s, m, tr in study:
        left = tr.meta["lateral_axis"]
        o = tr.meta["plane_origin"]
        assert abs(np.linalg.norm(left) - 1) < 1e-12 and abs(left[2]) < 1e-12
        assert abs(left @ tr.meta["forward_axis"]) < 1e-12
        off = (tr.positions - o) @ left
        rms[(s, m)] = np.sqrt(np.mean(off**2))
        assert rms[(s, m)] < 0.010, tr.name
    for s in V.SUBJECTS:
        assert rms[(s, "arm_raise")] > rms[(s, "bow")]


def test_sagittal_plane_is_not_axis_aligned(study):
    for _, _, tr in study:
        fwd = tr.meta["forward_axis"]
        assert abs(fwd[2]) < 1e-12
        assert np.abs(fwd[:2]).min() > 0.2  # yawed, not along X or Y


def test_first_second_is_rest(study):
    for _, _, tr in study:
        n = int(tr.rate_hz)
        clean = tr.meta["true_positions"][:n]
        assert np.linalg.norm(clean - clean[0], axis=2).max() < 0.002, tr.name
        smooth = _smooth(tr.positions[:n].reshape(n, -1)).reshape(-1, 9, 3)
        assert np.linalg.norm(smooth - smooth.mean(axis=0), axis=2).max() < 0.002, tr.name


def test_returns_to_rest(study):
    for _, _, tr in study:
        clean = tr.meta["true_positions"]
        assert np.linalg.norm(clean[-1] - clean[0], axis=1).max() < 0.003, tr.name


def test_noise_level(study):
    res = np.concatenate([(tr.positions - tr.meta["true_positions"]).ravel() for _, _, tr in study])
    assert 0.00045 < res.std() < 0.00055
    quiet = V.generate_trial("S2", "typing", seed=0, noise_mm=0.0)
    np.testing.assert_array_equal(quiet.positions, quiet.meta["true_positions"])


def test_subjects_differ(trials):
    a = _rest_mean(trials[("S1", "bow")])
    b = _rest_mean(trials[("S2", "bow")])
    assert np.linalg.norm(a[-1] - a[0]) > np.linalg.norm(b[-1] - b[0]) + 0.01  # S2 shorter
    fa = trials[("S1", "bow")].meta["joint_flexion_deg"].max(axis=0)
    fb = trials[("S2", "bow")].meta["joint_flexion_deg"].max(axis=0)
    assert not np.allclose(fa / fa.sum(), fb / fb.sum(), atol=0.005)
