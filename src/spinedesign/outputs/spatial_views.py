"""Pictures of 3D spine fits: three orthogonal views of postures, and the
error against the number of actuated axes.

Inputs are body coordinates ``(x, y, z)`` = (forward, up, lateral to the
subject's right), metres, of shape (T, K, 3) for T frames; the axes are in
mm. NaN samples of ``measured`` (occluded markers) are left out; robot
points, joint centres and links must be finite.

Every posture is drawn in three views (:data:`VIEW_TITLES`, left to right):

* side -- seen from the subject's right: x forward to the right, y up, as
  the planar plots of :mod:`.animations` and :mod:`.report`;
* front -- seen from in front of the subject: z lateral, the subject's
  right on the viewer's left, y up;
* above -- seen from above: z lateral as in the front view (the subject's
  right on the left) and x forward pointing down the panel, toward the front
  view's viewer. With lateral mirrored as in the front view, forward has to
  point down for this to be a view from above rather than its mirror image
  (in which a twist would turn the wrong way).

The mirroring is done by the axes (decreasing limits), not the data: every
line holds body coordinates in mm and the ticks read them. All three panels
share one scale: each coordinate gets limits of the same span (the largest
extent over x, y and z plus a margin), the panels are square and of equal
aspect.

* :func:`views_figure` -- chosen frames overlaid, earlier ones lighter.
* :func:`axis_error_figure` -- every fitted structure's RMS error against
  its number of actuated axes, the best per count joined (the 3D
  counterpart of the paper's Fig. 8a).
* :func:`write_views_animation` -- the three views over time as a GIF,
  written atomically with the machinery of :mod:`.animations` (shared
  palette, still parts drawn once).

Figures are matplotlib :class:`~matplotlib.figure.Figure` objects on an Agg
canvas, built without pyplot.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import matplotlib.ticker
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from spinedesign.files.names import plot_text
from spinedesign.outputs.animations import MM_PER_M, _save_animation, resample_frames

#: ((lo, hi) mm of x, (lo, hi) of y, (lo, hi) of z), each increasing, all of one span.
Limits3 = tuple[tuple[float, float], tuple[float, float], tuple[float, float]]

VIEWS_SIZE_IN = (9.6, 3.9)
ERROR_SIZE_IN = (6.4, 4.4)
ROLES = ("fitted", "bound")
_LATERAL_LABEL = "z lateral (mm), subject's right to the left"


@dataclass(frozen=True)
class _View:
    """One panel: which body coordinates (0 x, 1 y, 2 z) run across and up, and
    whether each runs against the axes' usual direction (right, up)."""

    title: str
    across: int
    up: int
    flip_across: bool
    flip_up: bool
    xlabel: str
    ylabel: str


_VIEWS = (
    _View("side, seen from the subject's right\nx forward to the right, y up", 0, 1, False, False,
          "x forward (mm)", "y up (mm)"),
    _View("front, seen from in front\nsubject's right on the left, y up", 2, 1, True, False,
          _LATERAL_LABEL, "y up (mm)"),
    _View("above, seen from above\nsubject's right on the left, forward down", 2, 0, True, True,
          _LATERAL_LABEL, "x forward (mm), pointing down"),
)

#: The panels' titles, left to right: side, front, above.
VIEW_TITLES = tuple(v.title for v in _VIEWS)

#: How each kind of posture line is drawn (colours set per pose); the order they are drawn in.
_POSE_STYLES = {
    "links": dict(ls="-", lw=2.5, solid_capstyle="round"),
    "robot": dict(ls="-", marker="o", lw=1.8, ms=2),
    "attached": dict(ls="none", marker="s", ms=3.5),
    "joints": dict(ls="none", marker="o", mfc="none", mew=1.2, ms=6),
    "measured": dict(ls="none", marker="*", ms=4),
}
_POSE_LABELS = {"links": "links", "robot": "robot spine", "attached": "robot attached points",
                "joints": "joints", "measured": "measured"}

#: How each role of point of the error plot is drawn.
_ROLE_STYLES = {
    "fitted": dict(s=10, color="0.45", zorder=2, label="fitted structures"),
    "bound": dict(s=14, marker="^", facecolor="none", edgecolor="0.6", zorder=1, label="lower bounds (at least)"),
}


# --- public API -----------------------------------------------------------------


def views_figure(measured: np.ndarray, robot: np.ndarray, joints: np.ndarray, frames: Sequence[int],
                 title: str = "", links: np.ndarray | None = None, *, n_spine: int | None = None) -> Figure:
    """The postures at recording frames ``frames`` in three panels (side, front, above).

    ``measured`` and ``robot`` (T, P, 3) are the measured markers (NaN allowed)
    and the robot's virtual markers, ``joints`` (T, n, 3) the joint centres and
    ``links`` (T, K, 3), optional, the link skeleton (base, joint centres,
    top), all metres. The first ``n_spine`` points (default: all) are the
    spine, drawn as a blue line; the rest are attached points, blue squares.
    Joints are red open circles, measured markers black stars, links a grey
    line. Frames are overlaid in the order given, lighter to darker; the last
    one carries the legend (in the "above" panel).

    Each panel's lines are, per frame in order: links (when given), robot,
    attached (when P > n_spine), joints, measured; each has the gid
    ``"<kind> <frame>"`` and holds the (across, up) coordinates of its view in
    mm. Limits come from the drawn frames (:func:`view_limits`).
    """
    pose = _check_pose(measured, robot, joints, links, n_spine)
    frames = _check_frames(frames, pose.n_frames)
    fig, axes = _views_axes(view_limits(*pose.arrays(frames)), title)
    shades = np.linspace(0.35, 1.0, len(frames)) if len(frames) > 1 else np.array([1.0])
    for k, (i, shade) in enumerate(zip(frames, shades)):
        for ax, view in zip(axes, _VIEWS):
            lines = _pose_lines(ax, pose.kinds, float(shade), labelled=k == len(frames) - 1, tag=f" {i}")
            _set_pose(lines, pose, i, view)
    axes[2].legend(loc="best", fontsize=6, title=_frames_text(frames), title_fontsize=6)
    fig.tight_layout()
    return fig


def axis_error_figure(points: Sequence[tuple[int, float, str]], best: Mapping[int, float],
                      chosen: tuple[int, float, str], title: str = "Error against actuated axes") -> Figure:
    """Every fitted structure's RMS marker error (mm) against its number of actuated axes.

    ``points`` holds (n_axes, rms_mm, role) per structure: role "fitted" is a
    grey dot, "bound" a hollow triangle meaning "at least this error" (a
    lower bound of a structure not fitted in full). Points of one axis count
    are spread over x = n +- 0.2 in the order given. ``best`` (n_axes -> mm)
    is drawn as a blue line (gid "best") through its counts in increasing
    order, ``chosen`` (n_axes, rms_mm, label) as a red star (gid "chosen").
    The x ticks are the integer axis counts; y is logarithmic when every value
    is > 0, else linear.
    """
    pts = _check_points(points)
    best_pairs = _check_best(best)
    chosen = _check_chosen(chosen)
    fig = _new_figure(ERROR_SIZE_IN, dpi=120)
    ax = fig.subplots()
    xs = _spread([n for n, _, _ in pts])
    for role, style in _ROLE_STYLES.items():
        sel = [k for k, p in enumerate(pts) if p[2] == role]
        if sel:
            ax.scatter(xs[sel], [pts[k][1] for k in sel], **style)
    ks, vals = zip(*best_pairs)
    ax.plot(ks, vals, "o-", color="C0", lw=2, label="best per axis count", zorder=3, gid="best")
    ax.plot([chosen[0]], [chosen[1]], "*", ms=16, color="C3", label=plot_text(f"design: {chosen[2]}"),
            zorder=4, gid="chosen")
    counts = [n for n, _, _ in pts] + list(ks) + [chosen[0]]
    values = [v for _, v, _ in pts] + list(vals) + [chosen[1]]
    _error_axes(ax, counts, min(values) > 0, title)
    fig.tight_layout()
    return fig


def write_views_animation(path: Path, measured: np.ndarray, robot: np.ndarray, joints: np.ndarray,
                          rate_hz: float, fps: float = 15.0, n_spine: int | None = None, dpi: int = 80,
                          *, title: str = "", links: np.ndarray | None = None) -> Path:
    """Write the three views over time as a GIF at ``path`` and return ``path``.

    The arrays are as for :func:`views_figure` (metres); ``rate_hz`` (Hz) is
    the recording rate and ``fps`` the GIF's frame rate: video frame k shows
    the recording frame nearest to k / fps s
    (:func:`~spinedesign.outputs.animations.resample_frames`), with its time
    under the panels. Limits (mm) are fixed over the whole recording. The
    figure is 9.6 x 3.9 in at ``dpi``. Rendered into a temporary file beside
    ``path`` and moved onto it, so no half-written file is ever left.
    """
    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"path: {path} must end in .gif")
    if isinstance(dpi, bool) or not isinstance(dpi, (int, np.integer)) or dpi < 1:
        raise ValueError(f"dpi: must be a positive integer, got {dpi!r}")
    pose = _check_pose(measured, robot, joints, links, n_spine)
    frames = resample_frames(pose.n_frames, rate_hz, fps)
    return _save_animation(path, _views_animation(pose, rate_hz, title), frames, fps, int(dpi))


def view_limits(*arrays: np.ndarray, margin_mm: float = 30.0) -> Limits3:
    """Limits (mm) of x, y and z over all finite points of ``arrays`` ((..., 3), metres).

    Each coordinate's limits are centred on its finite range and all have the
    same span: the largest range plus ``margin_mm`` on each side, so every
    view is drawn at the same scale.
    """
    pts = np.concatenate([np.asarray(a, dtype=float).reshape(-1, 3) for a in arrays]) * MM_PER_M
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        raise ValueError("arrays: no finite points to set the axis limits from")
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    mid, half = (lo + hi) / 2, float((hi - lo).max()) / 2 + margin_mm
    return tuple((float(m - half), float(m + half)) for m in mid)  # type: ignore[return-value]


# --- validation -----------------------------------------------------------------


@dataclass(frozen=True)
class _Pose:
    """Validated posture arrays (metres) and the number of spine points."""

    measured: np.ndarray
    robot: np.ndarray
    joints: np.ndarray
    links: np.ndarray | None
    n_spine: int

    @property
    def n_frames(self) -> int:
        return len(self.robot)

    @property
    def kinds(self) -> tuple[str, ...]:
        """The kinds of line drawn, in drawing order."""
        return tuple(k for k in _POSE_STYLES
                     if not (k == "links" and self.links is None)
                     and not (k == "attached" and self.n_spine == self.robot.shape[1]))

    def arrays(self, frames) -> tuple[np.ndarray, ...]:
        """Every array at ``frames`` (an index or None for all), for the limits."""
        sel = slice(None) if frames is None else list(frames)
        out = (self.measured[sel], self.robot[sel], self.joints[sel])
        return out + (() if self.links is None else (self.links[sel],))

    def points(self, kind: str, i: int) -> np.ndarray:
        """The (K, 3) points (metres) of line ``kind`` at frame ``i``."""
        if kind == "robot":
            return self.robot[i, :self.n_spine]
        if kind == "attached":
            return self.robot[i, self.n_spine:]
        return getattr(self, kind)[i]


def _as_xyz(name: str, a: np.ndarray, allow_empty: bool = False) -> np.ndarray:
    """``a`` as a float (T, K, 3) array; ValueError naming ``name`` otherwise."""
    a = np.asarray(a, dtype=float)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"{name}: expected shape (T, K, 3) in metres (x forward, y up, z right), got {a.shape}")
    if a.shape[0] < 1 or (a.shape[1] < 1 and not allow_empty):
        raise ValueError(f"{name}: needs at least one frame and one point, got {a.shape}")
    return a


def _require_finite(name: str, a: np.ndarray, allow_nan: bool = False) -> None:
    """ValueError naming ``name`` and the first bad sample if ``a`` (T, K, 3) is not finite."""
    bad = np.isinf(a) if allow_nan else ~np.isfinite(a)
    if bad.any():
        t, k, _ = np.argwhere(bad)[0]
        what = "infinite" if allow_nan else "NaN or infinite"
        raise ValueError(f"{name}: {what} value at frame {t}, point {k}; positions must be finite")


def _same_frames(name: str, a: np.ndarray, n_frames: int) -> None:
    if len(a) != n_frames:
        raise ValueError(f"{name}: {len(a)} frames, robot has {n_frames}")


def _check_pose(measured, robot, joints, links, n_spine) -> _Pose:
    """The validated :class:`_Pose`; ValueError naming the first bad argument."""
    robot = _as_xyz("robot", robot)
    _require_finite("robot", robot)
    measured = _as_xyz("measured", measured)
    if measured.shape != robot.shape:
        raise ValueError(f"measured: shape {measured.shape} does not match robot {robot.shape} "
                         "(same frames and points expected)")
    _require_finite("measured", measured, allow_nan=True)
    joints = _as_xyz("joints", joints, allow_empty=True)
    _same_frames("joints", joints, len(robot))
    _require_finite("joints", joints)
    if links is not None:
        links = _as_xyz("links", links)
        _same_frames("links", links, len(robot))
        _require_finite("links", links)
    return _Pose(measured, robot, joints, links, _check_n_spine(n_spine, robot.shape[1]))


def _check_n_spine(n_spine: int | None, n_points: int) -> int:
    """``n_spine`` as an int in 1..n_points (None: all ``n_points``)."""
    if n_spine is None:
        return n_points
    if isinstance(n_spine, bool) or not isinstance(n_spine, (int, np.integer)) or not 1 <= n_spine <= n_points:
        raise ValueError(f"n_spine: must be an integer in 1..{n_points} (the robot's points), got {n_spine!r}")
    return int(n_spine)


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _check_frames(frames: Sequence[int], n_frames: int) -> list[int]:
    """``frames`` as a non-empty list of int indices into ``n_frames`` recording frames."""
    frames = list(frames)
    if not frames:
        raise ValueError("frames: empty; give at least one frame index")
    if not all(_is_int(f) for f in frames):
        raise ValueError(f"frames: expected integer frame indices, got {frames}")
    bad = [int(f) for f in frames if not 0 <= f < n_frames]
    if bad:
        raise ValueError(f"frames: indices must be in 0..{n_frames - 1}, got {bad}")
    return [int(f) for f in frames]


def _check_mm(name: str, v) -> float:
    """``v`` as a finite float >= 0 (mm)."""
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v) \
            or v < 0:
        raise ValueError(f"{name}: RMS error must be a finite number >= 0 mm, got {v!r}")
    return float(v)


def _check_count(name: str, n) -> int:
    """``n`` as an int >= 0 (a number of actuated axes)."""
    if not _is_int(n) or n < 0:
        raise ValueError(f"{name}: number of actuated axes must be an integer >= 0, got {n!r}")
    return int(n)


def _check_points(points) -> list[tuple[int, float, str]]:
    """``points`` as (n_axes, rms_mm, role) tuples; ValueError naming the bad entry."""
    out = []
    for k, p in enumerate(points):
        name = f"points[{k}]"
        if not isinstance(p, (tuple, list)) or len(p) != 3:
            raise ValueError(f"{name}: expected (n_axes, rms_mm, role), got {p!r}")
        if p[2] not in ROLES:
            raise ValueError(f"{name}: role must be one of {ROLES}, got {p[2]!r}")
        out.append((_check_count(name, p[0]), _check_mm(name, p[1]), str(p[2])))
    return out


def _check_best(best: Mapping[int, float]) -> list[tuple[int, float]]:
    """``best`` as (n_axes, rms_mm) pairs by increasing n_axes; at least one."""
    if not isinstance(best, Mapping) or not best:
        raise ValueError(f"best: expected a non-empty mapping n_axes -> rms_mm, got {best!r}")
    return sorted((_check_count(f"best[{n!r}]", n), _check_mm(f"best[{n!r}]", v)) for n, v in best.items())


def _check_chosen(chosen) -> tuple[int, float, str]:
    if not isinstance(chosen, (tuple, list)) or len(chosen) != 3:
        raise ValueError(f"chosen: expected (n_axes, rms_mm, label), got {chosen!r}")
    return _check_count("chosen", chosen[0]), _check_mm("chosen", chosen[1]), str(chosen[2])


# --- drawing --------------------------------------------------------------------


def _new_figure(size_in: tuple[float, float], dpi: float | None = None) -> Figure:
    """A figure of ``size_in`` (inches) on an Agg canvas (no pyplot)."""
    fig = Figure(figsize=size_in, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _views_axes(limits: Limits3, title: str) -> tuple[Figure, list[Axes]]:
    """The figure and its three square panels (side, front, above), limits (mm) set."""
    fig = _new_figure(VIEWS_SIZE_IN)
    axes = list(fig.subplots(1, 3))
    for ax, view in zip(axes, _VIEWS):
        _set_view(ax, view, limits)
        ax.set_title(view.title, fontsize=8)
        ax.set_xlabel(view.xlabel, fontsize=7)
        ax.set_ylabel(view.ylabel, fontsize=7)
        ax.tick_params(labelsize=6)
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(plot_text(title), fontsize=10)  # titles carry trial names: a $ is text
    return fig, axes


def _set_view(ax: Axes, view: _View, limits: Limits3) -> None:
    """Fix ``ax`` to the limits (mm) of ``view``'s coordinates, flipped as it says, equal aspect."""
    across, up = limits[view.across], limits[view.up]
    ax.set_xlim(*(across[::-1] if view.flip_across else across))
    ax.set_ylim(*(up[::-1] if view.flip_up else up))
    ax.set_aspect("equal", adjustable="box")


def _pose_lines(ax: Axes, kinds: Sequence[str], shade: float, labelled: bool, tag: str) -> dict[str, Line2D]:
    """Empty lines of ``kinds`` on ``ax``, drawn at ``shade`` (0 light .. 1 full);
    legend labels when ``labelled``; gid ``kind + tag``."""
    blue = matplotlib.colormaps["Blues"](shade)
    colours = {"links": dict(color="0.6", alpha=shade), "robot": dict(color=blue), "attached": dict(color=blue),
               "joints": dict(mec="r", alpha=shade), "measured": dict(color="k", alpha=shade)}
    lines = {}
    for kind in kinds:
        lines[kind], = ax.plot([], [], **_POSE_STYLES[kind], **colours[kind],
                               label=_POSE_LABELS[kind] if labelled else None, gid=kind + tag)
    return lines


def _set_pose(lines: Mapping[str, Line2D], pose: _Pose, i: int, view: _View) -> None:
    """Put frame ``i`` of ``pose`` into ``lines`` as ``view``'s (across, up) coordinates in mm."""
    for kind, line in lines.items():
        p = pose.points(kind, i) * MM_PER_M
        line.set_data(p[:, view.across], p[:, view.up])


def _frames_text(frames: Sequence[int]) -> str:
    if len(frames) == 1:
        return f"frame {frames[0]}"
    return f"frames {', '.join(map(str, frames))}\n(light to dark)"


def _views_animation(pose: _Pose, rate_hz: float, title: str):
    """The animated figure, its per-frame update function and the artists it moves."""
    fig, axes = _views_axes(view_limits(*pose.arrays(None)), title)
    panels = [(_pose_lines(ax, pose.kinds, 1.0, labelled=True, tag=""), view) for ax, view in zip(axes, _VIEWS)]
    axes[2].legend(loc="upper right", fontsize=6)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    clock = fig.text(0.5, 0.01, "", ha="center", va="bottom", fontsize=8)

    def update(i: int) -> None:
        for lines, view in panels:
            _set_pose(lines, pose, i, view)
        clock.set_text(f"t = {i / rate_hz:.2f} s")

    moving = tuple(line for lines, _ in panels for line in lines.values()) + (clock,)
    return fig, update, moving


def _spread(ns: Sequence[int], width: float = 0.2) -> np.ndarray:
    """x positions for points at axis counts ``ns``: those of one count spread
    evenly over n - width .. n + width in the order given (n alone)."""
    xs = np.asarray(ns, dtype=float)
    for n in set(ns):
        sel = np.flatnonzero(np.asarray(ns) == n)
        if len(sel) > 1:
            xs[sel] += np.linspace(-width, width, len(sel))
    return xs


def _error_axes(ax: Axes, counts: Sequence[int], log: bool, title: str) -> None:
    """Labels, integer x ticks over ``counts``, log (or linear) y, grid, legend and title."""
    ax.set_xlabel("number of actuated axes")
    ax.set_ylabel("RMS marker error (mm)")
    lo, hi = min(counts), max(counts)
    if hi - lo <= 25:
        ax.set_xticks(range(lo, hi + 1))
    else:
        ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    if log:
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.yaxis.set_minor_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        ax.tick_params(axis="y", which="minor", labelsize=7)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(plot_text(title), fontsize=10)
