"""The plots of a sweep: error against joint count per constraint set, a heat
map over two swept settings, and the Pareto fronts of error against joint
count and against cost. All from the sweep table (mm, EUR at this edge)."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from spinedesign.files.atomic import atomic_write_bytes

_NOT_SETS = ("max_joints", "tolerance_pct")


def _save(fig: Figure, path: Path) -> Path:
    """``fig`` as a PNG (no Software tag, so no matplotlib version in the bytes) at ``path``."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    return atomic_write_bytes(path, buf.getvalue())


def _columns(table: pd.DataFrame, axes: list[str]) -> list[str]:
    """The table columns of the swept settings, in axis order."""
    cols = []
    for key in axes:
        if key == "constraints.joint_range_deg":
            cols += ["joint_lo_deg", "joint_hi_deg"]
        else:
            name = "subject" if key == "subject" else key.rsplit(".", 1)[-1]
            cols.append(name if name in table.columns else key.replace(".", "_"))
    return [c for c in cols if c in table.columns]


def _at_counts(table: pd.DataFrame) -> list[int]:
    return sorted(int(c.rsplit("_", 1)[-1]) for c in table.columns if c.startswith("rms_mm_at_"))


def _label(row: pd.Series, cols: list[str]) -> str:
    return ", ".join(f"{c} {row[c]:g}" if isinstance(row[c], (int, float, np.number)) else f"{c} {row[c]}"
                     for c in cols) or "all cases"


def error_vs_joints(table: pd.DataFrame, axes: list[str], path: Path) -> Path:
    """Write :func:`build_error_vs_joints` to ``path`` (PNG)."""
    return _save(build_error_vs_joints(table, axes), path)


def build_error_vs_joints(table: pd.DataFrame, axes: list[str]) -> Figure:
    """One line per constraint set (every swept setting but the joint count and
    tolerance): the best RMS at each joint count."""
    ok = table[table.status == "ok"]
    sets = [c for c in _columns(table, axes) if c not in _NOT_SETS]
    counts = _at_counts(table)
    fig = Figure(figsize=(7.0, 4.6), dpi=110)
    ax = fig.subplots()
    groups = ok.groupby(sets, sort=False, dropna=False) if sets else [((), ok)]
    cmap = matplotlib.colormaps["viridis"]
    groups = list(groups)
    for k, (_, g) in enumerate(groups):
        widest = g.loc[g.filter(like="rms_mm_at_").notna().sum(axis=1).idxmax()]  # the most joint counts
        ys = [widest.get(f"rms_mm_at_{n}", np.nan) for n in counts]
        colour = cmap(k / max(1, len(groups) - 1))
        ax.plot(counts, ys, "o-", color=colour, lw=1.4, ms=4, label=_label(widest, sets))
    ax.set_xticks(counts)
    ax.set_xlabel("number of movable joints")
    ax.set_ylabel("best RMS marker error (mm)")
    ax.grid(True, alpha=0.3)
    if len(groups) <= 15:
        ax.legend(fontsize=6, ncol=2 if len(groups) > 6 else 1)
    ax.set_title("Error vs joint count, one line per constraint set", fontsize=10)
    fig.tight_layout()
    return fig


def heatmap(table: pd.DataFrame, axes: list[str], path: Path) -> Path | None:
    """Write :func:`build_heatmap` to ``path`` (PNG); None, writing nothing, if
    fewer than two settings vary."""
    fig = build_heatmap(table, axes)
    return None if fig is None else _save(fig, path)


def build_heatmap(table: pd.DataFrame, axes: list[str]) -> Figure | None:
    """The chosen design's RMS (and joint count) over the two swept settings
    with the most values; the others at their last value. None if fewer than
    two settings vary."""
    cols = [c for c in _columns(table, axes) if table[c].nunique() > 1 and c != "joint_hi_deg"]
    if len(cols) < 2:
        return None
    cols = sorted(cols, key=lambda c: -table[c].nunique())[:2]
    a, b = cols
    others = [c for c in _columns(table, axes) if c not in (a, b, "joint_hi_deg")]
    view = table
    for c in others:
        view = view[view[c] == view[c].iloc[-1]]
    if a == "joint_lo_deg" or b == "joint_lo_deg":
        view = view.assign(joint_lo_deg=[f"{lo:g}..{hi:g}" for lo, hi in zip(view.joint_lo_deg, view.joint_hi_deg)])
    xs, ys = list(dict.fromkeys(view[a])), list(dict.fromkeys(view[b]))
    grid = np.full((len(ys), len(xs)), np.nan)
    text = [["" for _ in xs] for _ in ys]
    for _, r in view.iterrows():
        i, j = ys.index(r[b]), xs.index(r[a])
        if r.status == "ok":
            grid[i, j] = r.rms_mm
            text[i][j] = f"{int(r.n_joints)}j\n{r.rms_mm:.1f}"
        else:
            text[i][j] = r.status
    fig = Figure(figsize=(1.1 * len(xs) + 2.5, 0.8 * len(ys) + 2.0), dpi=110)
    ax = fig.subplots()
    im = ax.imshow(grid, cmap="viridis_r", aspect="auto", origin="lower")
    for i in range(len(ys)):
        for j in range(len(xs)):
            ax.text(j, i, text[i][j], ha="center", va="center", fontsize=7, color="w" if np.isfinite(grid[i, j])
                    else "k")
    ax.set_xticks(range(len(xs)), [str(x) for x in xs], fontsize=7)
    ax.set_yticks(range(len(ys)), [str(y) for y in ys], fontsize=7)
    ax.set_xlabel("joint range (deg)" if a == "joint_lo_deg" else a)
    ax.set_ylabel("joint range (deg)" if b == "joint_lo_deg" else b)
    fig.colorbar(im, ax=ax, label="chosen design's RMS (mm)")
    fixed = ", ".join(f"joint range {view.joint_lo_deg.iloc[-1]:g}..{view.joint_hi_deg.iloc[-1]:g} deg"
                      if c == "joint_lo_deg" else f"{c} = {view[c].iloc[-1]}" for c in others)
    ax.set_title("Chosen design (joints, RMS mm)" + (f"\n{fixed}" if fixed else ""), fontsize=9)
    fig.tight_layout()
    return fig


def pareto_front(points: np.ndarray) -> np.ndarray:
    """Indices of the non-dominated points of (cost-like, error) pairs: no
    other point is at most as large in both and smaller in one."""
    order = np.lexsort((points[:, 1], points[:, 0]))
    front, best = [], np.inf
    for k in order:
        if points[k, 1] < best - 1e-12:
            front.append(k)
            best = points[k, 1]
    return np.array(front, dtype=int)


def pareto(table: pd.DataFrame, path: Path) -> Path:
    """Write :func:`build_pareto` to ``path`` (PNG)."""
    return _save(build_pareto(table), path)


def build_pareto(table: pd.DataFrame) -> Figure:
    """Error against joint count (every constraint set's best per count) and
    error against parts cost (every case's chosen design), fronts joined."""
    ok = table[table.status == "ok"]
    fig = Figure(figsize=(10.0, 4.2), dpi=110)
    left, right = fig.subplots(1, 2)
    pts = np.array([(n, r[f"rms_mm_at_{n}"]) for _, r in ok.iterrows() for n in _at_counts(table)
                    if np.isfinite(r.get(f"rms_mm_at_{n}", np.nan))]).reshape(-1, 2)
    if len(pts):
        left.scatter(pts[:, 0], pts[:, 1], s=10, color="0.6", label="best per count, each case")
        f = pareto_front(pts)
        left.plot(pts[f, 0], pts[f, 1], "o-", color="C3", label="Pareto front")
    left.set_xticks(_at_counts(table))
    left.set_xlabel("number of movable joints")
    left.set_ylabel("RMS marker error (mm)")
    left.grid(alpha=0.3)
    left.legend(fontsize=7)
    if len(ok):
        cost = ok[["cost_eur", "rms_mm"]].to_numpy(float)
        good = ok["buildable"].to_numpy(bool)
        right.scatter(cost[good, 0], cost[good, 1], s=14, color="C0", label="buildable")
        if (~good).any():
            right.scatter(cost[~good, 0], cost[~good, 1], s=14, facecolor="none", edgecolor="C1",
                          label="catalogue falls short")
        f = pareto_front(cost)
        right.plot(cost[f, 0], cost[f, 1], "-", color="C3", label="Pareto front")
    right.set_xlabel("parts cost (EUR)")
    right.set_ylabel("chosen design's RMS (mm)")
    right.grid(alpha=0.3)
    right.legend(fontsize=7)
    fig.suptitle("Error against joints and cost", fontsize=10)
    fig.tight_layout()
    return fig


def write_plots(out: Path, table: pd.DataFrame, axes: list[str]) -> list[Path]:
    """Every plot of the sweep that its axes allow."""
    written = [error_vs_joints(table, axes, out / "error_vs_joints.png"), pareto(table, out / "pareto.png")]
    heat = heatmap(table, axes, out / "heatmap.png")
    if heat is not None:
        written.append(heat)
    return written
