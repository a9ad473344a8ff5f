"""The 3D chain: the planar chain is its flexion-only special case, the
Jacobian matches finite differences, CasADi matches numpy, and each axis
turns the way the module documents."""

import numpy as np
import pytest

from spinedesign.kinematics import chain as planar
from spinedesign.kinematics.chain import Structure
from spinedesign.kinematics.spatial import (SpatialChain, SpatialStructure, casadi_forward, forward,
                                            forward_and_jacobian, joint_positions, link_rotations, normalise_axes)


def _rest(m: int = 6) -> np.ndarray:
    y = np.linspace(0, 0.5, m)
    return np.stack([0.02 * np.sin(6 * y), y, 0.004 * np.cos(5 * y)], axis=1)


def _chain(axes, owners=()) -> SpatialChain:
    rest = _rest()
    st = SpatialStructure(Structure(6, (2, 4)), axes, owners)
    extra = np.array([[0.0, 0.0, -0.05], [0.0, 0.5, 0.06]])[: len(owners)]
    shape = np.concatenate([rest, extra]) if owners else rest
    centres = np.array([[0.04, 0.11, 0.0], [0.05, 0.31, 0.001]])
    return SpatialChain(st, centres, shape)


def test_flexion_only_is_the_planar_chain():
    ch = _chain((("flexion",), ("flexion",)))
    q = np.random.default_rng(0).uniform(-0.3, 0.3, (50, 2))
    flat = planar.Chain(ch.structure.structure, ch.centres[:, :2], ch.shape[:, :2])
    p = forward(ch, q)
    np.testing.assert_allclose(p[..., :2], planar.forward(flat, q), atol=1e-14)
    np.testing.assert_allclose(p[..., 2], np.broadcast_to(ch.shape[:, 2], p[..., 2].shape), atol=1e-15)
    np.testing.assert_allclose(joint_positions(ch, q)[..., :2], planar.joint_positions(flat, q), atol=1e-14)


@pytest.mark.parametrize("axes", [(("flexion", "lateral", "twist"), ("lateral", "twist")),
                                  (("twist",), ("flexion", "twist"))])
def test_jacobian_matches_finite_differences(axes):
    ch = _chain(axes, owners=(0, 5))
    k = ch.structure.n_angles
    q = np.random.default_rng(1).uniform(-0.4, 0.4, (7, k))
    p, jac = forward_and_jacobian(ch, q)
    h = 1e-6
    for i in range(k):
        dq = np.zeros(k)
        dq[i] = h
        fd = (forward(ch, q + dq) - forward(ch, q - dq)) / (2 * h)
        np.testing.assert_allclose(jac[..., i], fd, atol=1e-8)


def test_casadi_matches_numpy():
    ch = _chain((("flexion", "lateral"), ("twist",)), owners=(5,))
    f = casadi_forward(ch.structure)
    q = np.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(np.array(f(q, ch.centres, ch.shape)), forward(ch, q[None])[0], atol=1e-14)


def test_signs_of_the_axes():
    """Flexion tilts up forward (+x), lateral to the right (+z), twist turns forward to the left (-z)."""
    st = SpatialStructure(Structure(2, (1,)), (("flexion", "lateral", "twist"),))
    ch = SpatialChain(st, np.zeros((1, 3)), np.array([[0, 0, 0], [0, 1.0, 0]]))
    up = lambda q: forward(ch, np.array([q]))[0, 1]  # noqa: E731
    assert up([0.1, 0, 0])[0] > 0 and up([0, 0.1, 0])[2] > 0
    rot = link_rotations(ch, np.array([[0, 0, 0.1]]))[0, 0]
    assert (rot @ np.array([1.0, 0, 0]))[2] < 0
    rot = link_rotations(ch, np.random.default_rng(2).uniform(-1, 1, (4, 3)))
    np.testing.assert_allclose(rot @ np.swapaxes(rot, -1, -2), np.broadcast_to(np.eye(3), rot.shape), atol=1e-14)


def test_axis_sets_are_checked():
    assert normalise_axes(["twist", "flexion"]) == ("flexion", "twist")
    with pytest.raises(ValueError):
        normalise_axes(["roll"])
    with pytest.raises(ValueError):
        SpatialStructure(Structure(4, (2,)), (("twist", "flexion"),))
    with pytest.raises(ValueError):
        SpatialStructure(Structure(4, (2,)), ((),))
