"""Impression ratings of spine animations: blinded sheets, reading, statistics, plots.

The paper (Sec. III, Fig. 10) had viewers watch line animations of the
measured human motion ("original") and of spine models with different joint
counts, and rate each animation with the semantic differential (SD) method on
seven adjective pairs (:data:`SD_PAIRS`). It showed box plots per model but ran
no statistics. This module covers the whole loop:

1. :func:`stimulus_plan` assigns every (model, motion) animation a blinded id
   ("S01", "S02", ...) in a randomised presentation order;
   :func:`write_key` saves that plan (the unblinding key) and
   :func:`write_rating_sheet` writes the blank sheet the viewers fill in, which
   never shows model names. :func:`sheet_instructions` is the text to hand out.
2. :func:`read_ratings` reads the filled sheets (CSV or .xlsx), checks every
   cell and joins them with the key into one long table.
3. :func:`analyse` runs a Friedman test per scale, Wilcoxon signed-rank post
   hoc tests between every pair of models (Holm-corrected within the scale) and
   effect sizes; :func:`plot_boxes` draws Fig. 10; :func:`write_analysis`
   writes the tables, the figure and a short Markdown report.

Score convention
----------------
Every scale runs from 1 to 7. **1 means the first (left) adjective of the pair
fully applies, 7 means the second (right) adjective fully applies, 4 is
neutral.** So on ``smooth_jerky`` 1 = very smooth and 7 = very jerky, and on
``humanlike_machinelike`` a *lower* score is *more human-like*. The sheets,
the instructions, the plots and the report all use this convention, and
``median_diff`` in the pairwise table is ``a - b`` on this scale (positive:
model a was rated nearer the right adjective than model b).

Statistics
----------
* Blocks are (rater, motion): one viewer's scores of every model for one
  motion. The Friedman test (``scipy.stats.friedmanchisquare``, tie-corrected)
  uses only *complete* blocks, those with a score for every model; incomplete
  blocks are dropped and counted in ``dropped_blocks``. Kendall's
  W = chi2 / (n (k - 1)) (n blocks, k models) measures how consistently the
  blocks rank the models (0 = no agreement, 1 = all blocks rank alike).
* Pairwise: ``scipy.stats.wilcoxon`` on the paired differences a - b over the
  blocks that have both models, two-sided, ``zero_method="wilcox"`` (blocks
  with a zero difference are discarded before ranking). The method is chosen
  explicitly, so results do not depend on the SciPy version: ``"exact"`` when
  the non-zero differences have no tied magnitudes and there are at most 50 of
  them, else ``"asymptotic"`` (normal approximation with the tie-corrected
  variance, no continuity correction). If every difference is zero there is
  no evidence of a difference: statistic 0, p = 1, rank-biserial 0.
* ``p_holm`` is the Holm-Bonferroni adjustment over all model pairs *within one
  scale* (:func:`holm`); the seven scales are not corrected against each other.
* ``rank_biserial`` is the matched-pairs rank-biserial correlation
  (:func:`rank_biserial`): (sum of the ranks of the positive differences - sum
  of the ranks of the negative ones) / total rank sum, over non-zero
  differences; +1 means a > b in every block with a difference.

Caveat: every viewer contributes one block per motion, so blocks from the same
viewer are not independent, and with the paper's five viewers the tests have
little power; treat p-values as descriptive.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from spinedesign.files.atomic import atomic_write_bytes, atomic_write_text
from spinedesign.files.transaction import OutputSet
from spinedesign.errors import DataError, one_line
from spinedesign.files.reading import check_regular_file, excerpt, read_bounded
from spinedesign.files.names import csv_frame, csv_text, csv_value, markdown_text

__all__ = [
    "ANALYSIS_FILES",
    "KEY_COLUMNS",
    "SCALES",
    "SD_PAIRS",
    "SHEET_COLUMNS",
    "RatingsAnalysis",
    "analyse",
    "holm",
    "plot_boxes",
    "rank_biserial",
    "read_ratings",
    "sheet_instructions",
    "stimulus_plan",
    "write_analysis",
    "write_key",
    "write_rating_sheet",
]

SD_PAIRS: tuple[tuple[str, str], ...] = (
    ("Pleasant", "Unpleasant"),
    ("Smooth", "Jerky"),
    ("Fast", "Slow"),
    ("Careful", "Thoughtless"),
    ("Interesting", "Boring"),
    ("Experienced", "Inexperienced"),
    ("Human-like", "Machine-like"),
)
"""The seven adjective pairs of the paper, in its order: (score 1, score 7)."""

SCALES: tuple[str, ...] = (
    "pleasant_unpleasant",
    "smooth_jerky",
    "fast_slow",
    "careful_thoughtless",
    "interesting_boring",
    "experienced_inexperienced",
    "humanlike_machinelike",
)
"""Column names of the seven scales, in the order of :data:`SD_PAIRS`."""

SCORE_MIN, SCORE_MAX = 1, 7

KEY_COLUMNS: tuple[str, ...] = ("order", "stimulus", "model", "motion", "file")
"""Columns of the stimulus plan and of the key file."""

SHEET_COLUMNS: tuple[str, ...] = ("rater", "order", "stimulus", "file") + SCALES
"""Columns of a rating sheet; ``rater``, ``stimulus`` and the scales are required when reading."""

ANALYSIS_FILES: tuple[str, ...] = (
    "ratings_summary.csv",
    "friedman.csv",
    "pairwise.csv",
    "ratings_boxplots.png",
    "ratings_report.md",
)
"""The files :func:`write_analysis` writes."""

_PAIR_OF = dict(zip(SCALES, SD_PAIRS))
_RATING_COLUMNS = ("rater", "stimulus", "model", "motion", "scale", "score")
_INT_RE = re.compile(r"[+-]?\d+(?:\.0*)?")


# --------------------------------------------------------------------------
# Small helpers
# --------------------------------------------------------------------------


def _show(value: str) -> str:
    """A cell value for an error message: one line, then quoted and shortened by :func:`.io.excerpt`."""
    return excerpt(one_line(value))


def _check_names(names: Sequence[str], what: str) -> list[str]:
    """Validate a list of unique, non-empty strings (ValueError otherwise)."""
    if isinstance(names, str):
        raise TypeError(f"{what} must be a list of names, not the single string {names!r}")
    names = list(names)
    if not names:
        raise ValueError(f"{what}: give at least one name")
    seen: set[str] = set()
    for name in names:
        if not isinstance(name, str) or not name.strip():
            raise ValueError(f"{what}: every name must be a non-empty string, got {name!r}")
        if name != name.strip():
            raise ValueError(f"{what}: name {name!r} has leading or trailing spaces")
        if name in seen:
            raise ValueError(f"{what}: duplicate name {name!r}")
        seen.add(name)
    return names


def _csv_text(header: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow([csv_text(c) for c in header])
    writer.writerows([csv_text(c) for c in row] for row in rows)
    return buf.getvalue()


def _frame_csv(frame: pd.DataFrame) -> str:
    return csv_frame(frame).to_csv(index=False, float_format="%.6g", lineterminator="\n")


# --------------------------------------------------------------------------
# Stimulus plan, sheets, key
# --------------------------------------------------------------------------


def stimulus_plan(models: list[str], motions: list[str], seed: int) -> pd.DataFrame:
    """Blinded, randomised presentation plan: one row per (model, motion).

    Returns columns ``order`` (1..N, presentation order), ``stimulus`` (blinded
    id "S01", "S02", ... numbered in presentation order), ``model``, ``motion``
    and ``file`` (``stimuli/<stimulus>.gif``, the name to give the rendered
    animation), sorted by ``order``. The order is a permutation drawn from
    ``numpy.random.default_rng(seed)``: the same seed gives the same plan.
    Raises ValueError for empty or duplicated names.
    """
    models = _check_names(models, "models")
    motions = _check_names(motions, "motions")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an integer, got {seed!r}")
    pairs = [(m, t) for m in models for t in motions]
    n = len(pairs)
    perm = np.random.default_rng(int(seed)).permutation(n)
    width = max(2, len(str(n)))
    rows = []
    for position, index in enumerate(perm, start=1):
        model, motion = pairs[int(index)]
        stim = f"S{position:0{width}d}"
        rows.append({"order": position, "stimulus": stim, "model": model, "motion": motion,
                     "file": f"stimuli/{stim}.gif"})
    return pd.DataFrame(rows, columns=list(KEY_COLUMNS))


def _check_plan(plan: pd.DataFrame, need: Sequence[str]) -> pd.DataFrame:
    """Validate a plan frame (ValueError) and return it sorted by order."""
    if not isinstance(plan, pd.DataFrame):
        raise TypeError("plan must be a pandas DataFrame from stimulus_plan()")
    missing = [c for c in need if c not in plan.columns]
    if missing:
        raise ValueError(f"plan lacks column(s) {', '.join(missing)}")
    if plan.empty:
        raise ValueError("plan has no stimuli")
    if plan["stimulus"].astype(str).duplicated().any():
        dup = plan.loc[plan["stimulus"].astype(str).duplicated(), "stimulus"].iloc[0]
        raise ValueError(f"plan lists stimulus {dup!r} twice")
    return plan.sort_values("order", kind="stable").reset_index(drop=True)


def write_rating_sheet(path: Path, plan: pd.DataFrame, raters: int | list[str] = 1) -> Path:
    """Write the blank rating sheet (CSV) the viewers fill in; returns ``path``.

    Columns: ``rater, order, stimulus, file`` and the seven :data:`SCALES`
    columns, left empty. One row per rater x stimulus, each rater's rows in
    presentation order. ``raters`` is a count (named R1..Rk) or a list of ids.
    The sheet carries no model or motion names (it is blind); keep the key
    (:func:`write_key`) away from the viewers. The file is replaced atomically.
    """
    plan = _check_plan(plan, ("order", "stimulus", "file"))
    if isinstance(raters, bool):
        raise TypeError(f"raters must be a count or a list of ids, got {raters!r}")
    if isinstance(raters, (int, np.integer)):
        if raters < 1:
            raise ValueError(f"raters must be at least 1, got {raters}")
        names = [f"R{i}" for i in range(1, int(raters) + 1)]
    else:
        names = _check_names(raters, "raters")
    blank = [""] * len(SCALES)
    rows = [
        [rater, int(r.order), str(r.stimulus), str(r.file), *blank]
        for rater in names
        for r in plan.itertuples(index=False)
    ]
    return atomic_write_text(Path(path), _csv_text(SHEET_COLUMNS, rows))


def sheet_instructions() -> str:
    """Plain-text instructions for the viewers: the 1..7 convention and each pair."""
    lines = [
        "How to rate the animations",
        "",
        "You will watch short line animations of an upper body moving. Watch each",
        "animation in the order given by the 'order' column of your sheet (the",
        "'file' column names the animation), then rate it on the seven scales.",
        "",
        "Each scale is a pair of opposite adjectives. Write one whole number from 1",
        "to 7 in every scale column:",
        "",
        "  1 = the LEFT adjective describes the motion completely",
        "  2 = quite the left adjective",
        "  3 = slightly the left adjective",
        "  4 = neutral, neither or both",
        "  5 = slightly the right adjective",
        "  6 = quite the right adjective",
        "  7 = the RIGHT adjective describes the motion completely",
        "",
        "The scales (column: 1 = left ... 7 = right):",
        "",
    ]
    for i, (scale, (left, right)) in enumerate(zip(SCALES, SD_PAIRS), start=1):
        lines.append(f"  {i}) {scale}: 1 = {left} ... 7 = {right}")
    lines += [
        "",
        "There are no right or wrong answers; give your first impression. Do not",
        "leave a cell empty, and do not change the rater, order, stimulus or file",
        "columns.",
        "",
    ]
    return "\n".join(lines)


def write_key(path: Path, plan: pd.DataFrame) -> Path:
    """Write the plan (the unblinding key: stimulus -> model, motion) as CSV; returns ``path``."""
    plan = _check_plan(plan, KEY_COLUMNS)
    cols = list(KEY_COLUMNS) + [c for c in plan.columns if c not in KEY_COLUMNS]
    return atomic_write_text(Path(path), _frame_csv(plan[cols]))


# --------------------------------------------------------------------------
# Reading tables (CSV or xlsx) with their line numbers
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class _Table:
    path: Path
    unit: str  # "line" for CSV, "row" for xlsx
    header: list[str]
    rows: list[tuple[int, list[str]]]  # (1-based line/row number, cells)

    def where(self, number: int, column: str | None = None) -> str:
        place = f"{self.path} {self.unit} {number}"
        return f"{place}, column {column}" if column else place


def _cell_text(value: object) -> str:
    """One spreadsheet cell as text (integral floats without '.0')."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "TRUE" if value else "FALSE"
    if isinstance(value, float):
        if math.isfinite(value) and value == int(value):
            return str(int(value))
        return repr(value)
    return str(value).strip()


def _read_csv_rows(path: Path, what: str) -> tuple[list[str], list[tuple[int, list[str]]], str]:
    data = read_bounded(path, what, MAX_TABLE_BYTES)
    try:
        text = data.decode("utf-8-sig").replace("\r\n", "\n").replace("\r", "\n")  # as read_text does
    except UnicodeDecodeError:
        raise DataError(f"{path}: not UTF-8 text; save the sheet as CSV (UTF-8)") from None
    first = text.split("\n", 1)[0]
    delimiter = ","
    if "," not in first:
        if ";" in first:
            delimiter = ";"
        elif "\t" in first:
            delimiter = "\t"
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=delimiter)
    records: list[tuple[int, list[str]]] = []
    previous = 0
    try:
        for record in reader:
            records.append((previous + 1, [csv_value(c.strip()) for c in record]))  # as csv_text wrote it
            previous = reader.line_num
    except csv.Error as exc:
        raise DataError(one_line(f"{path} line {reader.line_num}: malformed CSV ({exc})")) from None
    if not records:
        raise DataError(f"{path}: empty file (no header line)")
    return records[0][1], records[1:], "line"


def _read_xlsx_rows(path: Path) -> tuple[list[str], list[tuple[int, list[str]]], str]:
    try:
        import openpyxl
        from openpyxl.utils.exceptions import InvalidFileException
    except ImportError:  # pragma: no cover - openpyxl is a pandas extra
        raise DataError(f"{path}: reading .xlsx needs openpyxl (pip install openpyxl)") from None
    try:
        book = openpyxl.load_workbook(path, read_only=True, data_only=True)
    except (OSError, ValueError, KeyError, TypeError, zipfile.BadZipFile, InvalidFileException) as exc:
        raise DataError(one_line(f"{path}: not a readable .xlsx workbook ({exc})")) from None
    try:
        if not book.worksheets:
            raise DataError(f"{path}: the workbook has no worksheet")
        sheet = book.worksheets[0]
        records = [
            (number, [_cell_text(v) for v in values])
            for number, values in enumerate(sheet.iter_rows(values_only=True), start=1)
        ]
    finally:
        book.close()
    if not records or not any(records[0][1]):
        raise DataError(f"{path} row 1: no header row (the first worksheet must start with the header)")
    return records[0][1], records[1:], "row"


#: Largest rating sheet or key file read, bytes: a sheet has a line per rater and stimulus.
MAX_TABLE_BYTES = 64 * 1024 ** 2


def _read_table(path: Path, required: Sequence[str], what: str) -> _Table:
    """Read a CSV or .xlsx table, check its header has ``required``; skip blank rows."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: {what} not found")
    check_regular_file(path, what, MAX_TABLE_BYTES)  # a folder, FIFO or device is refused by name, unopened
    suffix = path.suffix.lower()
    if suffix in (".xlsx", ".xlsm"):
        header, rows, unit = _read_xlsx_rows(path)
    elif suffix in (".xls", ".ods"):
        raise DataError(f"{path}: {suffix} is not supported; save the {what} as .csv or .xlsx")
    else:
        header, rows, unit = _read_csv_rows(path, what)
    header = [h.strip().lower() for h in header]
    while header and not header[-1]:
        header.pop()
    seen: set[str] = set()
    for name in header:
        if name and name in seen and name in required:
            raise DataError(f"{path} {unit} 1: column {name} appears twice in the header")
        seen.add(name)
    for name in required:
        if name not in seen:
            shown = ", ".join(h for h in header if h) or "nothing"
            raise DataError(one_line(f"{path} {unit} 1: missing column {name} (the header has: "
                                      f"{excerpt(shown) if shown != 'nothing' else shown})"))
    kept = []
    width = len(header)
    for number, cells in rows:
        if not any(cells):
            continue  # blank line, or a spreadsheet's empty trailing row
        extra = [c for c in cells[width:] if c]
        if extra:
            raise DataError(one_line(
                f"{path} {unit} {number}: {len(cells)} cells but the header has {width} columns "
                f"(extra value {_show(extra[0])})"))
        kept.append((number, cells + [""] * (width - len(cells))))
    return _Table(path, unit, header, kept)


def _parse_score(table: _Table, number: int, column: str, text: str) -> int:
    if not _INT_RE.fullmatch(text):
        raise DataError(one_line(
            f"{table.where(number, column)}: {_show(text)} is not a whole number {SCORE_MIN}..{SCORE_MAX}"))
    value = int(float(text))
    if not SCORE_MIN <= value <= SCORE_MAX:
        raise DataError(f"{table.where(number, column)}: {value} is outside {SCORE_MIN}..{SCORE_MAX}")
    return value


def _read_key(key_path: Path) -> tuple[dict[str, tuple[str, str]], list[str], list[str]]:
    """stimulus -> (model, motion), plus models and motions in order of first appearance."""
    table = _read_table(key_path, ("stimulus", "model", "motion"), "key file")
    col = {name: table.header.index(name) for name in ("stimulus", "model", "motion")}
    key: dict[str, tuple[str, str]] = {}
    line_of: dict[str, int] = {}
    pair_line: dict[tuple[str, str], int] = {}
    models: list[str] = []
    motions: list[str] = []
    for number, cells in table.rows:
        values = {name: cells[i] for name, i in col.items()}
        for name, value in values.items():
            if not value:
                raise DataError(f"{table.where(number, name)}: blank {name}")
        stim, model, motion = values["stimulus"], values["model"], values["motion"]
        if stim in key:
            raise DataError(one_line(
                f"{table.where(number, 'stimulus')}: stimulus {_show(stim)} already listed on "
                f"{table.unit} {line_of[stim]}"))
        if (model, motion) in pair_line:
            raise DataError(one_line(
                f"{table.where(number, 'model')}: model {_show(model)} with motion {_show(motion)} "
                f"already listed on {table.unit} {pair_line[(model, motion)]}"))
        key[stim] = (model, motion)
        line_of[stim] = number
        pair_line[(model, motion)] = number
        if model not in models:
            models.append(model)
        if motion not in motions:
            motions.append(motion)
    if not key:
        raise DataError(f"{table.path}: the key lists no stimuli")
    return key, models, motions


def read_ratings(
    sheet_paths: list[Path] | Path,
    key_path: Path,
    allow_missing: bool = False,
) -> pd.DataFrame:
    """Read filled rating sheets (CSV or .xlsx) and unblind them with the key.

    Returns a long table, one row per score, with columns ``rater, stimulus,
    model, motion, scale, score`` (score an int in 1..7), in sheet, row and
    :data:`SCALES` order. ``result.attrs["models"]`` and ``["motions"]`` hold
    the key's names in order of first appearance (:func:`analyse` uses them).

    Every sheet needs the columns ``rater``, ``stimulus`` and all seven scales
    (``order``, ``file`` and any other columns are ignored); header names are
    matched ignoring case and surrounding spaces. Completely empty rows are
    skipped. A blank score cell is an error unless ``allow_missing`` is true,
    in which case it is dropped. Raises :class:`DataError` naming the file,
    line (row in .xlsx; the header is 1) and column for a missing file or
    column, a stimulus not in the key, a score that is not a whole number in
    1..7, a blank cell, or a (rater, stimulus) rated twice in any of the sheets.
    """
    if isinstance(sheet_paths, (str, os.PathLike)):
        sheet_paths = [Path(sheet_paths)]
    sheet_paths = [Path(p) for p in sheet_paths]
    if not sheet_paths:
        raise DataError("no rating sheets given")
    key, models, motions = _read_key(Path(key_path))
    records: list[tuple[str, str, str, str, str, int]] = []
    first_seen: dict[tuple[str, str], str] = {}
    for path in sheet_paths:
        table = _read_table(path, ("rater", "stimulus") + SCALES, "rating sheet")
        col = {name: table.header.index(name) for name in ("rater", "stimulus") + SCALES}
        n_rows = 0
        for number, cells in table.rows:
            rater = cells[col["rater"]]
            stim = cells[col["stimulus"]]
            if not rater:
                raise DataError(f"{table.where(number, 'rater')}: blank rater id")
            if not stim:
                raise DataError(f"{table.where(number, 'stimulus')}: blank stimulus id")
            if stim not in key:
                raise DataError(one_line(
                    f"{table.where(number, 'stimulus')}: stimulus {_show(stim)} is not in the key {key_path}"))
            here = table.where(number)
            if (rater, stim) in first_seen:
                raise DataError(one_line(
                    f"{table.where(number, 'rater/stimulus')}: rater {_show(rater)} rated stimulus "
                    f"{_show(stim)} twice (also {first_seen[(rater, stim)]})"))
            first_seen[(rater, stim)] = here
            model, motion = key[stim]
            n_rows += 1
            for scale in SCALES:
                text = cells[col[scale]]
                if not text:
                    if allow_missing:
                        continue
                    raise DataError(
                        f"{table.where(number, scale)}: blank score (fill in {SCORE_MIN}..{SCORE_MAX}, "
                        f"or pass ratings.allow_missing (allow_missing=True) to drop blank cells)",
                        settings=("ratings.allow_missing",))
                records.append((rater, stim, model, motion, scale, _parse_score(table, number, scale, text)))
        if n_rows == 0:
            raise DataError(f"{table.path}: the sheet has no rating rows")
    frame = pd.DataFrame.from_records(records, columns=list(_RATING_COLUMNS))
    frame["score"] = frame["score"].astype("int64")
    frame.attrs["models"] = list(models)
    frame.attrs["motions"] = list(motions)
    return frame


# --------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------


def holm(pvalues: Sequence[float]) -> np.ndarray:
    """Holm-Bonferroni adjusted p-values, in the input order.

    With the m finite p-values sorted ascending, p_(1) <= ... <= p_(m), the
    adjusted value is ``max over j <= i of min(1, (m - j + 1) p_(j))`` (so the
    adjusted values are monotone in the raw ones). NaN entries are left NaN
    and do not count towards m.
    """
    p = np.asarray(pvalues, dtype=float).reshape(-1)
    out = np.full(p.shape, np.nan)
    finite = np.flatnonzero(np.isfinite(p))
    if finite.size == 0:
        return out
    vals = p[finite]
    if np.any((vals < 0) | (vals > 1)):
        raise ValueError("p-values must lie in [0, 1]")
    m = vals.size
    order = np.argsort(vals, kind="stable")
    scaled = np.minimum(1.0, (m - np.arange(m)) * vals[order])
    adjusted = np.maximum.accumulate(scaled)
    out[finite[order]] = adjusted
    return out


def _stats():
    """scipy.stats, imported when an analysis first needs it: importing it
    costs every command 0.5 s."""
    from scipy import stats

    return stats


def rank_biserial(differences: Sequence[float]) -> float:
    """Matched-pairs rank-biserial correlation of paired differences.

    Zero differences are discarded; the absolute values of the rest are ranked
    (ties get average ranks) and the result is (R+ - R-) / (R+ + R-), between
    -1 (every difference negative) and +1 (every difference positive). With no
    non-zero difference it is 0.
    """
    d = np.asarray(differences, dtype=float).reshape(-1)
    d = d[np.isfinite(d) & (d != 0)]
    if d.size == 0:
        return 0.0
    ranks = _stats().rankdata(np.abs(d))
    plus = ranks[d > 0].sum()
    minus = ranks[d < 0].sum()
    return float((plus - minus) / (plus + minus))


@dataclass(frozen=True, eq=False)
class RatingsAnalysis:
    """Result of :func:`analyse`.

    summary
        One row per (scale, model): ``n`` scores, ``median``, ``mean``, ``q1``
        and ``q3`` (25th / 75th percentiles, linear interpolation), all in
        score points on the 1..7 scale; ``adjective_1`` / ``adjective_7`` name
        the ends of the scale.
    friedman
        One row per scale: ``n_blocks`` complete (rater, motion) blocks used,
        ``dropped_blocks`` incomplete blocks left out, ``k_models``, ``chi2``
        (tie-corrected Friedman statistic), ``df`` (k - 1), ``p``,
        ``kendall_w`` (chi2 / (n (k - 1))) and ``note`` (why chi2 is NaN, if it is).
    pairwise
        One row per scale and model pair (``model_a``, ``model_b``): ``n``
        blocks with both models, ``n_nonzero`` of them with a non-zero
        difference, ``median_diff`` (median of a - b, score points),
        ``wilcoxon_T`` (smaller of the signed rank sums), ``method``
        ("exact" or "asymptotic"), ``p_raw``, ``p_holm`` (Holm within the
        scale), ``rank_biserial`` (+1: a higher, i.e. nearer the right
        adjective, in every block) and ``significant`` (p_holm < alpha).
    """

    summary: pd.DataFrame
    friedman: pd.DataFrame
    pairwise: pd.DataFrame
    models: tuple[str, ...]
    scales: tuple[str, ...]
    alpha: float


def _prepare(ratings: pd.DataFrame, models_order: Sequence[str] | None,
             scales: Sequence[str] | None = None) -> tuple[pd.DataFrame, list[str], list[str]]:
    """Validate a ratings table; return it (strings, int scores) with models and scales to use."""
    if not isinstance(ratings, pd.DataFrame):
        raise DataError("ratings must be the table returned by read_ratings()")
    missing = [c for c in ("rater", "motion", "model", "scale", "score") if c not in ratings.columns]
    if missing:
        raise DataError(f"ratings table: missing column {missing[0]}")
    if ratings.empty:
        raise DataError("ratings table: no scores")
    work = ratings.copy()
    for c in ("rater", "motion", "model", "scale"):
        work[c] = work[c].astype(str)
    score = pd.to_numeric(work["score"], errors="coerce")
    bad = score.isna() | (score != np.round(score)) | (score < SCORE_MIN) | (score > SCORE_MAX)
    if bad.any():
        i = int(np.flatnonzero(bad.to_numpy())[0])
        raise DataError(one_line(
            f"ratings table row {i + 1}, column score: {_show(str(ratings['score'].iloc[i]))} "
            f"is not a whole number {SCORE_MIN}..{SCORE_MAX}"))
    work["score"] = score.astype("int64")
    unknown = sorted(set(work["scale"]) - set(SCALES))
    if unknown:
        raise DataError(f"ratings table: unknown scale {unknown[0]!r} (expected one of {', '.join(SCALES)})")
    present = list(dict.fromkeys(work["model"]))
    if models_order is not None:
        if isinstance(models_order, str):
            raise DataError(f"models_order must be a list of model names, not {models_order!r}")
        models = [str(m) for m in models_order]
        if not models:
            raise DataError("models_order is empty")
        dup = [m for i, m in enumerate(models) if m in models[:i]]
        if dup:
            raise DataError(f"models_order lists model {dup[0]!r} twice")
        absent = [m for m in models if m not in present]
        if absent:
            raise DataError(one_line(
                f"models_order: model {absent[0]!r} has no ratings (models rated: {', '.join(present)})"))
        work = work[work["model"].isin(models)]
    else:
        hinted = [str(m) for m in ratings.attrs.get("models", []) if str(m) in present]
        models = hinted + [m for m in present if m not in hinted]
    if scales is None:
        scale_list = [s for s in SCALES if s in set(work["scale"])]
    else:
        scale_list = [str(s) for s in ([scales] if isinstance(scales, str) else scales)]
        bad_scale = [s for s in scale_list if s not in SCALES]
        if bad_scale:
            raise DataError(f"unknown scale {bad_scale[0]!r} (expected one of {', '.join(SCALES)})")
        work = work[work["scale"].isin(scale_list)]
    dup = work.duplicated(["rater", "motion", "model", "scale"])
    if dup.any():
        r = work[dup].iloc[0]
        raise DataError(one_line(
            f"ratings table: rater {r['rater']!r} scored model {r['model']!r}, motion {r['motion']!r} "
            f"on {r['scale']} more than once"))
    return work.reset_index(drop=True), models, scale_list


def _wilcoxon(d: np.ndarray) -> tuple[float, str, float]:
    """(statistic, method, p) of a two-sided Wilcoxon signed-rank test on differences ``d``."""
    nz = d[d != 0]
    if nz.size == 0:
        return 0.0, "all differences zero", 1.0
    magnitudes = np.abs(nz)
    ties = np.unique(magnitudes).size < magnitudes.size
    method = "exact" if (not ties and nz.size <= 50) else "asymptotic"
    try:
        res = _stats().wilcoxon(nz, zero_method="wilcox", alternative="two-sided", method=method)
    except ValueError:
        if method != "asymptotic":
            raise
        # SciPy < 1.11 calls the normal approximation "approx".
        res = _stats().wilcoxon(nz, zero_method="wilcox", alternative="two-sided", method="approx")
    return float(res.statistic), method, float(res.pvalue)


def analyse(
    ratings: pd.DataFrame,
    models_order: list[str] | None = None,
    alpha: float = 0.05,
) -> RatingsAnalysis:
    """Friedman tests, Holm-corrected pairwise Wilcoxon tests and summaries per scale.

    ``ratings`` is the table of :func:`read_ratings`. Models are taken in
    ``models_order`` if given (models not listed are left out of the
    analysis), else in the key's order of first appearance
    (``ratings.attrs["models"]``), else in the table's. See the module
    docstring and :class:`RatingsAnalysis` for the tests and the columns.
    """
    if not (isinstance(alpha, (int, float)) and 0 < alpha < 1):
        raise ValueError(f"alpha must be between 0 and 1, got {alpha!r}")
    work, models, scales = _prepare(ratings, models_order)
    k = len(models)
    summary_rows, friedman_rows, pair_rows = [], [], []
    for scale in scales:
        left, right = _PAIR_OF[scale]
        sub = work[work["scale"] == scale]
        for model in models:
            s = sub.loc[sub["model"] == model, "score"].to_numpy(dtype=float)
            if s.size:
                q1, med, q3 = np.percentile(s, [25, 50, 75])
                mean = float(s.mean())
            else:
                q1 = med = q3 = mean = np.nan
            summary_rows.append({"scale": scale, "adjective_1": left, "adjective_7": right, "model": model,
                                 "n": int(s.size), "median": float(med), "mean": mean,
                                 "q1": float(q1), "q3": float(q3)})
        table = sub.pivot(index=["rater", "motion"], columns="model", values="score").reindex(columns=models)
        complete = table.dropna(how="any")
        n_blocks = len(complete)
        chi2 = p = w = np.nan
        note = ""
        if k < 3:
            note = f"Friedman test needs at least 3 models, got {k}"
        elif n_blocks < 2:
            note = f"Friedman test needs at least 2 complete (rater, motion) blocks, got {n_blocks}"
        else:
            matrix = complete.to_numpy(dtype=float)
            if np.all(matrix == matrix[:, :1]):
                chi2, p, w = 0.0, 1.0, 0.0
                note = "every block gave all models the same score"
            else:
                res = _stats().friedmanchisquare(*matrix.T)
                chi2, p = float(res.statistic), float(res.pvalue)
                w = chi2 / (n_blocks * (k - 1))
        friedman_rows.append({"scale": scale, "adjective_1": left, "adjective_7": right,
                              "n_blocks": n_blocks, "dropped_blocks": int(len(table) - n_blocks),
                              "k_models": k, "chi2": chi2, "df": k - 1, "p": p, "kendall_w": w,
                              "note": note})
        scale_pairs = []
        for i in range(k):
            for j in range(i + 1, k):
                a, b = models[i], models[j]
                both = table[[a, b]].dropna(how="any")
                d = (both[a] - both[b]).to_numpy(dtype=float)
                row = {"scale": scale, "model_a": a, "model_b": b, "n": int(d.size),
                       "n_nonzero": int(np.count_nonzero(d)),
                       "median_diff": float(np.median(d)) if d.size else np.nan}
                if d.size:
                    stat, method, p_raw = _wilcoxon(d)
                    row.update(wilcoxon_T=stat, method=method, p_raw=p_raw, rank_biserial=rank_biserial(d))
                else:
                    row.update(wilcoxon_T=np.nan, method="no paired blocks", p_raw=np.nan,
                               rank_biserial=np.nan)
                scale_pairs.append(row)
        adjusted = holm([r["p_raw"] for r in scale_pairs])
        for row, p_adj in zip(scale_pairs, adjusted):
            row["p_holm"] = float(p_adj)
            row["significant"] = bool(np.isfinite(p_adj) and p_adj < alpha)
        pair_rows.extend(scale_pairs)
    summary = pd.DataFrame(summary_rows, columns=["scale", "adjective_1", "adjective_7", "model", "n",
                                                  "median", "mean", "q1", "q3"])
    friedman = pd.DataFrame(friedman_rows, columns=["scale", "adjective_1", "adjective_7", "n_blocks",
                                                    "dropped_blocks", "k_models", "chi2", "df", "p",
                                                    "kendall_w", "note"])
    pairwise = pd.DataFrame(pair_rows, columns=["scale", "model_a", "model_b", "n", "n_nonzero",
                                                "median_diff", "wilcoxon_T", "method", "p_raw", "p_holm",
                                                "rank_biserial", "significant"])
    return RatingsAnalysis(summary=summary, friedman=friedman, pairwise=pairwise,
                           models=tuple(models), scales=tuple(scales), alpha=float(alpha))


# --------------------------------------------------------------------------
# Plot and outputs
# --------------------------------------------------------------------------


def plot_boxes(
    ratings: pd.DataFrame,
    path: Path,
    models_order: list[str] | None = None,
    scales: list[str] | None = None,
) -> Path:
    """Box plots of the scores per model, one panel per scale (cf. paper Fig. 10).

    Seven scales give a 2 x 4 grid with the eighth panel hidden. The y axis
    runs 1..7 with the adjectives at its ends (1 = left adjective at the
    bottom); every score is drawn as a dot, jittered sideways and by at most
    0.12 up or down (fixed seed) so equal scores stay visible. The PNG is written atomically; returns ``path``.
    """
    work, models, scale_list = _prepare(ratings, models_order, scales)
    if not scale_list:
        raise DataError("ratings table: no scores for the requested scales")
    n = len(scale_list)
    ncols = min(4, n)
    nrows = math.ceil(n / ncols)
    fig = Figure(figsize=(3.1 * ncols, 3.0 * nrows), dpi=110)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    rng = np.random.default_rng(0)
    positions = np.arange(1, len(models) + 1)
    for index, scale in enumerate(scale_list):
        ax = axes.flat[index]
        left, right = _PAIR_OF[scale]
        sub = work[work["scale"] == scale]
        data = [sub.loc[sub["model"] == m, "score"].to_numpy(dtype=float) for m in models]
        have = [i for i, d in enumerate(data) if d.size]
        if have:
            ax.boxplot([data[i] for i in have], positions=positions[have], widths=0.55,
                       showfliers=False, medianprops={"color": "C3", "linewidth": 1.5})
        for i, d in enumerate(data):
            if d.size:
                x = positions[i] + rng.uniform(-0.22, 0.22, d.size)
                y = d + rng.uniform(-0.12, 0.12, d.size)  # scores are whole numbers
                ax.plot(x, y, "o", ms=3.2, alpha=0.55, color="C0", mec="none", zorder=3)
        ax.set_xticks(positions)
        ax.set_xticklabels(models, fontsize=7)
        ax.set_xlim(0.4, len(models) + 0.6)
        ax.set_ylim(SCORE_MIN - 0.5, SCORE_MAX + 0.5)
        ticks = list(range(SCORE_MIN, SCORE_MAX + 1))
        labels = [str(t) for t in ticks]
        labels[0] = f"{left} 1"
        labels[-1] = f"{right} 7"
        ax.set_yticks(ticks)
        ax.set_yticklabels(labels, fontsize=6.5)
        ax.axhline(4, color="0.7", lw=0.8, ls=":")
        ax.grid(axis="y", alpha=0.25)
        ax.set_title(f"{left} / {right}", fontsize=8.5)
        ax.set_xlabel("model", fontsize=7)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    fig.suptitle("Impression scores per model (1 = left adjective, 7 = right; cf. paper Fig. 10)",
                 fontsize=9.5)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return atomic_write_bytes(Path(path), buf.getvalue())


def _fmt_p(p: float) -> str:
    if not np.isfinite(p):
        return "n/a"
    return "< 0.001" if p < 0.001 else f"= {p:.3f}"


def _report(analysis: RatingsAnalysis, ratings: pd.DataFrame) -> str:
    raters = ratings["rater"].astype(str).nunique() if "rater" in ratings else 0
    motions = ratings["motion"].astype(str).nunique() if "motion" in ratings else 0
    data_line = (f"Data: {len(ratings)} scores from {raters} rater(s), {motions} motion(s), "
                 f"{len(analysis.models)} model(s) ({', '.join(markdown_text(m) for m in analysis.models)}).")
    friedman_method = ("- Friedman test per scale (scipy.stats.friedmanchisquare, tie-corrected); blocks are "
                       "(rater, motion), and blocks lacking a score for any model are dropped. Effect size: "
                       "Kendall's W = chi2 / (n (k - 1)).")
    posthoc_method = ("- Post hoc: two-sided Wilcoxon signed-rank test for every model pair on the paired "
                      "differences a - b (zero_method=\"wilcox\": zero differences are dropped; exact when the "
                      "non-zero differences have no ties and n <= 50, otherwise the normal approximation). "
                      f"p-values are Holm-corrected over the pairs within each scale; alpha = {analysis.alpha:g}. "
                      "Effect size: matched-pairs rank-biserial correlation (+1: a scored higher, i.e. nearer "
                      "the right adjective, in every block that differs).")
    lines = [
        "# Impression ratings: statistics",
        "",
        data_line,
        "Scores run 1..7: 1 = the left adjective of the pair, 7 = the right one, 4 = neutral.",
        "",
        "## Method",
        "",
        friedman_method,
        posthoc_method,
        "",
        "## Friedman test per scale",
        "",
    ]
    for row in analysis.friedman.itertuples(index=False):
        head = f"- **{row.adjective_1} / {row.adjective_7}** (`{row.scale}`): "
        if np.isfinite(row.chi2):
            text = (f"chi2({row.df}) = {row.chi2:.2f}, p {_fmt_p(row.p)}, W = {row.kendall_w:.2f} "
                    f"({row.n_blocks} blocks, {row.dropped_blocks} dropped)")
        else:
            text = f"not tested ({row.n_blocks} blocks, {row.dropped_blocks} dropped)"
        if row.note:
            text += f"; {row.note}"
        lines.append(head + text)
    lines += ["", "## Significant pairs (Holm-corrected)", ""]
    sig = analysis.pairwise[analysis.pairwise["significant"]]
    if sig.empty:
        lines.append(f"No pair of models differs significantly on any scale (p_holm < {analysis.alpha:g}).")
    else:
        lines += ["| scale | a | b | n | median a - b | rank-biserial | p_holm |",
                  "|---|---|---|---|---|---|---|"]
        for row in sig.itertuples(index=False):
            left, right = _PAIR_OF[row.scale]
            a, b = markdown_text(row.model_a), markdown_text(row.model_b)  # model names come from key.csv
            lines.append(f"| {left} / {right} | {a} | {b} | {row.n} | "
                         f"{row.median_diff:+g} | {row.rank_biserial:+.2f} | {row.p_holm:.3g} |")
    small = (f"- Small sample: {raters} rater(s). Each rater contributes one block per motion, so blocks "
             "are not independent and the p-values overstate the evidence; treat them as descriptive "
             "and confirm with more raters.")
    ties = ("- Ordinal ratings with many ties: the Wilcoxon tests then use the normal approximation, "
            "which is rough for few blocks.")
    files = ("Files: `ratings_summary.csv` (n, median, mean, q1, q3 per scale and model, in score points), "
             "`friedman.csv`, `pairwise.csv`, `ratings_boxplots.png`.")
    lines += [
        "",
        "## Caveats",
        "",
        small,
        "- The seven scales are tested separately; no correction is made across scales.",
        ties,
        "",
        files,
        "",
    ]
    return "\n".join(lines)


def write_analysis(
    out_dir: Path,
    analysis: RatingsAnalysis,
    ratings: pd.DataFrame,
    force: bool = False,
) -> list[Path]:
    """Write :data:`ANALYSIS_FILES` into ``out_dir`` (created if needed) as
    one set (see :mod:`spinedesign.files.transaction`); returns their paths.

    Refuses (:class:`OutputError`) to overwrite any of them unless ``force``.
    """
    with OutputSet(out_dir, ANALYSIS_FILES, force) as outputs:
        paths = [outputs.scratch / name for name in ANALYSIS_FILES]
        paths[0].write_text(_frame_csv(analysis.summary), encoding="utf-8")
        paths[1].write_text(_frame_csv(analysis.friedman), encoding="utf-8")
        paths[2].write_text(_frame_csv(analysis.pairwise), encoding="utf-8")
        plot_boxes(ratings, paths[3], models_order=list(analysis.models), scales=list(analysis.scales))
        paths[4].write_text(_report(analysis, ratings), encoding="utf-8")
        return outputs.commit()
