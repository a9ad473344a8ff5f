"""Line animations and stroboscopic pictures of measured and robot motion.

Inputs are sagittal positions in metres (x forward, y up) of shape (T, K, 2)
with T frames sampled at ``rate_hz``; pictures are drawn in mm. NaN samples
(occluded markers) are left out: they break the line and get no dot.

* :func:`write_comparison` -- the paper's Fig. 9: measured markers beside the
  robot's virtual markers and joint centres, as a GIF or MP4.
* :func:`write_stimulus` -- one neutral panel per motion for a blinded
  impression study: the same look for the original and every model.
* :func:`write_stroboscope` -- the paper's Fig. 12: robot postures evenly
  spaced in time overlaid in one PNG, earlier ones lighter.

Every file is rendered to a temporary file in the destination folder and moved
onto its name with ``os.replace``, so no file is ever half-written. Output is
deterministic for the same input (no timestamps in the images). Animated GIFs
are written by Pillow, which merges consecutive identical frames into one
longer frame; MP4 needs ffmpeg (see :func:`ffmpeg_available`). To keep a
10 s clip at 30 fps to a few seconds, the still parts of an animation (axes,
ticks, labels, titles) are drawn once and reused as a backdrop, and GIF frames
share one palette.

The figures are matplotlib :class:`~matplotlib.figure.Figure` objects drawn by
the Agg canvas, not pyplot's: no global backend is set and none is closed.
:func:`build_comparison`, :func:`build_stimulus` and :func:`build_stroboscope`
return the figures the writers draw, for inspection.
"""

from __future__ import annotations

from io import BytesIO
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib import animation
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image

from spinedesign.files.atomic import atomic_write
from spinedesign.files.names import plot_text

Limits = tuple[tuple[float, float], tuple[float, float]]

MM_PER_M = 1000.0
COMPARISON_SIZE_IN = (6.4, 3.6)
STIMULUS_SIZE_IN = (3.6, 3.6)
STROBOSCOPE_SIZE_IN = (5.0, 5.0)
_ANIMATION_SUFFIXES = (".gif", ".mp4")


# --- public API -----------------------------------------------------------------


def ffmpeg_available() -> bool:
    """True when matplotlib's FFMpegWriter can run (ffmpeg found), needed for MP4."""
    return bool(animation.FFMpegWriter.isAvailable())


def resample_frames(n_frames: int, rate_hz: float, fps: float) -> np.ndarray:
    """Indices (int array) of the recording frames nearest to the video times k/fps.

    The recording has ``n_frames`` frames at ``rate_hz`` (Hz), frame i at time
    i / rate_hz (s); video frames k = 0, 1, ... at ``fps`` (frames per second)
    run up to the last recording frame's time, inclusive. Ties round up.
    """
    if not rate_hz > 0:
        raise ValueError(f"rate_hz: must be > 0 Hz, got {rate_hz}")
    if not fps > 0:
        raise ValueError(f"fps: must be > 0, got {fps}")
    if int(n_frames) < 1:
        raise ValueError(f"n_frames: must be >= 1, got {n_frames}")
    last_s = (int(n_frames) - 1) / rate_hz
    count = int(np.floor(last_s * fps * (1 + 1e-12) + 1e-9)) + 1
    times_s = np.arange(count) / fps
    idx = np.floor(times_s * rate_hz + 0.5 + 1e-9).astype(int)
    return np.clip(idx, 0, int(n_frames) - 1)


def shared_limits(*arrays: np.ndarray, margin_mm: float = 30.0) -> Limits:
    """Axis limits in mm, ((xmin, xmax), (ymin, ymax)), over all finite points.

    ``arrays`` are (T, K, 2) positions in metres; a point counts when both its
    coordinates are finite. ``margin_mm`` (mm) is added on every side.
    """
    if not arrays:
        raise ValueError("arrays: give at least one (T, K, 2) array")
    points = [_as_xy(f"arrays[{k}]", a, allow_empty=True).reshape(-1, 2) for k, a in enumerate(arrays)]
    points_mm = np.concatenate(points) * MM_PER_M
    points_mm = points_mm[np.isfinite(points_mm).all(axis=1)]
    if len(points_mm) == 0:
        raise ValueError("arrays: no finite points to set the axis limits from")
    lo = points_mm.min(axis=0) - margin_mm
    hi = points_mm.max(axis=0) + margin_mm
    return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


def write_comparison(path: Path, measured: np.ndarray, robot: np.ndarray, joints: np.ndarray,
                     rate_hz: float, fps: float = 30.0, title: str = "", dpi: int = 80,
                     links: np.ndarray | None = None) -> Path:
    """Write the Fig. 9 line animation (GIF or MP4 by suffix) and return ``path``.

    Left panel "measured": ``measured`` markers (T, M, 2), metres, as a black
    line with dots. Right panel "robot": the robot's virtual markers ``robot``
    (T, M, 2) as a blue line and its joint centres ``joints`` (T, n, 2) as red
    open circles. Both panels share fixed axis limits (mm) with equal aspect.
    ``rate_hz`` (Hz) is the recording rate, ``fps`` the video frame rate; the
    figure is 6.4 x 3.6 in at ``dpi``. ``links`` (T, K, 2), optional, is the
    robot's link skeleton (base, joint centres, top), drawn as a grey line.
    """
    path = _animation_path(path)
    robot, joints, measured = _check_robot(robot, joints, measured)
    links = _check_links(links, len(robot))
    frames = resample_frames(len(robot), rate_hz, fps)
    limits = shared_limits(measured, robot, joints, *(() if links is None else (links,)))
    return _save_animation(path, _comparison_figure(measured, robot, joints, rate_hz, limits, title, links),
                           frames, fps, dpi)


def write_stimulus(path: Path, xy: np.ndarray, rate_hz: float, fps: float = 30.0,
                   limits: Limits | None = None, dpi: int = 80) -> Path:
    """Write a neutral one-panel line animation (GIF or MP4 by suffix); return ``path``.

    ``xy`` (T, K, 2), metres, is drawn as a black line with dots, with no
    joints, titles, labels, ticks or time so that the original motion and
    every model look alike. ``limits`` ((xmin, xmax), (ymin, ymax)) in mm lets
    several stimuli share one view; None takes them from ``xy``. ``rate_hz``
    (Hz) is the recording rate, ``fps`` the video frame rate; the figure is
    3.6 x 3.6 in at ``dpi`` whatever the limits.
    """
    path = _animation_path(path)
    xy = _as_xy("xy", xy)
    frames = resample_frames(len(xy), rate_hz, fps)
    limits = shared_limits(xy) if limits is None else _check_limits(limits)
    return _save_animation(path, _stimulus_figure(xy, limits), frames, fps, dpi)


def write_stroboscope(path: Path, robot: np.ndarray, joints: np.ndarray, rate_hz: float,
                      n_poses: int = 8, measured: np.ndarray | None = None,
                      title: str = "", dpi: int = 110, links: np.ndarray | None = None) -> Path:
    """Write a stroboscopic PNG (the paper's Fig. 12) and return ``path``.

    ``n_poses`` robot postures (``robot`` (T, M, 2) virtual markers and
    ``joints`` (T, n, 2) centres, metres) evenly spaced in time are overlaid,
    earlier ones lighter; joints are red circles. With ``measured`` (T, M, 2)
    the measured markers of the same frames are drawn as small grey stars.
    ``rate_hz`` (Hz) gives the times in the legend. Axes in mm, equal aspect.
    """
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"path: {path} must end in .png")
    fig = build_stroboscope(robot, joints, rate_hz, n_poses, measured, title, links)
    return atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format="png"))


def build_stroboscope(robot: np.ndarray, joints: np.ndarray, rate_hz: float, n_poses: int = 8,
                      measured: np.ndarray | None = None, title: str = "",
                      links: np.ndarray | None = None) -> Figure:
    """The figure :func:`write_stroboscope` saves (same arguments but the path and dpi).

    One axes in mm: per pose, ``links`` (when given) as a grey line, the robot
    markers as a blue line, the joints as red circles and ``measured`` (when
    given) as grey stars; the last pose's artists carry the legend labels.
    """
    if not rate_hz > 0:
        raise ValueError(f"rate_hz: must be > 0 Hz, got {rate_hz}")
    if int(n_poses) < 1:
        raise ValueError(f"n_poses: must be >= 1, got {n_poses}")
    robot, joints, measured = _check_robot(robot, joints, measured, measured_optional=True)
    links = _check_links(links, len(robot))
    poses = np.unique(np.rint(np.linspace(0, len(robot) - 1, int(n_poses))).astype(int))
    return _stroboscope_figure(robot, joints, measured, poses, rate_hz, title, links)


def build_comparison(measured: np.ndarray, robot: np.ndarray, joints: np.ndarray, rate_hz: float,
                     frame: int = 0, title: str = "", links: np.ndarray | None = None) -> Figure:
    """The figure of :func:`write_comparison` drawn in full at recording frame ``frame``.

    Axes "measured" (one line: ``measured``) and "robot" (three lines: the
    ``links`` skeleton, empty without links, the robot markers and the joint
    centres), in mm with the animation's shared limits; the figure's last
    text is the clock. The animation's frames are this figure at other frames.
    """
    if not rate_hz > 0:
        raise ValueError(f"rate_hz: must be > 0 Hz, got {rate_hz}")
    robot, joints, measured = _check_robot(robot, joints, measured)
    links = _check_links(links, len(robot))
    frame = _check_frame(frame, len(robot))
    limits = shared_limits(measured, robot, joints, *(() if links is None else (links,)))
    fig, update, _ = _comparison_figure(measured, robot, joints, rate_hz, limits, title, links)
    update(frame)
    return fig


def build_stimulus(xy: np.ndarray, frame: int = 0, limits: Limits | None = None) -> Figure:
    """The figure of :func:`write_stimulus` drawn at recording frame ``frame``:
    one axes, switched off, with one line (``xy`` in mm) and no text."""
    xy = _as_xy("xy", xy)
    frame = _check_frame(frame, len(xy))
    limits = shared_limits(xy) if limits is None else _check_limits(limits)
    fig, update, _ = _stimulus_figure(xy, limits)
    update(frame)
    return fig


# --- validation -----------------------------------------------------------------


def _check_links(links: np.ndarray | None, n_frames: int) -> np.ndarray | None:
    if links is None:
        return None
    links = _as_xy("links", links)
    if len(links) != n_frames:
        raise ValueError(f"links: {len(links)} frames, robot has {n_frames}")
    return links


def _as_xy(name: str, a: np.ndarray, allow_empty: bool = False) -> np.ndarray:
    """``a`` as a float (T, K, 2) array; ValueError naming ``name`` otherwise."""
    a = np.asarray(a, dtype=float)
    if a.ndim != 3 or a.shape[2] != 2:
        raise ValueError(f"{name}: expected shape (T, K, 2) in metres, got {a.shape}")
    if a.shape[0] < 1 or (a.shape[1] < 1 and not allow_empty):
        raise ValueError(f"{name}: needs at least one frame and one point, got {a.shape}")
    return a


def _check_robot(robot: np.ndarray, joints: np.ndarray, measured: np.ndarray | None,
                 measured_optional: bool = False):
    """Validated (robot, joints, measured): same T for all, same M for measured and robot."""
    robot = _as_xy("robot", robot)
    joints = _as_xy("joints", joints, allow_empty=True)
    if joints.shape[0] != robot.shape[0]:
        raise ValueError(f"joints: {joints.shape[0]} frames, robot has {robot.shape[0]}")
    if measured is None:
        if not measured_optional:
            raise ValueError("measured: required")
        return robot, joints, None
    measured = _as_xy("measured", measured)
    if measured.shape[:2] != robot.shape[:2]:
        raise ValueError(f"measured: shape {measured.shape} does not match robot {robot.shape} "
                         "(same frames and markers expected)")
    return robot, joints, measured


def _check_frame(frame: int, n_frames: int) -> int:
    """``frame`` as an int index into ``n_frames`` recording frames."""
    if not 0 <= int(frame) < n_frames:
        raise ValueError(f"frame: must be in 0..{n_frames - 1}, got {frame}")
    return int(frame)


def _check_limits(limits: Limits) -> Limits:
    """``limits`` as floats ((xmin, xmax), (ymin, ymax)) mm, each increasing and finite."""
    arr = np.asarray(limits, dtype=float)
    if arr.shape != (2, 2) or not np.isfinite(arr).all() or not (arr[:, 0] < arr[:, 1]).all():
        raise ValueError(f"limits: expected ((xmin, xmax), (ymin, ymax)) in mm, increasing, got {limits}")
    return (float(arr[0, 0]), float(arr[0, 1])), (float(arr[1, 0]), float(arr[1, 1]))


def _animation_path(path: Path) -> Path:
    """``path`` as a Path with a .gif or .mp4 suffix; RuntimeError for MP4 without ffmpeg."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in _ANIMATION_SUFFIXES:
        raise ValueError(f"path: {path} must end in .gif or .mp4")
    if suffix == ".mp4" and not ffmpeg_available():
        raise RuntimeError(f"{path}: writing MP4 needs ffmpeg, which matplotlib cannot find; "
                           "install ffmpeg or write a .gif")
    return path


# --- drawing --------------------------------------------------------------------


def _mm(xy: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray]:
    """x and y (mm) of frame ``i`` of a (T, K, 2) metre array."""
    return xy[i, :, 0] * MM_PER_M, xy[i, :, 1] * MM_PER_M


def _set_view(ax, limits: Limits) -> None:
    """Fix ``ax`` to ``limits`` (mm) with equal aspect."""
    ax.set_xlim(*limits[0])
    ax.set_ylim(*limits[1])
    ax.set_aspect("equal", adjustable="box")


def _new_figure(size_in: tuple[float, float]) -> Figure:
    """A figure of ``size_in`` (inches) at the default dpi on an Agg canvas, so
    ``fig.canvas.draw()`` and ``fig.canvas.buffer_rgba()`` work without pyplot."""
    fig = Figure(figsize=size_in)
    FigureCanvasAgg(fig)
    return fig


def _comparison_figure(measured, robot, joints, rate_hz, limits, title, links=None):
    """The two-panel figure, its per-frame update function and the artists it moves."""
    fig = _new_figure(COMPARISON_SIZE_IN)
    left, right = fig.subplots(1, 2)
    for ax, name in ((left, "measured"), (right, "robot")):
        _set_view(ax, limits)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("x forward (mm)", fontsize=8)
        ax.tick_params(labelsize=7)
    left.set_ylabel("y up (mm)", fontsize=8)
    if title:
        fig.suptitle(plot_text(title), fontsize=10)  # titles carry trial names: a $ is text
    meas_line, = left.plot([], [], "-o", color="k", lw=1.5, ms=3)
    link_line, = right.plot([], [], "-", color="0.55", lw=3.0, solid_capstyle="round")
    robot_line, = right.plot([], [], "-o", color="tab:blue", lw=2.0, ms=2)
    joint_dots, = right.plot([], [], "o", ls="none", mfc="none", mec="r", mew=1.2, ms=6)
    clock = fig.text(0.5, 0.02, "", ha="center", va="bottom", fontsize=8)

    def update(i: int) -> None:
        meas_line.set_data(*_mm(measured, i))
        if links is not None:
            link_line.set_data(*_mm(links, i))
        robot_line.set_data(*_mm(robot, i))
        joint_dots.set_data(*_mm(joints, i))
        clock.set_text(f"t = {i / rate_hz:.2f} s")

    return fig, update, (meas_line, link_line, robot_line, joint_dots, clock)


def _stimulus_figure(xy, limits):
    """The neutral one-panel figure (no text, no ticks), its update function and moving artist."""
    fig = _new_figure(STIMULUS_SIZE_IN)
    ax = fig.add_axes((0.02, 0.02, 0.96, 0.96))
    _set_view(ax, limits)
    ax.set_axis_off()
    line, = ax.plot([], [], "-o", color="k", lw=1.5, ms=3)

    def update(i: int) -> None:
        line.set_data(*_mm(xy, i))

    return fig, update, (line,)


def _stroboscope_figure(robot, joints, measured, poses, rate_hz, title, links=None):
    """The stroboscopic figure: poses ``poses`` overlaid, light (early) to dark (late)."""
    fig = _new_figure(STROBOSCOPE_SIZE_IN)
    ax = fig.subplots()
    shades = np.linspace(0.3, 1.0, len(poses)) if len(poses) > 1 else np.array([1.0])
    cmap = matplotlib.colormaps["Blues"]
    span = f"t = {poses[0] / rate_hz:.2f}-{poses[-1] / rate_hz:.2f} s, light to dark"
    for k, (i, s) in enumerate(zip(poses, shades)):
        last = k == len(poses) - 1
        if links is not None:
            ax.plot(*_mm(links, i), "-", color="0.6", alpha=float(s), lw=2.5, label="links" if last else None)
        ax.plot(*_mm(robot, i), "-", color=cmap(s), lw=2, label=f"robot ({span})" if last else None)
        ax.plot(*_mm(joints, i), "o", ls="none", mfc="none", mec="r", alpha=float(s), ms=6,
                label="joints" if last else None)
        if measured is not None:
            ax.plot(*_mm(measured, i), "*", ls="none", color="0.5", ms=4, label="measured" if last else None)
    arrays = (robot[poses], joints[poses]) + (() if measured is None else (measured[poses],))
    _set_view(ax, shared_limits(*arrays))
    ax.set_xlabel("x forward (mm)")
    ax.set_ylabel("y up (mm)")
    if title:
        ax.set_title(plot_text(title))
    ax.legend(loc="best", fontsize=7)
    fig.tight_layout()
    return fig


# --- writing --------------------------------------------------------------------


def _save_animation(path: Path, animated: tuple, frames: np.ndarray, fps: float, dpi: int) -> Path:
    """Write the animation ``animated`` = (fig, update, moving artists) into ``path``
    atomically: ``update(i)`` for each recording frame i in ``frames``, at ``fps``
    and ``dpi``; a GIF with Pillow (:func:`_write_gif`), an MP4 with matplotlib's
    ffmpeg writer."""
    fig, update, moving = animated
    gif = path.suffix.lower() == ".gif"

    def render(tmp: str) -> None:
        if not gif and not ffmpeg_available():
            raise RuntimeError("writing MP4 needs ffmpeg, which matplotlib cannot find")
        fig.set_dpi(dpi)
        if gif:
            _write_gif(tmp, fig, update, moving, frames, fps, dpi)
            return
        writer = animation.FFMpegWriter(fps=fps)
        with writer.saving(fig, tmp, dpi):
            _freeze_background(fig, moving)  # after setup, which may resize the figure for h264
            for i in frames:
                update(int(i))
                writer.grab_frame()

    return atomic_write(path, render)


def _write_gif(tmp: str, fig: Figure, update, moving, frames: np.ndarray, fps: float, dpi: int) -> None:
    """The GIF of ``fig`` at ``update(i)`` for each i in ``frames`` into ``tmp``:
    every frame rendered as matplotlib's PillowWriter renders it (RGBA at ``dpi``,
    RGB when opaque), all put on one shared palette (:func:`_on_shared_palette`)
    and saved by Pillow, 1000 / ``fps`` ms (whole ms) a frame, looping."""
    w, h = fig.get_size_inches()
    size = int(w * dpi + 1e-8), int(h * dpi + 1e-8)
    images = []
    with matplotlib.rc_context({"savefig.bbox": None}):  # as matplotlib's movie writers: frames keep their size
        _freeze_background(fig, moving)
        for i in frames:
            update(int(i))
            buf = BytesIO()
            fig.savefig(buf, format="rgba", dpi=dpi)
            image = Image.frombuffer("RGBA", size, buf.getbuffer(), "raw", "RGBA", 0, 1)
            images.append(image if image.getextrema()[3][0] < 255 else image.convert("RGB"))
    images = _on_shared_palette(images)
    images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)


def _on_shared_palette(frames: list[Image.Image], n_samples: int = 16) -> list[Image.Image]:
    """RGB ``frames`` as palette ("P") images sharing one palette, so that Pillow
    skips a palette search per frame, which is most of its time: the 256
    commonest colours of ``n_samples`` evenly spaced frames (most pixels first,
    ties in RGB order), so the background, lines and dots keep their exact
    colours; any other colour (an anti-aliased edge) maps to its nearest (RGB
    distance, the first entry on ties). Unchanged if a frame is not RGB.

    Pillow counts the colours (``getcolors``); the mapping is a lookup table
    here because Pillow's own (``quantize(palette=...)``) looks colours up on a
    6-bit-per-channel grid, which maps even palette colours (white) to a
    neighbouring entry.
    """
    if not frames or any(f.mode != "RGB" for f in frames):
        return frames
    picks = frames[:: max(1, len(frames) // n_samples)][:n_samples]
    counts: dict[tuple[int, int, int], int] = {}
    for frame in picks:
        for count, colour in frame.getcolors(frame.width * frame.height):
            counts[colour] = counts.get(colour, 0) + count
    commonest = sorted(counts, key=lambda colour: (-counts[colour], colour))[:256]
    palette = _packed(np.array(commonest, dtype=np.int64))
    flat_palette = [v for colour in commonest for v in colour]
    lookup = np.full(1 << 24, -1, dtype=np.int16)  # 0xRRGGBB -> palette index, -1 not seen yet
    out = []
    for frame in frames:
        packed = _packed(frame)
        index = lookup[packed]
        if (index < 0).any():
            new = np.unique(packed[index < 0])
            lookup[new] = _nearest(new, palette)
            index = lookup[packed]
        image = Image.fromarray(index.astype(np.uint8).reshape(frame.size[::-1]))
        image.putpalette(flat_palette)
        out.append(image)
    return out


def _packed(rgb) -> np.ndarray:
    """RGB pixels (an RGB PIL image, row by row, or an (N, 3) array) as 0xRRGGBB integers (int64)."""
    rgb = np.asarray(rgb, dtype=np.int64).reshape(-1, 3)
    return (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]


def _unpacked(packed: np.ndarray) -> np.ndarray:
    """0xRRGGBB integers as (N, 3) int RGB rows."""
    packed = packed.astype(np.int64)
    return np.stack([(packed >> 16) & 255, (packed >> 8) & 255, packed & 255], axis=1)


def _nearest(colours: np.ndarray, palette: np.ndarray) -> np.ndarray:
    """Index into ``palette`` of the nearest (RGB distance) entry for each of
    ``colours``; both are 0xRRGGBB integers."""
    diff = _unpacked(colours)[:, None, :] - _unpacked(palette)[None, :, :]
    return (diff**2).sum(axis=2).argmin(axis=1)


def _freeze_background(fig, moving) -> None:
    """Draw everything but the ``moving`` artists once, put that picture behind the
    figure and hide the still artists, so each frame only draws what moves.

    Redrawing ticks, labels and titles is most of the cost of a frame. The axes
    stay (invisible) with their fixed limits and position, so the moving artists
    land exactly where they would in a full drawing.
    """
    for artist in moving:
        artist.set_visible(False)
    fig.canvas.draw()
    background = np.asarray(fig.canvas.buffer_rgba()).copy()
    for artist in moving:
        artist.set_visible(True)
    for child in fig.get_children():
        inner = child.get_children() if isinstance(child, Axes) else [child]
        for artist in inner:
            if artist not in moving:
                artist.set_visible(False)
    fig.add_artist(_Backdrop(background))


class _Backdrop(Artist):
    """A figure-sized RGBA picture (rows top down, as the Agg buffer gives them)
    drawn under everything at (0, 0); cheaper per frame than ``figimage``, which
    resamples its image on every draw."""

    def __init__(self, rgba: np.ndarray) -> None:
        super().__init__()
        self._bottom_up = np.ascontiguousarray(rgba[::-1])  # Agg's draw_image wants rows bottom up
        self.set_zorder(-10)

    def draw(self, renderer) -> None:
        gc = renderer.new_gc()
        renderer.draw_image(gc, 0, 0, self._bottom_up)
        gc.restore()

