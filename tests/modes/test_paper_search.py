"""The structure search: planted truth, the reference posture, constraints,
the design rule and optimality against an independent solver."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from spinedesign.kinematics.chain import forward
from spinedesign.dimension.spine import check_design, violations
from spinedesign.modes.base import choose
from spinedesign.modes.paper.mode import make_design
from spinedesign.errors import InfeasibleError, SolverError
from spinedesign.study.fitdata import FitData
from spinedesign.study.settings import Constraints
from spinedesign.modes.paper.search import (SearchOptions, check_feasible, joint_spacing,
                                            max_feasible_joints, search_structures)
from spinedesign.study.fitdata import Group
from spinedesign.synthetic.planted import planted_chain

NAMES = tuple(f"M{i}" for i in range(9))


@pytest.fixture(scope="module")
def planted():
    pl = planted_chain(9, (0, 3, 6), noise_m=0.001, duration_s=4.0, seed=0)
    return pl, FitData(pl.xy, pl.trial_of_frame, pl.motions)


def rest_reference(pl, seconds: float = 0.5) -> np.ndarray:
    n = int(seconds * pl.rate_hz)
    return np.nanmean(np.concatenate([pl.xy[pl.trial_of_frame == k][:n] for k in range(len(pl.motions))]), axis=0)


@pytest.fixture(scope="module")
def result(planted):
    pl, data = planted
    opts = SearchOptions(Constraints(max_joints=4, min_link_m=0.1), tolerance=0.10)
    return search_structures([Group("S1", data, rest_reference(pl))], NAMES, opts)


def test_planted_structure_is_recovered(planted, result):
    pl, _ = planted
    floor = np.sqrt(((pl.xy - pl.clean) ** 2).sum(-1).mean())
    best3 = result.best[3]
    assert best3.structure.sites == (0, 3, 6)
    assert best3.fit.rms_m < 1.0 * floor
    assert result.best[2].fit.rms_m > 1.1 * best3.fit.rms_m
    # Adding a fourth joint buys less than the 10 % tolerance: the design has three.
    assert result.chosen.structure.sites == (0, 3, 6)


def test_mean_reference_costs_accuracy_and_picks_wrong_sites(planted, result):
    """The paper builds links from the mean posture; a bowing trial's mean is
    half-bowed, so the rigid copies cannot bend back to the real postures."""
    pl, data = planted
    mean = np.nanmean(pl.xy, axis=0)
    opts = SearchOptions(Constraints(max_joints=3, min_link_m=0.0))
    with_mean = search_structures([Group("S1", data, mean)], NAMES, opts)
    assert with_mean.best[3].fit.rms_m > 1.2 * result.best[3].fit.rms_m
    assert with_mean.best[3].structure.sites != (0, 3, 6)


def test_every_structure_is_scored_and_infeasible_ones_are_flagged(result):
    assert len(result.scores) == 8 + 28 + 56 + 70
    reference = result.reference
    for s in result.scores:
        spacing = joint_spacing(reference, s.structure.sites)
        assert s.feasible == (spacing >= 0.1 - 1e-12)
    for n, best in result.best.items():
        assert best.feasible
        pool = [s for s in result.scores if s.n_joints == n and s.feasible]
        assert best.fit.sse_m2 == min(s.fit.sse_m2 for s in pool)


@pytest.mark.slow
def test_reported_optima_are_not_beaten_by_restarts(planted, result):
    """Independent check: scipy least_squares from random starts within the
    bounds never finds a lower per-frame cost for the best structures."""
    _, data = planted
    rng = np.random.default_rng(1)
    frames = rng.choice(data.n_frames, size=40, replace=False)
    opts = result.options
    for n, score in result.best.items():
        fit = score.fit.parts[0]
        ours = ((forward(fit.chain, fit.q[frames]) - data.xy[frames]) ** 2).sum((1, 2))
        lo, hi = opts.constraints.joint_bounds(n)
        for k, t in enumerate(frames):
            target = data.xy[t].ravel()

            def residual(q):
                return forward(fit.chain, q[None])[0].ravel() - target

            for _ in range(3):
                x0 = rng.uniform(lo, hi)
                sol = least_squares(residual, x0, bounds=(lo, hi), xtol=1e-14, ftol=1e-14, gtol=1e-14)
                assert 2 * sol.cost >= ours[k] * (1 - 1e-9) - 1e-15, (score.label, t)
    assert all(s.verified for s in result.best.values())


def test_max_feasible_joints_and_the_infeasible_message():
    ref = np.c_[np.zeros(9), np.linspace(0, 0.45, 9)]  # 45 cm back, 56 mm apart
    assert max_feasible_joints(ref, 0.1) == 4  # sites 0, 2, 4, 6 are 112 mm apart
    assert max_feasible_joints(ref, 0.0) == 8
    with pytest.raises(InfeasibleError, match="at most 4"):
        check_feasible(ref, NAMES, SearchOptions(Constraints(max_joints=8, min_link_m=0.1)))
    with pytest.raises(InfeasibleError, match="joint sites"):
        check_feasible(ref, NAMES, SearchOptions(Constraints(max_joints=9, min_link_m=0.0)))
    assert check_feasible(ref, NAMES, SearchOptions(Constraints(max_joints=4, min_link_m=0.1))) == 4


def test_choose_rule(result):
    best = result.best
    top = best[max(best)].fit.rms_m
    # With 100 mm links no 4-joint structure holds the planted one, so 3 joints beat 4 outright.
    assert choose(best, 0.0, lambda s: s.fit.mse_m2).n_joints == min(n for n in best if best[n].fit.rms_m <= top) == 3
    assert choose(best, 100.0, lambda s: s.fit.mse_m2).n_joints == 1


def test_design_is_checked_against_its_constraints(planted, result):
    pl, _ = planted
    opts = result.options
    reference = result.reference
    c = opts.constraints
    design = make_design(result.chosen, NAMES, reference, (c.joint_lo_rad, c.joint_hi_rad), c.min_link_m)
    check_design(design)
    assert [j.name for j in design.joints] == ["M0", "M3", "M6"]
    lengths = [link.length_m for link in design.links if link.name == "link"]
    assert np.allclose(lengths, np.linalg.norm(np.diff(reference[[0, 3, 6]], axis=0), axis=1))
    assert sum(len(link.markers) for link in design.links) == 9
    # A tighter rule than the fit used must be caught before anything is written.
    tight = make_design(result.chosen, NAMES, reference, (0.0, 0.1), 0.2)
    problems = violations(tight)
    assert any("leave the allowed" in p for p in problems)
    assert any("shorter than the minimum" in p for p in problems)
    with pytest.raises(SolverError):
        check_design(tight)


def test_ties_go_to_the_lowest_sites():
    """Two identical markers make two structures tie exactly; the first listed wins."""
    pl = planted_chain(9, (0, 3, 6), noise_m=0.0005, duration_s=2.0, seed=4)
    xy = pl.xy.copy()
    xy[:, 8] = xy[:, 7]  # the top two markers coincide
    ref = rest_reference(pl)
    ref[8] = ref[7]
    data = FitData(xy, pl.trial_of_frame, pl.motions)
    res = search_structures([Group("S1", data, ref)], NAMES, SearchOptions(Constraints(max_joints=1, min_link_m=0.0)))
    one = sorted((s for s in res.scores), key=lambda s: s.structure.sites)
    assert res.best[1].structure.sites == min((s.structure.sites for s in one
                                               if np.isclose(s.fit.sse_m2, res.best[1].fit.sse_m2, rtol=1e-12)))
