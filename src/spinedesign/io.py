"""Read and write motion-capture recordings as :class:`~spinedesign.trial.Trial`.

Every reader returns positions in metres, shape ``(n_frames, n_markers, 3)``,
float64, with NaN (all three coordinates together) for a missing sample.
Every problem with an input file raises :class:`~spinedesign.errors.DataError`
(or :class:`~spinedesign.errors.MarkerError` for marker-label problems) whose
message is one line that starts with the file path and says what is wrong.

Supported formats
-----------------
``c3d``
    Binary C3D, read with ezc3d. Labels from ``POINT:LABELS`` (and
    ``LABELS2``, ... for files with more than 255 points), stripped of
    whitespace but otherwise kept as is (a subject prefix such as
    ``"Subj:C7"`` is kept). Rate from ``POINT:RATE``, units from
    ``POINT:UNITS`` (case-insensitive; ``"MM"`` is millimetres; absent means
    millimetres, the C3D convention). A sample is missing when its residual is
    negative. ``up_axis`` is set only when ``POINT:Y_SCREEN`` names it.
    A file whose header promises more frames than it holds is rejected as
    truncated (ezc3d itself silently returns the frames it could read).
``trc``
    OpenSim / Motion Analysis TRC, tab separated::

        PathFileType  4  (X/Y/Z)  name.trc
        DataRate CameraRate NumFrames NumMarkers Units OrigDataRate OrigDataStartFrame OrigNumFrames
        <values of the keys above>
        Frame#  Time  M1  <tab>  <tab>  M2 ...
                      X1  Y1  Z1  X2 ...
        <optional blank line>
        1  0.000  x  y  z ...

    Blank (or ``NaN``) cells are missing. Rate from ``DataRate``, units from
    ``Units``. No up axis is stated.
``motive``
    OptiTrack Motive CSV export: a metadata row (``Format Version,...,
    Export Frame Rate,120,...,Length Units,Millimeters,...``), a blank row,
    then the rows ``Type``, ``Name``, ``ID`` (and ``Parent`` in newer
    versions), a row naming ``Position``/``Rotation``, the row
    ``Frame,Time (Seconds),X,Y,Z,...`` and the data. Only columns whose Type is
    ``Marker`` and whose component is ``Position`` X/Y/Z are kept (rigid
    bodies, rigid-body markers, bones and quality columns are ignored); marker
    names such as ``"Skeleton:C7"`` and ``"Unlabeled 1000"`` are kept as is.
    Rate from ``Export Frame Rate`` (else ``Capture Frame Rate``, else the time
    column); units from ``Length Units`` (absent: metres, as in old exports).
    The axis convention of an export is not recorded, so ``up_axis`` is None
    (Motive's default is +y).
``bvh``
    BioVision hierarchy. World joint positions by forward kinematics (see
    :func:`read_bvh`); labels are joint names and ``"<parent>_end"`` for End
    Sites. Units are not stated by BVH; default centimetres. ``up_axis`` is
    ``"+y"`` (the BVH convention). Positions computed by forward kinematics
    are never treated as missing, even at the origin.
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
  case-insensitive).
* Blank cells (or ``NaN``) are missing samples.
* Units: the ``units=`` argument, else a ``# units: <mm|cm|m>`` comment line,
  else metres.

In every format except BVH, a sample whose three coordinates are exactly zero
is treated as missing (the usual "not tracked" fill value of capture systems).
"""

from __future__ import annotations

import csv
import logging
import math
import os
import re
import struct
from io import StringIO
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import pandas as pd

from spinedesign._atomic import atomic_write_text
from spinedesign.errors import DataError, MarkerError, ProblemError
from spinedesign.trial import Trial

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
_METRES_PER_UNIT = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}

_UNIT_ALIASES = {
    "mm": "mm", "millimeter": "mm", "millimeters": "mm", "millimetre": "mm",
    "millimetres": "mm",
    "cm": "cm", "centimeter": "cm", "centimeters": "cm", "centimetre": "cm",
    "centimetres": "cm",
    "m": "m", "meter": "m", "meters": "m", "metre": "m", "metres": "m",
}

_MOTIVE_MAGIC = "Format Version"
_MOTIVE_LABEL_ROWS = ("Type", "Name", "ID", "Parent")

_BVH_AXES = {"X": 0, "Y": 1, "Z": 2}
_BVH_CHANNELS = {f"{a}{kind}" for a in "XYZ" for kind in ("position", "rotation")}


# --------------------------------------------------------------------------
# Small shared helpers
# --------------------------------------------------------------------------


def _one_line(text: object) -> str:
    """Collapse any text (e.g. a library's exception message) to one line."""
    return " ".join(str(text).split())


def _fail(path: Path | str, what: str) -> DataError:
    """A :class:`DataError` whose message is ``"<path>: <what>"`` on one line."""
    return DataError(_one_line(f"{path}: {what}"))


def _check_readable(path: Path) -> None:
    """Raise DataError unless ``path`` is an existing, readable regular file."""
    if not path.exists():
        raise _fail(path, "no such file")
    if path.is_dir():
        raise _fail(path, "is a directory, not a file")
    if not os.access(path, os.R_OK):
        raise _fail(path, "cannot be read (permission denied)")


def _read_text(path: Path) -> str:
    """Read a text file as UTF-8 (BOM allowed), falling back to Latin-1."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise _fail(path, f"cannot be read ({exc.strerror or exc})") from None
    if b"\x00" in raw[:4096]:
        raise _fail(path, "is a binary file, not text")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        log.debug("%s: not UTF-8, decoding as Latin-1", path)
        return raw.decode("latin-1")


def _content_lines(text: str) -> list[tuple[int, str]]:
    """Non-blank lines with their 1-based line numbers, line endings removed."""
    return [(i, ln.rstrip("\r\n")) for i, ln in enumerate(text.splitlines(), 1) if ln.strip()]


def _normalize_unit(value: str) -> str | None:
    """Map a unit spelling ("MM", "Millimeters", "m", ...) to "mm", "cm" or "m"."""
    return _UNIT_ALIASES.get(value.strip().lower())


def _resolve_units(path: Path, found: str | None, override: str | None, default: str) -> str:
    """Choose the length unit: the ``units=`` override, else the file's, else a default.

    Parameters
    ----------
    path : Path
        The file, for messages.
    found : str | None
        Unit as written in the file (any spelling), or None if not stated.
    override : str | None
        The caller's ``units=`` argument.
    default : str
        Unit to assume when neither is given.

    Returns
    -------
    str
        One of "mm", "cm", "m".
    """
    file_unit = None
    if found is not None and found.strip():
        file_unit = _normalize_unit(found)
        if file_unit is None and override is None:
            raise _fail(path, f"unknown length unit {found.strip()!r} (expected mm, cm or m)")
    if override is not None:
        unit = _normalize_unit(override)
        if unit is None:
            raise ProblemError(f"units={override!r}: unknown length unit (expected mm, cm or m)")
        if file_unit is not None and file_unit != unit:
            log.warning("%s: file says units %r, using units=%r as requested", path, found, unit)
        return unit
    if file_unit is not None:
        return file_unit
    log.debug("%s: no length unit stated, assuming %s", path, default)
    return default


def _check_rate_override(rate_hz: float | None) -> None:
    if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ProblemError(f"rate_hz={rate_hz!r}: must be a positive number of Hz")


def _resolve_rate(path: Path, found: float | None, override: float | None) -> float:
    """Choose the sampling rate in Hz: ``rate_hz=`` override, else the file's."""
    if override is not None:
        if found is not None and math.isfinite(found) and not math.isclose(found, override, rel_tol=1e-6):
            log.warning("%s: file says %.6g Hz, using rate_hz=%.6g as requested", path, found, override)
        return float(override)
    if found is None or not math.isfinite(found) or found <= 0:
        raise _fail(path, "no valid frame rate in the file (pass rate_hz=...)")
    return float(found)


def _snap_rate(rate: float) -> float:
    """Round a rate derived from a printed period (e.g. 1/0.0333333) to an integer if within 1e-4."""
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
        raise _fail(path, "needs at least two frames to infer the rate from the time column (pass rate_hz=...)")
    dt = np.diff(times)
    if np.any(dt <= 0):
        bad = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise _fail(path, f"time is not strictly increasing at {where(bad)} ({times[bad - 1]:g} then {times[bad]:g})")
    return _snap_rate(1.0 / float(np.median(dt)))


def _parse_rows(
    path: Path,
    rows: Sequence[tuple[int, str]],
    delim: str,
    n_fields: int,
    usecols: Sequence[int],
) -> np.ndarray:
    """Parse delimited numeric rows into an array, checking each row's length.

    Parameters
    ----------
    path : Path
        The file, for messages.
    rows : sequence of (int, str)
        (1-based line number, line text) of the data rows.
    delim : str
        Field delimiter.
    n_fields : int
        Number of fields every row must have. Extra trailing *empty* fields
        (e.g. a trailing tab) are tolerated.
    usecols : sequence of int
        Field indices to convert to numbers; other fields are not parsed.

    Returns
    -------
    np.ndarray
        Shape (n_rows, len(usecols)), float64, NaN for blank or "NaN" cells.
    """
    fixed: list[str] = []
    for line_no, text in rows:
        parts = text.split(delim)
        if len(parts) > n_fields and not any(p.strip() for p in parts[n_fields:]):
            parts = parts[:n_fields]
            text = delim.join(parts)
        if len(parts) != n_fields:
            raise _fail(path, f"line {line_no} has {len(parts)} values, expected {n_fields}")
        fixed.append(text)
    cols = list(usecols)
    if not fixed:
        return np.empty((0, len(cols)))
    try:
        frame = pd.read_csv(
            StringIO("\n".join(fixed)),
            sep=delim,
            header=None,
            names=list(range(n_fields)),
            usecols=cols,
            dtype=float,
            skipinitialspace=True,
            quoting=csv.QUOTE_NONE,
            engine="c",
        )
    except (ValueError, pd.errors.ParserError):
        _raise_first_bad_cell(path, rows, delim, cols)
        raise _fail(path, "data rows could not be parsed as numbers") from None
    return frame[cols].to_numpy(dtype=np.float64)


def _raise_first_bad_cell(path: Path, rows: Sequence[tuple[int, str]], delim: str, cols: Iterable[int]) -> None:
    """Find the first cell that is not a number and raise a DataError naming it."""
    cols = list(cols)
    for line_no, text in rows:
        parts = text.split(delim)
        for c in cols:
            cell = parts[c].strip() if c < len(parts) else ""
            if not cell:
                continue
            try:
                float(cell)
            except ValueError:
                raise _fail(path, f"line {line_no}, column {c + 1}: {cell[:40]!r} is not a number") from None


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
    """Validate labels and shape, convert to metres, mark missing samples, build the Trial.

    Parameters
    ----------
    positions : np.ndarray
        Shape (n_frames, n_markers, 3), in ``unit``.
    zeros_are_missing : bool
        Treat samples with x = y = z = 0 exactly as missing.
    """
    labels = tuple(str(lab).strip() for lab in labels)
    _check_labels(path, labels)
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[2] != 3 or pos.shape[1] != len(labels):
        raise _fail(path, f"internal shape mismatch {pos.shape} for {len(labels)} markers")
    if pos.shape[0] == 0:
        raise _fail(path, "contains no frames")
    if pos.shape[1] == 0:
        raise _fail(path, "contains no markers")
    pos = pos * _METRES_PER_UNIT[unit]
    missing = ~np.all(np.isfinite(pos), axis=2)
    if zeros_are_missing:
        missing |= np.all(pos == 0.0, axis=2)
    pos[missing] = np.nan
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


def _check_labels(path: Path, labels: Sequence[str]) -> None:
    """Raise MarkerError for an empty or duplicated label."""
    seen: set[str] = set()
    for i, lab in enumerate(labels):
        if not lab:
            raise MarkerError(f"{path}: marker {i + 1} has an empty label")
        if lab in seen:
            raise MarkerError(_one_line(f"{path}: duplicate marker label {lab!r}"))
        seen.add(lab)


def _fmt_num(value: float, scale: float) -> str:
    """Format one coordinate for text output; NaN becomes an empty cell."""
    if not math.isfinite(value):
        return ""
    return f"{value * scale:.10g}"


# --------------------------------------------------------------------------
# Dispatch
# --------------------------------------------------------------------------


def read_trial(
    path: str | os.PathLike,
    fmt: str | None = None,
    units: str | None = None,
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
    units : str | None
        Length unit of the file ("mm", "cm", "m"), overriding what the file
        states. Needed for BVH files that are not in centimetres and generic
        CSV files that are not in metres.
    rate_hz : float | None
        Sampling rate in Hz, overriding what the file states.

    Returns
    -------
    Trial
        Positions in metres, shape (n_frames, n_markers, 3); NaN = missing.

    Raises
    ------
    DataError
        Missing, empty, truncated, corrupt or unsupported file.
    MarkerError
        Duplicate or empty marker labels.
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
            raise _fail(p, f"unknown file type {p.suffix or '(no extension)'!r} (expected .c3d, .trc, .bvh or .csv, or pass a format)")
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
    return reader(p, units=units, rate_hz=rate_hz)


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


def read_c3d(path: str | os.PathLike, units: str | None = None, rate_hz: float | None = None) -> Trial:
    """Read marker trajectories from a C3D file with ezc3d.

    Parameters
    ----------
    path : str or os.PathLike
        The .c3d file.
    units : str | None
        Override ``POINT:UNITS``.
    rate_hz : float | None
        Override ``POINT:RATE``.

    Returns
    -------
    Trial
        Positions in metres, shape (n_frames, n_points, 3). Samples with a
        negative residual, non-finite or all-zero coordinates are NaN.
        ``meta`` holds ``first_frame`` (1-based, as in the file header).
    """
    p = Path(path)
    _check_readable(p)
    _check_rate_override(rate_hz)
    header = _c3d_raw_header(p)
    try:
        import ezc3d
    except ImportError:  # pragma: no cover - ezc3d is a declared dependency
        raise _fail(p, "cannot read C3D files: the ezc3d package is not installed") from None
    try:
        c3d = ezc3d.c3d(str(p))
    except Exception as exc:  # ezc3d raises RuntimeError, OSError, IndexError, ...
        raise _fail(p, f"file is truncated or corrupt (ezc3d: {_one_line(exc)})") from None
    try:
        params = c3d["parameters"]
        point = params["POINT"]
        raw = np.asarray(c3d["data"]["points"], dtype=np.float64)
        residuals = np.asarray(c3d["data"]["meta_points"]["residuals"], dtype=np.float64)
    except (KeyError, TypeError) as exc:
        raise _fail(p, f"has no POINT data ({_one_line(exc)})") from None
    _c3d_check_complete(p, header, raw.shape[2] if raw.ndim == 3 else 0, params)

    n_points = raw.shape[1] if raw.ndim == 3 else 0
    labels = _c3d_labels(p, point, n_points)
    positions = np.transpose(raw[:3], (2, 1, 0)).copy()  # (frames, points, 3)
    if residuals.shape == (1,) + raw.shape[1:]:
        positions[np.transpose(residuals[0] < 0)] = np.nan

    unit_text = _c3d_first(point, "UNITS")
    unit = _resolve_units(p, unit_text, units, default="mm")
    rate_value = _c3d_first(point, "RATE")
    try:
        file_rate = float(rate_value) if rate_value is not None else None
    except (TypeError, ValueError):
        file_rate = None
    if file_rate is None or file_rate <= 0:
        file_rate = float(header.get("rate", 0.0)) or None
    rate = _resolve_rate(p, file_rate, rate_hz)
    up_axis = _c3d_up_axis(point)
    meta = {"first_frame": header.get("first_frame"), "n_frames_header": header.get("n_frames")}
    return _finish(p, "c3d", labels, positions, unit, rate, up_axis=up_axis, meta=meta)


def _c3d_raw_header(path: Path) -> dict:
    """Read the 512-byte C3D header directly (ezc3d rewrites the frame counts to what it read).

    Returns
    -------
    dict
        ``n_points``, ``analog_per_frame``, ``first_frame``, ``last_frame``,
        ``n_frames``, ``scale``, ``data_start`` (512-byte block), ``rate``,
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
        "endian": endian,
    }


def _c3d_check_complete(path: Path, header: dict, n_read: int, params: dict) -> None:
    """Raise DataError if the file holds fewer frames than its header promises."""
    expected = header["n_frames"]
    trial = params.get("TRIAL", {}) if isinstance(params, dict) else {}
    try:  # files longer than 65535 frames state the range in TRIAL:ACTUAL_*_FIELD (two 16-bit words)
        start = [int(v) & 0xFFFF for v in trial["ACTUAL_START_FIELD"]["value"]]
        end = [int(v) & 0xFFFF for v in trial["ACTUAL_END_FIELD"]["value"]]
        long_count = (end[0] + 65536 * end[1]) - (start[0] + 65536 * start[1]) + 1
        if header["last_frame"] == 65535 and long_count > expected:
            expected = long_count
    except (KeyError, IndexError, TypeError, ValueError):
        pass
    if n_read < expected:
        raise _fail(path, f"file is truncated (header says {expected} frames, file holds {n_read})")
    scale = header["scale"]
    try:  # ezc3d decodes the parameter in any processor format (DEC floats are not IEEE)
        scale = float(params["POINT"]["SCALE"]["value"][0])
    except (KeyError, IndexError, TypeError, ValueError):
        pass
    bytes_per_value = 4 if scale < 0 else 2
    frame_bytes = (4 * header["n_points"] + header["analog_per_frame"]) * bytes_per_value
    needed = (max(header["data_start"], 1) - 1) * 512 + expected * frame_bytes
    size = path.stat().st_size
    if size < needed:
        raise _fail(path, f"file is truncated ({size} bytes, header implies at least {needed})")


def _c3d_first(group: dict, name: str):
    """First value of a C3D parameter, stripped if text, or None if absent."""
    try:
        values = group[name]["value"]
    except (KeyError, TypeError):
        return None
    if len(values) == 0:
        return None
    value = values[0]
    return value.strip() if isinstance(value, str) else value


def _c3d_labels(path: Path, point: dict, n_points: int) -> list[str]:
    """Point labels from POINT:LABELS, LABELS2, LABELS3, ... (whitespace stripped)."""
    labels: list[str] = []
    keys = ["LABELS"] + [f"LABELS{i}" for i in range(2, 100)]
    for key in keys:
        if key not in point:
            break
        labels.extend(str(v).strip() for v in point[key]["value"])
    if len(labels) < n_points:
        raise _fail(path, f"has {n_points} points but only {len(labels)} labels in POINT:LABELS")
    return labels[:n_points]


def _c3d_up_axis(point: dict) -> str | None:
    """Up axis from POINT:Y_SCREEN (the axis shown pointing up), e.g. "+Z" -> "+z"."""
    value = _c3d_first(point, "Y_SCREEN")
    if isinstance(value, str):
        m = re.fullmatch(r"([+-]?)\s*([XYZ])", value.strip().upper())
        if m:
            return f"{m.group(1) or '+'}{m.group(2).lower()}"
    return None


# --------------------------------------------------------------------------
# TRC
# --------------------------------------------------------------------------


def read_trc(path: str | os.PathLike, units: str | None = None, rate_hz: float | None = None) -> Trial:
    """Read an OpenSim / Motion Analysis TRC marker file.

    Parameters
    ----------
    path : str or os.PathLike
        The .trc file (tab separated).
    units : str | None
        Override the header ``Units``.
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
    _check_readable(p)
    _check_rate_override(rate_hz)
    text = _read_text(p)
    lines = text.splitlines()
    if not any(ln.strip() for ln in lines):
        raise _fail(p, "file is empty")
    first = lines[0].split()
    if not first or first[0] != "PathFileType":
        raise _fail(p, "is not a TRC file (line 1 does not start with 'PathFileType')")
    if len(lines) < 5:
        raise _fail(p, f"file is truncated (header has {len(lines)} of 5 lines)")
    header = _trc_header(p, lines[1], lines[2])
    labels = _trc_labels(p, lines[3])
    n_markers = len(labels)
    stated = header.get("NumMarkers")
    if stated is not None and _to_int(stated) != n_markers:
        raise _fail(p, f"line 4 names {n_markers} markers but NumMarkers is {stated}")

    if n_markers and "X1" not in lines[4].split():
        raise _fail(p, "line 5 should hold the coordinate labels X1 Y1 Z1 X2 ...")
    rows = [(i, ln.rstrip("\r\n")) for i, ln in enumerate(lines[5:], 6) if ln.strip()]
    if not rows:
        raise _fail(p, "contains no frames")
    if "\t" not in rows[0][1]:  # some writers use spaces; then blank cells cannot exist
        rows = [(i, "\t".join(ln.split())) for i, ln in rows]
    n_fields = 2 + 3 * n_markers
    data = _parse_rows(p, rows, "\t", n_fields, range(n_fields))
    _trc_check_frame_count(p, header, len(rows))

    positions = data[:, 2:].reshape(len(rows), n_markers, 3)
    times = data[:, 1]
    unit = _resolve_units(p, header.get("Units"), units, default="mm")
    file_rate = _to_float(header.get("DataRate"))
    if (file_rate is None or file_rate <= 0) and rate_hz is None:
        file_rate = _rate_from_times(p, times, [i for i, _ in rows])
    rate = _resolve_rate(p, file_rate, rate_hz)
    meta = {
        "first_frame": int(data[0, 0]) if math.isfinite(data[0, 0]) else None,
        "time_start_s": float(times[0]) if math.isfinite(times[0]) else 0.0,
        "trc_header": header,
    }
    return _finish(p, "trc", labels, positions, unit, rate, up_axis=None, meta=meta)


def _to_int(value: str | None) -> int | None:
    try:
        return int(float(value)) if value is not None else None
    except ValueError:
        return None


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


def _trc_labels(path: Path, line: str) -> list[str]:
    """Marker labels from the "Frame#  Time  M1 <tab><tab> M2 ..." line."""
    cells = [c.strip() for c in line.rstrip("\r\n").split("\t") if c.strip()]
    if len(cells) < 2 or cells[0].lower() != "frame#" or cells[1].lower() != "time":
        raise _fail(path, "line 4 should start with 'Frame#' and 'Time'")
    return cells[2:]


def _trc_check_frame_count(path: Path, header: dict[str, str], n_rows: int) -> None:
    """Raise DataError if fewer data rows than NumFrames (truncated); warn if more."""
    stated = _to_int(header.get("NumFrames"))
    if stated is None:
        return
    if n_rows < stated:
        raise _fail(path, f"file is truncated (NumFrames is {stated}, found {n_rows} data rows)")
    if n_rows > stated:
        log.warning("%s: NumFrames is %d but %d data rows found; reading all rows", path, stated, n_rows)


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
    unit = _normalize_unit(units)
    if unit is None:
        raise ProblemError(f"units={units!r}: unknown length unit (expected mm, cm or m)")
    for lab in trial.labels:
        if any(ch in lab for ch in "\t\r\n"):
            raise MarkerError(f"{p}: marker label {lab!r} contains a tab or newline and cannot be written to TRC")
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
    flat = trial.positions.reshape(n_frames, n_markers * 3)
    times = trial.time_s
    for k in range(n_frames):
        cells = [str(k + 1), f"{times[k]:.10g}"] + [_fmt_num(v, scale) for v in flat[k]]
        out.write("\t".join(cells) + "\t\n")
    atomic_write_text(p, out.getvalue())
    log.info("%s: wrote %d frames x %d markers (%s)", p, n_frames, n_markers, unit)


# --------------------------------------------------------------------------
# OptiTrack Motive CSV
# --------------------------------------------------------------------------


def read_motive_csv(path: str | os.PathLike, units: str | None = None, rate_hz: float | None = None) -> Trial:
    """Read the marker positions of an OptiTrack Motive CSV export.

    Parameters
    ----------
    path : str or os.PathLike
        The .csv export.
    units : str | None
        Override ``Length Units``.
    rate_hz : float | None
        Override ``Export Frame Rate``.

    Returns
    -------
    Trial
        Positions in metres, shape (n_frames, n_markers, 3), for the columns
        of Type "Marker" with Position X/Y/Z only. Blank cells are NaN.
        ``meta`` holds the header fields (``motive_header``), ``first_frame``
        and ``time_start_s``.
    """
    p = Path(path)
    _check_readable(p)
    _check_rate_override(rate_hz)
    lines = _read_text(p).splitlines()
    if not any(ln.strip() for ln in lines):
        raise _fail(p, "file is empty")
    first_row = next(csv.reader([lines[0]]), [])
    if not first_row or not first_row[0].strip().startswith(_MOTIVE_MAGIC):
        raise _fail(p, "is not a Motive CSV export (line 1 does not start with 'Format Version')")
    header = _motive_metadata(first_row)
    rows, axis_index = _motive_label_rows(p, lines)
    axis_row = rows["axis"]
    n_fields = len(axis_row)
    markers = _motive_marker_columns(p, rows, n_fields)
    time_col = next((j for j, c in enumerate(axis_row) if c.strip().lower().startswith("time")), 1)
    frame_col = next((j for j, c in enumerate(axis_row) if c.strip().lower() == "frame"), 0)

    data_rows = [(i, ln.rstrip("\r\n")) for i, ln in enumerate(lines[axis_index + 1:], axis_index + 2) if ln.strip()]
    if not data_rows:
        raise _fail(p, "contains no frames")
    cols = [frame_col, time_col] + [c for _, xyz in markers for c in xyz]
    data = _parse_rows(p, data_rows, ",", n_fields, cols)
    _motive_check_frame_count(p, header, len(data_rows))

    labels = [name for name, _ in markers]
    positions = data[:, 2:].reshape(len(data_rows), len(markers), 3)
    times = data[:, 1]
    unit = _resolve_units(p, header.get("Length Units"), units, default="m")
    file_rate = _to_float(header.get("Export Frame Rate")) or _to_float(header.get("Capture Frame Rate"))
    if (file_rate is None or file_rate <= 0) and rate_hz is None:
        file_rate = _rate_from_times(p, times, [i for i, _ in data_rows])
    rate = _resolve_rate(p, file_rate, rate_hz)
    meta = {
        "first_frame": int(data[0, 0]) if math.isfinite(data[0, 0]) else None,
        "time_start_s": float(times[0]) if math.isfinite(times[0]) else 0.0,
        "motive_header": header,
    }
    return _finish(p, "motive", labels, positions, unit, rate, up_axis=None, meta=meta)


def _motive_metadata(first_row: list[str]) -> dict[str, str]:
    """Key/value pairs of the first Motive row ("Format Version,1.23,Take Name,...")."""
    cells = [c.strip() for c in first_row]
    return {cells[i]: cells[i + 1] for i in range(0, len(cells) - 1, 2) if cells[i]}


def _motive_label_rows(path: Path, lines: list[str]) -> tuple[dict[str, list[str]], int]:
    """Find the Type/Name/ID/component/axis header rows of a Motive export.

    Returns
    -------
    rows : dict
        ``"Type"``, ``"Name"``, ``"ID"`` (optional), ``"component"`` and
        ``"axis"`` rows as lists of cells, aligned by column index.
    axis_index : int
        0-based index in ``lines`` of the "Frame,Time (Seconds),X,Y,Z" row.
    """
    rows: dict[str, list[str]] = {}
    for index in range(1, min(len(lines), 40)):
        line = lines[index]
        if not line.strip():
            continue
        cells = next(csv.reader([line]), [])
        head = [c.strip() for c in cells[:2]]
        if head and head[0] == "Frame":
            rows["axis"] = cells
            break
        label = next((h for h in head if h in _MOTIVE_LABEL_ROWS), None)
        if label is not None:
            rows[label] = cells
        elif any(c.strip() in ("Position", "Rotation") for c in cells):
            rows["component"] = cells
    else:
        raise _fail(path, "no 'Frame,Time (Seconds),X,Y,Z...' header row found (file truncated or not a Motive export)")
    for needed in ("Type", "Name", "component"):
        if needed not in rows:
            what = "Position/Rotation" if needed == "component" else needed
            raise _fail(path, f"header has no {what!r} row")
    return rows, index


def _motive_marker_columns(path: Path, rows: dict[str, list[str]], n_fields: int) -> list[tuple[str, list[int]]]:
    """Columns (x, y, z) of each Type "Marker" Position, in file order.

    Returns
    -------
    list of (str, list[int])
        Marker name and its three column indices (X, Y, Z).
    """
    def cell(row: str, j: int) -> str:
        values = rows.get(row, [])
        return values[j].strip() if j < len(values) else ""

    found: dict[tuple[str, str], dict[str, int]] = {}
    for j in range(n_fields):
        axis = cell("axis", j).upper()
        if cell("Type", j) != "Marker" or cell("component", j) != "Position" or axis not in ("X", "Y", "Z"):
            continue
        key = (cell("Name", j), cell("ID", j))
        slots = found.setdefault(key, {})
        if axis in slots:
            raise MarkerError(_one_line(f"{path}: duplicate marker label {key[0]!r} (two {axis} columns)"))
        slots[axis] = j
    if not found:
        types = sorted({c.strip() for c in rows["Type"][2:] if c.strip()})
        raise _fail(path, f"has no Marker position columns (types found: {', '.join(types) or 'none'})")
    markers = []
    for (name, _), slots in found.items():
        if len(slots) != 3:
            raise _fail(path, f"marker {name!r} lacks {'/'.join(a for a in 'XYZ' if a not in slots)} columns")
        markers.append((name, [slots["X"], slots["Y"], slots["Z"]]))
    return markers


def _motive_check_frame_count(path: Path, header: dict[str, str], n_rows: int) -> None:
    """Raise DataError if fewer data rows than "Total Exported Frames" (truncated)."""
    stated = _to_int(header.get("Total Exported Frames"))
    if stated is None:
        return
    if n_rows < stated:
        raise _fail(path, f"file is truncated (Total Exported Frames is {stated}, found {n_rows} data rows)")
    if n_rows > stated:
        log.warning("%s: Total Exported Frames is %d but %d data rows found", path, stated, n_rows)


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


def read_bvh(path: str | os.PathLike, units: str | None = None, rate_hz: float | None = None) -> Trial:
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
    units : str | None
        Length unit of OFFSETs and positions; default "cm" (not stated by BVH).
    rate_hz : float | None
        Override ``1 / Frame Time``.

    Returns
    -------
    Trial
        Joint (and End Site, labelled ``"<parent>_end"``) positions in metres,
        shape (n_frames, n_joints, 3); ``up_axis`` "+y".
    """
    p = Path(path)
    _check_readable(p)
    _check_rate_override(rate_hz)
    lines = _read_text(p).splitlines()
    if not any(ln.strip() for ln in lines):
        raise _fail(p, "file is empty")
    motion_at = next((i for i, ln in enumerate(lines) if ln.strip().upper() == "MOTION"), None)
    first = next(ln.strip() for ln in lines if ln.strip())
    if first.upper() != "HIERARCHY":
        raise _fail(p, "is not a BVH file (does not start with 'HIERARCHY')")
    if motion_at is None:
        raise _fail(p, "file is truncated (no MOTION section)")
    nodes, n_channels = _bvh_hierarchy(p, lines[:motion_at])
    n_frames, frame_time, values = _bvh_motion(p, lines, motion_at, n_channels)
    positions = _bvh_forward_kinematics(nodes, values)
    unit = _resolve_units(p, None, units, default="cm")
    rate = _resolve_rate(p, _snap_rate(1.0 / frame_time), rate_hz)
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
            return float(tok)
        except ValueError:
            raise _fail(path, f"line {line_no}: expected {what}, found {tok[:40]!r}") from None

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
                raise _fail(path, f"line {line_no}: expected '{{' after {tok} {name}")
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
            if not count_tok.isdigit():
                raise _fail(path, f"line {line_no}: bad channel count {count_tok[:20]!r}")
            node = nodes[stack[-1]]
            node.first_channel = n_channels
            for _ in range(int(count_tok)):
                ch, ch_line = take("a channel name")
                name = ch[0].upper() + ch[1:].lower() if ch else ch
                if name not in _BVH_CHANNELS:
                    raise _fail(path, f"line {ch_line}: unknown channel {ch[:30]!r}")
                node.channels.append(name)
            n_channels += len(node.channels)
        elif key == "}":
            if not stack:
                raise _fail(path, f"line {line_no}: unbalanced '}}'")
            stack.pop()
        else:
            raise _fail(path, f"line {line_no}: unexpected {tok[:40]!r} in HIERARCHY")
    if stack:
        raise _fail(path, f"hierarchy is not closed ({len(stack)} missing '}}')")
    if not nodes:
        raise _fail(path, "hierarchy defines no joints")
    return nodes, n_channels


def _bvh_motion(path: Path, lines: Sequence[str], motion_at: int, n_channels: int) -> tuple[int, float, np.ndarray]:
    """Parse the MOTION section.

    Returns
    -------
    n_frames : int
    frame_time : float
        Seconds per frame.
    values : np.ndarray
        Shape (n_frames, n_channels), channel values (positions in file
        units, rotations in degrees).
    """
    rest = [(i, ln) for i, ln in enumerate(lines[motion_at + 1:], motion_at + 2) if ln.strip()]
    if len(rest) < 2:
        raise _fail(path, "file is truncated (MOTION lacks 'Frames:' and 'Frame Time:')")
    m_frames = re.fullmatch(r"\s*Frames\s*:\s*(\d+)\s*", rest[0][1], flags=re.I)
    m_time = re.fullmatch(r"\s*Frame\s+Time\s*:\s*(\S+)\s*", rest[1][1], flags=re.I)
    if not m_frames:
        raise _fail(path, f"line {rest[0][0]}: expected 'Frames: <n>'")
    frame_time = _to_float(m_time.group(1)) if m_time else None
    if frame_time is None or not math.isfinite(frame_time) or frame_time <= 0:
        raise _fail(path, f"line {rest[1][0]}: expected 'Frame Time: <seconds>' with a positive value")
    n_frames = int(m_frames.group(1))
    rows = rest[2:]
    if n_frames == 0:
        raise _fail(path, "contains no frames (Frames: 0)")
    if len(rows) < n_frames:
        raise _fail(path, f"file is truncated (Frames: {n_frames}, found {len(rows)} frame lines)")
    if len(rows) > n_frames:
        log.warning("%s: Frames: %d but %d frame lines; reading the first %d", path, n_frames, len(rows), n_frames)
        rows = rows[:n_frames]
    rows = [(i, " ".join(ln.split())) for i, ln in rows]
    values = _parse_rows(path, rows, " ", n_channels, range(n_channels))
    if not np.all(np.isfinite(values)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(values), axis=1))[0])
        raise _fail(path, f"line {rows[bad][0]} has a blank or non-finite channel value")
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
    """World positions of all nodes for a block of frames.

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


def read_wide_csv(path: str | os.PathLike, units: str | None = None, rate_hz: float | None = None) -> Trial:
    """Read a generic wide CSV (``time,<m>_x,<m>_y,<m>_z,...``; see the module docstring).

    Parameters
    ----------
    path : str or os.PathLike
        The .csv file.
    units : str | None
        Length unit; default a ``# units: ...`` comment line, else "m".
    rate_hz : float | None
        Override the rate inferred from the time column.

    Returns
    -------
    Trial
        Positions in metres, shape (n_frames, n_markers, 3); blank cells NaN.
        ``meta`` holds ``time_start_s``.
    """
    p = Path(path)
    _check_readable(p)
    _check_rate_override(rate_hz)
    lines = _content_lines(_read_text(p))
    if not lines:
        raise _fail(p, "file is empty")
    comment_unit = None
    while lines and lines[0][1].lstrip().startswith("#"):
        m = _UNITS_COMMENT.match(lines[0][1].strip())
        if m:
            comment_unit = m.group(1)
        lines = lines[1:]
    if not lines:
        raise _fail(p, "has no header row")
    (header_line, header_text), rows = lines[0], lines[1:]
    columns = [c.strip() for c in next(csv.reader([header_text]), [])]
    labels, xyz_cols = _wide_csv_columns(p, header_line, columns)
    if not rows:
        raise _fail(p, "contains no frames")
    data = _parse_rows(p, rows, ",", len(columns), [0] + xyz_cols)
    times = data[:, 0]
    file_rate = _rate_from_times(p, times, [i for i, _ in rows]) if rate_hz is None or len(rows) > 1 else None
    rate = _resolve_rate(p, file_rate, rate_hz)
    unit = _resolve_units(p, comment_unit, units, default="m")
    positions = data[:, 1:].reshape(len(rows), len(labels), 3)
    meta = {"time_start_s": float(times[0]) if math.isfinite(times[0]) else 0.0}
    return _finish(p, "wide_csv", labels, positions, unit, rate, up_axis=None, meta=meta)


def _wide_csv_columns(path: Path, line_no: int, columns: list[str]) -> tuple[list[str], list[int]]:
    """Marker labels and their (x, y, z) column indices from the header row.

    Returns
    -------
    labels : list of str
    xyz_cols : list of int
        ``3 * len(labels)`` column indices, x/y/z of each marker in turn.
    """
    if not columns or columns[0].lower() not in _TIME_NAMES:
        raise _fail(path, f"line {line_no}: first column must be 'time' (found {columns[0][:40] if columns else ''!r})")
    found: dict[str, dict[str, int]] = {}
    for j, name in enumerate(columns[1:], 1):
        marker, sep, axis = name.rpartition("_")
        axis = axis.lower()
        if not sep or not marker or axis not in ("x", "y", "z"):
            raise _fail(path, f"line {line_no}: column {name[:40]!r} is not <marker>_x, _y or _z")
        slots = found.setdefault(marker, {})
        if axis in slots:
            raise MarkerError(_one_line(f"{path}: duplicate marker label {marker!r} (column {name!r} appears twice)"))
        slots[axis] = j
    if not found:
        raise _fail(path, f"line {line_no}: no marker columns after 'time'")
    labels, cols = [], []
    for marker, slots in found.items():
        if len(slots) != 3:
            raise _fail(path, f"marker {marker!r} lacks {', '.join(marker + '_' + a for a in 'xyz' if a not in slots)}")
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
    times = trial.time_s
    for k in range(trial.n_frames):
        writer.writerow([f"{times[k]:.10g}"] + [_fmt_num(v, 1.0) for v in flat[k]])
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
        run of missing samples times the sample period, seconds).
    """
    missing = np.isnan(trial.positions).any(axis=2)  # (frames, markers)
    period = 1.0 / trial.rate_hz
    markers = {
        lab: {
            "missing_fraction": float(missing[:, j].mean()) if trial.n_frames else 0.0,
            "longest_gap_s": _longest_run(missing[:, j]) * period,
        }
        for j, lab in enumerate(trial.labels)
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
        "markers": markers,
    }
