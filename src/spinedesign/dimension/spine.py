"""From a fitted structure to the dimensions of a robot spine.

The prototype of the paper (Sec. IV) is modular: a joint assembly at every
joint and rigid links between them whose length is the distance between
successive joints. A :class:`Design` holds the joint centres and ranges, the
link table and the fit's errors; :func:`check_design` verifies it against the
constraints before anything is written.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from spinedesign.errors import SolverError
from spinedesign.kinematics.chain import Chain
from spinedesign.modes.paper.search import StructureScore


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
    score: Any  # StructureScore (paper mode) or DesignScore (design mode)
    checks: tuple[str, ...] = ()  # mode-specific constraint violations found when it was made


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
    out.extend(design.checks)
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


def make_free_design(score, names: tuple[str, ...], rest: np.ndarray, options, rate_hz: float | None = None,
                     trial_of_frame: np.ndarray | None = None) -> Design:
    """Dimension a design-mode structure (a :class:`~spinedesign.modes.design.search.DesignScore`).

    Joint centres are the fitted ones in the rest posture, relative to the
    base marker; links run centre to centre (the base from the base marker,
    the top link to the top marker's fitted place). The band, min-link and
    speed constraints are checked here against the fitted values.
    """
    from spinedesign.modes.design.fit import design_violations_of_centres, joint_speeds

    fit = score.fit
    chain = fit.chain
    structure = chain.structure
    origin = rest[0]
    q = fit.q
    allowed = (options.joint_lo_rad, options.joint_hi_rad)
    joints = tuple(Joint(names[g - 1], g - 1, chain.centres[a] - origin,
                         (float(np.min(q[:, a])), float(np.max(q[:, a]))), allowed)
                   for a, g in enumerate(structure.starts))
    bounds = [0] + list(structure.starts) + [len(names)]
    links = []
    n = structure.n_joints
    for a in range(n + 1):
        start = names[0] if a == 0 else f"J{a}"
        end = f"J{a + 1}" if a < n else names[-1]
        p0 = rest[0] if a == 0 else chain.centres[a - 1]
        p1 = chain.centres[a] if a < n else chain.shape[-1]
        kind = "base" if a == 0 else ("top" if a == n else "link")
        links.append(Link(a, kind, start, end, float(np.linalg.norm(p1 - p0)), tuple(names[bounds[a]:bounds[a + 1]])))
    checks = list(design_violations_of_centres(structure, rest, options, chain.centres))
    if options.max_speed_rad_s is not None and rate_hz is not None and trial_of_frame is not None:
        speed = joint_speeds(q, trial_of_frame, rate_hz)
        if speed.size and speed.max() > options.max_speed_rad_s * (1 + 1e-6) + 1e-9:
            checks.append(f"joint speed {np.rad2deg(speed.max()):.2f} deg/s exceeds "
                          f"{np.rad2deg(options.max_speed_rad_s):g} deg/s")
    return Design(score.label, joints, tuple(links), fit.rms_m, fit.mse_m2, fit.max_m, options.min_link_m, score,
                  tuple(checks))
