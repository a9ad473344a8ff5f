"""Outputs of a run: tables, design.json and the paper's figures.

Units at this edge are mm and degrees, named in every column. Files are
rendered into the scratch folder of the command's output set (see
:mod:`spinedesign.files.transaction`), which is swapped in as a whole.
"""

from __future__ import annotations

import functools
import json
import platform
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from spinedesign import __version__  # noqa: E402
from spinedesign.kinematics.chain import Chain, forward, joint_positions  # noqa: E402
from spinedesign.dimension.spine import Design  # noqa: E402
from spinedesign.files.names import plot_text  # noqa: E402
from spinedesign.study.problem import Study  # noqa: E402
from spinedesign.modes.design.search import DesignSearchResult  # noqa: E402


OUTPUT_FILES = ("structures.csv", "design.json", "error_vs_joints.png", "postures.png")


def structures_table(result) -> pd.DataFrame:
    """One row per structure, like the points of Fig. 8a."""
    if isinstance(result, DesignSearchResult):
        return _design_structures_table(result)
    rows = []
    for s in result.scores:
        f = s.fit
        row = {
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
        }
        for subj, mse in s.subject_mse_m2.items():
            row[f"rms_mm_{subj}"] = float(np.sqrt(mse)) * 1000
        rows.append(row)
    return pd.DataFrame(rows)


def _design_structures_table(result: DesignSearchResult) -> pd.DataFrame:
    """Design mode: every structure, how it was settled (fitted, bounded out,
    screened out, infeasible), its lower bound and, if fitted, its fit."""
    rows = []
    for s in result.scores:
        f = s.fit
        best = result.best.get(s.n_joints)
        row = {
            "n_joints": s.n_joints,
            "joints": s.label,
            "status": s.status,
            "rms_mm": f.rms_m * 1000 if f is not None else np.nan,
            "max_mm": f.max_m * 1000 if f is not None else np.nan,
            "mse_m2": f.mse_m2 if f is not None else np.nan,
            "bound_rms_mm": np.sqrt(s.bound_m2 / result.n_samples) * 1000,
            "converged": f.converged if f is not None else np.nan,
            "iterations": f.iterations if f is not None else np.nan,
            "best_for_n": best is not None and best.structure == s.structure,
            "tied_with": ";".join(best.tied_with) if best is not None and best.structure == s.structure else "",
            "centres_mm": (json.dumps(np.round(f.chain.centres * 1000 - result.rest[0] * 1000, 2).tolist())
                           if f is not None else ""),
        }
        for subj, mse in s.subject_mse_m2.items():
            row[f"rms_mm_{subj}"] = float(np.sqrt(mse)) * 1000
        rows.append(row)
    return pd.DataFrame(rows)


def links_table(design: Design) -> pd.DataFrame:
    """The link-length table of the design."""
    return pd.DataFrame([{
        "link": link.index, "kind": link.name, "from": link.start, "to": link.end,
        "length_mm": round(link.length_m * 1000, 2), "markers": "+".join(link.markers),
    } for link in design.links])


#: Version of the design.json layout; readers refuse other versions.
DESIGN_FORMAT_VERSION = 2


def _common(study: Study, design: Design) -> dict:
    deg = np.rad2deg
    return {
        "format_version": DESIGN_FORMAT_VERSION,
        "study": study.name,
        "joints": [j.name for j in design.joints],
        "n_joints": len(design.joints),
        "rms_mm": round(design.rms_m * 1000, 4),
        "mse_m2": design.mse_m2,
        "max_mm": round(design.max_m * 1000, 3),
        "centres_mm": [np.round(j.centre_m * 1000, 2).tolist() for j in design.joints],
        "link_lengths_mm": [round(link.length_m * 1000, 2) for link in design.links if link.name == "link"],
        "links": links_table(design).to_dict(orient="records"),
        "range_needed_deg": [[round(float(deg(a)), 3), round(float(deg(b)), 3)] for a, b in
                             (j.range_needed_rad for j in design.joints)],
        "range_allowed_deg": [[round(float(deg(a)), 3), round(float(deg(b)), 3)] for a, b in
                              (j.range_allowed_rad for j in design.joints)],
    }


def _design_mode_dict(study: Study, result: DesignSearchResult, design: Design) -> dict:
    fit = design.score.fit
    best = {str(n): {"joints": s.label, "rms_mm": round(s.fit.rms_m * 1000, 4), "mse_m2": s.fit.mse_m2,
                     "max_mm": round(s.fit.max_m * 1000, 3), "tied_with": list(s.tied_with),
                     "centres_mm": np.round((s.fit.chain.centres - result.rest[0]) * 1000, 2).tolist(),
                     "verification": _verification(s.verification)}
            for n, s in sorted(result.best.items())}
    counts = {k: sum(s.status == k for s in result.scores)
              for k in ("fitted", "bounded out", "screened out", "infeasible")}
    opts = result.options.design
    out = {"mode": "design", **_common(study, design)}
    out.update({
        "active_constraints": list(fit.active_constraints),
        "centre_sd_mm": np.round(fit.centre_sd_m * 1000, 3).tolist(),
        "weakly_determined_joints": [design.joints[a].name for a, sd in enumerate(fit.centre_sd_m) if sd > 0.005],
        "shape_mm": np.round((fit.chain.shape - result.rest[0]) * 1000, 2).tolist(),
        "solver": {"method": fit.solver, "status": fit.status, "converged": fit.converged,
                   "iterations": fit.iterations, "objective": fit.objective, "fit_seconds": round(fit.elapsed_s, 3),
                   "search_seconds": round(result.elapsed_s, 3)},
        "constraints": {"min_link_mm": opts.min_link_m * 1000, "max_depth_mm": opts.max_depth_m * 1000,
                        "joint_range_deg": [float(np.rad2deg(opts.joint_lo_rad)), float(np.rad2deg(opts.joint_hi_rad))],
                        "max_speed_deg_s": None if opts.max_speed_rad_s is None else float(np.rad2deg(opts.max_speed_rad_s)),
                        "objective": opts.objective, "smooth": opts.smooth_weight, "shape_weight": opts.shape_weight},
        "best": best,
        "search": {**{k.replace(" ", "_"): v for k, v in counts.items()},
                   "exact": counts["screened out"] == 0,
                   "tie_tolerance": result.options.tie_tolerance,
                   "tie_rule": "largest link starts (the marker on a joint stays on the lower link)"},
        "choice": {"rule": "fewest joints whose best RMS is within tolerance of the best RMS at max_joints",
                   "tolerance_pct": result.options.tolerance * 100},
        "verification": _verification(design.score.verification),
        "subject_correlation": result.subject_correlation(),
        "per_subject": {k: {"rms_mm": round(f.rms_m * 1000, 4),
                            "centres_mm": np.round((f.chain.centres - result.rest[0]) * 1000, 2).tolist()}
                        for k, f in result.per_subject.items()},
        "trial_rms_mm": {name: round(float(v) * 1000, 4) for name, v in zip(study.pooled()[0].trial_names,
                                                                           fit.trial_rms_m)},
        "plane": plane_dict(study),
        "planarity": study.planarity.rows(),
        "rest_mm": np.round(result.rest * 1000, 3).tolist(),
        "markers": list(study.marker_names),
        **_robot_block(study, fit.chain, result.rest[0], _design_trial_q(study, fit.q)),
        "problem": study.spec.model_dump(mode="json"),
        "versions": _versions(),
    })
    return out


def _robot_block(study: Study, chain, origin: np.ndarray, trial_q: list[np.ndarray]) -> dict:
    """What the exports need without the recordings: the robot's geometry
    (joint centres and virtual markers in the rest posture, relative to the
    base marker), the fitted angles of every trial, the data's provenance and
    the hardware settings."""
    motion = []
    for t, q in zip(study.trials, trial_q):
        motion.append({"trial": t.name, "subject": t.subject, "motion": t.motion, "rate_hz": float(t.trial.rate_hz),
                       "n_frames": int(len(q)), "angles_deg": np.round(np.rad2deg(q), 6).tolist()})
    hardware = study.spec.hardware.model_dump(mode="json")
    if hardware.get("catalog"):
        hardware["catalog"] = str(study.spec.resolve(hardware["catalog"]).resolve())
    return {
        "origin_mm": np.round(origin * 1000, 6).tolist(),
        "robot": {"centres_mm": np.round((chain.centres - origin) * 1000, 6).tolist(),
                  "markers_mm": np.round((chain.shape - origin) * 1000, 6).tolist(),
                  "starts": list(chain.structure.starts)},
        "motion": motion,
        "data": [{"trial": t.name, "subject": t.subject, "file": str(t.path), "format": t.trial.meta.get("format"),
                  "sha256": _sha256(t.path), "n_frames": int(len(t.xy)), "rate_hz": float(t.trial.rate_hz),
                  "missing_pct": round(100 * float(np.isnan(t.xy).any(axis=-1).mean()), 3)}
                 for t in study.trials],
        "hardware": hardware,
    }


def plane_dict(study: Study) -> dict:
    """design.json's plane block: the setting, what it resolved to, the base
    and every frame with its orientation report."""
    return {"per": study.spec.plane.per, "per_resolved": dict(study.plane_per), "base": study.base.to_dict(),
            "frames": {k: f.to_dict() for k, f in study.frames.items()}}


def _sha256(path: Path) -> str | None:
    """The file's SHA-256, read once per version of the file (a sweep records
    the same recordings for every case)."""
    try:
        st = Path(path).stat()
    except OSError:
        return None
    return _sha256_of(str(path), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=256)
def _sha256_of(path: str, mtime_ns: int, size: int) -> str | None:
    import hashlib
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


def _trial_angles(q: np.ndarray, trial_of_frame: np.ndarray, names: tuple[str, ...]) -> dict:
    return {name: q[trial_of_frame == k] for k, name in enumerate(names)}


def _verification(v) -> dict | None:
    if v is None:
        return None
    return {"starts": v.n_starts, "reported_sse_m2": v.reported_sse_m2, "best_restart_sse_m2": v.best_start_sse_m2,
            "gap_pct": round(100 * v.gap, 6), "restart_sse_m2": list(v.start_sse_m2)}


def design_dict(study: Study, result, design: Design) -> dict:
    """Everything about the chosen design, the best per joint count, the
    problem as run and the versions."""
    if isinstance(result, DesignSearchResult):
        return _design_mode_dict(study, result, design)
    best = {str(n): {"joints": s.label, "rms_mm": round(s.fit.rms_m * 1000, 4),
                     "mse_m2": s.fit.mse_m2, "max_mm": round(s.fit.max_m * 1000, 3)}
            for n, s in sorted(result.best.items())}
    return {
        "mode": "paper",
        **_common(study, design),
        "best": best,
        "choice": {"rule": "fewest joints whose best RMS is within tolerance of the best RMS at max_joints",
                   "tolerance_pct": result.options.tolerance * 100,
                   "max_feasible_joints": result.max_feasible_joints},
        "subject_correlation": result.subject_correlation(),
        "solver": {"method": "per-frame projected Newton on the reduced trigonometric cost",
                   "converged": design.score.fit.converged,
                   "unconverged_frames": design.score.fit.n_unconverged,
                   "restart_improved_frames": design.score.fit.restart_improved_frames,
                   "restart_gain_m2": design.score.fit.restart_gain_m2,
                   "search_seconds": round(result.elapsed_s, 3)},
        "plane": plane_dict(study),
        "planarity": study.planarity.rows(),
        "reference_mm": np.round(result.reference * 1000, 3).tolist(),
        "subject_reference_mm": {k: np.round(v * 1000, 3).tolist() for k, v in study.references.items()},
        "markers": list(study.marker_names),
        **_robot_block(study, Chain.paper(design.score.structure, result.reference), result.reference[0],
                       _paper_trial_q(study, design.score.fit)),
        "problem": study.spec.model_dump(mode="json"),
        "versions": _versions(),
    }


def _design_trial_q(study: Study, q: np.ndarray) -> list[np.ndarray]:
    """The pooled fit's angles split into the study's trials (study order)."""
    data, _ = study.pooled()
    by_name = _trial_angles(q, data.trial_of_frame, data.trial_names)
    return [by_name[t.name] for t in study.trials]


def _paper_trial_q(study: Study, fit) -> list[np.ndarray]:
    """Paper mode fits each subject on its own posture; its angles drive the
    robot, whose links copy the subjects' mean posture."""
    by_name = {}
    for group, part in zip(study.groups(), fit.parts):
        by_name.update(_trial_angles(part.q, group.data.trial_of_frame, group.data.trial_names))
    return [by_name[t.name] for t in study.trials]


def _versions() -> dict:
    import casadi
    import numba
    import scipy
    return {"spinedesign": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "scipy": scipy.__version__, "numba": numba.__version__, "casadi": casadi.__version__,
            "pandas": pd.__version__, "matplotlib": matplotlib.__version__}


def _plot_design_errors(result: DesignSearchResult, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=120)
    rng = np.random.default_rng(0)
    fitted = [s for s in result.scores if s.fit is not None]
    n_samples = result.n_samples
    x = np.array([s.n_joints for s in fitted]) + rng.uniform(-0.12, 0.12, len(fitted))
    ax.scatter(x, [s.fit.rms_m * 1000 for s in fitted], s=10, color="0.45", label="fitted structures", zorder=2)
    rest = [s for s in result.scores if s.fit is None and np.isfinite(s.bound_m2) and s.bound_m2 > 0]
    if rest:
        xr = np.array([s.n_joints for s in rest]) + rng.uniform(-0.12, 0.12, len(rest))
        ax.scatter(xr, [np.sqrt(s.bound_m2 / n_samples) * 1000 for s in rest], s=6, marker="^", facecolor="none",
                   edgecolor="0.75", label="lower bounds of the structures not fitted", zorder=1)
    ks = sorted(result.best)
    ax.plot(ks, [result.best[k].fit.rms_m * 1000 for k in ks], "o-", color="C0", lw=2, label="best", zorder=3)
    c = result.chosen
    ax.plot([c.n_joints], [c.fit.rms_m * 1000], "*", ms=16, color="C3", label=plot_text(f"design: {c.label}"), zorder=4)
    _finish_error_plot(fig, ax, ks, "Design mode: error vs number of joints (cf. paper Fig. 8a)", path)


def _finish_error_plot(fig, ax, ks: list[int], title: str, path: Path) -> None:
    ax.set_xlabel("number of movable joints")
    ax.set_ylabel("RMS marker error (mm)")
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.yaxis.set_minor_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
    ax.tick_params(axis="y", which="minor", labelsize=7)
    ax.set_xticks(ks)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_error_vs_joints(result, path: Path) -> None:
    """Fig. 8a: every structure as a point, the best per joint count joined."""
    if isinstance(result, DesignSearchResult):
        return _plot_design_errors(result, path)
    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=120)
    rng = np.random.default_rng(0)
    n = np.array([s.n_joints for s in result.scores])
    rms = np.array([s.fit.rms_m * 1000 for s in result.scores])
    feas = np.array([s.feasible for s in result.scores])
    jitter = rng.uniform(-0.12, 0.12, size=len(n))
    ax.scatter(n[feas] + jitter[feas], rms[feas], s=10, color="0.45", label="feasible structures", zorder=2)
    if (~feas).any():
        ax.scatter(n[~feas] + jitter[~feas], rms[~feas], s=10, facecolor="none", edgecolor="0.7",
                   label="links shorter than the minimum", zorder=1)
    ks = sorted(result.best)
    ax.plot(ks, [result.best[k].fit.rms_m * 1000 for k in ks], "o-", color="C0", lw=2, label="best (all subjects)",
            zorder=3)
    subjects = list(result.groups)
    if len(subjects) > 1:
        for i, subj in enumerate(subjects):
            vals = []
            for k in ks:
                pool = [s for s in result.scores if s.n_joints == k and s.feasible]
                vals.append(np.sqrt(min(s.subject_mse_m2[subj] for s in pool)) * 1000)
            ax.plot(ks, vals, ("s--" if i % 2 == 0 else "^--"), color=f"C{i + 1}", lw=1, ms=5,
                    label=plot_text(f"best for subject {subj}"), zorder=3)
    chosen = result.chosen
    ax.plot([chosen.n_joints], [chosen.fit.rms_m * 1000], "*", ms=16, color="C3",
            label=plot_text(f"design: {chosen.label}"), zorder=4)
    _finish_error_plot(fig, ax, ks, "Error vs number of joints (cf. paper Fig. 8a)", path)


def plot_postures(study: Study, result, path: Path) -> None:
    """Fig. 7: measured (black stars) vs fitted (blue) postures of the best
    structure for each joint count, joints as red circles, at the frame of
    deepest flexion and the one of deepest extension of the first subject."""
    group = 0
    data = study.groups()[group].data
    xy = data.xy
    design_mode = isinstance(result, DesignSearchResult)
    top = xy[:, -1, 0] - xy[:, 0, 0]
    frames = [int(np.nanargmax(top)), int(np.nanargmin(top))]
    ks = sorted(result.best)
    fig, axes = plt.subplots(len(frames), len(ks), figsize=(2.0 * len(ks) + 0.6, 3.2 * len(frames)), dpi=110,
                             squeeze=False, sharex=True, sharey=True)
    for r, t in enumerate(frames):
        for c, k in enumerate(ks):
            ax = axes[r, c]
            fit = result.best[k].fit if design_mode else result.best[k].fit.parts[group]
            p = forward(fit.chain, fit.q[t:t + 1])[0] * 1000
            cj = joint_positions(fit.chain, fit.q[t:t + 1])[0] * 1000
            m = xy[t] * 1000
            ax.plot(m[:, 0], m[:, 1], "k*", ms=7, label="measured")
            ax.plot(p[:, 0], p[:, 1], ".-", color="C0", label="robot")
            ax.plot(cj[:, 0], cj[:, 1], "o", mfc="none", mec="C3", ms=8, mew=1.5, label="joints")
            ax.set_aspect("equal")
            ax.grid(alpha=0.3)
            if r == 0:
                ax.set_title(plot_text(f"{k} joint{'s' if k > 1 else ''}\n{result.best[k].label}"), fontsize=7)
            if c == 0:
                ax.set_ylabel(plot_text(f"{data.trial_names[data.trial_of_frame[t]]} frame {t}\ny (mm)"), fontsize=7)
            if r == len(frames) - 1:
                ax.set_xlabel("x forward (mm)", fontsize=7)
            ax.tick_params(labelsize=6)
    axes[0, 0].legend(fontsize=6, loc="lower left")
    fig.suptitle(plot_text(f"Measured vs fitted postures, subject {result.groups[group]} (cf. paper Fig. 7)"),
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def render_outputs(folder: Path, study: Study, result, design: Design, record: dict | None = None) -> None:
    """Render the fit's outputs (:data:`OUTPUT_FILES`) into ``folder``
    (``record``: the design.json content, if made already)."""
    structures_table(result).to_csv(folder / "structures.csv", index=False, float_format="%.6g")
    record = record if record is not None else design_dict(study, result, design)
    (folder / "design.json").write_text(json.dumps(record, indent=2) + "\n")
    plot_error_vs_joints(result, folder / "error_vs_joints.png")
    plot_postures(study, result, folder / "postures.png")
