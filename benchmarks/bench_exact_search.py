"""The exact design search at 9, 25 and 50 markers, side by side with a
previous revision's search on the same data in the same run.

    python benchmarks/bench_exact_search.py                 # 9, 25, 50 markers, 10,000 frames
    python benchmarks/bench_exact_search.py --quick         # 2,000 frames
    python benchmarks/bench_exact_search.py --ref a7841eb   # the revision to compare with

Each case plants a chain (1 mm noise, joints 40 mm inside the back, halfway
between markers), searches every structure of <= 4 joints and reports, per
joint count, how many structures were fitted, bounded out, screened out (the
old search only) and infeasible, the time, the peak memory, whether the
planted structure was found and whether the search is exact. The reference
revision runs from a git worktree in a subprocess (``--ref``; its 50-marker
case is skipped with ``--skip-ref-50``, as its screening enumerates every
structure in Python). Results go to ``benchmarks/out/exact_search.json``.
"""

from __future__ import annotations

import argparse
import os
import json
import subprocess
import sys
import tempfile
from pathlib import Path


REPO = Path(__file__).resolve().parent.parent
OUT = REPO / "benchmarks" / "out"

CASES = {9: ((0, 3, 6), 0.055), 25: ((2, 8, 14, 20), 0.019), 50: ((4, 17, 29, 41), 0.0095)}

# Runs in either revision (only the public search API, unchanged between them).
CASE_SCRIPT = r'''
import json, sys, time, resource, tracemalloc
from collections import Counter
import numpy as np
from spinedesign.synthetic.planted import planted_chain
from spinedesign.study.fitdata import FitData
from spinedesign.kinematics.chain import Structure
from spinedesign.modes.design.search import search_designs, DesignSearchOptions
m, frames, sites, spacing = int(sys.argv[1]), int(sys.argv[2]), tuple(json.loads(sys.argv[3])), float(sys.argv[4])
pl = planted_chain(m, sites, spacing_m=spacing, depth_m=0.04, along=0.5, noise_m=0.001, n_frames=frames, seed=0)
data = FitData(pl.xy, pl.trial_of_frame, pl.motions)
owner = np.zeros(data.n_frames, int)
warm = FitData(pl.xy[:300], pl.trial_of_frame[:300], pl.motions)
search_designs(warm, owner[:300], ("s",), pl.chain.shape, pl.names, DesignSearchOptions(max_joints=1))
tracemalloc.start()
t0 = time.perf_counter()
res = search_designs(data, owner, ("s",), pl.chain.shape, pl.names, DesignSearchOptions(max_joints=4))
seconds = time.perf_counter() - t0
peak = tracemalloc.get_traced_memory()[1]
per = {}
for n in range(1, 5):
    c = Counter(s.status for s in res.scores if s.n_joints == n)
    b = res.best[n]
    per[n] = {**dict(c), "best": b.label, "rms_mm": b.fit.rms_m * 1000}
truth = Structure.at_sites(sites, m)
status = Counter(s.status for s in res.scores)
print(json.dumps({"markers": m, "frames": frames, "structures": len(res.scores), "seconds": seconds,
                  "status": dict(status), "per_joint_count": per,
                  "exact": status.get("screened out", 0) == 0 and status.get("unsettled", 0) == 0,
                  "found_planted": res.best[len(sites)].structure == truth,
                  "planted_rms_mm": per[len(sites)]["rms_mm"],
                  "peak_traced_mb": peak / 2 ** 20,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
'''


def run_case(python_path: Path, m: int, frames: int) -> dict:
    sites, spacing = CASES[m]
    env = {**os.environ, "PYTHONPATH": str(python_path)}
    proc = subprocess.run([sys.executable, "-c", CASE_SCRIPT, str(m), str(frames), json.dumps(sites), str(spacing)],
                          capture_output=True, text=True, env=env, cwd=tempfile.gettempdir())
    if proc.returncode != 0:
        return {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "failed"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def worktree(rev: str) -> Path:
    path = Path(tempfile.gettempdir()) / f"spinedesign-ref-{rev}"
    if not path.exists():
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(path), rev], check=True,
                       capture_output=True)
    return path / "src"


def line(tag: str, r: dict) -> str:
    if "error" in r:
        return f"  {tag}: failed ({r['error']})"
    s = r["status"]
    return (f"  {tag}: {r['seconds']:7.1f} s, fitted {s.get('fitted', 0)}, bounded out {s.get('bounded out', 0)}, "
            f"screened out {s.get('screened out', 0)}, infeasible {s.get('infeasible', 0)}; exact {r['exact']}, "
            f"planted found {r['found_planted']} ({r['planted_rms_mm']:.4f} mm), peak RSS {r['peak_rss_mb']:.0f} MB")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="2,000 frames instead of 10,000")
    ap.add_argument("--ref", default="a7841eb", help="revision to compare with ('' for none)")
    ap.add_argument("--skip-ref-50", action="store_true", default=True)
    ap.add_argument("--markers", default="9,25,50")
    args = ap.parse_args()
    frames = 2000 if args.quick else 10000
    ref = worktree(args.ref) if args.ref else None
    out = {"frames": frames, "ref": args.ref, "cases": {}}
    for m in [int(k) for k in args.markers.split(",")]:
        print(f"{m} markers, {frames} frames:", flush=True)
        new = run_case(REPO / "src", m, frames)
        print(line("this revision", new), flush=True)
        case = {"this": new}
        if ref is not None and not (m == 50 and args.skip_ref_50):
            old = run_case(ref, m, frames)
            print(line(f"{args.ref}      ", old), flush=True)
            case["ref"] = old
            if "seconds" in old and "seconds" in new:
                case["ratio"] = old["seconds"] / new["seconds"]
        out["cases"][str(m)] = case
    OUT.mkdir(exist_ok=True)
    (OUT / "exact_search.json").write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {OUT / 'exact_search.json'}")


if __name__ == "__main__":
    main()
