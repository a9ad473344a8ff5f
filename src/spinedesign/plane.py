"""The sagittal plane: estimated from the data, with lab "up" given or detected.

The plane contains lab up and the horizontal direction in which the spine
points spread most about the bottom marker: the back's curvature and its
flexion-extension both lie in the sagittal plane, while sway across it is
small. Forward is the side toward which the top of the spine makes its larger
excursion (people bow and lean forward further than they arch back), unless
given. Each marker's out-of-plane RMS measures how planar the motion is.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from .errors import ProblemError

log = logging.getLogger(__name__)

AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class PlaneOptions:
    """How to find the sagittal plane.

    Attributes
    ----------
    up : str
        Lab up axis ("+z", "-y", ...) or "auto": the file's stated axis, else
        the lab axis closest to the bottom-to-top direction of the spine.
    forward : str
        "auto", or a lab axis ("+x", "-y", ...) that forward should point
        toward (it sets the sign; the plane is still estimated).
    planarity_warn_mm : float
        Warn when a marker's out-of-plane RMS exceeds this.
    """

    up: str = "auto"
    forward: str = "auto"
    planarity_warn_mm: float = 15.0


@dataclass(frozen=True)
class SagittalFrame:
    """A lab-to-sagittal projection.

    Attributes
    ----------
    origin : np.ndarray
        Lab point that maps to (0, 0), metres, shape (3,).
    forward, up, normal : np.ndarray
        Unit lab vectors, shape (3,); ``normal = forward x up`` points to the
        subject's left.
    up_source, forward_source : str
        How each was decided ("given", "file", "detected").
    forward_confidence : float
        Ratio of the forward to the backward excursion of the top marker
        (> 1; near 1 means the sign is uncertain). NaN when given.
    """

    origin: np.ndarray
    forward: np.ndarray
    up: np.ndarray
    normal: np.ndarray
    up_source: str
    forward_source: str
    forward_confidence: float

    def project(self, points: np.ndarray) -> np.ndarray:
        """Sagittal coordinates (x forward, y up) of lab points (..., 3) -> (..., 2), m."""
        rel = points - self.origin
        return np.stack([rel @ self.forward, rel @ self.up], axis=-1)

    def out_of_plane(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of lab points from the plane, (..., 3) -> (...), m."""
        return (points - self.origin) @ self.normal

    def to_dict(self) -> dict:
        return {
            "origin_mm": (self.origin * 1000).round(3).tolist(),
            "forward": self.forward.round(6).tolist(),
            "up": self.up.round(6).tolist(),
            "normal": self.normal.round(6).tolist(),
            "up_source": self.up_source,
            "forward_source": self.forward_source,
            "forward_confidence": None if np.isnan(self.forward_confidence) else round(float(self.forward_confidence), 3),
        }


def parse_axis(text: str, option: str) -> np.ndarray:
    """A signed lab axis such as "+z" or "-y" as a unit vector."""
    t = text.strip().lower()
    sign = -1.0 if t.startswith("-") else 1.0
    t = t.lstrip("+-")
    if t not in AXES:
        raise ProblemError(f"{option}={text!r}: expected auto or a lab axis such as +x, -y, +z")
    v = np.zeros(3)
    v[AXES[t]] = sign
    return v


def estimate_frame(spines: list[np.ndarray], file_up: list[str | None], options: PlaneOptions) -> SagittalFrame:
    """Estimate the sagittal frame from every trial's spine points.

    Parameters
    ----------
    spines : list[np.ndarray]
        Per trial, lab positions (n_frames, M, 3), metres, bottom to top; NaN
        where missing.
    file_up : list[str | None]
        The up axis each file states, if any.
    options : PlaneOptions
    """
    allp = np.concatenate(spines, axis=0)  # (T, M, 3)
    up, up_source = _up_axis(spines, file_up, options.up)
    rel = allp - allp[:, :1]  # about the bottom marker, per frame
    flat = rel.reshape(-1, 3)
    flat = flat[~np.isnan(flat).any(axis=1)]
    horiz = flat - np.outer(flat @ up, up)
    scatter = horiz.T @ horiz / max(len(horiz), 1)
    vals, vecs = np.linalg.eigh(scatter)
    fwd = vecs[:, -1]
    fwd = fwd - (fwd @ up) * up
    fwd /= np.linalg.norm(fwd)
    fwd, source, confidence = _forward_sign(fwd, rel, options.forward)
    normal = np.cross(fwd, up)
    origin = np.nanmean(allp[:, 0], axis=0)
    origin = origin - ((origin - np.nanmean(allp.reshape(-1, 3), axis=0)) @ normal) * normal
    return SagittalFrame(origin, fwd, up, normal, up_source, source, confidence)


def _up_axis(spines: list[np.ndarray], file_up: list[str | None], option: str) -> tuple[np.ndarray, str]:
    if option != "auto":
        return parse_axis(option, "up"), "given"
    stated = {u for u in file_up if u}
    if len(stated) == 1:
        return parse_axis(stated.pop(), "up"), "file"
    # Trials start upright (seated or standing at rest) far more reliably than
    # they stay upright: a stoop lift leaves the trunk near horizontal. So the
    # spine's direction over the first tenth of each trial decides.
    starts = []
    for sp in spines:
        v = sp[:, -1] - sp[:, 0]
        v = v[~np.isnan(v).any(axis=1)]
        starts.append(v[: max(1, len(v) // 10)])
    upright = np.concatenate(starts)
    spine_dir = np.median(upright, axis=0)
    k = int(np.argmax(np.abs(spine_dir)))
    up = np.zeros(3)
    up[k] = np.sign(spine_dir[k])
    return up, "detected"


def _forward_sign(fwd: np.ndarray, rel: np.ndarray, option: str) -> tuple[np.ndarray, str, float]:
    if option != "auto":
        want = parse_axis(option, "forward")
        if abs(want @ fwd) < 0.3:
            raise ProblemError(
                f"forward={option}: that axis is nearly perpendicular to the sagittal plane found in the data "
                f"(forward is about {_nearest_axis(fwd)})")
        return fwd * np.sign(want @ fwd), "given", float("nan")
    top = rel[:, -1] @ fwd
    top = top[~np.isnan(top)]
    mid = np.median(top)
    ahead, behind = top.max() - mid, mid - top.min()
    sign = 1.0 if ahead >= behind else -1.0
    confidence = max(ahead, behind) / max(min(ahead, behind), 1e-9)
    if confidence < 1.25:
        log.warning("forward direction is uncertain (top-marker excursions %.0f mm vs %.0f mm); "
                    "set it with --forward", ahead * 1000, behind * 1000)
    return fwd * sign, "detected", float(confidence)


def _nearest_axis(v: np.ndarray) -> str:
    k = int(np.argmax(np.abs(v)))
    return ("+" if v[k] > 0 else "-") + "xyz"[k]


@dataclass(frozen=True)
class Planarity:
    """How planar the motion is, per spine point."""

    names: tuple[str, ...]
    out_of_plane_rms_m: np.ndarray  # (M,)
    in_plane_range_m: np.ndarray  # (M,) largest sagittal excursion about the mean
    threshold_m: float

    @property
    def planar(self) -> bool:
        return bool((self.out_of_plane_rms_m <= self.threshold_m).all())

    def rows(self) -> list[dict]:
        return [{"marker": n, "out_of_plane_rms_mm": round(float(o) * 1000, 2),
                 "in_plane_range_mm": round(float(r) * 1000, 1)}
                for n, o, r in zip(self.names, self.out_of_plane_rms_m, self.in_plane_range_m)]


def planarity(frames: list[SagittalFrame], spines: list[np.ndarray], names: tuple[str, ...],
              threshold_mm: float) -> Planarity:
    """Out-of-plane RMS of each spine point over all frames, each trial in its
    own frame, about the point's mean offset per frame group (a marker placed
    off the midline is not itself out of plane)."""
    groups: dict[int, list[int]] = {}
    for i, f in enumerate(frames):
        groups.setdefault(id(f), []).append(i)
    sq, count, span = np.zeros(len(names)), np.zeros(len(names)), np.zeros(len(names))
    for idx in groups.values():
        frame = frames[idx[0]]
        allp = np.concatenate([spines[i] for i in idx], axis=0)
        off = frame.out_of_plane(allp)
        off = off - np.nanmean(off, axis=0)
        sq += np.nansum(off ** 2, axis=0)
        count += (~np.isnan(off)).sum(axis=0)
        xy = frame.project(allp)
        span = np.maximum(span, np.nanmax(np.linalg.norm(xy - np.nanmean(xy, axis=0), axis=-1), axis=0))
    return Planarity(names, np.sqrt(sq / np.maximum(count, 1)), span, threshold_mm / 1000.0)
