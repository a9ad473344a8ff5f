"""The global-optimality certificate of per-frame fits: cost next to the fit.

    python benchmarks/bench_certificate.py            # about 2 minutes
    python benchmarks/bench_certificate.py --quick    # 1 structure only

Measured side by side in the same run, best of 3 after warm-up:

* one structure: the planted 4-joint chain (9 markers, 12,000 frames,
  1 mm noise), ``fit_chains`` vs the dual check of its solution
  (``certify(..., sdp=False)``) and ``certify`` with the SDP fallback;
* paper mode: all 255 structures of 9 markers on the same frames, one
  ``fit_chains`` per joint count vs one ``certify_many`` (dual check) per
  joint count;
* the SDP fallback on the frames the dual check leaves open in paper mode:
  time per frame and how many it certifies (on the structure with the most
  open frames, at most 200 of them), and what ``repair`` makes of them.

Results go to ``benchmarks/out/certificate.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from spinedesign.kinematics import certificate as cert
from spinedesign.kinematics.angles import fit_chains
from spinedesign.kinematics.certificate import certify, certify_many, repair
from spinedesign.kinematics.chain import Chain, all_structures
from spinedesign.study.fitdata import FitData
from spinedesign.synthetic.planted import planted_chain

from _timing import best_of  # noqa: E402 - benchmarks/ is on sys.path when a script runs

OUT = Path(__file__).resolve().parent / "out"
RANGE_DEG = (-3.0, 17.0)  # the planted range and the study's default joint range


def bounds(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.full(n, np.deg2rad(RANGE_DEG[0])), np.full(n, np.deg2rad(RANGE_DEG[1]))


def bench_one(pl, data: FitData) -> dict:
    chain = pl.chain
    lo, hi = bounds(chain.n_joints)
    warm = data.subset(np.arange(500))
    certify(chain, warm, fit_chains([chain], warm, lo, hi)[0].q, lo, hi)  # numba and cvxpy warm-up
    t_fit, fit = best_of(lambda: fit_chains([chain], data, lo, hi)[0], 3)
    t_dual, c = best_of(lambda: certify(chain, data, fit.q, lo, hi, sdp=False), 3)
    t_full, full = best_of(lambda: certify(chain, data, fit.q, lo, hi), 3)
    out = {"frames": data.n_frames, "joints": chain.n_joints, "structure": chain.structure.starts,
           "fit_seconds": t_fit, "dual_check_seconds": t_dual, "certify_seconds": t_full,
           "dual_over_fit": t_dual / t_fit, "certify_over_fit": t_full / t_fit,
           "certified": c.n_certified, "certified_with_sdp": full.n_certified, "sdp_frames": full.sdp_frames,
           "max_gap_mm": c.max_gap_mm, "rms_gap_mm": c.rms_gap_mm, "rms_mm": fit.rms_m * 1000,
           "largest_gap_m2": float(np.max(c.gap_m2))}
    print(f"one structure, {data.n_frames} frames x {chain.n_joints} joints: fit {t_fit * 1000:.1f} ms, "
          f"dual check {t_dual * 1000:.1f} ms ({t_dual / t_fit:.1%} of the fit), "
          f"certify {t_full * 1000:.1f} ms ({t_full / t_fit:.1%})")
    print(f"  certified {c.n_certified}/{data.n_frames} by the dual check, SDP frames {full.sdp_frames}; "
          f"largest per-frame RMS gap {c.max_gap_mm:.2e} mm, fit-level {c.rms_gap_mm:.2e} mm "
          f"(RMS {fit.rms_m * 1000:.4f} mm)")
    return out


def bench_paper(pl, data: FitData) -> tuple[dict, dict]:
    ref = pl.chain.shape
    groups = [[Chain.paper(s, ref) for s in all_structures(9, n)] for n in range(1, 9)]
    warm = data.subset(np.arange(200))
    for chains in groups:  # warm every joint count's compiled kernels
        lo, hi = bounds(chains[0].n_joints)
        certify_many(chains[:1], warm, [f.q for f in fit_chains(chains[:1], warm, lo, hi)], lo, hi, sdp=False)

    def fit_all():
        return [fit_chains(chains, data, *bounds(chains[0].n_joints)) for chains in groups]

    t_fit, fits = best_of(fit_all, 3)

    def cert_all():
        return [certify_many(chains, data, [f.q for f in fs], *bounds(chains[0].n_joints), sdp=False)
                for chains, fs in zip(groups, fits)]

    t_cert, certs = best_of(cert_all, 3)
    flat = [(ch, f, c) for chains, fs, cs in zip(groups, fits, certs) for ch, f, c in zip(chains, fs, cs)]
    n_open = [int((~c.certified).sum()) for _, _, c in flat]
    n_inconclusive = sum(int((~np.isfinite(c.lower_m2)).sum()) for _, _, c in flat)
    total = len(flat) * data.n_frames
    out = {"structures": len(flat), "frames": data.n_frames, "problems": total, "fit_seconds": t_fit,
           "dual_check_seconds": t_cert, "dual_over_fit": t_cert / t_fit,
           "frames_not_certified": int(sum(n_open)), "frames_inconclusive": n_inconclusive,
           "structures_all_certified": sum(k == 0 for k in n_open),
           "per_joint_count": {str(chains[0].n_joints): {
               "structures": len(chains),
               "frames_not_certified": int(sum((~c.certified).sum() for c in cs))}
               for chains, cs in zip(groups, certs)}}
    print(f"paper mode, {len(flat)} structures x {data.n_frames} frames: fit {t_fit:.2f} s, "
          f"dual check {t_cert:.2f} s ({t_cert / t_fit:.1%} of the fits)")
    print(f"  not certified by the dual check: {sum(n_open)} of {total} problems "
          f"({sum(n_open) / total:.2%}; {n_inconclusive} inconclusive), "
          f"{out['structures_all_certified']} structures certified on every frame")
    # The SDP fallback and repair on the structure with the most open frames.
    ch, f, c = flat[int(np.argmax(n_open))]
    lo, hi = bounds(ch.n_joints)
    t_sdp, full = best_of(lambda: certify(ch, data, f.q, lo, hi, max_sdp_frames=200), 1)
    t_dual1, _ = best_of(lambda: certify(ch, data, f.q, lo, hi, sdp=False), 1)
    n_sdp = full.sdp_frames
    per_frame = (t_sdp - t_dual1) / max(n_sdp, 1)
    t_rep, (q_new, rep) = best_of(lambda: repair(ch, data, f.q, lo, hi, full), 1)
    sdp = {"structure": ch.structure.starts, "frames_open": int((~c.certified).sum()), "sdp_frames": n_sdp,
           "sdp_seconds": t_sdp - t_dual1, "seconds_per_sdp_frame": per_frame,
           "certified_after_sdp": int(full.n_certified - c.n_certified),
           "sdp_solutions_rank_one": 0 if full.sdp_q is None else int(np.isfinite(full.sdp_q).all(axis=1).sum()),
           "repair_seconds": t_rep, "certified_after_repair": rep.n_certified,
           "frames_improved_by_repair": int((rep.cost_m2 < full.cost_m2 - 1e-15).sum()),
           "sse_gain_m2": float(full.cost_m2.sum() - rep.cost_m2.sum()),
           "rms_gap_mm_after_sdp": full.rms_gap_mm, "max_gap_mm_after_sdp": full.max_gap_mm}
    print(f"  SDP on {ch.structure.starts} ({sdp['frames_open']} frames open): {n_sdp} frames in "
          f"{t_sdp - t_dual1:.2f} s ({per_frame * 1000:.1f} ms per frame), certified {sdp['certified_after_sdp']} "
          f"more, {sdp['sdp_solutions_rank_one']} rank one; repair ({t_rep:.2f} s): "
          f"{sdp['frames_improved_by_repair']} frames improved, {rep.n_certified}/{data.n_frames} certified")
    return out, sdp


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="only the one-structure case")
    args = ap.parse_args()
    OUT.mkdir(exist_ok=True)
    pl = planted_chain(9, (0, 2, 4, 6), spacing_m=0.055, depth_m=0.04, along=0.5, noise_m=0.001,
                       n_frames=12000, seed=0)
    data = FitData(pl.xy, pl.trial_of_frame, pl.motions)
    res = {"tolerances": {"rtol": cert.RTOL, "atol_m2": cert.ATOL_M2, "eps_rel": cert.EPS_REL,
                          "active_tol_rad": cert.ACTIVE_TOL_RAD, "rank_one_ratio": cert.RANK_ONE_RATIO},
           "joint_range_deg": RANGE_DEG, "one_structure": bench_one(pl, data)}
    if not args.quick:
        res["paper_mode"], res["sdp_fallback"] = bench_paper(pl, data)
    (OUT / "certificate.json").write_text(json.dumps(res, indent=2, default=str) + "\n")
    print(f"wrote {OUT / 'certificate.json'}")


if __name__ == "__main__":
    main()
