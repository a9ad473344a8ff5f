"""Design-mode benchmarks: one whole-trajectory fit, the searches, scaling.

    python benchmarks/bench_design.py            # everything (about 10 minutes)
    python benchmarks/bench_design.py --quick    # skip the IPOPT baseline and 100k frames

Measured side by side in the same run:

* one design fit (12,000 frames, 4 joints, free centres and shapes, all
  constraints): spinedesign's structured solver vs IPOPT on the same CasADi
  statement (``nlpsol`` over a mapped SX function, exact Hessian; the
  "careful" formulation of the issue), from the same start;
* the design search over every structure of <= 4 joints, 9 markers, 10,000
  frames, and the same search fitting every feasible structure (exhaustive);
* the 25-marker search (12,950 structures), 10,000 frames;
* one fit at 1k, 10k and 100k frames: time and peak memory (tracemalloc for
  numpy arrays plus the process's peak RSS).

Compiled CasADi kernels are cached on disk; the first run compiles them (not
timed here: each kernel is warmed once before timing). Results go to
``benchmarks/out/design.json``.
"""

from __future__ import annotations

import argparse
import json
import resource
import tracemalloc
from pathlib import Path

import numpy as np

from spinedesign.kinematics.chain import Structure
from spinedesign.modes.design.fit import DesignOptions, fit_design
from spinedesign.modes.design.search import DesignSearchOptions, search_designs
from spinedesign.study.fitdata import FitData
from spinedesign.synthetic.planted import planted_chain

from _timing import best_of  # noqa: E402 - benchmarks/ is on sys.path when a script runs

OUT = Path(__file__).resolve().parent / "out"


def planted(n_markers: int, sites: tuple[int, ...], n_frames: int, spacing: float = 0.055, seed: int = 0):
    pl = planted_chain(n_markers, sites, spacing_m=spacing, depth_m=0.04, along=0.5, noise_m=0.001,
                       n_frames=n_frames, seed=seed)
    return pl, FitData(pl.xy, pl.trial_of_frame, pl.motions)


def bench_fit(ipopt: bool) -> dict:
    pl, data = planted(9, (0, 2, 4, 6), 12000)
    s = Structure(9, (1, 3, 5, 7))
    rest = pl.chain.shape
    fit_design(s, data.subset(np.arange(4000)), rest)  # warm the compiled kernel and numba
    t, fit = best_of(lambda: fit_design(s, data, rest), 3)
    out = {"frames": 12000, "joints": 4, "structure": s.starts, "seconds": t, "iterations": fit.iterations,
           "rms_mm": fit.rms_m * 1000, "objective": fit.objective, "status": fit.status,
           "centre_error_mm": float(np.linalg.norm(fit.chain.centres - pl.chain.centres, axis=1).max() * 1000)}
    print(f"design fit, 12k frames x 4 joints: {t:.3f} s, {fit.iterations} iterations, RMS {fit.rms_m * 1000:.4f} mm")
    if ipopt:
        ti, ref = best_of(lambda: fit_design(s, data, rest, DesignOptions(solver="ipopt")), 1)
        out["ipopt"] = {"seconds": ti, "iterations": ref.iterations, "status": ref.status,
                        "rms_mm": ref.rms_m * 1000, "objective_mm2": ref.objective,
                        "sse_gap_rel": (fit.sse_m2 - ref.sse_m2) / ref.sse_m2, "ratio": ti / t}
        print(f"  IPOPT (nlpsol, mapped SX, exact Hessian): {ti:.1f} s ({ti / t:.0f}x), RMS {ref.rms_m * 1000:.4f} mm,"
              f" SSE ours - IPOPT = {(fit.sse_m2 - ref.sse_m2) / ref.sse_m2:+.2e} (relative)")
    return out


def bench_search(n_markers: int, sites, n_frames: int, spacing: float, exhaustive: bool) -> dict:
    pl, data = planted(n_markers, sites, n_frames, spacing)
    owner = np.zeros(data.n_frames, int)
    opts = DesignSearchOptions(max_joints=4)
    t, res = best_of(lambda: search_designs(data, owner, ("s",), pl.chain.shape, pl.names, opts), 1)
    counts = {k: sum(s.status == k for s in res.scores) for k in ("fitted", "bounded out", "screened out", "infeasible")}
    truth = Structure.at_sites(sites, n_markers)
    out = {"markers": n_markers, "frames": n_frames, "structures": len(res.scores), "seconds": t, **counts,
           "best": {n: {"joints": b.label, "rms_mm": b.fit.rms_m * 1000} for n, b in res.best.items()},
           "found_planted": res.best[len(sites)].structure == truth}
    print(f"design search, {n_markers} markers, {n_frames} frames, {len(res.scores)} structures: {t:.1f} s "
          f"({counts}); planted found: {out['found_planted']}")
    if exhaustive:
        te, full = best_of(lambda: search_designs(data, owner, ("s",), pl.chain.shape, pl.names,
                                                DesignSearchOptions(max_joints=4, exhaustive=True)), 1)
        same = all(full.best[n].structure == res.best[n].structure for n in full.best)
        out["exhaustive"] = {"seconds": te, "fitted": full.n_fitted, "same_best": same, "ratio": te / t}
        print(f"  exhaustive (every feasible structure fitted): {te:.1f} s ({te / t:.1f}x), same best: {same}")
    return out


def bench_scaling(sizes: list[int]) -> dict:
    out = {}
    s = Structure(9, (1, 3, 5, 7))
    for n in sizes:
        pl, data = planted(9, (0, 2, 4, 6), n)
        tracemalloc.start()
        t, fit = best_of(lambda: fit_design(s, data, pl.chain.shape), 1)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        out[str(n)] = {"seconds": t, "iterations": fit.iterations, "us_per_frame_iteration": t / n / fit.iterations * 1e6,
                       "peak_traced_mb": peak / 2**20, "data_mb": data.xy.nbytes / 2**20}
        print(f"  {n:>7} frames: {t:.2f} s, {fit.iterations} iterations, "
              f"{t / n / fit.iterations * 1e6:.2f} us per frame and iteration, peak traced {peak / 2**20:.0f} MB")
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    OUT.mkdir(exist_ok=True)
    res = {"fit": bench_fit(ipopt=not args.quick)}
    res["search_9"] = bench_search(9, (0, 3, 6), 10000, 0.055, exhaustive=not args.quick)
    res["search_25"] = bench_search(25, (2, 8, 14, 20), 10000, 0.019, exhaustive=False)
    print("scaling of one fit:")
    res["scaling"] = bench_scaling([1000, 10000] + ([] if args.quick else [100000]))
    (OUT / "design.json").write_text(json.dumps(res, indent=2, default=str) + "\n")
    print(f"wrote {OUT / 'design.json'}")


if __name__ == "__main__":
    main()
