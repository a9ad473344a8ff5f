"""The 3D pictures of spinedesign.outputs.spatial_views by their content: the
three views (which coordinates each panel shows, which way they run, one
scale for all), the error against actuated axes, and the views GIF."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.figure import Figure
from PIL import Image

from _figures import legend
from spinedesign.outputs.animations import resample_frames
from spinedesign.outputs.spatial_views import (VIEW_TITLES, axis_error_figure, view_limits, views_figure,
                                               write_views_animation)

RATE_HZ = 20.0
N_SPINE = 5
RIGHT, LEFT = N_SPINE, N_SPINE + 1  # the attached points: right and left shoulder


@pytest.fixture(scope="module")
def body():
    """A spine bending forward, to the right and twisting over 1 s at 20 Hz:
    measured and robot (21, 7, 3) (5 spine points, then a right and a left
    shoulder), joints (21, 2, 3), links (21, 4, 3), metres; x, y and z all
    differ, so a swapped coordinate shows."""
    t = np.arange(21) / RATE_HZ
    s = np.sin(np.pi * t)[:, None]
    h = np.linspace(0.0, 0.4, N_SPINE)[None, :]
    spine = np.stack([0.3 * h**2 * s + 0.01, h + 0.1 + 0.0 * s, 0.2 * h**2 * s - 0.02], axis=2)
    top = spine[:, -2]
    yaw = 0.3 * s[:, 0]  # twist of the shoulders about up
    across = np.stack([-np.sin(yaw), np.zeros_like(yaw), np.cos(yaw)], axis=1) * 0.15
    robot = np.concatenate([spine, (top + across)[:, None], (top - across)[:, None]], axis=1)
    joints = spine[:, [1, 3]]
    links = np.concatenate([spine[:, :1], joints, spine[:, -1:]], axis=1)
    measured = robot + 0.002 * np.random.default_rng(3).standard_normal(robot.shape)
    measured[4, 2] = np.nan  # an occluded marker
    return measured, robot, joints, links


def _line(ax, gid: str):
    [line] = [ln for ln in ax.get_lines() if ln.get_gid() == gid]
    return line


def _screen(ax, across: float, up: float) -> np.ndarray:
    """Where data (mm) of ``ax`` land on the canvas (pixels, x right, y up)."""
    return ax.transData.transform((across, up))


# --- the three views ------------------------------------------------------------


def test_three_panels_with_the_documented_titles_and_labels(body):
    measured, robot, joints, links = body
    fig = views_figure(measured, robot, joints, [0, 10], title="S01 twist", links=links, n_spine=N_SPINE)
    assert isinstance(fig, Figure)
    side, front, above = fig.axes
    assert tuple(ax.get_title() for ax in fig.axes) == VIEW_TITLES
    assert "side" in side.get_title() and "subject's right" in side.get_title()
    assert "front" in front.get_title() and "subject's right on the left" in front.get_title()
    assert "above" in above.get_title() and "forward down" in above.get_title()
    lateral = "z lateral (mm), subject's right to the left"
    assert [ax.get_xlabel() for ax in fig.axes] == ["x forward (mm)", lateral, lateral]
    assert [ax.get_ylabel() for ax in fig.axes] == ["y up (mm)", "y up (mm)", "x forward (mm), pointing down"]
    assert fig.get_suptitle() == "S01 twist"
    assert legend(above)[:2] == ["links", "robot spine"]
    assert above.get_legend().get_title().get_text().startswith("frames 0, 10")


def test_side_panel_holds_x_and_y_in_mm(body):
    measured, robot, joints, links = body
    fig = views_figure(measured, robot, joints, [3, 4, 12], links=links, n_spine=N_SPINE)
    side = fig.axes[0]
    assert [ln.get_gid() for ln in side.get_lines()][:5] == ["links 3", "robot 3", "attached 3", "joints 3",
                                                              "measured 3"]
    for f in (3, 4, 12):
        for gid, pts in ((f"robot {f}", robot[f, :N_SPINE]), (f"attached {f}", robot[f, N_SPINE:]),
                         (f"joints {f}", joints[f]), (f"links {f}", links[f]), (f"measured {f}", measured[f])):
            line = _line(side, gid)
            np.testing.assert_allclose(line.get_xdata(), pts[:, 0] * 1000.0)
            np.testing.assert_allclose(line.get_ydata(), pts[:, 1] * 1000.0)
    assert np.isnan(_line(side, "measured 4").get_xdata()[2])  # the occluded marker is left out
    assert side.get_xlim()[0] < side.get_xlim()[1] and side.get_ylim()[0] < side.get_ylim()[1]  # not flipped


def test_front_panel_puts_the_subjects_right_on_the_left(body):
    measured, robot, joints, _ = body
    fig = views_figure(measured, robot, joints, [10], n_spine=N_SPINE)
    front = fig.axes[1]
    attached = _line(front, "attached 10")
    np.testing.assert_allclose(attached.get_xdata(), robot[10, N_SPINE:, 2] * 1000.0)  # body z in mm ...
    np.testing.assert_allclose(attached.get_ydata(), robot[10, N_SPINE:, 1] * 1000.0)
    assert front.xaxis_inverted() and not front.yaxis_inverted()  # ... on an axis running right to left
    fig.canvas.draw()
    right = _screen(front, *attached.get_xydata()[0])
    left = _screen(front, *attached.get_xydata()[1])
    assert robot[10, RIGHT, 2] > robot[10, LEFT, 2]
    assert right[0] < left[0]  # the subject's right shoulder on the viewer's left
    top, base = _line(front, "robot 10").get_xydata()[[-1, 0]]
    assert _screen(front, *top)[1] > _screen(front, *base)[1]  # up is up


def test_above_panel_is_a_view_from_above(body):
    """Lateral as in the front view, forward down: right x forward = up, not its mirror image."""
    measured, robot, joints, _ = body
    fig = views_figure(measured, robot, joints, [10], n_spine=N_SPINE)
    above = fig.axes[2]
    spine = _line(above, "robot 10")
    np.testing.assert_allclose(spine.get_xdata(), robot[10, :N_SPINE, 2] * 1000.0)
    np.testing.assert_allclose(spine.get_ydata(), robot[10, :N_SPINE, 0] * 1000.0)
    assert above.xaxis_inverted() and above.yaxis_inverted()
    fig.canvas.draw()
    origin = _screen(above, 0.0, 0.0)
    right = _screen(above, 100.0, 0.0) - origin  # 100 mm to the subject's right (z)
    forward = _screen(above, 0.0, 100.0) - origin  # 100 mm forward (x)
    assert right[0] < 0 and forward[1] < 0
    assert right[0] * forward[1] - right[1] * forward[0] > 0  # screen(right) x screen(forward) = out of the page


def test_all_views_share_one_scale(body):
    measured, robot, joints, links = body
    frames = [0, 10, 20]
    fig = views_figure(measured, robot, joints, frames, links=links, n_spine=N_SPINE)
    limits = view_limits(measured[frames], robot[frames], joints[frames], links[frames])
    spans = {round(hi - lo, 9) for lo, hi in limits}
    assert len(spans) == 1
    side, front, above = fig.axes
    assert side.get_xlim() == limits[0] and side.get_ylim() == limits[1]
    assert front.get_xlim() == limits[2][::-1] and front.get_ylim() == limits[1]
    assert above.get_xlim() == limits[2][::-1] and above.get_ylim() == limits[0][::-1]
    fig.canvas.draw()
    boxes = [ax.get_window_extent() for ax in fig.axes]
    for ax in fig.axes:
        assert ax.get_aspect() == 1.0
    assert max(b.width for b in boxes) - min(b.width for b in boxes) < 1.0  # pixels
    assert max(b.height for b in boxes) - min(b.height for b in boxes) < 1.0
    assert abs(boxes[0].width - boxes[0].height) < 1.0


def test_view_limits_centre_each_coordinate_with_one_span():
    pts = np.array([[[0.0, 0.0, 0.0], [0.1, 0.5, -0.04]]])
    (x, y, z) = view_limits(pts, margin_mm=10.0)
    assert y == (-10.0, 510.0)
    assert x == (50.0 - 260.0, 50.0 + 260.0) and z == (-20.0 - 260.0, -20.0 + 260.0)
    with pytest.raises(ValueError, match="arrays"):
        view_limits(np.full((1, 2, 3), np.nan))


def test_without_links_or_n_spine_every_point_is_spine(body):
    measured, robot, joints, _ = body
    fig = views_figure(measured, robot, joints, [5])
    assert [ln.get_gid() for ln in fig.axes[0].get_lines()] == ["robot 5", "joints 5", "measured 5"]
    np.testing.assert_allclose(_line(fig.axes[0], "robot 5").get_xdata(), robot[5, :, 0] * 1000.0)
    assert fig.get_suptitle() == ""
    assert fig.axes[2].get_legend().get_title().get_text() == "frame 5"


def test_a_dollar_in_a_title_is_text(body):
    measured, robot, joints, _ = body
    fig = views_figure(measured, robot, joints, [0], title=r"a$\frac{$")
    assert fig.get_suptitle() == r"a\$\frac{\$"
    fig.canvas.draw()  # as mathtext it would not parse


def _bad_views(body, **change):
    measured, robot, joints, links = body
    args = dict(measured=measured, robot=robot, joints=joints, frames=[0, 1], links=links, n_spine=N_SPINE)
    args.update(change)
    views_figure(**args)


@pytest.mark.parametrize("name,change", [
    ("measured", lambda m, r, j, l: dict(measured=m[..., :2])),
    ("measured", lambda m, r, j, l: dict(measured=m[:, :3])),
    ("measured", lambda m, r, j, l: dict(measured=np.where(np.isnan(m), np.inf, m))),
    ("robot", lambda m, r, j, l: dict(robot=r[0])),
    ("robot", lambda m, r, j, l: dict(robot=np.where(np.arange(3) == 1, np.nan, r))),
    ("joints", lambda m, r, j, l: dict(joints=j[:-1])),
    ("joints", lambda m, r, j, l: dict(joints=j[..., :2])),
    ("links", lambda m, r, j, l: dict(links=l[:, :, :2])),
    ("links", lambda m, r, j, l: dict(links=l[:3])),
    ("frames", lambda m, r, j, l: dict(frames=[])),
    ("frames", lambda m, r, j, l: dict(frames=[0, 21])),
    ("frames", lambda m, r, j, l: dict(frames=[-1])),
    ("frames", lambda m, r, j, l: dict(frames=[1.5])),
    ("n_spine", lambda m, r, j, l: dict(n_spine=0)),
    ("n_spine", lambda m, r, j, l: dict(n_spine=8)),
])
def test_bad_inputs_name_the_argument(body, name, change):
    with pytest.raises(ValueError, match=rf"^{name}: "):
        _bad_views(body, **change(*body))


def test_nan_in_robot_names_the_sample(body):
    measured, robot, joints, _ = body
    robot = robot.copy()
    robot[7, 3, 1] = np.nan
    with pytest.raises(ValueError, match=r"^robot: NaN or infinite value at frame 7, point 3"):
        views_figure(measured, robot, joints, [0])


# --- the error against actuated axes --------------------------------------------

POINTS = [(1, 30.0, "fitted"), (1, 42.0, "fitted"), (2, 12.0, "fitted"), (2, 9.0, "bound"), (3, 6.5, "fitted"),
          (3, 5.0, "bound"), (5, 2.2, "fitted")]
BEST = {3: 6.5, 1: 30.0, 2: 12.0, 5: 2.2}


def test_axis_error_figure_draws_the_best_line_and_integer_ticks():
    fig = axis_error_figure(POINTS, BEST, (3, 6.5, "SACR:flex+L3:flex,lat"))
    [ax] = fig.axes
    best = _line(ax, "best")
    np.testing.assert_array_equal(best.get_xdata(), [1, 2, 3, 5])
    np.testing.assert_array_equal(best.get_ydata(), [30.0, 12.0, 6.5, 2.2])
    np.testing.assert_array_equal(ax.get_xticks(), [1, 2, 3, 4, 5])
    assert all(float(t).is_integer() for t in ax.get_xticks())
    chosen = _line(ax, "chosen")
    assert (list(chosen.get_xdata()), list(chosen.get_ydata()), chosen.get_marker()) == ([3], [6.5], "*")
    assert ax.get_xlabel() == "number of actuated axes" and ax.get_ylabel() == "RMS marker error (mm)"
    assert ax.get_title() == "Error against actuated axes" and ax.get_yscale() == "log"
    assert legend(ax) == ["fitted structures", "lower bounds (at least)", "best per axis count",
                          "design: SACR:flex+L3:flex,lat"]


def test_axis_error_points_by_role():
    fig = axis_error_figure(POINTS, BEST, (3, 6.5, "x"), title="3D: subject S01")
    [ax] = fig.axes
    fitted, bound = ax.collections
    fitted_xy, bound_xy = fitted.get_offsets(), bound.get_offsets()
    np.testing.assert_allclose(fitted_xy[:, 1], [30.0, 42.0, 12.0, 6.5, 2.2])
    np.testing.assert_allclose(bound_xy[:, 1], [9.0, 5.0])
    # one count's points, of either role, spread over n +- 0.2 in the order given
    np.testing.assert_allclose(fitted_xy[:, 0], [0.8, 1.2, 1.8, 2.8, 5.0])
    np.testing.assert_allclose(bound_xy[:, 0], [2.2, 3.2])
    assert bound.get_facecolor().size == 0 or np.all(bound.get_facecolor()[:, 3] == 0)  # hollow
    assert ax.get_title() == "3D: subject S01"


def test_axis_error_with_a_zero_error_is_linear_and_without_points_is_the_line():
    fig = axis_error_figure([], {0: 0.0, 1: 3.0}, (1, 3.0, "one"))
    [ax] = fig.axes
    assert ax.get_yscale() == "linear" and len(ax.collections) == 0
    np.testing.assert_array_equal(ax.get_xticks(), [0, 1])
    fig.canvas.draw()


@pytest.mark.parametrize("name,args", [
    ("points", ([(1, 3.0, "guess")], BEST, (1, 3.0, "a"))),
    ("points", ([(1, 3.0)], BEST, (1, 3.0, "a"))),
    ("points", ([(1.5, 3.0, "fitted")], BEST, (1, 3.0, "a"))),
    ("points", ([(1, float("nan"), "bound")], BEST, (1, 3.0, "a"))),
    ("points", ([(1, -1.0, "fitted")], BEST, (1, 3.0, "a"))),
    ("best", (POINTS, {}, (1, 3.0, "a"))),
    ("best", (POINTS, {1: float("inf")}, (1, 3.0, "a"))),
    ("best", (POINTS, {-1: 2.0}, (1, 3.0, "a"))),
    ("chosen", (POINTS, BEST, (1, 3.0))),
    ("chosen", (POINTS, BEST, (True, 3.0, "a"))),
])
def test_axis_error_bad_inputs_name_the_argument(name, args):
    with pytest.raises(ValueError, match=rf"^{name}"):
        axis_error_figure(*args)


# --- the animation --------------------------------------------------------------


def test_views_gif_is_written_atomically(body, tmp_path):
    measured, robot, joints, links = body
    out = write_views_animation(tmp_path / "views.gif", measured, robot, joints, RATE_HZ, fps=10.0,
                                n_spine=N_SPINE, dpi=40, title="S01", links=links)
    assert out == tmp_path / "views.gif"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["views.gif"]  # no temporary file left
    with Image.open(out) as im:
        assert im.format == "GIF"
        assert im.n_frames == len(resample_frames(len(robot), RATE_HZ, 10.0)) > 1  # the clock changes each frame
        assert im.size == (int(9.6 * 40), int(3.9 * 40))
        im.seek(0)
        first = np.asarray(im.convert("RGB")).astype(int)
        im.seek(im.n_frames // 2)
        middle = np.asarray(im.convert("RGB")).astype(int)
    assert (np.abs(first - middle).max(axis=2) > 40).any()  # the spine moved


@pytest.mark.parametrize("name,call", [
    ("path", lambda d, m, r, j: write_views_animation(d / "v.mp4", m, r, j, RATE_HZ)),
    ("robot", lambda d, m, r, j: write_views_animation(d / "v.gif", m, r[..., :2], j, RATE_HZ)),
    ("rate_hz", lambda d, m, r, j: write_views_animation(d / "v.gif", m, r, j, 0.0)),
    ("fps", lambda d, m, r, j: write_views_animation(d / "v.gif", m, r, j, RATE_HZ, fps=-1.0)),
    ("n_spine", lambda d, m, r, j: write_views_animation(d / "v.gif", m, r, j, RATE_HZ, n_spine=0)),
    ("dpi", lambda d, m, r, j: write_views_animation(d / "v.gif", m, r, j, RATE_HZ, dpi=0)),
])
def test_views_gif_bad_inputs(body, tmp_path, name, call):
    measured, robot, joints, _ = body
    with pytest.raises(ValueError, match=rf"^{name}: "):
        call(tmp_path, measured, robot, joints)
    assert list(tmp_path.iterdir()) == []
