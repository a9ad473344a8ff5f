"""Where the structure search spends its time (pyinstrument).

Makes the same planted data as ``bench_search.py`` (9 markers, joints at
sites 0, 3, 6, 1 mm noise, range -3..17 deg), warms up the numba kernels, then
profiles ONE full search of every structure (1..8 joints) and writes
``benchmarks/out/profile.txt``:

* a header with the wall and CPU time, the machine load, and the time per
  joint count (from the search's progress callback);
* pyinstrument's call tree (main thread; time inside the compiled numba
  kernels shows up as their Python call, e.g. ``_Batch.solve``);
* a flat list of the functions with the most self time.

Usage::

    python benchmarks/profile_search.py [--frames 12000] [--verify] [--interval 0.001]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from math import comb
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
OUT = HERE / "out"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Profile the structure search with pyinstrument.")
    ap.add_argument("--frames", type=int, default=12000)
    ap.add_argument("--verify", action="store_true", help="profile verify_best=True (multi-start checks)")
    ap.add_argument("--interval", type=float, default=0.001, help="sampling interval, s")
    ap.add_argument("--out", type=Path, default=OUT / "profile.txt")
    args = ap.parse_args(argv)

    from pyinstrument import Profiler

    from spinedesign.kinematics.chain import Chain, Structure
    from spinedesign.kinematics.angles import fit_chains
    from spinedesign.study.fitdata import FitData
    from spinedesign.study.settings import Constraints
    from spinedesign.modes.paper.search import SearchOptions, search_structures
    from spinedesign.study.fitdata import Group
    from spinedesign.synthetic.planted import planted_chain

    lo, hi = float(np.deg2rad(-3.0)), float(np.deg2rad(17.0))
    pl = planted_chain(9, (0, 3, 6), n_frames=args.frames, noise_m=0.001, range_deg=(-3.0, 17.0))
    data = FitData(pl.xy, pl.trial_of_frame, pl.motions)
    reference, names = pl.chain.shape, pl.names
    n_markers = len(reference)

    t0 = time.perf_counter()
    tiny = data.subset(np.arange(20))
    fit_chains([Chain.paper(Structure.at_sites((0, 3), n_markers), reference)], tiny, np.full(2, lo),
               np.full(2, hi), multistart=True)
    warm_s = time.perf_counter() - t0

    opts = SearchOptions(Constraints(max_joints=n_markers - 1, min_link_m=0.0, joint_lo_rad=lo, joint_hi_rad=hi), verify_best=args.verify)
    marks: list[tuple[int, float]] = []
    load0 = os.getloadavg()
    profiler = Profiler(interval=args.interval)
    t0, c0 = time.perf_counter(), time.process_time()
    profiler.start()
    result = search_structures([Group("S1", data, reference)], names, opts,
                               progress=lambda done, total: marks.append((done, time.perf_counter())))
    profiler.stop()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    load1 = os.getloadavg()

    lines = [
        f"profile of search_structures: {data.n_frames} frames, {len(result.scores)} structures, "
        f"verify_best={args.verify}",
        f"wall {wall:.2f} s (with the profiler), CPU {cpu:.2f} s, {os.cpu_count()} cpus, "
        f"load {tuple(round(v, 2) for v in load0)} -> {tuple(round(v, 2) for v in load1)}",
        f"warm-up (tiny fit, numba compile or cache load) {warm_s:.2f} s",
        f"us per frame-structure: {wall / (len(result.scores) * data.n_frames) * 1e6:.2f}",
        f"best 3-joint structure: {result.best[3].structure.sites}; chosen {result.chosen.label}",
        "",
        "fitting time per joint count (progress callback; verification, if any, comes after):",
        f"  {'joints':>6} {'structures':>10} {'s':>8} {'us/frame-struct':>16}",
    ]
    prev = t0
    done_prev = 0
    for n, (done, t) in enumerate(marks, start=1):
        k = done - done_prev
        lines.append(f"  {n:>6} {k:>10} {t - prev:>8.3f} {(t - prev) / (k * data.n_frames) * 1e6:>16.2f}")
        assert k == comb(n_markers - 1, n)
        prev, done_prev = t, done
    if marks:
        lines.append(f"  after the last group (verification, choice): {t0 + wall - marks[-1][1]:.3f} s")
    lines += ["", "=" * 78, "call tree", "=" * 78,
              profiler.output_text(unicode=False, color=False, show_all=False),
              "=" * 78, "flat: self time", "=" * 78,
              profiler.output_text(unicode=False, color=False, flat=True)]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    print("\n".join(lines[:8 + len(marks) + 2]))
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
