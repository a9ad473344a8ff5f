"""The 3D design problem, stated once: options, the centres' bands, and the
whole-trajectory CasADi statement (the reference the fast solver of
:mod:`.fit` is checked against, and IPOPT's input in the benchmark).

Decision variables: the band coordinates ``theta`` (per joint: along its
segment, m, and depth in front of the marker line, m) and every frame's
angles, one per axis of every joint. The links are rigid copies of the 3D
reference posture. Objective: the sum over observed samples of squared
point distances. Constraints: bands (bounds on theta), consecutive centres
at least ``min_link`` apart, each angle within its axis' range.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from spinedesign.kinematics.chain import Structure
from spinedesign.kinematics.spatial import SpatialStructure, casadi_forward
from spinedesign.modes.design.statement import Bands
from spinedesign.study.settings import Constraints


@dataclass(frozen=True)
class SpatialOptions:
    """How a 3D fit is run: the study's constraints (ranges per axis, minimum
    link, depth), the outer iterations and the relative stopping tolerance."""

    constraints: Constraints = field(default_factory=Constraints)
    max_iter: int = 60
    rel_tol: float = 1e-9

    @property
    def min_link_m(self) -> float:
        return self.constraints.min_link_m

    @property
    def max_depth_m(self) -> float:
        return self.constraints.max_depth_m


@dataclass(frozen=True)
class SpatialBands:
    """Each joint's band in 3D: the planar band (:class:`Bands`) of the rest
    posture's (forward, up) part, with the lateral coordinate on the line
    between the two rest markers (the midsagittal line of a symmetric body).
    A centre is linear in the band coordinates: ``c = offset + jacobian theta``."""

    planar: Bands
    offset: np.ndarray  # (n, 3)
    jacobian: np.ndarray  # (n, 3, 2n)

    @classmethod
    def of(cls, structure: Structure, rest: np.ndarray, max_depth_m: float) -> "SpatialBands":
        rest = np.asarray(rest, float)
        planar = Bands.of(structure, rest[: structure.n_markers, :2], max_depth_m)
        n = structure.n_joints
        lower = rest[[g - 1 for g in structure.starts]]
        upper = rest[list(structure.starts)]
        offset = np.c_[planar.origin, lower[:, 2]]
        jac = np.zeros((n, 3, 2 * n))
        for a in range(n):
            jac[a, :2, 2 * a] = planar.tangent[a]
            jac[a, 2, 2 * a] = (upper[a, 2] - lower[a, 2]) / planar.length[a]
            jac[a, :2, 2 * a + 1] = planar.normal[a]
        return cls(planar, offset, jac)

    @property
    def n_params(self) -> int:
        return self.jacobian.shape[2]

    @property
    def lower(self) -> np.ndarray:
        return np.zeros(self.n_params)

    @property
    def upper(self) -> np.ndarray:
        return np.ravel(np.c_[self.planar.length, np.full(len(self.planar.length), self.planar.max_depth_m)])

    def middle(self) -> np.ndarray:
        """The middle of each band, half the depth in."""
        return 0.5 * (self.lower + self.upper)

    def centres(self, theta: np.ndarray) -> np.ndarray:
        """Centres (n, 3), m, of band coordinates theta (2n,)."""
        return self.offset + self.jacobian @ np.asarray(theta, float)

    def coords(self, centres: np.ndarray) -> np.ndarray:
        """Band coordinates (2n,) of centres on the bands (their planar part)."""
        along, depth = self.planar.local(np.asarray(centres)[:, :2])
        return np.ravel(np.c_[along, depth])


def frame_residual(structure: SpatialStructure):
    """CasADi function of one frame: ``e = f(q, c, r, x, w)``, the weighted
    residual (P*3,) of angles q, centres c (n, 3), shape r (P, 3), data x
    (P, 3) and observed weights w (P,)."""
    import casadi as ca

    fk = casadi_forward(structure)
    k, n, m = structure.n_angles, structure.n_joints, structure.n_points
    q, c, r = ca.SX.sym("q", k), ca.SX.sym("c", n, 3), ca.SX.sym("r", m, 3)
    x, w = ca.SX.sym("x", m, 3), ca.SX.sym("w", m)
    p = fk(q, c, r)
    e = ca.vec(((p - x) * ca.repmat(w, 1, 3)).T)
    return ca.Function("spatial_residual", [q, c, r, x, w], [e])


def casadi_problem(structure: SpatialStructure, xyz: np.ndarray, rest: np.ndarray, options: SpatialOptions,
                   theta0: np.ndarray | None = None, q0: np.ndarray | None = None) -> dict:
    """The whole-trajectory NLP as CasADi's nlpsol takes it (``x``, ``f``,
    ``g``) with its bounds and start: decision vector ``[theta, vec(Q)]``
    with Q the (k, T) angles. The objective is the sum of squares (scaled by
    1e6, i.e. mm^2, for IPOPT's absolute tolerances)."""
    import casadi as ca

    t = len(xyz)
    bands = SpatialBands.of(structure.structure, rest, options.max_depth_m)
    k, n = structure.n_angles, structure.n_joints
    obs = ~np.isnan(xyz).any(axis=-1)
    res = frame_residual(structure).map(t, "serial")
    theta = ca.MX.sym("theta", bands.n_params)
    qs = ca.MX.sym("q", k, t)
    cent = ca.vertcat(*[ca.mtimes(ca.DM(bands.jacobian[a]), theta).T + ca.DM(bands.offset[a]).T for a in range(n)])
    data = np.nan_to_num(xyz)
    e = res(qs, ca.repmat(cent, 1, t), ca.repmat(ca.DM(rest), 1, t),
            ca.DM(data.transpose(1, 0, 2).reshape(structure.n_points, -1)),
            ca.DM(obs.T.astype(float)))
    f = 1e6 * ca.sumsqr(e)
    g = [ca.sumsqr(cent[a + 1, :] - cent[a, :]) for a in range(n - 1)]
    lo, hi = options.constraints.angle_bounds(structure.angle_axis)
    x = ca.vertcat(theta, ca.vec(qs))
    th0 = bands.middle() if theta0 is None else theta0
    qq0 = np.zeros((t, k)) if q0 is None else q0
    return {"nlp": {"x": x, "f": f, "g": ca.vertcat(*g) if g else ca.MX(0, 1)},
            "x0": np.r_[th0, qq0.ravel()], "lbx": np.r_[bands.lower, np.tile(lo, t)],
            "ubx": np.r_[bands.upper, np.tile(hi, t)], "lbg": np.full(n - 1, options.min_link_m ** 2),
            "ubg": np.full(n - 1, np.inf), "bands": bands}
