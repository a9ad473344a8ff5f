"""The 3D serial chain: which axes each joint has, geometry and kinematics.

Body coordinates ``(x, y, z)`` = (forward, up, lateral to the subject's
right), metres, right-handed; the planar chain of :mod:`.chain` is its
(x, y) part. Angles in radians, zero at the reference posture, relative to
the lower link. Each joint turns about a subset of three axes fixed in the
lower link's frame at the reference posture, applied in this order:

* ``flexion``: about the lateral axis, positive forward (the planar chain's
  joint: the upper link's up axis tilts toward +x);
* ``lateral``: about the forward axis, positive to the subject's right (up
  tilts toward +z);
* ``twist``: about the up axis (the link's long axis in the upright rest
  posture), positive turning to the subject's left (forward turns toward -z;
  the right-hand rule about up).

A joint's rotation is ``R = R_flexion R_lateral R_twist`` over the axes it
has (a missing axis is the identity), so a URDF/MJCF model makes one
revolute joint per axis, in this order, on zero-length links.

With link rotations ``Phi_a = R_1 ... R_a`` and joint centres ``c_a`` in the
reference posture, a point r riding on link a sits at
``p = c'_a + Phi_a (r - c_a)``, where ``c'_1 = c_1`` and
``c'_{a+1} = c'_a + Phi_a (c_{a+1} - c_a)``; points on the base (link 0)
stay where they are. Its derivative with respect to an angle of joint
b <= a is ``w x (p - c'_b)`` with w that angle's axis in the world.

The kinematics are written once, in :func:`_poses`, generically over numpy
arrays (columns over frames) and CasADi symbols; the numpy evaluators, the
Jacobian and the CasADi function derive from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from types import SimpleNamespace
from typing import Any

import numpy as np

from spinedesign.kinematics.chain import Structure

#: The axes a joint may have, in the order they are applied (and listed).
AXES: tuple[str, ...] = ("flexion", "lateral", "twist")

#: Each axis in the lower link's frame, with the sign that makes the angle positive as documented.
AXIS_VECTORS: dict[str, tuple[float, float, float]] = {
    "flexion": (0.0, 0.0, -1.0), "lateral": (1.0, 0.0, 0.0), "twist": (0.0, 1.0, 0.0)}


def normalise_axes(axes: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """An axis set in the canonical order (flexion, lateral, twist); ValueError on an unknown axis."""
    bad = [a for a in axes if a not in AXES]
    if bad:
        raise ValueError(f"unknown axis {bad[0]!r} (axes: {', '.join(AXES)})")
    return tuple(a for a in AXES if a in axes)


@dataclass(frozen=True)
class SpatialStructure:
    """Which points ride on which link, and which axes each joint has.

    Attributes
    ----------
    structure : Structure
        The planar structure of the spine markers (their link starts).
    axes : tuple[tuple[str, ...], ...]
        Per joint, its axes in canonical order (each non-empty).
    owners : tuple[int, ...]
        Per attached (off-midline) point, the spine marker whose link carries
        it; points 0..M-1 are the spine markers, M.. the attached ones.
    """

    structure: Structure
    axes: tuple[tuple[str, ...], ...]
    owners: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if len(self.axes) != self.structure.n_joints:
            raise ValueError(f"{len(self.axes)} axis sets for {self.structure.n_joints} joints")
        for a in self.axes:
            if not a or normalise_axes(a) != tuple(a):
                raise ValueError(f"axis set {a!r}: give a non-empty subset of {AXES} in that order")
        if any(not 0 <= k < self.structure.n_markers for k in self.owners):
            raise ValueError("an attached point's owner is not a spine marker")

    @property
    def n_joints(self) -> int:
        return self.structure.n_joints

    @property
    def n_markers(self) -> int:
        return self.structure.n_markers

    @property
    def starts(self) -> tuple[int, ...]:
        """The planar structure's link starts."""
        return self.structure.starts

    @property
    def n_points(self) -> int:
        """Spine markers and attached points."""
        return self.structure.n_markers + len(self.owners)

    @property
    def n_angles(self) -> int:
        """Angles per frame: one per axis of every joint."""
        return sum(len(a) for a in self.axes)

    @property
    def n_axes(self) -> int:
        """Actuated axes (the design rule counts these)."""
        return self.n_angles

    @cached_property
    def angle_joint(self) -> np.ndarray:
        """The joint (0-based) of each angle, shape (n_angles,)."""
        return np.array([a for a, ax in enumerate(self.axes) for _ in ax], dtype=int)

    @cached_property
    def angle_axis(self) -> tuple[str, ...]:
        """The axis name of each angle."""
        return tuple(name for ax in self.axes for name in ax)

    @cached_property
    def link_of_point(self) -> np.ndarray:
        """Link index (0 = base, 1..n) of every point, shape (n_points,)."""
        spine = self.structure.link_of_marker
        return np.concatenate([spine, spine[list(self.owners)]]).astype(int) if self.owners else spine

    def axes_label(self) -> str:
        """The axis sets as text, e.g. ``F+L | F`` (initials per joint)."""
        return " | ".join("+".join(a[0].upper() for a in ax) for ax in self.axes)

    def label(self, names: tuple[str, ...] | list[str]) -> str:
        """Sites and axes, e.g. ``SACR[F,L]+T6[F]``."""
        return "+".join(f"{names[k]}[{','.join(a[0].upper() for a in ax)}]"
                        for k, ax in zip(self.structure.sites, self.axes))


@dataclass(frozen=True)
class SpatialChain:
    """A spatial structure with its geometry in the reference posture.

    ``centres`` (n_joints, 3) and ``shape`` (n_points, 3), metres, body coordinates.
    """

    structure: SpatialStructure
    centres: np.ndarray
    shape: np.ndarray

    def __post_init__(self) -> None:
        s = self.structure
        if np.shape(self.centres) != (s.n_joints, 3) or np.shape(self.shape) != (s.n_points, 3):
            raise ValueError("centres must be (n_joints, 3) and shape (n_points, 3)")

    @property
    def n_joints(self) -> int:
        return self.structure.n_joints

    @property
    def link_lengths(self) -> np.ndarray:
        """Centre-to-centre distances between consecutive joints, (n-1,), m."""
        return np.linalg.norm(np.diff(self.centres, axis=0), axis=1)


# --------------------------------------------------------------------------- #
# Kinematics, stated once.
# --------------------------------------------------------------------------- #
def _axis_rotation(axis: str, angle: Any, ops: Any) -> list[list[Any]]:
    """The 3x3 rotation (nested lists) of ``angle`` about ``axis`` as documented."""
    c, s = ops.cos(angle), ops.sin(angle)
    zero, one = angle * 0.0, angle * 0.0 + 1.0
    if axis == "flexion":
        return [[c, s, zero], [-s, c, zero], [zero, zero, one]]
    if axis == "lateral":
        return [[one, zero, zero], [zero, c, -s], [zero, s, c]]
    return [[c, zero, s], [zero, one, zero], [-s, zero, c]]


def _matmul(a: list[list[Any]], b: list[list[Any]]) -> list[list[Any]]:
    return [[a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j] for j in range(3)] for i in range(3)]


def _apply(m: list[list[Any]], v: tuple[Any, Any, Any]) -> tuple[Any, Any, Any]:
    return tuple(m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2] for i in range(3))  # type: ignore[return-value]


def _poses(q: list[Any], structure: SpatialStructure, centres: Any, ops: Any
           ) -> tuple[list[tuple[Any, Any, Any]], list[list[list[Any]]], list[tuple[Any, Any, Any]]]:
    """Moved joint centres ``c'_a``, link rotations ``Phi_a`` and every
    angle's axis in the world, for angles ``q`` (one entry per angle:
    numpy columns over frames or CasADi scalars)."""
    zero = q[0] * 0.0
    one = zero + 1.0
    phi = [[one, zero, zero], [zero, one, zero], [zero, zero, one]]
    moved: list[tuple[Any, Any, Any]] = []
    rotations: list[list[list[Any]]] = []
    world_axes: list[tuple[Any, Any, Any]] = []
    k = 0
    for a, axes in enumerate(structure.axes):
        if a == 0:
            moved.append(tuple(zero + centres[0][i] for i in range(3)))  # type: ignore[arg-type]
        else:
            d = tuple(centres[a][i] - centres[a - 1][i] for i in range(3))
            step = _apply(rotations[a - 1], d)
            moved.append(tuple(moved[a - 1][i] + step[i] for i in range(3)))  # type: ignore[arg-type]
        for name in axes:
            world_axes.append(_apply(phi, AXIS_VECTORS[name]))
            phi = _matmul(phi, _axis_rotation(name, q[k], ops))
            k += 1
        rotations.append(phi)
    return moved, rotations, world_axes


def _points(q: list[Any], structure: SpatialStructure, centres: Any, shape: Any, ops: Any):
    """Every point's position (triples of expressions), the moved centres and the world axes."""
    moved, rotations, world_axes = _poses(q, structure, centres, ops)
    zero = q[0] * 0.0
    out = []
    for i, a in enumerate(structure.link_of_point):
        r = shape[i]
        if a == 0:
            out.append(tuple(zero + r[j] for j in range(3)))
            continue
        d = tuple(r[j] - centres[a - 1][j] for j in range(3))
        step = _apply(rotations[a - 1], d)
        out.append(tuple(moved[a - 1][j] + step[j] for j in range(3)))
    return out, moved, world_axes


_NUMPY_OPS = SimpleNamespace(cos=np.cos, sin=np.sin)


def _columns(chain: SpatialChain, q: np.ndarray):
    q = np.atleast_2d(np.asarray(q, dtype=float))
    if q.shape[1] != chain.structure.n_angles:
        raise ValueError(f"q has {q.shape[1]} angles per frame, the chain {chain.structure.n_angles}")
    return _points([q[:, k] for k in range(q.shape[1])], chain.structure, [tuple(c) for c in chain.centres],
                   [tuple(p) for p in chain.shape], _NUMPY_OPS), len(q)


def _stack(triples: list, n_frames: int) -> np.ndarray:
    out = np.empty((n_frames, len(triples), 3))
    for i, t in enumerate(triples):
        for j in range(3):
            out[:, i, j] = t[j]
    return out


def forward(chain: SpatialChain, q: np.ndarray) -> np.ndarray:
    """Point positions (n_frames, n_points, 3), m, for angles q (n_frames, n_angles), rad."""
    (points, _, _), t = _columns(chain, q)
    return _stack(points, t)


def joint_positions(chain: SpatialChain, q: np.ndarray) -> np.ndarray:
    """Moved joint centres (n_frames, n_joints, 3), m."""
    (_, moved, _), t = _columns(chain, q)
    return _stack(moved, t)


def forward_and_jacobian(chain: SpatialChain, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Point positions (T, P, 3) and their Jacobian (T, P, 3, n_angles), m/rad:
    ``d p / d q_k = w_k x (p - c'_b)`` for points on or above joint b's upper link."""
    (points, moved, axes), t = _columns(chain, q)
    p = _stack(points, t)
    c = _stack(moved, t)
    w = _stack(axes, t)  # (T, k, 3)
    s = chain.structure
    rel = p[:, :, None, :] - c[:, None, s.angle_joint, :]  # (T, P, k, 3)
    jac = np.cross(w[:, None, :, :], rel)  # (T, P, k, 3)
    above = s.link_of_point[:, None] > s.angle_joint[None, :]
    jac = jac * above[None, :, :, None]
    return p, np.moveaxis(jac, 3, 2)


def jacobian(chain: SpatialChain, q: np.ndarray) -> np.ndarray:
    """The analytic Jacobian (T, P, 3, n_angles), m/rad (see :func:`forward_and_jacobian`)."""
    return forward_and_jacobian(chain, q)[1]


def casadi_forward(structure: SpatialStructure):
    """CasADi function ``p = f(q, c, r)`` for one frame: angles q (n_angles,),
    centres c (n_joints, 3), shape r (n_points, 3) -> points p (n_points, 3).
    The same kinematics as :func:`forward`."""
    import casadi as ca

    n, k, m = structure.n_joints, structure.n_angles, structure.n_points
    q, c, r = ca.SX.sym("q", k), ca.SX.sym("c", n, 3), ca.SX.sym("r", m, 3)
    points, _, _ = _points([q[i] for i in range(k)], structure, [tuple(c[a, j] for j in range(3)) for a in range(n)],
                           [tuple(r[i, j] for j in range(3)) for i in range(m)], ca)
    p = ca.vertcat(*[ca.horzcat(*pt) for pt in points])
    return ca.Function("spatial_forward", [q, c, r], [p], ["q", "c", "r"], ["p"])


def link_rotations(chain: SpatialChain, q: np.ndarray) -> np.ndarray:
    """Each link's rotation Phi_a, (n_frames, n_joints, 3, 3)."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    _, rotations, _ = _poses([q[:, k] for k in range(q.shape[1])], chain.structure,
                             [tuple(c) for c in chain.centres], _NUMPY_OPS)
    out = np.empty((len(q), chain.n_joints, 3, 3))
    for a, m in enumerate(rotations):
        for i in range(3):
            for j in range(3):
                out[:, a, i, j] = m[i][j]
    return out
