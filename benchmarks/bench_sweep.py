"""A 60-case constraint sweep of the bundled study.

    python benchmarks/bench_sweep.py            # paper mode, about 5 minutes
    python benchmarks/bench_sweep.py --design   # also a design-mode sweep (about 10 more)
    python benchmarks/bench_sweep.py --design-only

Cases: --max-joints 1..4 x --min-link 60:140:20 x --joint-range
"-3,17;-5,20;-10,30" = 60 cases (paper mode). Measured in one run:

* the sweep with shared work (cases that differ only in the joint count and,
  in paper mode, the minimum link share one search) on 1 and 2 local workers;
* the same sweep without sharing (one search per case) on 1 and 2 workers;
* the baseline: ``api.optimize`` once per case, one after another, as a user
  scripting the command would (every output written).

Every sweep starts from an empty folder. The tables of all four sweeps are
checked equal. Results go to ``benchmarks/out/sweep.json``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

from spinedesign import api
from spinedesign.errors import InfeasibleError
from spinedesign.sweep.run import Axis, SweepOptions, plan_cases, run_sweep

OUT = Path(__file__).resolve().parent / "out"


def _axes(design: bool) -> list[Axis]:
    if design:
        return [Axis("constraints.max_joints", (1, 2, 3)), Axis("constraints.min_link_mm", (100.0, 120.0))]
    return [Axis("constraints.max_joints", (1, 2, 3, 4)), Axis("constraints.min_link_mm", (60.0, 80.0, 100.0, 120.0, 140.0)),
            Axis("constraints.joint_range_deg", ([-3, 17], [-5, 20], [-10, 30]))]


def _sweep(cases, work: Path, name: str, **options) -> tuple[float, object]:
    folder = work / name
    t = time.perf_counter()
    outcome = run_sweep(cases, folder, SweepOptions(**options))
    return time.perf_counter() - t, outcome


def _baseline(cases, work: Path, mode: str) -> float:
    t = time.perf_counter()
    for c in cases:
        p = c.params
        spec = api.build_problem([], api.Overrides(
            mode=mode, max_joints=p["constraints.max_joints"], min_link_mm=p["constraints.min_link_mm"],
            joint_range=(",".join(f"{v:g}" for v in p["constraints.joint_range_deg"])
                         if "constraints.joint_range_deg" in p else None)))
        try:
            api.optimize(spec, work / f"optimize-{c.id}", allow_shortfall=True)
        except InfeasibleError:
            pass
    return time.perf_counter() - t


def measure(mode: str, work: Path) -> dict:
    work = work / mode
    work.mkdir()
    overrides = api.Overrides(mode=mode)
    cases = plan_cases(api.build_problem([], overrides), _axes(mode == "design"))
    api.optimize(api.build_problem([], api.Overrides(mode=mode, max_joints=1)), work / "warm")  # compile caches
    shared_1, o1 = _sweep(cases, work, "shared-1", workers=1)
    shared_2, o2 = _sweep(cases, work, "shared-2", workers=2)
    alone_1, o3 = _sweep(cases, work, "alone-1", workers=1, share=False)
    alone_2, o4 = _sweep(cases, work, "alone-2", workers=2, share=False)
    tables = [(work / n / "sweep.csv").read_bytes() for n in ("shared-1", "shared-2", "alone-1", "alone-2")]
    baseline = _baseline(cases, work, mode)
    return {
        "mode": mode, "cases": len(cases), "searches_shared": o1.units, "searches_alone": o3.units,
        "status": o1.table["status"].value_counts().to_dict(),
        "seconds": {"shared_1_worker": shared_1, "shared_2_workers": shared_2, "alone_1_worker": alone_1,
                    "alone_2_workers": alone_2, "optimize_per_case": baseline},
        "speedup_shared_vs_alone_1_worker": alone_1 / shared_1,
        "speedup_sweep_2_workers_vs_optimize_per_case": baseline / shared_2,
        "scaling_1_to_2_workers_shared": shared_1 / shared_2,
        "scaling_1_to_2_workers_alone": alone_1 / alone_2,
        "tables_identical": all(t == tables[0] for t in tables),
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--design", action="store_true", help="also a design-mode sweep")
    parser.add_argument("--design-only", action="store_true", help="only the design-mode sweep")
    args = parser.parse_args()
    OUT.mkdir(exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="bench-sweep-", dir=OUT))
    modes = ["design"] if args.design_only else ["paper"] + (["design"] if args.design else [])
    try:
        results = [measure(mode, work) for mode in modes]
    finally:
        shutil.rmtree(work, ignore_errors=True)
    (OUT / ("sweep_design.json" if args.design_only else "sweep.json")).write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
