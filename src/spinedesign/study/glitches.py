"""Single-sample and very short glitches in marker trajectories: found
before the plane is oriented and the chains fitted, reported per marker and
frame, and dropped as missing (:func:`find_glitches`, :func:`drop_glitches`).

A glitch (a spike, a ghost marker for a frame or a short mislabelling) is a
run of at most :data:`MAX_BURST` samples that leaves the marker's path and
comes back: each of its samples is far from the path that the samples on
either side of it draw (the straight line between the last sample before and
the first after it), by far more than the marker moves in a frame there, by
far more than the marker's own jitter over the trial, and by more than an
absolute floor. A real motion cannot do that: for the sample to sit that far
off, the marker would have had to move out and back many times faster than
it moved just before and just after. Beside a gap, or at the trial's ends,
the path is the one the two samples on the other side draw, continued at
their speed.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np

from spinedesign.recordings.trial import Trial

log = logging.getLogger(__name__)

#: The longest run of samples taken as a glitch, frames. Longer excursions
#: are left alone: they may be motion, and a gap that long is not a spike.
MAX_BURST = 3
#: A glitch is further than this from its neighbours' path, m (whatever the
#: rate). Calibrated on 50 real recordings (the bundled study and the public
#: samples: stoops, bows, squats, a drop jump, a tennis serve, a basketball
#: shot, at 30-250 Hz): a clean run of samples more than two steps off its
#: path is at most 21 mm off (a basketball player's pelvis, one-sided, at
#: the last frames), skin and noise a few millimetres.
FLOOR_M = 0.040
#: ... and further than this many times the marker's step per frame just
#: around it. A real sample sits at most about one step off the line through
#: its neighbours (a bounce: out at one speed, back at the same); clean runs
#: more than 20 mm off reach 1.3 steps (the tennis serve's arm at 50 Hz).
STEP_FACTOR = 4.0
#: ... and further than this many times the marker's median distance from
#: its neighbours' midpoint over the trial (its jitter, 0.03-6 mm in the
#: recordings checked, where the floor and the step rule the bar: this
#: raises it for a noisy tracker such as a depth camera).
JITTER_FACTOR = 10.0
#: Passes at most: each drops what it finds and looks again.
PASSES = 4
#: Glitches named in the warning; the rest are counted.
SHOWN = 3


@dataclass(frozen=True)
class Glitch:
    """One dropped sample: the marker's label and column, the frame (0-based)
    and how far it was from its neighbours' path, m."""

    label: str
    marker: int
    frame: int
    off_m: float


@dataclass(frozen=True)
class GlitchReport:
    """The glitches dropped from one trial, in frame order."""

    trial: str
    glitches: tuple[Glitch, ...]

    def __len__(self) -> int:
        return len(self.glitches)

    def message(self) -> str:
        """One line: how many samples were dropped, the first few by marker,
        frame (1-based, as the readers' messages and a TRC file's frame
        column count) and distance (mm), then how many more."""
        n = len(self.glitches)
        shown = ", ".join(f"{g.label} at frame {g.frame + 1} ({g.off_m * 1000:.0f} mm off its neighbours)"
                          for g in self.glitches[:SHOWN])
        more = f" and {n - SHOWN} more" if n > SHOWN else ""
        return f"{self.trial}: {n} sample{'s' if n != 1 else ''} dropped as {'a glitch' if n == 1 else 'glitches'}: " \
               f"{shown}{more}"

    def to_dict(self) -> list[dict]:
        """Plain data (JSON-serialisable): frames 1-based as in
        :meth:`message`, distances in mm."""
        return [{"marker": g.label, "frame": g.frame + 1, "off_mm": round(g.off_m * 1000, 1)} for g in self.glitches]


def find_glitches(positions: np.ndarray, rate_hz: float | None = None) -> np.ndarray:
    """Which samples are glitches: bool, shape (n_frames, n_markers), from
    positions (n_frames, n_markers, 3), m, NaN where missing. ``rate_hz`` is
    accepted for the record: the rule is in frames and metres, the same at
    any rate, since a glitch is judged against the marker's own steps."""
    return glitch_offsets(positions) > 0


def glitch_offsets(positions: np.ndarray) -> np.ndarray:
    """How far each glitched sample is from its neighbours' path, m, shape
    (n_frames, n_markers); 0 where the sample is no glitch. Runs until no
    new glitch appears, so that a glitch hidden by a neighbouring one (two
    spikes a frame apart) is found once that one is dropped."""
    off = np.zeros(np.shape(positions)[:2])
    cols = _may_glitch(np.asarray(positions, dtype=float))
    if not cols.any():
        return off
    p = np.array(positions, dtype=float)[:, cols]
    mine = np.zeros(p.shape[:2])
    for _ in range(PASSES):
        found = _offsets(p)
        new = (found > 0) & (mine == 0)
        if not new.any():
            break
        mine[new] = found[new]
        p[new] = np.nan
    off[:, cols] = mine
    return off


def _may_glitch(p: np.ndarray) -> np.ndarray:
    """Markers that can hold a glitch at all, bool (n_markers,). A run's
    samples lie off their path by at most 2 x (run length) x the largest step
    between consecutive samples around it (the path is built from those
    steps), so a marker whose every step is below FLOOR_M / (2 MAX_BURST)
    cannot clear the floor: it is skipped, which changes no result."""
    if len(p) < 2:
        return np.zeros(p.shape[1], bool)
    with np.errstate(invalid="ignore"):
        step = np.linalg.norm(np.diff(p, axis=0), axis=2)
    return np.nanmax(np.where(np.isnan(step), 0.0, step), axis=0) >= FLOOR_M / (2 * MAX_BURST)


def glitch_ratios(positions: np.ndarray) -> np.ndarray:
    """Every testable run's distance from its neighbours' path over the bar
    it must clear, shape (MAX_BURST, n_frames, n_markers), NaN where the run
    cannot be tested; a run whose ratio is above 1 is a glitch. For
    calibration: how close clean data comes to the bar."""
    p = np.asarray(positions, dtype=float)
    jitter = _jitter(p)
    return np.stack([_run_ratios(p, n, jitter)[0] for n in range(1, MAX_BURST + 1)])


def _offsets(p: np.ndarray) -> np.ndarray:
    jitter = _jitter(p)
    off = np.zeros(p.shape[:2])
    for n in range(1, MAX_BURST + 1):
        ratio, dist = _run_ratios(p, n, jitter)
        first, marker = np.nonzero(np.nan_to_num(ratio) > 1.0)  # runs of n found, by first frame
        for i in range(n):
            off[first + i, marker] = np.maximum(off[first + i, marker], dist[first, marker, i])
    return off


def _jitter(p: np.ndarray) -> np.ndarray:
    """Per marker, the median distance of a sample from its two neighbours'
    midpoint over the trial, m (0 when it cannot be measured)."""
    if len(p) < 3:
        return np.zeros(p.shape[1])
    e = np.linalg.norm(p[1:-1] - (p[:-2] + p[2:]) / 2, axis=2)
    seen = ~np.isnan(e)
    # np.nanmedian warns on a marker never seen with both neighbours.
    return np.array([np.median(e[seen[:, j], j]) if seen[:, j].any() else 0.0 for j in range(e.shape[1])])


def _run_ratios(p: np.ndarray, n: int, jitter: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For every run of ``n`` samples (indexed by its first frame): its
    ratio to the bar, (frames, markers), NaN where untestable, and each
    sample's distance from the path, (frames, markers, n), m."""
    frames = len(p)
    pad = np.full((frames + 2 * (n + 2), *p.shape[1:]), np.nan)
    pad[n + 2:n + 2 + frames] = p
    at = np.arange(frames) + n + 2  # padded index of each run's first sample

    def take(k: int) -> np.ndarray:  # the sample k frames after each run's first, (frames, markers, 3)
        return pad[at + k]

    before, before2, after, after2 = take(-1), take(-2), take(n), take(n + 1)
    run = np.stack([take(i) for i in range(n)], axis=2)  # (frames, markers, n, 3)
    path, testable = _path(before, before2, after, after2, n)
    dist = _norm(run - path)
    before3, after3 = take(-3), take(n + 2)
    step = np.nan_to_num(np.stack([_side_step(before, before2, before3), _side_step(after, after2, after3),
                                   _norm(after - before) / (n + 1)])).max(axis=0)  # the steps that can be measured
    bar = np.maximum(np.maximum(FLOOR_M, STEP_FACTOR * step), JITTER_FACTOR * jitter[None, :])
    ratio = np.where(testable & _ok(run).all(axis=2), dist.min(axis=2) / bar, np.nan)
    return ratio, dist


def _path(before: np.ndarray, before2: np.ndarray, after: np.ndarray, after2: np.ndarray,
          n: int) -> tuple[np.ndarray, np.ndarray]:
    """Where a run of ``n`` samples should be, (frames, markers, n, 3), m:
    on the line from the sample before it to the one after; beside a gap
    or at an end, the other side's last step continued through the run.
    And whether there is such a path, (frames, markers)."""
    k = np.arange(1, n + 1)[None, None, :, None]
    both = before[:, :, None] + (after - before)[:, :, None] * k / (n + 1)
    left = before[:, :, None] + (before - before2)[:, :, None] * k
    right = after[:, :, None] - (after2 - after)[:, :, None] * (n + 1 - k)
    has_b, has_a, has_left = _ok(before), _ok(after), _ok(before) & _ok(before2)
    path = np.where((has_b & has_a)[:, :, None, None], both, np.where(has_left[:, :, None, None], left, right))
    return path, (has_b & has_a) | has_left | (has_a & _ok(after2))


def _side_step(near: np.ndarray, next_: np.ndarray, far: np.ndarray) -> np.ndarray:
    """The marker's step per frame on one side of a run, m: the last step or
    the mean of the last two, whichever is smaller, so that a second glitch
    a frame or two away does not pass for fast motion (NaN if unmeasured)."""
    return np.fmin(_norm(near - next_), _norm(near - far) / 2)


def _norm(x: np.ndarray) -> np.ndarray:
    return np.linalg.norm(x, axis=-1)


def _ok(x: np.ndarray) -> np.ndarray:
    return ~np.isnan(x).any(axis=-1)


def glitch_report(trial: Trial, offsets: np.ndarray, name: str | None = None) -> GlitchReport:
    """The glitches of ``offsets`` (as :func:`glitch_offsets`) as a report."""
    frames, markers = np.nonzero(offsets > 0)  # in frame order
    return GlitchReport(name or trial.name, tuple(Glitch(trial.labels[m], int(m), int(f), float(offsets[f, m]))
                                                  for f, m in zip(frames, markers)))


def drop_glitches(trial: Trial, name: str | None = None) -> tuple[Trial, GlitchReport]:
    """The trial with its glitched samples set to NaN (missing), and the
    report; one warning (named ``name`` or the trial's name) when there are
    any. The trial itself is returned when there are none."""
    offsets = glitch_offsets(trial.positions)
    report = glitch_report(trial, offsets, name)
    if not len(report):
        return trial, report
    log.warning("%s", report.message())
    positions = trial.positions.copy()
    positions[offsets > 0] = np.nan
    return replace(trial, positions=positions), report
