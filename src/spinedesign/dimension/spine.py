"""From a fitted structure to the dimensions of a robot spine.

The prototype of the paper (Sec. IV) is modular: a joint assembly at every
joint and rigid links between them whose length is the distance between
successive joints. A :class:`SpineDesign` holds the joint centres and ranges, the
link table and the fit's errors; :func:`check_design` verifies it against the
constraints before anything is written.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from spinedesign.errors import SolverError


class Fit(Protocol):
    """What the constraint check reads of a fit."""

    @property
    def converged(self) -> bool: ...

    @property
    def n_unconverged(self) -> int: ...


class ChosenScore(Protocol):
    """The mode's score of the chosen structure: its label and its fit."""

    label: str

    @property
    def fit(self) -> Fit: ...


@dataclass(frozen=True)
class Joint:
    """One movable joint. Lengths in metres, angles in radians (forward +)."""

    name: str  # the top marker of the link below it
    site: int
    centre_m: np.ndarray  # (2,) reference posture, base frame; (3,) forward, up, lateral in a 3D spine
    range_needed_rad: tuple[float, float]
    range_allowed_rad: tuple[float, float]
    #: 3D spines: the joint's axes and, per axis, its needed and allowed
    #: ranges (``range_*_rad`` then repeat the first axis'); empty in a planar spine.
    axes: tuple[str, ...] = ()
    axis_needed_rad: tuple[tuple[float, float], ...] = ()
    axis_allowed_rad: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class Link:
    """One rigid link: the base, the links between joints, and the top link."""

    index: int
    name: str
    start: str  # marker or joint name where it starts
    end: str
    length_m: float
    markers: tuple[str, ...]


@dataclass(frozen=True)
class SpineDesign:
    """A robot spine design with the error of its fit."""

    label: str
    joints: tuple[Joint, ...]
    links: tuple[Link, ...]
    rms_m: float
    mse_m2: float
    max_m: float
    min_link_m: float
    score: ChosenScore  # the mode's own score (a paper or a design score), for the mode to read
    checks: tuple[str, ...] = ()  # mode-specific constraint violations found when it was made


def link_kind(index: int, n_joints: int) -> str:
    """What link ``index`` (0 at the base) of a chain of ``n_joints`` joints is:
    "base", "link" (between two joints) or "top"."""
    return "base" if index == 0 else ("top" if index == n_joints else "link")


def links_of(names: tuple[str, ...], starts: tuple[int, ...], joint_labels: tuple[str, ...],
             centres: np.ndarray, base_point: np.ndarray, top_point: np.ndarray) -> tuple[Link, ...]:
    """The link table: the base link from the base marker (``base_point``)
    to the first joint, a link between each pair of joints, and the top link
    to the top marker (``top_point``); each carries the markers of its
    group (``starts``: the first marker of each link above a joint).
    ``joint_labels`` name the joints as the table's ends; points are metres."""
    n = len(starts)
    bounds = [0] + list(starts) + [len(names)]
    links = []
    for a in range(n + 1):
        start = names[0] if a == 0 else joint_labels[a - 1]
        end = joint_labels[a] if a < n else names[-1]
        p0 = base_point if a == 0 else centres[a - 1]
        p1 = centres[a] if a < n else top_point
        links.append(Link(a, link_kind(a, n), start, end, float(np.linalg.norm(p1 - p0)), tuple(names[bounds[a]:bounds[a + 1]])))
    return tuple(links)


def violations(design: SpineDesign, tol_rad: float = 1e-9, tol_m: float = 1e-9) -> list[str]:
    """Every way the design breaks its constraints (empty when it is valid)."""
    out = []
    for j in design.joints:
        per_axis = zip(j.axes, j.axis_needed_rad, j.axis_allowed_rad) if j.axes else \
            [("", j.range_needed_rad, j.range_allowed_rad)]
        for axis, (need_lo, need_hi), (lo, hi) in per_axis:
            if need_lo < lo - tol_rad or need_hi > hi + tol_rad:
                out.append(f"joint {j.name}{' ' + axis if axis else ''}: fitted angles {np.rad2deg(need_lo):.3f}.."
                           f"{np.rad2deg(need_hi):.3f} deg leave the allowed {np.rad2deg(lo):g}..{np.rad2deg(hi):g} deg")
    for link in design.links:
        if link.name == "link" and link.length_m < design.min_link_m - tol_m:
            out.append(f"link {link.start}-{link.end}: {link.length_m * 1000:.1f} mm is shorter than the "
                       f"minimum {design.min_link_m * 1000:g} mm")
    out.extend(design.checks)
    if not design.score.fit.converged:
        out.append(f"structure {design.label}: {design.score.fit.n_unconverged} frame(s) did not converge")
    if not np.isfinite(design.rms_m):
        out.append(f"structure {design.label}: error is not finite")
    return out


def check_design(design: SpineDesign) -> None:
    """Raise SolverError if the design breaks a constraint: that is a bug, and
    nothing may be written."""
    bad = violations(design)
    if bad:
        raise SolverError("design violates its constraints: " + "; ".join(bad))
