"""Survey kinds for output folders and design files: a planted journal, a
folder without a manifest, recordings that never bend, hand-edited
design.json values (issue 21)."""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import numpy as np

from _survey_tools import refused, spinedesign, tree
from spinedesign.api import default_problem_path
from spinedesign.files.transaction import JOURNAL, MANIFEST
from spinedesign.recordings.readers import read_trial, write_trc
from spinedesign.recordings.trial import Trial

DATA = default_problem_path().parent
NINE = "SACR,L4,L2,T12,T10,T8,T6,T3,C7"


def _design(tmp: Path) -> Path:
    """A real results folder (paper mode, two joints), made once."""
    out = tmp / "made"
    if not (out / "design.json").exists():
        spinedesign("optimize", "--mode", "paper", "--max-joints", "2", "--out", out)
    return out


def _planted_journal(tmp: Path, name: str, journal: dict) -> tuple[bool, str]:
    victim = tmp / f"victim-{name}"
    victim.mkdir()
    (victim / "keep.txt").write_text("precious")
    shared = tmp / f"shared-{name}"
    shared.mkdir()
    shutil.copy(_design(tmp) / "design.json", shared / "design.json")
    entries = {"new": ".spinedesign-new-1-x", "old": ".spinedesign-old-1-x", "remove": [], "add": [], "files": []}
    entries.update({k: (v.replace("VICTIM", str(victim)) if isinstance(v, str) else v) for k, v in journal.items()})
    (shared / JOURNAL).write_text(json.dumps(entries))
    before = tree(tmp)
    code, _, err = spinedesign("export", "links", shared / "design.json", "--out", shared)
    ok, said = refused(code, err, str(shared / JOURNAL), "nothing was replayed")
    untouched = tree(tmp) == before
    return ok and untouched, said + ("" if untouched else "; FILES CHANGED")


def _no_manifest(tmp: Path) -> tuple[bool, str]:
    copy_ = tmp / "copied"
    shutil.copytree(_design(tmp), copy_)
    (copy_ / MANIFEST).unlink()
    (copy_ / "links.csv").write_text("the user's own links\n")
    before = tree(copy_)
    code, _, err = spinedesign("export", "links", copy_ / "design.json", "--out", copy_, "--force")
    ok, said = refused(code, err, "links.csv", "was not written by spinedesign")
    return ok and tree(copy_) == before, said


def _never_bends(tmp: Path, motion: str) -> tuple[bool, str]:
    trial = read_trial(DATA / "S1_bow.trc")
    pos = np.repeat(trial.positions[:1], trial.n_frames, axis=0)
    if motion == "translating":
        pos = pos + np.linspace(0, 1, trial.n_frames)[:, None, None] * np.array([1.0, 0.3, 0.0])
    path = tmp / f"{motion}.trc"
    write_trc(path, Trial(trial.name, trial.labels, pos, trial.rate_hz))
    code, _, err = spinedesign("optimize", "--mode", "paper", "--markers", NINE, path, "--out", tmp / f"o-{motion}")
    ok, said = refused(code, err, "the spine never bends")
    return ok and not (tmp / f"o-{motion}").exists(), said


def _edited_design(tmp: Path, name: str, edit, needle: str, command: str) -> tuple[bool, str]:
    design = json.loads((_design(tmp) / "design.json").read_text())
    edit(design)
    path = tmp / f"{name}.json"
    path.write_text(json.dumps(design))
    args = ["export", "all"] if command == "export" else [command]
    code, _, err = spinedesign(*args, path, "--out", tmp / f"o-{name}-{command}")
    return refused(code, err, needle)


def _set(*keys_and_value):
    *keys, value = keys_and_value

    def edit(d):
        for k in keys[:-1]:
            d = d[k]
        d[keys[-1]] = copy.deepcopy(value)
    return edit


def cases(tmp: Path) -> list[tuple]:
    journals = {
        "absolute new": {"new": "VICTIM"},
        "old ../": {"old": "../victim-j1"},
        "remove outside": {"remove": ["../victim-j2/keep.txt"]},
        "add ../../planted/evil.sh": {"add": ["../../planted/evil.sh"]},
        "remove /etc/hostname": {"remove": ["/etc/hostname"]},
    }
    edits = {
        "rate_hz Infinity": (_set("motion", 0, "rate_hz", float("inf")), "rate_hz"),
        "rate_hz 1e300": (_set("motion", 0, "rate_hz", 1e300), "rate_hz"),
        "rate_hz 1e-300": (_set("motion", 0, "rate_hz", 1e-300), "rate_hz"),
        "origin_mm NaN": (_set("origin_mm", [float("nan"), 0.0]), "origin_mm"),
        "2,000 joints": (lambda d: d.__setitem__("joints", d["joints"] * 1000), "joints"),
        "a lone surrogate in the study name": (_set("study", "ab\ud800c"), "lone surrogate"),
    }
    return [
        *[(f"planted journal: {k}", "custom", lambda i=i, j=j: _planted_journal(tmp, f"j{i}", j))
          for i, (k, j) in enumerate(journals.items())],
        ("--force into a copied folder without its manifest", "custom", lambda: _no_manifest(tmp)),
        ("a recording that never moves", "custom", lambda: _never_bends(tmp, "still")),
        ("a recording that only translates", "custom", lambda: _never_bends(tmp, "translating")),
        *[(f"design.json {k} to {c}", "custom", lambda i=i, e=e, n=n, c=c: _edited_design(tmp, f"d{i}", e, n, c))
          for i, (k, (e, n)) in enumerate(edits.items()) for c in ("export", "animate")],
    ]
