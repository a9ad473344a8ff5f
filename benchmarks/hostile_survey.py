"""Every kind of hostile input we know of, tried through the command line.

Each case is a command a careless or hostile user might type: bad files
(missing, a folder, /dev/zero, a FIFO, a system file renamed, garbage,
truncated), bad names (colliding, path-walking, formulas, HTML, very long),
bad values (inf, nan, huge, negative, empty) for every option and problem
key, bad output folders. A case is **clean** when the command

* refuses it with exit code 2 and exactly one line ``spinedesign: error: ...``
  (no traceback, no RuntimeWarning), and writes nothing; or
* accepts it (where the input is legitimate, e.g. Unicode names) with exit 0
  and every file inside ``--out``.

The signal and crash faults (kill -9, SIGTERM, Ctrl-C, full disks) are
tried by tests/commands/test_faults.py and tests/files/test_transaction.py; their counts
are printed at the end from those files.

Kinds that need a subprocess (a crash, a stdout that cannot be written, a
damaged cache) come from the ``_hostile_*.py`` modules beside this file.

    python benchmarks/hostile_survey.py          # a few minutes
"""

from __future__ import annotations

import contextlib
import csv
import io
import os
import re
import sys
import tempfile
import time
import warnings
from pathlib import Path

from spinedesign.api import default_problem_path
from spinedesign.cli import main

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the case modules beside this file
import _hostile_c3d  # noqa: E402 - corrupt C3D files, sparse giant recordings
import _hostile_glitch  # noqa: E402 - single-sample glitches
import _hostile_outputs  # noqa: E402 - planted journals, folders without a manifest, hand-edited designs
import _hostile_store  # noqa: E402 - damaged kernel cache, stale or forged sweep records
import _hostile_text  # noqa: E402 - formula cells, control characters, stdout that cannot be written

#: Modules whose ``cases(tmp)`` add kinds: (kind, "custom", check) where
#: ``check()`` runs the case (often in a subprocess) and returns (ok, said).
EXTRA = (_hostile_outputs, _hostile_c3d, _hostile_store, _hostile_text, _hostile_glitch)
#: The fault tests counted at the end.
FAULT_TESTS = ("commands/test_faults.py", "files/test_transaction.py", "modes/test_kernel_cache.py",
               "sweep/test_sweep_store.py", "recordings/test_c3d_safety.py")

DATA = default_problem_path().parent
MARKERS = "SACR,L4,L2,T12,T10,T8,T6,T3,C7"


def run(argv: list) -> tuple[int, str]:
    err, out = io.StringIO(), io.StringIO()
    with warnings.catch_warnings(record=True) as caught, contextlib.redirect_stderr(err), \
            contextlib.redirect_stdout(out):
        warnings.simplefilter("always")
        try:
            code = main([str(a) for a in argv])
        except BaseException as exc:  # noqa: BLE001 - a traceback is the defect we look for
            code = -1
            err.write(f"Traceback: {type(exc).__name__}: {exc}\n")
    text = err.getvalue() + "".join(f"RuntimeWarning: {w.message}\n" for w in caught
                                    if issubclass(w.category, RuntimeWarning))
    return code, text


def files_under(folder: Path) -> set[Path]:
    return {p for p in folder.rglob("*")} if folder.exists() else set()


def trc(path: Path, labels: list[str], source: str = "S1_bow.trc") -> Path:
    """A bundled recording with its marker labels replaced."""
    lines = (DATA / source).read_text().splitlines(keepends=True)
    head = lines[3].rstrip("\n").split("\t")
    names = iter(labels)
    lines[3] = "\t".join(head[:2] + [next(names) if h.strip() else h for h in head[2:]]) + "\n"
    path.write_text("".join(lines))
    return path


def problem(folder: Path, name: str = "s", trials: list[tuple[str, str]] | None = None, extra: str = "",
            markers: str = MARKERS, hardware: str = "") -> Path:
    trials = trials or [("bow", str(DATA / "S1_bow.trc"))]
    body = f'name = {name!r}\nmarkers = {markers.split(",")!r}\n[search]\nmode = "paper"\n' \
           f'[constraints]\nmax_joints = 1\n{extra}\n'
    if hardware:
        body += f"[hardware]\n{hardware}\n"
    for trial, file in trials:
        body += f"[[trials]]\nfile = {file!r}\nsubject = 'S1'\nmotion = {trial!r}\nname = {trial!r}\n"
    path = folder / f"p{abs(hash((name, str(trials), extra, markers, hardware))) % 10**8}.toml"
    path.write_text(body.replace("'", '"'))
    return path


def cases(tmp: Path) -> list[tuple[str, str, list]]:
    """(kind, expected 'refused' or 'accepted', argv)."""
    fifo = tmp / "pipe.trc"
    os.mkfifo(fifo)
    (tmp / "folder.trc").mkdir()
    (tmp / "empty.trc").write_text("")
    (tmp / "garbage.trc").write_bytes(os.urandom(4000))
    (tmp / "passwd.trc").write_text("root:x:0:0:root:/root:/bin/bash\ndaemon:x:1:1:daemon:/usr/sbin:/sbin\n")
    full = (DATA / "S1_bow.trc").read_text()
    (tmp / "truncated.trc").write_text(full[: len(full) // 3].rsplit("\n", 1)[0][:-7])
    (tmp / "huge_frames.trc").write_text(re.sub(r"(?m)^(\d+\t\d+\t)(\d+)", r"\g<1>999999999999", full, 1))
    (tmp / "a_file").write_text("x")
    os.mkfifo(tmp / "pipe.toml")
    (tmp / "bad.toml").write_text("name = \n")
    (tmp / "bad.json").write_text("{")
    with open(default_problem_path().parents[1] / "catalog.csv", newline="") as handle:
        rows = list(csv.reader(handle))
    bore = rows[0].index("bore_mm")
    for r in rows[1:]:
        if r[0] == "cylinder":
            r[bore] = "1e308"
    with open(tmp / "cat_huge.csv", "w", newline="") as handle:
        csv.writer(handle).writerows(rows)
    base = ["optimize", "--mode", "paper", "--max-joints", "1"]
    files = ["optimize", "--mode", "paper", "--markers", MARKERS]
    p = lambda **kw: problem(tmp, **kw)  # noqa: E731
    out = lambda k: ["--out", tmp / "out" / k]  # noqa: E731
    rec = lambda n, labels: trc(tmp / n, labels)  # noqa: E731
    nine = MARKERS.split(",")
    return [
        # files
        ("missing recording", "refused", files + [tmp / "nope.trc"] + out("f1")),
        ("folder as recording", "refused", files + [tmp / "folder.trc"] + out("f2")),
        ("/dev/zero as recording", "refused", files + ["/dev/zero"] + out("f3")),
        ("FIFO as recording", "refused", files + [fifo] + out("f4")),
        ("empty recording", "refused", files + [tmp / "empty.trc"] + out("f5")),
        ("random bytes as .trc", "refused", files + [tmp / "garbage.trc"] + out("f6")),
        ("system file renamed .trc", "refused", files + [tmp / "passwd.trc"] + out("f7")),
        ("truncated TRC", "refused", files + [tmp / "truncated.trc"] + out("f8")),
        ("absurd NumFrames header", "refused", files + [tmp / "huge_frames.trc"] + out("f9")),
        ("unknown extension", "refused", files + [tmp / "a_file"] + out("f10")),
        ("FIFO to inspect", "refused", ["inspect", fifo]),
        ("/dev/zero to inspect", "refused", ["inspect", "/dev/zero"]),
        ("FIFO as problem file", "refused", ["optimize", tmp / "pipe.toml"]),
        ("problem file with a syntax error", "refused", ["optimize", tmp / "bad.toml"]),
        ("unknown problem key", "refused", ["optimize", p(extra="bogus = 3")]),
        ("unknown marker", "refused", files + ["--markers", "SACR,NOPE,C7", DATA / "S1_bow.trc"] + out("m1")),
        ("marker twice in --markers", "refused", files + ["--markers", "SACR,T10,T10,C7", DATA / "S1_bow.trc"]
         + out("m2")),
        ("markers top to bottom", "refused", files + ["--markers", ",".join(reversed(nine)), DATA / "S1_bow.trc"]
         + out("m3")),
        # names
        ("problem name ../../x", "accepted-inside", ["optimize", p(name="../../x")]),
        ("problem name /abs/dir", "accepted-inside", ["optimize", p(name="/tmp/abs_dir")]),
        ("trials a/b and a_b", "refused", ["optimize", p(trials=[("a/b", str(DATA / "S1_bow.trc")),
                                                                 ("a_b", str(DATA / "S1_typing.trc"))])]
         + out("n1")),
        ("trials Bow and bow", "refused", ["optimize", p(trials=[("Bow", str(DATA / "S1_bow.trc")),
                                                                 ("bow", str(DATA / "S1_typing.trc"))])]
         + out("n2")),
        ("trials 前屈1 and 後屈1", "accepted", ["optimize", p(trials=[("前屈1", str(DATA / "S1_bow.trc")),
                                                                   ("後屈1", str(DATA / "S1_typing.trc"))])]
         + out("n3")),
        ("trial name ../../../x", "accepted-inside", ["optimize", p(trials=[("../../../x", str(DATA / "S1_bow.trc"))])]
         + out("n4")),
        ("300-character trial name", "accepted", ["optimize", p(trials=[("t" * 300, str(DATA / "S1_bow.trc"))])]
         + out("n5")),
        ("trial name with outer spaces", "accepted", ["optimize", p(trials=[(" bow ", str(DATA / "S1_bow.trc"))])]
         + out("n10")),
        ("markers T 10 and T_10", "refused",
         files + ["--markers", 'SACR,"T 10",T_10,C7', rec("sp.trc", ["SACR", "L4", "L2", "T12", "T 10", "T_10",
                                                                      "T6", "T3", "C7"])] + out("n6")),
        ("marker named =1+2 (a formula)", "accepted",
         files + ["--markers", 'SACR,L4,L2,T12,"=1+2",T8,T6,T3,C7',
                  rec("hy.trc", ["SACR", "L4", "L2", "T12", "=1+2", "T8", "T6", "T3", "C7"])]
         + out("n7")),
        ("marker named <script>", "accepted",
         files + ["--markers", "SACR,L4,L2,T12,<b>x</b>,T8,T6,T3,C7",
                  rec("ht.trc", ["SACR", "L4", "L2", "T12", "<b>x</b>", "T8", "T6", "T3", "C7"])] + out("n8")),
        ("markup and emoji codes in a name", "accepted",
         files + ["--markers", "SACR,L4,L2,T12,[red]:smile:[/],T8,T6,T3,C7",
                  rec("mk.trc", ["SACR", "L4", "L2", "T12", "[red]:smile:[/]", "T8", "T6", "T3", "C7"])] + out("n9")),
        # values
        *[(f"--{opt} {val}", "refused", base + [f"--{opt}", val] + out(f"v{opt}{k}"))
          for opt, vals in (("max-depth", ("inf", "nan", "-1", "1e6")), ("rest-seconds", ("inf", "0", "-1")),
                            ("smooth", ("1e308", "-1", "nan")), ("min-link", ("-5", "inf")),
                            ("tolerance", ("-1", "inf")), ("max-speed", ("0", "inf")),
                            ("joint-range", ("17,-3", "a,b", "-3,17,5", "-1000,1000", "nan,3")),
                            ("max-joints", ("0", "1000")),
                            ("units", ("furlong", "0", "-1", "inf")), ("mode", ("foo",)), ("objective", ("foo",)),
                            ("reference", ("static:/nope.trc", "foo")), ("up", ("+w",)), ("forward", ("+q",)),
                            ("base", ("moving",)), ("plane-per", ("galaxy",)))
          for k, val in enumerate(vals)],
        *[(f"--joints {val!r}", "refused", ["optimize", "--joints", val] + out(f"j{k}"))
          for k, val in enumerate(("", " ", "NOPE", "C7", "SACR+SACR"))],
        ("problem rate_hz = 1e308", "refused",
         ["optimize", _with_trial_key(problem(tmp, name="r2"), "rate_hz = 1e308")] + out("k1")),
        ("problem head_kg = 1e308", "refused", ["optimize", p(name="h", hardware="head_kg = 1e308")] + out("k2")),
        ("catalogue bore 1e308", "refused", base + ["--catalog", tmp / "cat_huge.csv"] + out("k3")),
        ("sweep --min-link 0:1e9:1", "refused", ["sweep", p(name="sw"), "--min-link", "0:1e9:1", "--out",
                                                 tmp / "sw1"]),
        ("sweep --min-link a:b:c", "refused", ["sweep", p(name="sw"), "--min-link", "a:b:c", "--out", tmp / "sw2"]),
        ("sweep --max-joints 1..1000", "refused", ["sweep", p(name="sw"), "--max-joints", "1..1000", "--out",
                                                   tmp / "sw3"]),
        # output folders
        ("--out is a file", "refused", base + ["--out", tmp / "a_file"]),
        ("existing outputs without --force", "refused-after-first",
         base + ["--out", tmp / "twice"]),
        ("export of a missing design.json", "refused", ["export", "all", tmp / "nope.json"]),
        ("export kind foo", "refused", ["export", "foo", tmp / "nope.json"]),
        ("export of a corrupt design.json", "refused", ["export", "all", tmp / "bad.json"]),
        # the impression study, from a design written above
        ("study --raters 100000000", "refused", ["study", tmp / "out" / "n5" / "design.json", "--raters",
                                                 "100000000", "--out", tmp / "st1"]),
        ("study --raters 0", "refused", ["study", tmp / "out" / "n5" / "design.json", "--raters", "0", "--out",
                                         tmp / "st2"]),
        ("study of a trial whose name has outer spaces", "refused",
         ["study", tmp / "out" / "n10" / "design.json", "--out", tmp / "st3"]),
        ("animate --trial that does not exist", "refused", ["animate", tmp / "out" / "n5" / "design.json",
                                                            "--trial", "nope", "--out", tmp / "an1"]),
        ("animate --fps 0", "refused", ["animate", tmp / "out" / "n5" / "design.json", "--fps", "0"]),
        ("ratings with FIFOs as sheet and key", "refused", ["ratings", fifo, "--key", fifo, "--out", tmp / "ra1"]),
        ("ratings without a key", "refused", ["ratings", tmp / "a_file", "--key", tmp / "nokey.csv", "--out",
                                              tmp / "ra2"]),
    ]


def _with_trial_key(path: Path, line: str) -> Path:
    text = path.read_text().replace("[[trials]]\n", f"[[trials]]\n{line}\n", 1)
    path.write_text(text)
    return path


def classify(kind: str, expected: str, argv, tmp: Path) -> tuple[bool, str]:
    if expected == "custom":  # a case that runs and judges itself (a subprocess, a crash, a stdout)
        try:
            return argv()
        except Exception as exc:  # noqa: BLE001 - the survey reports, it does not stop
            return False, f"the check itself failed: {type(exc).__name__}: {exc}"
    before = files_under(tmp.parent) - files_under(tmp)
    if expected == "refused-after-first":
        run(argv)
    code, err = run(argv)
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("warning:")]
    outside = (files_under(tmp.parent) - files_under(tmp)) - before
    results = Path("results")
    if expected.startswith("refused"):
        ok = code == 2 and len(lines) == 1 and lines[0].startswith("spinedesign: error:") and \
            "Traceback" not in err and "RuntimeWarning" not in err
        return ok, lines[-1] if lines else f"exit {code}, nothing said"
    ok = code == 0 and not outside and "Traceback" not in err and "RuntimeWarning" not in err
    if expected == "accepted-inside":
        ok = ok and all(results.resolve() in p.resolve().parents for p in results.rglob("design.json"))
    return ok, f"exit {code}" + (f"; wrote outside: {sorted(outside)[:2]}" if outside else "") + \
        (f"; {lines[-1]}" if lines and code != 0 else "")


def _own_folder(tmp: Path, module) -> Path:
    folder = tmp / module.__name__.strip("_")
    folder.mkdir()
    return folder


def main_survey() -> int:
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as top:
        tmp = Path(top) / "work"
        tmp.mkdir()
        here = os.getcwd()
        os.chdir(tmp)  # results/ of the accepted problem files go here
        try:
            every = cases(tmp) + [case for module in EXTRA for case in module.cases(_own_folder(tmp, module))]
            rows = [(kind, expected, *classify(kind, expected, argv, tmp)) for kind, expected, argv in every
                    if argv]
        finally:
            os.chdir(here)
    width = max(len(r[0]) for r in rows)
    for kind, expected, ok, said in rows:
        print(f"{'clean ' if ok else 'DEFECT'}  {kind:<{width}}  {said[:110]}")
    clean = sum(r[2] for r in rows)
    tests = Path(__file__).resolve().parents[1] / "tests"
    faults = sum(len(re.findall(r"^def test_", (tests / f).read_text(), re.M))
                 for f in FAULT_TESTS)
    print(f"\n{clean} of {len(rows)} kinds of hostile input clean; {len(rows) - clean} defects "
          f"({time.perf_counter() - t0:.0f} s). Faults (signals, kill -9, full disks, crashes mid-commit): "
          f"{faults} tests in {', '.join('tests/' + f for f in FAULT_TESTS)}.")
    return 0 if clean == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main_survey())
