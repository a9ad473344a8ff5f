"""The design search's lower bounds: valid against fits and exact rigid
optima, tight on rigid data, and the time-limited search's proven gap."""

from __future__ import annotations

from itertools import combinations

import numpy as np
import pytest

from spinedesign.kinematics.chain import Structure
from spinedesign.modes.design.fit import DesignOptions, feasible_link_pairs, fit_design, link_feasible
from spinedesign.modes.design.search import DesignSearchOptions, GroupBounds, search_designs
from spinedesign.study.fitdata import FitData
from spinedesign.synthetic.planted import planted_chain


@pytest.fixture(scope="module")
def planted():
    pl = planted_chain(9, (0, 3, 6), depth_m=0.04, along=0.5, noise_m=0.001, duration_s=2.0, seed=1)
    return pl, FitData(pl.xy, pl.trial_of_frame, pl.motions)


def _data(z: np.ndarray) -> FitData:
    """FitData of complex marker tracks z (T, M), one trial."""
    xy = np.stack([z.real, z.imag], axis=-1)
    return FitData(xy, np.zeros(len(z), dtype=int), ("t",))


def _rigid_cost(z: np.ndarray, rng: np.random.Generator, starts: int = 20) -> float:
    """The lowest free-rigid-body error found by alternation from many starts
    (an upper bound on the true optimum, which every lower bound must stay under)."""
    zc = z - z.mean(1, keepdims=True)
    best = np.inf
    for _ in range(starts):
        a = np.exp(1j * rng.uniform(0, 2 * np.pi, len(z)))
        for _ in range(200):
            w = (np.conj(a)[:, None] * zc).mean(0)
            p = zc @ np.conj(w)
            a = p / np.maximum(np.abs(p), 1e-300)
        w = (np.conj(a)[:, None] * zc).mean(0)
        best = min(best, float((np.abs(zc - a[:, None] * w) ** 2).sum()))
    return best


@pytest.mark.parametrize("seed", range(6))
def test_rigid_bounds_stay_below_the_rigid_optimum(seed):
    rng = np.random.default_rng(seed)
    t, m = 60, int(rng.integers(2, 6))
    shape = rng.normal(0, 0.05, m) + 1j * rng.normal(0, 0.05, m)
    noise = [0.0005, 0.005, 0.05][seed % 3]  # up to noise as large as the body
    z = (np.exp(1j * rng.uniform(-1, 1, t))[:, None] * shape + rng.normal(0, 0.1, (t, 1))
         + noise * (rng.normal(size=(t, m)) + 1j * rng.normal(size=(t, m))))
    b = GroupBounds(_data(z))
    cost = _rigid_cost(z, rng)
    assert b.rigid(0, m) <= cost * (1 + 1e-9) + 1e-15
    assert b.rigid_exact(0, m) <= cost * (1 + 1e-9) + 1e-15
    if noise == 0.0005:  # nearly rigid: the tight tier is nearly the optimum, the cheap one is not as close
        assert b.rigid_exact(0, m) >= 0.97 * cost
        assert b.rigid_exact(0, m) >= b.rigid(0, m)


def test_tight_tier_removes_the_scale():
    """A rigid body whose only error is in its size: the scaled relaxation
    absorbs it (bound 0), the true rotation cannot."""
    rng = np.random.default_rng(3)
    t = 200
    shape = np.array([0.0, 0.05, 0.1 + 0.02j])
    scale = 1 + 0.05 * rng.normal(size=t)
    z = np.exp(1j * rng.uniform(-1, 1, t))[:, None] * shape * scale[:, None]
    b = GroupBounds(_data(z))
    cost = _rigid_cost(z, rng, starts=3)
    assert b.rigid(0, 3) == pytest.approx(0.0, abs=1e-12)
    assert b.rigid_exact(0, 3) == pytest.approx(cost, rel=1e-3)


def test_pivot_bound_stays_below_a_pivoting_fit():
    """One link about a fixed point: the pivot bound is at most the error of
    the true pivot, shape and angles (a feasible point of the chain)."""
    rng = np.random.default_rng(4)
    t = 300
    shape = np.array([0.02 + 0.05j, 0.0 + 0.1j, 0.01 + 0.15j])
    a = np.exp(1j * rng.uniform(-0.5, 0.5, t))
    z = 0.3 + a[:, None] * shape + 0.001 * (rng.normal(size=(t, 3)) + 1j * rng.normal(size=(t, 3)))
    b = GroupBounds(_data(z))
    truth = float((np.abs(z - 0.3 - a[:, None] * shape) ** 2).sum())
    assert b.pivot(0, 3) <= truth
    assert b.pivot(0, 3) > b.rigid(0, 3)  # the fixed point is worth something


def test_bounds_stay_below_every_design_fit(planted):
    pl, data = planted
    b = GroupBounds(data)
    for starts in [(1, 4, 7), (2, 5), (1, 3, 5, 7), (4,), (1, 2, 6, 8)]:
        s = Structure(9, starts)
        fit = fit_design(s, data, pl.chain.shape, DesignOptions())
        assert b.structure(s) <= b.structure(s, tight=True) <= fit.sse_m2


def test_cheap_tier_for_all_structures_equals_one_at_a_time(planted):
    _, data = planted
    b = GroupBounds(data)
    starts = np.array(list(combinations(range(1, 9), 3)))
    many = b.cheap(starts, 9)
    one = [b.structure(Structure(9, tuple(int(g) for g in row))) for row in starts]
    assert np.allclose(many, one, rtol=1e-12, atol=0)


def test_pair_table_matches_link_feasible(planted):
    pl, _ = planted
    opts = DesignOptions()
    ok = feasible_link_pairs(pl.chain.shape, opts)
    for starts in combinations(range(1, 9), 3):
        s = Structure(9, starts)
        assert link_feasible(s, pl.chain.shape, opts) == all(ok[a, b] for a, b in zip(starts, starts[1:]))


@pytest.mark.slow
def test_time_limit_reports_a_proven_gap(planted):
    pl, data = planted
    owner = np.zeros(data.n_frames, int)
    full = search_designs(data, owner, ("s",), pl.chain.shape, pl.names, DesignSearchOptions(max_joints=3))
    cut = search_designs(data, owner, ("s",), pl.chain.shape, pl.names,
                         DesignSearchOptions(max_joints=3, time_limit_s=1e-6))
    assert full.exact and not cut.exact
    gaps = cut.gaps()
    for n, g in gaps.items():
        assert cut.n_fitted >= 1 and g["gap_rel"] >= 0
        # the proven lower bound is below the true best of that count (from the finished search)
        assert g["bound_rms_mm"] <= full.best[n].fit.rms_m * 1000 * (1 + 1e-9)
        assert g["best_rms_mm"] >= full.best[n].fit.rms_m * 1000 * (1 - 1e-9)
    assert any(g["unsettled"] > 0 for g in gaps.values())
    assert all(g["gap_mm"] == 0 and g["unsettled"] == 0 for g in full.gaps().values())


@pytest.mark.slow
@pytest.mark.parametrize("m, sites, spacing, frames", [(9, (0, 3, 6), 0.055, 1500),
                                                       (50, (4, 17, 29, 41), 0.0095, 600)])
def test_planted_chain_found_exactly_and_certified(m, sites, spacing, frames):
    """9 and 50 markers (211,876 structures of <= 4 joints): the planted
    structure is found, nothing is left unsettled, every bounded-out structure
    is proven worse, and every frame of every reported fit is certified.
    (25 markers: tests/modes/test_design_mode.py.)"""
    pl = planted_chain(m, sites, spacing_m=spacing, depth_m=0.04, along=0.5, noise_m=0.001, n_frames=frames, seed=0)
    data = FitData(pl.xy, pl.trial_of_frame, pl.motions)
    res = search_designs(data, np.zeros(data.n_frames, int), ("s",), pl.chain.shape, pl.names,
                         DesignSearchOptions(max_joints=4))
    assert res.exact
    assert res.best[len(sites)].structure == Structure.at_sites(sites, m)
    for s in res.scores:
        if s.status == "bounded out":
            assert s.bound_m2 > res.best[s.n_joints].key_m2
    for best in res.best.values():
        assert best.certificate is not None and best.certificate.all_certified
        assert best.certificate.frames == frames
    if m == 50:
        assert sum(s.n_joints == 4 for s in res.scores) == 211876 and res.n_fitted < 100


def test_average_ranks_and_spearman_match_scipy():
    from scipy import stats

    from spinedesign.modes.base import average_ranks, subject_correlation

    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.integers(0, 5, 30).astype(float)  # many ties
        b = rng.normal(size=30)
        np.testing.assert_allclose(average_ranks(a), stats.rankdata(a))
        out = subject_correlation(["x", "y"], [{"x": u, "y": v} for u, v in zip(a, b)])
        assert out["spearman"] == pytest.approx(stats.spearmanr(a, b).statistic, abs=1e-12)
        assert out["pearson"] == pytest.approx(stats.pearsonr(a, b).statistic, abs=1e-12)
