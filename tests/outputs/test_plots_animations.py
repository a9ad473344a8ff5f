"""The pictures of spinedesign.outputs.animations by their content: the
comparison and stimulus figures the animations are frames of, the
stroboscope, and the GIFs' shared palette."""

from __future__ import annotations

import io

import numpy as np
import pytest
from matplotlib.figure import Figure
from PIL import Image

from _figures import legend
from spinedesign.outputs import animations as animate
from spinedesign.outputs.animations import (build_comparison, build_stimulus, build_stroboscope, resample_frames,
                                            shared_limits, write_stimulus, write_stroboscope)

RATE_HZ = 100.0


@pytest.fixture(scope="module")
def chain():
    """A 2-link chain bending forward over 1 s: measured (T, 6, 2), robot (T, 6, 2),
    joints (T, 2, 2) and links (T, 4, 2) (base, joints, top), metres."""
    t = np.arange(101) / RATE_HZ
    q = np.deg2rad(20.0) * np.sin(np.pi * t)[:, None] * np.ones(2)
    phi = np.cumsum(q, axis=1)
    unit = np.stack([np.sin(phi), np.cos(phi)], axis=2)  # (T, 2, 2) link directions
    joints = np.zeros((len(t), 2, 2))
    joints[:, 1] = 0.2 * unit[:, 0]
    robot = np.concatenate([joints[:, a:a + 1] + d * unit[:, a:a + 1] for a in range(2) for d in (0.07, 0.14, 0.2)],
                           axis=1)
    measured = robot + 0.003 * np.random.default_rng(1).standard_normal(robot.shape)
    links = np.concatenate([np.zeros((len(t), 1, 2)), joints, robot[:, -1:]], axis=1)
    return measured, robot, joints, links


def _mm(xy: np.ndarray, i: int) -> np.ndarray:
    return xy[i] * 1000.0



# --- the comparison animation (paper Fig. 9) --------------------------------------


def test_comparison_frame_shows_both_panels(chain):
    measured, robot, joints, links = chain
    fig = build_comparison(measured, robot, joints, RATE_HZ, frame=37, title="S01_bow", links=links)
    assert isinstance(fig, Figure)
    assert tuple(fig.get_size_inches()) == animate.COMPARISON_SIZE_IN
    left, right = fig.axes
    assert (left.get_title(), right.get_title()) == ("measured", "robot")
    assert [ax.get_xlabel() for ax in fig.axes] == ["x forward (mm)"] * 2
    assert (left.get_ylabel(), right.get_ylabel()) == ("y up (mm)", "")
    assert fig.get_suptitle() == "S01_bow"
    (xlim, ylim) = shared_limits(measured, robot, joints, links)
    for ax in fig.axes:
        assert ax.get_xlim() == xlim and ax.get_ylim() == ylim
        assert ax.get_aspect() == 1.0
    [meas] = left.get_lines()
    np.testing.assert_allclose(meas.get_xydata(), _mm(measured, 37))
    assert (meas.get_color(), meas.get_marker()) == ("k", "o")
    skeleton, markers, centres = right.get_lines()
    np.testing.assert_allclose(skeleton.get_xydata(), _mm(links, 37))
    np.testing.assert_allclose(markers.get_xydata(), _mm(robot, 37))
    np.testing.assert_allclose(centres.get_xydata(), _mm(joints, 37))
    assert (markers.get_color(), centres.get_markeredgecolor(), centres.get_linestyle()) == ("tab:blue", "r", "None")
    assert fig.texts[-1].get_text() == "t = 0.37 s"


def test_comparison_frame_without_links_or_title(chain):
    measured, robot, joints, _ = chain
    fig = build_comparison(measured, robot, joints, RATE_HZ)
    skeleton, _, _ = fig.axes[1].get_lines()
    assert len(skeleton.get_xdata()) == 0  # no skeleton given: its line stays empty
    assert fig.get_suptitle() == ""
    assert [t.get_text() for t in fig.texts] == ["t = 0.00 s"]
    assert fig.axes[0].get_xlim() == shared_limits(measured, robot, joints)[0]


def test_a_dollar_in_a_title_is_text(chain):
    measured, robot, joints, _ = chain
    fig = build_comparison(measured, robot, joints, RATE_HZ, title=r"a$\frac{$")
    assert fig.get_suptitle() == r"a\$\frac{\$"  # escaped: drawn as it reads
    fig.canvas.draw()  # as mathtext it would not parse


def test_comparison_frames_are_the_gif_frames(chain, tmp_path):
    """Each GIF frame is the built figure at the resampled recording frame."""
    measured, robot, joints, links = chain
    out = animate.write_comparison(tmp_path / "c.gif", measured, robot, joints, RATE_HZ, fps=10.0, dpi=40,
                                   links=links)
    index = resample_frames(len(robot), RATE_HZ, 10.0)
    with Image.open(out) as im:
        assert im.n_frames == len(index)
        for k in (0, 4, len(index) - 1):
            im.seek(k)
            frame = np.asarray(im.convert("RGB")).astype(int)
            fig = build_comparison(measured, robot, joints, RATE_HZ, frame=int(index[k]), links=links)
            fig.set_dpi(40)
            fig.canvas.draw()
            full = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)
            assert full.shape == frame.shape
            assert (np.abs(full - frame).max(axis=2) > 40).mean() < 0.01  # anti-aliased edges and palette only


@pytest.mark.parametrize("frame", [-1, 101])
def test_frame_out_of_range(chain, frame):
    measured, robot, joints, _ = chain
    with pytest.raises(ValueError, match="frame"):
        build_comparison(measured, robot, joints, RATE_HZ, frame=frame)
    with pytest.raises(ValueError, match="frame"):
        build_stimulus(robot, frame=frame)


# --- the stimulus ---------------------------------------------------------------


def test_stimulus_is_one_line_and_nothing_else(chain):
    measured, robot, _, _ = chain
    limits = ((-100.0, 200.0), (-50.0, 450.0))
    fig = build_stimulus(measured, frame=50, limits=limits)
    assert tuple(fig.get_size_inches()) == animate.STIMULUS_SIZE_IN
    [ax] = fig.axes
    assert not ax.axison
    assert (ax.get_xlim(), ax.get_ylim()) == limits
    [line] = ax.get_lines()
    np.testing.assert_allclose(line.get_xydata(), _mm(measured, 50))
    assert (line.get_color(), line.get_marker()) == ("k", "o")
    assert len(fig.texts) == len(ax.texts) == 0 and ax.get_title() == "" and ax.get_legend() is None
    default = build_stimulus(robot)
    assert (default.axes[0].get_xlim(), default.axes[0].get_ylim()) == shared_limits(robot)


def test_stimulus_gifs_of_two_motions_differ_only_in_the_line(chain, tmp_path):
    measured, robot, _, _ = chain
    limits = shared_limits(measured, robot)
    a = write_stimulus(tmp_path / "a.gif", measured[:11], RATE_HZ, fps=10.0, limits=limits, dpi=30)
    b = write_stimulus(tmp_path / "b.gif", robot[:11], RATE_HZ, fps=10.0, limits=limits, dpi=30)
    with Image.open(a) as ia, Image.open(b) as ib:
        assert ia.size == ib.size == (round(3.6 * 30), round(3.6 * 30))
        ra, rb = (np.asarray(i.convert("RGB")).astype(int) for i in (ia, ib))
    assert (ra != rb).any(axis=2).mean() < 0.1  # a white panel, only the lines differ
    assert (ra == 255).all(axis=2).mean() > 0.8


# --- the stroboscope (paper Fig. 12) -------------------------------------------------


def test_stroboscope_overlays_poses_light_to_dark(chain):
    measured, robot, joints, links = chain
    fig = build_stroboscope(robot, joints, RATE_HZ, n_poses=5, measured=measured, title="S01", links=links)
    [ax] = fig.axes
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_title()) == ("x forward (mm)", "y up (mm)", "S01")
    poses = [0, 25, 50, 75, 100]
    lines = ax.get_lines()
    assert len(lines) == 4 * len(poses)  # per pose: links, robot, joints, measured
    skeletons, robots, centres, stars = lines[0::4], lines[1::4], lines[2::4], lines[3::4]
    for k, i in enumerate(poses):
        np.testing.assert_allclose(skeletons[k].get_xydata(), _mm(links, i))
        np.testing.assert_allclose(robots[k].get_xydata(), _mm(robot, i))
        np.testing.assert_allclose(centres[k].get_xydata(), _mm(joints, i))
        np.testing.assert_allclose(stars[k].get_xydata(), _mm(measured, i))
    alphas = [c.get_alpha() for c in centres]
    assert alphas == sorted(alphas) and alphas[0] == pytest.approx(0.3) and alphas[-1] == 1.0
    blues = [np.mean(r.get_color()[:3]) for r in robots]
    assert blues == sorted(blues, reverse=True)  # earlier poses lighter
    assert legend(ax) == ["links", "robot (t = 0.00-1.00 s, light to dark)", "joints", "measured"]
    assert ax.get_xlim()[0] < 1000 * min(robot[poses, :, 0].min(), joints[poses, :, 0].min())


def test_stroboscope_without_measured_or_links(chain):
    _, robot, joints, _ = chain
    [ax] = build_stroboscope(robot, joints, RATE_HZ, n_poses=1).axes
    robot_line, centres = ax.get_lines()
    np.testing.assert_allclose(robot_line.get_xydata(), _mm(robot, 0))
    assert centres.get_alpha() == 1.0
    assert legend(ax) == ["robot (t = 0.00-0.00 s, light to dark)", "joints"]
    assert ax.get_title() == ""


def test_stroboscope_png_is_the_built_figure(chain, tmp_path):
    measured, robot, joints, links = chain
    out = write_stroboscope(tmp_path / "s.png", robot, joints, RATE_HZ, n_poses=4, measured=measured,
                            title="S01", dpi=50, links=links)
    buf = io.BytesIO()
    build_stroboscope(robot, joints, RATE_HZ, 4, measured, "S01", links).savefig(buf, dpi=50, format="png")
    assert out.read_bytes() == buf.getvalue()
    with Image.open(out) as im:
        assert im.size == (round(5.0 * 50), round(5.0 * 50))


@pytest.mark.parametrize("kwargs, name", [({"rate_hz": 0.0}, "rate_hz"), ({"n_poses": 0}, "n_poses")])
def test_stroboscope_bad_args(chain, kwargs, name):
    _, robot, joints, _ = chain
    with pytest.raises(ValueError, match=name):
        build_stroboscope(robot, joints, **{"rate_hz": RATE_HZ, **kwargs})


# --- the GIFs' shared palette ------------------------------------------------------


def _frame(pixels: list[tuple[int, int, int]]) -> Image.Image:
    return Image.fromarray(np.array(pixels, dtype=np.uint8).reshape(1, -1, 3))


def test_shared_palette_keeps_the_commonest_colours_exactly():
    white, black, blue, red = (255, 255, 255), (0, 0, 0), (31, 119, 180), (255, 0, 0)
    frames = [_frame([white] * 5 + [black] * 3 + [blue] * 2 + [red]),
              _frame([white] * 5 + [black] * 2 + [blue] * 3 + [(250, 250, 250)])]
    out = animate._on_shared_palette(frames, n_samples=1)  # the palette from the first frame
    assert all(f.mode == "P" for f in out)
    palette = [tuple(out[0].getpalette()[3 * k:3 * k + 3]) for k in range(4)]
    assert palette == [white, black, blue, red]  # most pixels first
    assert out[0].getpalette() == out[1].getpalette()
    np.testing.assert_array_equal(np.asarray(out[0])[0], [0] * 5 + [1] * 3 + [2] * 2 + [3])
    # A colour not in the palette (250, 250, 250) takes the nearest entry (white).
    np.testing.assert_array_equal(np.asarray(out[1])[0], [0] * 5 + [1] * 2 + [2] * 3 + [0])
    for frame, mapped in zip(frames[:1], out[:1]):
        assert np.array_equal(np.asarray(mapped.convert("RGB")), np.asarray(frame))


def test_shared_palette_ties_in_rgb_order_and_keeps_transparent_frames():
    frames = [_frame([(9, 9, 9), (1, 2, 3), (1, 2, 2)])]
    out = animate._on_shared_palette(frames)
    assert out[0].getpalette()[:9] == [1, 2, 2, 1, 2, 3, 9, 9, 9]
    rgba = [Image.new("RGBA", (2, 2), (0, 0, 0, 0))]
    assert animate._on_shared_palette(rgba) == rgba  # left to Pillow as matplotlib gives them


def test_gif_frames_share_one_palette(chain, tmp_path):
    measured, robot, joints, _ = chain
    out = animate.write_comparison(tmp_path / "c.gif", measured, robot, joints, RATE_HZ, fps=20.0, dpi=30)
    colours = set()
    with Image.open(out) as im:
        assert im.info["loop"] == 0 and im.info["duration"] == int(1000 / 20.0)
        for k in range(im.n_frames):
            im.seek(k)
            colours |= {c for _, c in im.convert("RGB").getcolors(1 << 16)}
    assert len(colours) <= 256
    assert (255, 255, 255) in colours  # the white background kept exactly
