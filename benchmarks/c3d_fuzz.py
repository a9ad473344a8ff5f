"""Mutation fuzz of the C3D reader: random bytes changed in real C3D files.

Each mutant is one of the C3D files in ../shared/data/third-party-samples/
(and a small one ezc3d writes in a temporary folder) with 1 to 16 bytes, or
one 16-bit word set to an extreme value, changed in its header, its
parameter section or its data section. ``spinedesign inspect MUTANT`` is run
on each in a forked child (the command line's ``main``, with its stdout and
stderr sent to files: start-up is paid once, not per mutant), every 25th
also as a real ``python -m spinedesign inspect`` subprocess and every 10th
through ``read_trial``. Each run's wall time and peak memory (``wait4``) are
measured. A run is

* refused: exit 2 and exactly one ``spinedesign: error:`` line on stderr
  (``warning:`` lines allowed);
* accepted: exit 0;
* a defect: killed by a signal, a traceback (or any other exit), a messy
  refusal, more than 60 s, or more than 2 GB of memory.

The script exits 1 if there is any defect. Mutant files live in a temporary
folder (removed at the end); the source files are only read.

    python benchmarks/c3d_fuzz.py --mutants 3000 --seed 1 --jobs 2
"""

from __future__ import annotations

import argparse
import contextlib
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from collections import Counter
from multiprocessing import get_context
from pathlib import Path

SAMPLES = Path(__file__).resolve().parents[2] / "shared" / "data" / "third-party-samples"
TIMEOUT_S = 60.0
MEMORY_LIMIT_BYTES = 2 * 10 ** 9
EXTREME_WORDS = (0x0000, 0x0001, 0x7FFF, 0x8000, 0xFFFF, 0x00FF, 0xFF00)
DEFECTS = ("signal", "traceback", "messy", "timeout", "memory")

_SOURCES: list[tuple[str, bytes]] = []
_TMP = Path()


def small_c3d(folder: Path) -> Path:
    """A small C3D (5 markers, 60 frames, 2 analog channels) written by ezc3d."""
    import ezc3d
    import numpy as np

    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [100.0]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = [f"M{i}" for i in range(5)]
    c3d["parameters"]["ANALOG"]["RATE"]["value"] = [200.0]
    c3d["parameters"]["ANALOG"]["LABELS"]["value"] = ["A0", "A1"]
    t = np.linspace(0, 1, 60)
    points = np.ones((4, 5, 60))
    points[:3] = 1000 * (np.arange(5)[None, :, None] * 0.1 + np.sin(t)[None, None, :])
    c3d["data"]["points"] = points
    c3d["data"]["analogs"] = np.zeros((1, 2, 120))
    path = folder / "ezc3d_small.c3d"
    c3d.write(str(path))
    return path


def sections(data: bytes) -> dict[str, tuple[int, int]]:
    """Byte ranges of the header, parameter section and (the start of) the data section."""
    param_start = max(data[0] - 1, 1) * 512
    n_blocks = data[param_start + 2] if param_start + 2 < len(data) else 1
    data_start = param_start + 512 * max(n_blocks, 1)
    return {"header": (0, 512), "parameters": (param_start, min(data_start, len(data))),
            "data": (min(data_start, len(data) - 1), min(len(data), data_start + 65536))}


def mutate(rng: random.Random, data: bytes) -> tuple[bytes, str]:
    """A mutant of ``data`` and where it was changed."""
    region = rng.choices(("header", "parameters", "data"), weights=(1, 3, 1))[0]
    start, end = sections(data)[region]
    out = bytearray(data)
    if rng.random() < 0.3 and end - start > 2:
        at = rng.randrange(start, end - 1)
        out[at:at + 2] = rng.choice(EXTREME_WORDS).to_bytes(2, "little")
        return bytes(out), f"{region}: word at {at}"
    n = rng.choice((1, 1, 1, 2, 4, 8, 16))
    spots = sorted(rng.randrange(start, end) for _ in range(n))
    for at in spots:
        out[at] = rng.randrange(256)
    return bytes(out), f"{region}: {n} byte(s) from {spots[0]}"


def warm_up(path: Path) -> None:
    """Run inspect once here, so that every forked child has the command line's modules imported already."""
    from spinedesign.cli import main

    with open(os.devnull, "w") as sink, contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
        main(["inspect", str(path)])


def _init(sources: list[tuple[str, bytes]], tmp: str) -> None:
    global _SOURCES, _TMP
    _SOURCES, _TMP = sources, Path(tmp)


def _child_main(how: str, path: Path, out: Path, err: Path) -> None:
    """In the forked child: run inspect (or read_trial) with stdout/stderr sent to files; never returns."""
    code = 1
    try:
        for fd, name in ((1, out), (2, err)):
            os.dup2(os.open(name, os.O_WRONLY | os.O_CREAT | os.O_TRUNC), fd)
        sys.stdout, sys.stderr = open(1, "w", closefd=False), open(2, "w", closefd=False)
        if how == "read_trial":
            from spinedesign.errors import SpineDesignError
            from spinedesign.recordings.readers import read_trial

            try:
                read_trial(path)
                code = 0
            except SpineDesignError as exc:
                print(f"spinedesign: error: {exc}", file=sys.stderr)
                code = 2
        else:
            from spinedesign.cli import main

            code = int(main(["inspect", str(path)]) or 0)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:  # noqa: BLE001 - a traceback is the defect looked for
        traceback.print_exc()
        code = 1
    finally:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)


def _wait(pid: int, start: float) -> tuple[int | None, int | None, float, int]:
    """(exit code, signal, wall s, peak RSS bytes) of child ``pid``, killed after TIMEOUT_S."""
    while True:
        done, status, usage = os.wait4(pid, os.WNOHANG)
        if done:
            break
        if time.monotonic() - start > TIMEOUT_S:
            os.kill(pid, signal.SIGKILL)
            _, status, usage = os.wait4(pid, 0)
            break
        time.sleep(0.005)
    code = os.WEXITSTATUS(status) if os.WIFEXITED(status) else None
    sig = os.WTERMSIG(status) if os.WIFSIGNALED(status) else None
    return code, sig, time.monotonic() - start, usage.ru_maxrss * 1024  # Linux: ru_maxrss in KiB


def _run_forked(how: str, path: Path) -> tuple[int | None, int | None, float, int, str]:
    """(exit code, signal, wall s, peak RSS bytes, stderr) of ``how`` on ``path`` in a forked child."""
    out, err = path.with_suffix(".out"), path.with_suffix(".err")
    start = time.monotonic()
    pid = os.fork()
    if pid == 0:
        _child_main(how, path, out, err)
    result = _wait(pid, start)
    return (*result, err.read_text(errors="replace") if err.exists() else "")


def _run_subprocess(path: Path) -> tuple[int | None, int | None, float, int, str]:
    """The same through ``python -m spinedesign inspect`` in a subprocess."""
    err = path.with_suffix(".err")
    start = time.monotonic()
    with open(err, "wb") as handle:
        proc = subprocess.Popen([sys.executable, "-m", "spinedesign", "inspect", str(path)],
                                stdout=subprocess.DEVNULL, stderr=handle, cwd=path.parent)
        result = _wait(proc.pid, start)
        proc.returncode = 0  # reaped by _wait (for its rusage), not by Popen
    return (*result, err.read_text(errors="replace"))


def classify(code: int | None, sig: int | None, wall: float, peak: int, err: str) -> str:
    """refused, accepted or the kind of defect."""
    if wall > TIMEOUT_S:
        return "timeout"
    if peak > MEMORY_LIMIT_BYTES:
        return "memory"
    if sig is not None:
        return "signal"
    if "Traceback" in err:
        return "traceback"
    lines = [line for line in err.splitlines() if line.strip() and "warning:" not in line]
    if code == 2:
        return "refused" if len(lines) == 1 and lines[0].startswith("spinedesign: error:") else "messy"
    if code == 0:
        return "accepted"
    return "traceback"


def fuzz_one(task: tuple[int, int]) -> tuple[int, str, str, str, float, int, str]:
    """Make mutant ``index`` and run it; (index, how, source, where, wall, peak, outcome-and-stderr)."""
    index, seed = task
    rng = random.Random(f"{seed}:{index}")
    name, data = _SOURCES[index % len(_SOURCES)]
    mutant, where = mutate(rng, data)
    path = _TMP / f"m{os.getpid()}.c3d"
    path.write_bytes(mutant)
    how = "subprocess" if index % 25 == 0 else "read_trial" if index % 10 == 5 else "inspect"
    code, sig, wall, peak, err = _run_subprocess(path) if how == "subprocess" else _run_forked(how, path)
    outcome = classify(code, sig, wall, peak, err)
    if outcome in DEFECTS:
        keep = _TMP / "defects"
        keep.mkdir(exist_ok=True)
        (keep / f"mutant{index}.c3d").write_bytes(mutant)
    said = err.strip().splitlines()[-1][:160] if err.strip() else (f"signal {sig}" if sig else "")
    return index, how, name, where, wall, peak, f"{outcome}\t{said}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mutants", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--keep", type=Path, help="copy defective mutants into this folder")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="c3d_fuzz_") as tmp:
        sources = []
        if SAMPLES.is_dir():
            sources = [(p.name, p.read_bytes()) for p in sorted(SAMPLES.glob("*.c3d"))]
        else:
            print(f"{SAMPLES} is absent: fuzzing only a small C3D written by ezc3d")
        small = small_c3d(Path(tmp))
        sources.append((small.name, small.read_bytes()))
        warm_up(small)
        print(f"{args.mutants} mutants of {len(sources)} C3D files, seed {args.seed}, {args.jobs} job(s)")
        counts: Counter[str] = Counter()
        hows: Counter[str] = Counter()
        walls, peaks, defects = [], [], []
        start = time.monotonic()
        tasks = [(i, args.seed) for i in range(args.mutants)]
        with get_context("fork").Pool(args.jobs, initializer=_init, initargs=(sources, tmp)) as pool:
            for n, (index, how, name, where, wall, peak, result) in enumerate(pool.imap_unordered(fuzz_one, tasks), 1):
                outcome, said = result.split("\t", 1)
                counts[outcome] += 1
                hows[how] += 1
                walls.append(wall)
                peaks.append(peak)
                if outcome in DEFECTS:
                    defects.append(f"  {outcome}: mutant {index} of {name} ({where}, {how}, {wall:.1f} s, "
                                   f"{peak / 2 ** 20:.0f} MiB): {said}")
                if n % 100 == 0:
                    print(f"  {n}/{args.mutants} in {time.monotonic() - start:.0f} s: {dict(counts)}", flush=True)
        if args.keep and (Path(tmp) / "defects").is_dir():
            args.keep.mkdir(parents=True, exist_ok=True)
            for p in (Path(tmp) / "defects").iterdir():
                (args.keep / p.name).write_bytes(p.read_bytes())
    elapsed = time.monotonic() - start
    walls.sort()
    print(f"\n{args.mutants} mutants in {elapsed:.0f} s ({dict(hows)})")
    for kind in ("refused", "accepted", "signal", "traceback", "messy", "timeout", "memory"):
        print(f"  {kind:10s} {counts[kind]}")
    print(f"  wall time: median {walls[len(walls) // 2]:.2f} s, max {walls[-1]:.1f} s; "
          f"peak memory max {max(peaks) / 2 ** 20:.0f} MiB")
    print("\n".join(defects) if defects else "no defects")
    return 1 if defects else 0


if __name__ == "__main__":
    sys.exit(main())
