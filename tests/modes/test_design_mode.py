"""Design mode: the whole-trajectory fit, its constraints and the exact search."""

from __future__ import annotations

import json

import numpy as np
import pytest

from spinedesign.study.settings import Constraints
from spinedesign.kinematics.chain import Structure
from spinedesign.modes.design.fit import (Bands, DesignOptions, _Model, dense_qp,
                                          design_violations_of_centres, feasible_centres, fit_design,
                                          frame_residual, start_chain)
from spinedesign.modes.design.search import DesignSearchOptions, GroupBounds, search_designs
from spinedesign.kinematics.angles import fit_chains
from spinedesign.study.fitdata import FitData
from spinedesign.synthetic.planted import planted_chain


@pytest.fixture(scope="module")
def deep():
    """A planted 3-joint chain whose joints sit between markers, 40 mm deep."""
    pl = planted_chain(9, (0, 3, 6), depth_m=0.04, along=0.5, noise_m=0.001, duration_s=2.0, seed=1)
    return pl, FitData(pl.xy, pl.trial_of_frame, pl.motions)


def _truth_rms(pl) -> float:
    return float(np.sqrt(((pl.xy - pl.clean) ** 2).sum(-1).mean()))


def test_kernel_derivatives_match_finite_differences(deep):
    """The compiled blocks (exact Hessian and gradient of 1/2|e|^2) against
    central differences of the CasADi residual."""
    pl, data = deep
    s = Structure(9, (1, 4, 7))
    sub = data.subset(np.arange(0, 40))
    model = _Model(s, sub, pl.chain.shape, DesignOptions())
    theta = np.r_[pl.chain.centres.ravel() + 0.003, pl.chain.shape.ravel()]
    q = pl.q[:40] + 0.01
    out = model.kernel(np.vstack([q, np.zeros((model.y_rows.shape[0] - 40, 3))]), theta, model.y_rows,
                       model.w_rows)[0][:40]
    res = frame_residual(s)
    t = 7
    y, w = model.y_rows[t], model.w_rows[t]

    def half(x):
        return 0.5 * float(np.sum(np.asarray(res(x[:3], x[3:], y, w)) ** 2))

    x0 = np.r_[q[t], theta]
    h = 1e-5
    grad = np.array([(half(x0 + h * e) - half(x0 - h * e)) / (2 * h) for e in np.eye(len(x0))])
    n, p = 3, model.p
    g_q = out[t, n * n:n * n + n * (p + 1)].reshape(p + 1, n)[-1]  # last column of [H_qt g_q]
    np.testing.assert_allclose(g_q, grad[:3], atol=1e-8)
    g_theta = out[t, -p:]  # the last block
    np.testing.assert_allclose(g_theta, grad[3:], atol=1e-8)
    h_qq = out[t, :n * n].reshape(n, n)
    fd = np.array([[(half(x0 + h * (ei + ej)) - half(x0 + h * (ei - ej)) - half(x0 - h * (ei - ej))
                     + half(x0 - h * (ei + ej))) / (4 * h * h) for ej in np.eye(len(x0))[:n]]
                   for ei in np.eye(len(x0))[:n]])
    np.testing.assert_allclose(h_qq, fd, rtol=1e-4, atol=1e-7)


def test_dense_qp_matches_vertex_enumeration():
    rng = np.random.default_rng(3)
    for _ in range(20):
        m = rng.normal(size=(4, 4))
        h = m @ m.T + 0.1 * np.eye(4)
        g = rng.normal(size=4)
        a = rng.normal(size=(6, 4))
        b = -rng.uniform(0, 1, size=6)
        x, lam = dense_qp(h, g, a, b)
        assert np.all(a @ x - b >= -1e-10)
        assert np.all(lam >= -1e-12)
        grad = h @ x + g
        np.testing.assert_allclose(grad, a.T @ lam, atol=1e-8)  # KKT stationarity
        assert abs(lam @ (a @ x - b)) < 1e-9  # complementarity


def test_design_recovers_deep_centres_where_paper_cannot(deep):
    pl, data = deep
    s = Structure(9, (1, 4, 7))
    fit = fit_design(s, data, pl.chain.shape, DesignOptions())
    assert fit.converged
    err = np.linalg.norm(fit.chain.centres - pl.chain.centres, axis=1)
    assert err.max() < 3e-3, err
    floor = _truth_rms(pl)
    assert fit.rms_m < floor * 1.001
    paper = fit_chains([Chain_paper(s, pl.chain.shape)], data, np.full(3, -0.0524), np.full(3, 0.2967))[0]
    assert paper.rms_m > 2 * floor
    assert not design_violations_of_centres(s, pl.chain.shape, DesignOptions(), fit.chain.centres)
    assert np.all(fit.q >= DesignOptions().joint_lo_rad - 1e-12) and np.all(fit.q <= DesignOptions().joint_hi_rad + 1e-12)


def Chain_paper(structure, reference):
    from spinedesign.kinematics.chain import Chain
    return Chain.paper(structure, reference)


def test_schur_solver_agrees_with_ipopt_on_the_casadi_statement(deep):
    pl, data = deep
    sub = data.subset(np.arange(0, data.n_frames, 4))
    s = Structure(9, (1, 4, 7))
    a = fit_design(s, sub, pl.chain.shape, DesignOptions())
    b = fit_design(s, sub, pl.chain.shape, DesignOptions(solver="ipopt"))
    assert b.status == "converged"
    assert abs(a.sse_m2 - b.sse_m2) <= 1e-6 * b.sse_m2
    np.testing.assert_allclose(a.chain.centres, b.chain.centres, atol=1e-5)


@pytest.mark.parametrize("smooth", [0.0, 1.0])
def test_assembled_lagrangian_hessian_equals_casadi_hessian(smooth):
    import casadi as ca

    from spinedesign.modes.design.fit import casadi_problem

    pl = planted_chain(9, (0, 3, 6), depth_m=0.04, along=0.5, duration_s=0.2, seed=1)
    data = FitData(pl.xy, pl.trial_of_frame, pl.motions)
    nlp, bounds, _ = casadi_problem(Structure(9, (1, 4, 7)), data, pl.chain.shape, DesignOptions(smooth_weight=smooth))
    assembled = nlp.pop("hess_lag")
    lam_f, lam_g = ca.MX.sym("lf"), ca.MX.sym("lg", nlp["g"].numel())
    lag = lam_f * nlp["f"] + ca.dot(lam_g, nlp["g"])
    auto = ca.Function("h", [nlp["x"], nlp["p"], lam_f, lam_g], [ca.triu(ca.hessian(lag, nlp["x"])[0])])
    rng = np.random.default_rng(0)
    x, lg = rng.normal(size=nlp["x"].numel()) * 0.05, rng.normal(size=nlp["g"].numel())
    a = np.asarray(ca.densify(auto(x, bounds["p"], 0.7, lg)))
    b = np.asarray(ca.densify(assembled(x, bounds["p"], 0.7, lg)))
    np.testing.assert_allclose(b, a, atol=1e-9 * np.abs(a).max())


@pytest.mark.slow
def test_worst_trial_objective_lowers_the_worst_trial(deep):
    pl, data = deep
    s = Structure(9, (1, 5))  # a wrong structure: the trials' errors differ
    plain = fit_design(s, data, pl.chain.shape, DesignOptions())
    robust = fit_design(s, data, pl.chain.shape, DesignOptions(objective="worst_trial"))
    assert robust.converged
    assert robust.trial_rms_m.max() < 0.95 * plain.trial_rms_m.max()
    assert robust.rms_m >= plain.rms_m * (1 - 1e-9)  # the sum is what the plain fit minimises
    assert not design_violations_of_centres(s, pl.chain.shape, DesignOptions(), robust.chain.centres)


def test_min_link_is_met_when_active(deep):
    pl, data = deep
    opts = DesignOptions(Constraints(min_link_m=0.17))  # the planted joints are 165 mm apart
    s = Structure(9, (1, 4, 7))
    fit = fit_design(s, data, pl.chain.shape, opts)
    gaps = np.linalg.norm(np.diff(fit.chain.centres, axis=0), axis=1)
    assert gaps.min() >= 0.17 - 1e-9
    assert any("min link" in a for a in fit.active_constraints)


def test_max_speed_and_smoothness_use_ipopt_and_hold(deep):
    pl, data = deep
    sub = data.subset(np.arange(0, data.n_frames, 3))
    s = Structure(9, (1, 4, 7))
    limit = np.deg2rad(20.0)
    fit = fit_design(s, sub, pl.chain.shape, DesignOptions(Constraints(max_speed_rad_s=limit)), rate_hz=40.0)
    same = sub.trial_of_frame[1:] == sub.trial_of_frame[:-1]
    assert fit.solver == "ipopt"
    assert (np.abs(np.diff(fit.q, axis=0))[same] * 40.0).max() <= limit * (1 + 1e-6)
    plain = fit_design(s, sub, pl.chain.shape, DesignOptions())
    smooth = fit_design(s, sub, pl.chain.shape, DesignOptions(smooth_weight=1.0))
    rough = lambda f: float(np.sum(np.diff(f.q, axis=0)[same] ** 2))  # noqa: E731
    assert smooth.status == "converged" and rough(smooth) < rough(plain)


def test_feasible_placement_and_bands():
    pl = planted_chain(9, (0, 3, 6), duration_s=0.5)
    rest = pl.chain.shape
    s = Structure(9, (1, 2, 3))  # bands 55 mm apart, 10 mm deep: no two centres 100 mm apart
    shallow = DesignOptions(Constraints(max_depth_m=0.01))
    assert feasible_centres(s, rest, shallow, start_chain(s, rest, shallow, 0.5, 0.5).centres) is None
    opts = DesignOptions()
    s = Structure(9, (1, 3, 5))
    c = feasible_centres(s, rest, opts, start_chain(s, rest, opts, 0.5, 0.5).centres)
    assert c is not None and not design_violations_of_centres(s, rest, opts, c)
    along, depth = Bands.of(s, rest, 0.08).local(c)
    assert np.all(depth >= -1e-12) and np.all(depth <= 0.08 + 1e-12)


@pytest.mark.slow
def test_procrustes_bound_is_below_every_fit(deep):
    pl, data = deep
    bounds = GroupBounds(data)
    for starts in [(1, 4, 7), (2, 5), (1, 3, 5, 7), (4,)]:
        s = Structure(9, starts)
        fit = fit_design(s, data, pl.chain.shape, DesignOptions())
        assert bounds.structure(s) <= fit.sse_m2


@pytest.mark.slow
def test_search_equals_exhaustive_enumeration():
    pl = planted_chain(7, (0, 3), depth_m=0.03, along=0.5, noise_m=0.001, duration_s=1.0, seed=2)
    data = FitData(pl.xy, pl.trial_of_frame, pl.motions)
    owner = np.zeros(data.n_frames, int)
    opts = DesignSearchOptions(max_joints=3, design=DesignOptions(Constraints(min_link_m=0.08)))
    fast = search_designs(data, owner, ("s",), pl.chain.shape, pl.names, opts)
    full = search_designs(data, owner, ("s",), pl.chain.shape, pl.names, DesignSearchOptions(
        max_joints=3, design=DesignOptions(Constraints(min_link_m=0.08)), exhaustive=True))
    assert fast.n_fitted < full.n_fitted
    for n in full.best:
        assert fast.best[n].structure == full.best[n].structure
        assert fast.best[n].sse_m2 == pytest.approx(full.best[n].sse_m2, rel=1e-9)
    assert fast.best[2].structure.starts == (1, 4)
    # every structure the bounds excluded is truly worse than the best
    by = {s.structure: s for s in full.scores}
    for s in fast.scores:
        if s.status == "bounded out":
            assert by[s.structure].sse_m2 > fast.best[s.n_joints].sse_m2


@pytest.mark.slow
def test_missing_data_keeps_structure_and_error(deep):
    pl, data = deep
    rng = np.random.default_rng(5)
    xy = pl.xy.copy()
    xy[rng.random(xy.shape[:2]) < 0.10] = np.nan
    xy[300:300 + 180, 5] = np.nan  # a 1.5 s hole at 120 Hz in one marker
    holey = FitData(xy, pl.trial_of_frame, pl.motions)
    owner = np.zeros(data.n_frames, int)
    opts = DesignSearchOptions(max_joints=3)
    a = search_designs(data, owner, ("s",), pl.chain.shape, pl.names, opts)
    b = search_designs(holey, owner, ("s",), pl.chain.shape, pl.names, opts)
    assert b.best[3].structure == a.best[3].structure == Structure(9, (1, 4, 7))
    assert b.best[3].fit.rms_m == pytest.approx(a.best[3].fit.rms_m, rel=0.10)


@pytest.mark.slow
def test_verify_finds_no_better_restart(deep):
    pl, data = deep
    sub = data.subset(np.arange(0, data.n_frames, 2))
    res = search_designs(sub, np.zeros(sub.n_frames, int), ("s",), pl.chain.shape, pl.names,
                         DesignSearchOptions(max_joints=2, verify=True, n_verify_starts=2))
    for score in res.best.values():
        assert score.verification is not None
        assert score.verification.gap <= 1e-6


@pytest.mark.slow
def test_25_markers_find_the_planted_four_joints():
    pl = planted_chain(25, (2, 8, 14, 20), spacing_m=0.019, depth_m=0.04, along=0.5, noise_m=0.001,
                       n_frames=2000, seed=0)
    data = FitData(pl.xy, pl.trial_of_frame, pl.motions)
    res = search_designs(data, np.zeros(data.n_frames, int), ("s",), pl.chain.shape, pl.names,
                         DesignSearchOptions(max_joints=4))
    assert res.best[4].structure == Structure(25, (3, 9, 15, 21))
    assert len(res.scores) == 12950
    assert res.exact and not any(s.status == "unsettled" for s in res.scores)
    assert res.n_fitted < 200  # of 5,133 feasible: the tight bound excludes the rest
    assert all(b.certificate.all_certified for b in res.best.values())
    for s in res.scores:  # every structure left out is proven worse than its count's best
        if s.status == "bounded out":
            assert s.bound_m2 > res.best[s.n_joints].key_m2


@pytest.mark.slow
def test_cli_design_mode_outputs_and_joints(tmp_path, capsys):
    import pandas as pd

    from spinedesign.cli import main

    out = tmp_path / "r"
    code = main(["optimize", "--joints", "SACR+T12", "--out", str(out)])
    _, err = capsys.readouterr()
    assert code == 0, err
    d = json.loads((out / "design.json").read_text())
    for key in ("joints", "centres_mm", "link_lengths_mm", "range_needed_deg", "range_allowed_deg", "rms_mm",
                "active_constraints", "solver"):
        assert key in d
    assert d["mode"] == "design" and d["joints"] == ["SACR", "T12"]
    assert len(d["centres_mm"]) == 2 and len(d["link_lengths_mm"]) == 1
    assert d["link_lengths_mm"][0] >= 100.0 - 1e-6
    lo, hi = d["range_allowed_deg"][0]
    assert all(lo - 1e-6 <= a <= b <= hi + 1e-6 for a, b in d["range_needed_deg"])
    table = pd.read_csv(out / "structures.csv")
    assert set(table["status"]) == {"fitted"}
    bad = tmp_path / "x"
    code = main(["optimize", "--joints", "SACR+NOPE", "--out", str(bad)])
    _, err = capsys.readouterr()
    assert code == 2 and "NOPE" in err and "Traceback" not in err
    assert not bad.exists()


@pytest.mark.slow
def test_cli_verify_and_per_subject(tmp_path, capsys):
    from spinedesign.cli import main

    out = tmp_path / "v"
    code = main(["optimize", "--joints", "SACR+T12", "--verify", "--per-subject", "--out", str(out)])
    _, err = capsys.readouterr()
    assert code == 0, err
    d = json.loads((out / "design.json").read_text())
    assert d["verification"]["starts"] == 6 and d["verification"]["gap_pct"] <= 1e-4
    assert set(d["per_subject"]) == {"S1", "S2"}
    assert all(len(v["centres_mm"]) == 2 for v in d["per_subject"].values())
    code = main(["optimize", "--joints", "SACR+T12", "--mode", "paper", "--out", str(tmp_path / "p")])
    _, err = capsys.readouterr()
    assert code == 2 and "--mode design" in err


@pytest.mark.slow
def test_joints_on_marker_sites_tie_and_the_documented_rule_picks_the_paper_structure():
    """Joints exactly on markers 0, 3 and 6: the marker on a joint fits equally
    well on either link, so neighbouring structures tie; the tie goes to the
    largest starts (the paper's convention) and the tie is reported."""
    pl = planted_chain(9, (0, 3, 6), noise_m=0.001, duration_s=1.0, seed=4)
    data = FitData(pl.xy, pl.trial_of_frame, pl.motions)
    res = search_designs(data, np.zeros(data.n_frames, int), ("s",), pl.chain.shape, pl.names,
                         DesignSearchOptions(max_joints=3))
    best = res.best[3]
    assert best.structure == Structure(9, (1, 4, 7))
    assert best.tied_with  # e.g. M0+M2+M6: marker 3 on the upper link instead
    err = np.linalg.norm(best.fit.chain.centres - pl.chain.centres, axis=1)
    assert err.max() < 3e-3
    assert best.fit.rms_m < _truth_rms(pl) * 1.001


def test_same_input_same_output(deep):
    pl, data = deep
    s = Structure(9, (1, 4, 7))
    a = fit_design(s, data, pl.chain.shape, DesignOptions())
    b = fit_design(s, data, pl.chain.shape, DesignOptions())
    assert a.sse_m2 == b.sse_m2
    np.testing.assert_array_equal(a.chain.centres, b.chain.centres)
    np.testing.assert_array_equal(a.q, b.q)
