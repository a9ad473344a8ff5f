"""Glitches (spikes, ghosts, short mislabellings) are found exactly, dropped as
gaps with one warning per trial, and never found in real motion."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
from _cli import run
from _paths import SHARED
from hypothesis import given, settings, strategies as st

from spinedesign.api import default_problem_path
from spinedesign.errors import SpineDesignError
from spinedesign.recordings.readers import read_trial
from spinedesign.recordings.trial import Trial
from spinedesign.study.glitches import FLOOR_M, drop_glitches, find_glitches, glitch_offsets
from spinedesign.study.problem import read_problem
from spinedesign.study.study import load_study

DATA = default_problem_path().parent
BOW = DATA / "S1_bow.trc"
RECORDINGS = (".c3d", ".trc", ".bvh", ".csv", ".json", ".txt")
SHARED_FILES = sorted(p for p in SHARED.rglob("*") if p.suffix.lower() in RECORDINGS
                      and p.name not in {"SOURCE.txt", "README.txt", "LICENSE.txt"}) if SHARED.exists() else []
#: The one real glitch in the shared recordings: in the tennis serve, LWRA
#: takes LWRB's position for one frame (a label swap, 93 mm off its path).
KNOWN = {"ktk_kinematics_tennis_serve.c3d": {("Derrick:LWRA", 400)}}  # 0-based: the warning says frame 401


@pytest.fixture(scope="module")
def bow() -> Trial:
    return read_trial(BOW)


def planted(trial: Trial, spikes: dict[tuple[str, int], tuple[float, float, float]]) -> np.ndarray:
    """The trial's positions with each (label, frame) moved by an offset, m."""
    p = trial.positions.copy()
    for (label, frame), offset in spikes.items():
        p[frame, trial.labels.index(label)] += offset
    return p


def found(trial: Trial, positions: np.ndarray) -> set[tuple[str, int]]:
    frames, markers = np.nonzero(find_glitches(positions, trial.rate_hz))
    return {(trial.labels[m], int(f)) for f, m in zip(frames, markers)}


@pytest.fixture(autouse=True)
def _package_warnings_reach_caplog(monkeypatch):
    """caplog sees the package's warnings whatever an earlier CLI run did to its logger (propagate off)."""
    monkeypatch.setattr(logging.getLogger("spinedesign"), "propagate", True)


@pytest.mark.parametrize("spikes", [
    {("T10", 240): (1.0, 0, 0)},  # the case
    {("T10", 240): (0, 0.100, 0)},  # 100 mm sideways
    {("L2", 400): (0, 0, -0.100)},  # 100 mm down, mid-bow
    {("T6", 300): (0.3, 0.3, 0), ("T6", 301): (0.3, 0.3, 0)},  # a 2-frame ghost
    {("C7", 500): (0.5, 0, 0), ("C7", 501): (0.2, 0.4, 0), ("C7", 502): (0, -0.3, 0.2)},  # a 3-frame burst
    {("SACR", 100): (0.2, 0, 0), ("T3", 100): (0, 0.2, 0), ("L4", 600): (0, 0, 0.5), ("T12", 602): (1, 1, 1)},
    {("T10", 0): (1.0, 0, 0)},  # the first frame
    {("T10", 770): (0, 0.2, 0)},  # the last frame
    {("T8", 200): (0.15, 0, 0), ("T8", 202): (0.15, 0, 0)},  # two spikes a good frame apart
])
def test_planted_glitches_are_found_exactly(bow, spikes):
    assert found(bow, planted(bow, spikes)) == set(spikes)


@pytest.mark.parametrize("gap, spike", [(range(300, 306), 306), (range(300, 306), 299), (range(0, 5), 5),
                                        (range(766, 771), 765)])
def test_a_spike_beside_a_gap_is_found(bow, gap, spike):
    p = planted(bow, {("T10", spike): (0, 0.2, 0)})
    p[list(gap), bow.labels.index("T10")] = np.nan
    assert found(bow, p) == {("T10", spike)}


def test_a_lone_sample_between_gaps_is_left_alone(bow):
    # With no neighbour on either side there is no path to be off.
    p = planted(bow, {("T10", 300): (0, 0.2, 0)})
    p[[298, 299, 301, 302], bow.labels.index("T10")] = np.nan
    assert found(bow, p) == set()


def test_the_distance_is_reported(bow):
    off = glitch_offsets(planted(bow, {("T10", 240): (1.0, 0, 0)}))
    assert off[240, bow.labels.index("T10")] == pytest.approx(1.0, abs=0.01)


def test_a_glitch_is_dropped_as_missing_with_one_warning(bow, caplog):
    p = planted(bow, {("T10", 240): (1.0, 0, 0)})
    with caplog.at_level(logging.WARNING, logger="spinedesign.study.glitches"):
        clean, report = drop_glitches(Trial(bow.name, bow.labels, p, bow.rate_hz), "S1_bow.trc")
    assert [r.getMessage() for r in caplog.records] == [
        "S1_bow.trc: 1 sample dropped as a glitch: T10 at frame 241 (1000 mm off its neighbours)"]  # 1-based
    j = bow.labels.index("T10")
    assert np.isnan(clean.positions[240, j]).all()
    keep = np.ones(p.shape[:2], bool)
    keep[240, j] = False
    np.testing.assert_array_equal(clean.positions[keep], p[keep])
    (row,) = report.to_dict()
    assert row["marker"] == "T10" and row["frame"] == 241 and row["off_mm"] == pytest.approx(1000, abs=2)


def test_many_glitches_are_summarised(bow, caplog):
    spikes = {(lab, 100 + 50 * k): (0, 0.2, 0) for k, lab in enumerate(bow.labels[:5])}
    with caplog.at_level(logging.WARNING, logger="spinedesign.study.glitches"):
        _, report = drop_glitches(Trial(bow.name, bow.labels, planted(bow, spikes), bow.rate_hz), "x.trc")
    (message,) = [r.getMessage() for r in caplog.records]
    assert message.startswith("x.trc: 5 samples dropped as glitches: SACR at frame 101 (")
    assert message.endswith(" and 2 more") and len(report) == 5


def test_a_clean_trial_comes_back_untouched(bow, caplog):
    with caplog.at_level(logging.WARNING, logger="spinedesign.study.glitches"):
        same, report = drop_glitches(bow)
    assert same is bow and not len(report) and not caplog.records


@pytest.mark.parametrize("path", sorted(DATA.glob("*.trc")), ids=lambda p: p.name)
def test_no_glitch_in_the_bundled_recordings(path):
    trial = read_trial(path)
    assert found(trial, trial.positions) == set()


def test_the_bundled_study_loads_without_a_glitch_warning(caplog):
    with caplog.at_level(logging.WARNING, logger="spinedesign.study.glitches"):
        load_study(read_problem(default_problem_path()))
    assert not caplog.records


@pytest.mark.skipif(not SHARED_FILES, reason="the shared recordings are not beside the repository")
@pytest.mark.parametrize("path", SHARED_FILES, ids=lambda p: str(p.relative_to(SHARED)))
def test_no_glitch_in_real_motion(path):
    try:
        trial = read_trial(path)
    except SpineDesignError:
        pytest.skip("the reader refuses this file")
    assert found(trial, trial.positions) == KNOWN.get(path.name, set())


@pytest.mark.skipif(not SHARED_FILES, reason="the shared recordings are not beside the repository")
def test_the_tennis_glitch_is_a_label_swap():
    path = SHARED / "third-party-samples" / "ktk_kinematics_tennis_serve.c3d"
    if not path.exists():
        pytest.skip("no tennis serve")
    trial = read_trial(path)
    a, b = trial.marker("Derrick:LWRA"), trial.marker("Derrick:LWRB")
    assert np.linalg.norm(a[400] - b[400]) < 0.002  # LWRA sits on LWRB for one frame
    assert np.linalg.norm(a[401] - b[401]) > 0.05 and np.linalg.norm(a[399] - b[399]) > 0.05


@st.composite
def smooth_motion(draw):
    """A few markers moving as sums of sinusoids (at most 3 Hz, peak speed
    at most 4 m/s, a metre of travel) plus 0.5 mm noise, at a common rate."""
    rate = draw(st.sampled_from([30.0, 50.0, 60.0, 100.0, 120.0, 200.0, 250.0]))
    n_frames = draw(st.integers(20, 400))
    n_markers = draw(st.integers(1, 4))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / rate
    freq = rng.uniform(0.05, 3.0, (n_markers, 3, 3))
    amp = rng.uniform(0, 0.3, (n_markers, 3, 3))
    phase = rng.uniform(0, 2 * np.pi, (n_markers, 3, 3))
    speed = (2 * np.pi * freq * amp).sum(axis=2)  # each coordinate's peak speed, m/s
    amp *= np.minimum(1.0, 4.0 / np.sqrt(3) / speed)[..., None]  # at most 4 m/s overall
    wave = (amp[None] * np.sin(2 * np.pi * freq[None] * t[:, None, None, None] + phase[None])).sum(axis=3)
    return wave + rng.normal(0, 0.0005, wave.shape), rate


@settings(max_examples=80, deadline=None)
@given(smooth_motion())
def test_smooth_human_motion_is_no_glitch(motion):
    positions, rate = motion
    assert not find_glitches(positions, rate).any()


def test_the_floor_is_between_skin_wobble_and_a_small_spike():
    assert 0.030 <= FLOOR_M <= 0.050


def _study(folder: Path, spike: bool) -> Path:
    """S1's bow and back stretch, copied; with ``spike``, T10 1 m off (in x)
    in frame 240 (0-based) of the bow, edited in the file's text."""
    folder.mkdir()
    for name in ("S1_bow.trc", "S1_back_stretch.trc"):
        lines = (DATA / name).read_text().splitlines(keepends=True)
        if spike and name == "S1_bow.trc":
            labels = [h for h in lines[3].rstrip("\n").split("\t")[2:] if h.strip()]
            row = next(i for i, ln in enumerate(lines) if ln.startswith("241\t"))  # frame numbers start at 1
            cells = lines[row].rstrip("\n").split("\t")
            col = 2 + 3 * labels.index("T10")
            cells[col] = repr(float(cells[col]) + 1000.0)  # the file is in mm
            lines[row] = "\t".join(cells) + "\n"
        (folder / name).write_text("".join(lines))
    return folder


def _design(folder: Path, capsys, mode: str, names: tuple[str, ...]) -> tuple[dict, str]:
    out = folder / "out"
    # Design mode keeps its joints with or without the glitch (its RMS rose from 2.82 to 4.65 mm):
    # one structure fitted says as much as the search, in a fraction of the time.
    joints = ["--max-joints", "4"] if mode == "paper" else ["--joints", "SACR+L4+L2+T6"]
    code, _, err = run(["optimize", "--mode", mode, *joints, *(folder / n for n in names),
                        "--markers", "SACR,L4,L2,T12,T10,T8,T6,T3,C7", "--out", out], capsys)
    assert code == 0, err
    return json.loads((out / "design.json").read_text()), err


@pytest.mark.parametrize("mode, names", [
    ("paper", ("S1_bow.trc",)),
    pytest.param("design", ("S1_bow.trc", "S1_back_stretch.trc"), marks=pytest.mark.slow),
])
def test_one_glitch_leaves_the_design_as_on_clean_data(tmp_path, capsys, mode, names):
    # Without the glitch dropped, the bundled study's paper design loses a
    # joint (SACR+T12 at 7.37 mm RMS becomes SACR at 8.99 mm, 868 mm worst).
    clean, clean_err = _design(_study(tmp_path / "clean", False), capsys, mode, names)
    glitched, err = _design(_study(tmp_path / "glitched", True), capsys, mode, names)
    assert "glitch" not in clean_err
    assert "warning: S1_bow.trc: 1 sample dropped as a glitch: T10 at frame 241 (1000 mm off its neighbours)" in err
    assert glitched["joints"] == clean["joints"]
    assert glitched["rms_mm"] == pytest.approx(clean["rms_mm"], rel=0.03)


def test_inspect_lists_the_glitches(tmp_path, capsys):
    folder = _study(tmp_path / "glitched", True)
    code, out, err = run(["inspect", folder / "S1_bow.trc", "--json"], capsys)
    assert code == 0, err
    assert [(g["marker"], g["frame"]) for g in json.loads(out)[0]["glitches"]] == [("T10", 241)]
    assert "T10 at frame 241" in err
