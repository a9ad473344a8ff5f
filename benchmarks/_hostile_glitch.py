"""Survey cases: glitched copies of a bundled trial through ``optimize``.

Each case plants spikes (1 m, 100 mm, a 3-frame burst, one beside a gap,
one on the first frame) in S1_bow.trc and runs paper mode in a subprocess.
It is ok when the command exits 0, its warning names every planted marker
and frame (1-based, as the TRC file numbers them), and the design (joints, RMS within 3 %) is the clean one's.
"""

from __future__ import annotations

import functools
import json
import subprocess
import sys
from pathlib import Path

from spinedesign.api import default_problem_path

DATA = default_problem_path().parent
MARKERS = "SACR,L4,L2,T12,T10,T8,T6,T3,C7"
#: (kind, {(marker, 0-based frame): mm added to x, y, z, or None for a gap})
PLANTS = [
    ("glitch: one marker 1 m off in one frame", {("T10", 240): (1000, 0, 0)}),
    ("glitch: 100 mm sideways", {("T10", 240): (0, 100, 0)}),
    ("glitch: a 3-frame burst", {("C7", 500): (500, 0, 0), ("C7", 501): (200, 400, 0), ("C7", 502): (0, -300, 200)}),
    ("glitch: beside a gap", {("L2", 300): None, ("L2", 301): None, ("L2", 302): (0, 0, -200)}),
    ("glitch: the first frame and several markers", {("T6", 0): (300, 0, 0), ("SACR", 100): (0, 200, 0),
                                                    ("T3", 100): (0, 0, 300)}),
]


def glitched_trc(path: Path, plants: dict, source: Path = DATA / "S1_bow.trc") -> Path:
    """A copy of a bundled TRC file (mm) with samples moved or blanked."""
    lines = source.read_text().splitlines(keepends=True)
    labels = [h for h in lines[3].rstrip("\n").split("\t")[2:] if h.strip()]
    rows = {ln.split("\t", 1)[0]: i for i, ln in enumerate(lines[5:], 5)}
    for (marker, frame), offset in plants.items():
        row = rows[str(frame + 1)]  # TRC frame numbers start at 1
        cells = lines[row].rstrip("\n").split("\t")
        col = 2 + 3 * labels.index(marker)
        for k in range(3):
            cells[col + k] = "" if offset is None else repr(float(cells[col + k]) + offset[k])
        lines[row] = "\t".join(cells) + "\n"
    path.write_text("".join(lines))
    return path


def optimize(trc: Path, out: Path) -> tuple[int, str, dict | None]:
    """Exit code, stderr and design.json of paper-mode optimize on one file."""
    argv = [sys.executable, "-m", "spinedesign", "optimize", str(trc), "--markers", MARKERS, "--mode", "paper",
            "--max-joints", "4", "--out", str(out)]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    design = json.loads((out / "design.json").read_text()) if (out / "design.json").exists() else None
    return done.returncode, done.stderr, design


def cases(tmp: Path) -> list[tuple]:
    """(kind, "custom", check) per planted glitch; check() -> (ok, said)."""
    folder = tmp / "glitch"
    folder.mkdir(exist_ok=True)

    @functools.cache
    def clean() -> dict:
        code, err, design = optimize(glitched_trc(folder / "S1_bow.trc", {}), folder / "out_clean")
        assert code == 0 and design is not None, err
        return design

    def case(k: int, plants: dict):
        def check() -> tuple[bool, str]:
            sub = folder / f"case{k}"
            sub.mkdir(exist_ok=True)
            code, err, design = optimize(glitched_trc(sub / "S1_bow.trc", plants), sub / "out")
            warning = next((ln for ln in err.splitlines() if "dropped as" in ln), "")
            named = all(f"{m} at frame {f + 1} " in warning for (m, f), off in plants.items() if off is not None)
            same = design is not None and design["joints"] == clean()["joints"] and \
                abs(design["rms_mm"] - clean()["rms_mm"]) <= 0.03 * clean()["rms_mm"]
            said = (f"exit {code}; {warning or 'no glitch warning'}; design "
                    f"{design['joints'] if design else None} RMS {design['rms_mm'] if design else None} mm vs clean "
                    f"{clean()['joints']} RMS {clean()['rms_mm']} mm")
            return code == 0 and named and same, said
        return check

    return [(kind, "custom", case(k, plants)) for k, (kind, plants) in enumerate(PLANTS)]


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        for kind, _, check in cases(Path(d)):
            ok, said = check()
            print(f"{'ok ' if ok else 'BAD'} {kind}: {said}")
