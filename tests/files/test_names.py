"""Safe names (GitHub issue 11, "Names"): any trial, marker or study name
gives files inside --out, loadable robot models with unique names, inert
spreadsheet cells and literal Markdown; names that would clean to one are
refused, in one line, when the study loads."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import unicodedata
import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path

import pytest
from _cli import one_line_error, run
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from markdown_it import MarkdownIt
from markdown_it.common.utils import escapeHtml

from spinedesign.errors import DataError, MarkerError, ProblemError
from spinedesign.recordings.readers import write_trc
from spinedesign.files.transaction import MANIFEST
from spinedesign.files.names import (MAX_NAME_BYTES, check_file_names, check_model_names, check_study_names,
                                     file_key, file_stem, markdown_code, markdown_text, model_name,
                                     plot_text, text_cells)
from spinedesign.robot.description import load_design
from spinedesign.synthetic.planted import planted_chain

pytestmark = [pytest.mark.filterwarnings("ignore:Glyph .* missing from font"),  # random scripts and symbols
              pytest.mark.filterwarnings("ignore:Tight layout not applied")]  # long random legend labels

NORMAL = ["T10", "SACR", "C7", "L4", "S1_bow", "S2_back_stretch", "flexion", "default", "M0", "a-b.c"]
OPENSIM_FORBIDDEN = set("\\*+/ \t\n")  # measured: opensim.Marker().setName + finalizeFromProperties


# --------------------------------------------------------------------------- #
# file_stem and model_name
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("name", NORMAL)
def test_normal_names_map_to_themselves(name):
    assert file_stem(name) == name and model_name(name) == name


def test_file_stem_keeps_letters_of_any_script_and_nothing_that_walks():
    assert file_stem("前屈1") == "前屈1" and file_stem("後屈1") == "後屈1"
    assert file_stem("a/b") == file_stem("a\\b") == file_stem("a:b") == file_stem("a b") == "a_b"
    for bad in ("../../../x", "/abs/dir", "..", ".", "", ".hidden", "a\x00b\x1fc", "x/../../y", "~/.ssh"):
        stem = file_stem(bad)
        assert stem not in ("", ".", "..") and not stem.startswith((".", " ")), (bad, stem)
        assert "/" not in stem and "\\" not in stem and Path(stem).name == stem, (bad, stem)
    assert file_stem("e\u0301") == file_stem("\u00e9") == "\u00e9"  # NFC
    assert file_stem("trial.") == "trial_"  # Windows drops a trailing dot


@pytest.mark.parametrize("name", ["CON", "con", "Prn", "aux.txt", "NUL.tar.gz", "COM1", "com9.csv", "LPT3",
                                  "lpt\u00b9"])
def test_windows_device_names_get_a_prefix(name):
    assert file_stem(name) == "_" + name


@pytest.mark.parametrize("name", ["CONSOLE", "COM10", "nullify", "LPT", "aux_1"])
def test_names_that_only_look_like_devices_are_kept(name):
    assert file_stem(name) == name


def test_long_names_are_cut_with_a_hash_and_stay_distinct():
    a, b = "x" * 300 + "a", "x" * 300 + "b"
    assert file_stem(a) != file_stem(b) and model_name(a) != model_name(b)
    assert file_stem(a) == file_stem(a) and file_stem(a).startswith("x" * 80)
    for name in (a, "前" * 200, "\U0001F600" * 100, "é" * 150):
        for clean in (file_stem(name), model_name(name)):
            assert len(clean.encode("utf-8")) <= MAX_NAME_BYTES
    assert file_stem("x" * 99) == "x" * 99


def test_model_names_load_in_opensim_rules():
    for name in ("T 10", "a/b", "a+b", "a*b", "a\\b", "tab\there", "..", ".", "", "=HYPERLINK(1)"):
        clean = model_name(name)
        assert not OPENSIM_FORBIDDEN & set(clean) and clean.strip(".") and clean, (name, clean)
    assert model_name("腰椎4") != model_name("胸椎4")
    assert model_name("T10") != model_name("t10")  # model names are case-sensitive


# --------------------------------------------------------------------------- #
# Collisions
# --------------------------------------------------------------------------- #
def test_trials_that_clean_to_one_file_name_are_refused_in_one_line():
    with pytest.raises(ProblemError) as exc:
        check_study_names(["x", "a/b", "a_b"], ["A", "B"])
    assert str(exc.value) == "trials 'a/b' and 'a_b' both become the file name 'a_b'; rename one"
    with pytest.raises(ProblemError, match="'Bow' and 'bow'.*case does not count"):
        check_file_names(["Bow", "bow"])
    check_study_names(["前屈1", "後屈1"], ["腰椎4", "胸椎4"])  # distinct: no error


def test_markers_that_clean_to_one_model_name_are_refused():
    with pytest.raises(MarkerError) as exc:
        check_study_names(["a", "b"], ["SACR", "T 10", "T_10"])
    assert str(exc.value) == "markers 'T 10' and 'T_10' both become the model name 'T_10'; rename one"
    check_model_names(["T10", "t10"])  # different model names
    with pytest.raises(DataError, match=r"^d\.json: markers: 'A' appears twice$"):
        check_model_names(["A", "A"], error=DataError, where="d.json")


# --------------------------------------------------------------------------- #
# Markdown, spreadsheets, plots
# --------------------------------------------------------------------------- #
_MD = MarkdownIt("commonmark", {"html": False}).enable("table")


def _literal(name: str) -> str:
    """What a Markdown renderer must show for ``name``: the name itself, HTML-escaped."""
    text = "".join(" " if unicodedata.category(c) in ("Cc", "Zl", "Zp") else c
                   for c in unicodedata.normalize("NFC", name))
    return escapeHtml(text)


def test_markdown_text_escapes_what_markdown_and_html_would_read():
    assert markdown_text("<script>alert(1)</script>") == "&lt;script&gt;alert(1)&lt;/script&gt;"
    assert markdown_text("a|b") == "a\\|b" and markdown_text("*x*") == "\\*x\\*"
    assert markdown_text("_x_") == "\\_x\\_" and markdown_text("S1_bow") == "S1_bow"
    assert markdown_text("# h") == "\\# h" and markdown_text("[l](http://x)") == "\\[l\\](http://x)"
    assert markdown_text("a\nb") == "a b" and markdown_text("`x`") == "\\`x\\`"
    assert markdown_code("default") == "`default`" and markdown_code("a`b") == "a\\`b"


_HOSTILE = "<>&|*_`[]\\#!~()=+-.:/ \"'\n\t\x00\x07\u2028\u202e前屈é\u0301\U0001F600aZ09"


@settings(max_examples=300, deadline=None, database=None)
@given(st.text(alphabet=_HOSTILE, min_size=1, max_size=12) | st.text(min_size=1, max_size=12))
def test_markdown_text_renders_as_the_literal_name(name):
    body = name.strip(" \t\n\u2028")
    if not body:
        return
    assert _MD.renderInline(markdown_text(body)) == _literal(body)
    cell = _MD.render(f"| h |\n|---|\n| {markdown_text(body)} |\n")
    assert f"<td>{_literal(body).strip()}</td>" in cell


def test_text_cells_keep_formulas_out_of_workbooks(tmp_path):
    import openpyxl
    book = openpyxl.Workbook()
    book.active["A1"] = '=HYPERLINK("http://x","y")'
    book.active["A2"] = "+cmd"
    assert book.active["A1"].data_type == "f"
    assert text_cells(book) == 2  # the formula, and "+cmd" given Excel's quote prefix
    book.save(tmp_path / "b.xlsx")
    sheet = openpyxl.load_workbook(tmp_path / "b.xlsx").active
    cell = sheet["A1"]
    assert cell.data_type == "s" and cell.value == '=HYPERLINK("http://x","y")' and cell.quotePrefix
    assert sheet["A2"].value == "+cmd" and sheet["A2"].quotePrefix


def test_plot_text_keeps_dollars_literal():
    assert plot_text("a$\\frac{$b") == "a\\$\\frac{\\$b" and plot_text("T10") == "T10"


# --------------------------------------------------------------------------- #
# Every writer, with random names
# --------------------------------------------------------------------------- #
N_MARKERS = 6
_counter = itertools.count()


def _toml_str(s: str) -> str:
    """A TOML basic string holding ``s`` exactly."""
    out = []
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


_PIECES = ["..", "../", "/", "\\", "=HYPERLINK(\"http://x\",\"y\")", "+cmd", "-1", "@x", "<script>", "</b>",
           "|", "*", "_", "`", "#", "[a](b)", "&amp;", "$x^$", "CON", "nul", ".", " ", "前屈", "後屈", "腰椎",
           "é", "e\u0301", "\u200f", "\U0001F600", "T10", "a", "Z", "7"]
#: Refused in any name since issue 21 (tests/commands/test_text_safety.py): bidi overrides.
_BIDI = "\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069"


def _name() -> st.SearchStrategy[str]:
    """Names from hostile pieces, random text, very long ones; none with a
    control character, line break, bidi override or lone surrogate (refused
    when the study loads, see tests/commands/test_text_safety.py)."""
    alphabet = st.characters(exclude_categories=("Cs", "Cc", "Zl", "Zp"), exclude_characters='"' + _BIDI)
    piece = st.sampled_from(_PIECES) | st.text(alphabet, min_size=1, max_size=3)
    short = st.lists(piece, min_size=1, max_size=5).map("".join)
    return short | st.text(alphabet, min_size=120, max_size=200)


def _marker_label(text: str) -> str:
    """A random name made fit for a TRC label and a quoted marker spec entry:
    no double quote, tab or line break, no outer whitespace, not empty."""
    text = "".join(ch for ch in text if ch != '"' and not (ch.isspace() and ch != " ")
                   and unicodedata.category(ch) not in ("Cc", "Zl", "Zp"))
    return text.strip() or "m"


_trial_names = st.lists(_name(), min_size=4, max_size=4, unique_by=lambda n: file_key(file_stem(n)))
_marker_names = st.lists(_name().map(_marker_label), min_size=N_MARKERS, max_size=N_MARKERS,
                         unique_by=model_name)
_study_names = _name().filter(lambda n: n.strip() != "")


def _write_study(folder: Path, study: str, trials: list[str], markers: list[str], subject: str = "S1") -> Path:
    """TRC files of a planted 2-joint chain, its trials and markers renamed,
    and a problem file naming them; returns the problem file."""
    folder.mkdir(parents=True)
    pl = planted_chain(N_MARKERS, (0, 3), noise_m=0.001, duration_s=1.0, seed=3)
    lines = [f"name = {_toml_str(study)}", "markers = [" + ", ".join(_toml_str(f'"{m}"') for m in markers) + "]",
             "[plane]", 'per = "study"']
    for k, (trial, name) in enumerate(zip(pl.trials(), trials)):
        write_trc(folder / f"t{k}.trc", replace(trial, labels=tuple(markers)))
        lines += ["[[trials]]", f'file = "t{k}.trc"', f"name = {_toml_str(name)}", f"subject = {_toml_str(subject)}"]
    problem = folder / "problem.toml"
    problem.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return problem


_OSIM = ("import json, sys, opensim as osim\nm = osim.Model(sys.argv[1])\nm.initSystem()\n"
         "ms = m.getMarkerSet()\nprint(json.dumps([ms.get(i).getName() for i in range(ms.getSize())]))\n")


def _check_models(out: Path, markers: list[str], tmp: Path) -> None:
    """URDF, MJCF and .osim load in their clients, and every name is unique."""
    import mujoco
    import yourdfpy

    expected = [model_name(m) for m in markers]
    root = ET.parse(out / "robot.urdf").getroot()
    for tag in ("link", "joint"):
        names = [e.get("name") for e in root.iter(tag) if e.get("name")]
        assert len(names) == len(set(names)), names
    urdf = yourdfpy.URDF.load(str(out / "robot.urdf"))
    assert urdf.validate() and all(f"marker_{m}" in urdf.link_map for m in expected)
    model = mujoco.MjModel.from_xml_path(str(out / "robot.xml"))
    sites = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SITE, i) for i in range(model.nsite)]
    assert sites == expected
    script = tmp / "load_osim.py"
    script.write_text(_OSIM)
    done = subprocess.run([sys.executable, str(script), str(out / "robot.osim")], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads(done.stdout.strip().splitlines()[-1]) == expected


def _files(folder: Path) -> set[Path]:
    return {p for p in folder.rglob("*") if p.is_file()}


@settings(max_examples=3, deadline=None, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@example(study="../../x", trials=["../../../x", "前屈1", '=HYPERLINK("http://x","y")', "<script>|*`"],
         markers=['=HYPERLINK(1)', "腰椎4", "胸椎4", "<b>x</b>", "T 10", "+cmd"], subject="S/1|<i>")
@given(study=_study_names, trials=_trial_names, markers=_marker_names,
       subject=_name().map(_marker_label))
@pytest.mark.slow
def test_every_writer_takes_any_names(tmp_path, capsys, study, trials, markers, subject):
    work = tmp_path / f"case{next(_counter)}"
    problem = _write_study(work / "in", study, trials, markers, subject)
    out = work / "a" / "b" / "c" / "d" / "out"  # deep, so that a name walking up stays in view
    code, _, err = run(["optimize", "--mode", "paper", "--max-joints", "2", problem, "--out", out], capsys)
    assert code == 0, err
    anim = out / "anim"
    code, _, err = run(["animate", out / "design.json", "--out", anim, "--no-mp4", "--fps", "5"], capsys)
    assert code == 0, err
    written = _files(work) - _files(work / "in")
    assert written and all(out in p.parents for p in written), sorted(map(str, written))
    stems = [file_stem(t) for t in trials]
    assert {p.name for p in (out / "trajectories").iterdir()} == {f"{s}.csv" for s in stems}
    assert {p.name for p in anim.iterdir() if p.name != MANIFEST} == {f"{s}{x}" for s in stems
                                                                      for x in (".gif", "_stroboscope.png")}
    _check_models(out, markers, work)
    import openpyxl
    book = openpyxl.load_workbook(out / "bom.xlsx")
    assert not [c.coordinate for ws in book.worksheets for row in ws.iter_rows() for c in row if c.data_type == "f"]
    spec = (out / "spec.md").read_text(encoding="utf-8").replace("`trajectories/<trial>.csv`", "")
    assert "<" not in spec
    page = (out / "spec.html").read_text(encoding="utf-8")
    assert all(_literal(m) in page for m in markers)  # the marker list is a paragraph: shown as written


# --------------------------------------------------------------------------- #
# Refused when the study loads, and when design.json is read back
# --------------------------------------------------------------------------- #
MARKERS = [f"M{i}" for i in range(N_MARKERS)]


@pytest.mark.parametrize("trials, needles", [
    (["a/b", "a_b", "c", "d"], ["'a/b'", "'a_b'", "file name 'a_b'"]),
    (["Bow", "bow", "c", "d"], ["'Bow'", "'bow'", "case does not count"]),
])
def test_colliding_trial_names_exit_2_in_one_line(tmp_path, capsys, trials, needles):
    problem = _write_study(tmp_path / "in", "s", trials, MARKERS)
    out = tmp_path / "out"
    line = one_line_error(*run(["optimize", "--mode", "paper", problem, "--out", out], capsys)[::2])
    assert all(n in line for n in needles), line
    assert not out.exists() or not any(out.iterdir())


def test_colliding_marker_names_exit_2_in_one_line(tmp_path, capsys):
    problem = _write_study(tmp_path / "in", "s", ["a", "b", "c", "d"], ["M0", "T 10", "T_10", "M3", "M4", "M5"])
    out = tmp_path / "out"
    line = one_line_error(*run(["optimize", "--mode", "paper", problem, "--out", out], capsys)[::2])
    assert "'T 10' and 'T_10' both become the model name 'T_10'" in line
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize("name", ["", "  ", "a\nb"])
def test_blank_or_multiline_study_names_exit_2(tmp_path, capsys, name):
    problem = _write_study(tmp_path / "in", name, ["a", "b", "c", "d"], MARKERS)
    line = one_line_error(*run(["optimize", "--mode", "paper", problem, "--out", tmp_path / "out"], capsys)[::2])
    assert "name" in line


def test_a_walking_study_name_stays_inside_results(tmp_path, capsys, monkeypatch):
    problem = _write_study(tmp_path / "in", "../../x", ["a", "b", "c", "d"], MARKERS)
    work = tmp_path / "w" / "v"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    code, _, err = run(["optimize", "--mode", "paper", "--max-joints", "1", problem], capsys)
    assert code == 0, err
    written = _files(tmp_path) - _files(tmp_path / "in")
    assert written and all((work / "results" / file_stem("../../x")) in p.parents for p in written)
    assert json.loads((work / "results" / file_stem("../../x") / "design.json").read_text())["study"] == "../../x"
    assert file_stem("/abs/dir") == "_abs_dir" and file_stem("/abs/dir-sweep") == "_abs_dir-sweep"


def test_hand_edited_design_names_are_refused(tmp_path, capsys):
    problem = _write_study(tmp_path / "in", "s", ["a", "b", "c", "d"], MARKERS)
    out = tmp_path / "out"
    assert run(["optimize", "--mode", "paper", "--max-joints", "1", problem, "--out", out], capsys)[0] == 0
    design = json.loads((out / "design.json").read_text())
    design["motion"][0]["trial"], design["motion"][1]["trial"] = "x/y", "x_y"
    (tmp_path / "trials.json").write_text(json.dumps(design))
    with pytest.raises(DataError, match=r"trials 'x/y' and 'x_y' both become the file name 'x_y'"):
        load_design(tmp_path / "trials.json")
    design = json.loads((out / "design.json").read_text())
    i, j = [k for k, m in enumerate(design["markers"]) if m not in design["joints"]][:2]
    design["markers"][i], design["markers"][j] = "T 10", "T_10"
    (tmp_path / "markers.json").write_text(json.dumps(design))
    line = one_line_error(*run(["export", "urdf", tmp_path / "markers.json", "--out", tmp_path / "e"], capsys)[::2])
    assert "markers.json" in line and "'T 10' and 'T_10'" in line


def test_a_stimulus_trial_with_outer_spaces_is_refused_by_study_in_one_line(tmp_path, capsys):
    # a rating sheet is CSV: such a name would not survive being read back
    markers = [f"M{k}" for k in range(N_MARKERS)]
    problem = _write_study(tmp_path / "in", "s", [" bow ", "b", "c", "d"], markers)
    out = tmp_path / "out"
    code, _, err = run(["optimize", "--mode", "paper", "--max-joints", "1", problem, "--out", out], capsys)
    assert code == 0, err
    code, _, err = run(["study", out / "design.json", "--out", tmp_path / "study"], capsys)
    assert "' bow '" in one_line_error(code, err) and not (tmp_path / "study").exists()
