"""Hostile stores: a damaged compiled-kernel cache and a sweep's case store
that no longer matches its inputs or was tampered with (issue 21).

``cases(tmp)`` gives ``(kind, "custom", check)`` tuples for
benchmarks/hostile_survey.py; ``check()`` runs ``spinedesign`` in a child
process (a bus error must not end the survey) and returns ``(ok, said)``.
The first kernel case and the first sweep case also build the state the
others start from (a filled cache, a finished sweep), once.
"""

from __future__ import annotations

import functools
import json
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pandas as pd

from spinedesign.api import default_problem_path
from spinedesign.robot.sizing import default_catalog_path

DATA = default_problem_path().parent
MARKERS = ["SACR", "L4", "L2", "T12", "T10", "T8", "T6", "T3", "C7"]
TIMEOUT_S = 600


def _spinedesign(args: list, cache: Path | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "COLUMNS": "200"}
    env.pop("SPINEDESIGN_NO_COMPILE", None)
    if cache is not None:
        env["SPINEDESIGN_CACHE"] = str(cache)
    return subprocess.run([sys.executable, "-m", "spinedesign", *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=TIMEOUT_S)


def _clean(proc: subprocess.CompletedProcess) -> str | None:
    """What is wrong with a run that should succeed, or None."""
    if "Traceback" in proc.stderr or proc.returncode < 0:
        return f"exit {proc.returncode}, traceback: {proc.stderr.strip().splitlines()[-1:]}"
    if proc.returncode != 0:
        return f"exit {proc.returncode}: {' '.join(proc.stderr.split())[-200:]}"
    return None


def _problem(folder: Path, mode: str, catalog: Path | None = None) -> Path:
    """A one-recording problem reading its recording (and catalogue) from ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(DATA / "S1_bow.trc", folder / "S1_bow.trc")
    body = f'name = "hostile"\nmarkers = {json.dumps(MARKERS)}\n[search]\nmode = "{mode}"\n'
    if catalog is not None:
        body += f'[hardware]\ncatalog = "{catalog.name}"\n'
    body += '[[trials]]\nfile = "S1_bow.trc"\nsubject = "S1"\nmotion = "bow"\n'
    path = folder / "problem.toml"
    path.write_text(body)
    return path


# --------------------------------------------------------------------------- #
# The compiled-kernel cache
# --------------------------------------------------------------------------- #
@functools.cache
def _kernel_base(tmp: Path) -> tuple[Path, Path, str | None]:
    """A design-mode fit of the bundled study (compiled kernels serve 3000
    frames and more) that fills a kernel cache: (problem, cache, what went wrong)."""
    problem = default_problem_path()
    cache = tmp / "kernel-cache"
    proc = _spinedesign(["optimize", problem, "--joints", "SACR+T12", "--out", tmp / "kernel-base"], cache)
    wrong = _clean(proc) or (None if list(cache.glob("*.so")) else "no kernel was cached")
    return problem, cache, wrong


def _kernel_check(tmp: Path, kind: str, spoil: Callable[[Path], None]) -> Callable[[], tuple[bool, str]]:
    def check() -> tuple[bool, str]:
        problem, base, wrong = _kernel_base(tmp)
        if wrong:
            return False, f"the first fit failed: {wrong}"
        cache = tmp / f"kernel-cache-{kind}"
        shutil.copytree(base, cache)
        libraries = sorted(cache.glob("*.so"))
        for lib in libraries:
            spoil(lib)
        out = tmp / f"kernel-{kind}"
        proc = _spinedesign(["optimize", problem, "--joints", "SACR+T12", "--out", out], cache)
        if (wrong := _clean(proc)):
            return False, wrong
        said = [ln for ln in proc.stderr.splitlines() if ln.startswith("warning: kernel cache:")]
        if len(said) != len(libraries) or not all(ln.endswith("rebuilt") for ln in said):
            return False, f"{len(libraries)} damaged, warned: {said}"
        same = _untimed(out / "design.json") == _untimed(tmp / "kernel-base" / "design.json")
        return same, said[0] if same else "the design differs from the first fit's"

    return check


def _untimed(path: Path):
    """design.json without its timings."""
    def strip(node):
        if isinstance(node, dict):
            return {k: strip(v) for k, v in node.items() if not k.endswith("seconds")}
        return [strip(v) for v in node] if isinstance(node, list) else node
    return strip(json.loads(path.read_text()))


def _truncate(lib: Path) -> None:
    with open(lib, "r+b") as f:  # in place, as a full disk leaves it
        f.truncate(lib.stat().st_size // 2)


def _garble(lib: Path) -> None:
    lib.write_bytes(os.urandom(lib.stat().st_size))


# --------------------------------------------------------------------------- #
# The sweep's case store
# --------------------------------------------------------------------------- #
def _sweep(problem: Path, out: Path) -> subprocess.CompletedProcess:
    return _spinedesign(["sweep", problem, "--max-joints", "1", "--workers", "1", "--out", out])


@functools.cache
def _sweep_base(tmp: Path) -> tuple[Path, str | None]:
    """A finished one-case paper sweep in ``tmp/sweep-work``, kept as a
    snapshot to restore there before each case (its case ids hash the
    problem's folder, so it runs again at the same path)."""
    work, snapshot = tmp / "sweep-work", tmp / "sweep-snapshot"
    shutil.copy(default_catalog_path(), _problem(work / "study", "paper").parent / "catalog.csv")
    _problem(work / "study", "paper", work / "study" / "catalog.csv")
    wrong = _clean(_sweep(work / "study" / "problem.toml", work / "out"))
    if wrong is None:  # the control: unchanged, the sweep resumes with nothing to do
        again = _sweep(work / "study" / "problem.toml", work / "out")
        if "1 already done, 0 computed" not in " ".join(again.stdout.split()):
            wrong = f"an unchanged sweep did not reuse its case: {' '.join(again.stdout.split())[-120:]}"
    shutil.copytree(work, snapshot)
    return snapshot, wrong


def _sweep_check(tmp: Path, spoil: Callable[[Path, Path], None], judge: Callable) -> Callable[[], tuple[bool, str]]:
    """Restore the finished sweep at its path, spoil it, run it again and judge the outcome."""

    def check() -> tuple[bool, str]:
        snapshot, wrong = _sweep_base(tmp)
        if wrong:
            return False, f"the first sweep failed: {wrong}"
        work = tmp / "sweep-work"
        shutil.rmtree(work, ignore_errors=True)
        shutil.copytree(snapshot, work)
        spoil(work / "study", work / "out" / "cases")
        proc = _sweep(work / "study" / "problem.toml", work / "out")
        if (wrong := _clean(proc)):
            return False, wrong
        before = pd.read_csv(snapshot / "out" / "sweep.csv")
        after = pd.read_csv(work / "out" / "sweep.csv")
        return judge(proc, before, after)

    return check


def _recomputed(proc, before, after, column: str, factor: float | None = None) -> tuple[bool, str]:
    said = re.search(r"\d+ already done, \d+ computed", " ".join(proc.stdout.split()))
    if not said or said[0] != "0 already done, 1 computed":
        return False, f"resumed: {said[0] if said else proc.stdout.strip()[-120:]}"
    old, new = before[column].iloc[0], after[column].iloc[0]
    if factor is None:
        return bool(new != old), f"{said[0]}; {column} {old} -> {new}"
    return abs(new - factor * old) <= 0.05, f"{said[0]}; {column} {old} -> {new}"


def _new_recording(study: Path, cases: Path) -> None:
    shutil.copy(DATA / "S2_bow.trc", study / "S1_bow.trc")  # the same name, another recording's bytes


def _new_prices(study: Path, cases: Path) -> None:
    catalog = pd.read_csv(study / "catalog.csv", comment="#", dtype=str)
    for column in ("unit_cost_eur", "cost_per_m_eur"):
        catalog[column] = pd.to_numeric(catalog[column]) * 3
    catalog.to_csv(study / "catalog.csv", index=False)


def _record(cases: Path) -> tuple[Path, dict]:
    [path] = cases.glob("[!.]*.json")
    return path, json.loads(path.read_text())


def _negative_rms(study: Path, cases: Path) -> None:
    path, record = _record(cases)
    record["row"]["rms_mm"] = -1.0
    path.write_text(json.dumps(record))


def _as_list(study: Path, cases: Path) -> None:
    path, record = _record(cases)
    path.write_text(json.dumps([record]))


def _bad_utf8(study: Path, cases: Path) -> None:
    path, record = _record(cases)
    path.write_bytes(json.dumps(record).encode().replace(b'"reason": ""', b'"reason": "\xff\xfe"'))


def _deeply_nested(study: Path, cases: Path) -> None:
    path, record = _record(cases)
    path.write_text(json.dumps(record)[:-1] + ', "extra": ' + "[" * 100_000 + "]" * 100_000 + "}")


def _rejected(reason: str) -> Callable:
    def judge(proc, before, after) -> tuple[bool, str]:
        said = [ln for ln in proc.stderr.splitlines() if "invalid record" in ln]
        ok = (len(said) == 1 and said[0].startswith("warning: sweep: cases/") and f"({reason}); recomputed" in said[0]
              and after.equals(before))
        return ok, said[0] if said else f"no warning; rms_mm {after.rms_mm.iloc[0]}"

    return judge


def cases(tmp: Path) -> list[tuple]:
    """The hostile-store kinds: (kind, "custom", check)."""
    tmp = Path(tmp)
    return [
        ("kernel cache: truncated .so", "custom", _kernel_check(tmp, "truncated", _truncate)),
        ("kernel cache: garbage .so", "custom", _kernel_check(tmp, "garbage", _garble)),
        ("sweep resumed after the recording changed", "custom",
         _sweep_check(tmp, _new_recording, lambda p, b, a: _recomputed(p, b, a, "rms_mm"))),
        ("sweep resumed after the catalogue's prices changed", "custom",
         _sweep_check(tmp, _new_prices, lambda p, b, a: _recomputed(p, b, a, "cost_eur", 3.0))),
        ("sweep record forged: negative RMS", "custom", _sweep_check(tmp, _negative_rms, _rejected("rms_mm is negative"))),
        ("sweep record: a list", "custom", _sweep_check(tmp, _as_list, _rejected("not a JSON object"))),
        ("sweep record: bad UTF-8", "custom", _sweep_check(tmp, _bad_utf8, _rejected("not UTF-8 text"))),
        ("sweep record: deeply nested", "custom", _sweep_check(tmp, _deeply_nested, _rejected("nested too deeply"))),
    ]


if __name__ == "__main__":
    import tempfile
    import time

    with tempfile.TemporaryDirectory() as top:
        for kind, _, check in cases(Path(top)):
            t0 = time.perf_counter()
            ok, said = check()
            print(f"{'clean ' if ok else 'DEFECT'}  {kind:<52} {time.perf_counter() - t0:5.1f} s  {said[:110]}")
