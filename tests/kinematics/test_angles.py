"""The per-frame chain fit: reduced cost, optimality, bounds, missing data, multistart."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest
from scipy.optimize import least_squares

from spinedesign.kinematics.chain import Chain, Structure, all_structures, forward, jacobian
from spinedesign.kinematics.angles import (FitResult, GroupRotations, SolverOptions, _coefficients, fit_chains,
                                           procrustes_start, with_angles)
from spinedesign.study.fitdata import FitData
from spinedesign.synthetic.planted import planted_chain, rest_posture

TRUE_SITES = (0, 3, 6)
RANGE_DEG = (-3.0, 17.0)  # the planted fixture's angle range


def _bounds(n: int, lo_deg: float = RANGE_DEG[0], hi_deg: float = RANGE_DEG[1]) -> tuple[np.ndarray, np.ndarray]:
    return np.full(n, np.deg2rad(lo_deg)), np.full(n, np.deg2rad(hi_deg))


def _paper(sites, shape) -> Chain:
    return Chain.paper(Structure.at_sites(sites, len(shape)), shape)


def _frame_costs(chain: Chain, q: np.ndarray, data: FitData) -> np.ndarray:
    """Sum of squared marker distances per frame over observed samples, straight
    from the forward kinematics, shape (n_frames,)."""
    return (((forward(chain, q) - data.xy0) ** 2).sum(-1) * data.weights).sum(1)


def _fd_gradient(chain: Chain, q: np.ndarray, data: FitData, h: float = 1e-6) -> np.ndarray:
    """Central-difference gradient of the per-frame forward cost, (n_frames, n)."""
    g = np.empty_like(q)
    for j in range(q.shape[1]):
        e = np.zeros(q.shape[1])
        e[j] = h
        g[:, j] = (_frame_costs(chain, q + e, data) - _frame_costs(chain, q - e, data)) / (2 * h)
    return g


def _kkt_violation(chain: Chain, q: np.ndarray, data: FitData, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Projected gradient (m^2/rad) per frame and joint: |g| for a free angle, the
    part of g pointing out of the box for an angle on a bound."""
    g = _fd_gradient(chain, q, data)
    at_lo, at_hi = q <= lo + 1e-12, q >= hi - 1e-12
    return np.where(at_lo, np.maximum(-g, 0.0), np.where(at_hi, np.maximum(g, 0.0), np.abs(g)))


def _with_missing(data: FitData, fraction: float, seed: int) -> FitData:
    """A copy with ``fraction`` of the samples missing (a few with only x NaN)."""
    rng = np.random.default_rng(seed)
    xy = np.array(data.xy, dtype=float)
    gone = rng.random(xy.shape[:2]) < fraction
    only_x = gone & (rng.random(gone.shape) < 0.2)
    xy[gone & ~only_x] = np.nan
    xy[only_x, 0] = np.nan
    return FitData(xy, np.array(data.trial_of_frame), data.trial_names)


@pytest.fixture(scope="module")
def paper_fits(planted, planted_data):
    """Every 3-joint paper structure fitted to the planted data within the planted range."""
    chains = [Chain.paper(s, planted.chain.shape) for s in all_structures(9, 3)]
    return fit_chains(chains, planted_data, *_bounds(3))


@pytest.fixture(scope="module")
def missing_data(planted_data):
    """The planted data with 10% of the samples missing."""
    return _with_missing(planted_data, 0.10, seed=7)


@pytest.fixture(scope="module")
def hard_data():
    """Markers scattered 5 cm around the rest posture: large residuals, many local
    minima, indefinite Hessians. Not a back, but a stress test for the solver."""
    rng = np.random.default_rng(11)
    xy = rest_posture(9)[None] + rng.normal(0.0, 0.05, (300, 9, 2))
    return FitData(xy, np.repeat(np.arange(3), 100), ("a", "b", "c"))


# --- the reduced cost is the forward-kinematics cost ------------------------------


@pytest.mark.parametrize("missing", [False, True])
@pytest.mark.parametrize("n", [1, 2, 3, 5, 8])
def test_reduced_cost_equals_forward_cost(planted_data, n, missing):
    rng = np.random.default_rng(100 + n)
    data = planted_data.subset(np.arange(0, planted_data.n_frames, 3))
    if missing:
        data = _with_missing(data, 0.10, seed=n)
        xy = data.xy.copy()
        xy[5] = np.nan  # a frame with nothing observed
        data = FitData(xy, data.trial_of_frame, data.trial_names)
        assert data.weights[5].sum() == 0 and 0 < data.weights.mean() < 0.95
    ref = rest_posture(9)
    pool = list(all_structures(9, n))
    chains = [Chain.paper(pool[k], ref) for k in rng.choice(len(pool), min(2, len(pool)), replace=False)]
    # ... and one whose centres are off the marker line and whose reference is not the data's
    s = pool[rng.integers(len(pool))]
    shape = ref + rng.normal(0.0, 0.01, ref.shape)
    chains.append(Chain(s, shape[list(s.sites)] + rng.normal(0.0, 0.03, (n, 2)), shape))
    batch = _coefficients(chains, data, np.full(n, -np.pi), np.full(n, np.pi))
    assert batch.size == len(chains) * data.n_frames
    for q_kind in ("random", "near"):
        if q_kind == "random":
            qs = [rng.uniform(-np.pi, np.pi, (data.n_frames, n)) for _ in chains]
        else:  # near the optimum the cost is a small difference of large terms
            qs = [procrustes_start(ch, data) + rng.normal(0.0, 0.01, (data.n_frames, n)) for ch in chains]
        energy = batch.energy(-np.concatenate(qs))  # the batch works in ccw angles u = -q
        expect = np.concatenate([_frame_costs(ch, q, data) for ch, q in zip(chains, qs)])
        assert np.all(np.isfinite(energy))
        np.testing.assert_allclose(energy, expect, rtol=1e-10, atol=1e-13)
        if missing:
            assert np.all(np.abs(energy[5::data.n_frames]) < 1e-13)


def test_reduced_cost_of_the_fit_is_what_the_result_reports(planted, missing_data):
    chains = [_paper(s, planted.chain.shape) for s in [(0, 3, 6), (1, 2, 5)]]
    fits = fit_chains(chains, missing_data, *_bounds(3))
    batch = _coefficients(chains, missing_data, *[-b for b in _bounds(3)[::-1]])
    energy = batch.energy(-np.concatenate([f.q for f in fits]))
    for k, f in enumerate(fits):
        e = energy[k * missing_data.n_frames:(k + 1) * missing_data.n_frames]
        assert e.sum() == pytest.approx(f.sse_m2, rel=1e-10)


# --- planted truth ------------------------------------------------------------------


def test_planted_truth_is_recovered(planted, planted_data, paper_fits):
    assert all(f.n_unconverged == 0 for f in paper_fits)
    assert all(f.n_samples == planted_data.n_frames * 9 for f in paper_fits)
    ranked = sorted(paper_fits, key=lambda f: f.sse_m2)
    best = ranked[0]
    assert best.structure.sites == TRUE_SITES
    assert ranked[1].rms_m > 1.03 * best.rms_m, "the truth wins clearly"

    # Noise floor: the RMS marker distance of the true chain at the true angles.
    floor = np.sqrt(((planted.xy - planted.clean) ** 2).sum(-1).mean())
    assert floor == pytest.approx(planted.noise_m * np.sqrt(2), rel=0.03)
    # The fit is at least as good as the truth in every frame (the true angles
    # are feasible)...
    truth = _frame_costs(best.chain, planted.q, planted_data)
    fitted = _frame_costs(best.chain, best.q, planted_data)
    assert np.all(fitted <= truth * (1 + 1e-12) + 1e-18)
    # ... and below the floor by the share of the noise its 3 angles absorb out of
    # the 18 coordinates per frame: E[SSE] = sigma^2 (2M - n), i.e. RMS = floor * sqrt(15/18).
    assert best.rms_m < floor
    assert best.rms_m == pytest.approx(floor * np.sqrt(1 - 3 / 18), rel=0.02)
    assert best.rms_m > 0.9 * floor

    # Angles: close to the truth, at the level the noise allows (linearised
    # covariance sigma^2 (J'J)^-1 at the true angles).
    err = best.q - planted.q
    rms_deg = np.rad2deg(np.sqrt((err ** 2).mean(0)))
    assert np.rad2deg(np.sqrt((err ** 2).mean())) < 0.75
    jac = jacobian(planted.chain, planted.q).reshape(planted_data.n_frames, -1, 3)
    cov = planted.noise_m ** 2 * np.linalg.inv(np.einsum("tki,tkj->tij", jac, jac))
    expect_deg = np.rad2deg(np.sqrt(np.diagonal(cov, axis1=1, axis2=2).mean(0)))
    np.testing.assert_array_less(rms_deg, 1.15 * expect_deg)
    np.testing.assert_array_less(0.8 * expect_deg, rms_deg)
    assert abs(np.rad2deg(err.mean(0))).max() < 0.1, "no bias"


# --- optimality against an independent solver -----------------------------------------


@pytest.mark.parametrize("sites", [(0, 3, 6), (1, 2, 7), (2, 5, 6)])
@pytest.mark.slow
def test_no_independent_solver_does_better(planted, sites):
    """Per frame, scipy's bounded least squares (on the forward kinematics, from
    zero, from random points of the box and from our own solution) never ends
    lower than our fit, and mostly ends at the same cost."""
    pl = planted
    data = _with_missing(FitData(pl.xy, pl.trial_of_frame, pl.motions), 0.05, seed=3)
    chain = _paper(sites, pl.chain.shape)
    lo, hi = _bounds(3)
    fit = fit_chains([chain], data, lo, hi)[0]
    assert fit.n_unconverged == 0
    rng = np.random.default_rng(sum(sites))
    frames = np.sort(rng.choice(data.n_frames, 150, replace=False))
    ours = _frame_costs(chain, fit.q[frames], data.subset(frames))
    same = 0
    for k, t in enumerate(frames):
        obs = data.observed[t]
        target = data.xy0[t][obs]

        def resid(q):
            return (forward(chain, q[None])[0][obs] - target).ravel()

        def jac(q):
            return jacobian(chain, q[None])[0][obs].reshape(-1, 3)

        runs = [(fit.q[t], "trf", 1e-15), (np.zeros(3), "dogbox", 1e-12)]
        runs += [(rng.uniform(lo, hi), "dogbox", 1e-12) for _ in range(2)]
        best = np.inf
        for x0, method, tol in runs:
            sol = least_squares(resid, x0, jac=jac, bounds=(lo, hi), method=method, xtol=tol, ftol=1e-15, gtol=tol)
            assert np.all(sol.x >= lo) and np.all(sol.x <= hi)
            best = min(best, float(sol.fun @ sol.fun))
        assert best >= ours[k] * (1 - 1e-12) - 1e-15, f"frame {t}: least_squares {best!r} < ours {ours[k]!r}"
        same += abs(best - ours[k]) <= 1e-9 * ours[k]
    assert same >= 0.9 * len(frames)


# --- multistart -----------------------------------------------------------------------


def test_multistart_on_planted_data_gains_nothing(planted, planted_data, paper_fits):
    chains = [f.chain for f in paper_fits]
    multi = fit_chains(chains, planted_data, *_bounds(3), multistart=True)
    for plain, ms in zip(paper_fits, multi):
        assert ms.structure == plain.structure
        assert ms.sse_m2 <= plain.sse_m2 * (1 + 1e-12)
        assert ms.restart_gain_m2 >= 0.0
        assert ms.n_unconverged == 0
        assert ms.restart_gain_m2 <= 1e-9 * plain.sse_m2
    best = min(multi, key=lambda f: f.sse_m2)
    assert best.structure.sites == TRUE_SITES and best.restart_gain_m2 == 0.0


def test_multistart_on_hard_data(hard_data):
    n = 4
    chains = [Chain.paper(s, rest_posture(9)) for s in list(all_structures(9, n))[::5]]
    lo, hi = np.full(n, -np.pi), np.full(n, np.pi)
    plain = fit_chains(chains, hard_data, lo, hi)
    multi = fit_chains(chains, hard_data, lo, hi, multistart=True)
    improved = 0
    for ch, p, m in zip(chains, plain, multi):
        cp, cm = _frame_costs(ch, p.q, hard_data), _frame_costs(ch, m.q, hard_data)
        assert np.all(cm <= cp * (1 + 1e-12) + 1e-15), "a restart never makes a frame worse"
        assert m.restart_gain_m2 >= 0.0
        assert m.restart_gain_m2 == pytest.approx(p.sse_m2 - m.sse_m2, rel=1e-9, abs=1e-15)
        assert m.restart_improved_frames >= int((cm < cp * (1 - 1e-9)).sum())
        assert np.all(m.q >= lo) and np.all(m.q <= hi)
        improved += m.restart_improved_frames
    assert improved > 0, "this data has frames where the first start is not the best"


# --- bounds --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tight(planted, planted_data):
    """Bounds (-1, 6) degrees, narrower than the motion (up to ~14 degrees)."""
    lo, hi = _bounds(3, -1.0, 6.0)
    chains = [Chain.paper(s, planted.chain.shape) for s in all_structures(9, 3)]
    return lo, hi, chains, fit_chains(chains, planted_data, lo, hi)


def test_fitted_angles_stay_within_bounds(tight):
    lo, hi, _, fits = tight
    for f in fits:
        assert f.n_unconverged == 0
        assert np.all(f.q >= lo - 1e-12) and np.all(f.q <= hi + 1e-12)
    best = min(fits, key=lambda f: f.sse_m2)
    on_hi = np.abs(best.q - hi) < 1e-12
    assert on_hi.mean() > 0.05, "the bound is active in many frames"


def test_bounded_fit_satisfies_kkt(planted, planted_data, tight):
    lo, hi, chains, fits = tight
    for ch, f in zip(chains, fits):
        if ch.structure.sites not in (TRUE_SITES, (1, 4, 7), (0, 1, 2)):
            continue
        viol = _kkt_violation(ch, f.q, planted_data, lo, hi)
        assert viol.max() < 1e-9, ch.structure.sites


def test_frame_with_optimum_outside_the_box_ends_on_the_bound(planted, planted_data, tight):
    lo, hi, chains, fits = tight
    k = [c.structure.sites for c in chains].index(TRUE_SITES)
    chain, bounded = chains[k], fits[k]
    free = fit_chains([chain], planted_data, np.full(3, -np.pi), np.full(3, np.pi))[0]
    t = int(np.argmax(planted.q.max(1)))  # the deepest bow
    one = planted_data.subset(np.array([t]))
    assert free.q[t].max() > hi[0] + np.deg2rad(3), "the unconstrained optimum is outside the box"
    q = bounded.q[t:t + 1]
    assert np.any(np.abs(q - hi) < 1e-12), "it ends on the bound"
    assert _kkt_violation(chain, q, one, lo, hi).max() < 1e-9
    c_bounded = _frame_costs(chain, q, one)[0]
    assert c_bounded >= _frame_costs(chain, free.q[t:t + 1], one)[0]
    assert c_bounded <= _frame_costs(chain, np.clip(free.q[t:t + 1], lo, hi), one)[0]
    # the optimum over the box beats every other point of it on a grid of its faces
    g = np.linspace(lo[0], hi[0], 9)
    grid = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    assert c_bounded <= _frame_costs(chain, grid, planted_data.subset(np.full(len(grid), t))).min()


@pytest.mark.parametrize("limit", [np.pi, np.inf])
def test_unbounded_fit_converges(planted, planted_data, paper_fits, limit):
    lo, hi = np.full(3, -limit), np.full(3, limit)
    chains = [f.chain for f in paper_fits]
    fits = fit_chains(chains, planted_data, lo, hi)
    assert all(f.n_unconverged == 0 for f in fits)
    assert all(np.all(np.isfinite(f.q)) and np.all(np.abs(f.q) <= np.pi + 1e-12) for f in fits)
    assert min(fits, key=lambda f: f.sse_m2).structure.sites == TRUE_SITES
    for free, boxed in zip(fits, paper_fits):
        assert free.sse_m2 <= boxed.sse_m2 * (1 + 1e-12)


# --- missing data -----------------------------------------------------------------------


def test_missing_samples(planted, planted_data, paper_fits, missing_data):
    data = missing_data
    n_obs = int(data.observed.sum())
    assert 0.85 * data.xy.shape[0] * 9 < n_obs < 0.95 * data.xy.shape[0] * 9
    chains = [f.chain for f in paper_fits]
    fits = fit_chains(chains, data, *_bounds(3))
    for f in fits:
        assert f.n_unconverged == 0
        assert f.n_samples == n_obs
        assert f.trial_samples.tolist() == [int(data.observed[data.trial_of_frame == k].sum())
                                            for k in range(len(data.trial_names))]
        assert np.all(np.isfinite(f.q)) and np.isfinite(f.sse_m2)
    best = min(fits, key=lambda f: f.sse_m2)
    assert best.structure.sites == TRUE_SITES
    assert best.structure == min(paper_fits, key=lambda f: f.sse_m2).structure
    floor = np.sqrt(((planted.xy - planted.clean) ** 2).sum(-1)[data.observed].mean())
    assert 0.88 * floor < best.rms_m < floor
    assert np.rad2deg(np.sqrt(((best.q - planted.q) ** 2).mean())) < 0.8


# --- starts, determinism, reported errors -----------------------------------------------


@pytest.mark.parametrize("sites", [(0, 3, 6), (4,), (1, 2), (2, 5, 7), tuple(range(8))])
def test_procrustes_start_is_exact_on_noise_free_data(sites):
    pl = planted_chain(9, sites, noise_m=0.0, duration_s=0.5, seed=1)
    data = FitData(pl.clean, pl.trial_of_frame, pl.motions)
    assert np.abs(pl.q).max() > np.deg2rad(5)
    q0 = procrustes_start(pl.chain, data)
    assert q0.shape == pl.q.shape
    np.testing.assert_allclose(q0, pl.q, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(procrustes_start(pl.chain, data, GroupRotations(pl.chain.shape, data)), q0)
    fit = fit_chains([pl.chain], data, *_bounds(len(sites)))[0]
    assert fit.n_unconverged == 0 and fit.sse_m2 < 1e-20
    np.testing.assert_allclose(fit.q, pl.q, rtol=0, atol=1e-9)


def test_procrustes_start_ignores_missing_samples():
    pl = planted_chain(9, (0, 3, 6), noise_m=0.0, duration_s=0.5, seed=2)
    xy = pl.clean.copy()
    xy[::2, 2] = np.nan  # a marker of the first link, every other frame
    xy[1::3, 8, 1] = np.nan  # the top marker's y every third frame
    data = FitData(xy, pl.trial_of_frame, pl.motions)
    np.testing.assert_allclose(procrustes_start(pl.chain, data), pl.q, rtol=0, atol=1e-9)


@pytest.mark.parametrize("multistart", [False, True])
def test_fit_is_deterministic(planted, missing_data, multistart):
    chains = [Chain.paper(s, planted.chain.shape) for s in list(all_structures(9, 3))[::6]]
    a = fit_chains(chains, missing_data, *_bounds(3), multistart=multistart)
    b = fit_chains(chains, missing_data, *_bounds(3), multistart=multistart)
    for x, y in zip(a, b):
        assert np.array_equal(x.q, y.q)
        assert x.sse_m2 == y.sse_m2 and x.max_m == y.max_m and x.n_samples == y.n_samples
        assert np.array_equal(x.trial_sse_m2, y.trial_sse_m2)
        assert (x.n_unconverged, x.iterations, x.restart_improved_frames, x.restart_gain_m2) == \
               (y.n_unconverged, y.iterations, y.restart_improved_frames, y.restart_gain_m2)


def test_fit_does_not_depend_on_the_thread_count(planted, missing_data):
    import numba
    chains = [Chain.paper(s, planted.chain.shape) for s in list(all_structures(9, 3))[::9]]
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = fit_chains(chains, missing_data, *_bounds(3), multistart=True)
    finally:
        numba.set_num_threads(before)
    many = fit_chains(chains, missing_data, *_bounds(3), multistart=True)
    for x, y in zip(one, many):
        assert np.array_equal(x.q, y.q) and x.sse_m2 == y.sse_m2


def test_reported_errors_match_forward_kinematics(planted, missing_data):
    data = missing_data
    chains = [_paper(s, planted.chain.shape) for s in [(0, 3, 6), (0, 1, 7), (4, 5, 6)]]
    for f in fit_chains(chains, data, *_bounds(3)):
        assert isinstance(f, FitResult) and f.q.shape == (data.n_frames, 3)
        d = np.linalg.norm(forward(f.chain, f.q) - data.xy, axis=-1)[data.observed]  # NaN samples drop out
        assert f.n_samples == d.size
        assert f.sse_m2 == pytest.approx((d ** 2).sum(), rel=1e-12)
        assert f.mse_m2 == pytest.approx((d ** 2).mean(), rel=1e-12)
        assert f.rms_m == pytest.approx(np.sqrt((d ** 2).mean()), rel=1e-12)
        assert f.max_m == pytest.approx(d.max(), rel=1e-12)
        d2 = np.where(data.observed, np.nan_to_num(((forward(f.chain, f.q) - data.xy) ** 2).sum(-1)), 0.0)
        for k in range(len(data.trial_names)):
            sel = data.trial_of_frame == k
            assert f.trial_sse_m2[k] == pytest.approx(d2[sel].sum(), rel=1e-12)
            assert f.trial_samples[k] == data.observed[sel].sum()
        assert f.trial_sse_m2.sum() == pytest.approx(f.sse_m2, rel=1e-12)
        assert f.converged == (f.n_unconverged == 0)


def test_iteration_limit_is_reported(planted, planted_data):
    chain = _paper(TRUE_SITES, planted.chain.shape)
    short = fit_chains([chain], planted_data, *_bounds(3), options=SolverOptions(max_iter=1))[0]
    assert short.n_unconverged > 0 and not short.converged
    full = fit_chains([chain], planted_data, *_bounds(3))[0]
    assert full.converged and full.iterations >= 1
    assert full.sse_m2 <= short.sse_m2


# --- known bugs -------------------------------------------------------------------------

# Single frames (scattered markers, large residuals) where the Hessian is
# indefinite at the iterate but positive definite on the face the box QP picks.
_INDEFINITE_FRAMES = [
    ((0, 2, 3, 4), 0.2, [[0.0128, 0.0040], [-0.0174, 0.0541], [-0.0279, 0.1091], [-0.0258, 0.1703],
                         [-0.0280, 0.2147], [-0.0138, 0.2571], [0.0035, 0.3029], [-0.0096, 0.3785],
                         [-0.0168, 0.4394]]),
    ((1, 2, 3), 1.0, [[0.003, 0.016], [-0.076, -0.034], [0.024, 0.155], [-0.043, 0.134], [0.017, 0.195],
                      [-0.049, 0.206], [0.045, 0.304], [-0.021, 0.369], [-0.114, 0.307]]),
]


def test_converged_frames_are_stationary_with_indefinite_hessian():
    bad = []
    for sites, limit, frame in _INDEFINITE_FRAMES:
        chain = _paper(sites, rest_posture(9))
        data = FitData(np.array([frame]), np.zeros(1, int), ("frame",))
        n = len(sites)
        lo, hi = np.full(n, -limit), np.full(n, limit)
        fit = fit_chains([chain], data, lo, hi)[0]
        viol = _kkt_violation(chain, fit.q, data, lo, hi).max()
        if fit.converged and viol > 1e-9:
            polished = least_squares(lambda q: (forward(chain, q[None])[0] - data.xy[0]).ravel(), fit.q[0],
                                     bounds=(lo, hi), xtol=1e-15, ftol=1e-15, gtol=1e-15)
            bad.append(f"{sites}: converged at q={fit.q[0]} with projected gradient {viol:.2e} m^2/rad; "
                       f"cost {fit.sse_m2:.9e} vs {polished.fun @ polished.fun:.9e} nearby")
    assert not bad, "; ".join(bad)


def test_frame_without_moving_markers_does_not_hang(planted, planted_data):
    fit_chains([planted.chain], planted_data.subset(np.arange(3)), *_bounds(3))  # kernels compiled and cached
    code = textwrap.dedent("""
        import numpy as np
        from spinedesign.kinematics.chain import Chain, Structure
        from spinedesign.kinematics.angles import FitData, fit_chains
        from spinedesign.synthetic.planted import rest_posture
        ref = rest_posture(9)
        chain = Chain.paper(Structure.at_sites((0, 3, 6), 9), ref)
        xy = np.repeat(ref[None], 4, axis=0)
        xy[1] = np.nan       # frame 1: nothing observed
        xy[2, 1:] = np.nan   # frame 2: only the base marker (below the first joint)
        fit = fit_chains([chain], FitData(xy, np.zeros(4, int), ("t",)), np.full(3, -0.1), np.full(3, 0.3))[0]
        assert fit.n_samples == 2 * 9 + 1, fit.n_samples
        assert np.all(np.isfinite(fit.q)) and fit.sse_m2 < 1e-20 and fit.converged
    """)
    try:
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    except subprocess.TimeoutExpired:
        pytest.fail("fit_chains did not return within 120 s")
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_with_angles_rescores_and_keeps_the_convergence(paper_fits, planted_data):
    fit = paper_fits[0]
    same = with_angles(fit, planted_data, fit.q)
    assert same.sse_m2 == pytest.approx(fit.sse_m2, rel=1e-12)
    assert same.n_unconverged == fit.n_unconverged and same.iterations == fit.iterations
    moved = with_angles(fit, planted_data, fit.q + 0.01)
    assert moved.sse_m2 > fit.sse_m2 and np.array_equal(moved.q, fit.q + 0.01)
    assert moved.restart_improved_frames == 0 and moved.restart_gain_m2 == 0.0
