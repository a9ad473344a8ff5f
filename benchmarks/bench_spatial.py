"""3D spines: one whole-trajectory fit against today's planar fit and against
IPOPT on the same CasADi statement, the cost in frames, and the exact search
over sites and axis sets.

    python benchmarks/bench_spatial.py [--skip-ipopt] [--skip-search]

Planted data (``spinedesign.synthetic.planted3d``), 9 markers, 1 mm noise.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


sys.path.insert(0, str(Path(__file__).parent))
from _timing import best_of  # noqa: E402

from spinedesign.kinematics.chain import Structure  # noqa: E402
from spinedesign.kinematics.spatial import SpatialStructure  # noqa: E402
from spinedesign.modes.design.fit import DesignOptions, fit_design  # noqa: E402
from spinedesign.modes.spatial.fit import SpatialData, fit_spatial  # noqa: E402
from spinedesign.modes.spatial.search import SpatialSearchOptions, search_spatial  # noqa: E402
from spinedesign.modes.spatial.statement import SpatialOptions, casadi_problem  # noqa: E402
from spinedesign.study.fitdata import FitData  # noqa: E402
from spinedesign.study.settings import Constraints  # noqa: E402
from spinedesign.synthetic.planted3d import MOTIONS_3D, planted_chain3d  # noqa: E402

FULL = ("flexion", "lateral", "twist")
STARTS = (1, 4, 6, 8)
IPOPT_FRAMES = 1200


def frames(d, n: int):
    """The first n frames of a planted set."""
    return SpatialData(d.xyz[:n], d.trial_of_frame[:n], d.motions)


def fit_3d(data, rest):
    st = SpatialStructure(Structure(9, STARTS), (FULL,) * 4)
    return fit_spatial(st, data, rest, SpatialOptions(Constraints()))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--skip-ipopt", action="store_true")
    ap.add_argument("--skip-search", action="store_true")
    args = ap.parse_args()
    d = planted_chain3d(seed=0, seconds_per_motion=12000 / 120 / len(MOTIONS_3D) + 0.01)
    rest = d.chain.shape
    data = frames(d, 12000)
    fit_3d(frames(d, 500), rest)  # compile and cache the kernels
    t3, f3 = best_of(lambda: fit_3d(data, rest), 3)
    planar = FitData.from_trials([d.xyz[:12000, :, :2]], ["all"])
    t2, f2 = best_of(lambda: fit_design(Structure(9, STARTS), planar, rest[:, :2], DesignOptions(Constraints())), 3)
    print(f"one 3D fit, 12,000 frames, 4 joints x 3 axes: {t3:.2f} s (best of 3), {f3.iterations} iterations, "
          f"RMS {f3.rms_m * 1000:.4f} mm")
    print(f"today's planar design fit, same frames (x, y), 4 joints: {t2:.2f} s; ratio 3D / planar {t3 / t2:.2f}")
    for n in (3000, 6000, 12000):
        t, _ = best_of(lambda n=n: fit_3d(frames(d, n), rest), 2)
        print(f"  {n:6d} frames: {t:.2f} s, {t / n * 1e6:.0f} us per frame")
    if not args.skip_ipopt:
        import casadi as ca

        # IPOPT ran over 17 minutes on all 12,000 frames without finishing; both solvers get
        # the same 1,200 frames here.
        small = frames(d, IPOPT_FRAMES)
        t_ours, f_small = best_of(lambda: fit_3d(small, rest), 3)
        st = SpatialStructure(Structure(9, STARTS), (FULL,) * 4)
        opts = SpatialOptions(Constraints())
        t0 = time.perf_counter()
        prob = casadi_problem(st, small.xyz, rest, opts)
        solver = ca.nlpsol("ipopt", "ipopt", prob["nlp"], {"ipopt.print_level": 0, "print_time": False,
                                                           "ipopt.tol": 1e-10, "ipopt.max_iter": 500})
        out = solver(x0=prob["x0"], lbx=prob["lbx"], ubx=prob["ubx"], lbg=prob["lbg"], ubg=prob["ubg"])
        ti = time.perf_counter() - t0
        sse = float(out["f"]) / 1e6
        print(f"{IPOPT_FRAMES} frames: IPOPT on the same CasADi statement (exact Hessian): {ti:.1f} s, status "
              f"{solver.stats()['return_status']}, SSE {sse:.6g} vs ours {f_small.sse_m2:.6g} m^2 "
              f"({(sse - f_small.sse_m2) / f_small.sse_m2:+.2e}) in {t_ours:.2f} s; ours is {ti / t_ours:.0f}x faster")
    if not args.skip_search:
        d10 = planted_chain3d(seed=0, seconds_per_motion=10000 / 120 / len(MOTIONS_3D) + 0.01)
        sub = frames(d10, 10000)
        t0 = time.perf_counter()
        r = search_spatial(sub, d10.chain.shape, d10.names[:9], (), SpatialSearchOptions(
            SpatialOptions(Constraints()), max_joints=4))
        ts = time.perf_counter() - t0
        counts = {k: sum(s.status == k for s in r.scores) for k in ("fitted", "above threshold", "bounded out",
                                                                     "infeasible", "unsettled")}
        print(f"search, 9 markers, <= 4 joints, 10,000 frames, every axis offered: {ts:.1f} s, complete "
              f"{r.complete}; {counts}; chosen {r.chosen.label} ({r.chosen.fit.rms_m * 1000:.3f} mm)")


if __name__ == "__main__":
    main()
