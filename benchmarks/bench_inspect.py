"""How long ``spinedesign inspect --markers`` takes on a 100,000-frame recording.

Writes a TRC of a standing person (16 Plug-in Gait-like markers, 100 Hz,
100,000 frames, bowing, facing 30 degrees) and a C3D of the same data, then
times the library call behind ``inspect`` (read, spine points, orientation
from every cue, base, planarity) and its parts, best of 3. Baseline in the
same run: a bare ``pandas.read_csv`` of the TRC's numbers (no header checks,
no units, no orientation), the least any TRC reader must do.

    python benchmarks/bench_inspect.py [--frames 100000]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

TESTS = Path(__file__).resolve().parents[1] / "tests"
sys.path[:0] = [str(TESTS), str(TESTS / "study")]  # the tests' planted people and their helpers

from spinedesign import api  # noqa: E402
from spinedesign.recordings.readers import read_trial, write_trc  # noqa: E402
from test_orientation import _person  # noqa: E402

MARKERS = "SACR=mean(LPSI,RPSI),T10,C7"


def best_of(f, n: int = 3) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=100_000)
    args = ap.parse_args()
    trial = _person(30.0, n=args.frames)
    with tempfile.TemporaryDirectory() as tmp:
        trc = Path(tmp) / "big.trc"
        write_trc(trc, trial)
        c3d = Path(tmp) / "big.c3d"
        _write_c3d(c3d, trial)
        rows = []
        for path in (trc, c3d):
            whole = best_of(lambda: api.inspect([path], MARKERS))
            read = best_of(lambda: read_trial(path))
            rows.append((path.suffix, whole, read))
        bare = best_of(lambda: pd.read_csv(trc, sep="\t", skiprows=6, header=None))
    print(f"{args.frames} frames, {trial.n_markers} markers")
    for suffix, whole, read in rows:
        print(f"  inspect --markers on {suffix}: {whole:.2f} s (reading {read:.2f} s, the rest {whole - read:.2f} s)")
    print(f"  baseline, bare pandas.read_csv of the TRC: {bare:.2f} s; "
          f"inspect / baseline = {rows[0][1] / bare:.2f}")


def _write_c3d(path: Path, trial) -> None:
    import ezc3d

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [trial.rate_hz]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(trial.labels)
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    pts = np.ones((4, trial.n_markers, trial.n_frames))
    pts[:3] = np.transpose(trial.positions * 1000, (2, 1, 0))
    c["data"]["points"] = pts
    c.write(str(path))


if __name__ == "__main__":
    main()
