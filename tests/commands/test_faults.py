"""Fault injection: kill -9 and SIGTERM at random points of ``optimize``,
``export`` and ``sweep`` (real processes), a file system that refuses to
grow a file (RLIMIT_FSIZE) and, where the machine allows, a full tmpfs.

After every fault the output folder holds either the previous complete set
or the new complete set, byte for byte, never a mix; and after the next run
no scratch is left. A paper-mode study of two bundled trials keeps each run
at a few seconds; faults run two at a time.
"""

from __future__ import annotations

import hashlib
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from spinedesign.api import default_problem_path
from spinedesign.files.transaction import MANIFEST, OutputSet

pytestmark = [pytest.mark.skipif(sys.platform != "linux", reason="signals and RLIMIT_FSIZE as on Linux"),
              pytest.mark.slow]  # each test runs the tool in subprocesses, killed at many points

CMD = [sys.executable, "-m", "spinedesign"]
POINTS = 20  # per command, alternating kill -9 and SIGTERM
RNG = np.random.default_rng(11)


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    """A paper-mode problem over two of the bundled trials."""
    folder = tmp_path_factory.mktemp("small")
    data = default_problem_path().parent
    trials = "".join(f'[[trials]]\nfile = "{data / f"S1_{m}.trc"}"\nsubject = "S1"\nmotion = "{m}"\n'
                     for m in ("bow", "typing"))
    path = folder / "small.toml"
    path.write_text('name = "small"\nmarkers = ["SACR", "L4", "L2", "T12", "T10", "T8", "T6", "T3", "C7"]\n'
                    '[plane]\nbase = "fixed"\n[search]\nmode = "paper"\n[constraints]\nmax_joints = 2\n' + trials)
    return path


def _digest(path: Path) -> str:
    data = path.read_bytes()
    if path.name == "design.json":  # the one field that differs between equal runs
        record = json.loads(data)
        record.get("search", {}).pop("search_seconds", None)
        _drop_seconds(record)
        data = json.dumps(record, sort_keys=True).encode()
    return hashlib.sha1(data).hexdigest()


def _drop_seconds(node) -> None:
    if isinstance(node, dict):
        for key in [k for k in node if k.endswith("seconds") or k == "elapsed_s"]:
            node.pop(key)
        for value in node.values():
            _drop_seconds(value)
    elif isinstance(node, list):
        for value in node:
            _drop_seconds(value)


def snapshot(folder: Path, skip: tuple[str, ...] = ()) -> dict[str, str]:
    """Every file below ``folder`` (the manifest too) and its digest."""
    if not folder.is_dir():
        return {}
    return {p.relative_to(folder).as_posix(): _digest(p) for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.relative_to(folder).as_posix().startswith(skip)}


def residue(out: Path) -> list[str]:
    inside = [p.name for p in out.iterdir() if p.name.startswith(".spinedesign-") and p.name != MANIFEST] \
        if out.is_dir() else []
    return inside + [p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.spinedesign-")]


def spinedesign(args: list, kill_at: float | None = None, sig: int = signal.SIGTERM,
                fsize: int | None = None) -> tuple[int, str, float]:
    """Run the command line; send ``sig`` after ``kill_at`` s. Returns the
    exit code (negative: killed by that signal), stderr and the run time."""
    def limit() -> None:
        if fsize is not None:  # writes beyond fsize bytes fail with EFBIG, as on a full disk
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))

    t0 = time.perf_counter()
    proc = subprocess.Popen(CMD + [str(a) for a in args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, preexec_fn=limit)
    if kill_at is not None:
        try:
            proc.wait(timeout=kill_at)
        except subprocess.TimeoutExpired:
            proc.send_signal(sig)
    _, err = proc.communicate(timeout=300)
    return proc.returncode, err, time.perf_counter() - t0


def _check_stopped(code: int, err: str, sig: int) -> None:
    """A fault ends as a signal's exit (SIGTERM: 143 and one line), or the run
    had finished (0) before it came."""
    assert "Traceback" not in err, err
    if sig == signal.SIGKILL:
        assert code in (0, -signal.SIGKILL), (code, err)
    else:
        assert code in (0, 143, -signal.SIGTERM), (code, err)
        if code == 143:
            assert err.strip().splitlines()[-1].startswith("spinedesign: interrupted; "), err


def _faults(run_one, duration: float) -> list:
    """Run POINTS faults, two at a time, at random points over the run."""
    points = np.sort(RNG.uniform(0.15, 1.05, POINTS)) * duration
    jobs = [(k, float(t), signal.SIGKILL if k % 2 == 0 else signal.SIGTERM) for k, t in enumerate(points)]
    with ThreadPoolExecutor(max_workers=2) as pool:
        return list(pool.map(lambda job: run_one(*job), jobs))


def _next_run(out: Path) -> None:
    """What every next run does first: finish or clean up what was left."""
    with OutputSet(out, ["none"]):
        pass


@pytest.fixture(scope="module")
def sets(small, tmp_path_factory):
    """An old complete set (1 joint) and the new one (2 joints) it becomes,
    each written by an uninterrupted run, and the new run's duration."""
    root = tmp_path_factory.mktemp("sets")
    code, err, _ = spinedesign(["optimize", small, "--max-joints", "1", "--out", root / "old"])
    assert code == 0, err
    code, err, seconds = spinedesign(["optimize", small, "--out", root / "new"])
    assert code == 0, err
    return root, snapshot(root / "old"), snapshot(root / "new"), seconds


def test_optimize_killed_anywhere_leaves_the_old_set_or_the_new_one(sets, small, tmp_path):
    root, old, new, seconds = sets
    assert old != new

    def one(k: int, at: float, sig: int):
        out = tmp_path / f"run{k}"
        shutil.copytree(root / "old", out)
        code, err, _ = spinedesign(["optimize", small, "--out", out, "--force"], at, sig)
        _check_stopped(code, err, sig)
        now = snapshot(out)
        assert now in (old, new), (k, at, sig, sorted(set(now.items()) ^ set(old.items())))
        _next_run(out)
        assert residue(out) == [] and snapshot(out) == now
        return "new" if now == new else "old"

    outcomes = _faults(one, seconds)
    assert "old" in outcomes  # the faults did land before the commit


def test_a_killed_first_run_leaves_no_folder_or_a_complete_one(sets, small, tmp_path):
    root, _, new, seconds = sets

    def one(k: int, at: float, sig: int):
        out = tmp_path / f"first{k}"
        code, err, _ = spinedesign(["optimize", small, "--out", out], at * 0.5 + seconds * 0.5, sig)
        _check_stopped(code, err, sig)
        assert snapshot(out) in ({}, new)
        if sig == signal.SIGKILL and out.parent.is_dir():
            _next_run(out)
            assert residue(out) == []
        return code

    with ThreadPoolExecutor(max_workers=2) as pool:
        list(pool.map(lambda j: one(*j), [(k, seconds * f, signal.SIGKILL if k % 2 else signal.SIGTERM)
                                           for k, f in enumerate((0.6, 0.75, 0.85, 0.95))]))


def test_export_killed_anywhere_leaves_the_old_set_or_the_new_one(sets, tmp_path):
    root, _, _, _ = sets
    base = tmp_path / "base"
    for name in ("old", "new"):
        code, err, _ = spinedesign(["export", "all", root / name / "design.json", "--out", base / name])
        assert code == 0, err
    old, new = snapshot(base / "old"), snapshot(base / "new")
    assert old != new
    t0 = time.perf_counter()
    spinedesign(["export", "all", root / "new" / "design.json", "--out", tmp_path / "timing"])
    seconds = time.perf_counter() - t0

    def one(k: int, at: float, sig: int):
        out = tmp_path / f"exp{k}"
        shutil.copytree(base / "old", out)
        code, err, _ = spinedesign(["export", "all", root / "new" / "design.json", "--out", out, "--force"], at, sig)
        _check_stopped(code, err, sig)
        now = snapshot(out)
        assert now in (old, new), (k, at, sig)
        _next_run(out)
        assert residue(out) == []
        return now == new

    _faults(one, seconds)


def test_sweep_killed_anywhere_keeps_whole_cases_and_resumes(small, tmp_path):
    grid = ["--min-link", "80,100,120", "--joint-range", "-3,17;-5,20", "--workers", "1"]
    ref = tmp_path / "ref"
    code, err, seconds = spinedesign(["sweep", small, *grid, "--out", ref])
    assert code == 0, err
    code, err, _ = spinedesign(["sweep", small, "--min-link", "90", "--workers", "1", "--out", tmp_path / "old"])
    assert code == 0, err
    outputs = ("sweep.", "error_vs", "pareto", "heatmap", MANIFEST)
    old = snapshot(tmp_path / "old", ("cases",))
    columns = ["case", "status", "joints", "n_joints", "rms_mm", "max_mm"]
    expected = _table(ref)[columns]

    def one(k: int, at: float, sig: int):
        out = tmp_path / f"sw{k}"
        shutil.copytree(tmp_path / "old", out)
        code, err, _ = spinedesign(["sweep", small, *grid, "--out", out], at, sig)
        _check_stopped(code, err, sig)
        sweep_files = {k: v for k, v in snapshot(out, ("cases",)).items() if k.startswith(outputs)}
        complete = code == 0 or set(sweep_files) == set(snapshot(ref, ("cases",))) and sweep_files != old
        assert sweep_files == old or complete, (k, at, sig)
        for case in (out / "cases").glob("*.json"):  # every stored case is whole
            assert json.loads(case.read_text())["id"] == case.stem
        if code == 143:
            assert "cases kept" in err or "nothing written" in err, err
        if k % 4:  # the next run cleans up ...
            _next_run(out)
            assert residue(out) == []
            return code
        code, err, _ = spinedesign(["sweep", small, *grid, "--out", out])  # ... and resumes
        assert code == 0, err
        assert _table(out)[columns].equals(expected)
        assert residue(out) == []
        return code

    _faults(one, seconds)


def _table(folder: Path):
    import pandas as pd

    return pd.read_csv(folder / "sweep.csv").sort_values("case").reset_index(drop=True)


# --------------------------------------------------------------------------- #
# A disk that fills up
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("fsize", [2_000, 30_000, 120_000])
def test_a_write_that_fails_part_way_leaves_the_old_set(sets, small, tmp_path, fsize):
    root, old, _, _ = sets
    out = tmp_path / "out"
    shutil.copytree(root / "old", out)
    code, err, _ = spinedesign(["optimize", small, "--out", out, "--force"], fsize=fsize)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "cannot be written" in lines[0], err
    assert snapshot(out) == old and residue(out) == []


def test_a_full_tmpfs_leaves_the_old_set(sets, small, tmp_path):
    root, old, _, _ = sets
    mount = tmp_path / "disk"
    mount.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root")
    used = sum(p.stat().st_size for p in (root / "old").rglob("*") if p.is_file())
    room = f"size={used // 1024 + 250}k"  # the old set and a part of the new one
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", room, "tmpfs", str(mount)], capture_output=True)
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {made.stderr.decode().strip()}")
    try:
        shutil.copytree(root / "old", mount / "out")
        code, err, _ = spinedesign(["optimize", small, "--out", mount / "out", "--force"])
        assert code == 2 and "No space left on device" in err and len(err.strip().splitlines()) == 1, err
        assert snapshot(mount / "out") == old and residue(mount / "out") == []
    finally:
        subprocess.run(["umount", str(mount)], capture_output=True)


def test_ctrl_c_in_a_parallel_sweep_stops_its_workers_and_keeps_the_cases(small, tmp_path):
    """Ctrl-C in a terminal reaches the whole process group: the workers
    ignore it, the sweep stops them, keeps every finished case and says so."""
    out = tmp_path / "sw"
    args = ["sweep", small, "--min-link", "80,100", "--joint-range", "-3,17;-5,20;-8,25", "--workers", "2",
            "--out", out]
    proc = subprocess.Popen(CMD + [str(a) for a in args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(_session(proc.pid)) < 3:  # the sweep and its workers
        time.sleep(0.2)
    time.sleep(1.0)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    if proc.returncode == 0:
        pytest.skip("the sweep finished before Ctrl-C")
    assert proc.returncode == 130, err
    lines = err.strip().splitlines()
    assert "Traceback" not in err and len(lines) == 1, err
    assert lines[0].startswith("spinedesign: interrupted; ") and "cases kept" in lines[0], err
    time.sleep(1.0)
    assert _session(proc.pid) == [], "workers outlived the sweep"
    assert residue(out) == []
    code, err, _ = spinedesign(args)  # resumes
    assert code == 0, err


def _session(sid: int) -> list[int]:
    """The live processes of session ``sid``."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[3]) == sid and fields[0] != "Z":
                found.append(int(entry.name))
    return found
