"""Text that reaches a spreadsheet or a terminal (issue 21, parts 6-8).

* Every CSV the tool writes stores a text cell that a spreadsheet would run
  as a formula (``=``, ``+``, ``-``, ``@``, tab, CR first) with a leading
  apostrophe; numbers stay numbers, and the tool's own readers undo it.
* A name with a control character, a line break, a bidi override or a lone
  surrogate is refused, in one line, when it is used, before any search;
  a recording's unused labels may hold anything, and are printed escaped.
* What is printed cannot turn a finished run into a failure: an ASCII or
  Latin-1 stdout gets escapes, a closed, full or broken stdout exit 0 with
  no traceback (and no "Exception ignored" at exit).
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from _cli import one_line_error, run

from spinedesign.api import default_problem_path
from spinedesign.files.names import csv_frame, csv_text, csv_value, unshowable
from spinedesign.impression.ratings import SCALES, read_ratings

pytestmark = [pytest.mark.filterwarnings("ignore:Glyph .* missing from font"),
              pytest.mark.filterwarnings("ignore:Tight layout not applied")]

DATA = default_problem_path().parent
MARKERS = ["SACR", "L4", "L2", "T12", "T10", "T8", "T6", "T3", "C7"]
#: The bundled markers renamed so that the bottom, a middle and the top one start like formulas.
FORMULA_MARKERS = ["=1-2", "L4", "L2", "T12", "+T10", "T8", "T6", "T3", "@C7"]
NOISY = ("Traceback", "Exception ignored", "BrokenPipeError")


# --------------------------------------------------------------------------- #
# Helpers
# --------------------------------------------------------------------------- #
def trc(path: Path, labels: list[str], source: str = "S1_bow.trc") -> Path:
    """A bundled recording with its nine marker labels replaced."""
    lines = (DATA / source).read_text().splitlines(keepends=True)
    head = lines[3].rstrip("\n").split("\t")
    names = iter(labels)
    lines[3] = "\t".join(head[:2] + [next(names) if h.strip() else h for h in head[2:]]) + "\n"
    path.write_text("".join(lines), encoding="utf-8")
    return path


def problem(path: Path, *, name: str | None = "s", markers: list[str] = MARKERS,
            trials: list[dict] | None = None) -> Path:
    """A paper-mode problem (one joint) of the given trials (default: S1_bow);
    strings written as JSON strings, which TOML reads the same."""
    trials = trials or [{"file": str(DATA / "S1_bow.trc"), "name": "bow", "subject": "S1"}]
    lines = ([f"name = {json.dumps(name)}"] if name is not None else []) + [
        f"markers = {json.dumps(markers)}", "[search]", 'mode = "paper"', "[constraints]", "max_joints = 1"]
    for t in trials:
        lines += ["[[trials]]"] + [f"{k} = {json.dumps(v)}" for k, v in t.items()]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def spinedesign(args: list, **kw) -> subprocess.CompletedProcess:
    """The real command in a subprocess (its stdout as ``kw`` says)."""
    kw.setdefault("stdout", subprocess.PIPE)
    env = {**os.environ, **kw.pop("env", {})}
    return subprocess.run([sys.executable, "-m", "spinedesign", *map(str, args)], stderr=subprocess.PIPE,
                          env=env, timeout=600, **kw)


def formula_catalog(path: Path) -> Path:
    """The shipped parts catalogue, every part's name starting with ``@``."""
    from spinedesign.robot.sizing import default_catalog_path
    rows = cells(default_catalog_path())
    k = rows[0].index("part")
    for row in rows[1:]:
        row[k] = "@" + row[k]
    with open(path, "w", newline="", encoding="utf-8") as handle:
        csv.writer(handle).writerows(rows)
    return path


def cells(path: Path) -> list[list[str]]:
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.reader(handle))


def raw_formulas(path: Path) -> list[str]:
    """Cells of a CSV that a spreadsheet would run: starting like a formula and not a number."""
    found = []
    for row in cells(path):
        for c in row:
            if c[:1] and c[0] in "=+-@\t\r":
                try:
                    float(c)
                except ValueError:
                    found.append(c)
    return found


# --------------------------------------------------------------------------- #
# The rule
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("text", ["=1+2", "+cmd", "-x", "@SUM(A1)", "\tx", "\rx", "'=x", "''+x", "'", "'a",
                                  "-1", "T10", "", "前屈1"])
def test_csv_text_guards_formulas_and_csv_value_undoes_it(text):
    guarded = csv_text(text)
    assert csv_value(guarded) == text
    assert (guarded == "'" + text) == (text.lstrip("'")[:1] in tuple("=+-@\t\r") and text.lstrip("'") != "")


def test_csv_frame_leaves_numbers_and_plain_frames_alone():
    import pandas as pd
    plain = pd.DataFrame({"joints": ["SACR+T12"], "rms_mm": [-3.5]})
    assert csv_frame(plain) is plain  # the bundled study's tables: the very same bytes
    frame = pd.DataFrame({"joints": ["=1+2", "T10"], "rms_mm": [-3.5, 2.25], "+h": [1, 2]})
    text = csv_frame(frame).to_csv(index=False, float_format="%.6g")
    assert text.splitlines() == ["joints,rms_mm,'+h", "'=1+2,-3.5,1", "T10,2.25,2"]
    assert frame.columns[2] == "+h" and frame.joints[0] == "=1+2"  # the caller's frame is untouched


# --------------------------------------------------------------------------- #
# Formula names in every CSV (one study run, reused)
# --------------------------------------------------------------------------- #
@pytest.fixture(scope="module")
def formula_study(tmp_path_factory):
    """optimize, export, study and sweep of a study whose markers, trial,
    subject and catalogue parts start like formulas: the output folder of each."""
    tmp = tmp_path_factory.mktemp("formulas")
    rec = trc(tmp / "f.trc", FORMULA_MARKERS)
    spec = problem(tmp / "p.toml", name="-study", markers=[f'"{m}"' for m in FORMULA_MARKERS],  # "=" quoted
                   trials=[{"file": str(rec), "name": "+cmd", "subject": "@x"}])
    folders = {k: tmp / k for k in ("opt", "export", "study", "sweep")}
    catalog = formula_catalog(tmp / "catalog.csv")
    for args in (["optimize", spec, "--catalog", catalog, "--out", folders["opt"]],
                 ["export", "all", folders["opt"] / "design.json", "--out", folders["export"]],
                 ["study", folders["opt"] / "design.json", "--out", folders["study"], "--raters", "1", "--fps", "5"],
                 ["sweep", spec, "--max-joints", "1", "--workers", "1", "--out", folders["sweep"]]):
        done = spinedesign(args)
        assert done.returncode == 0, done.stderr.decode()[-2000:]
    return folders


@pytest.mark.slow
@pytest.mark.parametrize("where, name", [("opt", "structures.csv"), ("opt", "links.csv"), ("opt", "bom.csv"),
                                         ("export", "links.csv"), ("export", "bom.csv"),
                                         ("opt", "trajectories/_cmd.csv"), ("study", "key.csv"),
                                         ("study", "models.csv"), ("sweep", "sweep.csv")])
def test_no_csv_holds_a_live_formula(formula_study, where, name):
    path = formula_study[where] / name
    assert not raw_formulas(path), (name, raw_formulas(path))


@pytest.mark.slow
def test_formula_cells_are_guarded_text_and_numbers_stay_numbers(formula_study):
    opt = formula_study["opt"]
    structures = cells(opt / "structures.csv")
    assert "'=1-2" in [c for row in structures for c in row]  # the one-joint structure at the bottom marker
    header = structures[0]
    rms = [float(row[header.index("rms_mm")]) for row in structures[1:]]  # numbers, not text
    assert all(r > 0 for r in rms)
    links = [c for row in cells(opt / "links.csv") for c in row]
    assert "'=1-2" in links and "'@C7" in links
    for folder in (opt, formula_study["export"]):
        bom = cells(folder / "bom.csv")
        assert "'@AX-8x40" in [row[bom[0].index("part")] for row in bom[1:]]
    trajectory = cells(opt / "trajectories" / "_cmd.csv")
    negative = [c for row in trajectory[1:] for c in row if c.startswith("-")]
    assert negative and all(float(c) < 0 for c in negative)  # angles below zero: numbers, no apostrophe
    key = cells(formula_study["study"] / "key.csv")
    assert {row[key[0].index("motion")] for row in key[1:]} == {"'+cmd"}
    sweep = cells(formula_study["sweep"] / "sweep.csv")
    assert any(c.startswith("'=1-2") for row in sweep for c in row)


@pytest.mark.slow
def test_the_key_reads_back_with_the_names_as_they_are(formula_study):
    folder = formula_study["study"]
    sheet = cells(folder / "rating_sheet.csv")
    header = sheet[0]
    filled = folder / "filled.csv"
    with open(filled, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for row in sheet[1:]:
            writer.writerow([c if h not in SCALES else "4" for h, c in zip(header, row)])
    table = read_ratings([filled], folder / "key.csv")
    assert set(table["motion"]) == {"+cmd"} and table.attrs["motions"] == ["+cmd"]


@pytest.mark.slow
def test_the_workbook_keeps_formula_names_as_quoted_text(formula_study):
    import openpyxl
    book = openpyxl.load_workbook(formula_study["opt"] / "bom.xlsx")
    found = [c for ws in book.worksheets for row in ws.iter_rows() for c in row if c.value == "=1-2"]
    assert found and all(c.data_type == "s" and c.quotePrefix for c in found)


# --------------------------------------------------------------------------- #
# Names that cannot be shown: refused where they are used, before any search
# --------------------------------------------------------------------------- #
def _trial(**kw) -> list[dict]:
    return [{"file": str(DATA / "S1_bow.trc"), "name": "bow", "subject": "S1", **kw}]


@pytest.mark.parametrize("build, needles", [
    (lambda tmp: problem(tmp / "p.toml", name="s\x1b]0;pwned\x07"),
     ["p.toml: name: study name 's\\x1b]0;pwned\\x07'", "control character (U+001B)"]),
    (lambda tmp: problem(tmp / "p.toml", trials=_trial(name="bow\u202eevil")),
     ["trials.0.name: trial name 'bow\\u202eevil'", "bidirectional override (U+202E)"]),
    (lambda tmp: problem(tmp / "p.toml", trials=_trial(subject="S\x1b[2J")),
     ["trials.0.subject: subject 'S\\x1b[2J'", "control character"]),
    (lambda tmp: problem(tmp / "p.toml", trials=_trial(motion="bow\u2028x")),
     ["trials.0.motion: motion 'bow\\u2028x'", "line break (U+2028)"]),
    (lambda tmp: problem(tmp / "p.toml", markers=MARKERS[:4] + ["T\x0010"] + MARKERS[5:]),
     ["markers: marker 'T\\x0010'", "control character (U+0000)"]),
    (lambda tmp: problem(Path(os.fsdecode(bytes(tmp) + b"/\xff.toml")), name=None),
     ["name: study name '\\udcff'", "lone surrogate (U+DCFF)"]),
])
def test_unshowable_names_in_a_problem_are_refused_in_one_line(tmp_path, capsys, build, needles):
    spec = build(tmp_path)
    code, out, err = run(["optimize", spec, "--out", tmp_path / "out"], capsys)
    line = one_line_error(code, err)
    assert all(n in line for n in needles), line
    assert line.isprintable() and not (tmp_path / "out").exists() and not out


@pytest.mark.parametrize("label", ["T\x1b[2J10", "T\x0110", "T10\u202e"])
def test_a_selected_label_that_cannot_be_shown_is_refused_before_the_search(tmp_path, capsys, label):
    rec = trc(tmp_path / "r.trc", MARKERS[:4] + [label] + MARKERS[5:])
    spec = ",".join(MARKERS[:4] + [f'"{label}"'] + MARKERS[5:])
    code, out, err = run(["optimize", "--mode", "paper", "--markers", spec, rec, "--out", tmp_path / "out"], capsys)
    line = one_line_error(code, err)
    assert unshowable(label, "marker") in line, line
    assert line.isprintable() and "fitting" not in err and not (tmp_path / "out").exists()


def test_a_file_named_with_an_escape_is_refused_as_a_trial_name(tmp_path, capsys):
    rec = trc(tmp_path / "bow\x1b[2J.trc", MARKERS)
    code, _, err = run(["optimize", "--mode", "paper", "--markers", ",".join(MARKERS), rec, DATA / "S1_typing.trc",
                        "--out", tmp_path / "out"], capsys)
    line = one_line_error(code, err)
    assert "trial name" in line and "'bow\\x1b[2J'" in line and line.isprintable(), line


JUNK = "\x1b[2J\x1b]0;pwned\x07"


def test_inspect_prints_a_junk_label_escaped_and_json_keeps_it_exact(tmp_path, capsys):
    rec = trc(tmp_path / "j.trc", MARKERS[:5] + [JUNK, "前屈"] + MARKERS[7:])
    code, out, err = run(["inspect", rec], capsys)
    assert code == 0, err
    assert "\x1b" not in out and "\x07" not in out and "\\x1b[2J" in out and "前屈" in out
    code, out, err = run(["inspect", rec, "--json"], capsys)
    assert code == 0 and "\x1b" not in out, err
    assert JUNK in json.loads(out)[0]["markers"]


@pytest.mark.slow
def test_an_unused_junk_label_does_not_refuse_the_recording(tmp_path, capsys):
    rec = trc(tmp_path / "j.trc", MARKERS[:5] + [JUNK] + MARKERS[6:])
    used = ",".join(MARKERS[:5] + MARKERS[6:])
    code, out, err = run(["optimize", "--mode", "paper", "--max-joints", "1", "--markers", used, rec,
                          "--out", tmp_path / "out"], capsys)
    assert code == 0, err
    assert "\x1b" not in out + err and (tmp_path / "out" / "design.json").is_file()


@pytest.mark.slow
def test_study_seed_minus_one_is_refused_naming_the_option(japanese_study, tmp_path, capsys):
    code, _, err = run(["study", japanese_study[1], "--seed", "-1", "--out", tmp_path / "st"], capsys)
    line = one_line_error(code, err)
    assert "--seed -1" in line and "from 0" in line and not (tmp_path / "st").exists(), line


# --------------------------------------------------------------------------- #
# Standard output that cannot take the text
# --------------------------------------------------------------------------- #
def _closing(fd: int):
    """A ``preexec_fn`` that starts the command with ``fd`` closed (``>&-``)."""
    return lambda: os.close(fd)


def _broken_pipe() -> int:
    """A pipe whose reader is gone (``| head -c 0``): every write fails with EPIPE."""
    read, write = os.pipe()
    os.close(read)
    return write


@pytest.fixture(scope="module")
def japanese_study(tmp_path_factory):
    """A one-trial problem whose study and trial names are Japanese, and its design."""
    tmp = tmp_path_factory.mktemp("jp")
    spec = problem(tmp / "p.toml", name="前屈", trials=_trial(name="前屈1"))
    done = spinedesign(["optimize", spec, "--out", tmp / "design"])
    assert done.returncode == 0, done.stderr.decode()[-2000:]
    return spec, tmp / "design" / "design.json"


def _command(which: str, japanese_study, out: Path) -> list:
    spec, design = japanese_study
    return {"inspect": ["inspect", DATA / "S1_bow.trc", "--markers", ",".join(MARKERS)],
            "optimize": ["optimize", spec, "--out", out],
            "export": ["export", "all", design, "--out", out]}[which]


@pytest.mark.slow
@pytest.mark.parametrize("which", ["inspect", "optimize", "export"])
@pytest.mark.parametrize("encoding", ["ascii", "latin-1"])
def test_a_narrow_stdout_gets_escapes(japanese_study, tmp_path, which, encoding):
    done = spinedesign(_command(which, japanese_study, tmp_path / "out"), env={"PYTHONIOENCODING": encoding})
    err = done.stderr.decode(errors="replace")
    assert done.returncode == 0 and not any(n in err for n in NOISY), err[-2000:]
    text = done.stdout.decode(encoding)
    assert text.strip()
    if which == "optimize":
        assert "\\u524d\\u5c48" in text  # the study's name, escaped


@pytest.mark.slow
@pytest.mark.parametrize("which", ["inspect", "optimize", "export"])
@pytest.mark.parametrize("stdout", ["closed", "full", "broken pipe"])
def test_a_stdout_that_fails_does_not_fail_the_run(japanese_study, tmp_path, which, stdout):
    out = tmp_path / "out"
    kw: dict = {}
    if stdout == "closed":
        kw = {"stdout": None, "preexec_fn": _closing(1)}
    elif stdout == "full":
        kw = {"stdout": open("/dev/full", "wb")}  # noqa: SIM115 - closed below
    else:
        kw = {"stdout": _broken_pipe()}
    try:
        done = spinedesign(_command(which, japanese_study, out), **kw)
    finally:
        if stdout == "full":
            kw["stdout"].close()
        elif stdout == "broken pipe":
            os.close(kw["stdout"])
    err = done.stderr.decode(errors="replace")
    assert done.returncode == 0 and not any(n in err for n in NOISY), err[-2000:]
    if stdout == "full":
        assert "could not print to standard output (No space left on device)" in err
    else:
        assert "could not print" not in err  # a closed stdout or a reader gone asked for nothing
    if which != "inspect":
        assert (out / ("design.json" if which == "optimize" else "bom.csv")).is_file()


@pytest.mark.parametrize("stderr", ["closed", "full"])
def test_an_error_to_a_broken_stderr_still_exits_2(tmp_path, stderr):
    args = [sys.executable, "-m", "spinedesign", "inspect", tmp_path / "nope.trc"]
    if stderr == "closed":
        done = subprocess.run(args, stdout=subprocess.PIPE, preexec_fn=_closing(2), timeout=300)
    else:
        with open("/dev/full", "wb") as full:
            done = subprocess.run(args, stdout=subprocess.PIPE, stderr=full, timeout=300)
    assert done.returncode == 2 and not done.stdout
