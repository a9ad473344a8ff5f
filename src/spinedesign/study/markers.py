"""Spine points: which recorded markers make the back, bottom to top.

A spine point is one marker label, or the mean of several
(``mean(LPSI,RPSI)``), optionally named (``SACR=mean(LPSI,RPSI)``). A spec is
a comma-separated list of points from the bottom (hip/sacrum) to the top (C7
or head): ``"SACR=mean(LPSI,RPSI),T10,C7"``.

Labels are taken as written, with only leading and trailing whitespace
removed: ``"r should,T10"`` is the two points ``r should`` and ``T10``. A label
(or a name) may be double-quoted so that it can hold commas, ``=``,
parentheses or outer spaces: ``"a,b"``, ``SACR=mean("l asis","r asis")``,
``"Skel 1:(L4)"``. A quoted label cannot itself contain a double quote.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spinedesign.errors import MarkerError
from spinedesign.files.names import unshowable
from spinedesign.files.reading import EXCERPT_CHARS, excerpt
from spinedesign.recordings.trial import Trial

_PUNCT = "=(),"


@dataclass(frozen=True)
class SpinePoint:
    """One point of the spine: the mean of ``labels`` (usually one)."""

    name: str
    labels: tuple[str, ...]


class _Malformed(Exception):
    """A point string that does not follow the grammar (turned into a MarkerError)."""


def parse_markers(spec: str | list[str] | tuple[str, ...],
                  option: str = "problem.markers", min_points: int = 2) -> tuple[SpinePoint, ...]:
    """Parse a marker spec (string or list of point strings), bottom to top.

    Raises MarkerError naming ``option`` on a malformed or duplicate entry.
    """
    try:
        items = _split(spec) if isinstance(spec, str) else [str(s).strip() for s in spec]
    except _Malformed:
        raise MarkerError(f"{option}: cannot read {spec!r}; a double quote is not closed",
                          settings=(option,)) from None
    points = []
    for item in items:
        try:
            name, labels, is_mean = _parse_point(item)
        except _Malformed:
            raise MarkerError(f"{option}: cannot read {item!r}; expected LABEL, mean(A,B) or NAME=mean(A,B)",
                              settings=(option,)) from None
        if is_mean:
            if not labels:
                raise MarkerError(f"{option}: {item!r} averages no markers", settings=(option,))
            if len(set(labels)) != len(labels):
                raise MarkerError(f"{option}: {item!r} lists a marker twice", settings=(option,))
        name = name or (labels[0] if len(labels) == 1 else f"mean({','.join(labels)})")
        _check_showable(name, labels, option)
        points.append(SpinePoint(name, labels))
    if len(points) < min_points:
        raise MarkerError(f"{option}: need at least {min_points} spine markers, bottom to top (got {len(points)})",
                          settings=(option,))
    seen: set[str] = set()
    for p in points:
        if p.name in seen:
            raise MarkerError(f"{option}: marker {p.name!r} appears twice", settings=(option,))
        seen.add(p.name)
    used = [lab for p in points for lab in p.labels]
    dup = next((lab for lab in used if used.count(lab) > 1), None)
    if dup is not None:
        raise MarkerError(f"{option}: recorded marker {dup!r} is used by two spine points", settings=(option,))
    return tuple(points)


def _check_showable(name: str, labels: tuple[str, ...], option: str) -> None:
    """Refuse a point whose name or a recorded label it selects cannot be
    printed or written (a control character, a bidi override: see
    :func:`.names.unshowable`), before any file is read or searched. A
    recording's other labels may hold anything: they are never used."""
    for text, what in ((name, "marker"), *((lab, "recorded marker") for lab in labels)):
        fault = unshowable(text, what)
        if fault is not None:
            raise MarkerError(f"{option}: {fault}", settings=(option,))


def _split(spec: str) -> list[str]:
    """Split on commas outside parentheses and double quotes; strip each item."""
    out, depth, quoted, cur = [], 0, False, []
    for ch in spec:
        if ch == '"':
            quoted = not quoted
        elif not quoted and ch == "(":
            depth += 1
        elif not quoted and ch == ")":
            depth -= 1
        if ch == "," and depth == 0 and not quoted:
            out.append("".join(cur).strip())
            cur = []
        else:
            cur.append(ch)
    if quoted:
        raise _Malformed
    last = "".join(cur).strip()
    if last:
        out.append(last)
    return out


def _tokens(item: str) -> list[tuple[str, str]]:
    """Tokens of one point: ("word", text) with outer whitespace stripped,
    ("quoted", text) exactly as written, or (punct, punct) for = ( ) ,"""
    toks: list[tuple[str, str]] = []
    i, n = 0, len(item)
    while i < n:
        ch = item[i]
        if ch.isspace():
            i += 1
        elif ch == '"':
            end = item.find('"', i + 1)
            if end < 0:
                raise _Malformed
            toks.append(("quoted", item[i + 1:end]))
            i = end + 1
        elif ch in _PUNCT:
            toks.append((ch, ch))
            i += 1
        else:
            j = i
            while j < n and item[j] not in _PUNCT and item[j] != '"':
                j += 1
            toks.append(("word", item[i:j].strip()))
            i = j
    return toks


def _parse_point(item: str) -> tuple[str | None, tuple[str, ...], bool]:
    """(name or None, labels, is_mean) of one point string; raises _Malformed."""
    toks = _tokens(item)

    def is_label(k: int) -> bool:
        return k < len(toks) and toks[k][0] in ("word", "quoted") and toks[k][1] != ""

    name = None
    if len(toks) >= 2 and toks[1][0] == "=":
        if not is_label(0):
            raise _Malformed
        name = toks[0][1]
        toks = toks[2:]
    if len(toks) == 1 and is_label(0):
        return name, (toks[0][1],), False
    if len(toks) < 3 or toks[0] != ("word", "mean") or toks[1][0] != "(" or toks[-1][0] != ")":
        raise _Malformed
    labels: list[str] = []
    expect_label = True  # empty entries ("mean(A,,B)") are skipped
    for kind, text in toks[2:-1]:
        if kind == ",":
            expect_label = True
        elif kind in ("word", "quoted") and expect_label:
            if text:
                labels.append(text)
            expect_label = False
        else:
            raise _Malformed
    return name, tuple(labels), True


def spine_positions(trial: Trial, points: tuple[SpinePoint, ...]) -> np.ndarray:
    """Lab positions of the spine points, shape (n_frames, M, 3), metres.

    A mean is missing (NaN) in a frame where any of its markers is missing.
    Raises MarkerError for an unknown label, a label that appears more than
    once in the file (ambiguous) or a point never observed.
    """
    where = trial.source or trial.name
    out = np.empty((trial.n_frames, len(points), 3))
    for k, p in enumerate(points):
        cols = []
        for lab in p.labels:
            if lab not in trial.labels:
                raise MarkerError(f"{where}: no marker {lab!r} (has: {_list(trial.labels)})")
            cols.append(trial.marker(lab))  # MarkerError if the label is duplicated
        out[:, k] = np.mean(cols, axis=0)
        if np.isnan(out[:, k]).any(axis=-1).all():
            raise MarkerError(f"{where}: marker {p.name!r} is missing in every frame")
    return out


def _list(labels: tuple[str, ...], most: int = 12) -> str:
    """At most ``most`` of a file's labels; a long or unprintable one as a short quoted excerpt."""
    shown = ", ".join(lab if len(lab) <= EXCERPT_CHARS and lab.isprintable() else excerpt(lab)
                      for lab in labels[:most])
    return shown + (f", ... ({len(labels)} in all)" if len(labels) > most else "")


def spine_length(positions: np.ndarray) -> float:
    """Typical length of the spine along its points: the median over frames of
    the summed distances between consecutive points, metres. ``positions`` is
    (n_frames, M, D), NaN where missing; frames without any complete pair do
    not count. NaN if no frame has one."""
    seg = np.linalg.norm(np.diff(positions, axis=1), axis=-1)  # (T, M-1)
    measured = ~np.isnan(seg).all(axis=1)
    return float(np.nanmedian(np.nansum(seg, axis=1)[measured])) if measured.any() else float("nan")
