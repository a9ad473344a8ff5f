"""Library errors name settings (``constraints.max_joints``); the command line
shows them as its flags (``--max-joints``), so that what it prints is what it
printed when the library named the flags itself."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pandas as pd
from _paths import SRC
import pytest
import typer

from _cli import one_line_error, run
from spinedesign import api
from spinedesign.cli import FLAGS, app, flagged
from spinedesign.errors import InfeasibleError, ProblemError, SpineDesignError, renamed
from spinedesign.sweep.run import Axis, SweepOptions, plan_cases, run_sweep

FLAG = re.compile(r"(?<![\w-])--[a-z]")


def _too_many_joints(tmp_path: Path) -> InfeasibleError:
    spec = api.build_problem([], api.Overrides(max_joints=9))
    with pytest.raises(InfeasibleError) as exc:
        api.optimize(spec, tmp_path / "lib")
    return exc.value


def test_the_command_line_prints_the_flag_of_a_library_error(tmp_path, capsys):
    line = one_line_error(*run(["optimize", "--max-joints", "9", "--out", tmp_path / "o"], capsys)[::2])
    assert line == "spinedesign: error: --max-joints 9: 9 markers give only 8 joint places"
    assert line == f"spinedesign: error: {flagged(_too_many_joints(tmp_path))}"
    assert not (tmp_path / "o").exists()


def test_the_library_error_names_the_setting_and_no_flag(tmp_path):
    exc = _too_many_joints(tmp_path)
    assert str(exc) == "constraints.max_joints 9: 9 markers give only 8 joint places"
    assert exc.settings == ("constraints.max_joints",) and not FLAG.search(str(exc))


def test_a_problem_files_key_is_shown_as_written(tmp_path, capsys):
    """A key that says where a problem file is wrong is no setting to rename."""
    default = api.default_problem_path()
    problem = tmp_path / "p.toml"
    problem.write_text(f"base_dir = {str(default.parent)!r}\n"
                       + default.read_text().replace("max_joints = 4\n", "max_joints = 30\n"))
    line = one_line_error(*run(["optimize", problem, "--out", tmp_path / "o"], capsys)[::2])
    assert "constraints.max_joints: must be at most 24" in line and "--max-joints" not in line
    line = one_line_error(*run(["optimize", "--max-joints", "30", "--out", tmp_path / "o"], capsys)[::2])
    assert line.endswith("--max-joints 30: must be at most 24 (constraints.max_joints)")


def test_keys_to_set_get_their_flag_beside_them():
    exc = ProblemError("bow: cannot tell which lab axis is up (...); set plane.up, e.g. +z", keys=("plane.up",))
    assert flagged(exc) == "bow: cannot tell which lab axis is up (...); set plane.up (--up), e.g. +z"
    exc = ProblemError("set plane.forward or plane.per to subject", keys=("plane.forward", "plane.per"))
    assert flagged(exc) == "set plane.forward (--forward) or plane.per (--plane-per) to subject"


def test_only_whole_declared_names_are_replaced():
    names = {"constraints.joint_range_deg": "--joint-range", "search.joints": "--joints",
             "search.joints_x": "--joints-x"}
    text = ("constraints.joint_range_deg 'a': e.g. constraints.joint_range_deg=-3,17 "
            "(constraints.joint_range_deg.0; problem: sweep.constraints.joint_range_deg; "
            "/tmp/constraints.joint_range_deg/x; 'search.joints'; search.joints_x; search.joints.")
    assert renamed(text, names, ["constraints.joint_range_deg", "search.joints", "search.joints_x"]) == (
        "--joint-range 'a': e.g. --joint-range=-3,17 (constraints.joint_range_deg.0; problem: "
        "sweep.constraints.joint_range_deg; /tmp/constraints.joint_range_deg/x; 'search.joints'; --joints-x; "
        "--joints.")
    assert renamed(text, names) == text  # nothing declared, nothing renamed
    assert renamed("search.joints x", {}, ["search.joints"]) == "search.joints x"  # a name without a flag stays


def _options() -> dict[str, set[str]]:
    """Each command's option flags, as typer builds them."""
    group = typer.main.get_command(app)
    out = {}
    for name, command in group.commands.items():
        out[name] = {flag for p in command.params for flag in (*p.opts, *p.secondary_opts) if flag.startswith("--")}
    return out


def test_every_setting_name_maps_to_a_real_option():
    options = _options()
    every = set().union(*options.values())
    for name, flag in FLAGS.items():
        assert re.fullmatch(r"[a-z_]+(\.[a-z0-9_]+)+", name), f"{name}: a setting name is dotted, never a plain word"
        group = name.split(".", 1)[0]
        if group in options:  # an option of one command: that command has it
            assert flag in options[group], f"{name}: {flag} is no option of spinedesign {group}"
        else:
            assert flag in every, f"{name}: {flag} is no option of any command"


def _library_modules() -> list[Path]:
    return sorted(p for p in SRC.rglob("*.py") if p.name != "cli.py")


def _is_error(node: ast.AST) -> bool:
    func = node.func if isinstance(node, ast.Call) else None
    name = getattr(func, "id", getattr(func, "attr", ""))
    return isinstance(name, str) and name.endswith("Error")


def _strings(node: ast.AST) -> list[str]:
    return [n.value for n in ast.walk(node) if isinstance(n, ast.Constant) and isinstance(n.value, str)]


def test_no_library_error_names_a_flag():
    found = []
    for path in _library_modules():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Raise) or (isinstance(node, ast.Call) and _is_error(node)):
                found += [f"{path.relative_to(SRC)}:{node.lineno}: {s!r}" for s in _strings(node) if FLAG.search(s)]
    assert not found, "library errors name settings, not flags:\n" + "\n".join(found)


def test_every_declared_setting_has_a_flag():
    """Each name given as ``settings=``/``keys=`` in the library is in FLAGS
    (a name missing there would reach the command line unmapped)."""
    declared = []
    for path in _library_modules():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Call) and _is_error(node):
                for kw in node.keywords:
                    if kw.arg in ("settings", "keys") and isinstance(kw.value, ast.Tuple):
                        declared += [(path.name, e.value) for e in kw.value.elts
                                     if isinstance(e, ast.Constant) and isinstance(e.value, str)]
    assert len(declared) > 30
    assert [d for d in declared if d[1] not in FLAGS] == []


def test_a_setting_error_survives_pickling():
    """Sweep workers send errors between processes."""
    import pickle

    exc = pickle.loads(pickle.dumps(InfeasibleError("constraints.max_joints 9: x", settings=("constraints.max_joints",))))
    assert isinstance(exc, SpineDesignError) and flagged(exc) == "--max-joints 9: x"


@pytest.mark.slow
def test_a_sweeps_stored_reasons_name_settings_as_its_caller_does(tmp_path, capsys):
    """The library stores setting names; the command line stores (and prints) its flags, as before."""
    spec = api.build_problem([], api.Overrides(mode="paper"))
    cases = plan_cases(spec, [Axis("constraints.max_joints", (1, 9))])
    lib = run_sweep(cases, tmp_path / "lib", SweepOptions(workers=1))
    assert lib.table.reason.iloc[1] == "constraints.max_joints 9: 9 markers give only 8 joint sites"
    code, _, err = run(["sweep", "--mode", "paper", "--max-joints", "1,9", "--workers", "1", "--out",
                        tmp_path / "cli"], capsys)
    assert code == 0 and "infeasible: --max-joints 9: 9 markers give only 8 joint sites" in err
    table = pd.read_csv(tmp_path / "cli" / "sweep.csv")
    # the CSV cell starts with "-", so it is written as text a spreadsheet will not evaluate
    assert table.reason.iloc[1] == "'--max-joints 9: 9 markers give only 8 joint sites"
    stored = [(tmp_path / "cli" / "cases" / f"{c}.json").read_text() for c in table.case]
    assert '"reason": "--max-joints 9: 9 markers give only 8 joint sites"' in stored[1]
