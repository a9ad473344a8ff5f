"""The spec sheet's plots (spinedesign.outputs.sheet) by their content: the
figures the sheet saves, inspected artist by artist, for a design-mode and a
paper-mode design of the bundled study."""

from __future__ import annotations

import json

import numpy as np
import pytest
from matplotlib.figure import Figure

from _figures import legend, png
from spinedesign.outputs.sheet import (PLOT_FILES, build_angles_figure, build_error_figure, build_figures,
                                       build_robot_figure, build_spec, build_torque_figure)
from spinedesign.robot.description import load_design
from spinedesign.robot.sizing import size_robot

pytestmark = pytest.mark.slow  # every test uses the bundled study's designs (conftest: made, paper_made)

pytestmark = pytest.mark.slow  # every test uses the bundled study's designs (conftest: made, paper_made)


@pytest.fixture(scope="module", params=["made", "paper_made"])
def design(request):
    """(folder, robot, sizing) of the design-mode and the paper-mode design."""
    folder = request.getfixturevalue(request.param)
    robot = load_design(folder / "design.json")
    return folder, robot, size_robot(robot)




def test_the_written_plots_are_the_built_figures(design):
    folder, robot, sizing = design
    figures = build_figures(robot, sizing)
    assert all(isinstance(f, Figure) for f in figures)
    pngs = [png(f) for f in figures]
    assert build_spec(robot, sizing).plots == dict(zip(PLOT_FILES, pngs))
    for name, written in zip(PLOT_FILES, pngs):
        assert (folder / name).read_bytes() == written, name


def test_error_curve_points_are_the_best_rms_per_joint_count(design):
    folder, robot, _ = design
    rec = json.loads((folder / "design.json").read_text())
    best = sorted((int(k), v["rms_mm"]) for k, v in rec["best"].items())
    counts, rms = [k for k, _ in best], [r for _, r in best]
    fig = build_error_figure(robot.record)
    [ax] = fig.axes
    assert ax.get_xlabel() == "number of movable joints"
    assert ax.get_ylabel() == "RMS marker error (mm)"
    curve, tolerance, chosen = ax.get_lines()
    assert list(curve.get_xdata()) == counts
    assert list(curve.get_ydata()) == rms
    assert (curve.get_marker(), curve.get_linestyle()) == ("o", "-")
    tol = rec["choice"]["tolerance_pct"]
    assert list(tolerance.get_ydata()) == [pytest.approx(rms[-1] * (1 + tol / 100))] * 2
    assert tolerance.get_linestyle() == "--"
    assert list(chosen.get_xdata()) == [rec["n_joints"]] and list(chosen.get_ydata()) == [rec["rms_mm"]]
    assert chosen.get_marker() == "*"
    assert rec["rms_mm"] == rec["best"][str(rec["n_joints"])]["rms_mm"]
    assert list(ax.get_xticks()) == counts
    assert legend(ax) == ["best structure", f"{tol:g} % above the best at the most joints", "design"]


def test_error_curve_without_a_table_or_tolerance():
    rec = {"best": {"1": {"joints": "A", "rms_mm": 9.0, "max_mm": 20.0},
                    "2": {"joints": "A+B", "rms_mm": 4.0, "max_mm": 10.0}}, "n_joints": 2, "rms_mm": 4.0}
    [ax] = build_error_figure(rec).axes
    assert len(ax.get_lines()) == 2  # no tolerance line without a tolerance
    assert legend(ax) == ["best structure", "design"]
    [ax] = build_error_figure({"best": {}, "n_joints": 3, "rms_mm": 2.5}).axes
    [chosen] = ax.get_lines()
    assert (list(chosen.get_xdata()), list(chosen.get_ydata())) == ([3], [2.5])


def test_robot_plot_shows_rest_and_extreme_postures(design):
    _, robot, _ = design
    fig = build_robot_figure(robot)
    [ax] = fig.axes
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x forward (mm)", "y up (mm)")
    assert ax.get_aspect() == 1.0
    lines = ax.get_lines()
    assert len(lines) == 3 * 3  # per posture: the link chain, the markers, the joints
    chains, markers, joints = lines[0::3], lines[1::3], lines[2::3]
    assert [c.get_label() for c in chains] == ["links, rest", "links, most forward", "links, most backward"]
    assert legend(ax) == [c.get_label() for c in chains]
    assert [c.get_color() for c in chains] == ["k", "C3", "C0"]
    rest = np.zeros((1, robot.n_joints))
    centres_mm = robot.joint_positions(rest)[0] * 1000
    np.testing.assert_allclose(joints[0].get_xydata(), centres_mm)
    np.testing.assert_allclose(markers[0].get_xydata(), robot.marker_positions(rest)[0] * 1000)
    np.testing.assert_allclose(chains[0].get_xydata()[0], [0.0, 0.0])  # the chain starts at the base marker
    np.testing.assert_allclose(chains[0].get_xydata()[1:-1], centres_mm)
    assert all(len(m.get_xdata()) == len(robot.marker_names) for m in markers)
    # The most forward posture leans further forward (top marker x) than the most backward one.
    assert markers[1].get_xdata()[-1] >= markers[2].get_xdata()[-1]
    assert [t.get_text() for t in ax.texts] == [f"J{j + 1}" for j in range(robot.n_joints)]
    np.testing.assert_allclose([t.xy for t in ax.texts], robot.centres * 1000)


def test_angle_panels_replay_every_trial(design):
    _, robot, _ = design
    n = robot.n_joints
    fig = build_angles_figure(robot)
    assert len(fig.axes) == n
    assert [ax.get_ylabel() for ax in fig.axes] == [f"J{j + 1} (deg)" for j in range(n)]
    assert fig.axes[-1].get_xlabel() == "time over the trials, one after another (s)"
    for j, ax in enumerate(fig.axes):
        lines = ax.get_lines()
        assert len(lines) == 2 * len(robot.motions)  # one curve and one separator per trial
        curves = [line for line in lines if line.get_color() == "C0"]
        assert len(curves) == len(robot.motions)
        offset = 0.0
        for m, curve in zip(robot.motions, curves):
            np.testing.assert_allclose(curve.get_ydata(), np.rad2deg(m.q[:, j]))
            np.testing.assert_allclose(curve.get_xdata(), offset + m.time_s)
            offset = offset + m.time_s[-1] + 0.5
        [band] = ax.patches  # the allowed range
        lo, hi = np.rad2deg(robot.allowed_rad[j])
        assert band.get_y() == pytest.approx(lo) and band.get_height() == pytest.approx(hi - lo)


def test_torque_panels_against_capacity(design):
    _, robot, sizing = design
    fig = build_torque_figure(robot, sizing)
    assert len(fig.axes) == robot.n_joints
    assert [ax.get_ylabel() for ax in fig.axes] == [f"{s.joint} (N m)" for s in sizing.joints]
    assert fig.axes[-1].get_xlabel() == "fitted frame (all trials)"
    sf = sizing.hardware.safety_factor
    for j, (ax, s) in enumerate(zip(fig.axes, sizing.joints)):
        demand, flexion, extension = ax.get_lines()
        np.testing.assert_allclose(demand.get_xdata(), np.arange(len(sizing.gravity_nm)))
        np.testing.assert_allclose(demand.get_ydata(), -sizing.gravity_nm[:, j])
        assert flexion.get_ydata()[0] == pytest.approx(s.force_available_n[0] * s.lever_arm_m / sf)
        assert extension.get_ydata()[0] == pytest.approx(-s.force_available_n[1] * s.lever_arm_m / sf)
        assert flexion.get_ydata()[0] > 0 > extension.get_ydata()[0]
    assert legend(fig.axes[0]) == ["gravity demand", "flexion capacity / SF", "extension capacity / SF"]
    assert all(ax.get_legend() is None for ax in fig.axes[1:])
