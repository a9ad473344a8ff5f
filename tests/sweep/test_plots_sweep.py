"""The sweep's plots (spinedesign.sweep.plots) by their content, from a sweep
table made by hand: 12 cases over the joint count, the minimum link and the
joint range, one of them infeasible and some not buildable."""

from __future__ import annotations

import itertools

import matplotlib
import numpy as np
import pandas as pd
import pytest

from _figures import legend, png
from spinedesign.sweep.plots import (build_error_vs_joints, build_heatmap, build_pareto, error_vs_joints, heatmap,
                                     pareto, pareto_front, write_plots)

AXES = ["constraints.max_joints", "constraints.min_link_mm", "constraints.joint_range_deg"]
COUNTS = (1, 2, 3)
RANGES = ((-3.0, 17.0), (-5.0, 20.0))


def _rms(n: int, link: float, lo: float) -> float:
    return round(10.0 / n + link / 100.0 - (0.5 if lo == -5.0 else 0.0), 4)


@pytest.fixture(scope="module")
def table() -> pd.DataFrame:
    """The columns and dtypes of ``sweep_table``; case (3 joints, 100 mm, -5..20 deg) is infeasible."""
    rows = []
    for (lo, hi), link, m in itertools.product(RANGES, (80.0, 100.0), COUNTS):
        ok = not (m == 3 and link == 100.0 and lo == -5.0)
        row = {"case": f"c{len(rows)}", "max_joints": m, "min_link_mm": link, "joint_lo_deg": lo,
               "joint_hi_deg": hi, "mode": "paper", "status": "ok" if ok else "infeasible",
               "reason": "" if ok else "fits at most 2 joints"}
        if ok:
            row.update(joints="+".join("ABC"[:m]), n_joints=m, rms_mm=_rms(m, link, lo), max_mm=3 * _rms(m, link, lo),
                       buildable=not (m == 3 and link == 80.0), cost_eur=100.0 + 40.0 * m + link / 10.0)
            for n in range(1, m + 1):
                row[f"rms_mm_at_{n}"] = _rms(n, link, lo)
                row[f"joints_at_{n}"] = "+".join("ABC"[:n])
        rows.append(row)
    out = pd.DataFrame(rows)
    for column, dtype in (("n_joints", "Int64"), ("max_joints", "Int64"), ("buildable", "boolean")):
        out[column] = out[column].astype(dtype)
    return out




def test_writers_save_the_built_figures(table, tmp_path):
    assert error_vs_joints(table, AXES, tmp_path / "e.png").read_bytes() == png(build_error_vs_joints(table, AXES))
    assert pareto(table, tmp_path / "p.png").read_bytes() == png(build_pareto(table))
    assert heatmap(table, AXES, tmp_path / "h.png").read_bytes() == png(build_heatmap(table, AXES))
    (tmp_path / "all").mkdir()
    written = write_plots(tmp_path / "all", table, AXES)
    assert [p.name for p in written] == ["error_vs_joints.png", "pareto.png", "heatmap.png"]


def test_error_vs_joints_has_one_line_per_constraint_set(table):
    fig = build_error_vs_joints(table, AXES)
    [ax] = fig.axes
    assert ax.get_xlabel() == "number of movable joints"
    assert ax.get_ylabel() == "best RMS marker error (mm)"
    assert ax.get_title() == "Error vs joint count, one line per constraint set"
    assert list(ax.get_xticks()) == list(COUNTS)
    lines = ax.get_lines()
    sets = [(lo, hi, link) for (lo, hi), link in itertools.product(RANGES, (80.0, 100.0))]
    assert len(lines) == len(sets)  # joint counts are not sets: their cases share a line
    for line, (lo, hi, link) in zip(lines, sets):
        assert list(line.get_xdata()) == list(COUNTS)
        # The case with the most joint counts; the infeasible 3-joint case leaves a gap.
        want = [_rms(n, link, lo) if not (n == 3 and link == 100.0 and lo == -5.0) else np.nan for n in COUNTS]
        np.testing.assert_array_equal(line.get_ydata(), want)
        assert line.get_label() == f"min_link_mm {link:g}, joint_lo_deg {lo:g}, joint_hi_deg {hi:g}"
    assert legend(ax) == [line.get_label() for line in lines]
    viridis = matplotlib.colormaps["viridis"]
    assert lines[0].get_color() == viridis(0.0) and lines[-1].get_color() == viridis(1.0)


def test_error_vs_joints_without_sets_is_one_line(table):
    one = table[(table.min_link_mm == 80.0) & (table.joint_lo_deg == -3.0)]
    [ax] = build_error_vs_joints(one, ["constraints.max_joints"]).axes
    [line] = ax.get_lines()
    assert line.get_label() == "all cases"
    assert list(line.get_ydata()) == [_rms(n, 80.0, -3.0) for n in COUNTS]


def test_heatmap_of_the_two_widest_settings(table):
    fig = build_heatmap(table, AXES)
    ax, bar = fig.axes  # the map and its colour bar
    assert bar.get_ylabel() == "chosen design's RMS (mm)"
    # max_joints (3 values) across, min_link_mm (2) up; the joint range at its last value.
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("max_joints", "min_link_mm")
    assert ax.get_title() == "Chosen design (joints, RMS mm)\njoint range -5..20 deg"
    assert [t.get_text() for t in ax.get_xticklabels()] == ["1", "2", "3"]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["80.0", "100.0"]
    [image] = ax.get_images()
    grid = np.ma.filled(image.get_array().astype(float), np.nan)
    want = np.array([[_rms(m, link, -5.0) for m in COUNTS] for link in (80.0, 100.0)])
    want[1, 2] = np.nan  # infeasible
    np.testing.assert_array_equal(grid, want)
    cells = [t.get_text() for t in ax.texts]
    assert cells == [f"{m}j\n{_rms(m, 80.0, -5.0):.1f}" for m in COUNTS] + \
        [f"{m}j\n{_rms(m, 100.0, -5.0):.1f}" for m in (1, 2)] + ["infeasible"]
    assert [t.get_color() for t in ax.texts] == ["w"] * 5 + ["k"]


def test_heatmap_over_the_joint_range(table):
    two = table[table.max_joints == 2]
    ax, _ = build_heatmap(two, AXES[1:]).axes
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("min_link_mm", "joint range (deg)")
    assert [t.get_text() for t in ax.get_yticklabels()] == ["-3..17", "-5..20"]
    assert ax.get_title() == "Chosen design (joints, RMS mm)"


def test_no_heatmap_with_one_setting(table, tmp_path):
    one = table[(table.min_link_mm == 80.0) & (table.joint_lo_deg == -3.0)]
    assert build_heatmap(one, AXES) is None
    assert heatmap(one, AXES, tmp_path / "h.png") is None and not (tmp_path / "h.png").exists()
    assert [p.name for p in write_plots(tmp_path, one, AXES)] == ["error_vs_joints.png", "pareto.png"]


def test_pareto_panels(table):
    fig = build_pareto(table)
    left, right = fig.axes
    assert fig.get_suptitle() == "Error against joints and cost"
    assert (left.get_xlabel(), left.get_ylabel()) == ("number of movable joints", "RMS marker error (mm)")
    assert (right.get_xlabel(), right.get_ylabel()) == ("parts cost (EUR)", "chosen design's RMS (mm)")
    ok = table[table.status == "ok"]
    # Left: every ok case's best RMS at each of its joint counts, and their front.
    [every] = left.collections
    pts = np.array([(n, r[f"rms_mm_at_{n}"]) for _, r in ok.iterrows() for n in COUNTS
                    if np.isfinite(r.get(f"rms_mm_at_{n}", np.nan))])
    np.testing.assert_array_equal(every.get_offsets(), pts)
    [front] = left.get_lines()
    np.testing.assert_array_equal(front.get_xydata(), pts[pareto_front(pts)])
    assert list(front.get_xdata()) == list(COUNTS)  # more joints always help here
    assert sorted(legend(left)) == sorted(["best per count, each case", "Pareto front"])
    # Right: the chosen designs by cost, buildable or not, and their front.
    buildable, short = right.collections
    cost = ok[["cost_eur", "rms_mm"]].to_numpy(float)
    good = ok["buildable"].to_numpy(bool)
    np.testing.assert_array_equal(buildable.get_offsets(), cost[good])
    np.testing.assert_array_equal(short.get_offsets(), cost[~good])
    assert len(short.get_offsets()) == 2
    [cost_front] = right.get_lines()
    np.testing.assert_array_equal(cost_front.get_xydata(), cost[pareto_front(cost)])
    assert sorted(legend(right)) == sorted(["buildable", "catalogue falls short", "Pareto front"])


def test_pareto_with_every_case_buildable(table):
    built = table.assign(buildable=pd.array([True] * len(table), dtype="boolean"))
    _, right = build_pareto(built).axes
    [buildable] = right.collections
    assert len(buildable.get_offsets()) == int((table.status == "ok").sum())
