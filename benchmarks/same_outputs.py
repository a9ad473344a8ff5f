"""Byte-for-byte: do two versions of spinedesign write the same outputs?

    python benchmarks/same_outputs.py [--ref REV] [--quick]

Runs the same commands with the code of ``REV`` (default: the commit before
the architecture change) and with the working tree, one after the other in
the same folder (outputs record their input paths), and compares every file
they write byte for byte, and what each command prints. The commands: the
bundled study (design mode, ``--max-joints 4`` as in the README, and paper
mode), a planted 9-marker chain given as recording files on the command line
(turned 150 degrees and lying with +y up, in both modes), ``export all``, a
sweep, ``animate`` and ``study`` (the impression stimuli), and, when
../shared/data is present, a third-party C3D on the command line (refused)
and the Bandai bows' problem file (BVH).

Timings are the only thing allowed to differ: the ``*_seconds`` and
``elapsed_s`` of design.json and sweep records, and the ``in 12.3 s`` a
command prints, are masked before the comparison, as is the path of the
package's own folder (the bundled recordings live in it); nothing else is. Exits 1 on any difference.
"""

from __future__ import annotations

import argparse
import filecmp
import os
import re
import shutil
import subprocess
import sys
import tarfile
import io
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "out" / "same_outputs"
BASELINE = "3408111"  # main before issue 12 (one shape for both modes)
SHARED = ROOT.parent / "shared" / "data"

PLANTED = """
import sys
from pathlib import Path
from spinedesign.synthetic.planted import planted_chain
try:
    from spinedesign.recordings.readers import write_trc
except ImportError:  # the layout before issue 12
    from spinedesign.io import write_trc
pl = planted_chain(9, (0, 3, 6), noise_m=0.001, duration_s=2.0, range_deg=(-3.0, 17.0), seed=3)
for motion, trial in zip(pl.motions, pl.trials(up_axis="+y", yaw_deg=150.0, lateral_m=0.2)):
    write_trc(Path(sys.argv[1]) / f"planted_{motion}.trc", trial)
"""

MARKERS = ",".join(f"M{i}" for i in range(9))
BANDAI = ROOT / "problems" / "bandai_bows.toml"
NIMBLE = SHARED / "third-party-samples" / "nimble_squat.c3d"
NIMBLE_MARKERS = "SACR=mean(SehoonVSK35:LBWT,SehoonVSK35:RBWT),SehoonVSK35:T10,SehoonVSK35:C7"


def commands(inputs: Path, quick: bool) -> list[list[str]]:
    trc = sorted(str(p) for p in inputs.glob("*.trc"))
    runs = [
        ["optimize", "--max-joints", "3" if quick else "4", "--out", "bundled"],
        ["optimize", "--mode", "paper", "--max-joints", "3", "--out", "paper"],
        ["optimize", *trc, "--markers", MARKERS, "--max-joints", "3", "--out", "planted"],
        ["optimize", *trc, "--markers", MARKERS, "--mode", "paper", "--max-joints", "3", "--out", "planted-paper"],
        ["export", "all", "bundled/design.json", "--out", "exported"],
        ["export", "urdf", "paper/design.json", "--out", "exported-paper"],
        ["sweep", *trc, "--markers", MARKERS, "--max-joints", "1..2", "--min-link", "80,100", "--workers", "1",
         "--out", "sweep"],
        ["animate", "planted/design.json", "--out", "animations"],
        ["study", "planted/design.json", "--out", "stimuli", "--seed", "1", "--raters", "2"],
    ]
    if NIMBLE.is_file():  # a third-party file the tool refuses to fit (a squat's pelvis is not a base)
        runs.append(["optimize", str(NIMBLE), "--markers", NIMBLE_MARKERS, "--max-joints", "2", "--out", "nimble"])
    if (SHARED / "bandai-motion").is_dir():  # a problem file of real recordings (BVH) from this repository
        runs.append(["optimize", str(BANDAI), "--allow-shortfall", "--out", "bandai"])
    return runs


def unpack(rev: str, dest: Path) -> Path:
    """The source tree of ``rev`` (git archive), so the comparison does not depend on a worktree."""
    data = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "src"], check=True,
                          capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        tar.extractall(dest, filter="data")
    return dest / "src"


def run_side(src: Path, runs: list[list[str]], work: Path) -> list[str]:
    """Run every command with the code in ``src``; what each printed."""
    env = dict(os.environ, PYTHONPATH=str(src), COLUMNS="120", NO_COLOR="1")
    printed = []
    for argv in runs:
        p = subprocess.run([sys.executable, "-m", "spinedesign", *argv], cwd=work, env=env,
                           capture_output=True, text=True)
        printed.append(f"$ spinedesign {' '.join(argv)}\n[exit {p.returncode}]\n{p.stdout}{p.stderr}")
        print(f"  exit {p.returncode}: {' '.join(argv)[:100]}", flush=True)
    return printed


TIMING = re.compile(r"\b\d+(\.\d+)? ?s\b|\"seconds\": \{[^}]*\}|\"(\w*_seconds|elapsed_s)\": [0-9.e+-]+")


def masked(text: str, side: Path) -> str:
    """``text`` with its timings masked and the side's own source folder (the
    bundled study's recordings live in the package) written as <src>."""
    src = str(side.parent / "ref" / "src") if side.name == "before" else str(ROOT / "src")
    return TIMING.sub("T", text).replace(src, "<src>")


def differences(a: Path, b: Path) -> list[str]:
    """Files that differ (after masking timings in sweep records) or exist on one side only."""
    out = []
    names_a = {p.relative_to(a) for p in a.rglob("*") if p.is_file()}
    names_b = {p.relative_to(b) for p in b.rglob("*") if p.is_file()}
    out += [f"only before: {n}" for n in sorted(names_a - names_b)]
    out += [f"only after: {n}" for n in sorted(names_b - names_a)]
    for n in sorted(names_a & names_b):
        if filecmp.cmp(a / n, b / n, shallow=False):
            continue
        if n.suffix in (".json", ".jsonl"):
            ta, tb = ((x / n).read_text(encoding="utf-8") for x in (a, b))
            if masked(ta, a) == masked(tb, b):
                continue
        out.append(f"differs: {n}")
    return out


def main() -> int:
    global OUT
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ref", default=BASELINE, help="the version to compare with (a git revision)")
    parser.add_argument("--quick", action="store_true", help="the bundled study with --max-joints 3")
    parser.add_argument("--work", type=Path, default=OUT, help=f"scratch folder (default {OUT})")
    args = parser.parse_args()
    OUT = args.work.resolve()
    shutil.rmtree(OUT, ignore_errors=True)
    OUT.mkdir(parents=True)
    ref_src = unpack(args.ref, OUT / "ref")
    inputs = OUT / "inputs"
    inputs.mkdir()
    subprocess.run([sys.executable, "-c", PLANTED, str(inputs)], check=True,
                   env=dict(os.environ, PYTHONPATH=str(ref_src)))
    runs = commands(inputs, args.quick)
    work = OUT / "work"
    results = {}
    for side, src in (("before", ref_src), ("after", ROOT / "src")):
        print(f"{side} ({args.ref if side == 'before' else 'working tree'}):", flush=True)
        work.mkdir()
        printed = run_side(src, runs, work)
        (work / "printed.txt").write_text(TIMING.sub("T", "\n".join(printed)).replace(str(src), "<src>"),
                                          encoding="utf-8")
        results[side] = OUT / side
        work.rename(results[side])
    diff = differences(results["before"], results["after"])
    n_files = sum(1 for p in results["before"].rglob("*") if p.is_file())
    if diff:
        print(f"{len(diff)} difference(s) in {n_files} files:")
        print("\n".join(f"  {d}" for d in diff))
        return 1
    print(f"same: {n_files} files (the printed output of {len(runs)} commands included), byte for byte")
    return 0


if __name__ == "__main__":
    sys.exit(main())
