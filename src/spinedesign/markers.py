"""Spine points: which recorded markers make the back, bottom to top.

A spine point is one marker label, or the mean of several
(``mean(LPSI,RPSI)``), optionally named (``SACR=mean(LPSI,RPSI)``). A spec is
a comma-separated list of points from the bottom (hip/sacrum) to the top (C7
or head): ``"SACR=mean(LPSI,RPSI),T10,C7"``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from .errors import MarkerError
from .trial import Trial

_POINT = re.compile(r"^(?:(?P<name>[^=(),]+)=)?(?:mean\((?P<labels>[^()]*)\)|(?P<label>[^=(),]+))$")


@dataclass(frozen=True)
class SpinePoint:
    """One point of the spine: the mean of ``labels`` (usually one)."""

    name: str
    labels: tuple[str, ...]


def parse_markers(spec: str | list[str] | tuple[str, ...], option: str = "--markers") -> tuple[SpinePoint, ...]:
    """Parse a marker spec (string or list of point strings), bottom to top.

    Raises MarkerError naming ``option`` on a malformed or duplicate entry.
    """
    items = _split(spec) if isinstance(spec, str) else [str(s).strip() for s in spec]
    points = []
    for item in items:
        match = _POINT.match(item.replace(" ", ""))
        if not match:
            raise MarkerError(f"{option}: cannot read {item!r}; expected LABEL, mean(A,B) or NAME=mean(A,B)")
        if match["label"] is not None:
            labels = (match["label"],)
        else:
            labels = tuple(x for x in match["labels"].split(",") if x)
            if not labels:
                raise MarkerError(f"{option}: {item!r} averages no markers")
            if len(set(labels)) != len(labels):
                raise MarkerError(f"{option}: {item!r} lists a marker twice")
        name = match["name"] or (labels[0] if len(labels) == 1 else f"mean({','.join(labels)})")
        points.append(SpinePoint(name, labels))
    if len(points) < 2:
        raise MarkerError(f"{option}: need at least 2 spine markers, bottom to top (got {len(points)})")
    seen: set[str] = set()
    for p in points:
        if p.name in seen:
            raise MarkerError(f"{option}: marker {p.name!r} appears twice")
        seen.add(p.name)
    used = [lab for p in points for lab in p.labels]
    dup = next((lab for lab in used if used.count(lab) > 1), None)
    if dup is not None:
        raise MarkerError(f"{option}: recorded marker {dup!r} is used by two spine points")
    return tuple(points)


def _split(spec: str) -> list[str]:
    """Split on commas outside parentheses."""
    out, depth, cur = [], 0, ""
    for ch in spec:
        if ch == "(":
            depth += 1
        elif ch == ")":
            depth -= 1
        if ch == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
        else:
            cur += ch
    if cur.strip():
        out.append(cur.strip())
    return out


def spine_positions(trial: Trial, points: tuple[SpinePoint, ...]) -> np.ndarray:
    """Lab positions of the spine points, shape (n_frames, M, 3), metres.

    A mean is missing (NaN) in a frame where any of its markers is missing.
    Raises MarkerError for an unknown label or a point never observed.
    """
    where = trial.source or trial.name
    out = np.empty((trial.n_frames, len(points), 3))
    for k, p in enumerate(points):
        cols = []
        for lab in p.labels:
            if lab not in trial.labels:
                raise MarkerError(f"{where}: no marker {lab!r} (has: {_list(trial.labels)})")
            cols.append(trial.marker(lab))
        out[:, k] = np.mean(cols, axis=0)
        if np.isnan(out[:, k]).any(axis=-1).all():
            raise MarkerError(f"{where}: marker {p.name!r} is missing in every frame")
    return out


def _list(labels: tuple[str, ...], most: int = 12) -> str:
    shown = ", ".join(labels[:most])
    return shown + (f", ... ({len(labels)} in all)" if len(labels) > most else "")


def spine_length(positions: np.ndarray) -> float:
    """Typical length of the spine along its points: the median over frames of
    the summed distances between consecutive points, metres. ``positions`` is
    (n_frames, M, D), NaN where missing; frames without any complete pair do
    not count. NaN if no frame has one."""
    seg = np.linalg.norm(np.diff(positions, axis=1), axis=-1)  # (T, M-1)
    measured = ~np.isnan(seg).all(axis=1)
    return float(np.nanmedian(np.nansum(seg, axis=1)[measured])) if measured.any() else float("nan")
