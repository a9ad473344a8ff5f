"""The global-optimality certificate of per-frame fits: its quadratic form, the
dual check, the SDP fallback, and the repair of frames it does not certify."""

from __future__ import annotations

import numpy as np
import pytest

from spinedesign.kinematics import certificate as cert
from spinedesign.kinematics.angles import SolverOptions, _coefficients, fit_chains
from spinedesign.kinematics.certificate import FrameCertificate, certify, certify_many, repair
from spinedesign.kinematics.chain import Chain, Structure, all_structures, forward
from spinedesign.study.fitdata import FitData
from spinedesign.synthetic.planted import rest_posture

RANGE_DEG = (-3.0, 17.0)  # the planted fixture's angle range
FREE = (-np.inf, np.inf)


def _bounds(n: int, lo_deg: float, hi_deg: float) -> tuple[np.ndarray, np.ndarray]:
    return np.full(n, np.deg2rad(lo_deg)), np.full(n, np.deg2rad(hi_deg))


def _free(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.full(n, -np.inf), np.full(n, np.inf)


def _frame_costs(chain: Chain, q: np.ndarray, data: FitData) -> np.ndarray:
    """Per-frame weighted SSE straight from the forward kinematics, (T,)."""
    return (((forward(chain, q) - data.xy0) ** 2).sum(-1) * data.weights).sum(1)


def _with_missing(data: FitData, fraction: float, seed: int) -> FitData:
    rng = np.random.default_rng(seed)
    xy = np.array(data.xy, dtype=float)
    xy[rng.random(xy.shape[:2]) < fraction] = np.nan
    return FitData(xy, np.array(data.trial_of_frame), data.trial_names)


def _unit_vectors(u: np.ndarray) -> np.ndarray:
    """e = (cos psi_0, sin psi_0, cos psi_1, ...) of ccw relative angles u (K, n)."""
    psi = np.cumsum(u, axis=1)
    return np.stack([np.cos(psi), np.sin(psi)], -1).reshape(len(u), -1)


def _scattered(n_frames: int, sigma_m: float, seed: int, missing: float = 0.0) -> FitData:
    """Markers scattered ``sigma_m`` around the rest posture: not a back, an adversary."""
    rng = np.random.default_rng(seed)
    xy = rest_posture(9)[None] + rng.normal(0.0, sigma_m, (n_frames, 9, 2))
    data = FitData(xy, np.arange(n_frames), tuple(f"t{k}" for k in range(n_frames)))  # no warm starts
    return _with_missing(data, missing, seed + 1) if missing else data


def _global_optimum(chain: Chain, data: FitData, lo: np.ndarray, hi: np.ndarray, frames: np.ndarray,
                    grid: int, seed: int = 0) -> np.ndarray:
    """Each frame's global minimum by brute force: a dense grid over the box
    (the circle where unbounded), the best grid points polished by Newton,
    and 400 random starts. Shape (len(frames),), m^2."""
    n = chain.n_joints
    lo_c, hi_c = -hi, -lo  # the batch works in ccw angles
    bt = _coefficients([chain], data, lo_c, hi_c)
    a = np.where(np.isfinite(lo_c), lo_c, -np.pi)
    b = np.where(np.isfinite(hi_c), hi_c, np.pi)
    axes = [np.linspace(a[j], b[j], grid) for j in range(n)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, n)
    rng = np.random.default_rng(seed)
    out = np.empty(len(frames))
    for i, t in enumerate(frames):
        e = bt.take(np.full(len(pts), t)).energy(pts)
        best = pts[np.argsort(e)[:40]]
        starts = np.concatenate([best, rng.uniform(a, b, (400, n))])
        _, ep, _, _ = bt.take(np.full(len(starts), t)).solve(starts, SolverOptions())
        out[i] = min(e.min(), ep.min())
    return out


def _slack(value: np.ndarray) -> np.ndarray:
    """Rounding allowance when comparing a bound with an optimum, m^2."""
    return 1e-13 + 1e-10 * np.abs(value)


# --- the quadratic form and the constraints ------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_quadratic_form_equals_energy_and_forward_cost(planted_data, n):
    rng = np.random.default_rng(20 + n)
    data = _with_missing(planted_data.subset(np.arange(0, planted_data.n_frames, 7)), 0.15, seed=n)
    xy = data.xy.copy()
    xy[3] = np.nan  # a frame with nothing observed
    data = FitData(xy, data.trial_of_frame, data.trial_names)
    ref = rest_posture(9)
    pool = list(all_structures(9, n))
    s = pool[rng.integers(len(pool))]
    shape = ref + rng.normal(0.0, 0.01, ref.shape)
    chains = [Chain.paper(pool[rng.integers(len(pool))], ref),
              Chain(s, shape[list(s.sites)] + rng.normal(0.0, 0.03, (n, 2)), shape)]  # centres off the markers
    bt = _coefficients(chains, data, np.full(n, -np.pi), np.full(n, np.pi))
    qs = [rng.uniform(-np.pi, np.pi, (data.n_frames, n)) for _ in chains]
    u = -np.concatenate(qs)
    q_mat, b, const = cert._quadratic_form(bt)
    e = _unit_vectors(u)
    form = const + np.einsum("ki,kij,kj->k", e, q_mat, e) + 2 * np.einsum("ki,ki->k", b, e)
    expect = np.concatenate([_frame_costs(ch, q, data) for ch, q in zip(chains, qs)])
    np.testing.assert_allclose(form, bt.energy(u), rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(form, expect, rtol=1e-10, atol=1e-13)
    assert np.all(np.abs(q_mat - np.swapaxes(q_mat, 1, 2)) == 0)  # symmetric
    blocks = q_mat.reshape(-1, n, 2, n, 2)[:, np.arange(n), :, np.arange(n), :]
    assert np.all(blocks == 0)  # zero diagonal blocks
    if n >= 2:  # the check can fail: the transposed blocks (the other sign of beta) do not match
        flipped = q_mat.reshape(-1, n, 2, n, 2).swapaxes(2, 4).reshape(q_mat.shape)  # each block transposed
        wrong = np.einsum("ki,kij,kj->k", e, flipped, e)
        assert not np.allclose(const + wrong + 2 * np.einsum("ki,ki->k", b, e), expect, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("n", [1, 2, 4])
def test_bound_constraints_are_the_cosine_of_the_offset(n):
    rng = np.random.default_rng(n)
    lo_c = rng.uniform(-2.0, 0.5, n)
    hi_c = lo_c + rng.uniform(0.1, 4.0, n)
    lo_c[-1], hi_c[-1] = -np.inf, np.inf  # one unbounded joint
    _, _, mid, half, bounded = cert._ccw_ranges(-hi_c, -lo_c, n)
    assert not bounded[-1] and bounded[:-1].all()
    g, rhs = cert._constraint_matrices(mid, half, bounded)
    u = rng.uniform(-np.pi, np.pi, (50, n))
    x = np.concatenate([_unit_vectors(u), np.ones((50, 1))], axis=1)
    val = np.einsum("ki,aij,kj->ka", x, g, x)
    np.testing.assert_allclose(val[:, :-1], np.cos(u - mid)[:, :-1], atol=1e-14)
    np.testing.assert_allclose(rhs[:-1], np.cos(half[:-1]))
    assert np.all(val[:, -1] == 0) and rhs[-1] == -1
    inside = np.abs(np.angle(np.exp(1j * (u - mid)))) <= half
    assert np.array_equal((val >= rhs)[:, :-1], inside[:, :-1])


@pytest.mark.parametrize("where", ["fit", "perturbed"])
def test_kernel_bound_is_the_lagrangian_minimum(hard_frames, where):
    """The compiled check (complex arithmetic) against the real 2n x 2n Lagrangian,
    built here with numpy from the same multipliers. Away from stationary
    points (every other frame's free joints perturbed, some pushed onto a
    bound) the bound depends on
    all of H and g, not only on whether H is positive definite."""
    data, chain, lo, hi, q = hard_frames
    n = chain.n_joints
    if where == "perturbed":
        rng = np.random.default_rng(4)
        held = (q == lo) | (q == hi)  # joints on a bound stay there (and keep their multipliers)
        moved = np.clip(q + rng.normal(0.0, 0.05, q.shape), lo, hi)
        moved = np.where(rng.random(q.shape) < 0.2, np.where(rng.random(q.shape) < 0.5, lo, hi), moved)
        q = np.where(held | (np.arange(len(q)) % 2 == 0)[:, None], q, moved)  # every other frame
    lo_c, hi_c, mid, half, bounded = cert._ccw_ranges(lo, hi, n)
    bt = _coefficients([chain], data, lo_c, hi_c)
    cost, lower, lam, mu = cert._dual(bt, -q, mid, half, bounded, keep=True)
    assert (mu[:, 1:] > 0).any() and (mu[:, 0] > 0).any()
    assert np.isinf(lower).any() and np.isfinite(lower).sum() > 10
    q_mat, b, const = cert._quadratic_form(bt)
    g_con, rhs = cert._constraint_matrices(mid, half, bounded)
    size = 2 * n
    n_off = 0
    for k in range(data.n_frames):
        h = q_mat[k] + np.kron(np.diag(lam[k]), np.eye(2)) - np.einsum("a,aij->ij", mu[k], g_con[:, :size, :size])
        g = b[k] - np.einsum("a,ai->i", mu[k], g_con[:, :size, size])
        c0 = const[k] - lam[k].sum() + mu[k] @ rhs
        eig = np.linalg.eigvalsh(h)[0]
        if np.isfinite(lower[k]):
            assert eig > 0
            np.testing.assert_allclose(lower[k], c0 - g @ np.linalg.solve(h, g), rtol=1e-9, atol=1e-13)
            n_off += cost[k] - lower[k] > 1e-3 * cost[k]
        else:
            assert eig < 1e-9 * np.abs(h).max()
    assert n_off > 5 if where == "perturbed" else n_off == 0


@pytest.fixture(scope="module")
def hard_frames():
    """Scattered markers fitted by a 3-joint chain within wide bounds: bounds active,
    Hessians indefinite."""
    data = _scattered(120, 0.05, seed=3)
    chain = Chain.paper(Structure.at_sites((1, 3, 6), 9), rest_posture(9))
    lo, hi = _bounds(3, -30.0, 60.0)
    return data, chain, lo, hi, fit_chains([chain], data, lo, hi)[0].q


# --- planted data: everything certified -----------------------------------------------------


@pytest.mark.parametrize("missing", [False, True])
def test_planted_fit_is_certified_by_the_dual_check(planted, planted_data, missing):
    data = _with_missing(planted_data, 0.1, seed=5) if missing else planted_data
    lo, hi = _bounds(3, *RANGE_DEG)
    fit = fit_chains([planted.chain], data, lo, hi)[0]
    c = certify(planted.chain, data, fit.q, lo, hi, sdp=False)
    assert c.all_certified and np.all(c.method == cert.DUAL) and c.sdp_frames == 0
    np.testing.assert_allclose(c.cost_m2, _frame_costs(planted.chain, fit.q, data), rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(c.cost_m2.sum(), fit.sse_m2, rtol=1e-9)
    assert np.all(c.lower_m2 <= c.cost_m2 + _slack(c.cost_m2))
    assert c.max_gap_mm < 1e-6 and c.rms_gap_mm < 1e-7
    assert np.array_equal(c.n_samples, data.weights.sum(1).astype(int))
    # the same angles perturbed by 0.01 rad are not optimal, and the certificate says so
    rng = np.random.default_rng(0)
    off = certify(planted.chain, data, np.clip(fit.q + rng.normal(0, 0.01, fit.q.shape), lo, hi), lo, hi, sdp=False)
    assert off.n_certified < 0.05 * data.n_frames
    assert np.all(off.lower_m2 <= c.cost_m2 + _slack(c.cost_m2))  # still a valid bound on the optimum


@pytest.mark.parametrize("lo_deg,hi_deg", [(2.0, 8.0), (5.0, 10.0)])
def test_frames_at_active_bounds_are_certified(planted, planted_data, lo_deg, hi_deg):
    lo, hi = _bounds(3, lo_deg, hi_deg)
    fit = fit_chains([planted.chain], planted_data, lo, hi)[0]
    at_bound = np.isclose(fit.q, lo, atol=1e-12) | np.isclose(fit.q, hi, atol=1e-12)
    assert at_bound.any(1).mean() > 0.8 and at_bound.sum(1).max() >= 2
    c = certify(planted.chain, planted_data, fit.q, lo, hi)
    assert c.all_certified


def test_bounded_two_joint_lower_bound_never_beaten_by_a_grid(planted, planted_data):
    chain = Chain.paper(Structure.at_sites((0, 3), 9), planted.chain.shape)
    lo, hi = _bounds(2, 2.0, 8.0)
    frames = np.arange(0, planted_data.n_frames, 48)
    data = planted_data.subset(frames)
    fit = fit_chains([chain], data, lo, hi)[0]
    assert (np.isclose(fit.q, lo) | np.isclose(fit.q, hi)).any(1).mean() > 0.5
    c = certify(chain, data, fit.q, lo, hi)
    assert c.all_certified
    best = _global_optimum(chain, data, lo, hi, np.arange(data.n_frames), grid=301)
    assert np.all(c.lower_m2 <= best + _slack(best))
    np.testing.assert_allclose(c.cost_m2, best, rtol=1e-9, atol=1e-14)  # and the fit is the optimum


# --- adversarial data: the bound is always below the optimum ---------------------------------


@pytest.mark.parametrize("n,sites,bounds,sigma,missing,expect_open", [
    (2, (0, 4), FREE, 0.1, 0.0, True),
    (2, (0, 4), FREE, 0.2, 0.0, True),
    (2, (2, 5), (-90.0, 90.0), 0.1, 0.2, True),
    (2, (2, 5), (-30.0, 60.0), 0.05, 0.2, False),
    (3, (0, 3, 6), FREE, 0.05, 0.0, False),
    (3, (1, 3, 6), (-30.0, 60.0), 0.05, 0.1, True),
    (3, (0, 2, 5), (-3.0, 17.0), 0.1, 0.0, False),
])
def test_lower_bound_is_below_the_brute_force_optimum(n, sites, bounds, sigma, missing, expect_open):
    """Scattered markers (some missing), certified at the fit's angles and at
    angles reached from random starts (local minima, saddles): the bound never
    exceeds the optimum, inconclusive frames included."""
    data = _scattered(40 if n == 2 else 24, sigma, seed=10 * n + len(sites), missing=missing)
    chain = Chain.paper(Structure.at_sites(sites, 9), rest_posture(9))
    lo, hi = _free(n) if bounds is FREE else _bounds(n, *bounds)
    rng = np.random.default_rng(0)
    box = np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi)
    fit = fit_chains([chain], data, lo, hi)[0]
    poor = fit_chains([chain], data, lo, hi, start_q=rng.uniform(*box, (data.n_frames, n)))[0]
    best = _global_optimum(chain, data, lo, hi, np.arange(data.n_frames), grid=241 if n == 2 else 61)
    n_open = 0
    for q in (fit.q, poor.q):
        dual = certify(chain, data, q, lo, hi, sdp=False)
        full = certify(chain, data, q, lo, hi)
        for c in (dual, full):
            assert np.all(c.lower_m2 <= best + _slack(best))
            assert np.all(c.cost_m2 >= best - _slack(best))
        assert np.all(full.lower_m2 >= dual.lower_m2)
        ok = full.certified  # certified frames are optimal
        np.testing.assert_allclose(full.cost_m2[ok], best[ok], rtol=2e-6, atol=1e-12)
        assert np.all((full.method == cert.SDP) == ~dual.certified)  # the SDP took every open frame ...
        assert np.all(np.isfinite(full.lower_m2))  # ... and gave each a bound
        n_open += int((~dual.certified).sum())
    assert (n_open > 0) == expect_open


# --- a folded-back local minimum ------------------------------------------------------------


@pytest.fixture(scope="module")
def folded():
    """Frames of a 2-joint chain folded at its upper joint (115 deg); the first
    is also fitted from the mirrored fold, where Newton stops at a local
    minimum."""
    chain = Chain.paper(Structure.at_sites((0, 3), 9), rest_posture(9))
    rng = np.random.default_rng(1)
    q_true = np.array([[0.3, 2.0], [0.2, 1.9], [0.25, 0.3]])
    xy = forward(chain, q_true) + rng.normal(0.0, 0.001, (3, 9, 2))
    data = FitData(xy, np.zeros(3, int), ("x",))
    lo, hi = _free(2)
    start = q_true.copy()
    start[0] = (2.3, -2.3)  # the mirrored fold
    fit = fit_chains([chain], data, lo, hi, start_q=start)[0]
    return chain, data, lo, hi, fit.q


def _fd_grad_hess(chain: Chain, data: FitData, q: np.ndarray, h: float = 1e-4):
    n = q.shape[0]
    f = lambda x: _frame_costs(chain, x[None], data)[0]  # noqa: E731
    g, hess = np.zeros(n), np.zeros((n, n))
    for i in range(n):
        ei = np.eye(n)[i] * h
        g[i] = (f(q + ei) - f(q - ei)) / (2 * h)
        for j in range(n):
            ej = np.eye(n)[j] * h
            hess[i, j] = (f(q + ei + ej) - f(q + ei - ej) - f(q - ei + ej) + f(q - ei - ej)) / (4 * h * h)
    return g, hess


def test_folded_local_minimum_is_not_certified_and_repair_finds_the_optimum(folded):
    chain, data, lo, hi, q = folded
    one = data.subset(np.array([0]))
    best = _global_optimum(chain, data, lo, hi, np.arange(3), grid=361)
    cost = _frame_costs(chain, q, data)
    assert cost[0] > 1000 * best[0] and cost[0] > 1e-3  # clearly above the optimum
    np.testing.assert_allclose(cost[1:], best[1:], rtol=1e-9)
    g, hess = _fd_grad_hess(chain, one, q[0])
    assert np.abs(g).max() < 1e-7 and np.linalg.eigvalsh(hess)[0] > 1e-3  # a strict local minimum
    dual = certify(chain, data, q, lo, hi, sdp=False)
    assert not dual.certified[0] and dual.certified[1:].all()
    assert dual.method[0] == cert.NONE and np.isinf(dual.gap_m2[0]) and np.isinf(dual.max_gap_mm)
    c = certify(chain, data, q, lo, hi)
    assert c.method[0] == cert.SDP and not c.certified[0] and c.sdp_frames == 1
    assert c.lower_m2[0] < cost[0] - 1e-3 and c.gap_m2[0] > 0
    assert c.lower_m2[0] <= best[0] + _slack(best[0])
    assert np.all(np.isfinite(c.sdp_q[0])) and np.isnan(c.sdp_q[1:]).all()
    assert dual.sdp_q is None
    q_new, c_new = repair(chain, data, q, lo, hi, c)
    assert c_new.all_certified and c_new.method[0] == cert.DUAL
    np.testing.assert_allclose(c_new.cost_m2, best, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(_frame_costs(chain, q_new, data), best, rtol=1e-9, atol=1e-14)
    assert np.array_equal(q_new[1:], q[1:])  # certified frames are left alone
    assert np.all(np.abs(q_new) <= np.pi)


def test_repair_without_an_sdp_solution_uses_the_other_starts(folded):
    chain, data, lo, hi, q = folded
    c = certify(chain, data, q, lo, hi, sdp=False)
    assert c.sdp_q is None
    q_new, c_new = repair(chain, data, q, lo, hi, c)
    assert c_new.all_certified and c_new.cost_m2[0] < c.cost_m2[0] / 1000


# --- batching and reporting -----------------------------------------------------------------


def test_certify_many_equals_certify(planted, planted_data):
    data = _with_missing(planted_data.subset(np.arange(0, planted_data.n_frames, 4)), 0.1, seed=2)
    xy = data.xy.copy()
    xy[7] = np.nan  # a frame with nothing observed
    xy[8, 3:] = np.nan  # and one with only the lowest markers
    data = FitData(xy, data.trial_of_frame, data.trial_names)
    lo, hi = _bounds(3, *RANGE_DEG)
    chains = [Chain.paper(s, planted.chain.shape) for s in list(all_structures(9, 3))[::9]]
    chains.append(planted.chain)
    fits = fit_chains(chains, data, lo, hi)
    qs = [f.q for f in fits]
    many = certify_many(chains, data, qs, lo, hi, max_sdp_frames=5)
    assert len(many) == len(chains)
    for ch, q, m in zip(chains, qs, many):
        one = certify(ch, data, q, lo, hi, max_sdp_frames=5)
        # one batch of matrix products over all chains rounds like one per chain, to an ulp of const
        np.testing.assert_allclose(m.cost_m2, one.cost_m2, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(m.lower_m2, one.lower_m2, rtol=1e-9, atol=1e-14)
        assert np.array_equal(m.method, one.method) and np.array_equal(m.certified, one.certified)
        np.testing.assert_allclose(m.cost_m2, _frame_costs(ch, q, data), rtol=1e-9, atol=1e-14)
    assert many[-1].all_certified
    assert all(m.certified[7] and m.cost_m2[7] == 0 and m.n_samples[7] == 0 for m in many)
    assert all(m.certified[8] for m in many)


def test_sdp_cap_and_reported_gaps(hard_frames):
    data, chain, lo, hi, q = hard_frames
    dual = certify(chain, data, q, lo, hi, sdp=False)
    n_open = int((~dual.certified).sum())
    assert n_open > 3
    capped = certify(chain, data, q, lo, hi, max_sdp_frames=3)
    assert capped.sdp_frames == 3
    rest = ~dual.certified & (capped.method != cert.SDP)
    assert np.array_equal(capped.lower_m2[rest], dual.lower_m2[rest])
    assert np.all((capped.method[rest] == cert.NONE) == np.isinf(dual.lower_m2[rest]))
    # the SDP went to the frames with the largest gaps (the inconclusive ones first)
    assert np.all(dual.gap_m2[capped.method == cert.SDP].min() >= dual.gap_m2[rest].max())
    full = certify(chain, data, q, lo, hi)
    assert full.sdp_frames == n_open and np.all(np.isfinite(full.lower_m2))
    assert np.isfinite(full.max_gap_mm) and np.isfinite(full.rms_gap_mm)
    n = full.n_samples
    per = np.sqrt(full.cost_m2 / n) - np.sqrt(np.maximum(full.lower_m2, 0) / n)
    assert full.max_gap_mm == pytest.approx(per.max() * 1000)
    rms = np.sqrt(full.cost_m2.sum() / n.sum()) - np.sqrt(np.maximum(full.lower_m2, 0).sum() / n.sum())
    assert full.rms_gap_mm == pytest.approx(rms * 1000)
    assert full.n_certified == int(full.certified.sum()) and not full.all_certified


def test_certificate_tolerance_and_inputs():
    c = FrameCertificate(np.array([1e-5, 1e-5, 1e-5, 0.0]), np.array([1e-5 - 5e-12, 1e-5 - 2e-11, -np.inf, 0.0]),
                         np.array([0, 0, 2, 0], np.int8), np.array([9, 9, 9, 0]))
    assert c.certified.tolist() == [True, False, False, True]
    assert np.isinf(c.max_gap_mm) and np.isinf(c.rms_gap_mm) and c.sdp_frames == 0
    chain = Chain.paper(Structure.at_sites((0, 3), 9), rest_posture(9))
    data = _scattered(4, 0.01, seed=0)
    lo, hi = _bounds(2, -3.0, 17.0)
    with pytest.raises(ValueError, match="outside"):
        certify(chain, data, np.full((4, 2), 0.5), lo, hi)
    with pytest.raises(ValueError):
        certify_many([chain, Chain.paper(Structure.at_sites((0, 3, 6), 9), rest_posture(9))], data,
                     [np.zeros((4, 2)), np.zeros((4, 3))], lo, hi)


def test_sdp_relaxation_bound_on_its_own(folded):
    """The relaxation's own rigorous bound (from the solver's dual multipliers),
    before the dual check at its solution sharpens it: below the optimum, and
    within the solver's accuracy of it where the relaxation is tight (here:
    unbounded joints, also at the folded local minimum)."""
    chain, data, lo, hi, q = folded
    best = _global_optimum(chain, data, lo, hi, np.arange(3), grid=361)
    lo_c, hi_c, mid, half, bounded = cert._ccw_ranges(lo, hi, 2)
    bt = _coefficients([chain], data, lo_c, hi_c)
    u = -q
    cost, _ = cert._dual(bt, u, mid, half, bounded)
    relaxed, polished, cand = cert._sdp_frames(bt, np.arange(3), u, cost, lo_c, hi_c, mid, half, bounded)
    assert np.all(relaxed <= best + _slack(best)) and np.all(polished <= best + _slack(best))
    assert np.all(relaxed >= best - (cert.RTOL * best + cert.ATOL_M2))  # certifies on its own
    np.testing.assert_allclose(polished, best, rtol=1e-9, atol=1e-14)  # the dual check at the solution: sharp
    assert np.all(np.isfinite(cand))
    np.testing.assert_allclose(bt.energy(cand), best, rtol=1e-9, atol=1e-14)
