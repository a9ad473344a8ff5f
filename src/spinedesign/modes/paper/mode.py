"""Paper mode behind the :class:`~spinedesign.modes.base.Mode` interface.

Each subject is fitted with links copied from its own reference posture
(the paper's Sec. II.C); the robot's links copy the subjects' mean posture
and replay their angles.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from spinedesign.dimension.spine import Joint, SpineDesign, links_of
from spinedesign.errors import ProblemError
from spinedesign.kinematics.angles import fit_chains
from spinedesign.kinematics.chain import Chain, Structure, forward
from spinedesign.modes.base import (ErrorPlot, PointSet, Progress, certificate_columns, optimality_claim,
                                    subject_rms_columns, trial_angles)
from spinedesign.modes.paper.search import (SearchOptions, SearchResult, StructureScore, max_feasible_joints, rescore,
                                            search_structures)
from spinedesign.study.problem import ProblemSpec
from spinedesign.study.study import Study


def search_options(study: Study) -> SearchOptions:
    """The paper-mode search settings of a study, SI units."""
    return SearchOptions(study.constraints, tolerance=study.spec.search.tolerance_pct / 100.0)


def make_design(score: StructureScore, names: tuple[str, ...], reference: np.ndarray,
                allowed_rad: tuple[float, float], min_link_m: float) -> SpineDesign:
    """Dimension the chosen structure on the robot's reference posture
    ``reference`` (M, 2, base frame; the mean of the subjects'). Joint centres
    are relative to the base marker; the range each joint needs covers every
    subject's fit."""
    chain = Chain.paper(score.structure, reference)
    sites = chain.structure.sites
    q = np.concatenate([part.q for part in score.fit.parts])
    joints = tuple(Joint(names[k], k, chain.centres[a] - reference[0],
                         (float(np.nanmin(q[:, a])), float(np.nanmax(q[:, a]))), allowed_rad)
                   for a, k in enumerate(sites))
    links = links_of(names, chain.structure.starts, tuple(names[k] for k in sites), chain.centres,
                     reference[0], reference[-1])
    fit = score.fit
    return SpineDesign(score.label, joints, links, fit.rms_m, fit.mse_m2, fit.max_m, min_link_m, score)


class PaperMode:
    name = "paper"
    sheet_note = ("Paper mode: each subject was fitted with links copied from its own posture, and the error above "
                  "is that fit's; the robot's links copy the subjects' mean posture and replay their angles.")
    post_fit_keys = ("constraints.max_joints", "search.tolerance_pct", "constraints.min_link_mm")

    def check(self, spec: ProblemSpec) -> None:
        s = spec.search
        if s.joints or s.verify or s.per_subject or s.time_limit_s is not None:
            raise ProblemError("search.joints, search.verify, search.per_subject and search.time_limit_s need "
                               "search.mode design", settings=("search.joints", "search.verify", "search.per_subject",
                                                               "search.time_limit_s", "search.mode"))

    def most_joints(self, study: Study) -> int:
        return min(study.constraints.max_joints, len(study.marker_names) - 1,
                   max_feasible_joints(study.reference, study.constraints.min_link_m))

    def search(self, study: Study, progress: Progress | None = None) -> SearchResult:
        self.check(study.spec)
        return search_structures(study.groups(), study.marker_names, search_options(study), progress)

    def restrict(self, result: SearchResult, study: Study, shared: dict) -> SearchResult:
        return rescore(result, study.groups(), study.marker_names, search_options(study),
                       shared.setdefault("verified", {}))

    def dimension(self, study: Study, result: SearchResult) -> SpineDesign:
        c = result.options.constraints
        return make_design(result.chosen, study.marker_names, result.reference, (c.joint_lo_rad, c.joint_hi_rad),
                           c.min_link_m)

    def structures_table(self, result: SearchResult) -> pd.DataFrame:
        rows = []
        for s in result.scores:
            f = s.fit
            rows.append({
                "n_joints": s.n_joints,
                "joints": s.label,
                "rms_mm": f.rms_m * 1000,
                "mse_m2": f.mse_m2,
                "max_mm": f.max_m * 1000,
                "feasible": s.feasible,
                "shortest_link_mm": s.shortest_link_m * 1000 if np.isfinite(s.shortest_link_m) else np.nan,
                "status": "fitted",
                "converged": f.converged,
                "verified": s.verified,
                "restart_improved_frames": f.restart_improved_frames,
                "best_for_n": result.best.get(s.n_joints) is s,
                **certificate_columns(s.certificate),
                **subject_rms_columns(s.subject_mse_m2),
            })
        return pd.DataFrame(rows)

    def record(self, study: Study, result: SearchResult, design: SpineDesign) -> dict:
        fit = design.score.fit
        best = {str(n): {"joints": s.label, "rms_mm": round(s.fit.rms_m * 1000, 4),
                         "mse_m2": s.fit.mse_m2, "max_mm": round(s.fit.max_m * 1000, 3)}
                for n, s in sorted(result.best.items())}
        return {
            "best": best,
            "choice": {"rule": "fewest joints whose best RMS is within tolerance of the best RMS at max_joints",
                       "tolerance_pct": result.options.tolerance * 100,
                       "max_feasible_joints": result.max_feasible_joints},
            "subject_correlation": result.subject_correlation(),
            "optimality": self.optimality(result),
            "solver": {"method": "per-frame projected Newton on the reduced trigonometric cost",
                       "converged": fit.converged,
                       "unconverged_frames": fit.n_unconverged,
                       "restart_improved_frames": fit.restart_improved_frames,
                       "restart_gain_m2": fit.restart_gain_m2,
                       "search_seconds": round(result.elapsed_s, 3)},
        }

    def reference_record(self, study: Study, result: SearchResult) -> dict:
        return {"reference_mm": np.round(result.reference * 1000, 3).tolist(),
                "subject_reference_mm": {k: np.round(v * 1000, 3).tolist() for k, v in study.references.items()}}

    def robot_motion(self, study: Study, result: SearchResult, design: SpineDesign):
        """Each subject was fitted on its own posture; its angles drive the
        robot, whose links copy the subjects' mean posture."""
        by_name: dict[str, np.ndarray] = {}
        for group, part in zip(study.groups(), design.score.fit.parts):
            by_name.update(trial_angles(part.q, group.data.trial_of_frame, group.data.trial_names))
        chain = Chain.paper(design.score.structure, result.reference)
        return chain, result.reference[0], [by_name[t.name] for t in study.trials]

    def settled(self, result: SearchResult) -> dict[str, int]:
        return {}

    def optimality(self, result: SearchResult) -> dict:
        c = result.chosen.certificate
        return {"claim": optimality_claim(c, "the links copied from each subject's posture"),
                "angles": None if c is None else c.as_record(),
                "search": f"every structure fitted (no bounding); the structures within "
                          f"{result.options.verify_margin:.0%} of each count's best re-fitted from multi-starts and "
                          f"certified frame by frame"}

    def error_plot(self, result: SearchResult) -> ErrorPlot:
        rng = np.random.default_rng(0)
        n = np.array([s.n_joints for s in result.scores])
        rms = np.array([s.fit.rms_m * 1000 for s in result.scores])
        feas = np.array([s.feasible for s in result.scores])
        x = n + rng.uniform(-0.12, 0.12, size=len(n))
        points = [PointSet("structures", "feasible structures", x[feas], rms[feas])]
        if (~feas).any():
            points.append(PointSet("infeasible", "links shorter than the minimum", x[~feas], rms[~feas]))
        ks = tuple(sorted(result.best))
        per_subject = {}
        if len(result.groups) > 1:
            for subj in result.groups:
                per_subject[subj] = tuple(
                    float(np.sqrt(min(s.subject_mse_m2[subj] for s in result.scores
                                      if s.n_joints == k and s.feasible))) * 1000 for k in ks)
        c = result.chosen
        return ErrorPlot("Error vs number of joints (cf. paper Fig. 8a)", tuple(points), "best (all subjects)", ks,
                         tuple(result.best[k].fit.rms_m * 1000 for k in ks), per_subject, c.label, c.n_joints,
                         c.fit.rms_m * 1000)

    error_plot_file = "error_vs_joints.png"

    def posture_fit(self, result: SearchResult, n_joints: int, group: int):
        return result.best[n_joints].fit.parts[group]

    def replay(self, study: Study, structure: Structure, centres_m: np.ndarray | None) -> dict[str, np.ndarray]:
        o = search_options(study)
        lo, hi = o.constraints.joint_bounds(structure.n_joints)
        xy: dict[str, np.ndarray] = {}
        for g in study.groups():
            chain = Chain.paper(structure, g.reference)
            fit = fit_chains([chain], g.data, lo, hi, o.solver)[0]
            p = forward(chain, fit.q)
            xy.update({name: p[g.data.trial_of_frame == k] for k, name in enumerate(g.data.trial_names)})
        return xy
