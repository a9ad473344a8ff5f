"""The 3D search: equal to exhaustive enumeration on a small case, planted
sites and axis sets recovered, and no restart beats the reported fit."""

from itertools import combinations, product

import numpy as np
import pytest

from spinedesign.kinematics.chain import Structure
from spinedesign.kinematics.spatial import SpatialStructure
from spinedesign.modes.spatial.fit import SpatialData, fit_spatial
from spinedesign.modes.spatial.search import SpatialSearchOptions, axis_subsets, feasible, search_spatial
from spinedesign.modes.spatial.statement import SpatialOptions
from spinedesign.study.settings import Constraints
from spinedesign.synthetic.planted3d import planted_chain3d


def _data(d):
    return SpatialData(d.xyz, d.trial_of_frame, d.motions)


def _key(fit):
    return fit.rms_dof_m ** 2


def test_search_equals_exhaustive_enumeration_on_a_small_case():
    d = planted_chain3d(n_markers=6, sites=(0, 3), axes=(("flexion",), ("flexion", "twist")), seed=5,
                        seconds_per_motion=3.0, motions=("bow", "look_behind", "side_bend"))
    d = type(d)(**{**d.__dict__, "xyz": d.xyz[::3], "trial_of_frame": d.trial_of_frame[::3]})
    names = d.names[:6]
    rest = d.chain.shape
    offered = ("flexion", "twist")
    opts = SpatialSearchOptions(SpatialOptions(Constraints(min_link_m=0.1)), max_joints=2, axes=offered,
                                tolerance=0.03, restarts=0)
    result = search_spatial(_data(d), rest, names, (), opts)

    every = {}
    for n in (1, 2):
        for starts in combinations(range(1, 6), n):
            s = Structure(6, starts)
            if not feasible(s, rest, opts.fit):
                continue
            for axes in product(axis_subsets(offered), repeat=n):
                st = SpatialStructure(s, axes)
                every[st.label(names)] = (st, fit_spatial(st, _data(d), rest, opts.fit))
    full = {lab: v for lab, v in every.items() if all(len(a) == 2 for a in v[0].axes)}
    best_full = {n: min((v for v in full.values() if v[0].n_joints == n), key=lambda v: _key(v[1])) for n in (1, 2)}
    tau = _key(best_full[2][1]) * 1.03 ** 2
    n_chosen = min(n for n in (1, 2) if _key(best_full[n][1]) <= tau)
    sites = best_full[n_chosen][0].structure
    within = [v for v in every.values() if v[0].structure == sites and _key(v[1]) <= tau]
    fewest = min(v[0].n_axes for v in within)
    expected = min((v for v in within if v[0].n_axes == fewest), key=lambda v: _key(v[1]))
    assert result.chosen.label == expected[0].label(names)
    assert result.chosen.fit.sse_m2 == pytest.approx(expected[1].sse_m2, rel=1e-6)
    for k, s in result.best_axes.items():  # exact at and above the chosen count, over the chosen sites
        if result.exact_axes(k) and s.structure.structure == sites:
            cands = [v for v in every.values() if v[0].structure == sites and v[0].n_axes == k]
            assert _key(s.fit) <= min(_key(v[1]) for v in cands) * (1 + 1e-6)
    for n, s in result.best.items():  # every-axis sites per count, by branch and bound
        assert _key(s.fit) <= _key(best_full[n][1]) * (1 + 1e-6)


@pytest.mark.slow
def test_planted_sites_and_axes_are_recovered_with_paired_markers():
    d = planted_chain3d(n_markers=9, sites=(0, 3, 6), attach=True, seed=0, seconds_per_motion=3.0)
    names = d.names[:9]
    opts = SpatialSearchOptions(SpatialOptions(Constraints()), max_joints=3, tolerance=0.03)
    result = search_spatial(_data(d), d.chain.shape, names, d.chain.structure.owners, opts)
    truth = d.chain.structure
    assert result.chosen.label == truth.label(names)
    assert result.chosen.structure.axes[0] == ("flexion", "lateral")  # planted without twist, found without
    assert np.abs(result.chosen.fit.chain.centres - d.chain.centres).max() < 0.005
    assert result.chosen.fit.rms_dof_m == pytest.approx(d.noise_m * np.sqrt(3), rel=0.05)  # the noise floor
    assert result.chosen.restarts and min(result.chosen.restarts) >= result.chosen.fit.sse_m2 * (1 - 1e-9)
    assert result.complete and result.exact_axes(result.chosen.n_axes)
