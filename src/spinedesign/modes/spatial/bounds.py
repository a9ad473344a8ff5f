"""Proven lower bounds on a 3D structure's error, for every geometry and every
axis set (the search's branch and bound).

A structure's chain moves each link rigidly (its shape is the rest posture)
and ties the links together at their joints with restricted rotations.
Dropping the ties and the restrictions lets every link move as a free rigid
body in every frame, which can only fit better:

* **base** (points below the first joint, and those attached to it): fixed
  in the world, so its error is exact, ``sum |x - r|^2``;
* **a link**: in each frame the best rotation and translation of its rest
  shape onto the observed points, the 3D Procrustes problem. Its optimum is
  Horn's (the largest eigenvalue of the 4x4 quaternion matrix), computed
  here in its equivalent SVD form (Kabsch, with the sign of the determinant
  kept so that R is a rotation): ``E_t = |X_c|^2 + |S_c|^2 - 2 (s1 + s2 +
  sign(det) s3)`` over the frame's observed points, centred on their own
  mean; frames with a point missing use the points they have.

The bound of a structure is the base's plus each link's; each is a sum over
frames, so one table of contiguous marker groups serves every structure.
The bound holds for every centre, angle and axis set: it prunes whole
structures, never one axis set of a structure against another.
"""

from __future__ import annotations

import numpy as np


def procrustes_residuals(shape: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Per frame, the least squared distance of a free rigid motion of
    ``shape`` (m, 3) onto ``points`` (T, m, 3) (NaN where missing), m^2:
    shape (T,). Frames with fewer than one observed point give 0."""
    w = (~np.isnan(points).any(axis=-1)).astype(float)  # (T, m)
    x = np.nan_to_num(points)
    count = w.sum(axis=1)
    safe = np.maximum(count, 1.0)[:, None]
    xc = x - (w[..., None] * x).sum(axis=1)[:, None, :] / safe[..., None]
    sc = shape[None] - (w[..., None] * shape[None]).sum(axis=1)[:, None, :] / safe[..., None]
    xc *= w[..., None]
    sc = sc * w[..., None]
    h = np.einsum("tmi,tmj->tij", sc, xc)  # (T, 3, 3)
    u, s, vt = np.linalg.svd(h)
    sign = np.sign(np.linalg.det(u) * np.linalg.det(vt))
    sign[sign == 0] = 1.0
    best = s[:, 0] + s[:, 1] + sign * s[:, 2]
    out = (xc ** 2).sum(axis=(1, 2)) + (sc ** 2).sum(axis=(1, 2)) - 2 * best
    return np.maximum(out, 0.0) * (count > 0)


def fixed_residual(shape: np.ndarray, points: np.ndarray) -> float:
    """The base's exact error: squared distances of observed points from their rest places, m^2."""
    d = points - shape[None]
    return float(np.nansum(d ** 2))


class SpatialGroupBounds:
    """Lower bounds of the contiguous groups of spine markers ``first..stop-1``
    with the attached points their markers own, computed once each (m^2)."""

    def __init__(self, xyz: np.ndarray, rest: np.ndarray, n_markers: int, owners: tuple[int, ...]):
        self.xyz = xyz
        self.rest = rest
        self.n_markers = n_markers
        self.owners = np.asarray(owners, dtype=int)
        self._cache: dict[tuple[str, int, int], float] = {}

    def _points(self, first: int, stop: int) -> np.ndarray:
        extra = [self.n_markers + j for j, o in enumerate(self.owners) if first <= o < stop]
        return np.r_[np.arange(first, stop), extra].astype(int)

    def base(self, stop: int) -> float:
        """The base's exact error: markers 0..stop-1 and their attached points."""
        key = ("base", 0, stop)
        if key not in self._cache:
            idx = self._points(0, stop)
            self._cache[key] = fixed_residual(self.rest[idx], self.xyz[:, idx])
        return self._cache[key]

    def link(self, first: int, stop: int) -> float:
        """A link carrying markers first..stop-1 as a free rigid body."""
        key = ("link", first, stop)
        if key not in self._cache:
            idx = self._points(first, stop)
            self._cache[key] = float(procrustes_residuals(self.rest[idx], self.xyz[:, idx]).sum())
        return self._cache[key]

    def structure(self, starts: tuple[int, ...]) -> float:
        """A structure's bound: its base's error and each link's bound."""
        bounds = [0] + list(starts) + [self.n_markers]
        return self.base(starts[0]) + sum(self.link(a, b) for a, b in zip(bounds[1:-1], bounds[2:]))
