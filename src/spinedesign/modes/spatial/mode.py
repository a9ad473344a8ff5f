"""3D spines behind the :class:`~spinedesign.modes.base.Mode` interface.

A design-mode study whose ``search.axes`` offer lateral bend or twist: the
chain is fitted in 3D body coordinates (forward, up, lateral) to the whole
trajectory of every subject at once, and the search settles the sites and
each joint's axes (:mod:`spinedesign.modes.spatial.search`).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from spinedesign.dimension.spine import Joint, SpineDesign, links_of
from spinedesign.errors import InfeasibleError, ProblemError
from spinedesign.kinematics.chain import Structure
from spinedesign.kinematics.spatial import forward
from spinedesign.modes.base import ErrorPlot, PointSet, Progress, parse_joints, trial_angles
from spinedesign.modes.spatial.fit import SpatialData, min_link_gaps
from spinedesign.modes.spatial.search import (SpatialScore, SpatialSearchOptions, SpatialSearchResult, feasible,
                                              search_spatial)
from spinedesign.modes.spatial.statement import SpatialBands, SpatialOptions
from spinedesign.study.problem import ProblemSpec
from spinedesign.study.study import Study

#: How a candidate can be settled, in the order the summaries list them.
SETTLEMENTS = ("fitted", "above threshold", "bounded out", "unsettled", "infeasible")


def spatial_options(study: Study) -> SpatialSearchOptions:
    """The 3D search settings of a study, SI units."""
    s = study.spec.search
    return SpatialSearchOptions(SpatialOptions(study.constraints), max_joints=study.constraints.max_joints,
                                axes=tuple(s.axes), tolerance=s.tolerance_pct / 100.0,
                                restarts=4 if s.verify else 2, time_limit_s=s.time_limit_s)


def spatial_data(study: Study) -> tuple[SpatialData, np.ndarray]:
    """Every subject's frames in body coordinates, subject by subject, and the
    robot's rest posture (the mean of the subjects'), (P, 3), m."""
    xyz, trial, names = study.pooled3d()
    return SpatialData(xyz, trial, names), np.mean(list(study.references3d.values()), axis=0)


class SpatialMode:
    name = "design"
    sheet_note = ""
    post_fit_keys: tuple[str, ...] = ()
    error_plot_file = "error_vs_axes.png"

    def check(self, spec: ProblemSpec) -> None:
        """3D spines take design mode's sum objective without couplings between frames."""
        if spec.search.mode != "design":
            raise ProblemError("search.axes: lateral bend and twist are fitted in design mode; paper mode is "
                               "the planar method of the paper", settings=("search.axes", "search.mode"))
        coupled = [k for k, on in (("search.smooth", spec.search.smooth > 0),
                                   ("constraints.max_speed_deg_s", spec.constraints.max_speed_deg_s is not None),
                                   ("search.objective", spec.search.objective != "sum"),
                                   ("search.per_subject", spec.search.per_subject)) if on]
        if coupled:
            raise ProblemError(f"{coupled[0]}: not offered for 3D spines (search.axes); the 3D fit is the sum "
                               "of squares over frames fitted frame by frame", settings=(coupled[0], "search.axes"))

    def most_joints(self, study: Study) -> int:
        _, rest = spatial_data(study)
        opts = spatial_options(study).fit
        m = len(study.marker_names)
        from itertools import combinations
        for k in range(min(study.constraints.max_joints, m - 1), 0, -1):
            if any(feasible(Structure(m, s), rest, opts) for s in combinations(range(1, m), k)):
                return k
        return 0

    def search(self, study: Study, progress: Progress | None = None) -> SpatialSearchResult:
        self.check(study.spec)
        data, rest = spatial_data(study)
        options = spatial_options(study)
        m = len(study.marker_names)
        if options.max_joints > m - 1:
            raise InfeasibleError(f"constraints.max_joints {options.max_joints}: {m} markers give only {m - 1} "
                                  "joint places", settings=("constraints.max_joints",))
        s = study.spec.search
        fixed = (parse_joints(s.joints, study.marker_names),) if s.joints else None
        return search_spatial(data, rest, study.marker_names, study.attached.owners, options, study.subjects,
                              structures=fixed, progress=progress)

    def restrict(self, result: SpatialSearchResult, study: Study, shared: dict) -> SpatialSearchResult:
        raise ProblemError("sweep: sweeps over 3D spines (search.axes) are not offered; run optimize per case",
                           settings=("search.axes",))

    def dimension(self, study: Study, result: SpatialSearchResult) -> SpineDesign:
        """Joint centres relative to the base marker (forward, up, lateral),
        links centre to centre, every axis' fitted range against its allowed
        one; the bands and the minimum link are checked on the fitted centres."""
        score = result.chosen
        fit, names, rest = score.fit, study.marker_names, result.rest
        chain, st = fit.chain, score.structure
        c = study.constraints
        joints = []
        for a, g in enumerate(st.structure.starts):
            cols = np.flatnonzero(st.angle_joint == a)
            need = tuple((float(fit.q[:, k].min()), float(fit.q[:, k].max())) for k in cols)
            allowed = tuple(c.axis_range(ax) for ax in st.axes[a])
            joints.append(Joint(names[g - 1], g - 1, chain.centres[a] - rest[0], need[0], allowed[0],
                                st.axes[a], need, allowed))
        links = links_of(names, st.structure.starts, tuple(f"J{a + 1}" for a in range(st.n_joints)),
                         chain.centres, rest[0], chain.shape[len(names) - 1])
        return SpineDesign(score.label, tuple(joints), links, fit.rms_m, fit.mse_m2, fit.max_m, c.min_link_m, score,
                           tuple(_band_violations(score, rest, spatial_options(study).fit)))

    def structures_table(self, result: SpatialSearchResult) -> pd.DataFrame:
        """structures.csv: every candidate (sites and axes), how it was settled, its fit."""
        rows = []
        origin = result.rest[0]
        for s in result.scores:
            f = s.fit
            best = result.best_axes.get(s.n_axes)
            rows.append({
                "n_joints": s.n_joints, "n_axes": s.n_axes, "joints": "+".join(result.names[k] for k in s.structure.structure.sites),
                "axes": s.structure.axes_label(), "label": s.label, "status": s.status,
                "rms_mm": f.rms_m * 1000 if f is not None else np.nan,
                "rms_dof_mm": f.rms_dof_m * 1000 if f is not None else np.nan,
                "max_mm": f.max_m * 1000 if f is not None else np.nan,
                "mse_m2": f.mse_m2 if f is not None else np.nan,
                "bound_rms_mm": np.sqrt(s.bound_m2 / result.n_samples) * 1000 if np.isfinite(s.bound_m2) else np.nan,
                "converged": f.converged if f is not None else np.nan,
                "iterations": f.iterations if f is not None else np.nan,
                "best_for_axes": best is not None and best.label == s.label and f is not None,
                "chosen": s.label == result.chosen.label,
                "warm_start_from": s.parent,
                "centres_mm": json.dumps(np.round((f.chain.centres - origin) * 1000, 2).tolist()) if f is not None else "",
            })
        return pd.DataFrame(rows)

    def record(self, study: Study, result: SpatialSearchResult, design: SpineDesign) -> dict:
        score = result.chosen
        fit, st = score.fit, score.structure
        names = study.marker_names
        deg = np.rad2deg
        return {
            "dimensions": 3,
            "axes": [list(a) for a in st.axes],
            "angle_names": [f"J{j + 1}_{a}" for j, a in zip(st.angle_joint, st.angle_axis)],
            "attached": [{"name": n, "owner": names[o]} for n, o in zip(study.attached.names, study.attached.owners)],
            "rms_dof_mm": round(fit.rms_dof_m * 1000, 4),
            "centre_se_mm": np.round(fit.centre_se_m * 1000, 3).tolist(),
            "angle_se_deg": [{a: round(float(deg(fit.angle_se_rad[k])), 4) for k, a in
                              zip(np.flatnonzero(st.angle_joint == j), st.axes[j])} for j in range(st.n_joints)],
            "solver": {"method": "variable projection (SQP Gauss-Newton in the centres, compiled per-frame "
                                 "box-constrained Levenberg-Marquardt in the angles)",
                       "converged": fit.converged, "iterations": fit.iterations,
                       "search_seconds": round(result.elapsed_s, 3)},
            "restarts_sse_m2": list(score.restarts),
            "best": {str(n): {"joints": s.label, "rms_mm": round(s.fit.rms_m * 1000, 4),
                              "rms_dof_mm": round(s.fit.rms_dof_m * 1000, 4)}
                     for n, s in sorted(result.best.items())},
            "best_per_axis_count": {str(k): {"structure": s.label, "rms_mm": round(s.fit.rms_m * 1000, 4),
                                             "rms_dof_mm": round(s.fit.rms_dof_m * 1000, 4),
                                             "exact": result.exact_axes(k)}
                                    for k, s in sorted(result.best_axes.items())},
            "search": {**{k.replace(" ", "_"): v for k, v in self.settled(result).items()},
                       "complete": result.complete,
                       "bound": "per link: a free rigid body (3D Procrustes, Horn/Kabsch) of its rest shape; the base "
                                "exact; it holds for every geometry and axis set",
                       "threshold_rms_dof_mm": round(float(np.sqrt(result.threshold_m2)) * 1000, 4),
                       "time_limit_s": result.options.time_limit_s},
            "choice": {"rule": "the joints by the paper's rule with every offered axis free, then the fewest "
                               "actuated axes for those sites within tolerance of the best with every axis free "
                               "(errors compared as rms_dof_mm)",
                       "tolerance_pct": result.options.tolerance * 100, "offered_axes": list(result.options.axes)},
            "optimality": self.optimality(result),
            "trial_rms_mm": _trial_rms(fit, spatial_data(study)[0]),
        }

    def reference_record(self, study: Study, result: SpatialSearchResult) -> dict:
        return {"rest_mm": np.round(result.rest * 1000, 3).tolist()}

    def robot_motion(self, study: Study, result: SpatialSearchResult, design: SpineDesign):
        fit = design.score.fit
        data, _ = spatial_data(study)
        by_name = trial_angles(fit.q, data.trial_of_frame, data.trial_names)
        return fit.chain, result.rest[0], [by_name[t.name] for t in study.trials]

    def settled(self, result: SpatialSearchResult) -> dict[str, int]:
        return {k: sum(s.status == k for s in result.scores) for k in SETTLEMENTS}

    def optimality(self, result: SpatialSearchResult) -> dict:
        verdict = "exact" if result.complete else "not exact (time limit)"
        why = ("sites per joint count by branch and bound with proven bounds (free rigid links), every axis free; "
               "for the chosen sites every axis set within tolerance explored top down; each fit's geometry is a "
               f"local optimum, checked by {len(result.chosen.restarts)} restart(s) of the chosen fit")
        return {"claim": f"angles not certified (the certificate is planar); search {verdict}",
                "angles": None, "search": f"{verdict}: {why}"}

    def error_plot(self, result: SpatialSearchResult) -> ErrorPlot:
        rng = np.random.default_rng(0)
        fitted = [s for s in result.scores if s.fit is not None]
        x = np.array([s.n_axes for s in fitted]) + rng.uniform(-0.12, 0.12, len(fitted))
        points = [PointSet("structures", "fitted candidates", x, np.array([s.fit.rms_dof_m * 1000 for s in fitted]))]
        ks = tuple(sorted(result.best_axes))
        c = result.chosen
        return ErrorPlot("3D design: error vs number of actuated axes (cf. paper Fig. 8a)", tuple(points),
                         "best per axis count", ks, tuple(result.best_axes[k].fit.rms_dof_m * 1000 for k in ks), {},
                         c.label, c.n_axes, c.fit.rms_dof_m * 1000, x_label="number of actuated axes",
                         y_label="RMS error, corrected for the fitted angles (mm)")

    def posture_fit(self, result: SpatialSearchResult, n_joints: int, group: int):
        return result.best[n_joints].fit

    def replay(self, study: Study, structure: Structure, centres_m: np.ndarray | None) -> dict[str, np.ndarray]:
        raise ProblemError("the impression study's replay is planar; 3D spines (search.axes) are not replayed",
                           settings=("search.axes",))


def _band_violations(score: SpatialScore, rest: np.ndarray, options: SpatialOptions, tol_m: float = 1e-7) -> list[str]:
    """The band and minimum-link constraints the fitted centres break, as text."""
    bands = SpatialBands.of(score.structure.structure, rest, options.max_depth_m)
    theta = score.fit.band_coords
    out = []
    if np.any(theta < bands.lower - tol_m) or np.any(theta > bands.upper + tol_m):
        out.append(f"structure {score.label}: a centre leaves its band")
    if np.abs(bands.centres(theta) - score.fit.chain.centres).max() > tol_m:
        out.append(f"structure {score.label}: centres are not on their bands")
    gaps = min_link_gaps(bands, theta, options.min_link_m)
    if gaps.size and gaps.min() < -tol_m:
        out.append(f"structure {score.label}: two joints are {gaps.min() * 1000 + options.min_link_m * 1000:.2f} mm "
                   f"apart, under the minimum {options.min_link_m * 1000:g} mm")
    return out


def _trial_rms(fit, data: SpatialData) -> dict[str, float]:
    p = forward(fit.chain, fit.q)
    d2 = np.nansum((p - data.xyz) ** 2, axis=-1)
    obs = data.observed
    return {name: round(float(np.sqrt(d2[data.trial_of_frame == k].sum() / max(obs[data.trial_of_frame == k].sum(), 1)))
                        * 1000, 4) for k, name in enumerate(data.trial_names)}

