"""How often up and forward come out right on real recordings from other labs.

Reads the public recordings in ../shared/data (third-party samples, Millard's
stoop lifts, the Bandai bows), makes hostile variants of each (the person
turned by 30, 90, 180 and -90 degrees about up; the lab turned so that +y or
-y is up; the file's own up hint replaced by a wrong one; only the spine
markers kept, so that anatomy cannot help) and orients every variant as
``spinedesign optimize`` would (:func:`spinedesign.study.problem.orient_recordings`).

The truth: for the original files, the anatomical forward measured by hand
(pelvis, chest, feet, head markers, checked against each other; up from the
head above the feet); for a variant, the original's truth turned with it.

Each variant ends "right", "stopped" (the tool asks for --forward or --up) or
"WRONG" (silently wrong). Prints the table and, per cue, how often it decided.

    python benchmarks/orientation_survey.py
"""

from __future__ import annotations

import logging
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from spinedesign.errors import SpineDesignError
from spinedesign.recordings.readers import read_trial
from spinedesign.study.markers import parse_markers, spine_positions
from spinedesign.study.plane import PlaneOptions, Recording
from spinedesign.study.study import orient_recordings
from spinedesign.recordings.trial import Trial

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
TP = DATA / "third-party-samples"
MILLARD = DATA / "millard2017-stoop" / "VUA2UHEI" / "3D"
BANDAI = DATA / "bandai-motion"

# file, spine markers (bottom to top), true up, true forward (lab axes or vectors), by anatomy.
CASES = [
    (TP / "ktk_kinematics_tennis_serve.c3d", "SACR=mean(Derrick:LPSI,Derrick:RPSI),Derrick:T10,Derrick:C7",
     "+z", (-0.24, -0.97, 0.0)),
    (TP / "nimble_squat.c3d", "SACR=mean(SehoonVSK35:LBWT,SehoonVSK35:RBWT),SehoonVSK35:T10,SehoonVSK35:C7",
     "+y", "+z"),
    (TP / "btk_shd01.c3d", "SACR=mean(AbcdeFghijk:LPSI,AbcdeFghijk:RPSI),AbcdeFghijk:T10,AbcdeFghijk:C7",
     "+z", "+y"),
    (TP / "btk_T.trc", "SACR=mean(LBWT,RBWT),T10,C7", "+y", "-x"),
    (TP / "bvhpython_test_freebvh_mixamo.bvh",
     "mixamorig:Hips,mixamorig:Spine,mixamorig:Spine1,mixamorig:Spine2,mixamorig:Neck,mixamorig:Head", "+y", "+x"),
]
CASES += [(f, "SACR=mean(LPSI,RPSI),T10,C7", "+z", "+x") for f in sorted(MILLARD.glob("*.c3d"))]
CASES += [(f, "Hips,Spine,Chest,Neck,Head", "+y", "toes") for f in sorted(BANDAI.glob("*/data/*.bvh"))]


def _vec(axis) -> np.ndarray:
    if isinstance(axis, str):
        v = np.zeros(3)
        v["xyz".index(axis[1])] = 1.0 if axis[0] == "+" else -1.0
        return v
    v = np.asarray(axis, float)
    return v / np.linalg.norm(v)


def _toes_ahead(trial: Trial, up: np.ndarray) -> np.ndarray:
    """The Bandai skeleton's forward: its toe joints ahead of its ankles, mean over frames."""
    idx = {lab: i for i, lab in enumerate(trial.labels)}
    p = trial.positions
    v = (p[:, idx["Toes_L"]] + p[:, idx["Toes_R"]] - p[:, idx["Foot_L"]] - p[:, idx["Foot_R"]]).mean(axis=0)
    v = v - (v @ up) * up
    return v / np.linalg.norm(v)


def _rotation(axis: np.ndarray, deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    k = axis / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * kx @ kx


def _variants(trial: Trial, up: np.ndarray, spine_labels: set[str]):
    """(name, trial, rotation) for each hostile variant."""
    yield "original", trial, np.eye(3)
    for deg in (30, 90, 180, -90):
        yield f"turned {deg:+d} deg", _rotated(trial, _rotation(up, deg)), _rotation(up, deg)
    for target in ("+y", "-y", "+z"):
        r = _align(up, _vec(target))
        if not np.allclose(r, np.eye(3)):
            yield f"lab turned, {target} up", _rotated(trial, r), r
    wrong = next(a for a in ("+z", "+y", "+x") if not np.allclose(_vec(a), up))
    yield f"file says up {wrong}", Trial(trial.name, trial.labels, trial.positions, trial.rate_hz, trial.source,
                                         trial.file_units, wrong), np.eye(3)
    keep = [i for i, lab in enumerate(trial.labels) if lab in spine_labels]
    yield "spine markers only", Trial(trial.name, tuple(trial.labels[i] for i in keep), trial.positions[:, keep],
                                      trial.rate_hz, trial.source, trial.file_units, None), np.eye(3)


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A proper rotation taking unit vector a to b."""
    c = float(a @ b)
    if c > 1 - 1e-12:
        return np.eye(3)
    if c < -1 + 1e-12:
        perp = np.cross(a, [1.0, 0, 0]) if abs(a[0]) < 0.9 else np.cross(a, [0, 1.0, 0])
        return _rotation(perp, 180.0)
    return _rotation(np.cross(a, b), np.degrees(np.arccos(c)))


def _rotated(trial: Trial, r: np.ndarray) -> Trial:
    return Trial(trial.name, trial.labels, trial.positions @ r.T, trial.rate_hz, trial.source, trial.file_units, None)


def main() -> int:
    if not DATA.is_dir():
        print("shared data absent")
        return 0
    logging.disable(logging.WARNING)
    outcomes, decided_by, rows = Counter(), Counter(), []
    t0 = time.perf_counter()
    for path, markers, up_s, fwd_s in CASES:
        trial = read_trial(path)
        points = parse_markers(markers)
        labels = {lab for p in points for lab in p.labels}
        up = _vec(up_s)
        fwd_true = _toes_ahead(trial, up) if fwd_s == "toes" else _vec(fwd_s)
        for name, variant, r in _variants(trial, up, labels):
            spine = spine_positions(variant, points)
            rec = Recording(path.stem, variant, spine, max(1, int(round(0.5 * variant.rate_hz))))
            want_up = r @ up
            try:
                _, keys, frames = orient_recordings([rec], ["S1"], "auto", PlaneOptions())
                frame = frames[keys[0]]
                ok_up = float(frame.up @ want_up) > 0.99
                ok_fwd = float(frame.forward @ (r @ fwd_true)) > 0
                verdict = "right" if ok_up and ok_fwd else "WRONG"
                how = frame.forward_source
                decided_by[how] += 1
                note = frame.orientation.get("agreement", "")
            except SpineDesignError as exc:
                verdict, how, note = "stopped", "-", str(exc).split(": ", 1)[-1][:70]
            outcomes[verdict] += 1
            rows.append((path.name[:34], name, verdict, how, note))
    width = max(len(r[0]) for r in rows)
    for row in rows:
        print(f"{row[0]:<{width}}  {row[1]:<20} {row[2]:<8} {row[3]:<12} {row[4]}")
    total = sum(outcomes.values())
    print(f"\n{total} variants of {len(CASES)} recordings in {time.perf_counter() - t0:.1f} s: "
          + ", ".join(f"{k} {v} ({v / total:.0%})" for k, v in outcomes.most_common()))
    print("decided by: " + ", ".join(f"{k} {v}" for k, v in decided_by.most_common()))
    originals = [r for r in rows if r[1] == "original"]
    print(f"the {len(originals)} original recordings: "
          + ", ".join(f"{k} {v}" for k, v in Counter(r[2] for r in originals).most_common())
          + "; decided by " + ", ".join(f"{k} {v}" for k, v in Counter(r[3] for r in originals).most_common()))
    return 1 if outcomes["WRONG"] else 0


if __name__ == "__main__":
    sys.exit(main())
