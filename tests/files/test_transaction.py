"""The output set as one transaction (spinedesign.files.transaction): swap and
in-folder commits, ownership by manifest, recovery after a crash, and
Ctrl-C in each phase of ``optimize`` (in-process, a real SIGINT)."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import pytest

from spinedesign import api, pipeline
from spinedesign.outputs import exports as export
from spinedesign.files import transaction
from spinedesign.errors import OutputError
from spinedesign.files.transaction import MANIFEST, OutputSet

from _cli import one_line_error, run


def _render(folder: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        (folder / rel).write_text(text)


def _write(out: Path, files: dict[str, str], force: bool = False, replace_set: bool = True) -> list[Path]:
    names = sorted({rel.split("/")[0] for rel in files})
    with OutputSet(out, names, force, replace_set=replace_set) as outputs:
        _render(outputs.scratch, files)
        return outputs.commit()


def _tree(folder: Path) -> dict[str, str]:
    return {p.relative_to(folder).as_posix(): p.read_text() for p in sorted(folder.rglob("*")) if p.is_file()}


def _residue(out: Path) -> list[str]:
    inside = [p.name for p in out.iterdir() if p.name.startswith(".spinedesign-") and p.name != MANIFEST] \
        if out.is_dir() else []
    beside = [p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.spinedesign-")]
    return inside + beside


def test_a_new_set_replaces_the_old_one_whole_and_keeps_the_users_files(tmp_path):
    out = tmp_path / "out"
    _write(out, {"a.txt": "old a", "b.txt": "old b", "traj/x.csv": "old x", "traj/gone.csv": "old gone"})
    (out / "mine.txt").write_text("user")
    (out / "traj" / "notes.txt").write_text("user notes")
    _write(out, {"a.txt": "new a", "traj/x.csv": "new x"}, force=True)
    tree = _tree(out)
    assert {k: v for k, v in tree.items() if k != MANIFEST} == {
        "a.txt": "new a", "traj/x.csv": "new x", "mine.txt": "user", "traj/notes.txt": "user notes"}
    assert sorted(json.loads(tree[MANIFEST])["files"]) == ["a.txt", "traj/x.csv"]
    assert _residue(out) == []


def test_without_force_existing_outputs_are_refused_before_any_work(tmp_path):
    out = tmp_path / "out"
    _write(out, {"a.txt": "old"})
    with pytest.raises(OutputError, match=r"a\.txt: exists; use output\.force"):
        OutputSet(out, ["a.txt"], force=False)
    assert _tree(out)["a.txt"] == "old" and _residue(out) == []


def test_a_file_the_tool_did_not_write_is_never_replaced_even_with_force(tmp_path):
    out = tmp_path / "out"
    _write(out, {"a.txt": "ours"})
    (out / "b.txt").write_text("the user's")
    with pytest.raises(OutputError, match=r"b\.txt: exists and was not written by spinedesign"):
        OutputSet(out, ["a.txt", "b.txt"], force=True)
    # inside an output folder it is found at the commit, when the files are known
    (out / "traj").mkdir()
    (out / "traj" / "x.csv").write_text("the user's")
    with pytest.raises(OutputError, match=r"traj/x\.csv: exists and was not written"):
        _write(out, {"traj/x.csv": "ours"}, force=True)
    assert (out / "traj" / "x.csv").read_text() == "the user's" and (out / "a.txt").read_text() == "ours"
    assert _residue(out) == []


def test_a_folder_without_a_manifest_owns_nothing_even_with_force(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "a.txt").write_text("the user's")
    (out / "traj").mkdir()
    (out / "traj" / "notes.csv").write_text("the user's notes")
    with pytest.raises(OutputError, match=r"a\.txt: exists and was not written by spinedesign \(the folder has no "
                                          r"\.spinedesign-manifest\.json\); move it away"):
        _write(out, {"a.txt": "new"}, force=True)
    with pytest.raises(OutputError, match=r"traj/notes\.csv: exists and was not written"):
        _write(out, {"traj/notes.csv": "ours"}, force=True)
    _write(out, {"traj/x.csv": "ours", "b.txt": "ours"}, force=True)  # other names: the user's files stay
    assert _tree(out)["a.txt"] == "the user's" and _tree(out)["traj/notes.csv"] == "the user's notes"
    assert _tree(out)["traj/x.csv"] == "ours" and _residue(out) == []


def test_an_unreadable_manifest_owns_nothing(tmp_path):
    out = tmp_path / "out"
    _write(out, {"a.txt": "ours"})
    (out / MANIFEST).write_text("{")
    with pytest.raises(OutputError, match="was not written by spinedesign"):
        _write(out, {"a.txt": "new"}, force=True)
    assert (out / "a.txt").read_text() == "ours"


def _planted_journal(out: Path, **entries) -> None:
    journal = {"new": ".spinedesign-new-1-x", "old": ".spinedesign-old-1-x", "remove": [], "add": [], "files": []}
    journal.update(entries)
    out.mkdir(parents=True, exist_ok=True)
    (out / transaction.JOURNAL).write_text(json.dumps(journal))


@pytest.mark.parametrize("entries, shown", [
    ({"new": "/tmp"}, "'/tmp'"),
    ({"old": "../victim"}, "'../victim'"),
    ({"new": "innocent"}, "'innocent'"),
    ({"remove": ["../victim/keep.txt"]}, "'../victim/keep.txt'"),
    ({"remove": ["/etc/hostname"]}, "'/etc/hostname'"),
    ({"add": ["../../planted/evil.sh"]}, "'../../planted/evil.sh'"),
    ({"add": ["a/./b"]}, "'a/./b'"),
    ({"files": [7]}, "7"),
    ({"remove": ["link/keep.txt"]}, "'link/keep.txt'"),
])
def test_a_planted_journal_that_leaves_the_folder_is_refused_and_kept(tmp_path, entries, shown):
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "keep.txt").write_text("precious")
    out = tmp_path / "sub" / "shared"
    out.mkdir(parents=True)
    (out / "link").symlink_to(victim)
    (out / "design.json").write_text("{}")
    _planted_journal(out, **entries)
    before = _tree(tmp_path)
    with pytest.raises(OutputError) as caught:
        transaction.recover(out)
    line = str(caught.value)
    assert line.startswith(f"{out / transaction.JOURNAL}: names {shown}, which ") and "\n" not in line
    assert "nothing was replayed" in line
    assert _tree(tmp_path) == before  # nothing moved, deleted or added anywhere; the journal is still there
    with pytest.raises(OutputError, match="nothing was replayed"):
        _write(out, {"robot.urdf": "u"})  # every command refuses the folder the same way


def test_export_into_a_folder_with_a_planted_journal_is_one_line_and_deletes_nothing(tmp_path, capsys):
    code, _, _ = run(["optimize", "--mode", "paper", "--max-joints", "1", "--out", tmp_path / "run"], capsys)
    assert code == 0
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "keep.txt").write_text("precious")
    shared = tmp_path / "shared"
    shared.mkdir()
    (shared / "design.json").write_bytes((tmp_path / "run" / "design.json").read_bytes())
    _planted_journal(shared, new=str(victim), old="../victim", remove=["../victim/keep.txt"],
                     add=["../../planted/evil.sh"])
    code, _, err = run(["export", "links", shared / "design.json", "--out", shared], capsys)
    line = one_line_error(code, err)
    assert "nothing was replayed" in line and str(shared) in line
    assert (victim / "keep.txt").read_text() == "precious" and (shared / transaction.JOURNAL).exists()
    assert not (shared / "links.csv").exists()


def test_a_partial_export_keeps_the_rest_of_the_set(tmp_path):
    out = tmp_path / "out"
    _write(out, {"design.json": "d", "robot.urdf": "u1", "spec.md": "s"})
    _write(out, {"robot.urdf": "u2"}, force=True, replace_set=False)
    tree = _tree(out)
    assert (tree["design.json"], tree["robot.urdf"], tree["spec.md"]) == ("d", "u2", "s")
    assert sorted(json.loads(tree[MANIFEST])["files"]) == ["design.json", "robot.urdf", "spec.md"]


def test_the_current_folder_is_written_in_place_with_a_journal(tmp_path, monkeypatch):
    out = tmp_path / "out"
    _write(out, {"a.txt": "old a", "b.txt": "old b"})
    (out / "mine.txt").write_text("user")
    monkeypatch.chdir(out)
    inode = out.stat().st_ino
    _write(Path("."), {"a.txt": "new a", "c.txt": "new c"}, force=True)
    assert out.stat().st_ino == inode  # not swapped: the shell's folder stays
    assert {k: v for k, v in _tree(out).items() if k != MANIFEST} == {"a.txt": "new a", "c.txt": "new c",
                                                                       "mine.txt": "user"}
    assert _residue(out) == []


def test_an_in_folder_commit_killed_half_way_is_completed_by_the_next_run(tmp_path, monkeypatch):
    out = tmp_path / "out"
    _write(out, {"a.txt": "old a", "b.txt": "old b", "c.txt": "old c"})
    monkeypatch.chdir(out)
    real = os.replace
    moves = {"n": 0}

    def dying_replace(src, dst):
        moves["n"] += 1
        if moves["n"] >= 3:  # after two of the moves the power goes: nothing more happens
            raise SystemExit("killed")
        return real(src, dst)

    monkeypatch.setattr(transaction.os, "replace", dying_replace)
    with pytest.raises(SystemExit):
        _write(Path("."), {"a.txt": "new a", "b.txt": "new b"}, force=True)
    monkeypatch.setattr(transaction.os, "replace", real)
    assert (out / transaction.JOURNAL).exists()
    transaction.recover(out)  # what the next run does first
    assert {k: v for k, v in _tree(out).items() if k != MANIFEST} == {"a.txt": "new a", "b.txt": "new b"}
    assert _residue(out) == []


def test_scratch_folders_of_a_killed_run_are_removed_by_the_next(tmp_path):
    out = tmp_path / "out"
    _write(out, {"a.txt": "a"})
    dead = 2 ** 22 + 12345  # above pid_max's default: no such process
    (tmp_path / f".out.spinedesign-new-{dead}-abc").mkdir()
    (out / f".spinedesign-new-{dead}-abc").mkdir()
    (out / ".spinedesign-fit-x1y2").mkdir()  # an old-style one, without a process id
    live = tmp_path / f".out.spinedesign-new-{os.getpid()}-zzz"
    live.mkdir()
    with OutputSet(out, ["b.txt"]):
        pass
    assert _residue(out) == [live.name]


def test_a_failure_while_rendering_leaves_the_old_set_and_no_scratch(tmp_path):
    out = tmp_path / "out"
    _write(out, {"a.txt": "old"})
    with pytest.raises(RuntimeError):
        with OutputSet(out, ["a.txt"], force=True) as outputs:
            (outputs.scratch / "a.txt").write_text("half")
            raise RuntimeError("disk on fire")
    assert (out / "a.txt").read_text() == "old" and _residue(out) == []


def test_a_file_as_the_output_folder_is_refused(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match="exists and is not a folder"):
        OutputSet(tmp_path / "f", ["a.txt"])


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_output_folder_is_answered_before_the_search(tmp_path, capsys, monkeypatch):
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o555)
    searched = []
    monkeypatch.setattr(api, "search_study", lambda *a, **k: searched.append(1))
    try:
        code, _, err = run(["optimize", "--mode", "paper", "--out", out], capsys)
    finally:
        out.chmod(0o755)
    assert "cannot be written" in one_line_error(code, err) and not searched


# --------------------------------------------------------------------------- #
# Ctrl-C in each phase of optimize: a real SIGINT to this process
# --------------------------------------------------------------------------- #
def _interrupting(fn):
    def wrapped(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)
        return fn(*args, **kwargs)
    return wrapped


@pytest.mark.parametrize("phase", ["load_study", "search_study", "finish", "render_outputs", "render_robot"])
@pytest.mark.slow
def test_ctrl_c_in_each_phase_writes_nothing_and_exits_130(phase, tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    stage = pipeline if phase in ("search_study", "finish", "render_robot") else api  # where optimize looks it up
    monkeypatch.setattr(stage, phase, _interrupting(getattr(stage, phase)))
    code, _, err = run(["optimize", "--mode", "paper", "--max-joints", "1", "--out", out], capsys)
    assert code == 130 and err.strip().splitlines() == ["spinedesign: interrupted; nothing written"], err
    assert not out.exists() and _residue(out) == []


@pytest.mark.slow
def test_ctrl_c_during_the_swap_takes_effect_after_it(tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    monkeypatch.setattr(OutputSet, "_swap", _interrupting(OutputSet._swap))
    code, _, err = run(["optimize", "--mode", "paper", "--max-joints", "1", "--out", out], capsys)
    assert code == 130 and "interrupted; the new outputs in" in err and "were complete" in err
    assert (out / "design.json").exists() and (out / "robot.urdf").exists() and _residue(out) == []


@pytest.mark.slow
def test_sigterm_during_export_exits_143(tmp_path, capsys, monkeypatch, paper_made):
    monkeypatch.setattr(export, "_render", lambda *a: os.kill(os.getpid(), signal.SIGTERM))
    code, _, err = run(["export", "all", paper_made / "design.json", "--out", tmp_path / "x"], capsys)
    assert code == 143 and err.strip() == "spinedesign: interrupted; nothing written"
    assert not (tmp_path / "x").exists()

