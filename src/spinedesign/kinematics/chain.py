"""The planar serial chain: structure, geometry and kinematics.

Sagittal coordinates: x forward, y up, metres; angles in radians, forward
(flexion) positive.

Markers are numbered 0..M-1 from the bottom up. A chain with n movable joints
has links 1..n; link ``a`` carries markers ``starts[a-1] .. starts[a]-1`` and
the last link carries everything up to M-1. Markers below ``starts[0]`` sit on
the base, which is fixed to the world.

With the reference posture ``shape`` (M x 2) and joint centres ``c_a``, a
marker i on link a sits at ``p_i = c'_a + Rot(phi_a) (r_i - c_a)`` where
``phi_a = q_1 + ... + q_a`` and the centres move as ``c'_1 = c_1``,
``c'_{a+1} = c'_a + Rot(phi_a) (c_{a+1} - c_a)``. ``Rot(phi)`` turns clockwise
in (x forward, y up), so a positive angle bends the chain forward (flexion),
as the paper measures it. Joint angles are relative to the lower link with
zero at the reference posture.

The kinematics are written once, in :func:`_forward_columns`, generically over
numpy arrays and CasADi symbols. The batched numpy evaluator, the analytic
Jacobian and the CasADi function all derive from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from itertools import combinations
from types import SimpleNamespace
from typing import Any, Iterator

import numpy as np


@dataclass(frozen=True)
class Structure:
    """Which markers ride on which link.

    Attributes
    ----------
    n_markers : int
        Number of spine markers M.
    starts : tuple[int, ...]
        First marker index of each movable link, strictly increasing, each in
        1..M-1. Its length is the number of joints.
    """

    n_markers: int
    starts: tuple[int, ...]

    def __post_init__(self) -> None:
        s = self.starts
        if not s:
            raise ValueError("a structure needs at least one joint")
        if any(b <= a for a, b in zip(s, s[1:])) or s[0] < 1 or s[-1] > self.n_markers - 1:
            raise ValueError(f"invalid link starts {s} for {self.n_markers} markers")

    @classmethod
    def at_sites(cls, sites: tuple[int, ...] | list[int], n_markers: int) -> "Structure":
        """Paper structure: joints sit at marker sites ``sites`` (0..M-2)."""
        return cls(n_markers, tuple(int(k) + 1 for k in sites))

    @property
    def n_joints(self) -> int:
        return len(self.starts)

    @property
    def sites(self) -> tuple[int, ...]:
        """Marker index at (or just below) each joint: ``starts - 1``."""
        return tuple(g - 1 for g in self.starts)

    @cached_property
    def link_of_marker(self) -> np.ndarray:
        """Link index (0 = base, 1..n) of each marker, shape (M,)."""
        return np.searchsorted(np.asarray(self.starts), np.arange(self.n_markers), side="right")

    def label(self, names: tuple[str, ...] | list[str]) -> str:
        """The structure as the joint-site marker names joined by '+'."""
        return "+".join(names[k] for k in self.sites)


def all_structures(n_markers: int, n_joints: int) -> Iterator[Structure]:
    """Every paper structure with ``n_joints`` joints among the M-1 sites, in
    lexicographic order of sites."""
    for sites in combinations(range(n_markers - 1), n_joints):
        yield Structure.at_sites(sites, n_markers)


@dataclass(frozen=True)
class Chain:
    """A structure with its geometry in the reference posture.

    Attributes
    ----------
    structure : Structure
    centres : np.ndarray
        Joint centres in the reference posture, shape (n_joints, 2), metres.
    shape : np.ndarray
        Virtual marker positions in the reference posture, shape (M, 2), metres.
    """

    structure: Structure
    centres: np.ndarray
    shape: np.ndarray

    def __post_init__(self) -> None:
        n, m = self.structure.n_joints, self.structure.n_markers
        if np.shape(self.centres) != (n, 2) or np.shape(self.shape) != (m, 2):
            raise ValueError("centres must be (n_joints, 2) and shape (n_markers, 2)")

    @classmethod
    def paper(cls, structure: Structure, reference: np.ndarray) -> "Chain":
        """The paper's model: each joint sits on its site marker and each link is a
        rigid copy of the reference posture."""
        reference = np.asarray(reference, dtype=float)
        return cls(structure, reference[list(structure.sites)].copy(), reference.copy())

    @property
    def n_joints(self) -> int:
        return self.structure.n_joints

    @property
    def link_lengths(self) -> np.ndarray:
        """Centre-to-centre distances between consecutive joints, shape (n-1,), m."""
        return np.linalg.norm(np.diff(self.centres, axis=0), axis=1)


# --------------------------------------------------------------------------- #
# Kinematics, stated once.
# --------------------------------------------------------------------------- #
def _link_poses(q: list[Any], centres: Any, ops: Any) -> tuple[list[Any], list[Any]]:
    """Moved joint centres ``c'_a`` and link rotations ``(cos phi_a, -sin phi_a)``
    of a chain with len(q) joints; pairs of numbers, arrays or CasADi symbols."""
    c = centres
    zero = q[0] * 0.0
    phi = zero
    rotations: list[tuple[Any, Any]] = []
    moved: list[tuple[Any, Any]] = []
    for a in range(len(q)):
        if a == 0:
            moved.append((zero + c[0][0], zero + c[0][1]))
        else:
            dx, dy = c[a][0] - c[a - 1][0], c[a][1] - c[a - 1][1]
            (px, py), (cp, sp) = moved[a - 1], rotations[a - 1]
            moved.append((px + cp * dx - sp * dy, py + sp * dx + cp * dy))
        phi = phi + q[a]
        # Clockwise in (x forward, y up), so that a positive angle bends forward.
        rotations.append((ops.cos(phi), -ops.sin(phi)))
    return moved, rotations


def _on_link(point: Any, a: int, centres: Any, moved: list[Any], rotations: list[Any]) -> tuple[Any, Any]:
    """Where a point of the reference posture that rides on link ``a`` (1..n;
    0 is the base) is: ``c'_a + Rot(phi_a) (r - c_a)``."""
    if a == 0:
        return point[0], point[1]
    ca, sa = rotations[a - 1]
    ox, oy = moved[a - 1]
    dx, dy = point[0] - centres[a - 1][0], point[1] - centres[a - 1][1]
    return ox + ca * dx - sa * dy, oy + sa * dx + ca * dy


def _forward_columns(q: list[Any], structure: Structure, centres: Any, shape: Any,
                     ops: Any) -> tuple[list[Any], list[Any]]:
    """Forward kinematics over columns of angles.

    ``q[a]`` is joint a's angle: a numpy array over frames or a CasADi scalar.
    ``centres[a]`` and ``shape[i]`` are ``(x, y)`` pairs of numbers or CasADi
    symbols (the geometry may itself be a decision variable). ``ops`` supplies
    ``cos`` and ``sin``. Returns ``(markers, centres)``: per marker and per
    joint a pair ``(x, y)`` of expressions of the same kind.
    """
    moved, rotations = _link_poses(q, centres, ops)
    zero = q[0] * 0.0
    link = structure.link_of_marker
    markers = []
    for i in range(structure.n_markers):
        x, y = _on_link(shape[i], int(link[i]), centres, moved, rotations)
        markers.append((zero + x, zero + y))
    return markers, moved


def _chain_columns(q: np.ndarray, chain: Chain) -> tuple[list[Any], list[Any]]:
    return _forward_columns([q[:, a] for a in range(chain.n_joints)], chain.structure,
                            [tuple(p) for p in chain.centres], [tuple(p) for p in chain.shape], _NUMPY_OPS)


_NUMPY_OPS = SimpleNamespace(cos=np.cos, sin=np.sin)


def forward(chain: Chain, q: np.ndarray) -> np.ndarray:
    """Virtual marker positions.

    Parameters
    ----------
    chain : Chain
    q : np.ndarray
        Joint angles, shape (n_frames, n_joints), radians.

    Returns
    -------
    np.ndarray
        Shape (n_frames, M, 2), metres.
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    markers, _ = _chain_columns(q, chain)
    return _stack_points(markers, len(q))


def joint_positions(chain: Chain, q: np.ndarray) -> np.ndarray:
    """Moved joint centres, shape (n_frames, n_joints, 2), metres."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    _, moved = _chain_columns(q, chain)
    return _stack_points(moved, len(q))


def _stack_points(points: list[tuple[np.ndarray, np.ndarray]], n_frames: int) -> np.ndarray:
    out = np.empty((n_frames, len(points), 2))
    for i, (x, y) in enumerate(points):
        out[:, i, 0] = x
        out[:, i, 1] = y
    return out


def jacobian(chain: Chain, q: np.ndarray) -> np.ndarray:
    """Analytic Jacobian of the marker positions with respect to the angles.

    ``d p_i / d q_b = perp(p_i - c'_b)`` for every joint b at or below marker
    i's link, with the clockwise ``perp(x, y) = (y, -x)``; zero otherwise.

    Returns
    -------
    np.ndarray
        Shape (n_frames, M, 2, n_joints), metres per radian.
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    p = forward(chain, q)
    c = joint_positions(chain, q)
    rel = p[:, :, None, :] - c[:, None, :, :]  # (T, M, n, 2)
    on_or_above = chain.structure.link_of_marker[:, None] > np.arange(chain.n_joints)[None, :]
    jac = np.stack([rel[..., 1], -rel[..., 0]], axis=2)  # (T, M, 2, n)
    return jac * on_or_above[None, :, None, :]


def casadi_forward(chain: Chain):
    """CasADi function ``p = f(q)`` for one frame: q (n,) -> p (M, 2), built from
    the same kinematics as :func:`forward`."""
    import casadi as ca

    q = ca.SX.sym("q", chain.n_joints)
    markers, _ = _forward_columns([q[a] for a in range(chain.n_joints)], chain.structure,
                                  [tuple(p) for p in chain.centres], [tuple(p) for p in chain.shape], ca)
    p = ca.vertcat(*[ca.horzcat(x, y) for x, y in markers])
    return ca.Function("chain_forward", [q], [p], ["q"], ["p"])


def casadi_structure_forward(structure: Structure):
    """CasADi function ``p = f(q, c, r)`` for one frame with the geometry as an
    input: angles q (n,), joint centres c (n, 2) and link shape r (M, 2) ->
    virtual markers p (M, 2). The same kinematics as :func:`forward`."""
    import casadi as ca

    n, m = structure.n_joints, structure.n_markers
    q, c, r = ca.SX.sym("q", n), ca.SX.sym("c", n, 2), ca.SX.sym("r", m, 2)
    markers, _ = _forward_columns([q[a] for a in range(n)], structure, [(c[a, 0], c[a, 1]) for a in range(n)],
                                  [(r[i, 0], r[i, 1]) for i in range(m)], ca)
    p = ca.vertcat(*[ca.horzcat(x, y) for x, y in markers])
    return ca.Function("structure_forward", [q, c, r], [p], ["q", "c", "r"], ["p"])
