"""Design mode behind the :class:`~spinedesign.modes.base.Mode` interface.

The chain's geometry (joint centres in bands inside the body, the marker
shape) is fitted to the whole trajectory of every subject at once, with the
robot's constraints; the search over structures is exact by branch and bound
(see :mod:`spinedesign.modes.design.search`) unless a time limit stops it.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pandas as pd

from spinedesign.dimension.spine import Joint, SpineDesign, links_of
from spinedesign.errors import InfeasibleError, ProblemError
from spinedesign.kinematics.chain import Chain, Structure, forward
from spinedesign.modes.base import (ErrorPlot, PointSet, Progress, certificate_columns, optimality_claim, parse_joints,
                                    subject_rms_columns, trial_angles)
from spinedesign.modes.design.fit import DesignOptions, design_violations_of_centres, fit_design, joint_speeds
from spinedesign.modes.design.search import (DesignSearchOptions, DesignSearchResult, check_joint_count, restrict,
                                             search_designs)
from spinedesign.study.problem import ProblemSpec
from spinedesign.study.study import Study

#: How a structure can be settled, in the order the summaries list them.
SETTLEMENTS = ("fitted", "bounded out", "unsettled", "infeasible")


def design_options(study: Study) -> DesignSearchOptions:
    """The design-mode search settings of a study, SI units."""
    c, s = study.constraints, study.spec.search
    fit = DesignOptions(c, smooth_weight=s.smooth, shape_weight=s.shape_weight, objective=s.objective)
    if s.objective == "worst_trial" and fit.backend == "ipopt":
        raise ProblemError("search.objective worst-trial cannot be combined with search.smooth or "
                           "constraints.max_speed_deg_s",
                           settings=("search.objective", "search.smooth", "constraints.max_speed_deg_s"))
    return DesignSearchOptions(max_joints=c.max_joints, design=fit, tolerance=s.tolerance_pct / 100.0,
                               verify=s.verify, time_limit_s=s.time_limit_s)


def speed_rate(study: Study) -> float | None:
    """The sampling rate a joint-speed limit needs, or None without a limit
    (Study.rate_hz refuses trials of different rates, so only ask it then)."""
    return study.rate_hz if study.constraints.max_speed_rad_s is not None else None


def _verification(v) -> dict | None:
    if v is None:
        return None
    return {"starts": v.n_starts, "reported_sse_m2": v.reported_sse_m2, "best_restart_sse_m2": v.best_start_sse_m2,
            "gap_pct": round(100 * v.gap, 6), "restart_sse_m2": list(v.start_sse_m2)}


class DesignMode:
    name = "design"
    sheet_note = ""
    post_fit_keys = ("constraints.max_joints", "search.tolerance_pct")

    def check(self, spec: ProblemSpec) -> None:
        """Design mode takes every search setting (a worst-trial objective
        with coupled frames is refused when its options are built)."""

    def most_joints(self, study: Study) -> int:
        options = design_options(study)
        for k in range(options.max_joints, 0, -1):
            try:
                check_joint_count(study.reference, study.marker_names, replace(options, max_joints=k))
                return k
            except InfeasibleError:
                continue
        return 0

    def search(self, study: Study, progress: Progress | None = None) -> DesignSearchResult:
        options = design_options(study)
        data, owner = study.pooled()
        rate = speed_rate(study)
        s = study.spec.search
        fixed = parse_joints(s.joints, study.marker_names) if s.joints else None
        result = search_designs(data, owner, study.subjects, study.reference, study.marker_names, options, progress,
                                structures=(fixed,) if fixed else None, rate_hz=rate)
        if s.per_subject and len(study.subjects) > 1:
            fits = {g.name: fit_design(result.chosen.structure, g.data, g.reference, options.design, rate_hz=rate)
                    for g in study.groups()}
            result = replace(result, per_subject=fits)
        return result

    def restrict(self, result: DesignSearchResult, study: Study, shared: dict) -> DesignSearchResult:
        if study.constraints.max_joints > result.options.max_joints:
            check_joint_count(study.reference, study.marker_names, design_options(study))
        return restrict(result, study.constraints.max_joints, study.spec.search.tolerance_pct / 100)

    def dimension(self, study: Study, result: DesignSearchResult) -> SpineDesign:
        """Joint centres are the fitted ones in the rest posture, relative to
        the base marker; links run centre to centre (the base from the base
        marker, the top link to the top marker's fitted place). The band,
        min-link and speed constraints are checked against the fitted values."""
        score, names, rest = result.chosen, study.marker_names, study.reference
        options = design_options(study).design
        fit = score.fit
        chain = fit.chain
        structure = chain.structure
        q = fit.q
        allowed = (options.joint_lo_rad, options.joint_hi_rad)
        joints = tuple(Joint(names[g - 1], g - 1, chain.centres[a] - rest[0],
                             (float(np.min(q[:, a])), float(np.max(q[:, a]))), allowed)
                       for a, g in enumerate(structure.starts))
        links = links_of(names, structure.starts, tuple(f"J{a + 1}" for a in range(structure.n_joints)),
                         chain.centres, rest[0], chain.shape[-1])
        checks = list(design_violations_of_centres(structure, rest, options, chain.centres))
        rate = speed_rate(study)
        if options.max_speed_rad_s is not None and rate is not None:
            speed = joint_speeds(q, study.pooled()[0].trial_of_frame, rate)
            if speed.size and speed.max() > options.max_speed_rad_s * (1 + 1e-6) + 1e-9:
                checks.append(f"joint speed {np.rad2deg(speed.max()):.2f} deg/s exceeds "
                              f"{np.rad2deg(options.max_speed_rad_s):g} deg/s")
        return SpineDesign(score.label, joints, links, fit.rms_m, fit.mse_m2, fit.max_m, options.min_link_m, score,
                           tuple(checks))

    def structures_table(self, result: DesignSearchResult) -> pd.DataFrame:
        """Every structure, how it was settled, its lower bound and, if fitted, its fit."""
        rows = []
        for s in result.scores:
            f = s.fit
            best = result.best.get(s.n_joints)
            is_best = best is not None and best.structure == s.structure
            rows.append({
                "n_joints": s.n_joints,
                "joints": s.label,
                "status": s.status,
                "rms_mm": f.rms_m * 1000 if f is not None else np.nan,
                "max_mm": f.max_m * 1000 if f is not None else np.nan,
                "mse_m2": f.mse_m2 if f is not None else np.nan,
                "bound_rms_mm": np.sqrt(s.bound_m2 / result.n_samples) * 1000,
                "converged": f.converged if f is not None else np.nan,
                "iterations": f.iterations if f is not None else np.nan,
                "best_for_n": is_best,
                "tied_with": ";".join(best.tied_with) if is_best else "",
                "centres_mm": (json.dumps(np.round(f.chain.centres * 1000 - result.rest[0] * 1000, 2).tolist())
                               if f is not None else ""),
                **certificate_columns(s.certificate),
                **subject_rms_columns(s.subject_mse_m2),
            })
        return pd.DataFrame(rows)

    def record(self, study: Study, result: DesignSearchResult, design: SpineDesign) -> dict:
        fit = design.score.fit
        origin = result.rest[0]
        best = {str(n): {"joints": s.label, "rms_mm": round(s.fit.rms_m * 1000, 4), "mse_m2": s.fit.mse_m2,
                         "max_mm": round(s.fit.max_m * 1000, 3), "tied_with": list(s.tied_with),
                         "centres_mm": np.round((s.fit.chain.centres - origin) * 1000, 2).tolist(),
                         "verification": _verification(s.verification)}
                for n, s in sorted(result.best.items())}
        counts = {k: sum(s.status == k for s in result.scores) for k in SETTLEMENTS}
        opts = result.options.design
        return {
            "active_constraints": list(fit.active_constraints),
            "centre_sd_mm": np.round(fit.centre_sd_m * 1000, 3).tolist(),
            "weakly_determined_joints": [design.joints[a].name for a, sd in enumerate(fit.centre_sd_m) if sd > 0.005],
            "shape_mm": np.round((fit.chain.shape - origin) * 1000, 2).tolist(),
            "solver": {"method": fit.solver, "status": fit.status, "converged": fit.converged,
                       "iterations": fit.iterations, "objective": fit.objective,
                       "fit_seconds": round(fit.elapsed_s, 3), "search_seconds": round(result.elapsed_s, 3)},
            "constraints": {"min_link_mm": opts.min_link_m * 1000, "max_depth_mm": opts.max_depth_m * 1000,
                            "joint_range_deg": [float(np.rad2deg(opts.joint_lo_rad)),
                                                float(np.rad2deg(opts.joint_hi_rad))],
                            "max_speed_deg_s": (None if opts.max_speed_rad_s is None
                                                else float(np.rad2deg(opts.max_speed_rad_s))),
                            "objective": opts.objective, "smooth": opts.smooth_weight,
                            "shape_weight": opts.shape_weight},
            "best": best,
            "search": {**{k.replace(" ", "_"): v for k, v in counts.items()},
                       "exact": result.exact,
                       "bound": "per link: free rigid body with a true rotation (tight tier) or a scaled one "
                                "(cheap tier); the first link about a fixed point; the base exact",
                       "gap_per_joint_count": {str(n): {k: round(v, 6) for k, v in g.items()}
                                               for n, g in sorted(result.gaps().items())},
                       "time_limit_s": result.options.time_limit_s,
                       "tie_tolerance": result.options.tie_tolerance,
                       "tie_rule": "largest link starts (the marker on a joint stays on the lower link)"},
            "choice": {"rule": "fewest joints whose best RMS is within tolerance of the best RMS at max_joints",
                       "tolerance_pct": result.options.tolerance * 100},
            "verification": _verification(design.score.verification),
            "optimality": self.optimality(result),
            "subject_correlation": result.subject_correlation(),
            "per_subject": {k: {"rms_mm": round(f.rms_m * 1000, 4),
                                "centres_mm": np.round((f.chain.centres - origin) * 1000, 2).tolist()}
                            for k, f in result.per_subject.items()},
            "trial_rms_mm": {name: round(float(v) * 1000, 4)
                             for name, v in zip(study.pooled()[0].trial_names, fit.trial_rms_m)},
        }

    def reference_record(self, study: Study, result: DesignSearchResult) -> dict:
        return {"rest_mm": np.round(result.rest * 1000, 3).tolist()}

    def robot_motion(self, study: Study, result: DesignSearchResult, design: SpineDesign):
        """The pooled fit's chain and its angles split into the study's trials."""
        fit = design.score.fit
        data, _ = study.pooled()
        by_name = trial_angles(fit.q, data.trial_of_frame, data.trial_names)
        return fit.chain, result.rest[0], [by_name[t.name] for t in study.trials]

    def settled(self, result: DesignSearchResult) -> dict[str, int]:
        return {k: sum(s.status == k for s in result.scores) for k in SETTLEMENTS}

    def optimality(self, result: DesignSearchResult) -> dict:
        c = result.chosen.certificate
        claim = optimality_claim(c, "the fitted geometry", "a speed limit or smoothness couples the frames")
        verdict = "exact" if result.exact else "not exact"
        if result.exact:
            why = ("every structure was fitted or bounded out by a proven lower bound on its error over all "
                   "geometries; each fit's geometry is a local optimum (checked by --verify's multi-starts, not proven)")
        else:
            worst = max(g["gap_mm"] for g in result.gaps().values())
            why = (f"the time limit left structures unsettled; the best of each joint count is within {worst:.3g} mm "
                   f"RMS of the proven bound")
        search = f"{verdict}: {why}"
        return {"claim": f"{claim}; search {verdict}", "angles": None if c is None else c.as_record(),
                "angles_cover": "the joint angles for the fitted geometry, frame by frame", "search": search}

    def error_plot(self, result: DesignSearchResult) -> ErrorPlot:
        rng = np.random.default_rng(0)
        fitted = [s for s in result.scores if s.fit is not None]
        x = np.array([s.n_joints for s in fitted]) + rng.uniform(-0.12, 0.12, len(fitted))
        points = [PointSet("structures", "fitted structures", x, np.array([s.fit.rms_m * 1000 for s in fitted]))]
        rest = [s for s in result.scores if s.fit is None and np.isfinite(s.bound_m2) and s.bound_m2 > 0]
        if rest:
            xr = np.array([s.n_joints for s in rest]) + rng.uniform(-0.12, 0.12, len(rest))
            points.append(PointSet("bounds", "lower bounds of the structures not fitted", xr,
                                   np.array([np.sqrt(s.bound_m2 / result.n_samples) * 1000 for s in rest])))
        ks = tuple(sorted(result.best))
        c = result.chosen
        return ErrorPlot("Design mode: error vs number of joints (cf. paper Fig. 8a)", tuple(points), "best", ks,
                         tuple(result.best[k].fit.rms_m * 1000 for k in ks), {}, c.label, c.n_joints,
                         c.fit.rms_m * 1000)

    error_plot_file = "error_vs_joints.png"

    def posture_fit(self, result: DesignSearchResult, n_joints: int, group: int):
        return result.best[n_joints].fit

    def replay(self, study: Study, structure: Structure, centres_m: np.ndarray | None) -> dict[str, np.ndarray]:
        options = design_options(study).design
        data, _ = study.pooled()
        rest = study.reference
        start = Chain(structure, np.asarray(centres_m) + rest[0], rest)
        fit = fit_design(structure, data, rest, options, starts=(start,), rate_hz=speed_rate(study))
        p = forward(fit.chain, fit.q)
        return {name: p[data.trial_of_frame == k] for k, name in enumerate(data.trial_names)}
