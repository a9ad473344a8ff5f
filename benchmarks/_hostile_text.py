"""Hostile text (issue 21, parts 6-8) for benchmarks/hostile_survey.py:
formula names in every CSV, control characters and escape sequences in
names, standard output that cannot take the summary, ``study --seed -1``.

Each case is ``(kind, "custom", check)``: ``check()`` builds its input under
``tmp``, runs the real command in a subprocess and returns ``(ok, said)``.

    python benchmarks/_hostile_text.py      # the cases alone, about 3 minutes
"""

from __future__ import annotations

import csv
import functools
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

from spinedesign.api import default_problem_path
from spinedesign.robot.sizing import default_catalog_path

DATA = default_problem_path().parent
MARKERS = ["SACR", "L4", "L2", "T12", "T10", "T8", "T6", "T3", "C7"]
FORMULA_MARKERS = ["=1-2", "L4", "L2", "T12", "+T10", "T8", "T6", "T3", "@C7"]
NOISY = ("Traceback", "Exception ignored", "BrokenPipeError")
Check = Callable[[], "tuple[bool, str]"]


def trc(path: Path, labels: list[str], source: str = "S1_bow.trc") -> Path:
    """A bundled recording with its nine marker labels replaced."""
    lines = (DATA / source).read_text().splitlines(keepends=True)
    head = lines[3].rstrip("\n").split("\t")
    names = iter(labels)
    lines[3] = "\t".join(head[:2] + [next(names) if h.strip() else h for h in head[2:]]) + "\n"
    path.write_text("".join(lines), encoding="utf-8")
    return path


def problem(path: Path, study: str | None = "s", markers: list[str] = MARKERS, **trial: str) -> Path:
    """A paper-mode, one-joint problem named ``study`` (None: after its file) of
    S1_bow, ``trial`` its trial's keys; JSON strings, which TOML reads alike."""
    entry = {"file": str(DATA / "S1_bow.trc"), "name": "bow", "subject": "S1", **trial}
    lines = ([f"name = {json.dumps(study)}"] if study is not None else []) + [
        f"markers = {json.dumps(markers)}", "[search]", 'mode = "paper"', "[constraints]", "max_joints = 1",
        "[[trials]]"] + [f"{k} = {json.dumps(v)}" for k, v in entry.items()]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def command(args: list, stdout=subprocess.PIPE, env: dict | None = None, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "spinedesign", *map(str, args)], stdout=stdout,
                          stderr=subprocess.PIPE, env={**os.environ, **(env or {})}, timeout=900, **kw)


def _err(done: subprocess.CompletedProcess) -> str:
    return done.stderr.decode("utf-8", errors="backslashreplace")


def refused(done: subprocess.CompletedProcess, needles: tuple[str, ...], out: Path | None = None) -> tuple[bool, str]:
    """Exit 2, one printable line naming ``needles``, no traceback, nothing in ``out``."""
    err = _err(done)
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("warning:")]
    ok = (done.returncode == 2 and len(lines) == 1 and lines[0].startswith("spinedesign: error:")
          and lines[0].isprintable() and all(n in lines[0] for n in needles)
          and (out is None or not out.exists()) and "fitting" not in err)
    return ok, f"exit {done.returncode}: {err.strip()[-300:]}"


def finished(done: subprocess.CompletedProcess, written: Path | None = None) -> tuple[bool, str]:
    """Exit 0, no traceback or "Exception ignored", the outputs in place."""
    err = _err(done)
    ok = done.returncode == 0 and not any(n in err for n in NOISY) and (written is None or written.exists())
    said = [ln for ln in err.splitlines() if ln.startswith(("warning:", "spinedesign:", "Traceback", "Exception"))]
    return ok, f"exit {done.returncode}; stderr: {' / '.join(said)[-300:] or '(no message)'}"


def live_formulas(path: Path) -> list[str]:
    """Cells a spreadsheet would run: starting like a formula, not a number."""
    found = []
    with open(path, newline="", encoding="utf-8") as handle:
        for row in csv.reader(handle):
            for c in row:
                if c[:1] and c[0] in "=+-@\t\r":
                    try:
                        float(c)
                    except ValueError:
                        found.append(c)
    return found


def cases(tmp: Path) -> list[tuple]:
    """(kind, "custom", check) for every hostile text case."""
    tmp = Path(tmp) / "text"
    tmp.mkdir(parents=True, exist_ok=True)

    @functools.cache
    def formula_runs() -> dict[str, Path]:
        """optimize, study and sweep of a study whose markers and trial start like formulas (built once)."""
        rec = trc(tmp / "f.trc", FORMULA_MARKERS)
        spec = problem(tmp / "f.toml", study="-study", markers=[f'"{m}"' for m in FORMULA_MARKERS], file=str(rec),
                       name="+cmd",
                       subject="@x")
        folders = {k: tmp / f"f-{k}" for k in ("opt", "study", "sweep")}
        with open(default_catalog_path(), newline="", encoding="utf-8") as handle:
            rows = list(csv.reader(handle))
        part = rows[0].index("part")
        for row in rows[1:]:
            row[part] = "@" + row[part]  # a part named like a formula, for bom.csv
        with open(tmp / "catalog.csv", "w", newline="", encoding="utf-8") as handle:
            csv.writer(handle).writerows(rows)
        for args in (["optimize", spec, "--catalog", tmp / "catalog.csv", "--out", folders["opt"]],
                     ["study", folders["opt"] / "design.json", "--out", folders["study"], "--raters", "1",
                      "--fps", "5"],
                     ["sweep", spec, "--max-joints", "1", "--workers", "1", "--out", folders["sweep"]]):
            done = command(args)
            if done.returncode != 0:
                raise RuntimeError(f"{args[0]}: {_err(done)[-300:]}")
        return folders

    def formula_csv(where: str, name: str, guarded: str | None) -> Check:
        def check() -> tuple[bool, str]:
            path = formula_runs()[where] / name
            live = live_formulas(path)
            text = path.read_text(encoding="utf-8")
            there = guarded is None or guarded in text
            return not live and there, f"{name}: live formulas {live[:3]}, guarded {guarded!r} there: {there}"
        return check

    def inspect_junk() -> tuple[bool, str]:
        junk = "\x1b[2J\x1b]0;pwned\x07"
        rec = trc(tmp / "junk.trc", MARKERS[:5] + [junk] + MARKERS[6:])
        done = command(["inspect", rec])
        text = done.stdout.decode("utf-8", errors="replace")
        ok = done.returncode == 0 and "\x1b" not in text and "\\x1b[2J" in text
        as_json = command(["inspect", rec, "--json"])
        try:
            ok = ok and junk in json.loads(as_json.stdout)[0]["markers"]  # JSON keeps the label exact
        except ValueError:
            ok = False
        return ok, f"exit {done.returncode}, --json exit {as_json.returncode}; ESC printed raw: {chr(27) in text}"

    def used_label(label: str, needle: str) -> Check:
        def check() -> tuple[bool, str]:
            rec = trc(tmp / "used.trc", MARKERS[:4] + [label] + MARKERS[5:])
            spec = ",".join(MARKERS[:4] + [f'"{label}"'] + MARKERS[5:])
            out = tmp / "used-out"
            return refused(command(["optimize", "--mode", "paper", "--markers", spec, rec, "--out", out]),
                           (needle,), out)
        return check

    def nul_label() -> tuple[bool, str]:  # argv cannot hold a NUL: a problem file names the marker
        out = tmp / "nul-out"
        spec = problem(tmp / "nul.toml", markers=MARKERS[:4] + ["T\x0010"] + MARKERS[5:])
        return refused(command(["optimize", spec, "--out", out]), ("'T\\x0010'", "U+0000"), out)

    def bidi_trial() -> tuple[bool, str]:
        out = tmp / "bidi-out"
        spec = problem(tmp / "bidi.toml", name="bow\u202egnp.exe")
        return refused(command(["optimize", spec, "--out", out]), ("trials.0.name", "U+202E"), out)

    def surrogate_study() -> tuple[bool, str]:
        out = tmp / "sur-out"
        spec = problem(Path(os.fsdecode(bytes(tmp) + b"/\xff.toml")), study=None)
        return refused(command(["optimize", spec, "--out", out]), ("study name '\\udcff'", "U+DCFF"), out)

    def narrow(encoding: str) -> Check:
        def check() -> tuple[bool, str]:
            out = tmp / f"enc-{encoding}"
            done = command(["optimize", _jp(), "--out", out], env={"PYTHONIOENCODING": encoding})
            ok, said = finished(done, out / "design.json")
            escaped = "\\u524d\\u5c48" in done.stdout.decode(encoding, errors="replace")
            return ok and escaped, f"{said}; name escaped: {escaped}"
        return check

    def _jp() -> Path:
        return problem(tmp / "jp.toml", study="前屈", name="前屈1")

    def failing(kind: str) -> Check:
        def check() -> tuple[bool, str]:
            out = tmp / f"out-{kind.replace(' ', '-')}"
            args = ["optimize", _jp(), "--out", out]
            if kind == "closed":
                done = command(args, stdout=None, preexec_fn=lambda: os.close(1))
            elif kind == "full":
                with open("/dev/full", "wb") as full:
                    done = command(args, stdout=full)
            else:
                read, write = os.pipe()
                os.close(read)  # the reader is gone before the first line, like "| head -c 0"
                try:
                    done = command(args, stdout=write)
                finally:
                    os.close(write)
            return finished(done, out / "design.json")
        return check

    def seed() -> tuple[bool, str]:
        design = formula_runs()["opt"] / "design.json"
        out = tmp / "seed-out"
        return refused(command(["study", design, "--seed", "-1", "--out", out]), ("--seed -1",), out)

    return [
        *[(f"formula names in {name}", "custom", formula_csv(where, name, guarded))
          for where, name, guarded in (("opt", "structures.csv", "'=1-2"), ("opt", "links.csv", "'@C7"),
                                       ("opt", "bom.csv", "'@AX-8x40"), ("opt", "trajectories/_cmd.csv", None),
                                       ("study", "key.csv", "'+cmd"), ("sweep", "sweep.csv", "'=1-2"))],
        ("ESC sequences in an unused label, to inspect", "custom", inspect_junk),
        ("\\x01 in a used label", "custom", used_label("T\x0110", "'T\\x0110'")),
        ("ESC sequence in a used label", "custom", used_label("T\x1b[2J10", "'T\\x1b[2J10'")),
        ("NUL in a used label", "custom", nul_label),
        ("bidi override in a trial name", "custom", bidi_trial),
        ("lone surrogate in the study name", "custom", surrogate_study),
        ("stdout in ASCII, Japanese names", "custom", narrow("ascii")),
        ("stdout in Latin-1, Japanese names", "custom", narrow("latin-1")),
        ("stdout closed", "custom", failing("closed")),
        ("stdout /dev/full", "custom", failing("full")),
        ("stdout a broken pipe", "custom", failing("broken pipe")),
        ("study --seed -1", "custom", seed),
    ]


if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as folder:
        results = [(kind, *check()) for kind, _, check in cases(Path(folder))]
    for kind, ok, said in results:
        print(f"{'clean' if ok else 'DEFECT'}: {kind}: {said}")
    sys.exit(0 if all(ok for _, ok, _ in results) else 1)
