"""Hostile inputs (issue 11): files that are not regular files, files that
are not what their name says, and numbers out of any sensible range. Each
ends as one line naming the file, option or key, exit code 2, before any
search starts, with nothing written and no RuntimeWarning."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import spinedesign
import spinedesign.api
import spinedesign.cli
from spinedesign.errors import DataError, ProblemError
from spinedesign.robot.sizing import default_catalog_path, load_catalog
from spinedesign.recordings.readers import MAX_SAMPLES, read_trial, write_trc
from spinedesign.files.reading import excerpt
from spinedesign.impression.ratings import SCALES, read_ratings
from spinedesign.sweep.run import MAX_AXIS_VALUES, parse_values
from spinedesign.recordings.trial import Trial

from _cli import one_line_error, run

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

PASSWD_FIRST = "root:x:0:0:root:/root:/bin/bash"
PASSWD = PASSWD_FIRST + "\ndaemon:x:1:1:daemon:/usr/sbin:/usr/sbin/nologin\nbin:x:2:2:bin:/bin:/usr/sbin/nologin\n"


@contextlib.contextmanager
def deadline(seconds: int):
    """Fail instead of hanging (a FIFO opened for reading blocks until a writer comes)."""
    def expire(signum, frame):
        raise TimeoutError(f"still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def clean_error(code: int, err: str, *needles: str) -> str:
    line = one_line_error(code, err)
    assert "RuntimeWarning" not in err and "Traceback" not in err, err
    for needle in needles:
        assert needle in line, line
    return line


@pytest.fixture
def fifo(tmp_path) -> Path:
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs on this platform")
    path = tmp_path / "pipe.trc"
    os.mkfifo(path)
    return path


@pytest.fixture
def small_trc(tmp_path) -> Path:
    pos = np.random.default_rng(0).normal(size=(20, 3, 3)) * 0.1 + 1.0
    path = tmp_path / "ok.trc"
    write_trc(path, Trial("ok", ("A", "B", "C"), pos, 100.0))
    return path


# --------------------------------------------------------------------------- #
# Not regular files
# --------------------------------------------------------------------------- #
def test_fifo_recording_is_refused_without_blocking(fifo, tmp_path, capsys):
    with deadline(30):
        code, _, err = run(["inspect", fifo], capsys)
        clean_error(code, err, "pipe.trc: not a regular file (a FIFO)")
        out = tmp_path / "out"
        code, _, err = run(["optimize", "--mode", "paper", fifo, "--markers", "A,B,C", "--out", out], capsys)
        clean_error(code, err, "pipe.trc: not a regular file (a FIFO)")
        assert not out.exists()


@pytest.mark.slow
def test_fifo_through_the_real_command(fifo):
    """The installed command (its own process): a FIFO never makes it hang."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(spinedesign.__file__).parents[1]),
                                                       os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run([sys.executable, "-W", "error::RuntimeWarning", "-m", "spinedesign.cli", "inspect",
                           str(fifo)], capture_output=True, text=True, timeout=60, env=env)
    clean_error(done.returncode, done.stderr, "not a regular file (a FIFO)")


@pytest.mark.parametrize("device", ["/dev/zero", "link"])
def test_device_is_refused(device, tmp_path, capsys):
    if not Path("/dev/zero").exists():
        pytest.skip("no /dev/zero")
    path = Path(device)
    if device == "link":
        path = tmp_path / "zero.trc"
        path.symlink_to("/dev/zero")
    with deadline(30):
        code, _, err = run(["inspect", path], capsys)
    clean_error(code, err, f"{path}: not a regular file (a character device)")


def test_folder_is_refused(tmp_path, capsys):
    folder = tmp_path / "takes.trc"
    folder.mkdir()
    clean_error(*run(["inspect", folder], capsys)[::2], "takes.trc: not a regular file (a folder)")


def test_other_inputs_are_stat_checked(fifo, tmp_path, capsys):
    """Problem files, catalogues, static references, design files, rating sheets and keys."""
    toml = tmp_path / "p.toml"
    os.mkfifo(toml)
    out = tmp_path / "out"
    with deadline(30):
        clean_error(*run(["optimize", toml, "--out", out], capsys)[::2], "p.toml: not a regular file (a FIFO)")
        clean_error(*run(["optimize", "--mode", "paper", "--catalog", fifo, "--out", out], capsys)[::2],
                    "not a regular file (a FIFO)")
        clean_error(*run(["optimize", "--mode", "paper", "--reference", f"static:{fifo}", "--out", out],
                         capsys)[::2], "pipe.trc: not a regular file (a FIFO)")
        clean_error(*run(["export", "all", tmp_path, "--out", out], capsys)[::2], "not a regular file (a folder)")
        clean_error(*run(["ratings", fifo, "--key", fifo, "--out", out], capsys)[::2],
                    "pipe.trc: not a regular file (a FIFO)")
    assert not out.exists()


# --------------------------------------------------------------------------- #
# What a message may quote from a file
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("suffix", [".trc", ".csv", ".bvh", ".c3d"])
def test_system_file_renamed_is_not_echoed(suffix, tmp_path, capsys):
    path = tmp_path / f"passwd{suffix}"
    path.write_text(PASSWD)
    line = clean_error(*run(["inspect", path], capsys)[::2], path.name)
    assert PASSWD_FIRST not in line and "daemon" not in line


def test_excerpt_is_short_quoted_and_printable():
    assert excerpt("C7") == "'C7'"
    shown = excerpt("a\x00b\tc\x1b" + "x" * 100)
    assert shown.startswith("'a\\x00b\\tc\\x1b") and shown.endswith("...") and len(shown) < 60
    assert "\x00" not in shown and "\x1b" not in shown


def test_messages_name_what_the_command_line_has(tmp_path, capsys):
    path = tmp_path / "take.txt"
    path.write_text("1 2 3\n")
    line = clean_error(*run(["inspect", path], capsys)[::2], "take.txt", ".c3d", ".trc", ".bvh", ".csv")
    assert "pass a format" not in line


def test_blank_score_names_the_setting(tmp_path):
    key = tmp_path / "key.csv"
    key.write_text("order,stimulus,model,motion,file\n1,s1,human,bow,s1.gif\n")
    sheet = tmp_path / "sheet.csv"
    sheet.write_text("rater,stimulus," + ",".join(SCALES) + "\nr1,s1," + ",".join(["4"] * (len(SCALES) - 1)) + ",\n")
    with pytest.raises(DataError) as exc:
        read_ratings([sheet], key)
    assert "ratings.allow_missing" in str(exc.value) and "\n" not in str(exc.value)


# --------------------------------------------------------------------------- #
# Counts and values in recordings
# --------------------------------------------------------------------------- #
def test_header_counts_are_bounded_before_reading(small_trc, tmp_path):
    lines = small_trc.read_text().split("\n")
    lines[2] = lines[2].replace("\t20\t3\t", "\t100000000000\t3\t")
    huge = tmp_path / "huge.trc"
    huge.write_text("\n".join(lines))
    with pytest.raises(DataError, match=f"huge.trc: line 3 states 100000000000 frame.*{MAX_SAMPLES:,}"):
        read_trial(huge)
    bvh = tmp_path / "long.bvh"
    bvh.write_text("HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yposition Zposition\n}\n"
                   "MOTION\nFrames: " + "9" * 5000 + "\nFrame Time: 0.01\n1 2 3\n")
    with pytest.raises(DataError, match="long.bvh: line 8: Frames: states a 5000-digit count"):
        read_trial(bvh)


def test_absurd_numbers_in_a_recording(small_trc, tmp_path):
    lines = small_trc.read_text().split("\n")
    rate = list(lines)
    rate[2] = "\t".join(["1e308", "1e308"] + rate[2].split("\t")[2:])
    (tmp_path / "rate.trc").write_text("\n".join(rate))
    with pytest.raises(DataError, match=r"rate.trc: frame rate 1e\+308 Hz is outside"):
        read_trial(tmp_path / "rate.trc")
    far = list(lines)
    cells = far[7].split("\t")
    far[7] = "\t".join(cells[:2] + ["1e308"] + cells[3:])
    (tmp_path / "far.trc").write_text("\n".join(far))
    with pytest.raises(DataError, match="far.trc: frame 2, marker 'A'.*no position"):
        read_trial(tmp_path / "far.trc")
    wide = tmp_path / "wide.csv"
    wide.write_text("time,A_x,A_y,A_z\n0,1,2,3\n1e308,1,2,3\n-1e308,1,2,3\n")
    with pytest.raises(DataError, match="wide.csv: time is not strictly increasing"):
        read_trial(wide)


# --------------------------------------------------------------------------- #
# Options and problem keys
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("option, value, key", [
    ("--max-depth", "inf", "constraints.max_depth_mm"),
    ("--max-depth", "1e6", "constraints.max_depth_mm"),
    ("--max-depth", "nan", "constraints.max_depth_mm"),
    ("--rest-seconds", "inf", "reference.rest_seconds"),
    ("--rest-seconds", "1e9", "reference.rest_seconds"),
    ("--smooth", "1e308", "search.smooth"),
    ("--smooth", "inf", "search.smooth"),
    ("--min-link", "1e9", "constraints.min_link_mm"),
    ("--max-speed", "inf", "constraints.max_speed_deg_s"),
    ("--tolerance", "nan", "search.tolerance_pct"),
    ("--tolerance", "1e300", "search.tolerance_pct"),
    ("--joint-range", "-inf,17", "constraints.joint_range_deg"),
    ("--units", "1e308", "units"),
    ("--joints", "", "search.joints"),
    ("--joints", "  ", "search.joints"),
])
def test_optimize_option_out_of_range(option, value, key, tmp_path, capsys):
    out = tmp_path / "out"
    code, _, err = run(["optimize", "--mode", "paper", f"{option}={value}", "--out", out], capsys)
    line = clean_error(code, err, key)
    assert line.startswith(f"spinedesign: error: {option} "), line
    assert not out.exists()


def _problem(tmp_path: Path, name: str, extra: str) -> Path:
    path = tmp_path / name
    trial = (Path(spinedesign.__file__).parent / "data" / "default" / "S1_bow.trc").as_posix()
    path.write_text(f'markers = ["SACR", "C7"]\n{extra}\n[[trials]]\nfile = "{trial}"\n'
                    if "[[trials]]" not in extra else f'markers = ["SACR", "C7"]\n{extra}\n')
    return path


@pytest.mark.parametrize("name, extra, key", [
    ("rate.toml", '[[trials]]\nfile = "x.trc"\nrate_hz = 1e308', "trials.0.rate_hz"),
    ("head.toml", "[hardware]\nhead_kg = 1e308", "hardware.head_kg"),
    ("nan.toml", "[hardware]\npressure_mpa = nan", "hardware.pressure_mpa"),
    ("range.toml", "[constraints]\njoint_range_deg = [-200, 17]", "constraints.joint_range_deg"),
    ("units.toml", '[[trials]]\nfile = "x.trc"\nunits = 1e308', "trials.0.units"),
    ("joints.toml", '[search]\njoints = ""', "search.joints"),
])
def test_problem_key_out_of_range(name, extra, key, tmp_path, capsys):
    path = _problem(tmp_path, name, extra)
    out = tmp_path / "out"
    clean_error(*run(["optimize", "--mode", "paper", path, "--out", out], capsys)[::2], f"{name}: {key}:")
    assert not out.exists()


def test_catalogue_bore_out_of_range(tmp_path, capsys):
    text = default_catalog_path().read_text()
    bad = tmp_path / "catalog.csv"
    bad.write_text(text.replace(",10,4,15,750,", ",1e308,4,15,750,", 1))
    with pytest.raises(DataError, match=r"catalog.csv line \d+, column bore_mm: 1e\+308 is outside 0..1000"):
        load_catalog(bad)
    out = tmp_path / "out"
    clean_error(*run(["optimize", "--mode", "paper", "--catalog", bad, "--out", out], capsys)[::2],
                "catalog.csv", "bore_mm")
    assert not out.exists()
    bad.write_text(text.replace(",10,4,15,750,", ",10,4,inf,750,", 1))
    with pytest.raises(DataError, match="column stroke_mm: inf is outside"):
        load_catalog(bad)


def test_sweep_axes_are_counted_before_they_are_made(tmp_path, capsys):
    out = tmp_path / "sweep"
    clean_error(*run(["sweep", "--min-link", "0:1e9:1", "--out", out], capsys)[::2],
                "--min-link '0:1e9:1'", f"at most {MAX_AXIS_VALUES}")
    clean_error(*run(["sweep", "--max-joints", "1..1000000000000", "--out", out], capsys)[::2], "--max-joints")
    clean_error(*run(["sweep", "--min-link", "0:inf:1", "--out", out], capsys)[::2], "--min-link", "finite")
    clean_error(*run(["sweep", "--min-link", "60:140:10", "--max-depth", "0:90:1", "--tolerance", "0:50:1",
                      "--out", out], capsys)[::2], "cases", "10,000")
    clean_error(*run(["sweep", "--min-link", "900,5000", "--out", out], capsys)[::2],
                "--min-link 5000", "constraints.min_link_mm")
    assert not out.exists()
    with pytest.raises(ProblemError, match="finite"):
        parse_values("1,nan", "--tolerance")


# --------------------------------------------------------------------------- #
# Issue 21: recordings that never bend, hand-edited design.json values
# --------------------------------------------------------------------------- #
BUNDLED = spinedesign.api.default_problem_path().parent
NINE = "SACR,L4,L2,T12,T10,T8,T6,T3,C7"


@pytest.mark.parametrize("motion", ["still", "translating"])
def test_a_recording_that_never_bends_is_one_line(motion, tmp_path, capsys):
    trial = read_trial(BUNDLED / "S1_bow.trc")
    pos = np.repeat(trial.positions[:1], trial.n_frames, axis=0)
    if motion == "translating":
        pos = pos + np.linspace(0, 1, trial.n_frames)[:, None, None] * np.array([1.0, 0.3, 0.0])
    path = tmp_path / f"{motion}.trc"
    write_trc(path, Trial(trial.name, trial.labels, pos, trial.rate_hz))
    code, _, err = run(["optimize", "--mode", "paper", "--markers", NINE, path, "--out", tmp_path / "o"], capsys)
    clean_error(code, err, str(path), "the spine never bends")
    assert not (tmp_path / "o").exists()


def test_the_motion_cue_of_a_still_top_point_is_not_decisive():
    from spinedesign.study.orientation import motion_cue
    xy = np.zeros((50, 3, 2))
    xy[:, :, 1] = [0.0, 0.2, 0.4]
    cue = motion_cue([xy])
    assert not cue.decisive and cue.score == 0.0 and "less than" in cue.detail


@pytest.fixture(scope="module")
def bundled_design(tmp_path_factory) -> dict:
    import json
    out = tmp_path_factory.mktemp("design") / "o"
    assert spinedesign.cli.main(["optimize", "--mode", "paper", "--max-joints", "2", "--out", str(out)]) == 0
    return json.loads((out / "design.json").read_text())


@pytest.mark.parametrize("edit, needle", [
    (lambda d: d["motion"][0].__setitem__("rate_hz", float("inf")), "motion.0.rate_hz: Input should be a finite"),
    (lambda d: d["motion"][0].__setitem__("rate_hz", 1e300), "motion.0.rate_hz: Input should be less than"),
    (lambda d: d["motion"][0].__setitem__("rate_hz", 1e-300), "motion.0.rate_hz: Input should be greater than"),
    (lambda d: d.__setitem__("origin_mm", [float("nan"), 0.0]), "origin_mm.0: Input should be a finite number"),
    (lambda d: d.__setitem__("joints", d["joints"] * 1000), "joints: List should have at most 24 items"),
    (lambda d: d.__setitem__("study", "ab\ud800c"), "the text \\ud800 is half of a UTF-16 pair"),
    (lambda d: d["markers"].__setitem__(3, "T1\x1b[2J2"), "marker 'T1\\x1b[2J2' has a control character"),
    (lambda d: d["motion"][0].__setitem__("trial", "bow\u202e"), "has a bidirectional override"),
])
@pytest.mark.parametrize("command", [["export", "all"], ["animate"]])
def test_hand_edited_design_values_are_one_line(bundled_design, edit, needle, command, tmp_path, capsys):
    import copy
    import json
    design = copy.deepcopy(bundled_design)
    edit(design)
    path = tmp_path / "design.json"
    path.write_text(json.dumps(design))
    code, _, err = run([*command, path, "--out", tmp_path / "o"], capsys)
    clean_error(code, err, str(path), needle)
    assert not (tmp_path / "o").exists()


def test_escaped_surrogate_pairs_are_characters_and_lone_halves_are_not():
    from spinedesign.robot.description import _lone_surrogate
    assert _lone_surrogate(b'{"study": "\\ud83d\\ude00 ok"}') is None  # an emoji, escaped as JSON does
    assert _lone_surrogate(b'{"study": "a\\ud83d"}') == "\\ud83d"
    assert _lone_surrogate(b'{"study": "\\uDE00a"}') == "\\uDE00"
    assert _lone_surrogate(b'{"rate_hz": 120}') is None
