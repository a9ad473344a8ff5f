"""The fit's report: structures.csv, design.json and the two plots of the
paper's Figs. 7 and 8a, for either mode (each mode says what goes in them,
see :class:`spinedesign.modes.base.Mode`).

Units at this edge are mm and degrees, named in every column. Files are
rendered into the scratch folder of the command's output set (see
:mod:`spinedesign.files.transaction`), which is swapped in as a whole.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib.ticker
import numpy as np
from matplotlib.figure import Figure

from spinedesign.dimension.spine import SpineDesign
from spinedesign.files.names import csv_frame, plot_text
from spinedesign.kinematics.chain import forward, joint_positions
from spinedesign.kinematics.spatial import forward as forward3, joint_positions as joint_positions3
from spinedesign.modes import for_problem
from spinedesign.modes.base import ErrorPlot, ModeResult
from spinedesign.outputs.record import design_record
from spinedesign.outputs.spatial_views import views_figure
from spinedesign.study.study import Study

OUTPUT_FILES = ("structures.csv", "design.json", "error_vs_joints.png", "postures.png", "error_vs_axes.png")

#: How each kind of point of the error plot is drawn.
_POINT_STYLES = {
    "structures": dict(s=10, color="0.45", zorder=2),
    "infeasible": dict(s=10, facecolor="none", edgecolor="0.7", zorder=1),
    "bounds": dict(s=6, marker="^", facecolor="none", edgecolor="0.75", zorder=1),
}


def error_figure(plot: ErrorPlot) -> Figure:
    """Fig. 8a: every structure as a point, the best per joint count joined."""
    fig = Figure(figsize=(6.4, 4.4), dpi=120)
    ax = fig.subplots()
    for points in plot.points:
        ax.scatter(points.x, points.y_mm, label=points.label, **_POINT_STYLES[points.role])
    ks = list(plot.counts)
    ax.plot(ks, list(plot.best_mm), "o-", color="C0", lw=2, label=plot.best_label, zorder=3)
    for i, (subj, vals) in enumerate(plot.subject_best_mm.items()):
        ax.plot(ks, list(vals), ("s--" if i % 2 == 0 else "^--"), color=f"C{i + 1}", lw=1, ms=5,
                label=plot_text(f"best for subject {subj}"), zorder=3)
    ax.plot([plot.chosen_n], [plot.chosen_mm], "*", ms=16, color="C3", label=plot_text(f"design: {plot.chosen_label}"),
            zorder=4)
    ax.set_xlabel(plot.x_label)
    ax.set_ylabel(plot.y_label)
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.yaxis.set_minor_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
    ax.tick_params(axis="y", which="minor", labelsize=7)
    ax.set_xticks(ks)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(plot.title, fontsize=10)
    fig.tight_layout()
    return fig


def postures_figure(study: Study, result: ModeResult) -> Figure:
    """Fig. 7: measured (black stars) vs fitted (blue) postures of the best
    structure for each joint count, joints as red circles, at the frame of
    deepest flexion and the one of deepest extension of the first subject."""
    group = 0
    data = study.groups()[group].data
    xy = data.xy
    mode = for_problem(study.spec)
    top = xy[:, -1, 0] - xy[:, 0, 0]
    frames = [int(np.nanargmax(top)), int(np.nanargmin(top))]
    ks = sorted(result.best)
    fig = Figure(figsize=(2.0 * len(ks) + 0.6, 3.2 * len(frames)), dpi=110)
    axes = fig.subplots(len(frames), len(ks), squeeze=False, sharex=True, sharey=True)
    for r, t in enumerate(frames):
        for c, k in enumerate(ks):
            ax = axes[r, c]
            fit = mode.posture_fit(result, k, group)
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
    return fig


def spatial_postures_figure(study: Study, design: SpineDesign) -> Figure:
    """A 3D study's measured and fitted postures of the chosen design from the
    side, the front and above, at rest and at the frames where the top marker
    leans furthest forward and furthest sideways."""
    fit = design.score.fit
    xyz, _, _ = study.pooled3d()
    top = xyz[:, len(study.marker_names) - 1] - xyz[:, 0]
    frames = sorted({0, int(np.nanargmax(top[:, 0])), int(np.nanargmax(np.abs(top[:, 2])))})
    return views_figure(xyz[frames], forward3(fit.chain, fit.q[frames]), joint_positions3(fit.chain, fit.q[frames]),
                        list(range(len(frames))), n_spine=len(study.marker_names),
                        title=plot_text(f"{study.name}: {design.label}, RMS {design.rms_m * 1000:.2f} mm "
                                        f"(frames {', '.join(map(str, frames))})"))


def render_outputs(folder: Path, study: Study, result: ModeResult, design: SpineDesign,
                   record: dict | None = None) -> None:
    """Render the fit's outputs (:data:`OUTPUT_FILES`) into ``folder``
    (``record``: the design.json content, if made already)."""
    mode = for_problem(study.spec)
    csv_frame(mode.structures_table(result)).to_csv(folder / "structures.csv", index=False, float_format="%.6g")
    record = record if record is not None else design_record(study, result, design)
    (folder / "design.json").write_text(json.dumps(record, indent=2) + "\n")
    error_figure(mode.error_plot(result)).savefig(folder / mode.error_plot_file)
    if study.attached is None:
        postures_figure(study, result).savefig(folder / "postures.png")
    else:
        spatial_postures_figure(study, design).savefig(folder / "postures.png")
