"""Animations and stroboscopic pictures (spinedesign.outputs.animations) on a synthetic chain."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from spinedesign.errors import OutputError
from PIL import Image

from spinedesign.outputs import animations as animate
from spinedesign.outputs.animations import (ffmpeg_available, resample_frames, shared_limits,
                                            write_comparison, write_stimulus, write_stroboscope)

RATE_HZ = 100.0
DPI = 30  # small pictures keep the tests fast
FPS = 10.0


def chain(duration_s: float = 2.0, rate_hz: float = RATE_HZ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 3-link chain bending forward: markers (T, 9, 2), robot markers (T, 9, 2), joints (T, 3, 2), metres."""
    t = np.arange(round(duration_s * rate_hz) + 1) / rate_hz
    q = np.deg2rad(25.0) * np.sin(np.pi * t / duration_s)[:, None] * np.ones(3)  # (T, 3) relative angles
    phi = np.cumsum(q, axis=1)
    link, per_link = 0.15, 3
    joints = np.zeros((len(t), 3, 2))
    markers = np.zeros((len(t), 3 * per_link, 2))
    for a in range(3):
        if a > 0:
            joints[:, a] = joints[:, a - 1] + link * np.stack([np.sin(phi[:, a - 1]), np.cos(phi[:, a - 1])], 1)
        for k in range(per_link):
            d = link * (k + 1) / per_link
            markers[:, a * per_link + k] = joints[:, a] + d * np.stack([np.sin(phi[:, a]), np.cos(phi[:, a])], 1)
    measured = markers + 0.002 * np.random.default_rng(0).standard_normal(markers.shape)
    return measured, markers, joints


@pytest.fixture(scope="module")
def data():
    return chain()


def leftovers(folder: Path, keep: set[str]) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name not in keep)


# --- resample_frames ------------------------------------------------------------


def test_resample_frames_counts_and_indices():
    idx = resample_frames(201, 100.0, 30.0)  # 0..2 s inclusive
    assert idx.dtype.kind == "i"
    assert len(idx) == 61
    assert idx[0] == 0 and idx[-1] == 200
    assert list(idx[:4]) == [0, 3, 7, 10]  # 0, 3.33, 6.67, 10
    assert list(resample_frames(5, 10.0, 10.0)) == [0, 1, 2, 3, 4]
    assert list(resample_frames(10, 100.0, 25.0)) == [0, 4, 8]  # last frame at 0.09 s
    assert list(resample_frames(3, 10.0, 30.0)) == [0, 0, 1, 1, 1, 2, 2]  # upsampling repeats frames
    assert list(resample_frames(1, 100.0, 30.0)) == [0]


@pytest.mark.parametrize("args", [(10, 0.0, 30.0), (10, -1.0, 30.0), (10, 100.0, 0.0), (10, 100.0, -5.0),
                                  (0, 100.0, 30.0)])
def test_resample_frames_bad_args(args):
    with pytest.raises(ValueError):
        resample_frames(*args)


# --- write_comparison -----------------------------------------------------------


def test_comparison_gif(tmp_path, data):
    measured, robot, joints = data
    out = tmp_path / "fig9.gif"
    assert write_comparison(out, measured, robot, joints, RATE_HZ, fps=FPS, title="S01", dpi=DPI) == out
    with Image.open(out) as im:
        assert im.format == "GIF"
        assert im.n_frames == len(resample_frames(len(robot), RATE_HZ, FPS))
        assert im.size == (round(6.4 * DPI), round(3.6 * DPI))
        im.seek(im.n_frames // 2)
        rgb = np.asarray(im.convert("RGB")).astype(int)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    assert ((r - g > 80) & (r - b > 80)).any()  # red joint circles (pink when anti-aliased)
    assert (b - r > 60).any()  # blue robot line
    assert (rgb.sum(axis=2) < 150).any()  # black measured line and text
    assert leftovers(tmp_path, {"fig9.gif"}) == []


def test_comparison_nan_and_replace(tmp_path, data):
    measured, robot, joints = data
    measured = measured.copy()
    measured[20:40, 4] = np.nan  # an occluded marker
    measured[50, :] = np.nan  # a frame with nothing seen
    measured[60:, 0, 0] = np.nan  # half a point
    out = tmp_path / "nan.gif"
    out.write_bytes(b"old")
    write_comparison(out, measured, robot, joints, RATE_HZ, fps=FPS, dpi=DPI)
    with Image.open(out) as im:
        assert im.n_frames == len(resample_frames(len(robot), RATE_HZ, FPS))
    assert leftovers(tmp_path, {"nan.gif"}) == []


def test_comparison_mp4(tmp_path, data):
    if not ffmpeg_available():
        pytest.skip("ffmpeg not available")
    measured, robot, joints = data
    out = tmp_path / "fig9.mp4"
    write_comparison(out, measured[:51], robot[:51], joints[:51], RATE_HZ, fps=FPS, dpi=DPI)
    assert out.read_bytes()[4:8] == b"ftyp"
    assert leftovers(tmp_path, {"fig9.mp4"}) == []


@pytest.mark.parametrize("how", ["module", "writer"])
def test_mp4_without_ffmpeg(tmp_path, data, monkeypatch, how):
    if how == "module":
        monkeypatch.setattr(animate, "ffmpeg_available", lambda: False)
    else:
        monkeypatch.setattr(animate.animation.FFMpegWriter, "isAvailable", classmethod(lambda cls: False))
    measured, robot, joints = data
    with pytest.raises(RuntimeError, match="ffmpeg"):
        write_comparison(tmp_path / "x.mp4", measured, robot, joints, RATE_HZ, dpi=DPI)
    with pytest.raises(RuntimeError, match="ffmpeg"):
        write_stimulus(tmp_path / "y.mp4", robot, RATE_HZ, dpi=DPI)
    assert leftovers(tmp_path, set()) == []


def test_failed_render_leaves_nothing(tmp_path, data, monkeypatch):
    measured, robot, joints = data
    out = tmp_path / "keep.gif"
    out.write_bytes(b"old")

    def broken(self, *args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(Image.Image, "save", broken)  # Pillow writes the GIF
    # A failed write is the user's disk, not a bug: one line naming the file.
    with pytest.raises(OutputError, match=r"keep\.gif: cannot be written \(disk full\)"):
        write_comparison(out, measured, robot, joints, RATE_HZ, fps=FPS, dpi=DPI)
    assert out.read_bytes() == b"old"
    assert leftovers(tmp_path, {"keep.gif"}) == []


# --- write_stimulus -------------------------------------------------------------


def test_stimulus_frames_size_and_determinism(tmp_path, data):
    measured, robot, _ = data
    limits = shared_limits(measured, robot)
    a, b, c = tmp_path / "a.gif", tmp_path / "b.gif", tmp_path / "c.gif"
    write_stimulus(a, measured, RATE_HZ, fps=FPS, limits=limits, dpi=DPI)
    write_stimulus(b, robot, RATE_HZ, fps=FPS, limits=limits, dpi=DPI)
    write_stimulus(c, measured, RATE_HZ, fps=FPS, limits=limits, dpi=DPI)
    with Image.open(a) as ia, Image.open(b) as ib:
        assert ia.n_frames == len(resample_frames(len(measured), RATE_HZ, FPS))
        assert ia.size == ib.size
    assert a.read_bytes() == c.read_bytes()
    assert a.read_bytes() != b.read_bytes()
    assert leftovers(tmp_path, {"a.gif", "b.gif", "c.gif"}) == []


def test_stimulus_default_limits(tmp_path, data):
    out = tmp_path / "s.gif"
    write_stimulus(out, data[0][:30], RATE_HZ, fps=FPS, dpi=DPI)
    with Image.open(out) as im:
        assert im.n_frames == len(resample_frames(30, RATE_HZ, FPS))


def test_stimulus_bad_limits(tmp_path, data):
    with pytest.raises(ValueError, match="limits"):
        write_stimulus(tmp_path / "s.gif", data[0], RATE_HZ, limits=((100.0, -100.0), (0.0, 500.0)))
    assert leftovers(tmp_path, set()) == []


# --- write_stroboscope ----------------------------------------------------------


def _dark_pixels(path: Path) -> int:
    with Image.open(path) as im:
        assert im.format == "PNG"
        grey = np.asarray(im.convert("L"))
    return int((grey < 100).sum())


def test_stroboscope(tmp_path, data):
    measured, robot, joints = data
    plain = write_stroboscope(tmp_path / "plain.png", robot, joints, RATE_HZ, n_poses=6, dpi=40)
    both = write_stroboscope(tmp_path / "both.png", robot, joints, RATE_HZ, n_poses=6, measured=measured,
                             title="S01", dpi=40)
    assert _dark_pixels(plain) > 100
    assert _dark_pixels(both) > 100
    assert plain.read_bytes() != both.read_bytes()
    assert leftovers(tmp_path, {"plain.png", "both.png"}) == []


# --- shapes and limits ----------------------------------------------------------


def test_shared_limits(data):
    measured, robot, _ = data
    (x0, x1), (y0, y1) = shared_limits(robot, margin_mm=0.0)
    assert (x0, x1) == pytest.approx((robot[..., 0].min() * 1000, robot[..., 0].max() * 1000))
    assert (y0, y1) == pytest.approx((robot[..., 1].min() * 1000, robot[..., 1].max() * 1000))
    (mx0, _), _ = shared_limits(measured, robot, margin_mm=5.0)
    assert mx0 == pytest.approx(min(measured[..., 0].min(), robot[..., 0].min()) * 1000 - 5.0)
    nan = np.full((3, 2, 2), np.nan)
    nan[1, 0] = (1.0, 2.0)
    nan[2, 1] = (5.0, np.nan)  # half a point does not count
    assert shared_limits(nan, margin_mm=10.0) == ((990.0, 1010.0), (1990.0, 2010.0))
    with pytest.raises(ValueError):
        shared_limits(np.full((3, 2, 2), np.nan))
    with pytest.raises(ValueError):
        shared_limits()


def test_shape_errors(tmp_path, data):
    measured, robot, joints = data
    p = tmp_path / "x.gif"
    cases = [
        ("robot", lambda: write_comparison(p, measured, robot[..., :1], joints, RATE_HZ)),
        ("joints", lambda: write_comparison(p, measured, robot, joints[:-1], RATE_HZ)),
        ("joints", lambda: write_comparison(p, measured, robot, joints[:, :, 0], RATE_HZ)),
        ("measured", lambda: write_comparison(p, measured[:, :-1], robot, joints, RATE_HZ)),
        ("measured", lambda: write_comparison(p, measured[:-1], robot, joints, RATE_HZ)),
        ("xy", lambda: write_stimulus(p, robot[0], RATE_HZ)),
        ("robot", lambda: write_stroboscope(tmp_path / "s.png", robot[:, :, None], joints, RATE_HZ)),
        ("measured", lambda: write_stroboscope(tmp_path / "s.png", robot, joints, RATE_HZ,
                                               measured=measured[:, :3])),
        ("path", lambda: write_comparison(tmp_path / "x.avi", measured, robot, joints, RATE_HZ)),
        ("path", lambda: write_stroboscope(tmp_path / "s.gif", robot, joints, RATE_HZ)),
        ("n_poses", lambda: write_stroboscope(tmp_path / "s.png", robot, joints, RATE_HZ, n_poses=0)),
        ("rate_hz", lambda: write_comparison(p, measured, robot, joints, 0.0)),
    ]
    for name, call in cases:
        with pytest.raises(ValueError, match=name):
            call()
    assert leftovers(tmp_path, set()) == []


def test_frames_match_a_full_drawing(tmp_path, data):
    """The still parts are drawn once and reused; a GIF frame must still look like
    the same frame drawn in full (only anti-aliased edges and palette may differ)."""
    measured, robot, joints = data
    out = write_comparison(tmp_path / "c.gif", measured, robot, joints, RATE_HZ, fps=FPS, title="S01", dpi=DPI)
    k = 7
    fig, update, _ = animate._comparison_figure(measured, robot, joints, RATE_HZ,
                                                shared_limits(measured, robot, joints), "S01")
    fig.set_dpi(DPI)  # a Figure on an Agg canvas, not pyplot's: nothing to close
    update(int(resample_frames(len(robot), RATE_HZ, FPS)[k]))
    fig.canvas.draw()
    full = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)
    with Image.open(out) as im:
        im.seek(k)
        frame = np.asarray(im.convert("RGB")).astype(int)
    differs = np.abs(full - frame).max(axis=2) > 40
    assert differs.mean() < 0.01
