"""The planar serial chain: structure bookkeeping, kinematics, Jacobians, CasADi."""

from __future__ import annotations

from math import comb

import numpy as np
import pytest

from spinedesign.kinematics.chain import (Chain, Structure, all_structures, casadi_forward, forward,
                                          jacobian, joint_positions)
from spinedesign.synthetic.planted import rest_posture


def _chain(kind: str, seed: int = 0) -> Chain:
    """Test chains: paper chains on the planted rest posture, and chains with
    joint centres off the marker line and an irregular reference shape."""
    rng = np.random.default_rng(seed)
    if kind == "paper3":
        return Chain.paper(Structure.at_sites((0, 3, 6), 9), rest_posture(9))
    if kind == "paper1":
        return Chain.paper(Structure.at_sites((4,), 9), rest_posture(9))
    if kind == "paper8":
        return Chain.paper(Structure.at_sites(tuple(range(8)), 9), rest_posture(9))
    if kind == "paper_top":  # joints high up, several base markers
        return Chain.paper(Structure.at_sites((5, 7), 9), rest_posture(9))
    if kind == "offline4":  # centres 1-4 cm off the markers, shape jittered
        s = Structure(11, (2, 4, 5, 9))
        shape = rest_posture(11) + rng.normal(0.0, 0.005, (11, 2))
        centres = shape[list(s.sites)] + rng.uniform(0.01, 0.04, (4, 2)) * rng.choice([-1, 1], (4, 2))
        return Chain(s, centres, shape)
    if kind == "arbitrary":  # nothing related to anything
        s = Structure(7, (1, 3, 6))
        return Chain(s, rng.normal(0.0, 0.2, (3, 2)), rng.normal(0.0, 0.2, (7, 2)))
    raise KeyError(kind)


KINDS = ["paper3", "paper1", "paper8", "paper_top", "offline4", "arbitrary"]


def _fd_jacobian(chain: Chain, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    out = np.empty(q.shape[:1] + (chain.structure.n_markers, 2, chain.n_joints))
    for b in range(chain.n_joints):
        e = np.zeros(chain.n_joints)
        e[b] = h
        out[..., b] = (forward(chain, q + e) - forward(chain, q - e)) / (2 * h)
    return out


# --- Jacobian -----------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_jacobian_matches_finite_differences(kind):
    chain = _chain(kind)
    rng = np.random.default_rng(1)
    q = rng.uniform(-1.2, 1.2, (6, chain.n_joints))
    jac = jacobian(chain, q)
    assert jac.shape == (6, chain.structure.n_markers, 2, chain.n_joints)
    fd = _fd_jacobian(chain, q)
    for t in range(len(q)):
        assert np.abs(jac[t] - fd[t]).max() < 1e-6 * np.abs(jac[t]).max()


@pytest.mark.parametrize("kind", KINDS)
def test_jacobian_is_zero_below_the_joint(kind):
    chain = _chain(kind)
    q = np.random.default_rng(2).uniform(-1, 1, (3, chain.n_joints))
    jac = jacobian(chain, q)
    link = chain.structure.link_of_marker
    for b in range(chain.n_joints):
        below = link <= b  # markers on the base or on links under joint b
        assert np.all(jac[:, below, :, b] == 0.0)
        assert np.all(np.abs(jac[:, ~below, :, b]).sum(-1) > 0)


# --- CasADi -------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_casadi_forward_and_jacobian_match_numpy(kind):
    import casadi as ca
    chain = _chain(kind)
    m, n = chain.structure.n_markers, chain.n_joints
    f = casadi_forward(chain)
    qs = ca.SX.sym("q", n)
    jf = ca.Function("chain_jacobian", [qs], [ca.jacobian(f(qs), qs)])
    rng = np.random.default_rng(3)
    for q in np.vstack([np.zeros(n), rng.uniform(-1.5, 1.5, (5, n))]):
        p = np.array(f(q))
        assert p.shape == (m, 2)
        np.testing.assert_allclose(p, forward(chain, q[None])[0], rtol=0, atol=1e-12)
        # CasADi vectorises the (M, 2) output column-major: all x, then all y.
        jc = np.array(jf(q)).reshape(2, m, n).transpose(1, 0, 2)
        np.testing.assert_allclose(jc, jacobian(chain, q[None])[0], rtol=0, atol=1e-12)


# --- sign convention and reference posture --------------------------------------


def test_positive_angle_bends_an_upright_chain_forward():
    m = 9
    shape = np.c_[np.zeros(m), 0.05 * np.arange(m)]  # straight up the y axis
    s = Structure.at_sites((1, 4, 6), m)
    chain = Chain.paper(s, shape)
    for a in range(s.n_joints):
        q = np.zeros((1, s.n_joints))
        q[0, a] = 0.2
        p = forward(chain, q)[0]
        above = np.arange(m) >= s.starts[a]
        assert np.all(p[above, 0] > 1e-3), "markers above a flexed joint move forward (+x)"
        assert np.all(p[above, 1] < shape[above, 1]), "and down"
        np.testing.assert_allclose(p[~above], shape[~above], atol=1e-15)
        # the Jacobian agrees: d x / d q_a > 0 above the joint
        assert np.all(jacobian(chain, q)[0, above, 0, a] > 0)


def test_flexion_moves_the_top_marker_forward_on_the_curved_back():
    chain = _chain("paper3")
    for a in range(3):
        q = np.zeros((1, 3))
        q[0, a] = np.deg2rad(5.0)
        top = forward(chain, q)[0, -1]
        assert top[0] > chain.shape[-1, 0] + 1e-3
    q = np.deg2rad([[10.0, 10.0, 10.0]])
    assert forward(chain, q)[0, -1, 0] > forward(chain, q / 2)[0, -1, 0] > chain.shape[-1, 0]
    assert forward(chain, -q)[0, -1, 0] < chain.shape[-1, 0], "extension moves it back"


@pytest.mark.parametrize("kind", KINDS)
def test_zero_angles_reproduce_the_reference(kind):
    chain = _chain(kind)
    z = np.zeros((2, chain.n_joints))
    # c'_a is accumulated as c_1 + sum of differences: exact up to rounding.
    np.testing.assert_allclose(forward(chain, z), np.broadcast_to(chain.shape, (2,) + chain.shape.shape),
                               rtol=0, atol=1e-15)
    np.testing.assert_allclose(joint_positions(chain, z), np.broadcast_to(chain.centres, (2,) + chain.centres.shape),
                               rtol=0, atol=1e-15)


@pytest.mark.parametrize("kind", KINDS)
def test_base_markers_and_first_joint_never_move(kind):
    chain = _chain(kind)
    q = np.random.default_rng(4).uniform(-np.pi, np.pi, (50, chain.n_joints))
    p = forward(chain, q)
    base = chain.structure.starts[0]
    assert np.array_equal(p[:, :base], np.broadcast_to(chain.shape[:base], (50, base, 2)))
    c = joint_positions(chain, q)
    assert c.shape == (50, chain.n_joints, 2)
    assert np.array_equal(c[:, 0], np.broadcast_to(chain.centres[0], (50, 2)))


@pytest.mark.parametrize("kind", KINDS)
def test_links_are_rigid_and_joints_follow_their_lower_link(kind):
    chain = _chain(kind)
    s = chain.structure
    q = np.random.default_rng(5).uniform(-1.5, 1.5, (20, chain.n_joints))
    p, c = forward(chain, q), joint_positions(chain, q)
    link = s.link_of_marker
    for a in range(1, s.n_joints + 1):
        # Link a carries its markers and joint a (its pivot) and joint a+1.
        pts_ref = np.vstack([chain.shape[link == a], chain.centres[a - 1:a + 1]])
        pts = np.concatenate([p[:, link == a], c[:, a - 1:a + 1]], axis=1)
        d_ref = np.linalg.norm(pts_ref[:, None] - pts_ref[None], axis=-1)
        d = np.linalg.norm(pts[:, :, None] - pts[:, None], axis=-1)
        np.testing.assert_allclose(d, np.broadcast_to(d_ref, d.shape), atol=1e-12)
    # the absolute rotation of link a is minus the sum of the first a angles (clockwise)
    for a in range(1, s.n_joints + 1):
        on = np.flatnonzero(link == a)
        v_ref = chain.shape[on[0]] - chain.centres[a - 1]
        v = p[:, on[0]] - c[:, a - 1]
        turn = np.arctan2(v[:, 1], v[:, 0]) - np.arctan2(v_ref[1], v_ref[0])
        np.testing.assert_allclose(np.angle(np.exp(1j * (turn + q[:, :a].sum(1)))), 0.0, atol=1e-9)


def test_paper_chain_site_marker_sits_on_its_joint():
    chain = _chain("paper3")
    q = np.random.default_rng(6).uniform(-1, 1, (10, 3))
    np.testing.assert_allclose(forward(chain, q)[:, list(chain.structure.sites)], joint_positions(chain, q),
                               atol=1e-14)


def test_forward_accepts_a_single_frame():
    chain = _chain("paper3")
    q = np.array([0.1, -0.05, 0.2])
    assert forward(chain, q).shape == (1, 9, 2)
    assert np.array_equal(forward(chain, q), forward(chain, q[None]))
    assert jacobian(chain, q).shape == (1, 9, 2, 3)


# --- Structure and Chain bookkeeping ------------------------------------------------


@pytest.mark.parametrize("starts", [(), (0,), (9,), (10,), (-1, 3), (3, 3), (4, 2), (1, 5, 5), (1, 9)])
def test_structure_rejects_bad_starts(starts):
    with pytest.raises(ValueError):
        Structure(9, starts)


@pytest.mark.parametrize("sites", [(), (8,), (-1,), (2, 2), (5, 1)])
def test_at_sites_rejects_bad_sites(sites):
    with pytest.raises(ValueError):
        Structure.at_sites(sites, 9)


def test_structure_bookkeeping():
    s = Structure.at_sites((0, 3, 6), 9)
    assert s == Structure(9, (1, 4, 7))
    assert s.starts == (1, 4, 7) and s.sites == (0, 3, 6) and s.n_joints == 3 and s.n_markers == 9
    assert s.link_of_marker.tolist() == [0, 1, 1, 1, 2, 2, 2, 3, 3]
    names = ("SACR", "L5", "L3", "L1", "T12", "T10", "T7", "T4", "C7")
    assert s.label(names) == "SACR+L1+T7"
    assert Structure.at_sites([2], 9).label(names) == "L3"
    # the extremes: every site, and a single joint at the top
    full = Structure.at_sites(tuple(range(8)), 9)
    assert full.link_of_marker.tolist() == list(range(9))
    top = Structure(9, (8,))
    assert top.sites == (7,) and top.link_of_marker.tolist() == [0] * 8 + [1]
    assert Structure.at_sites(np.array([1, 4]), 9).starts == (2, 5)  # numpy ints are fine
    assert hash(s) == hash(Structure(9, (1, 4, 7)))  # frozen: usable as a key


def test_all_structures_counts_and_order():
    total = set()
    for n in range(1, 9):
        got = list(all_structures(9, n))
        assert len(got) == comb(8, n)
        assert all(s.n_joints == n and s.n_markers == 9 for s in got)
        assert [s.sites for s in got] == sorted(s.sites for s in got), "lexicographic in sites"
        assert len({s.sites for s in got}) == len(got)
        total.update(got)
    assert len(total) == 255
    assert [s.sites for s in all_structures(4, 2)] == [(0, 1), (0, 2), (1, 2)]
    assert list(all_structures(9, 9)) == []


def test_chain_validation_and_paper_geometry():
    ref = rest_posture(9)
    s = Structure.at_sites((0, 3, 6), 9)
    with pytest.raises(ValueError):
        Chain(s, np.zeros((2, 2)), ref)
    with pytest.raises(ValueError):
        Chain(s, np.zeros((3, 2)), ref[:8])
    with pytest.raises(ValueError):
        Chain(s, np.zeros(6), ref)
    chain = Chain.paper(s, ref)
    assert np.array_equal(chain.centres, ref[[0, 3, 6]])
    assert np.array_equal(chain.shape, ref)
    assert chain.n_joints == 3 and chain.structure is s
    np.testing.assert_allclose(chain.link_lengths, np.linalg.norm(ref[[3, 6]] - ref[[0, 3]], axis=1))
    # the chain owns copies of the reference
    ref2 = ref.copy()
    chain2 = Chain.paper(s, ref2)
    ref2 += 1.0
    assert np.array_equal(chain2.shape, ref) and np.array_equal(chain2.centres, ref[[0, 3, 6]])
