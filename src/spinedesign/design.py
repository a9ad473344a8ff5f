"""From a fitted structure to the dimensions of a robot spine.

The prototype of the paper (Sec. IV) is modular: a joint assembly at every
joint and rigid links between them whose length is the distance between
successive joints. A :class:`Design` holds the joint centres and ranges, the
link table and the fit's errors; :func:`check_design` verifies it against the
constraints before anything is written.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import SolverError
from .chain import Chain
from .search import StructureScore


@dataclass(frozen=True)
class Joint:
    """One movable joint. Lengths in metres, angles in radians (forward +)."""

    name: str  # the top marker of the link below it
    site: int
    centre_m: np.ndarray  # (2,) reference posture, base frame
    range_needed_rad: tuple[float, float]
    range_allowed_rad: tuple[float, float]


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
class Design:
    """A robot spine design with the error of its fit."""

    label: str
    joints: tuple[Joint, ...]
    links: tuple[Link, ...]
    rms_m: float
    mse_m2: float
    max_m: float
    min_link_m: float
    score: StructureScore


def make_design(score: StructureScore, names: tuple[str, ...], reference: np.ndarray,
                allowed_rad: tuple[float, float], min_link_m: float) -> Design:
    """Dimension the chosen structure on the robot's reference posture
    ``reference`` (M, 2, base frame; the mean of the subjects'). Joint centres
    are reported relative to the base marker; the range each joint needs
    covers every subject's fit."""
    chain = Chain.paper(score.structure, reference)
    origin = reference[0]
    sites = chain.structure.sites
    q = np.concatenate([part.q for part in score.fit.parts])
    joints = tuple(
        Joint(names[k], k, chain.centres[a] - origin,
              (float(np.nanmin(q[:, a])), float(np.nanmax(q[:, a]))), allowed_rad)
        for a, k in enumerate(sites))
    bounds = [0] + list(chain.structure.starts) + [len(names)]
    links = []
    for a in range(len(sites) + 1):
        start = names[0] if a == 0 else names[sites[a - 1]]
        end = names[sites[a]] if a < len(sites) else names[-1]
        p0 = reference[0] if a == 0 else chain.centres[a - 1]
        p1 = chain.centres[a] if a < len(sites) else reference[-1]
        carried = tuple(names[bounds[a]:bounds[a + 1]])
        kind = "base" if a == 0 else ("top" if a == len(sites) else "link")
        links.append(Link(a, kind, start, end, float(np.linalg.norm(p1 - p0)), carried))
    fit = score.fit
    return Design(score.label, joints, tuple(links), fit.rms_m, fit.mse_m2, fit.max_m, min_link_m, score)


def violations(design: Design, tol_rad: float = 1e-9, tol_m: float = 1e-9) -> list[str]:
    """Every way the design breaks its constraints (empty when it is valid)."""
    out = []
    for j in design.joints:
        lo, hi = j.range_allowed_rad
        need_lo, need_hi = j.range_needed_rad
        if need_lo < lo - tol_rad or need_hi > hi + tol_rad:
            out.append(f"joint {j.name}: fitted angles {np.rad2deg(need_lo):.3f}..{np.rad2deg(need_hi):.3f} deg "
                       f"leave the allowed {np.rad2deg(lo):g}..{np.rad2deg(hi):g} deg")
    for link in design.links:
        if link.name == "link" and link.length_m < design.min_link_m - tol_m:
            out.append(f"link {link.start}-{link.end}: {link.length_m * 1000:.1f} mm is shorter than the "
                       f"minimum {design.min_link_m * 1000:g} mm")
    if not design.score.fit.converged:
        out.append(f"structure {design.label}: {design.score.fit.n_unconverged} frame(s) did not converge")
    if not np.isfinite(design.rms_m):
        out.append(f"structure {design.label}: error is not finite")
    return out


def check_design(design: Design) -> None:
    """Raise SolverError if the design breaks a constraint: that is a bug, and
    nothing may be written."""
    bad = violations(design)
    if bad:
        raise SolverError("design violates its constraints: " + "; ".join(bad))
