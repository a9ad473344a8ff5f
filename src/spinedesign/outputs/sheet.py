"""The spec sheet: ``spec.md`` and a self-contained ``spec.html``.

The Markdown is the source; the HTML is rendered from it with markdown-it,
its plots embedded as data URIs and its style inline, so the one file can be
mailed or archived. Nothing in either depends on the clock: the same design
gives the same bytes.
"""

from __future__ import annotations

import base64
import io
import re
from dataclasses import dataclass

import numpy as np
import pandas as pd
from markdown_it import MarkdownIt
from matplotlib.figure import Figure

from spinedesign import __version__
from spinedesign.dimension.spine import link_kind
from spinedesign.modes import of as mode_of
from spinedesign.robot.sizing import Sizing, bom_lines, bom_summary, cut_lengths_m, joint_table, payload_kg
from spinedesign.files.names import markdown_code, markdown_text
from spinedesign.study.plane import axis_name
from spinedesign.robot.description import MIN_SPEED_FRAMES, Robot, speed_method

#: The plots of the sheet, by file name.
PLOT_FILES = ("spec_error_curve.png", "spec_robot.png", "spec_angles.png", "spec_torques.png")


@dataclass(frozen=True)
class SpecSheet:
    """The sheet's Markdown and its plots (PNG bytes by file name)."""

    markdown: str
    plots: dict[str, bytes]

    def html(self) -> str:
        """The sheet as one HTML page, plots embedded."""
        body = MarkdownIt("commonmark", {"html": False}).enable("table").render(self.markdown)
        for name, png in self.plots.items():
            uri = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
            body = body.replace(f'src="{name}"', f'src="{uri}"')
        heading = self.markdown.splitlines()[0].lstrip("# ").strip()
        title = MarkdownIt("commonmark", {"html": False}).renderInline(heading)  # its names are escaped Markdown
        return (f"<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{title}</title>\n"
                f"<style>{_CSS}</style>\n</head>\n<body>\n<main>\n{body}</main>\n</body>\n</html>\n")


_CSS = ("body{font-family:system-ui,-apple-system,'Segoe UI',sans-serif;color:#1b1f24;margin:0;background:#f4f5f7}"
        "main{max-width:1100px;margin:0 auto;padding:24px 32px;background:#fff}"
        "h1{border-bottom:3px solid #2f6fb3;padding-bottom:6px}h2{margin-top:32px;color:#2f6fb3}"
        "table{border-collapse:collapse;margin:10px 0;font-size:13px}"
        "th,td{border:1px solid #c9ced6;padding:3px 7px;text-align:right}th{background:#eef1f5}"
        "td:first-child,th:first-child{text-align:left}img{max-width:100%;border:1px solid #e1e4e8}"
        "blockquote{border-left:4px solid #c0392b;margin:12px 0;padding:4px 12px;background:#fbeeed}"
        "code{background:#f0f2f4;padding:1px 4px}")


def _table(df: pd.DataFrame) -> str:
    return df.to_markdown(index=False, floatfmt="g", missingval="")


def _text_table(df: pd.DataFrame) -> str:
    """A table whose text cells hold names (trials, markers, catalogue parts):
    each one escaped, so that none can add Markdown or HTML."""
    out = df.copy()
    for col in out.columns:
        if not pd.api.types.is_numeric_dtype(out[col]):  # object or string dtype (pandas 3)
            out[col] = out[col].map(lambda v: markdown_text(v) if isinstance(v, str) else v)
    return _table(out)


def _names(names) -> str:
    """Names joined with commas, each escaped for Markdown."""
    return ", ".join(markdown_text(n) for n in names)


def _png(fig: Figure) -> bytes:
    """``fig`` as PNG bytes, without the Software tag (no matplotlib version in them)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    return buf.getvalue()


def build_spec(robot: Robot, sizing: Sizing) -> SpecSheet:
    """The whole sheet for a sized design."""
    rec = robot.record
    joints = joint_table(robot, sizing)
    links = cut_table(robot, sizing)
    lines = bom_lines(robot, sizing)
    summary = bom_summary(lines)
    hw = sizing.hardware
    structure_kg = float(lines["total_mass_kg"].sum())
    payload = payload_kg(robot, hw)
    cost = float(lines["total_cost_eur"].sum())
    n = robot.n_joints
    md = [f"# Robotic spine spec sheet: {markdown_text(robot.study)}", ""]
    md += [f"{n} movable joint{'s' if n > 1 else ''} above {_names(robot.joint_names)}; "
           f"RMS marker error {robot.rms_m * 1000:.2f} mm; structure {structure_kg:.3f} kg "
           f"(+ {payload:.3f} kg payload); parts {cost:.2f} EUR. "
           f"Made by spinedesign {__version__} ({robot.mode} mode).", ""]
    note = mode_of(robot.mode).sheet_note
    if note:
        md += [note, ""]
    if not sizing.ok:
        md += ["> **NOT BUILDABLE WITH THIS CATALOGUE.** "
               + " ".join(f"{markdown_text(s)}." for s in sizing.shortfalls), ""]
    md += _study_section(robot) + _constraints_section(robot, sizing)
    md += ["## Why this joint count", "", _choice_text(rec), "", _text_table(_best_table(rec)), "",
           "![Error against the number of joints](spec_error_curve.png)", ""]
    md += ["## Joints", "",
           "Centres are in the rest posture, relative to the base marker (x forward, y up). Angles are relative "
           "to the link below, flexion positive. Demands are the quasi-static torques the actuator supplies "
           "(gravity and damper) over every fitted frame; the forces needed include the safety factor "
           f"{hw.safety_factor:g}. Each cylinder drives a lever of arm r on the upper link through a slider, "
           "so the rod moves r tan(q): stroke needed = r (tan q_max - tan q_min), the fitted range centred in "
           "the stroke; the full-bore side drives the direction that needs more force.", "",
           _speed_text(robot, sizing), "", _text_table(_by_joint(joints)), ""]
    md += ["## Links", "", "Cut length = link length minus the joint modules' allowance "
           f"({hw.module_allowance_mm:g} mm per joint end).", "", _text_table(links), ""]
    md += ["## Bill of materials (summary)", "", _text_table(summary.round(4)), "",
           f"Total: {structure_kg:.3f} kg, {cost:.2f} EUR. Payload in the mass model: head {hw.head_kg:g} kg, "
           f"arms {hw.arms_kg:g} kg, skin {hw.skin_kg_per_m:g} kg/m. Full lines in `bom.csv` / `bom.xlsx`.", ""]
    md += ["## Plots", "", "![The robot in its rest and extreme postures](spec_robot.png)", "",
           "![Joint angles over every trial](spec_angles.png)", "",
           "![Actuator torque demand and capacity](spec_torques.png)", ""]
    md += ["## Files", "", "`robot.urdf` (z up), `robot.xml` (MuJoCo, z up), `robot.osim` (OpenSim, y up), "
           "`trajectories/<trial>.csv` (time_s, angles in deg, rod positions in mm from fully retracted), "
           "`bom.csv`, `bom.xlsx`, `links.csv`. Regenerate with `spinedesign export all design.json`.", ""]
    plots = dict(zip(PLOT_FILES, map(_png, build_figures(robot, sizing))))
    return SpecSheet("\n".join(md), plots)


def _by_joint(joints: pd.DataFrame) -> pd.DataFrame:
    """The joint table turned: one column per joint, one row per quantity."""
    t = joints.set_index("joint").T.astype(str)
    t.insert(0, "quantity", t.index)
    return t.reset_index(drop=True)


def cut_table(robot: Robot, sizing: Sizing) -> pd.DataFrame:
    """Every link with its length, extrusion cut and the markers it carries
    (links.csv and the sheet's links section)."""
    cuts = cut_lengths_m(robot, sizing.hardware)
    link_of = robot.structure.link_of_marker
    rows = []
    for a, ((start, end, _, _), length) in enumerate(zip(robot.link_ends, robot.link_lengths_m)):
        rows.append({"link": a, "kind": link_kind(a, robot.n_joints), "from": start, "to": end, "length_mm": round(float(length) * 1000, 2),
                     "cut_length_mm": round(float(cuts[a]) * 1000, 1),
                     "markers": "+".join(m for m, k in zip(robot.marker_names, link_of) if k == a)})
    return pd.DataFrame(rows)


def _study_section(robot: Robot) -> list[str]:
    rec = robot.record
    rows = [{"trial": d["trial"], "subject": d["subject"], "frames": d["n_frames"], "rate_hz": d["rate_hz"],
             "duration_s": round(d["n_frames"] / d["rate_hz"], 2), "missing_pct": d["missing_pct"],
             "file": re.sub(r".*/", "", d["file"]), "sha256": (d.get("sha256") or "")[:12]}
            for d in rec.get("data", [])]
    out = ["## Study and data", "",
           f"Study {markdown_code(robot.study)}: {len(rows)} trial(s), {sum(r['frames'] for r in rows)} frames; "
           f"spine markers {_names(robot.marker_names)} (bottom to top), projected to the sagittal plane "
           f"(per {rec.get('plane', {}).get('per', '?')}).", ""]
    if rows:
        out += [_text_table(pd.DataFrame(rows)), ""]
    return out + _orientation_section(rec.get("plane", {}))


def _orientation_section(plane: dict) -> list[str]:
    """How each plane was oriented: up, forward, the deciding cue and the
    agreement of the others, and the base (from design.json's plane block)."""
    frames = plane.get("frames", {})
    if not frames:
        return []
    rows = [{"plane": key, "up": _axis_text(f["up"]), "up_from": f.get("up_source", ""),
             "forward": _axis_text(f["forward"]), "decided_by": f.get("forward_source", ""),
             "agreement": f.get("orientation", {}).get("agreement", "")} for key, f in frames.items()]
    base = plane.get("base", {})
    text = ["### Orientation", "",
            "Up comes from the data (the head above the feet, else the spine's top above its bottom); "
            "forward from anatomy first (pelvis, chest, feet, head, left/right markers), then the spine's "
            "shape; the first decisive cue decides and the others are checked against it."]
    if base:
        text.append(f"Base: {base.get('kind')} ({base.get('source')}); the bottom marker travels "
                    f"{base.get('bottom_travel_mm')} mm from its rest position (it follows above "
                    f"{base.get('threshold_mm'):g} mm).")
    return text + ["", _text_table(pd.DataFrame(rows)), ""]


def _axis_text(v: list[float]) -> str:
    return f"{axis_name(np.asarray(v))} ({', '.join(f'{x:.3f}' for x in v)})"


def _constraints_section(robot: Robot, sizing: Sizing) -> list[str]:
    c = robot.record.get("problem", {}).get("constraints", {})
    hw = sizing.hardware
    rows = [("max_joints", c.get("max_joints")), ("min_link_mm", c.get("min_link_mm")),
            ("joint_range_deg", c.get("joint_range_deg")), ("max_depth_mm", c.get("max_depth_mm")),
            ("max_speed_deg_s", c.get("max_speed_deg_s")), ("pressure_mpa", hw.pressure_mpa),
            ("safety_factor", hw.safety_factor), ("speed_cutoff_hz", hw.speed_cutoff_hz),
            ("catalogue", markdown_text(sizing.catalog.path.name))]
    df = pd.DataFrame([{"constraint": k, "value": str(v)} for k, v in rows])
    return ["## Constraints", "", _table(df), ""]


def _speed_text(robot: Robot, sizing: Sizing) -> str:
    """How the peak speeds (and the piston speeds and damper torques sized
    from them) were estimated, with the trials the rule treats otherwise."""
    cutoff = sizing.hardware.speed_cutoff_hz
    short = [markdown_text(m.trial) for m in robot.motions if len(m.q) < MIN_SPEED_FRAMES]
    raw = [f"{markdown_text(m.trial)} ({m.rate_hz:g} Hz)" for m in robot.motions
           if len(m.q) >= MIN_SPEED_FRAMES and cutoff >= m.rate_hz / 2]
    out = speed_method(cutoff) + " Piston speeds and damper torques are sized from these speeds."
    if raw:
        out += (f" Not filtered, the cut-off being at or above their Nyquist frequency: {', '.join(raw)}.")
    if short:
        out += f" Speeds taken as 0, fewer than {MIN_SPEED_FRAMES} frames: {', '.join(short)}."
    if robot.record.get("problem", {}).get("constraints", {}).get("max_speed_deg_s") is not None:
        out += (" The max_speed_deg_s constraint bounds the unfiltered frame-to-frame differences "
                "|q(t+1) - q(t)| x rate within each trial, as the optimiser does, not these speeds.")
    return out


def _best_table(rec: dict) -> pd.DataFrame:
    best = rec.get("best", {})
    return pd.DataFrame([{"n_joints": int(k), "joints": v["joints"], "rms_mm": v["rms_mm"], "max_mm": v["max_mm"]}
                         for k, v in sorted(best.items(), key=lambda kv: int(kv[0]))])


def _choice_text(rec: dict) -> str:
    ch = rec.get("choice", {})
    return (f"Rule: {ch.get('rule', 'n/a')} (tolerance {ch.get('tolerance_pct', 'n/a')} %). "
            f"Chosen: {rec.get('n_joints')} joint(s), {'+'.join(markdown_text(j) for j in rec.get('joints', []))}.")


def build_figures(robot: Robot, sizing: Sizing) -> tuple[Figure, Figure, Figure, Figure]:
    """The sheet's plots as figures, in the order of :data:`PLOT_FILES`."""
    return (build_error_figure(robot.record), build_robot_figure(robot), build_angles_figure(robot),
            build_torque_figure(robot, sizing))


def build_error_figure(rec: dict) -> Figure:
    """``spec_error_curve.png``: the best RMS (mm) per joint count from the
    design record ``rec``, the tolerance line and the chosen design."""
    best = _best_table(rec)
    fig = Figure(figsize=(6.0, 3.6), dpi=100)
    ax = fig.subplots()
    if len(best):
        ax.plot(best["n_joints"], best["rms_mm"], "o-", color="C0", label="best structure")
        tol = rec.get("choice", {}).get("tolerance_pct")
        if tol is not None:
            ax.axhline(best["rms_mm"].iloc[-1] * (1 + tol / 100), color="0.5", ls="--", lw=1,
                       label=f"{tol:g} % above the best at the most joints")
        ax.set_xticks(best["n_joints"])
    ax.plot([rec["n_joints"]], [rec["rms_mm"]], "*", ms=15, color="C3", label="design")
    ax.set_xlabel("number of movable joints")
    ax.set_ylabel("RMS marker error (mm)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def build_robot_figure(robot: Robot) -> Figure:
    """``spec_robot.png``: the links, markers and joints (mm) in the rest
    posture and the most forward and most backward fitted ones."""
    q = robot.all_q()
    p = robot.marker_positions(q)
    lean = p[:, -1, 0]
    frames = [("rest", np.zeros((1, robot.n_joints)), "k"),
              ("most forward", q[[int(np.argmax(lean))]], "C3"), ("most backward", q[[int(np.argmin(lean))]], "C0")]
    fig = Figure(figsize=(5.0, 5.0), dpi=100)
    ax = fig.subplots()
    for label, qq, colour in frames:
        pts = robot.marker_positions(qq)[0] * 1000
        cj = robot.joint_positions(qq)[0] * 1000
        chain = np.vstack([[0.0, 0.0], cj, pts[-1:]])
        ax.plot(chain[:, 0], chain[:, 1], "-", color=colour, lw=2, label=f"links, {label}")
        ax.plot(pts[:, 0], pts[:, 1], ".", color=colour, ms=5)
        ax.plot(cj[:, 0], cj[:, 1], "o", mfc="white", mec=colour, ms=8, mew=1.5)
    for j, (x, y) in enumerate(robot.centres * 1000):
        ax.annotate(f"J{j + 1}", (x, y), textcoords="offset points", xytext=(8, -3), fontsize=8)
    ax.set_aspect("equal")
    ax.set_xlabel("x forward (mm)")
    ax.set_ylabel("y up (mm)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    return fig


def build_angles_figure(robot: Robot) -> Figure:
    """``spec_angles.png``: one panel per joint, its angle (deg) over every
    trial one after another, and the allowed range shaded."""
    n = robot.n_joints
    fig = Figure(figsize=(7.5, 1.5 * n + 0.6), dpi=100)
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)
    offset = 0.0
    for m in robot.motions:
        t = offset + m.time_s
        for j in range(n):
            axes[j, 0].plot(t, np.rad2deg(m.q[:, j]), lw=0.8, color="C0")
        offset = t[-1] + 0.5
        for j in range(n):
            axes[j, 0].axvline(offset - 0.25, color="0.8", lw=0.6)
    for j in range(n):
        ax = axes[j, 0]
        lo, hi = np.rad2deg(robot.allowed_rad[j])
        ax.axhspan(lo, hi, color="C2", alpha=0.08)
        ax.set_ylabel(f"J{j + 1} (deg)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time over the trials, one after another (s)")
    fig.tight_layout()
    return fig


def build_torque_figure(robot: Robot, sizing: Sizing) -> Figure:
    """``spec_torques.png``: one panel per joint, the gravity demand (N m) per
    fitted frame against the flexion and extension capacities over the safety factor."""
    n = robot.n_joints
    fig = Figure(figsize=(7.5, 1.5 * n + 0.6), dpi=100)
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)
    frames = np.arange(len(sizing.gravity_nm))
    for j, s in enumerate(sizing.joints):
        ax = axes[j, 0]
        ax.plot(frames, -sizing.gravity_nm[:, j], lw=0.8, color="C0", label="gravity demand")
        r, sf = s.lever_arm_m, sizing.hardware.safety_factor
        ax.axhline(s.force_available_n[0] * r / sf, color="C3", ls="--", lw=1, label="flexion capacity / SF")
        ax.axhline(-s.force_available_n[1] * r / sf, color="C1", ls="--", lw=1, label="extension capacity / SF")
        ax.set_ylabel(f"{s.joint} (N m)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=6, loc="upper right")
    axes[-1, 0].set_xlabel("fitted frame (all trials)")
    fig.tight_layout()
    return fig
