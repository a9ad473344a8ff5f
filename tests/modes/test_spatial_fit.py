"""The 3D fit: compiled kernels against the stated kinematics, the reduced
gradient against finite differences, the planar fit as its flexion-only
special case, IPOPT on the same CasADi statement, and planted recovery."""

import numpy as np
import pytest

from spinedesign.kinematics.chain import Structure
from spinedesign.kinematics.spatial import SpatialChain, SpatialStructure, forward, forward_and_jacobian
from spinedesign.modes.spatial import fit as F
from spinedesign.modes.spatial.bounds import SpatialGroupBounds, procrustes_residuals
from spinedesign.modes.spatial.statement import SpatialBands, SpatialOptions, casadi_problem
from spinedesign.study.settings import Constraints
from spinedesign.synthetic.planted3d import planted_chain3d

FULL = ("flexion", "lateral", "twist")


@pytest.fixture(scope="module")
def planted():
    return planted_chain3d(n_markers=9, sites=(0, 3, 6), seed=3, seconds_per_motion=3.0)


def _data(d):
    return F.SpatialData(d.xyz, d.trial_of_frame, d.motions)


def test_kernel_angles_are_stationary_and_costs_match_the_kinematics(planted):
    st = SpatialStructure(Structure(9, (1, 4, 7)), (FULL, ("flexion", "twist"), ("lateral",)))
    bands = SpatialBands.of(st.structure, planted.chain.shape, 0.08)
    chain = SpatialChain(st, bands.centres(bands.middle()), planted.chain.shape)
    lo, hi = Constraints().angle_bounds(st.angle_axis)
    q, cost, bad = F.solve_angles(chain, _data(planted), lo, hi)
    assert bad <= len(q) // 100
    p, jac = forward_and_jacobian(chain, q)
    np.testing.assert_allclose(cost, ((p - planted.xyz) ** 2).sum(axis=(1, 2)), rtol=1e-12)
    g = np.einsum("tpik,tpi->tk", jac, p - planted.xyz)
    free = (q > lo + 1e-9) & (q < hi - 1e-9)
    assert np.abs(g[free]).max() < 1e-6  # stationary in every free angle (m^2/rad; a step would gain < 1e-12 m^2)
    at_lo, at_hi = q <= lo + 1e-9, q >= hi - 1e-9
    assert (g[at_lo] >= -1e-8).all() and (g[at_hi] <= 1e-8).all()  # and pressing outward on a bound


def test_reduced_gradient_matches_finite_differences(planted):
    st = SpatialStructure(Structure(9, (1, 4, 7)), (FULL, ("flexion", "lateral"), ("flexion", "twist")))
    rest = planted.chain.shape
    bands = SpatialBands.of(st.structure, rest, 0.08)
    lo, hi = Constraints().angle_bounds(st.angle_axis)
    data = _data(planted)

    def reduced(theta):
        ch = SpatialChain(st, bands.centres(theta), rest)
        q, c, _ = F.solve_angles(ch, data, lo, hi, None, max_iter=200, tol=1e-15)
        return c.sum(), q, ch

    theta = bands.middle()
    _, q, ch = reduced(theta)
    grad, _, _, _ = F._reduced(ch, q, data, bands, lo, hi)
    h = 1e-6
    fd = np.array([(reduced(theta + h * e)[0] - reduced(theta - h * e)[0]) / (2 * h) for e in np.eye(len(theta))])
    np.testing.assert_allclose(grad, fd, rtol=1e-4, atol=1e-7)


def test_centre_jacobian_matches_finite_differences(planted):
    st = SpatialStructure(Structure(9, (2, 5)), (FULL, ("lateral", "twist")))
    ch = SpatialChain(st, np.array([[0.03, 0.08, 0.001], [0.02, 0.25, -0.002]]), planted.chain.shape)
    q = np.random.default_rng(0).uniform(-0.2, 0.2, (4, st.n_angles))
    jc = F.centre_jacobian(ch, q)
    h = 1e-7
    for b in range(2):
        for j in range(3):
            dc = np.zeros((2, 3))
            dc[b, j] = h
            up = forward(SpatialChain(st, ch.centres + dc, ch.shape), q)
            dn = forward(SpatialChain(st, ch.centres - dc, ch.shape), q)
            np.testing.assert_allclose(jc[..., b, j], (up - dn) / (2 * h), atol=1e-8)


def test_planted_chain_is_recovered_at_the_noise_floor(planted):
    st = planted.chain.structure
    fit = F.fit_spatial(st, _data(planted), planted.chain.shape, SpatialOptions(Constraints()))
    assert fit.converged
    assert np.abs(fit.chain.centres - planted.chain.centres).max() < 0.005
    truth = ((forward(planted.chain, planted.q) - planted.xyz) ** 2).sum()
    assert fit.sse_m2 <= truth  # at or below the truth's own error: the noise floor
    assert fit.rms_dof_m == pytest.approx(planted.noise_m * np.sqrt(3), rel=0.05)


def test_flexion_only_is_the_planar_fit_with_rigid_links():
    """The 3D statement restricted to flexion is the planar design statement
    with the link shapes held at the rest posture (a huge shape weight)."""
    from spinedesign.modes.design.fit import DesignOptions, fit_design
    from spinedesign.study.fitdata import FitData

    d = planted_chain3d(n_markers=7, sites=(0, 3), axes=(("flexion",), ("flexion",)), seed=1,
                        seconds_per_motion=3.0, motions=("bow", "back_stretch", "typing"))
    st = SpatialStructure(Structure(7, (1, 4)), (("flexion",), ("flexion",)))
    rest = d.xyz[:60].mean(axis=0)
    fit3 = F.fit_spatial(st, _data(d), rest, SpatialOptions(Constraints()))
    planar = fit_design(st.structure, FitData.from_trials([d.xyz[..., :2]], ["all"]), rest[:, :2],
                        DesignOptions(Constraints(), shape_weight=1e6))
    np.testing.assert_allclose(fit3.chain.centres[:, :2], planar.chain.centres, atol=2e-4)
    np.testing.assert_allclose(fit3.q, planar.q, atol=2e-4)
    lateral = ((d.xyz[..., 2] - rest[:, 2]) ** 2).sum()  # flexion never moves a point sideways
    assert fit3.sse_m2 - lateral == pytest.approx(planar.sse_m2 if hasattr(planar, "sse_m2") else
                                                  planar.mse_m2 * (7 * len(d.xyz)), rel=2e-3)


def test_ipopt_on_the_casadi_statement_reaches_the_same_optimum():
    import casadi as ca

    d = planted_chain3d(n_markers=6, sites=(0, 3), axes=(("flexion", "lateral"), ("flexion", "twist")), seed=2,
                        seconds_per_motion=3.0, motions=("bow", "side_bend", "look_behind"))
    d = type(d)(**{**d.__dict__, "xyz": d.xyz[::6], "trial_of_frame": d.trial_of_frame[::6]})
    st = d.chain.structure
    opts = SpatialOptions(Constraints())
    ours = F.fit_spatial(st, _data(d), d.chain.shape, opts)
    prob = casadi_problem(st, d.xyz, d.chain.shape, opts, theta0=ours.band_coords * 0 + SpatialBands.of(
        st.structure, d.chain.shape, opts.max_depth_m).middle())
    solver = ca.nlpsol("s", "ipopt", prob["nlp"], {"ipopt.print_level": 0, "print_time": False,
                                                    "ipopt.tol": 1e-12})
    out = solver(x0=prob["x0"], lbx=prob["lbx"], ubx=prob["ubx"], lbg=prob["lbg"], ubg=prob["ubg"])
    assert solver.stats()["success"]
    assert float(out["f"]) / 1e6 == pytest.approx(ours.sse_m2, rel=1e-6)


def test_rigid_body_bounds_are_below_every_fit(planted):
    data = _data(planted)
    rest = planted.chain.shape
    bounds = SpatialGroupBounds(planted.xyz, rest, 9, ())
    for starts in [(1, 4, 7), (2, 5), (3,), (1, 2, 6, 8)]:
        st = SpatialStructure(Structure(9, starts), tuple(FULL for _ in starts))
        fit = F.fit_spatial(st, data, rest, SpatialOptions(Constraints()))
        assert bounds.structure(starts) <= fit.sse_m2 * (1 + 1e-9)


def test_procrustes_is_exact_for_a_rigid_motion_and_handles_missing_points():
    rng = np.random.default_rng(4)
    shape = rng.normal(size=(5, 3))
    from scipy.spatial.transform import Rotation
    rots = Rotation.random(6, random_state=5).as_matrix()
    pts = np.einsum("tij,mj->tmi", rots, shape) + rng.normal(size=(6, 1, 3))
    np.testing.assert_allclose(procrustes_residuals(shape, pts), 0, atol=1e-12)
    pts[2, 1] = np.nan
    noisy = pts + rng.normal(scale=0.01, size=pts.shape)
    res = procrustes_residuals(shape, noisy)
    assert np.isfinite(res).all() and (res >= 0).all()
    mirrored = pts.copy()
    mirrored[..., 0] *= -1  # a reflection is no rotation: the bound keeps det = +1
    assert procrustes_residuals(shape, np.nan_to_num(mirrored)).sum() > 0
