"""Benchmark of the exhaustive structure search against two per-frame baselines.

In one run:

1. planted data: a 9-marker chain with 3 joints at sites (0, 3, 6), ``--frames``
   frames (default 12,000), 1 mm Gaussian noise, joint range -3..17 deg;
2. numba warm-up (a tiny fit, then a tiny search), timed apart;
3. OUR search of every structure (255 for 9 markers, 1..8 joints) over every
   frame, with ``verify_best=False`` and with ``verify_best=True`` (default,
   multi-start checks); wall time, microseconds per frame-structure, and
   whether the best 3-joint structure is sites (0, 3, 6);
4. baseline A: ``scipy.optimize.least_squares`` per frame (residual from
   ``spinedesign.kinematics.chain.forward``, Jacobian from ``spinedesign.kinematics.chain.jacobian``
   or 2-point differences, bounds, start at zero) on ``--subsample`` evenly
   spaced frames for a few structures, at scipy's default tolerances (timed)
   and at tight tolerances (for the optimum check);
5. baseline B: OpenSim inverse kinematics (``benchmarks/opensim_ik.py`` in a
   subprocess: opensim and casadi cannot share a process) on the same
   subsample, and on a contiguous block of frames of the same size (tracking
   from the previous frame, as the IK tool does on a recording);
6. a compact table on stdout and every figure in ``benchmarks/out/search.json``.

Per-frame costs of every method are recomputed the same way, with
``spinedesign.kinematics.chain.forward``: the sum over markers of the squared distance
between the virtual and the measured marker (m^2).

Usage::

    python benchmarks/bench_search.py [--frames 12000] [--subsample 200]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from math import comb
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
OUT = HERE / "out"


# --------------------------------------------------------------------------- #
# Helpers
# --------------------------------------------------------------------------- #
def parse_structures(text: str) -> list[tuple[int, ...]]:
    """'0;0,3,6;...' -> [(0,), (0, 3, 6), ...] (joint sites)."""
    return [tuple(int(v) for v in part.split(",")) for part in text.split(";") if part.strip()]


def machine_info() -> dict:
    import numba
    import numpy
    import scipy

    info = {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "numba_threads": numba.get_num_threads(),
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "numba": numba.__version__,
    }
    try:
        with open("/proc/cpuinfo") as fh:
            info["cpu_model"] = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), None)
    except OSError:
        info["cpu_model"] = platform.processor()
    try:
        import pyinstrument

        info["pyinstrument"] = pyinstrument.__version__
    except ImportError:
        pass
    try:
        info["git_head"] = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                                          text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "src"], cwd=ROOT, capture_output=True,
                               text=True, timeout=10).stdout.split("\n")
        info["git_src_changes"] = [ln for ln in dirty if ln.strip()]
    except (OSError, subprocess.SubprocessError):
        pass
    return info


def loadavg() -> list[float] | None:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


def frame_costs(chain, q: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Sum over markers of squared marker distances per frame, m^2."""
    from spinedesign.kinematics.chain import forward

    return ((forward(chain, q) - xy) ** 2).sum(axis=(1, 2))


def compare(ours: np.ndarray, base: np.ndarray, frames: np.ndarray, label: str, rtol: float) -> dict:
    """Per-frame cost comparison; ``rel = (ours - base) / base``."""
    rel = (ours - base) / np.maximum(np.abs(base), 1e-300)
    lower = rel < -rtol
    higher = rel > rtol
    worst = np.argsort(-rel)[: min(10, int(higher.sum()))]
    return {
        "structure": label,
        "n_frames": int(len(rel)),
        "max_abs_rel_diff": float(np.abs(rel).max()),
        "max_rel_ours_above": float(rel.max()),
        "max_rel_ours_below": float(-rel.min()),
        "frac_ours_lower": float(lower.mean()),
        "frac_equal": float((~lower & ~higher).mean()),
        "frac_ours_higher": float(higher.mean()),
        "sum_cost_ours_m2": float(ours.sum()),
        "sum_cost_base_m2": float(base.sum()),
        # Frames where the baseline is lower: a bug (or a local minimum) in ours.
        "ours_higher_frames": [{"frame": int(frames[k]), "cost_ours_m2": float(ours[k]),
                                "cost_base_m2": float(base[k]), "rel": float(rel[k])} for k in worst],
    }


def extrapolate(per_frame_s: dict[int, float], n_markers: int, max_joints: int, n_frames: int) -> dict:
    """Full-search time from per-frame-structure times measured at a few joint
    counts: linear interpolation in the joint count, weighted by the number
    of structures C(M-1, n) of each count."""
    ns = np.array(sorted(per_frame_s))
    ts = np.array([per_frame_s[n] for n in ns])
    counts = {n: comb(n_markers - 1, n) for n in range(1, max_joints + 1)}
    est = {n: float(np.interp(n, ns, ts)) for n in counts}
    total = n_frames * sum(counts[n] * est[n] for n in counts)
    return {"per_frame_structure_s_by_joints": est, "structures_by_joints": counts,
            "full_search_s": float(total), "mean_ms_per_frame_structure": float(total / n_frames
                                                                                / sum(counts.values()) * 1e3)}


# --------------------------------------------------------------------------- #
# The steps
# --------------------------------------------------------------------------- #
def warm_up(data, reference, names, subjects, lo, hi) -> dict:
    from spinedesign.kinematics import _kernels
    from spinedesign.kinematics.chain import Chain, Structure
    from spinedesign.kinematics.angles import fit_chains
    from spinedesign.study.settings import Constraints
    from spinedesign.modes.paper.search import SearchOptions, search_structures
    from spinedesign.study.fitdata import Group

    t0 = time.perf_counter()
    tiny = data.subset(np.arange(min(20, data.n_frames)))
    chain = Chain.paper(Structure.at_sites((0, 3), len(reference)), reference)
    fit_chains([chain], tiny, np.full(2, lo), np.full(2, hi), multistart=True)
    fit_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    search_structures([Group("S1", tiny, reference)], names,
                      SearchOptions(Constraints(max_joints=len(reference) - 1, min_link_m=0.0, joint_lo_rad=lo, joint_hi_rad=hi), verify_best=False))
    search_s = time.perf_counter() - t0
    # Latency of one small parallel kernel call, warm: on an idle machine well
    # under a millisecond; far more means the numba threads wait for a CPU.
    lat = []
    for _ in range(20):
        t1 = time.perf_counter()
        fit_chains([chain], tiny, np.full(2, lo), np.full(2, hi))
        lat.append(time.perf_counter() - t1)
    stats = {}
    for name in ("solve", "energies"):
        st = getattr(getattr(_kernels, name), "stats", None)
        if st is not None:
            stats[name] = {"cache_hits": int(sum(st.cache_hits.values())),
                           "cache_misses": int(sum(st.cache_misses.values()))}
    loaded = bool(stats) and all(v["cache_misses"] == 0 and v["cache_hits"] > 0 for v in stats.values())
    return {"tiny_fit_s": fit_s, "tiny_search_s": search_s, "numba_cache": stats,
            "tiny_fit_latency_ms_median": float(np.median(lat) * 1e3),
            "tiny_fit_latency_ms_max": float(np.max(lat) * 1e3),
            "kernels_from_cache": loaded}


def run_ours(data, reference, names, subjects, lo, hi, verify: bool, repeat: int) -> tuple[dict, object]:
    from spinedesign.modes.paper.search import SearchOptions, search_structures
    from spinedesign.study.settings import Constraints
    from spinedesign.study.fitdata import Group

    opts = SearchOptions(Constraints(max_joints=len(reference) - 1, min_link_m=0.0, joint_lo_rad=lo, joint_hi_rad=hi),
                         verify_best=verify)
    walls, cpus = [], []
    result = None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        result = search_structures([Group("S1", data, reference)], names, opts)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    n_struct = len(result.scores)
    wall = min(walls)
    best = {int(n): {"label": s.label, "sites": list(s.structure.sites), "rms_mm": s.fit.rms_m * 1e3,
                     "verified": s.verified} for n, s in sorted(result.best.items())}
    out = {
        "verify_best": verify,
        "wall_s": wall,
        "wall_s_all": walls,
        # CPU seconds of this process (all threads): on an idle 2-core machine
        # the wall time would be about cpu_s / 2 if the parallel part dominates.
        "cpu_s": cpus[int(np.argmin(walls))],
        "cpu_s_all": cpus,
        "elapsed_s_reported": result.elapsed_s,
        "n_structures": n_struct,
        "n_frames": data.n_frames,
        "us_per_frame_structure": wall / (n_struct * data.n_frames) * 1e6,
        "best_3_joint_sites": best.get(3, {}).get("sites"),
        "best_3_joint_is_planted": best.get(3, {}).get("sites") == [0, 3, 6],
        "best_per_joint_count": best,
        "chosen": result.chosen.label,
        "n_unconverged_total": int(sum(s.fit.n_unconverged for s in result.scores)),
        "n_verified": int(sum(s.verified for s in result.scores)),
        "restart_improved_frames": int(sum(s.fit.restart_improved_frames for s in result.scores)),
        "restart_gain_m2": float(sum(s.fit.restart_gain_m2 for s in result.scores)),
        "load_after": loadavg(),
    }
    return out, result


def run_scipy(chains, data, frames, lo, hi, jac: str, tol: float | None) -> dict:
    """least_squares per frame and structure from zero. Returns per structure
    the angles, time and evaluation counts."""
    from scipy.optimize import least_squares

    from spinedesign.kinematics.chain import forward, jacobian

    kw = {} if tol is None else {"ftol": tol, "xtol": tol, "gtol": tol}
    out = {}
    for chain in chains:
        n = chain.n_joints
        lo_v, hi_v = np.full(n, lo), np.full(n, hi)
        q = np.empty((len(frames), n))
        nfev = np.empty(len(frames), int)
        status = np.empty(len(frames), int)
        t0 = time.perf_counter()
        for k, t in enumerate(frames):
            meas = data.xy[t].ravel()

            def resid(x, meas=meas):
                return forward(chain, x[None])[0].ravel() - meas

            if jac == "analytic":
                def jfun(x):
                    return jacobian(chain, x[None])[0].reshape(-1, n)
            else:
                jfun = "2-point"
            r = least_squares(resid, np.zeros(n), jac=jfun, bounds=(lo_v, hi_v), method="trf", **kw)
            q[k], nfev[k], status[k] = r.x, r.nfev, r.status
        elapsed = time.perf_counter() - t0
        out[chain.structure.sites] = {"q": q, "s": elapsed, "nfev_mean": float(nfev.mean()),
                                      "status_counts": {int(v): int(c) for v, c in zip(*np.unique(status,
                                                                                               return_counts=True))}}
    return out


def run_opensim(reference, xy, times, chains, lo, hi, accuracy, tag: str, scale: float) -> dict:
    """Run benchmarks/opensim_ik.py in a subprocess on frames xy (F, M, 2)."""
    n_struct, width = len(chains), max(ch.n_joints for ch in chains)
    starts = np.full((n_struct, width), -1, dtype=np.int64)
    centres = np.full((n_struct, width, 2), np.nan)
    for s, ch in enumerate(chains):
        starts[s, :ch.n_joints] = ch.structure.starts
        centres[s, :ch.n_joints] = ch.centres
    inp, outp = OUT / f"opensim_{tag}_in.npz", OUT / f"opensim_{tag}_out.npz"
    np.savez(inp, reference=reference, xy=xy, times=times, starts=starts, centres=centres,
             lo_rad=lo, hi_rad=hi, accuracy=accuracy)
    t0 = time.perf_counter()
    cmd = [sys.executable, str(HERE / "opensim_ik.py"), str(inp), str(outp), "--workdir", str(OUT),
           "--scale", repr(scale)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1200)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"opensim_ik.py failed ({proc.returncode}):\n{proc.stderr[-4000:]}")
    d = np.load(outp)
    return {"q": d["q"], "sq_err": d["sq_err"], "frame_s": d["frame_s"], "setup_s": d["setup_s"],
            "loop_s": d["loop_s"], "trc_s": float(d["trc_s"]), "version": str(d["opensim_version"]),
            "subprocess_wall_s": wall}


# --------------------------------------------------------------------------- #
# Main
# --------------------------------------------------------------------------- #
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Time the structure search against scipy and OpenSim IK.")
    ap.add_argument("--frames", type=int, default=12000)
    ap.add_argument("--subsample", type=int, default=200, help="frames for the baselines")
    ap.add_argument("--structures", default="0;0,3,6;0,2,3,5,6;0,1,2,3,4,5,6,7",
                    help="joint sites of the baseline structures, ';'-separated")
    ap.add_argument("--scipy-jac", choices=("analytic", "2-point"), default="analytic")
    ap.add_argument("--scipy-tight-tol", type=float, default=1e-12,
                    help="ftol = xtol = gtol of the tight scipy run (optimum check)")
    ap.add_argument("--opensim-accuracy", type=float, default=1e-8)
    ap.add_argument("--equal-rtol", type=float, default=1e-7,
                    help="per-frame costs within this relative difference count as equal")
    ap.add_argument("--contiguous-start", type=int, default=150,
                    help="first frame of the contiguous OpenSim block (150: the bow, rising out of rest)")
    ap.add_argument("--repeat", type=int, default=1, help="repeats of the verify_best=False search (min kept)")
    ap.add_argument("--no-verify-run", action="store_true", help="skip the verify_best=True search")
    ap.add_argument("--no-opensim", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=None, help="numba threads (default: numba's, = cores)")
    ap.add_argument("--json", type=Path, default=OUT / "search.json")
    args = ap.parse_args(argv)
    OUT.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    report: dict = {"args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
                    "load_start": loadavg()}

    t0 = time.perf_counter()
    from spinedesign.kinematics.chain import Chain, Structure
    from spinedesign.study.fitdata import FitData
    from spinedesign.synthetic.planted import planted_chain
    import spinedesign.modes.paper.search  # noqa: F401 - import time belongs here

    report["import_s"] = time.perf_counter() - t0
    if args.threads:
        import numba

        numba.set_num_threads(args.threads)
    report["machine"] = machine_info()

    # 1. Data.
    t0 = time.perf_counter()
    lo, hi = float(np.deg2rad(-3.0)), float(np.deg2rad(17.0))
    pl = planted_chain(9, (0, 3, 6), n_frames=args.frames, noise_m=0.001, range_deg=(-3.0, 17.0), seed=args.seed)
    data = FitData(pl.xy, pl.trial_of_frame, pl.motions)
    reference, names = pl.chain.shape, pl.names
    subjects = tuple("S1" for _ in pl.motions)
    n_markers = len(reference)
    report["data"] = {"n_markers": n_markers, "planted_sites": [0, 3, 6], "n_frames": data.n_frames,
                      "noise_m": 0.001, "joint_range_deg": [-3.0, 17.0], "make_s": time.perf_counter() - t0,
                      "truth_rms_mm": float(np.sqrt(((pl.clean - pl.xy) ** 2).sum(-1).mean()) * 1e3)}

    # 2. Warm-up.
    report["warmup"] = warm_up(data, reference, names, subjects, lo, hi)
    print(f"warm-up: tiny fit {report['warmup']['tiny_fit_s']:.2f} s "
          f"({'cache load' if report['warmup']['kernels_from_cache'] else 'compiled'}), "
          f"tiny search {report['warmup']['tiny_search_s']:.2f} s", flush=True)

    # 3. Ours.
    ours_fast, res_fast = run_ours(data, reference, names, subjects, lo, hi, False, max(args.repeat, 1))
    print(f"ours verify_best=False: {ours_fast['wall_s']:.2f} s", flush=True)
    report["ours"] = {"verify_false": ours_fast}
    res_verify = None
    if not args.no_verify_run:
        ours_ver, res_verify = run_ours(data, reference, names, subjects, lo, hi, True, 1)
        print(f"ours verify_best=True:  {ours_ver['wall_s']:.2f} s", flush=True)
        report["ours"]["verify_true"] = ours_ver

    # Baseline set-up.
    sites_list = parse_structures(args.structures)
    chains = [Chain.paper(Structure.at_sites(s, n_markers), reference) for s in sites_list]
    labels = {ch.structure.sites: "+".join(map(str, ch.structure.sites)) for ch in chains}
    n_sub = min(args.subsample, data.n_frames)
    frames = np.unique(np.linspace(0, data.n_frames - 1, n_sub).round().astype(int))
    score_of = {s.structure.sites: s for s in res_fast.scores}
    score_ver = {s.structure.sites: s for s in res_verify.scores} if res_verify is not None else {}
    n_all = sum(comb(n_markers - 1, n) for n in range(1, n_markers))
    ours_full = ours_fast["wall_s"]
    report["baseline_frames"] = {"indices": frames.tolist(), "n": int(len(frames)),
                                 "structures": [list(s) for s in sites_list]}

    def comparisons(q_by_sites: dict, on_frames: np.ndarray) -> dict:
        out = {}
        for ch in chains:
            st = ch.structure.sites
            base = frame_costs(ch, q_by_sites[st], data.xy[on_frames])
            mine = frame_costs(score_of[st].fit.parts[0].chain, score_of[st].fit.parts[0].q[on_frames], data.xy[on_frames])
            entry = {"vs_verify_false": compare(mine, base, on_frames, labels[st], args.equal_rtol)}
            if st in score_ver:
                mine_v = frame_costs(score_ver[st].fit.parts[0].chain, score_ver[st].fit.parts[0].q[on_frames], data.xy[on_frames])
                entry["vs_verify_true"] = compare(mine_v, base, on_frames, labels[st], args.equal_rtol)
            q = q_by_sites[st]
            entry["bound_violation_rad"] = float(max(0.0, (lo - q).max(), (q - hi).max()))
            out[labels[st]] = entry
        return out

    # 4. Baseline A: scipy.
    sc = {}
    for mode, tol in (("default_tol", None), ("tight_tol", args.scipy_tight_tol)):
        t0 = time.perf_counter()
        runs = run_scipy(chains, data, frames, lo, hi, args.scipy_jac, tol)
        per = {ch.n_joints: runs[ch.structure.sites]["s"] / len(frames) for ch in chains}
        ext = extrapolate(per, n_markers, n_markers - 1, data.n_frames)
        sc[mode] = {
            "tol": tol, "jac": args.scipy_jac,
            "ms_per_frame_structure": {labels[st]: r["s"] / len(frames) * 1e3 for st, r in runs.items()},
            "nfev_mean": {labels[st]: r["nfev_mean"] for st, r in runs.items()},
            "status_counts": {labels[st]: r["status_counts"] for st, r in runs.items()},
            "extrapolated": ext, "ratio_to_ours": ext["full_search_s"] / ours_full,
            "optimum": comparisons({st: r["q"] for st, r in runs.items()}, frames),
            "wall_s": time.perf_counter() - t0,
        }
        print(f"scipy ({mode}): done in {sc[mode]['wall_s']:.1f} s", flush=True)
    report["scipy"] = sc

    # 5. Baseline B: OpenSim.
    if not args.no_opensim:
        osr = {}
        start = min(max(args.contiguous_start, 0), max(data.n_frames - len(frames), 0))
        blocks = {"subsample": frames,
                  "contiguous": np.arange(start, min(start + len(frames), data.n_frames))}
        runs = [(block, unit) for unit in ("m", "mm") for block in blocks]
        for block, unit in runs:
            fr = blocks[block]
            tag = f"{block}_{unit}"
            times = fr / pl.rate_hz
            r = run_opensim(reference, data.xy[fr], times, chains, lo, hi, args.opensim_accuracy, tag,
                            1.0 if unit == "m" else 1000.0)
            per_solver = {ch.n_joints: float(np.nansum(r["frame_s"][s]) / len(fr)) for s, ch in enumerate(chains)}
            per_loop = {ch.n_joints: float(r["loop_s"][s] / len(fr)) for s, ch in enumerate(chains)}
            ext = extrapolate(per_solver, n_markers, n_markers - 1, data.n_frames)
            ext_loop = extrapolate(per_loop, n_markers, n_markers - 1, data.n_frames)
            q_by = {ch.structure.sites: r["q"][s, :, :ch.n_joints] for s, ch in enumerate(chains)}
            own = {}
            for s, ch in enumerate(chains):
                mine = frame_costs(ch, q_by[ch.structure.sites], data.xy[fr])
                own[labels[ch.structure.sites]] = float(np.abs(mine - r["sq_err"][s]).max())
            osr[tag] = {
                "frames": [int(fr[0]), int(fr[-1]), int(len(fr))],
                "lengths_given_to_opensim_in": unit,
                "ms_per_frame_structure_solver": {labels[ch.structure.sites]: per_solver[ch.n_joints] * 1e3
                                                  for ch in chains},
                "ms_per_frame_structure_loop": {labels[ch.structure.sites]: per_loop[ch.n_joints] * 1e3
                                                for ch in chains},
                "first_frame_assemble_ms": {labels[ch.structure.sites]: float(r["frame_s"][s, 0] * 1e3)
                                            for s, ch in enumerate(chains)},
                "setup_s": {labels[ch.structure.sites]: float(r["setup_s"][s]) for s, ch in enumerate(chains)},
                "trc_write_s": r["trc_s"], "subprocess_wall_s": r["subprocess_wall_s"],
                "extrapolated_solver": ext, "extrapolated_loop": ext_loop,
                "ratio_to_ours": ext["full_search_s"] / ours_full,
                "max_abs_diff_own_vs_opensim_sq_err_m2": own,
                "optimum": comparisons(q_by, fr),
            }
            report["machine"]["opensim"] = r["version"]
            print(f"opensim ({tag}): done in {r['subprocess_wall_s']:.1f} s", flush=True)
        report["opensim"] = osr

    report["total_s"] = time.perf_counter() - started
    report["load_end"] = loadavg()
    args.json.parent.mkdir(parents=True, exist_ok=True)
    with open(args.json, "w") as fh:
        json.dump(report, fh, indent=1, default=float)
    print_table(report, n_all)
    print(f"\nwrote {args.json}  (total {report['total_s']:.0f} s)")
    return 0


def print_table(r: dict, n_all: int) -> None:
    m, d = r["machine"], r["data"]
    print(f"\nmachine: {m.get('cpu_model')} | {m['cpu_count']} cpu, numba {m['numba']} ({m['numba_threads']} threads),"
          f" numpy {m['numpy']}, scipy {m['scipy']}, opensim {m.get('opensim', '-')} | load {r['load_start']} -> "
          f"{r['load_end']}")
    print(f"data: {d['n_markers']} markers, planted sites {d['planted_sites']}, {d['n_frames']} frames, "
          f"{n_all} structures; truth RMS {d['truth_rms_mm']:.3f} mm")
    w = r["warmup"]
    print(f"warm-up: tiny fit {w['tiny_fit_s']:.2f} s ({'from cache' if w['kernels_from_cache'] else 'compiled'}),"
          f" tiny search {w['tiny_search_s']:.2f} s; import {r['import_s']:.2f} s;"
          f" warm tiny-fit latency {w['tiny_fit_latency_ms_median']:.2f} ms (median of 20)")
    print(f"\n{'method':<34}{'wall / extrapolated s':>22}{'us per frame-struct':>21}{'x ours':>9}"
          "   (ours: CPU s of the process in brackets)")
    for key, o in r["ours"].items():
        wall = f"{o['wall_s']:.2f} ({o['cpu_s']:.1f} cpu)"
        print(f"{'ours search ' + key:<34}{wall:>22}{o['us_per_frame_structure']:>21.2f}"
              f"{o['wall_s'] / r['ours']['verify_false']['wall_s']:>9.2f}   best3={o['best_3_joint_sites']}"
              f" ok={o['best_3_joint_is_planted']} restarts_improved={o['restart_improved_frames']}")
    for mode, s in r["scipy"].items():
        e = s["extrapolated"]
        print(f"{'scipy least_squares ' + mode:<34}{e['full_search_s']:>22.0f}"
              f"{e['mean_ms_per_frame_structure'] * 1e3:>21.1f}{s['ratio_to_ours']:>9.0f}")
    for tag, o in r.get("opensim", {}).items():
        e = o["extrapolated_solver"]
        print(f"{'opensim IK ' + tag:<34}{e['full_search_s']:>22.0f}"
              f"{e['mean_ms_per_frame_structure'] * 1e3:>21.1f}{o['ratio_to_ours']:>9.0f}")
    print("\nper structure, ms per frame (measured)   and optimum vs ours (verify_best=False):"
          " max|rel diff|, frac ours lower/equal/higher")
    rows = []
    for mode, s in r["scipy"].items():
        for lab, ms in s["ms_per_frame_structure"].items():
            c = s["optimum"][lab]["vs_verify_false"]
            rows.append((f"scipy {mode}", lab, ms, c))
    for tag, o in r.get("opensim", {}).items():
        for lab, ms in o["ms_per_frame_structure_solver"].items():
            c = o["optimum"][lab]["vs_verify_false"]
            rows.append((f"opensim {tag}", lab, ms, c))
    for name, lab, ms, c in rows:
        print(f"  {name:<22}{lab:<18}{ms:>8.3f} ms   {c['max_abs_rel_diff']:>9.2e}   "
              f"{c['frac_ours_lower']:.3f}/{c['frac_equal']:.3f}/{c['frac_ours_higher']:.3f}")
        for f in c["ours_higher_frames"][:3]:
            print(f"      ! baseline lower at frame {f['frame']}: ours {f['cost_ours_m2']:.9e} "
                  f"baseline {f['cost_base_m2']:.9e} m^2 (rel {f['rel']:.2e})")


if __name__ == "__main__":
    sys.exit(main())
