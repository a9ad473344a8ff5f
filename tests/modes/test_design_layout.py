"""Design mode: the layout of the decision vector ``x = [theta, vec(Q)]``."""

from __future__ import annotations

import numpy as np
import pytest

from spinedesign.kinematics.chain import Structure, forward
from spinedesign.modes.design.statement import DesignOptions, ParameterLayout, casadi_problem
from spinedesign.study.fitdata import FitData
from spinedesign.synthetic.planted import planted_chain

SIZES = [(1, 2, 0), (1, 2, 1), (1, 5, 7), (3, 9, 0), (3, 9, 40), (4, 12, 3)]


def _pieces(layout: ParameterLayout, seed: int = 0):
    rng = np.random.default_rng(seed)
    return (rng.normal(size=(layout.n_joints, 2)), rng.normal(size=(layout.n_markers, 2)),
            rng.normal(size=(layout.n_frames, layout.n_joints)))


@pytest.mark.parametrize("n, m, t", SIZES)
def test_pack_unpack_round_trip_is_exact(n, m, t):
    layout = ParameterLayout(n, m, t)
    centres, shape, q = _pieces(layout)
    x = layout.pack(centres, shape, q)
    assert x.shape == (layout.size,)
    np.testing.assert_array_equal(x, np.r_[centres.ravel(), shape.ravel(), q.ravel()])  # the order of old _pack
    c2, r2, q2 = layout.unpack(x)
    assert c2.shape == centres.shape and r2.shape == shape.shape and q2.shape == q.shape
    assert c2.tobytes() == centres.tobytes() and r2.tobytes() == shape.tobytes() and q2.tobytes() == q.tobytes()
    theta = layout.pack_geometry(centres, shape)
    np.testing.assert_array_equal(theta, x[layout.geometry])
    c3, r3 = layout.split_geometry(theta)
    np.testing.assert_array_equal(c3, centres)
    np.testing.assert_array_equal(r3, shape)


@pytest.mark.parametrize("n, m, t", SIZES)
def test_slices_are_disjoint_and_cover_the_vector(n, m, t):
    layout = ParameterLayout(n, m, t)
    hits = np.zeros(layout.size, dtype=int)
    for part in (layout.centres, layout.shape, layout.angles):
        hits[part] += 1
    np.testing.assert_array_equal(hits, 1)
    assert layout.n_geometry == 2 * n + 2 * m and layout.n_angles == n * t and layout.size == len(hits)
    assert layout.geometry == slice(0, layout.n_geometry)
    joints = np.zeros(layout.n_geometry, dtype=int)
    for a in range(n):
        joints[layout.centre(a)] += 1
    np.testing.assert_array_equal(joints[layout.centres], 1)
    np.testing.assert_array_equal(joints[layout.shape], 0)
    # the angle of joint a in frame k sits where unpack finds it
    x = np.arange(layout.size, dtype=float)
    q = layout.unpack(x)[2]
    for k in range(t):
        for a in range(n):
            assert q[k, a] == layout.angle_index(k, a)


def test_pack_refuses_pieces_of_the_wrong_size():
    layout = ParameterLayout(3, 9, 4)
    centres, shape, q = _pieces(layout)
    with pytest.raises(ValueError):
        layout.pack(centres, shape, q[:3])
    with pytest.raises(ValueError):
        layout.pack(shape, centres, q)
    with pytest.raises(ValueError):
        layout.unpack(np.zeros(layout.size + 1))


def test_casadi_pieces_agree_with_numpy():
    import casadi as ca

    layout = ParameterLayout(3, 9, 5)
    centres, shape, q = _pieces(layout, seed=2)
    x = layout.pack(centres, shape, q)
    for sym in (ca.SX.sym("x", layout.size), ca.MX.sym("x", layout.size)):
        f = ca.Function("pieces", [sym], [layout.casadi_centres(sym), layout.casadi_shape(sym),
                                          layout.casadi_angles(sym)])
        c2, r2, q2 = (np.asarray(v) for v in f(x))
        np.testing.assert_array_equal(c2, centres)
        np.testing.assert_array_equal(r2, shape)
        np.testing.assert_array_equal(q2, q.T)  # CasADi: one column per frame


def test_layout_orders_the_variables_of_casadi_problem():
    """The NLP's objective at ``pack`` of a planted chain is the objective
    computed directly from that chain: the layout is the NLP's order."""
    import casadi as ca

    pl = planted_chain(9, (0, 3, 6), depth_m=0.04, along=0.5, duration_s=0.2, seed=1)
    data = FitData(pl.xy, pl.trial_of_frame, pl.motions)
    s = Structure(9, (1, 4, 7))
    options = DesignOptions()
    rest = pl.chain.shape + 0.002  # a prior that is not zero, so that the shape's place counts
    nlp, bounds, _ = casadi_problem(s, data, rest, options)
    layout = ParameterLayout.of(s, data.n_frames)
    assert nlp["x"].numel() == layout.size == len(bounds["lbx"])
    np.testing.assert_array_equal(bounds["lbx"][layout.geometry], -np.inf)
    np.testing.assert_array_equal(bounds["lbx"][layout.angles], options.joint_lo_rad)
    np.testing.assert_array_equal(bounds["ubx"][layout.angles], options.joint_hi_rad)
    f = ca.Function("f", [nlp["x"], nlp["p"]], [nlp["f"]])
    x = layout.pack(pl.chain.centres, pl.chain.shape, pl.q)
    got = float(f(x, bounds["p"]))
    res = forward(pl.chain, pl.q) - pl.xy
    sse = float((res ** 2).sum())
    prior = options.shape_weight * data.n_frames * float(((pl.chain.shape - rest) ** 2).sum())
    want = 1e6 / data.observed.sum() * (sse + prior)
    np.testing.assert_allclose(got, want, rtol=1e-10)
    # a wrong order (the angles frame-major the other way) gives another objective
    wrong = np.r_[x[layout.geometry], pl.q.T.ravel()]
    assert abs(float(f(wrong, bounds["p"])) - want) > 1e-3 * want
