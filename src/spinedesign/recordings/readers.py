"""Read and write motion-capture recordings as :class:`~spinedesign.recordings.trial.Trial`.

Every reader returns positions in metres, shape ``(n_frames, n_markers, 3)``,
float64, with NaN (all three coordinates together) for a missing sample.
Every problem with an input file raises :class:`~spinedesign.errors.DataError`
(or :class:`~spinedesign.errors.MarkerError` for marker-label problems) whose
message is one line that starts with the file path and says what is wrong.

Labels
------
Labels are kept as written, with only leading and trailing whitespace
removed: inner spaces (``"r should"``, ``"Unlabeled 1036"``) and subject
prefixes (``"Subj:C7"``) stay. A file may repeat a label: it still reads, and
the repetition only matters when the label is used (``Trial.marker`` and the
spine-point lookup raise MarkerError for an ambiguous label). A point whose
label is empty is named ``"(unnamed N)"``, N being its 1-based position among
the file's points, so that the rest of the file stays usable.

Supported formats
-----------------
``c3d``
    Binary C3D, read with ezc3d. Labels from ``POINT:LABELS`` (and
    ``LABELS2``, ... for files with more than 255 points). Points listed in
    ``POINT:ANGLES``, ``FORCES``, ``MOMENTS``, ``POWERS``, ``SCALARS`` or
    ``REACTIONS`` are model outputs, not markers, and are dropped (their
    count is ``meta["non_marker_points"]``). Rate from ``POINT:RATE``, units
    from ``POINT:UNITS`` (case-insensitive; ``"MM"`` is millimetres; absent
    means millimetres, the C3D convention). A sample is missing when its
    residual is negative. ``up_axis`` is set only when ``POINT:Y_SCREEN``
    names it. The frame count is ``POINT:FRAMES`` (the header's first/last
    frame words are often stale); a file is rejected as truncated only when
    its size cannot hold the frames it states (ezc3d itself silently returns
    the frames it could read). Big-endian (SGI/MIPS, processor type 86) files,
    which ezc3d does not read, are decoded here with numpy. A parameter
    section whose records do not chain as the standard says is read
    tolerantly (with a warning) when its records are otherwise readable.
``trc``
    OpenSim / Motion Analysis TRC, tab separated::

        PathFileType  4  (X/Y/Z)  name.trc
        DataRate CameraRate NumFrames NumMarkers Units OrigDataRate OrigDataStartFrame OrigNumFrames
        <values of the keys above>
        Frame#  Time  M1  <tab>  <tab>  M2 ...
                      X1  Y1  Z1  X2 ...
        <optional blank line>
        1  0.000  x  y  z ...

    The first two column titles may be spelled ``Frame#``/``Frame`` and
    ``Time``/``Times``/``time`` (any case). Blank (or ``NaN``) cells are
    missing. Rate from ``DataRate``, units from ``Units``. No up axis is
    stated.
``motive``
    OptiTrack Motive CSV export: a metadata row (``Format Version,...,
    Export Frame Rate,120,...,Length Units,Millimeters,...``), a blank row,
    then the rows ``Type``, ``Name``, ``ID`` (and ``Parent`` in newer
    versions), a row naming ``Position``/``Rotation``, the row
    ``Frame,Time (Seconds),X,Y,Z,...`` and the data. Older exports (Format
    Version 1.21 and earlier) leave the first two cells of the Type/Name/ID
    rows empty; those rows are then recognised by their order. Kept: the
    columns whose Type is ``Marker`` with component ``Position`` X/Y/Z, i.e.
    labelled markers, the measured markers of rigid bodies and skeletons
    (``"Rigid Body 1:Marker1"``, ``"Skeleton:C7"``) and unlabelled markers
    (``"Unlabeled 1000"``, ``"Unlabeled:108"``), names kept as is. Not kept:
    rigid-body and bone poses (their Position/Rotation columns), quality and
    error columns, and the ``Rigid Body Marker``/``Bone Marker`` columns,
    which are the solver's *expected* positions of the same physical markers
    (keeping them would count each marker twice); a file that has no
    ``Marker`` columns at all falls back to those expected positions. Rate
    from ``Export Frame Rate`` (else ``Capture Frame Rate``, else the time
    column); units from ``Length Units`` (absent: metres, as in old exports).
    The axis convention of an export is not recorded, so ``up_axis`` is None
    (Motive's default is +y).
``bvh``
    BioVision hierarchy. World joint positions by forward kinematics (see
    :func:`read_bvh`); labels are joint names and ``"<parent>_end"`` for End
    Sites. Units are not stated by BVH; default centimetres (pass
    ``units=`` otherwise, e.g. ``units=0.056444`` for CMU's BVH units).
    ``up_axis`` is ``"+y"`` (the BVH convention). Positions computed by
    forward kinematics are never treated as missing, even at the origin.
``csv``
    A ``.csv`` file is auto-detected: a first line starting with
    ``Format Version`` is a Motive export, anything else is the *generic wide
    CSV* described below.

Generic wide CSV
----------------
One header row, then one row per frame, comma separated::

    # units: mm            (optional comment lines before the header)
    time,C7_x,C7_y,C7_z,T10_x,T10_y,T10_z
    0.00,12.1,-40.2,1500.3,,,
    0.01,12.2,-40.1,1500.2,98.0,-2.6,1255.1

* ``time``: seconds, strictly increasing; the rate is ``1 / median(dt)``.
* ``<marker>_x``, ``<marker>_y``, ``<marker>_z`` for each marker (the marker
  name is everything before the last underscore; the suffix is
  case-insensitive). A name repeated (two ``A_x`` columns, ...) gives two
  markers labelled ``A``.
* Blank cells (or ``NaN``) are missing samples.
* Units: the ``units=`` argument, else a ``# units: <mm|cm|m|in|ft>`` comment
  line, else metres.

Units
-----
``units=`` (every reader) overrides the file's length unit: ``"mm"``,
``"cm"``, ``"m"``, ``"in"``, ``"ft"``, or a positive number of metres per file
unit (``0.0254``, ``"0.056444"``), for files in unusual units. The file's own
unit names may be any usual spelling (``Millimeters``, ``MM``, ``inches``).

Checks common to all formats
----------------------------
In every format except BVH, a sample whose three coordinates are exactly zero
is treated as missing (the usual "not tracked" fill value of capture systems).
A recording whose frames change scale by a large factor (e.g. a run of frames
in metres among millimetres) is rejected: the file mixes length units. A
frame is out of scale when the size of its marker cloud (the median distance
of its markers from their median point) is more than 20x larger or smaller
than the file's median, and the markers' (median) distance from the origin
changed by more than 20x the same way. Frames with fewer than two markers, or
with fewer than half the usual number, are not judged.

Limits
------
Only regular files are read: a folder, FIFO, device or socket is refused by
name after an ``os.stat`` (it is never opened, so a FIFO cannot block and
``/dev/zero`` cannot be read without end); see :func:`check_regular_file`.
A recording may be at most 2 GiB (:data:`MAX_RECORDING_BYTES`), a text
recording at most 1.25 GiB (:data:`MAX_TEXT_BYTES`), and hold at
most 2**25 marker samples, frames x points (:data:`MAX_SAMPLES`); counts
stated in a header (C3D ``POINT:FRAMES``/``USED``, TRC ``NumFrames`` x
``NumMarkers``, BVH ``Frames:``) are checked before anything is allocated.
Rates must lie in 0.01..100000 Hz (:data:`RATE_RANGE_HZ`), a numeric unit in
1e-9..1000 m (:data:`UNIT_RANGE_M`), and no coordinate may be more than
10 km from the origin (:data:`MAX_COORDINATE_M`). A message quotes at most a
short excerpt of the offending token (:func:`excerpt`), never a whole line.
Running out of memory while reading is reported as a one-line DataError.
C3D files are read by ezc3d in a child process with a memory and time limit
(:func:`spinedesign.files.isolated.run_isolated`), so a corrupt file that
crashes, exhausts or hangs the C++ reader is refused by name.
"""

from __future__ import annotations

import csv
import logging
import math
import os
import re
import struct
from collections.abc import Mapping
from io import BytesIO, StringIO
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import pandas as pd

from spinedesign.files.atomic import atomic_write_text
from spinedesign.files.isolated import IsolationFailure, run_isolated, signal_name
from spinedesign.files.reading import check_regular_file, excerpt, read_bounded, size_text
from spinedesign.errors import DataError, MarkerError, ProblemError, one_line
from spinedesign.recordings.trial import Trial

log = logging.getLogger(__name__)

__all__ = [
    "FORMATS",
    "read_trial",
    "read_c3d",
    "read_trc",
    "read_motive_csv",
    "read_bvh",
    "read_wide_csv",
    "write_trc",
    "write_wide_csv",
    "summarize",
]

#: Format names accepted by :func:`read_trial`.
FORMATS: tuple[str, ...] = ("c3d", "trc", "motive", "bvh", "csv")

_EXTENSIONS = {".c3d": "c3d", ".trc": "trc", ".bvh": "bvh", ".csv": "csv"}

#: Metres per unit.
_METRES_PER_UNIT = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "in": 0.0254, "ft": 0.3048}

_UNIT_ALIASES = {
    "mm": "mm", "millimeter": "mm", "millimeters": "mm", "millimetre": "mm",
    "millimetres": "mm",
    "cm": "cm", "centimeter": "cm", "centimeters": "cm", "centimetre": "cm",
    "centimetres": "cm",
    "m": "m", "meter": "m", "meters": "m", "metre": "m", "metres": "m",
    "in": "in", "inch": "in", "inches": "in",
    "ft": "ft", "foot": "ft", "feet": "ft",
}

_UNITS_EXPECTED = "mm, cm, m, in, ft, or a positive number of metres per file unit such as 0.0254"
_NUMERIC_UNIT = re.compile(r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(?:m)?\s*")

_MOTIVE_MAGIC = "Format Version"
_MOTIVE_LABEL_ROWS = ("Type", "Name", "ID", "Parent")
_MOTIVE_TYPES = {"Marker", "Rigid Body", "Rigid Body Marker", "Bone", "Bone Marker", "Skeleton",
                 "Force Plate", "Force Plate Marker", "Marker Set"}

_BVH_AXES = {"X": 0, "Y": 1, "Z": 2}
_BVH_CHANNELS = {f"{a}{kind}" for a in "XYZ" for kind in ("position", "rotation")}

#: Frames whose marker cloud is this many times larger or smaller than the file's median are mixed units.
_MIXED_UNITS_FACTOR = 20.0


# --------------------------------------------------------------------------
# Small shared helpers
# --------------------------------------------------------------------------


def _fail(path: Path | str, what: str) -> DataError:
    """A :class:`DataError` whose message is ``"<path>: <what>"`` on one line."""
    return DataError(one_line(f"{path}: {what}"))


#: Largest recording read, bytes (2 GiB). A text recording that size holds
#: about as many cells as :data:`MAX_SAMPLES` allows.
MAX_RECORDING_BYTES = 2 * 1024 ** 3

#: Most marker samples (frames x points) a recording may hold: 2**25, about
#: 33.5 million (e.g. 40 markers for 2 h at 120 Hz). The positions then take
#: 0.75 GiB (x, y, z as float64), and a reader holds about three such arrays
#: at its peak. Counts stated in a header are checked against it before
#: anything is allocated.
MAX_SAMPLES = 2 ** 25

#: Most cells (values between delimiters) and lines a text recording's data
#: may have: a frame has about 3 cells per marker and a few more.
_MAX_CELLS = 4 * MAX_SAMPLES
_MAX_LINES = MAX_SAMPLES

#: Largest text recording (TRC, CSV, BVH), bytes: MAX_SAMPLES samples of three
#: coordinates at about 13 characters each (digits, sign, point, delimiter),
#: 1.25 GiB. Larger text cannot be a recording spinedesign reads, and reading
#: it would need several times its size in memory.
MAX_TEXT_BYTES = 40 * MAX_SAMPLES

#: Bytes at the start of a text recording searched for a NUL (a binary file).
_TEXT_SNIFF_BYTES = 4096

#: A BVH skeleton's HIERARCHY section is a few kilobytes; more is not a skeleton.
_MAX_BVH_HIERARCHY_BYTES = 16 * 1024 ** 2

#: Sampling rates accepted from a file or an override, Hz.
RATE_RANGE_HZ = (0.01, 100_000.0)

#: Metres per file unit accepted for a numeric unit (a nanometre to a kilometre).
UNIT_RANGE_M = (1e-9, 1e3)

#: A marker further than this from the lab origin (metres, after the unit is
#: applied) is not a position: the file is corrupt or its units are wrong.
MAX_COORDINATE_M = 1e4

def _check_readable(path: Path) -> None:
    """Raise DataError unless ``path`` is a readable regular file of at most
    :data:`MAX_RECORDING_BYTES`."""
    check_regular_file(path, "file", MAX_RECORDING_BYTES)


def _recording_text(p: Path, rate_hz: float | None, units: object) -> str:
    """A text recording's contents, after the checks every text reader makes
    first: a readable regular file, valid rate and unit overrides, not empty."""
    _check_readable(p)
    _check_rate_override(rate_hz)
    _unit_override(units)
    text = _read_text(p)
    if not text or text.isspace():
        raise _fail(p, "file is empty")
    return text


def _check_samples(path: Path, n_frames: int, n_points: int, what: str = "") -> None:
    """Raise DataError if ``n_frames x n_points`` exceeds :data:`MAX_SAMPLES` (before allocating them)."""
    if n_frames * n_points > MAX_SAMPLES:
        said = f"{what} " if what else ""
        raise _fail(path, f"{said}{n_frames} frame(s) x {n_points} point(s) = {n_frames * n_points:,} samples, "
                          f"more than the {MAX_SAMPLES:,} spinedesign reads from one recording; "
                          "split it into shorter trials")


def _read_text(path: Path) -> str:
    """Read a text file as UTF-8 (BOM allowed), falling back to Latin-1; line ends become "\\n".

    A binary start (a NUL in the first 4 KiB: a sparse or renamed binary file)
    is refused before the rest is read, a file over :data:`MAX_TEXT_BYTES`
    before anything is read, and running out of memory while decoding is a
    DataError.
    """
    _check_text_start(path)
    raw = read_bounded(path, "text recording", MAX_TEXT_BYTES)
    if b"\x00" in raw[:_TEXT_SNIFF_BYTES]:  # the file changed since it was sniffed
        raise _fail(path, "is a binary file, not text")
    try:
        try:
            text = raw.decode("utf-8-sig")
        except UnicodeDecodeError:
            log.debug("%s: not UTF-8, decoding as Latin-1", path)
            text = raw.decode("latin-1")
        del raw  # the bytes are not needed while the line ends are replaced
        if "\r" in text:
            text = text.replace("\r\n", "\n").replace("\r", "\n")
    except MemoryError:
        raise _out_of_memory(path) from None
    return text


def _check_text_start(path: Path) -> None:
    """DataError if the first bytes of a text recording hold a NUL (it is binary)."""
    try:
        with path.open("rb") as handle:
            head = handle.read(_TEXT_SNIFF_BYTES)
    except OSError as exc:
        raise _fail(path, f"cannot be read ({exc.strerror or exc})") from None
    if b"\x00" in head:
        raise _fail(path, "is a binary file, not text")


def _out_of_memory(path: Path) -> DataError:
    """The one-line error for a recording that could not be read in the memory available."""
    try:
        size = f" ({size_text(path.stat().st_size)})"
    except OSError:
        size = ""
    return _fail(path, f"there is not enough memory to read this file{size}; the file is corrupt, or split it "
                       "into shorter trials")


def _take_lines(text: str, n: int, start: int = 0) -> tuple[list[str], int]:
    """The first ``n`` lines of ``text[start:]`` (without "\\n") and the index just after them."""
    lines: list[str] = []
    pos = start
    while len(lines) < n and pos < len(text):
        end = text.find("\n", pos)
        if end < 0:
            lines.append(text[pos:])
            return lines, len(text)
        lines.append(text[pos:end])
        pos = end + 1
    return lines, pos


def _normalize_unit(value: str) -> str | None:
    """Map a unit spelling ("MM", "Millimeters", "inches", ...) to "mm", "cm", "m", "in" or "ft"."""
    return _UNIT_ALIASES.get(value.strip().lower())


def check_units(units: object) -> str | None:
    """Check a length unit as given by the caller (``units=``, ``--units``, a
    trial's ``units`` key); return its unit label, or None for None.

    A named unit gives "mm", "cm", "m", "in" or "ft"; a positive number (or
    numeric string, optionally followed by "m") of metres per file unit,
    within :data:`UNIT_RANGE_M`, gives ``"<number> m"``. Raises ValueError
    saying what is wrong (without the value).
    """
    if units is None:
        return None
    value: float | None = None
    if isinstance(units, str):
        named = _normalize_unit(units)
        if named is not None:
            return named
        m = _NUMERIC_UNIT.fullmatch(units)
        if m:
            value = float(m.group(1))
    elif isinstance(units, (int, float, np.integer, np.floating)) and not isinstance(units, (bool, np.bool_)):
        value = float(units)
    if value is None:
        raise ValueError(f"unknown length unit (expected {_UNITS_EXPECTED})")
    if not (math.isfinite(value) and value > 0):
        raise ValueError("a numeric unit must be a positive, finite number of metres per file unit")
    if not UNIT_RANGE_M[0] <= value <= UNIT_RANGE_M[1]:
        raise ValueError(f"a numeric unit must be from {UNIT_RANGE_M[0]:g} to {UNIT_RANGE_M[1]:g} metres "
                         "per file unit")
    return f"{value:.10g} m"


def _unit_override(units: object) -> str | None:
    """Validate the caller's ``units=`` argument (see :func:`check_units`); ProblemError if it is bad."""
    try:
        return check_units(units)
    except ValueError as exc:
        raise ProblemError(f"units={units!r}: {exc}") from None


def _metres_per(unit: str) -> float:
    """Metres per file unit for a unit label from :func:`_resolve_units`."""
    if unit in _METRES_PER_UNIT:
        return _METRES_PER_UNIT[unit]
    return float(unit.split()[0])


def _resolve_units(path: Path, found: str | None, override: object, default: str) -> str:
    """Choose the length unit: the ``units=`` override, else the file's, else a default.

    Parameters
    ----------
    path : Path
        The file, for messages.
    found : str | None
        Unit as written in the file (any spelling), or None if not stated.
    override : str | float | None
        The caller's ``units=`` argument (see :func:`_unit_override`).
    default : str
        Unit to assume when neither is given.

    Returns
    -------
    str
        "mm", "cm", "m", "in", "ft", or ``"<number> m"`` for a numeric override.
    """
    unit = _unit_override(override)
    file_unit = None
    if found is not None and str(found).strip():
        file_unit = _normalize_unit(str(found))
        if file_unit is None and unit is None:
            raise DataError(one_line(f"{path}: unknown length unit {excerpt(str(found).strip())} (expected mm, cm, m, "
                                     "in or ft; give the unit with trials.units or the trial's units key)"),
                            settings=("trials.units",))
    if unit is not None:
        if file_unit is not None and file_unit != unit:
            log.warning("%s: file says units %s, using units=%r as requested", path, excerpt(str(found).strip()), unit)
        return unit
    if file_unit is not None:
        return file_unit
    log.debug("%s: no length unit stated, assuming %s", path, default)
    return default


def _rate_ok(rate_hz: float) -> bool:
    """Whether a rate lies in :data:`RATE_RANGE_HZ` (False for NaN and infinities)."""
    return RATE_RANGE_HZ[0] <= rate_hz <= RATE_RANGE_HZ[1]


def _check_rate_override(rate_hz: float | None) -> None:
    if rate_hz is not None and not _rate_ok(rate_hz):
        raise ProblemError(f"rate_hz={rate_hz!r}: must be a number of Hz from {RATE_RANGE_HZ[0]:g} "
                           f"to {RATE_RANGE_HZ[1]:g}")


def _resolve_rate(path: Path, found: float | None, override: float | None) -> float:
    """Choose the sampling rate in Hz: ``rate_hz=`` override, else the file's."""
    if override is not None:
        if found is not None and math.isfinite(found) and not math.isclose(found, override, rel_tol=1e-6):
            log.warning("%s: file says %.6g Hz, using rate_hz=%.6g as requested", path, found, override)
        return float(override)
    if found is None or not math.isfinite(found) or found <= 0:
        raise _fail(path, "no valid frame rate in the file (set the trial's rate_hz in a problem file)")
    if not _rate_ok(found):
        raise _fail(path, f"frame rate {found:.6g} Hz is outside {RATE_RANGE_HZ[0]:g}..{RATE_RANGE_HZ[1]:g} Hz "
                          "(set the trial's rate_hz in a problem file if the file is wrong)")
    return float(found)


def _snap_rate(rate: float) -> float:
    """Round a rate derived from a printed period (e.g. 1/0.0333333) to an integer if within 1e-4."""
    if not math.isfinite(rate):
        return float(rate)
    nearest = round(rate)
    if nearest > 0 and abs(rate - nearest) <= 1e-4 * rate:
        return float(nearest)
    return float(rate)


def _rate_from_times(path: Path, times: np.ndarray, line_numbers: Sequence[int] | None = None) -> float:
    """Sampling rate from a time column: 1 / median(dt), which must be strictly increasing.

    Parameters
    ----------
    path : Path
        The file, for messages.
    times : np.ndarray
        Shape (n_frames,), seconds.
    line_numbers : sequence of int | None
        1-based line number of each data row, to point at the offending row.
    """
    def where(k: int) -> str:
        return f"line {line_numbers[k]}" if line_numbers is not None else f"frame {k}"

    if not np.all(np.isfinite(times)):
        bad = int(np.flatnonzero(~np.isfinite(times))[0])
        raise _fail(path, f"time is blank or not a number at {where(bad)}")
    if times.size < 2:
        raise _fail(path, "needs at least two frames to infer the rate from the time column "
                          "(set the trial's rate_hz in a problem file)")
    with np.errstate(over="ignore", invalid="ignore"):  # times of 1e308 step by inf
        dt = np.diff(times)
    if np.any(dt <= 0):
        bad = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise _fail(path, f"time is not strictly increasing at {where(bad)} ({times[bad - 1]:g} then {times[bad]:g})")
    return _snap_rate(1.0 / float(np.median(dt)))


# --------------------------------------------------------------------------
# Numeric row blocks, located and checked with numpy (no Python loop per row)
# --------------------------------------------------------------------------

_SPACE_BYTES = np.zeros(256, dtype=bool)
_SPACE_BYTES[[9, 10, 11, 12, 13, 32]] = True


class _Rows:
    """The non-blank lines of a block of text (line ends already "\\n"), located with numpy.

    Only sorted byte positions (of newlines and delimiters) are computed over
    the whole block; per-line facts come from ``searchsorted`` on them, so the
    work per row is vectorised.

    Attributes
    ----------
    count : int
        Number of non-blank lines.
    line_numbers : np.ndarray
        1-based line number in the file of each non-blank line.
    """

    def __init__(self, text: str, first_line: int, delim: str | None, path: Path | None = None) -> None:
        self.delim = delim
        self.data = text.encode("utf-8")
        self.raw = raw = np.frombuffer(self.data, dtype=np.uint8)
        if path is not None:  # bound the position arrays below before making them
            self._check_size(path, raw, delim)
        newlines = np.flatnonzero(raw == 10)
        starts = np.concatenate(([0], newlines + 1))
        ends = np.concatenate((newlines, [raw.size]))
        if starts[-1] == raw.size:  # text ends with a newline: no last line
            starts, ends = starts[:-1], ends[:-1]
        self.line_starts, self.line_ends = starts, ends
        nonblank = ends > starts
        maybe = np.flatnonzero(nonblank)
        maybe = maybe[_SPACE_BYTES[raw[starts[maybe]]]]  # lines starting with whitespace: look closer
        if maybe.size:
            nonblank[maybe] = self._has(starts[maybe], ends[maybe], lambda b: ~_SPACE_BYTES[b])
        self.index = np.flatnonzero(nonblank)  # line index within the block
        self.whitespace_lines = np.flatnonzero(~nonblank & (ends > starts))
        self.starts = starts[self.index]
        self.ends = ends[self.index]
        self.line_numbers = first_line + self.index
        self.count = int(self.index.size)
        if delim is None:  # whitespace separated: count the starts of tokens
            content = ~_SPACE_BYTES[raw]
            token = np.flatnonzero(content[1:] & ~content[:-1]) + 1
            if raw.size and content[0]:
                token = np.concatenate(([0], token))
            self.fields = np.searchsorted(token, self.ends) - np.searchsorted(token, self.starts)
        else:
            self._delims = np.flatnonzero(raw == ord(delim))
            self._first_delim = np.searchsorted(self._delims, self.starts)
            self.fields = np.searchsorted(self._delims, self.ends) - self._first_delim + 1

    @staticmethod
    def _check_size(path: Path, raw: np.ndarray, delim: str | None) -> None:
        """DataError if the block has more lines or cells than a recording of :data:`MAX_SAMPLES` needs."""
        n_lines = int(np.count_nonzero(raw == 10))
        if n_lines > _MAX_LINES:
            raise _fail(path, f"has {n_lines:,} lines, more than the {_MAX_LINES:,} frames spinedesign reads "
                              "from one recording; split it into shorter trials")
        if delim is None:
            content = ~_SPACE_BYTES[raw]
            n_cells = int(np.count_nonzero(content[1:] & ~content[:-1]))
        else:
            n_cells = int(np.count_nonzero(raw == ord(delim)))
        if n_cells > _MAX_CELLS:
            raise _fail(path, f"has {n_cells:,} cells, more than a recording of {MAX_SAMPLES:,} marker samples "
                              "holds; split it into shorter trials")

    def _has(self, starts: np.ndarray, ends: np.ndarray, wanted) -> np.ndarray:
        """For each non-empty byte range [start, end): does any byte satisfy ``wanted`` (vectorised)?"""
        lengths = ends - starts
        offsets = np.cumsum(lengths) - lengths
        index = np.repeat(starts - offsets, lengths) + np.arange(int(lengths.sum()))
        hits = wanted(self.raw[index]).view(np.uint8)
        return np.maximum.reduceat(hits, offsets) > 0

    def line(self, k: int) -> str:
        """Text of the k-th non-blank line."""
        return self.data[self.starts[k]:self.ends[k]].decode("utf-8")

    def parse(self, path: Path, n_fields: int, usecols: Sequence[int], limit: int | None = None) -> np.ndarray:
        """Parse the first ``limit`` rows (default all) into numbers, checking each row's length.

        Parameters
        ----------
        path : Path
            The file, for messages.
        n_fields : int
            Number of fields every row must have. With a delimiter, extra
            trailing *empty* fields (e.g. a trailing tab) are tolerated.
        usecols : sequence of int
            Field indices to convert to numbers; other fields are not parsed.
        limit : int | None
            Parse only this many rows.

        Returns
        -------
        np.ndarray
            Shape (n_rows, len(usecols)), float64, NaN for blank or "NaN" cells.
        """
        cols = list(usecols)
        n = self.count if limit is None else min(limit, self.count)
        if n == 0:
            return np.empty((0, len(cols)))
        fields = self.fields[:n]
        ok = fields == n_fields
        if self.delim is not None:
            extra = np.flatnonzero(fields > n_fields)
            if extra.size:  # the fields beyond n_fields must hold nothing but delimiters and spaces
                after = self._delims[self._first_delim[extra] + n_fields - 1] + 1
                ends = self.ends[extra]
                n_delims = np.searchsorted(self._delims, ends) - (self._first_delim[extra] + n_fields)
                empty = (ends - after) == n_delims
                look = np.flatnonzero(~empty)
                if look.size:
                    delim = ord(self.delim)
                    empty[look] = ~self._has(after[look], ends[look], lambda b: ~_SPACE_BYTES[b] & (b != delim))
                ok[extra[empty]] = True
        if not ok.all():
            k = int(np.flatnonzero(~ok)[0])
            raise _fail(path, f"line {self.line_numbers[k]} has {fields[k]} values, expected {n_fields}")
        first, last = int(self.starts[0]), int(self.ends[n - 1])
        inner = self.whitespace_lines[(self.whitespace_lines > self.index[0]) & (self.whitespace_lines < self.index[n - 1])]
        if inner.size:  # whitespace-only lines would be read as rows of blanks: leave them out
            lines = np.arange(self.index[0], self.index[n - 1] + 1)
            keep = np.ones(lines.size, dtype=bool)
            keep[inner - self.index[0]] = False
            spans = np.minimum(self.line_ends[lines] + 1, self.raw.size) - self.line_starts[lines]
            data = self.raw[first:first + int(spans.sum())][np.repeat(keep, spans)].tobytes()
        else:
            data = self.data[first:last]
        width = int(fields.max())
        options = dict(sep=r"\s+") if self.delim is None else dict(sep=self.delim, skipinitialspace=True)
        try:
            frame = pd.read_csv(
                BytesIO(data),
                header=None,
                names=list(range(width)),
                usecols=cols,
                dtype=float,
                quoting=csv.QUOTE_NONE,
                skip_blank_lines=True,
                engine="c",
                encoding="utf-8",
                **options,
            )
        except (ValueError, pd.errors.ParserError, UnicodeDecodeError):
            self._raise_first_bad_cell(path, n, cols)
            raise _fail(path, "data rows could not be parsed as numbers") from None
        if len(frame) != n:
            raise _fail(path, f"data rows could not be parsed ({len(frame)} rows read, {n} expected)")
        return frame[cols].to_numpy(dtype=np.float64)

    def _raise_first_bad_cell(self, path: Path, n: int, cols: Iterable[int]) -> None:
        """Find the first cell that is not a number and raise a DataError naming it (error path only)."""
        cols = list(cols)
        for k in range(n):
            text = self.line(k)
            parts = text.split() if self.delim is None else text.split(self.delim)
            for c in cols:
                cell = parts[c].strip() if c < len(parts) else ""
                if not cell:
                    continue
                try:
                    float(cell)
                except ValueError:
                    raise _fail(path, f"line {self.line_numbers[k]}, column {c + 1}: {excerpt(cell)} "
                                      "is not a number") from None


# --------------------------------------------------------------------------
# Building the Trial
# --------------------------------------------------------------------------


def _finish(
    path: Path,
    fmt: str,
    labels: Sequence[str],
    positions: np.ndarray,
    unit: str,
    rate_hz: float,
    up_axis: str | None = None,
    meta: dict | None = None,
    zeros_are_missing: bool = True,
) -> Trial:
    """Clean labels, check shape, convert to metres, mark missing samples, check units, build the Trial.

    Parameters
    ----------
    positions : np.ndarray
        Shape (n_frames, n_markers, 3), in ``unit``.
    unit : str
        A unit label from :func:`_resolve_units`.
    zeros_are_missing : bool
        Treat samples with x = y = z = 0 exactly as missing.
    """
    labels = _clean_labels(path, labels)
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[2] != 3 or pos.shape[1] != len(labels):
        raise _fail(path, f"internal shape mismatch {pos.shape} for {len(labels)} markers")
    if pos.shape[0] == 0:
        raise _fail(path, "contains no frames")
    if pos.shape[1] == 0:
        raise _fail(path, "contains no markers")
    scale = _metres_per(unit)
    with np.errstate(over="ignore"):
        pos = pos * scale if scale != 1.0 else pos.copy()
    _check_coordinates(path, labels, positions, pos)
    missing = ~np.isfinite(pos).all(axis=2)
    if zeros_are_missing:
        missing |= (pos == 0.0).all(axis=2)
    pos[missing] = np.nan
    _check_mixed_units(path, pos)
    info = {"format": fmt}
    info.update(meta or {})
    trial = Trial(
        name=path.stem,
        labels=labels,
        positions=pos,
        rate_hz=float(rate_hz),
        source=path,
        file_units=unit,
        up_axis=up_axis,
        meta=info,
    )
    log.info(
        "%s: %s, %d frames x %d markers at %.6g Hz (%s), %.1f%% samples missing",
        path, fmt, trial.n_frames, trial.n_markers, trial.rate_hz, unit, 100.0 * missing.mean(),
    )
    return trial


def _check_coordinates(path: Path, labels: Sequence[str], as_read: np.ndarray, metres: np.ndarray) -> None:
    """DataError if a finite coordinate is more than :data:`MAX_COORDINATE_M` from the origin in metres.

    Such a value is no position in a capture volume: the file is corrupt or
    its unit is wrong. (It would also overflow the distances computed later.)
    """
    with np.errstate(invalid="ignore"):
        huge = np.abs(metres) > MAX_COORDINATE_M  # a coordinate made infinite by the unit is caught too
    if not huge.any():
        return
    huge &= np.isfinite(np.asarray(as_read, dtype=np.float64))
    if not huge.any():
        return
    frame, marker, axis = (int(i[0]) for i in np.nonzero(huge))
    raise _fail(path, f"frame {frame + 1}, marker {excerpt(labels[marker])}: {'xyz'[axis]} = "
                      f"{float(metres[frame, marker, axis]):.3g} m is no position in a capture volume (more than "
                      f"{MAX_COORDINATE_M:g} m from the origin); the file is corrupt or its units are wrong")


def _placeholder(index: int) -> str:
    """Name of the point at 0-based ``index`` whose label is empty in the file."""
    return f"(unnamed {index + 1})"


def _clean_labels(path: Path, labels: Sequence[str]) -> tuple[str, ...]:
    """Strip outer whitespace; name empty labels ``"(unnamed N)"``; note repeated labels in the log."""
    out = tuple(str(lab).strip() or _placeholder(i) for i, lab in enumerate(labels))
    if len(set(out)) != len(out):
        seen: set[str] = set()
        dups = sorted({lab for lab in out if lab in seen or seen.add(lab)})
        log.warning("%s: marker label(s) %s appear more than once; they cannot be used until renamed",
                    path, ", ".join(excerpt(d) for d in dups[:5]) + (", ..." if len(dups) > 5 else ""))
    return out


def _median_ignoring_nan(a: np.ndarray) -> np.ndarray:
    """Median of each row of a 2-D array, ignoring NaN (NaN where a row has none).

    np.nanmedian gives the same numbers but took 6 times as long on these
    blocks (45 vs 7 ms for 24,576 rows of 40) and warns on all-NaN rows."""
    s = np.sort(a, axis=1)  # NaN sorts last
    n = np.count_nonzero(~np.isnan(a), axis=1)
    lo = np.maximum((n - 1) // 2, 0)
    hi = np.minimum(n // 2, a.shape[1] - 1)
    rows = np.arange(a.shape[0])
    med = 0.5 * (s[rows, lo] + s[rows, hi])
    med[n == 0] = np.nan
    return med


_SIZE_CHUNK = 8192


def _cloud_sizes(pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame: marker-cloud size, distance from the lab origin, and number of markers.

    Parameters
    ----------
    pos : np.ndarray
        Shape (n_frames, n_markers, 3), NaN where missing.

    Returns
    -------
    sizes : np.ndarray
        Shape (n_frames,): median distance of the markers from their median
        point (NaN for a frame without markers).
    reach : np.ndarray
        Shape (n_frames,): median distance of the markers from the origin.
    counts : np.ndarray
        Shape (n_frames,), markers present.
    """
    n_frames, n_markers, _ = pos.shape
    sizes = np.empty(n_frames)
    reach = np.empty(n_frames)
    counts = np.count_nonzero(~np.isnan(pos[:, :, 0]), axis=1)
    for a in range(0, n_frames, _SIZE_CHUNK):  # chunks bound the memory; each chunk is vectorised
        block = pos[a:a + _SIZE_CHUNK]
        m = block.shape[0]
        centre = _median_ignoring_nan(block.transpose(0, 2, 1).reshape(m * 3, n_markers)).reshape(m, 3)
        sizes[a:a + m] = _median_ignoring_nan(np.linalg.norm(block - centre[:, None, :], axis=2))
        reach[a:a + m] = _median_ignoring_nan(np.linalg.norm(block, axis=2))
    return sizes, reach, counts


def _runs(frames: np.ndarray) -> list[tuple[int, int]]:
    """Runs of consecutive integers as (first, last)."""
    if frames.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(frames) != 1)
    firsts = np.concatenate(([frames[0]], frames[breaks + 1]))
    lasts = np.concatenate((frames[breaks], [frames[-1]]))
    return [(int(f), int(l)) for f, l in zip(firsts, lasts)]


def _frame_ranges(frames: np.ndarray, most: int = 3) -> str:
    """'frames 101-120 and 300-310 are' style text for 0-based frame indices (printed 1-based)."""
    runs = _runs(frames)
    parts = [f"{a + 1}" if a == b else f"{a + 1}-{b + 1}" for a, b in runs[:most]]
    if len(runs) > most:
        parts.append(f"{len(runs) - most} more range{'s' if len(runs) - most > 1 else ''}")
    listed = ", ".join(parts[:-1]) + " and " + parts[-1] if len(parts) > 1 else parts[0]
    return f"frame {listed} is" if frames.size == 1 else f"frames {listed} are"


def _factor_text(ratio: float) -> str:
    """A ratio >= 1 rounded to two significant digits, e.g. 1000, 25, 2.5."""
    return f"{float(f'{ratio:.2g}'):g}"


def _check_mixed_units(path: Path, pos: np.ndarray) -> None:
    """Raise DataError if some frames are in another length unit than the rest.

    A frame is judged when it has at least two markers and at least half the
    file's usual number. It is out of scale when its marker cloud (see
    :func:`_cloud_sizes`) is more than 20x larger or smaller than the file's
    median cloud *and* its markers' distance from the origin changed by more
    than 20x the same way: a unit change scales every coordinate, whereas
    markers that merely come close together do not move the cloud away from
    or towards the origin.
    """
    if pos.shape[1] < 2 or pos.shape[0] < 2:
        return
    sizes, reach, counts = _cloud_sizes(pos)
    present = counts[counts > 0]
    if present.size == 0:
        return
    min_markers = max(2, math.ceil(0.5 * float(np.median(present))))
    judged = (counts >= min_markers) & (sizes > 0) & (reach > 0)  # NaN compares False
    if np.count_nonzero(judged) < 2:
        return
    ref_size = float(np.median(sizes[judged]))
    ref_reach = float(np.median(reach[judged]))
    if not (ref_size > 0 and ref_reach > 0):
        return
    ratio = np.where(judged, sizes / ref_size, 1.0)
    moved = np.where(judged, reach / ref_reach, 1.0)
    factor = _MIXED_UNITS_FACTOR
    smaller = np.flatnonzero((ratio < 1.0 / factor) & (moved < 1.0 / factor))
    larger = np.flatnonzero((ratio > factor) & (moved > factor))
    if smaller.size == 0 and larger.size == 0:
        return
    parts = []
    if smaller.size:
        parts.append((smaller[0], f"{_frame_ranges(smaller)} about "
                                  f"{_factor_text(1.0 / float(np.median(ratio[smaller])))}x smaller"))
    if larger.size:
        parts.append((larger[0], f"{_frame_ranges(larger)} about "
                                 f"{_factor_text(float(np.median(ratio[larger])))}x larger"))
    parts.sort()
    what = " and ".join(text for _, text in parts)
    raise _fail(path, f"{what} than the rest; the file mixes length units")


def _format_table(lead: Sequence[np.ndarray], values: np.ndarray, sep: str, trailing_sep: bool = False) -> str:
    """Text rows from leading columns and a 2-D float array, formatted by pandas (not row by row).

    Floats are written with ``%.10g``; NaN becomes an empty cell (callers
    turn other non-finite values into NaN). With ``trailing_sep`` every row
    ends with a separator. Rows end with "\\n".
    """
    frame = pd.DataFrame(values, columns=range(len(lead), len(lead) + values.shape[1]))
    for i, column in enumerate(lead):
        frame.insert(i, i, column)
    if trailing_sep:
        frame[len(lead) + values.shape[1]] = ""
    return frame.to_csv(sep=sep, header=False, index=False, float_format="%.10g", na_rep="",
                        lineterminator="\n", quoting=csv.QUOTE_NONE, escapechar="\\")


# --------------------------------------------------------------------------
# Dispatch
# --------------------------------------------------------------------------


def read_trial(
    path: str | os.PathLike,
    fmt: str | None = None,
    units: str | float | None = None,
    rate_hz: float | None = None,
) -> Trial:
    """Read a motion-capture recording in any supported format.

    Parameters
    ----------
    path : str or os.PathLike
        The file (.c3d, .trc, .bvh or .csv).
    fmt : str | None
        Force a format: one of ``"c3d"``, ``"trc"``, ``"motive"``, ``"bvh"``,
        ``"csv"`` (``"csv"`` auto-detects Motive vs generic wide CSV). Default:
        from the extension.
    units : str | float | None
        Length unit of the file, overriding what the file states: "mm",
        "cm", "m", "in", "ft", or a positive number of metres per file unit
        (a float or a numeric string such as "0.0254" or "0.056444"). Needed
        for BVH files that are not in centimetres (CMU's BVH units are
        0.056444 m) and generic CSV files that are not in metres.
    rate_hz : float | None
        Sampling rate in Hz, overriding what the file states.

    Returns
    -------
    Trial
        Positions in metres, shape (n_frames, n_markers, 3); NaN = missing.

    Raises
    ------
    DataError
        Missing, empty, truncated, corrupt or unsupported file, or one that
        mixes length units.
    MarkerError
        Marker-label problems.
    ProblemError
        Invalid ``fmt``, ``units`` or ``rate_hz`` argument.
    """
    p = Path(path)
    if fmt is not None:
        kind = fmt.strip().lower()
        if kind not in FORMATS:
            raise ProblemError(f"format {fmt!r}: unknown (expected one of {', '.join(FORMATS)})")
    else:
        kind = _EXTENSIONS.get(p.suffix.lower(), "")
        if not kind:
            _check_readable(p)
            raise _fail(p, f"unknown file type {excerpt(p.suffix) if p.suffix else '(no extension)'}: recordings "
                           "are recognised by extension: .c3d, .trc, .bvh, or .csv (a Motive export or a wide CSV)")
    _unit_override(units)
    _check_readable(p)
    if kind == "csv":
        kind = "motive" if _looks_like_motive(p) else "wide_csv"
    reader = {
        "c3d": read_c3d,
        "trc": read_trc,
        "motive": read_motive_csv,
        "bvh": read_bvh,
        "wide_csv": read_wide_csv,
    }[kind]
    try:
        return reader(p, units=units, rate_hz=rate_hz)
    except MemoryError:  # counts are checked before allocating; this is what remains
        raise _out_of_memory(p) from None


def _looks_like_motive(path: Path) -> bool:
    """True if the first line of a CSV file starts with "Format Version" (a Motive export)."""
    try:
        with path.open("rb") as handle:
            head = handle.read(64)
    except OSError as exc:
        raise _fail(path, f"cannot be read ({exc.strerror or exc})") from None
    return head.lstrip(b"\xef\xbb\xbf").lstrip(b'"').startswith(_MOTIVE_MAGIC.encode())


# --------------------------------------------------------------------------
# C3D
# --------------------------------------------------------------------------

#: POINT parameters that list points which are model outputs, not markers.
_C3D_NON_MARKER_GROUPS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")

_C3D_MALFORMED_HINT = "re-export it from the capture software"

_C3D_NAME = re.compile(r"[\x21-\x7e]+")  # group and parameter names are printable ASCII

#: Memory ezc3d may take beyond what this process has, bytes: a base for the
#: library and Python objects, plus a multiple of the file's size (ezc3d holds
#: every sample as a C++ object, about 15 times its bytes in the file), at most
#: 1.5 GiB. A corrupt count makes it allocate without end; the limit stops it.
_C3D_MEMORY_BASE = 256 * 1024 ** 2
_C3D_MEMORY_PER_FILE_BYTE = 48
_C3D_MEMORY_MAX = 3 * 1024 ** 3 // 2

#: Seconds ezc3d may take: a base plus an allowance per MiB of file (it reads
#: tens of MiB/s; a corrupt parameter section can make it loop forever).
_C3D_TIMEOUT_BASE_S = 20.0
_C3D_TIMEOUT_PER_MIB_S = 1.0


class _EzC3DError(Exception):
    """ezc3d raised an exception (its message, passed back from the child process as text)."""


class _C3DReaderFailure(DataError):
    """The child process reading a C3D file crashed, ran out of memory or did not finish."""


def read_c3d(path: str | os.PathLike, units: str | float | None = None, rate_hz: float | None = None) -> Trial:
    """Read marker trajectories from a C3D file (ezc3d; big-endian files decoded here).

    Parameters
    ----------
    path : str or os.PathLike
        The .c3d file.
    units : str | float | None
        Override ``POINT:UNITS`` (see :func:`read_trial`).
    rate_hz : float | None
        Override ``POINT:RATE``.

    Returns
    -------
    Trial
        Positions in metres, shape (n_frames, n_markers, 3), markers only
        (points listed in ``POINT:ANGLES``, ``FORCES``, ... are dropped).
        Samples with a negative residual, non-finite or all-zero coordinates
        are NaN. ``meta`` holds ``first_frame`` (1-based, as in the file
        header), ``n_frames_header`` and ``non_marker_points``.
    """
    p = Path(path)
    _check_readable(p)
    _check_rate_override(rate_hz)
    _unit_override(units)
    header = _c3d_raw_header(p)
    if header["processor"] == 86:  # SGI/MIPS big-endian: ezc3d does not read these
        params, raw, residuals = _c3d_decode_raw(p, header)
        stated_params = params
    else:
        file_params = _c3d_file_parameters(p, header)  # as written: ezc3d rewrites POINT:FRAMES to what it read
        parsed = file_params is not None and header["processor"] == 84  # DEC floats (POINT:SCALE) are not parsed here
        _c3d_check_stated_size(p, header, file_params if file_params is not None else {}, parsed)
        n_long = _c3d_long_count(p, header, file_params) if file_params is not None else None
        if n_long is not None:  # POINT:FRAMES is a 16-bit word; ezc3d would stop at 65535 frames
            log.info("%s: POINT:FRAMES cannot count past 65535; reading the %d frames the file holds", p, n_long)
            params, raw, residuals = _c3d_decode_raw(p, header, n_frames=n_long)
            stated_params = params
        else:
            params, raw, residuals, tolerant = _c3d_read_ezc3d(p, header)
            usable = file_params is not None and not tolerant and _c3d_same_points(file_params, params)
            stated_params = file_params if usable else params
    point = _c3d_group(params, "POINT")
    _c3d_check_complete(p, header, raw.shape[2] if raw.ndim == 3 else 0, params, stated_params)

    n_points = raw.shape[1] if raw.ndim == 3 else 0
    labels = _c3d_labels(p, point, n_points)
    positions = np.transpose(raw[:3], (2, 1, 0)).copy()  # (frames, points, 3)
    if residuals.shape == (1,) + raw.shape[1:]:
        positions[np.transpose(residuals[0] < 0)] = np.nan
    keep = _c3d_marker_columns(point, labels)
    n_dropped = len(labels) - len(keep)
    if n_dropped:
        log.info("%s: dropped %d non-marker points (angles, forces, moments, powers, ...)", p, n_dropped)
        labels = [labels[j] for j in keep]
        positions = positions[:, keep]

    unit_text = _c3d_first(point, "UNITS")
    unit = _resolve_units(p, unit_text if isinstance(unit_text, str) else None, units, default="mm")
    rate_value = _c3d_first(point, "RATE")
    try:
        file_rate = float(rate_value) if rate_value is not None else None
    except (TypeError, ValueError):
        file_rate = None
    if file_rate is None or not math.isfinite(file_rate) or file_rate <= 0:
        file_rate = float(header.get("rate", 0.0)) or None
    rate = _resolve_rate(p, file_rate, rate_hz)
    up_axis = _c3d_up_axis(point)
    meta = {"first_frame": header.get("first_frame"), "n_frames_header": header.get("n_frames"),
            "non_marker_points": n_dropped}
    if header["processor"] == 86:
        meta["byte_order"] = "big-endian"
    return _finish(p, "c3d", labels, positions, unit, rate, up_axis=up_axis, meta=meta)


def _c3d_read_ezc3d(path: Path, header: dict) -> tuple[Mapping, np.ndarray, np.ndarray, bool]:
    """Parameters, points (4, n_points, n_frames), residuals (1, n_points, n_frames) via ezc3d,
    and whether the tolerant reading was needed.

    A parameter section that ezc3d rejects as non-standard (its records do not
    chain along their offsets) is read again with the records taken one after
    the other, with a warning: Intel files are then decoded here (ezc3d's own
    tolerant reading can loop forever on a corrupt section); DEC files go to
    ezc3d's tolerant reading once the records have been walked here safely.
    """
    try:  # imported here, so that each child process forked to read a file has it already
        import ezc3d  # noqa: F401
    except ImportError:  # pragma: no cover - ezc3d is a declared dependency
        raise _fail(path, "cannot read C3D files: the ezc3d package is not installed") from None
    try:
        params, raw, residuals = _c3d_ezc3d(path)
    except _EzC3DError as exc:  # ezc3d raises RuntimeError, OSError, IndexError, ...
        log.debug("%s: ezc3d: %s", path, exc)
        if "not standard" not in str(exc):
            raise _fail(path, _c3d_failure(exc)) from None
        malformed = ("the C3D parameter section is malformed (its records do not follow one another as the "
                     f"C3D standard requires); {_C3D_MALFORMED_HINT}")
        try:
            if header["processor"] == 84:
                params, raw, residuals = _c3d_decode_raw(path, header, sequential=True)
            else:
                _c3d_parameters(path, read_bounded(path, "file", MAX_RECORDING_BYTES), header, sequential=True)
                params, raw, residuals = _c3d_ezc3d(path, ignore_bad_formatting=True)
        except _C3DReaderFailure:  # the reader crashed, ran out of memory or time: say so
            raise
        except Exception as exc2:
            log.debug("%s: tolerant reading: %s", path, one_line(exc2))
            raise _fail(path, malformed) from None
        log.warning("%s: the C3D parameter section does not follow the C3D standard (its records do not "
                    "chain); read it anyway - check the labels and rate", path)
        return params, raw, residuals, True
    return params, raw, residuals, False


def _c3d_ezc3d(path: Path, ignore_bad_formatting: bool = False) -> tuple[dict, np.ndarray, np.ndarray]:
    """Parameters, points and residuals read by ezc3d in a child process (see
    :func:`~spinedesign.files.isolated.run_isolated`), so that a file which
    crashes ezc3d (a segfault), or makes it allocate or loop without end, is a
    DataError naming the file. The limits are :data:`_C3D_MEMORY_MAX` and
    friends.

    Raises
    ------
    _EzC3DError
        ezc3d refused the file (its message).
    DataError
        The reader crashed, ran out of memory or time, or the file has no POINT data.
    """
    size = path.stat().st_size
    memory = _c3d_memory_budget(size)
    timeout = _C3D_TIMEOUT_BASE_S + _C3D_TIMEOUT_PER_MIB_S * size / 1024 ** 2
    try:
        outcome = run_isolated(_c3d_ezc3d_child, str(path), ignore_bad_formatting,
                               memory_bytes=memory, timeout_s=timeout)
    except IsolationFailure as exc:
        message = _c3d_isolation_message(exc, size, memory, timeout)
        raise _C3DReaderFailure(one_line(f"{path}: {message}")) from None
    if isinstance(outcome, str):
        raise _EzC3DError(outcome)
    return outcome


def _c3d_memory_budget(size: int) -> int:
    """Bytes of memory ezc3d may take for a file of ``size`` bytes (see :data:`_C3D_MEMORY_MAX`)."""
    return min(_C3D_MEMORY_BASE + _C3D_MEMORY_PER_FILE_BYTE * size, _C3D_MEMORY_MAX)


def _c3d_isolation_message(exc: IsolationFailure, size: int, memory: int, timeout: float) -> str:
    """What to say when the child reading a C3D file did not return."""
    corrupt = "the file is corrupt"
    if exc.reason == "memory":
        if memory >= _C3D_MEMORY_MAX:  # a long legitimate file can need this much too
            corrupt += ", or too long to read: split it into shorter trials"
        return f"the C3D reader needed more than {size_text(memory)} of memory for this {size_text(size)} file; {corrupt}"
    if exc.reason == "timeout":
        return f"the C3D reader did not finish within {timeout:.0f} s on this {size_text(size)} file; {corrupt}"
    if exc.reason == "signal" and exc.signal_number is not None:
        number = exc.signal_number
        return f"the C3D reader crashed on this file (signal {number}, {signal_name(number)}); {corrupt}"
    return f"the C3D reader {exc}; {corrupt}"


def _c3d_ezc3d_child(path_text: str, ignore_bad_formatting: bool) -> tuple[dict, np.ndarray, np.ndarray] | str:
    """In the child process: ezc3d's parameters (as plain dicts: ezc3d's
    objects do not pickle), points and residuals, or ezc3d's error message."""
    import ezc3d

    try:
        if ignore_bad_formatting:
            c3d = ezc3d.c3d(path_text, ignore_bad_formatting=True)
        else:
            c3d = ezc3d.c3d(path_text)
    except MemoryError:
        raise
    except Exception as exc:  # noqa: BLE001 - ezc3d raises RuntimeError, OSError, IndexError, ...
        text = one_line(exc)
        if "bad_alloc" in text:  # a C++ allocation failed: the memory limit was hit
            raise MemoryError(text) from None
        return text or type(exc).__name__
    return _c3d_ezc3d_arrays(Path(path_text), c3d)


def _c3d_ezc3d_arrays(path: Path, c3d) -> tuple[dict, np.ndarray, np.ndarray]:
    """Parameters (plain dicts), points and residuals of an ezc3d object."""
    try:
        params = _c3d_plain(c3d["parameters"])
        raw = np.asarray(c3d["data"]["points"], dtype=np.float64)
        residuals = np.asarray(c3d["data"]["meta_points"]["residuals"], dtype=np.float64)
    except (KeyError, TypeError) as exc:
        raise _fail(path, f"has no POINT data ({one_line(exc)[:60]})") from None
    return params, raw, residuals


def _c3d_plain(value: object) -> object:
    """ezc3d's nested parameter Mappings as plain dicts (values kept), so they can be pickled."""
    if isinstance(value, Mapping):
        return {key: _c3d_plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_c3d_plain(item) for item in value]
    return value


def _c3d_failure(exc: BaseException) -> str:
    """What to tell the user when ezc3d cannot read a file, in C3D terms."""
    text = str(exc).lower()
    if "processor" in text:
        return ("is not a readable C3D file (the parameter section names an unknown processor type; "
                "expected Intel, DEC or SGI/MIPS)")
    if "parameter" in text:
        return f"the C3D parameter section is malformed (a parameter record cannot be decoded); {_C3D_MALFORMED_HINT}"
    return "file is truncated or corrupt (it cannot be decoded as C3D)"


def _c3d_raw_header(path: Path) -> dict:
    """Read the 512-byte C3D header directly (ezc3d rewrites the frame counts to what it read).

    Returns
    -------
    dict
        ``n_points``, ``analog_per_frame``, ``first_frame``, ``last_frame``,
        ``n_frames``, ``scale``, ``data_start`` (512-byte block), ``rate``,
        ``param_block``, ``processor`` (84 Intel, 85 DEC, 86 MIPS) and
        ``endian`` ('<' or '>').
    """
    try:
        with path.open("rb") as handle:
            block = handle.read(512)
            if len(block) < 512:
                raise _fail(path, "file is empty or truncated (shorter than a C3D header)" if block else "file is empty")
            param_block = block[0]
            if block[1] != 0x50 or param_block < 2:
                raise _fail(path, "is not a C3D file (bad header signature)")
            handle.seek((param_block - 1) * 512)
            param_head = handle.read(4)
    except OSError as exc:
        raise _fail(path, f"cannot be read ({exc.strerror or exc})") from None
    if len(param_head) < 4:
        raise _fail(path, "file is truncated (no parameter section)")
    processor = param_head[3]
    endian = ">" if processor == 86 else "<"  # 84 Intel, 85 DEC (little-endian ints), 86 MIPS
    words = struct.unpack(endian + "10H", block[2:22])
    first, last = words[2], words[3]
    scale = struct.unpack(endian + "f", block[12:16])[0] if processor != 85 else -1.0
    rate = struct.unpack(endian + "f", block[20:24])[0] if processor != 85 else 0.0
    return {
        "n_points": words[0],
        "analog_per_frame": words[1],
        "first_frame": first,
        "last_frame": last,
        "n_frames": max(last - first + 1, 0),
        "scale": scale,
        "data_start": words[7],
        "rate": rate if math.isfinite(rate) else 0.0,
        "param_block": param_block,
        "processor": processor,
        "endian": endian,
    }


def _c3d_group(params: Mapping, name: str) -> Mapping:
    """One parameter group (ezc3d's parameters are a Mapping, not a dict), or an empty dict."""
    group = params.get(name) if isinstance(params, Mapping) else None
    return group if isinstance(group, Mapping) else {}


def _c3d_int(value) -> int | None:
    """A C3D integer parameter value as a non-negative int (16-bit words are unsigned), or None."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    if not math.isfinite(number):
        return None
    number = int(number)
    return number + 65536 if -32768 <= number < 0 else number


def _c3d_frames_stated(header: dict, params: dict) -> int:
    """Number of frames the file states: POINT:FRAMES (TRIAL:ACTUAL_* for long files), else the header."""
    point = _c3d_group(params, "POINT")
    stated = _c3d_int(_c3d_first(point, "FRAMES"))
    if not stated:
        stated = header["n_frames"]
    trial = _c3d_group(params, "TRIAL")
    try:  # files longer than 65535 frames state the range in TRIAL:ACTUAL_*_FIELD (two 16-bit words)
        start = [int(v) & 0xFFFF for v in np.ravel(trial["ACTUAL_START_FIELD"]["value"])]
        end = [int(v) & 0xFFFF for v in np.ravel(trial["ACTUAL_END_FIELD"]["value"])]
        long_count = (end[0] + 65536 * end[1]) - (start[0] + 65536 * start[1]) + 1
        if (stated >= 65535 or header["last_frame"] == 65535) and long_count > stated:
            stated = long_count
    except (KeyError, IndexError, TypeError, ValueError):
        pass
    return stated


def _c3d_layout(header: dict, params: dict) -> tuple[int, int, int]:
    """(byte offset of the data, bytes per frame, bytes per value) from parameters, else the header."""
    point = _c3d_group(params, "POINT")
    scale = header["scale"]
    try:  # ezc3d decodes the parameter in any processor format (DEC floats are not IEEE)
        scale = float(_c3d_first(point, "SCALE"))
    except (TypeError, ValueError):
        pass
    n_points = _c3d_int(_c3d_first(point, "USED"))
    if n_points is None:
        n_points = header["n_points"]
    data_start = _c3d_int(_c3d_first(point, "DATA_START")) or header["data_start"]
    bytes_per_value = 4 if scale < 0 else 2
    frame_bytes = (4 * n_points + header["analog_per_frame"]) * bytes_per_value
    return (max(data_start, 1) - 1) * 512, frame_bytes, bytes_per_value


def _c3d_check_complete(path: Path, header: dict, n_read: int, params: Mapping, stated_params: Mapping) -> None:
    """Raise DataError if the file's size cannot hold the frames it states (or that were read).

    The header's first/last frame words are not trusted (exporters often leave
    them stale); the count is ``POINT:FRAMES`` as written in the file (see
    :func:`_c3d_frames_stated`; ``stated_params`` are the parameters parsed
    from the file, since ezc3d rewrites POINT:FRAMES to the frames it read).
    """
    stated = _c3d_frames_stated(header, stated_params)
    offset, frame_bytes, _ = _c3d_layout(header, params)
    expected = max(stated, n_read)
    size = path.stat().st_size
    if frame_bytes > 0 and size < offset + expected * frame_bytes:
        room = max((size - offset) // frame_bytes, 0)
        raise _fail(path, f"file is truncated (it states {expected} frames but has room for only {room})")
    if n_read < stated:
        log.warning("%s: the file states %d frames but only %d could be read", path, stated, n_read)


def _c3d_points_stated(header: dict, params: Mapping) -> int:
    """Number of points per frame: POINT:USED, else the header's count."""
    n_points = _c3d_int(_c3d_first(_c3d_group(params, "POINT"), "USED"))
    return header["n_points"] if n_points is None else n_points


def _c3d_check_stated_size(path: Path, header: dict, params: Mapping, parsed: bool = False) -> None:
    """Before ezc3d allocates anything: DataError if the frames x points the
    file states exceed :data:`MAX_SAMPLES`, or if its size cannot hold the
    frames it states (checked whatever the count when ``parsed``, i.e. the
    parameter section was parsed here: the header's own count is often stale)."""
    stated = _c3d_frames_stated(header, params)
    n_points = _c3d_points_stated(header, params)
    if stated * n_points <= MAX_SAMPLES and not parsed:
        return
    offset, frame_bytes, _ = _c3d_layout(header, params)
    size = path.stat().st_size
    if frame_bytes > 0 and size < offset + stated * frame_bytes:
        room = max((size - offset) // frame_bytes, 0)
        raise _fail(path, f"file is truncated (it states {stated} frames but has room for only {room})")
    _check_samples(path, stated, n_points, "the file states")


def _c3d_file_parameters(path: Path, header: dict) -> dict | None:
    """The parameter section as written in the file (integers and text only are reliable
    for DEC files), or None if it cannot be parsed here."""
    try:
        with path.open("rb") as handle:
            if header["data_start"] > header["param_block"]:
                data = handle.read((header["data_start"] - 1) * 512)
            else:
                data = handle.read()
        return _c3d_parameters(path, data, header)
    except (OSError, DataError, struct.error, ValueError, IndexError) as exc:
        log.debug("%s: parameter section not parsed directly (%s)", path, one_line(exc))
        return None


def _c3d_same_points(mine: Mapping, theirs: Mapping) -> bool:
    """Whether the parameters parsed here and ezc3d's agree on POINT:USED (a sanity check)."""
    used = _c3d_int(_c3d_first(_c3d_group(mine, "POINT"), "USED"))
    if used != _c3d_int(_c3d_first(_c3d_group(theirs, "POINT"), "USED")):
        log.debug("parameter section parsed directly disagrees with ezc3d on POINT:USED; not used")
        return False
    return True


def _c3d_first(group: dict, name: str):
    """First value of a C3D parameter, stripped if text, or None if absent."""
    try:
        values = group[name]["value"]
    except (KeyError, TypeError):
        return None
    if isinstance(values, np.ndarray):
        values = values.ravel()
    try:
        if len(values) == 0:
            return None
        value = values[0]
    except TypeError:
        value = values
    return value.strip() if isinstance(value, str) else value


def _c3d_labels(path: Path, point: dict, n_points: int) -> list[str]:
    """Point labels from POINT:LABELS, LABELS2, LABELS3, ... (outer whitespace stripped; empty or
    missing ones named "(unnamed N)")."""
    labels: list[str] = []
    keys = ["LABELS"] + [f"LABELS{i}" for i in range(2, 100)]
    for key in keys:
        if key not in point:
            break
        labels.extend(str(v).strip() for v in point[key]["value"])
    if len(labels) < n_points:
        log.warning("%s: %d points but only %d labels in POINT:LABELS; the others are named '(unnamed N)'",
                    path, n_points, len(labels))
        labels += [""] * (n_points - len(labels))
    return [lab or _placeholder(j) for j, lab in enumerate(labels[:n_points])]


def _c3d_marker_columns(point: dict, labels: Sequence[str]) -> list[int]:
    """Indices of the points that are markers: not listed in POINT:ANGLES, FORCES, MOMENTS, ...

    A listed name matches a point label exactly, or the label without its
    subject prefix ("Subj:LKneeAngles" matches "LKneeAngles").
    """
    listed: set[str] = set()
    for key in _C3D_NON_MARKER_GROUPS:
        entry = point.get(key) if isinstance(point, Mapping) else None
        if not isinstance(entry, Mapping):
            continue
        values = entry.get("value", [])
        if isinstance(values, np.ndarray) and values.dtype.kind not in "US":
            continue  # a numeric parameter of that name is not a list of labels
        listed.update(str(v).strip() for v in values if str(v).strip())
    if not listed:
        return list(range(len(labels)))
    return [j for j, lab in enumerate(labels) if lab not in listed and lab.rsplit(":", 1)[-1] not in listed]


def _c3d_up_axis(point: dict) -> str | None:
    """Up axis from POINT:Y_SCREEN (the axis shown pointing up), e.g. "+Z" -> "+z"."""
    value = _c3d_first(point, "Y_SCREEN")
    if isinstance(value, str):
        m = re.fullmatch(r"([+-]?)\s*([XYZ])", value.strip().upper())
        if m:
            return f"{m.group(1) or '+'}{m.group(2).lower()}"
    return None


def _c3d_malformed(path: Path, what: str) -> DataError:
    return _fail(path, f"the C3D parameter section is malformed ({what}); {_C3D_MALFORMED_HINT}")


def _c3d_parameters(path: Path, data: bytes, header: dict, sequential: bool = False) -> dict:
    """Parse the parameter section with the header's byte order (big-endian files, frame counts).

    Records are followed along their offsets, as the standard says; with
    ``sequential`` each record is taken to start where the previous one's
    description ends (for sections whose offsets are wrong). The walk is
    bounded: a section that does not end properly raises DataError.

    Returns
    -------
    dict
        ``{group: {parameter: {"value": ...}}}`` like ezc3d: text parameters
        as a list of strings (trailing spaces removed), numbers as a flat
        numpy array.
    """
    endian = header["endian"]
    start = (header["param_block"] - 1) * 512
    pos = start + 4
    n_blocks = data[start + 2] if start + 2 < len(data) else 0
    section_end = min(len(data), start + 512 * n_blocks) if n_blocks else len(data)
    group_names: dict[int, str] = {}
    by_group: dict[int, dict] = {}
    for _ in range(100000):  # bounded walk along the records
        if pos + 2 > len(data):
            raise _c3d_malformed(path, "it runs past the end of the file")
        n_chars = struct.unpack("b", data[pos:pos + 1])[0]
        if n_chars == 0:
            break
        gid = struct.unpack("b", data[pos + 1:pos + 2])[0]
        name_end = pos + 2 + abs(n_chars)
        if name_end + 2 > len(data):
            raise _c3d_malformed(path, "it runs past the end of the file")
        name = data[pos + 2:name_end].decode("latin-1").strip().upper()
        if not _C3D_NAME.fullmatch(name):
            raise _c3d_malformed(path, "a record has a name that is not printable text")
        offset = struct.unpack(endian + "h", data[name_end:name_end + 2])[0]
        body = name_end + 2
        end = body  # end of the record (after its description)
        if gid < 0:
            group_names[-gid] = name
            end = body + 1 + (data[body] if body < len(data) else 0)
        elif gid > 0:
            if body + 2 > len(data):
                raise _c3d_malformed(path, f"parameter {excerpt(name)} runs past the end of the file")
            kind = struct.unpack("b", data[body:body + 1])[0]
            n_dims = data[body + 1]
            dims = list(data[body + 2:body + 2 + n_dims])
            at = body + 2 + n_dims
            count = math.prod(dims)  # exact: a corrupt record's dimensions can overflow int64
            if kind not in (-1, 1, 2, 4):
                raise _c3d_malformed(path, f"parameter {excerpt(name)} has an unknown data type")
            nbytes = abs(kind) * count
            if at + nbytes > len(data):
                raise _c3d_malformed(path, f"parameter {excerpt(name)} runs past the end of the file")
            chunk = data[at:at + nbytes]
            if kind == -1:
                if len(dims) <= 1:
                    value: object = [chunk.decode("latin-1").rstrip(" \x00")]
                else:
                    width, n_strings = dims[0], math.prod(dims[1:])
                    value = [chunk[i * width:(i + 1) * width].decode("latin-1").rstrip(" \x00")
                             for i in range(n_strings)] if width else []
            elif kind == 1:
                value = np.frombuffer(chunk, dtype=np.int8).astype(np.int64)
            elif kind == 2:
                value = np.frombuffer(chunk, dtype=endian + "i2").astype(np.int64)
            else:
                value = np.frombuffer(chunk, dtype=endian + "f4").astype(np.float64)
            by_group.setdefault(gid, {})[name] = {"value": value}
            end = at + nbytes + 1 + (data[at + nbytes] if at + nbytes < len(data) else 0)
        if offset == 0:
            break
        nxt = end if sequential else name_end + offset
        if nxt <= pos or nxt > section_end:
            raise _c3d_malformed(path, "a record points outside the section")
        pos = nxt
    return {group_names.get(gid, f"GROUP{gid}"): group for gid, group in by_group.items()}


def _c3d_long_count(path: Path, header: dict, params: Mapping) -> int | None:
    """Frames an Intel file holds beyond 65535 when POINT:FRAMES is the 16-bit maximum and no
    TRIAL:ACTUAL_* range says more (as ezc3d itself writes long files), else None."""
    if header["processor"] != 84 or _c3d_frames_stated(header, params) != 65535:
        return None
    offset, frame_bytes, _ = _c3d_layout(header, params)
    room = (path.stat().st_size - offset) // frame_bytes if frame_bytes else 0
    return int(room) if room > 65535 else None


def _c3d_decode_raw(path: Path, header: dict, n_frames: int | None = None,
                    sequential: bool = False) -> tuple[dict, np.ndarray, np.ndarray]:
    """Decode a C3D file without ezc3d (for byte orders ezc3d cannot read, and files longer than
    POINT:FRAMES can count), vectorised with numpy.

    ``n_frames`` overrides the stated frame count (trailing all-zero frames,
    i.e. block padding, are then dropped); ``sequential`` reads the
    parameter records one after the other (see :func:`_c3d_parameters`).

    Returns
    -------
    params : dict
        As :func:`_c3d_parameters`.
    points : np.ndarray
        Shape (4, n_points, n_frames), coordinates in file units (row 3 is 1).
    residuals : np.ndarray
        Shape (1, n_points, n_frames); -1 where the sample is invalid.
    """
    data = read_bounded(path, "file", MAX_RECORDING_BYTES)
    params = _c3d_parameters(path, data, header, sequential=sequential)
    point = _c3d_group(params, "POINT")
    scale = header["scale"]
    try:
        scale = float(_c3d_first(point, "SCALE"))
    except (TypeError, ValueError):
        pass
    if not math.isfinite(scale) or scale == 0:
        raise _c3d_malformed(path, "POINT:SCALE is zero or not a number")
    n_points = _c3d_int(_c3d_first(point, "USED"))
    if n_points is None:
        n_points = header["n_points"]
    offset, frame_bytes, bytes_per_value = _c3d_layout(header, params)
    stated = _c3d_frames_stated(header, params) if n_frames is None else n_frames
    room = max((len(data) - offset) // frame_bytes, 0) if frame_bytes else 0
    count = min(stated, room)
    _check_samples(path, count, n_points)
    words = frame_bytes // bytes_per_value
    dtype = np.dtype(header["endian"] + ("f4" if scale < 0 else "i2"))
    values = np.frombuffer(data, dtype=dtype, count=count * words, offset=offset) if count else np.empty(0, dtype)
    values = values.reshape(count, words)
    if n_frames is not None and count:
        used = np.flatnonzero(values.any(axis=1))
        count = int(used[-1]) + 1 if used.size else 0
        values = values[:count]
    cells = values[:, :4 * n_points].reshape(count, n_points, 4)
    if scale < 0:  # floating point: coordinates as stored; the 4th word holds the residual word as a number
        xyz = cells[..., :3].astype(np.float64)
        word = np.nan_to_num(cells[..., 3], nan=-1.0).astype(np.int64)
    else:
        xyz = cells[..., :3].astype(np.float64) * scale
        word = cells[..., 3].astype(np.int64)
    residual = np.where(word < 0, -1.0, (word & 0xFF) * abs(scale))
    points = np.ones((4, n_points, count))
    points[:3] = np.transpose(xyz, (2, 1, 0))
    return params, points, np.transpose(residual, (1, 0))[None]


# --------------------------------------------------------------------------
# TRC
# --------------------------------------------------------------------------


def read_trc(path: str | os.PathLike, units: str | float | None = None, rate_hz: float | None = None) -> Trial:
    """Read an OpenSim / Motion Analysis TRC marker file.

    Parameters
    ----------
    path : str or os.PathLike
        The .trc file (tab separated).
    units : str | float | None
        Override the header ``Units`` (see :func:`read_trial`).
    rate_hz : float | None
        Override the header ``DataRate``.

    Returns
    -------
    Trial
        Positions in metres, shape (n_frames, n_markers, 3); blank cells NaN.
        ``meta`` holds ``first_frame`` (the first Frame# value) and
        ``time_start_s``.
    """
    p = Path(path)
    text = _recording_text(p, rate_hz, units)
    lines, data_at = _take_lines(text, 5)
    first = lines[0].split()
    if not first or first[0] != "PathFileType":
        raise _fail(p, "is not a TRC file (line 1 does not start with 'PathFileType')")
    if len(lines) < 5:
        raise _fail(p, f"file is truncated (header has {len(lines)} of 5 lines)")
    header = _trc_header(p, lines[1], lines[2])
    stated = header.get("NumMarkers")
    stated_frames = _to_int(header.get("NumFrames"))
    if stated_frames is not None and _to_int(stated) is not None:
        _check_samples(p, max(stated_frames, 0), max(_to_int(stated), 0), "line 3 states")
    labels = _trc_labels(p, lines[3], _to_int(stated))
    n_markers = len(labels)
    if stated is not None and _to_int(stated) != n_markers:
        raise _fail(p, f"line 4 names {n_markers} markers but NumMarkers is {excerpt(stated)}")

    if n_markers and "X1" not in lines[4].split():
        raise _fail(p, "line 5 should hold the coordinate labels X1 Y1 Z1 X2 ...")
    body = text[data_at:]
    first_cell = re.search(r"\S", body)
    if first_cell is None:
        raise _fail(p, "contains no frames")
    sample, _ = _take_lines(body, 1, first_cell.start())
    rows = _Rows(body, 6, "\t" if "\t" in sample[0] else None, p)  # some writers use spaces; then no blank cells
    if rows.count == 0:
        raise _fail(p, "contains no frames")
    n_fields = 2 + 3 * n_markers
    _check_samples(p, rows.count, n_markers)
    data = rows.parse(p, n_fields, range(n_fields))
    _check_frame_count(p, "NumFrames", header, rows.count, more="; reading all rows")

    positions = data[:, 2:].reshape(rows.count, n_markers, 3)
    times = data[:, 1]
    unit = _resolve_units(p, header.get("Units"), units, default="mm")
    file_rate = _to_float(header.get("DataRate"))
    if (file_rate is None or file_rate <= 0) and rate_hz is None:
        file_rate = _rate_from_times(p, times, rows.line_numbers)
    rate = _resolve_rate(p, file_rate, rate_hz)
    meta = {
        "first_frame": _frame_number(data[0, 0]),
        "time_start_s": float(times[0]) if math.isfinite(times[0]) else 0.0,
        "trc_header": header,
    }
    return _finish(p, "trc", labels, positions, unit, rate, up_axis=None, meta=meta)


def _to_int(value: str | None) -> int | None:
    """A count as written in a header ("120", "120.0"), or None if it is not a finite number."""
    try:
        return int(float(value)) if value is not None else None
    except (ValueError, OverflowError):  # OverflowError: "inf", "1e400"
        return None


def _frame_number(value: float) -> int | None:
    """A frame number read from a data cell, or None if it is not a plausible one."""
    return int(value) if math.isfinite(value) and abs(value) < 2 ** 53 else None


def _to_float(value: str | None) -> float | None:
    try:
        return float(value) if value is not None else None
    except ValueError:
        return None


def _trc_header(path: Path, key_line: str, value_line: str) -> dict[str, str]:
    """Map the TRC header keys (line 2) to their values (line 3)."""
    keys = key_line.split()
    values = value_line.split()
    if "NumMarkers" not in keys:
        raise _fail(path, "line 2 is not a TRC header (no 'NumMarkers' key)")
    if len(values) != len(keys):
        raise _fail(path, f"line 3 has {len(values)} values, expected {len(keys)} (one per key on line 2)")
    return dict(zip(keys, values))


def _trc_labels(path: Path, line: str, n_stated: int | None) -> list[str]:
    """Marker labels from the "Frame#  Time  M1 <tab><tab> M2 ..." line.

    The first two titles may be ``Frame#``/``Frame`` and ``Time``/``Times``
    (any case). Labels keep their inner spaces. When the labels sit every
    third tab-separated cell, an empty cell in a label's place is an empty
    label (named ``"(unnamed N)"`` later).
    """
    tabbed = "\t" in line
    cells = [c.strip() for c in line.split("\t")] if tabbed else line.split()
    if (len(cells) < 2 or not cells[0].lower().replace(" ", "").startswith("frame")
            or not cells[1].lower().startswith("time")):
        raise _fail(path, "line 4 should start with 'Frame#' and 'Time'")
    rest = cells[2:]
    filled = [k for k, c in enumerate(rest) if c]
    if tabbed and filled and all(k % 3 == 0 for k in filled):
        if n_stated is not None and n_stated > 0 and filled[-1] < 3 * n_stated and len(rest) >= 3 * n_stated - 2:
            return [rest[3 * k] if 3 * k < len(rest) else "" for k in range(n_stated)]
        return rest[0:filled[-1] + 1:3]
    return [c for c in rest if c]


def _check_frame_count(path: Path, key: str, header: dict[str, str], n_rows: int, more: str = "") -> None:
    """Raise DataError if the file has fewer data rows than its header's
    ``key`` states (truncated); warn if more (``more`` ends the warning)."""
    stated = _to_int(header.get(key))
    if stated is None:
        return
    if n_rows < stated:
        raise _fail(path, f"file is truncated ({key} is {stated}, found {n_rows} data rows)")
    if n_rows > stated:
        log.warning("%s: %s is %d but %d data rows found%s", path, key, stated, n_rows, more)


def write_trc(path: str | os.PathLike, trial: Trial, units: str = "mm") -> None:
    """Write a trial as an OpenSim-readable TRC file, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Output file; replaced if it exists.
    trial : Trial
        Positions in metres; NaN samples are written as blank cells.
    units : str
        Length unit of the file: "mm" (OpenSim's usual), "cm" or "m".

    Notes
    -----
    Layout follows OpenSim's TRCFileAdapter: tab-separated, a trailing tab
    after every value (so blank trailing cells keep the row length), a blank
    line between the header and the data, Frame# counting from 1.
    """
    p = Path(path)
    unit = _normalize_unit(units) if isinstance(units, str) else None
    if unit not in ("mm", "cm", "m"):
        raise ProblemError(f"units={units!r}: unknown length unit (expected mm, cm or m)")
    for lab in trial.labels:
        if any(ch in lab for ch in "\t\r\n"):
            raise MarkerError(f"{p}: marker label {excerpt(lab)} contains a tab or newline and cannot be written to TRC")
    scale = 1.0 / _METRES_PER_UNIT[unit]
    n_frames, n_markers = trial.n_frames, trial.n_markers
    rate = f"{trial.rate_hz:.10g}"
    out = StringIO()
    out.write(f"PathFileType\t4\t(X/Y/Z)\t{p.name}\n")
    out.write("DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n")
    out.write(f"{rate}\t{rate}\t{n_frames}\t{n_markers}\t{unit}\t{rate}\t1\t{n_frames}\n")
    out.write("Frame#\tTime\t" + "".join(f"{lab}\t\t\t" for lab in trial.labels) + "\n")
    out.write("\t\t" + "".join(f"X{i}\tY{i}\tZ{i}\t" for i in range(1, n_markers + 1)) + "\n")
    out.write("\n")
    flat = trial.positions.reshape(n_frames, n_markers * 3) * scale
    flat = np.where(np.isfinite(flat), flat, np.nan)
    out.write(_format_table([np.arange(1, n_frames + 1), trial.time_s], flat, "\t", trailing_sep=True))
    atomic_write_text(p, out.getvalue())
    log.info("%s: wrote %d frames x %d markers (%s)", p, n_frames, n_markers, unit)


# --------------------------------------------------------------------------
# OptiTrack Motive CSV
# --------------------------------------------------------------------------


def read_motive_csv(path: str | os.PathLike, units: str | float | None = None, rate_hz: float | None = None) -> Trial:
    """Read the marker positions of an OptiTrack Motive CSV export.

    Parameters
    ----------
    path : str or os.PathLike
        The .csv export.
    units : str | float | None
        Override ``Length Units`` (see :func:`read_trial`).
    rate_hz : float | None
        Override ``Export Frame Rate``.

    Returns
    -------
    Trial
        Positions in metres, shape (n_frames, n_markers, 3), for the columns
        of Type "Marker" with Position X/Y/Z only (see the module docstring
        for what is kept). Blank cells are NaN. ``meta`` holds the header
        fields (``motive_header``), ``first_frame``, ``time_start_s`` and
        ``motive_marker_types``.
    """
    p = Path(path)
    text = _recording_text(p, rate_hz, units)
    lines, _ = _take_lines(text, 41)
    first_row = _csv_cells(p, lines[0], 1)
    if not first_row or not first_row[0].strip().startswith(_MOTIVE_MAGIC):
        raise _fail(p, "is not a Motive CSV export (line 1 does not start with 'Format Version')")
    header = _motive_metadata(first_row)
    rows, axis_index = _motive_label_rows(p, lines)
    axis_row = rows["axis"]
    n_fields = len(axis_row)
    markers, kinds = _motive_marker_columns(p, rows, n_fields)
    time_col = next((j for j, c in enumerate(axis_row) if c.strip().lower().startswith("time")), 1)
    frame_col = next((j for j, c in enumerate(axis_row) if c.strip().lower() == "frame"), 0)

    _, data_at = _take_lines(text, axis_index + 1)
    data_rows = _Rows(text[data_at:], axis_index + 2, ",", p)
    if data_rows.count == 0:
        raise _fail(p, "contains no frames")
    _check_samples(p, data_rows.count, len(markers))
    cols = [frame_col, time_col] + [c for _, xyz in markers for c in xyz]
    data = data_rows.parse(p, n_fields, cols)
    _check_frame_count(p, "Total Exported Frames", header, data_rows.count)

    labels = [name for name, _ in markers]
    positions = data[:, 2:].reshape(data_rows.count, len(markers), 3)
    times = data[:, 1]
    unit = _resolve_units(p, header.get("Length Units"), units, default="m")
    file_rate = _to_float(header.get("Export Frame Rate")) or _to_float(header.get("Capture Frame Rate"))
    if (file_rate is None or file_rate <= 0) and rate_hz is None:
        file_rate = _rate_from_times(p, times, data_rows.line_numbers)
    rate = _resolve_rate(p, file_rate, rate_hz)
    meta = {
        "first_frame": _frame_number(data[0, 0]),
        "time_start_s": float(times[0]) if math.isfinite(times[0]) else 0.0,
        "motive_header": header,
        "motive_marker_types": kinds,
    }
    return _finish(p, "motive", labels, positions, unit, rate, up_axis=None, meta=meta)


def _csv_cells(path: Path, line: str, line_no: int) -> list[str]:
    """The cells of one CSV header line; DataError naming the line if it is not CSV."""
    try:
        return next(csv.reader([line]), [])
    except csv.Error as exc:  # e.g. a field longer than the csv module's limit
        raise _fail(path, f"line {line_no} is not a CSV row ({exc})") from None


def _motive_metadata(first_row: list[str]) -> dict[str, str]:
    """Key/value pairs of the first Motive row ("Format Version,1.23,Take Name,...")."""
    cells = [c.strip() for c in first_row]
    return {cells[i]: cells[i + 1] for i in range(0, len(cells) - 1, 2) if cells[i]}


def _motive_label_rows(path: Path, lines: list[str]) -> tuple[dict[str, list[str]], int]:
    """Find the Type/Name/ID/component/axis header rows of a Motive export.

    Rows are recognised by their label in the first two cells ("Type",
    "Name", "ID", "Parent"). Older exports (Format Version 1.21) leave those
    cells empty: unlabelled rows before the Position/Rotation row are then
    taken, in order, as Type, Name, ID, Parent (those not already found),
    provided the first of them holds Motive types ("Marker", "Rigid Body", ...).

    Returns
    -------
    rows : dict
        ``"Type"``, ``"Name"``, ``"ID"`` (optional), ``"component"`` and
        ``"axis"`` rows as lists of cells, aligned by column index.
    axis_index : int
        0-based index in ``lines`` of the "Frame,Time (Seconds),X,Y,Z" row.
    """
    rows: dict[str, list[str]] = {}
    unlabelled: list[list[str]] = []
    for index in range(1, min(len(lines), 40)):
        line = lines[index]
        if not line.strip():
            continue
        cells = _csv_cells(path, line, index + 1)
        head = [c.strip() for c in cells[:2]]
        if head and head[0] == "Frame":
            rows["axis"] = cells
            break
        label = next((h for h in head if h in _MOTIVE_LABEL_ROWS), None)
        if label is not None:
            rows[label] = cells
        elif any(c.strip() in ("Position", "Rotation") for c in cells):
            rows["component"] = cells
        elif "component" not in rows:
            unlabelled.append(cells)
    else:
        raise _fail(path, "no 'Frame,Time (Seconds),X,Y,Z...' header row found (file truncated or not a Motive export)")
    if unlabelled and "Type" not in rows and any(c.strip() in _MOTIVE_TYPES for c in unlabelled[0]):
        for name, cells in zip([r for r in _MOTIVE_LABEL_ROWS if r not in rows], unlabelled):
            rows[name] = cells
    for needed in ("Type", "Name", "component"):
        if needed not in rows:
            what = "Position/Rotation" if needed == "component" else needed
            raise _fail(path, f"header has no {what!r} row")
    return rows, index


def _motive_marker_columns(path: Path, rows: dict[str, list[str]], n_fields: int
                           ) -> tuple[list[tuple[str, list[int]]], list[str]]:
    """Columns (x, y, z) of each Type "Marker" Position, in file order.

    A file without any "Marker" columns falls back to "Rigid Body Marker"
    and "Bone Marker" positions (the solver's expected marker positions).

    Returns
    -------
    markers : list of (str, list[int])
        Marker name and its three column indices (X, Y, Z). Names may repeat.
    kinds : list of str
        The Types kept.
    """
    def cell(row: str, j: int) -> str:
        values = rows.get(row, [])
        return values[j].strip() if j < len(values) else ""

    def collect(types: set[str]) -> list[tuple[str, dict[str, int]]]:
        found: list[tuple[str, dict[str, int]]] = []
        last: dict[tuple[str, str], int] = {}
        for j in range(n_fields):
            axis = cell("axis", j).upper()
            if cell("Type", j) not in types or cell("component", j) != "Position" or axis not in ("X", "Y", "Z"):
                continue
            key = (cell("Name", j), cell("ID", j))
            k = last.get(key)
            if k is None or axis in found[k][1]:  # a repeated name starts another marker
                found.append((key[0], {}))
                k = last[key] = len(found) - 1
            found[k][1][axis] = j
        return found

    kinds = ["Marker"]
    found = collect({"Marker"})
    if not found:
        kinds = ["Rigid Body Marker", "Bone Marker"]
        found = collect(set(kinds))
        if found:
            log.warning("%s: no measured Marker columns; using the rigid-body/bone markers' expected positions", path)
    if not found:
        types = sorted({c.strip() for c in rows["Type"][2:] if c.strip()})
        found_types = excerpt(", ".join(types), 40) if types else "none"
        raise _fail(path, f"has no Marker position columns (types found: {found_types})")
    markers = []
    for name, slots in found:
        if len(slots) != 3:
            raise _fail(path, f"marker {excerpt(name)} lacks {'/'.join(a for a in 'XYZ' if a not in slots)} columns")
        markers.append((name, [slots["X"], slots["Y"], slots["Z"]]))
    return markers, kinds


# --------------------------------------------------------------------------
# BVH
# --------------------------------------------------------------------------


class _BvhNode:
    """One ROOT, JOINT or End Site of a BVH hierarchy."""

    __slots__ = ("name", "parent", "offset", "channels", "first_channel", "is_end")

    def __init__(self, name: str, parent: int | None, is_end: bool = False) -> None:
        self.name = name
        self.parent = parent
        self.offset = np.zeros(3)
        self.channels: list[str] = []
        self.first_channel = 0
        self.is_end = is_end


_BVH_MOTION = re.compile(r"^[ \t]*MOTION[ \t]*$", flags=re.I | re.M)


def read_bvh(path: str | os.PathLike, units: str | float | None = None, rate_hz: float | None = None) -> Trial:
    """Read a BVH file and compute world joint positions by forward kinematics.

    For each joint, the local transform is ``T(t) @ R``, where ``R`` is the
    product of the joint's rotation channels in the order listed (intrinsic
    rotations, degrees) and ``t`` is the OFFSET, except that position
    channels *replace* the matching OFFSET components (they are the joint's
    full local translation, not an addition to it). The world transform is
    the parent's world transform times the local one; an End Site is its
    parent's world transform applied to its OFFSET.

    Parameters
    ----------
    path : str or os.PathLike
        The .bvh file.
    units : str | float | None
        Length unit of OFFSETs and positions; default "cm" (not stated by
        BVH). A number is metres per file unit (CMU's BVH files: 0.056444).
    rate_hz : float | None
        Override ``1 / Frame Time``.

    Returns
    -------
    Trial
        Joint (and End Site, labelled ``"<parent>_end"``) positions in metres,
        shape (n_frames, n_joints, 3); ``up_axis`` "+y".
    """
    p = Path(path)
    text = _recording_text(p, rate_hz, units)
    first = _take_lines(text, 1, re.search(r"\S", text).start())[0][0].strip()
    if first.upper() != "HIERARCHY":
        raise _fail(p, "is not a BVH file (does not start with 'HIERARCHY')")
    motion = _BVH_MOTION.search(text)
    if motion is None:
        raise _fail(p, "file is truncated (no MOTION section)")
    if motion.start() > _MAX_BVH_HIERARCHY_BYTES:
        raise _fail(p, f"the HIERARCHY section is {size_text(motion.start())}, more than the "
                       f"{size_text(_MAX_BVH_HIERARCHY_BYTES)} a skeleton may take")
    lines = text[:motion.start()].split("\n")
    nodes, n_channels = _bvh_hierarchy(p, lines)
    motion_line = len(lines)  # 1-based line number of the MOTION line
    n_frames, frame_time, values = _bvh_motion(p, text, motion.end(), motion_line, n_channels)
    _check_samples(p, n_frames, len(nodes))
    with np.errstate(over="ignore", invalid="ignore"):
        positions = _bvh_forward_kinematics(nodes, values)
    if not np.isfinite(positions).all():
        raise _fail(p, "OFFSET or position channel values are too large: the joint positions overflow")
    unit = _resolve_units(p, None, units, default="cm")
    if rate_hz is None and not _rate_ok(1.0 / frame_time):
        raise _fail(p, f"Frame Time {frame_time:.6g} s is a rate outside {RATE_RANGE_HZ[0]:g}..{RATE_RANGE_HZ[1]:g} "
                       "Hz (set the trial's rate_hz in a problem file if the file is wrong)")
    rate = _resolve_rate(p, _snap_rate(1.0 / frame_time) if _rate_ok(1.0 / frame_time) else None, rate_hz)
    meta = {"frame_time_s": frame_time, "parents": [nodes[n.parent].name if n.parent is not None else None for n in nodes]}
    return _finish(p, "bvh", [n.name for n in nodes], positions, unit, rate, up_axis="+y", meta=meta,
                   zeros_are_missing=False)


def _bvh_tokens(lines: Sequence[str]) -> list[tuple[str, int]]:
    """Whitespace tokens of the hierarchy, each with its 1-based line number ('{'/'}' split off)."""
    tokens = []
    for line_no, line in enumerate(lines, 1):
        for tok in line.replace("{", " { ").replace("}", " } ").split():
            tokens.append((tok, line_no))
    return tokens


def _bvh_hierarchy(path: Path, lines: Sequence[str]) -> tuple[list[_BvhNode], int]:
    """Parse the HIERARCHY section into nodes in file (pre-)order.

    Returns
    -------
    nodes : list of _BvhNode
        Parents always precede their children.
    n_channels : int
        Total number of channels per MOTION frame.
    """
    tokens = _bvh_tokens(lines)
    pos = 1  # skip HIERARCHY
    nodes: list[_BvhNode] = []
    stack: list[int] = []
    n_channels = 0

    def take(what: str) -> tuple[str, int]:
        nonlocal pos
        if pos >= len(tokens):
            raise _fail(path, f"hierarchy ends early (expected {what})")
        tok = tokens[pos]
        pos += 1
        return tok

    def number(what: str) -> float:
        tok, line_no = take(what)
        try:
            value = float(tok)
        except ValueError:
            value = math.nan
        if not math.isfinite(value):
            raise _fail(path, f"line {line_no}: expected {what}, found {excerpt(tok)}")
        return value

    while pos < len(tokens):
        tok, line_no = take("a keyword")
        key = tok.upper()
        if key in ("ROOT", "JOINT"):
            if key == "JOINT" and not stack:
                raise _fail(path, f"line {line_no}: JOINT outside any ROOT")
            name, _ = take("a joint name")
            nodes.append(_BvhNode(name, stack[-1] if stack else None))
            stack.append(len(nodes) - 1)
            if take("'{'")[0] != "{":
                raise _fail(path, f"line {line_no}: expected '{{' after {key} {excerpt(name)}")
        elif key == "END":
            if not stack:
                raise _fail(path, f"line {line_no}: End Site outside any joint")
            take("'Site'")
            parent = stack[-1]
            nodes.append(_BvhNode(f"{nodes[parent].name}_end", parent, is_end=True))
            stack.append(len(nodes) - 1)
            if take("'{'")[0] != "{":
                raise _fail(path, f"line {line_no}: expected '{{' after End Site")
        elif key == "OFFSET":
            if not stack:
                raise _fail(path, f"line {line_no}: OFFSET outside any joint")
            nodes[stack[-1]].offset = np.array([number("an OFFSET value") for _ in range(3)])
        elif key == "CHANNELS":
            if not stack or nodes[stack[-1]].is_end:
                raise _fail(path, f"line {line_no}: CHANNELS outside a joint")
            count_tok, _ = take("a channel count")
            if not (count_tok.isascii() and count_tok.isdigit() and len(count_tok) <= 6):
                raise _fail(path, f"line {line_no}: bad channel count {excerpt(count_tok)}")
            node = nodes[stack[-1]]
            node.first_channel = n_channels
            for _ in range(int(count_tok)):
                ch, ch_line = take("a channel name")
                name = ch[0].upper() + ch[1:].lower() if ch else ch
                if name not in _BVH_CHANNELS:
                    raise _fail(path, f"line {ch_line}: unknown channel {excerpt(ch)}")
                node.channels.append(name)
            n_channels += len(node.channels)
        elif key == "}":
            if not stack:
                raise _fail(path, f"line {line_no}: unbalanced '}}'")
            stack.pop()
        else:
            raise _fail(path, f"line {line_no}: unexpected {excerpt(tok)} in HIERARCHY")
    if stack:
        raise _fail(path, f"hierarchy is not closed ({len(stack)} missing '}}')")
    if not nodes:
        raise _fail(path, "hierarchy defines no joints")
    return nodes, n_channels


def _bvh_motion(path: Path, text: str, after: int, motion_line: int, n_channels: int) -> tuple[int, float, np.ndarray]:
    """Parse the MOTION section (``text[after:]`` follows the MOTION keyword on line ``motion_line``).

    Returns
    -------
    n_frames : int
    frame_time : float
        Seconds per frame.
    values : np.ndarray
        Shape (n_frames, n_channels), channel values (positions in file
        units, rotations in degrees).
    """
    pos = text.find("\n", after)
    pos = len(text) if pos < 0 else pos + 1
    line_no = motion_line + 1
    head: list[tuple[int, str]] = []
    while len(head) < 2 and pos < len(text):  # the 'Frames:' and 'Frame Time:' lines
        lines, nxt = _take_lines(text, 1, pos)
        if lines[0].strip():
            head.append((line_no, lines[0]))
        pos, line_no = nxt, line_no + 1
    if len(head) < 2:
        raise _fail(path, "file is truncated (MOTION lacks 'Frames:' and 'Frame Time:')")
    m_frames = re.fullmatch(r"\s*Frames\s*:\s*(\d+)\s*", head[0][1], flags=re.I)
    m_time = re.fullmatch(r"\s*Frame\s+Time\s*:\s*(\S+)\s*", head[1][1], flags=re.I)
    if not m_frames:
        raise _fail(path, f"line {head[0][0]}: expected 'Frames: <n>'")
    frame_time = _to_float(m_time.group(1)) if m_time else None
    if frame_time is None or not math.isfinite(frame_time) or frame_time <= 0:
        raise _fail(path, f"line {head[1][0]}: expected 'Frame Time: <seconds>' with a positive value")
    digits = m_frames.group(1).lstrip("0") or "0"
    if len(digits) > 18:  # int() would refuse thousands of digits
        raise _fail(path, f"line {head[0][0]}: Frames: states a {len(digits)}-digit count, more than the "
                          f"{MAX_SAMPLES:,} samples spinedesign reads from one recording")
    n_frames = int(digits)
    if n_frames == 0:
        raise _fail(path, "contains no frames (Frames: 0)")
    _check_samples(path, n_frames, max(1, math.ceil(n_channels / 3)), f"line {head[0][0]} states")
    rows = _Rows(text[pos:], line_no, None, path)
    if rows.count < n_frames:
        raise _fail(path, f"file is truncated (Frames: {n_frames}, found {rows.count} frame lines)")
    if rows.count > n_frames:
        log.warning("%s: Frames: %d but %d frame lines; reading the first %d", path, n_frames, rows.count, n_frames)
    values = rows.parse(path, n_channels, range(n_channels), limit=n_frames)
    if not np.all(np.isfinite(values)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(values), axis=1))[0])
        raise _fail(path, f"line {rows.line_numbers[bad]} has a blank or non-finite channel value")
    return n_frames, frame_time, values


def _rotation_matrices(axis: int, degrees: np.ndarray) -> np.ndarray:
    """Right-handed rotation matrices about one axis, shape (n, 3, 3)."""
    a = np.deg2rad(degrees)
    c, s = np.cos(a), np.sin(a)
    mats = np.zeros((a.size, 3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    mats[:, axis, axis] = 1.0
    mats[:, i, i] = c
    mats[:, j, j] = c
    mats[:, i, j] = -s
    mats[:, j, i] = s
    return mats


_FK_CHUNK = 4096


def _bvh_forward_kinematics(nodes: Sequence[_BvhNode], values: np.ndarray) -> np.ndarray:
    """World positions of all nodes, computed in chunks of frames to bound memory.

    Parameters
    ----------
    nodes : sequence of _BvhNode
        Parents before children.
    values : np.ndarray
        Shape (n_frames, n_channels).

    Returns
    -------
    np.ndarray
        Shape (n_frames, n_nodes, 3), file units.
    """
    chunks = [_bvh_fk_chunk(nodes, values[i:i + _FK_CHUNK]) for i in range(0, values.shape[0], _FK_CHUNK)]
    return np.concatenate(chunks, axis=0)


def _bvh_fk_chunk(nodes: Sequence[_BvhNode], values: np.ndarray) -> np.ndarray:
    """:func:`_bvh_forward_kinematics` for one block of frames."""
    n_frames = values.shape[0]
    world_r = np.empty((len(nodes), n_frames, 3, 3))
    world_p = np.empty((len(nodes), n_frames, 3))
    for k, node in enumerate(nodes):
        local_t = np.repeat(node.offset[None, :], n_frames, axis=0)
        local_r = np.repeat(np.eye(3)[None], n_frames, axis=0)
        for c, channel in enumerate(node.channels):
            column = values[:, node.first_channel + c]
            axis = _BVH_AXES[channel[0]]
            if channel.endswith("position"):
                local_t[:, axis] = column  # position channels replace the OFFSET
            else:
                local_r = local_r @ _rotation_matrices(axis, column)
        if node.parent is None:
            world_r[k] = local_r
            world_p[k] = local_t
        else:
            parent_r = world_r[node.parent]
            world_r[k] = parent_r @ local_r
            world_p[k] = world_p[node.parent] + np.einsum("nij,nj->ni", parent_r, local_t)
    return np.transpose(world_p, (1, 0, 2))


# --------------------------------------------------------------------------
# Generic wide CSV
# --------------------------------------------------------------------------


_TIME_NAMES = ("time", "time_s", "time (s)", "t")
_UNITS_COMMENT = re.compile(r"#\s*units?\s*[:=]\s*(\S+)", flags=re.I)


def read_wide_csv(path: str | os.PathLike, units: str | float | None = None, rate_hz: float | None = None) -> Trial:
    """Read a generic wide CSV (``time,<m>_x,<m>_y,<m>_z,...``; see the module docstring).

    Parameters
    ----------
    path : str or os.PathLike
        The .csv file.
    units : str | float | None
        Length unit; default a ``# units: ...`` comment line, else "m" (see
        :func:`read_trial`).
    rate_hz : float | None
        Override the rate inferred from the time column.

    Returns
    -------
    Trial
        Positions in metres, shape (n_frames, n_markers, 3); blank cells NaN.
        ``meta`` holds ``time_start_s``.
    """
    p = Path(path)
    text = _recording_text(p, rate_hz, units)
    comment_unit = None
    pos, line_no = 0, 0
    header_text = None
    while pos < len(text):  # comment and blank lines, then the header row
        lines, nxt = _take_lines(text, 1, pos)
        pos, line_no = nxt, line_no + 1
        line = lines[0].strip()
        if not line:
            continue
        if line.startswith("#"):
            m = _UNITS_COMMENT.match(line)
            if m:
                comment_unit = m.group(1)
            continue
        header_text = lines[0]
        break
    if header_text is None:
        raise _fail(p, "has no header row")
    columns = [c.strip() for c in _csv_cells(p, header_text, line_no)]
    labels, xyz_cols = _wide_csv_columns(p, line_no, columns)
    rows = _Rows(text[pos:], line_no + 1, ",", p)
    if rows.count == 0:
        raise _fail(p, "contains no frames")
    _check_samples(p, rows.count, len(labels))
    data = rows.parse(p, len(columns), [0] + xyz_cols)
    times = data[:, 0]
    file_rate = _rate_from_times(p, times, rows.line_numbers) if rate_hz is None or rows.count > 1 else None
    rate = _resolve_rate(p, file_rate, rate_hz)
    unit = _resolve_units(p, comment_unit, units, default="m")
    positions = data[:, 1:].reshape(rows.count, len(labels), 3)
    meta = {"time_start_s": float(times[0]) if math.isfinite(times[0]) else 0.0}
    return _finish(p, "wide_csv", labels, positions, unit, rate, up_axis=None, meta=meta)


def _wide_csv_columns(path: Path, line_no: int, columns: list[str]) -> tuple[list[str], list[int]]:
    """Marker labels and their (x, y, z) column indices from the header row.

    A marker name that appears more than once gives one marker per
    repetition: the n-th ``A_x`` goes with the n-th ``A_y`` and ``A_z``.

    Returns
    -------
    labels : list of str
    xyz_cols : list of int
        ``3 * len(labels)`` column indices, x/y/z of each marker in turn.
    """
    if not columns or columns[0].lower() not in _TIME_NAMES:
        raise _fail(path, f"line {line_no}: first column must be 'time' (found {excerpt(columns[0] if columns else '')})")
    found: list[tuple[str, dict[str, int]]] = []
    by_name: dict[str, list[int]] = {}
    for j, name in enumerate(columns[1:], 1):
        marker, sep, axis = name.rpartition("_")
        axis = axis.lower()
        if not sep or not marker.strip() or axis not in ("x", "y", "z"):
            raise _fail(path, f"line {line_no}: column {excerpt(name)} is not <marker>_x, _y or _z")
        marker = marker.strip()
        slots = by_name.setdefault(marker, [])
        k = next((k for k in slots if axis not in found[k][1]), None)
        if k is None:
            found.append((marker, {}))
            k = len(found) - 1
            slots.append(k)
        found[k][1][axis] = j
    if not found:
        raise _fail(path, f"line {line_no}: no marker columns after 'time'")
    labels, cols = [], []
    for marker, slots in found:
        if len(slots) != 3:
            raise _fail(path, f"marker {excerpt(marker)} lacks {', '.join(excerpt(marker + '_' + a) for a in 'xyz' if a not in slots)}")
        labels.append(marker)
        cols.extend(slots[a] for a in "xyz")
    return labels, cols


def write_wide_csv(path: str | os.PathLike, trial: Trial) -> None:
    """Write a trial as a generic wide CSV in metres, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Output file; replaced if it exists.
    trial : Trial
        Positions in metres; NaN samples are written as blank cells. The file
        starts with a ``# units: m`` comment line and has a ``time`` column
        (seconds from 0).
    """
    p = Path(path)
    out = StringIO()
    writer = csv.writer(out, lineterminator="\n")
    out.write("# units: m\n")
    writer.writerow(["time"] + [f"{lab}_{a}" for lab in trial.labels for a in "xyz"])
    flat = trial.positions.reshape(trial.n_frames, trial.n_markers * 3)
    flat = np.where(np.isfinite(flat), flat, np.nan)
    out.write(_format_table([trial.time_s], flat, ","))
    atomic_write_text(p, out.getvalue())
    log.info("%s: wrote %d frames x %d markers", p, trial.n_frames, trial.n_markers)


# --------------------------------------------------------------------------
# Summary for `spinedesign inspect`
# --------------------------------------------------------------------------


def _longest_run(mask: np.ndarray) -> int:
    """Length of the longest run of True in a 1-D boolean array."""
    if not mask.any():
        return 0
    padded = np.concatenate(([False], mask, [False])).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return int(np.max(edges[1::2] - edges[0::2]))


def summarize(trial: Trial) -> dict:
    """Plain-data summary of a trial (JSON-serialisable), for ``spinedesign inspect``.

    Parameters
    ----------
    trial : Trial

    Returns
    -------
    dict
        ``name``, ``source``, ``format``, ``labels`` (list), ``rate_hz``,
        ``n_frames``, ``n_markers``, ``duration_s`` (time from first to last
        sample, ``(n_frames - 1) / rate_hz``), ``file_units``, ``up_axis``,
        ``missing_fraction`` (all samples) and ``markers``: for each label a
        dict with ``missing_fraction`` (0-1) and ``longest_gap_s`` (longest
        run of missing samples times the sample period, seconds). A label
        that the file repeats is listed once per copy, the second as
        ``"<label> [2]"`` and so on; ``duplicate_labels`` lists such labels.
    """
    missing = np.isnan(trial.positions).any(axis=2)  # (frames, markers)
    period = 1.0 / trial.rate_hz
    markers: dict[str, dict] = {}
    seen: dict[str, int] = {}
    for j, lab in enumerate(trial.labels):
        seen[lab] = seen.get(lab, 0) + 1
        key = lab if seen[lab] == 1 else f"{lab} [{seen[lab]}]"  # a repeated label keeps every copy
        markers[key] = {
            "missing_fraction": float(missing[:, j].mean()) if trial.n_frames else 0.0,
            "longest_gap_s": _longest_run(missing[:, j]) * period,
        }
    return {
        "name": trial.name,
        "source": str(trial.source) if trial.source is not None else None,
        "format": trial.meta.get("format"),
        "labels": list(trial.labels),
        "rate_hz": float(trial.rate_hz),
        "n_frames": trial.n_frames,
        "n_markers": trial.n_markers,
        "duration_s": max(trial.n_frames - 1, 0) * period,
        "file_units": trial.file_units,
        "up_axis": trial.up_axis,
        "missing_fraction": float(missing.mean()) if missing.size else 0.0,
        "duplicate_labels": sorted(lab for lab, n in seen.items() if n > 1),
        "markers": markers,
    }
