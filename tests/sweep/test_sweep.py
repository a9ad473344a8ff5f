"""Constraint sweeps: plans, shared work equal to one optimize per case,
executors (local pools, Dask) giving the same table, resuming a killed
sweep, failures recorded."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest

from _cli import one_line_error, run
from spinedesign import api
from spinedesign.errors import ProblemError
from spinedesign.study.problem import read_problem
from spinedesign.sweep.run import (Axis, SweepOptions, parse_ranges, parse_values, plan_cases, plan_units,
                                   run_sweep)
from spinedesign.sweep.plots import pareto_front

PAPER = api.Overrides(mode="paper")


def _cases(axes: list[Axis], overrides: api.Overrides = PAPER):
    return plan_cases(api.build_problem([], overrides), axes)


def test_values_and_ranges_parse_inclusively():
    assert parse_values("1..6", "--max-joints", integer=True) == (1, 2, 3, 4, 5, 6)
    assert parse_values("60:140:20", "--min-link") == (60.0, 80.0, 100.0, 120.0, 140.0)
    assert parse_values("0.1:0.3:0.1", "--x") == (0.1, 0.2, 0.3)
    assert parse_values("80,100", "--min-link") == (80.0, 100.0)
    assert parse_ranges("-3,17;-5,20;-10,30") == ([-3.0, 17.0], [-5.0, 20.0], [-10.0, 30.0])
    for bad in ("60:abc", "140:60:20", "60:140:0", "x"):
        with pytest.raises(ProblemError, match="--min-link"):
            parse_values(bad, "--min-link")
    with pytest.raises(ProblemError, match="whole numbers"):
        parse_values("1.5,2", "--max-joints", integer=True)
    with pytest.raises(ProblemError, match="LO,HI"):
        parse_ranges("-3;17")


def test_a_plan_is_the_product_with_stable_ids():
    axes = [Axis("constraints.max_joints", (1, 2, 3)), Axis("constraints.min_link_mm", (80.0, 100.0)),
            Axis("constraints.joint_range_deg", ([-3, 17], [-5, 20]))]
    cases = _cases(axes)
    assert len(cases) == 12 and len({c.id for c in cases}) == 12
    assert [c.id for c in _cases(axes)] == [c.id for c in cases]
    assert cases[0].params == {"constraints.max_joints": 1, "constraints.min_link_mm": 80.0,
                               "constraints.joint_range_deg": [-3, 17]}
    # Paper mode shares one search across joint counts and minimum links: one per joint range.
    assert len(plan_units(cases)) == 2
    assert len(plan_units(cases, share=False)) == 12
    design = _cases(axes, api.Overrides(mode="design"))
    assert len(plan_units(design)) == 4  # design mode: min_link is a constraint of the fit


def test_bad_sweep_values_name_the_case():
    with pytest.raises(ProblemError, match=r"sweep case \(constraints.joint_range_deg=\[5, 17\]\).*contain 0"):
        _cases([Axis("constraints.joint_range_deg", ([-3, 17], [5, 17]))])
    with pytest.raises(ProblemError, match="'constraints.nope' is not a problem key"):
        _cases([Axis("constraints.nope", (1, 2))])


def test_problem_sweep_table_and_cli_axes(tmp_path, capsys):
    base = read_problem(api.default_problem_path()).model_dump(mode="json")
    lines = ['name = "swept"', f'markers = {json.dumps(base["markers"])}', f'base_dir = "{base["base_dir"]}"',
             "[search]", 'mode = "paper"', "[sweep]", '"constraints.min_link_mm" = "80:100:20"',
             '"hardware.head_kg" = [0.5, 3.0]']
    for t in base["trials"][:2]:
        lines += ["[[trials]]", f'file = "{t["file"]}"', f'subject = "{t["subject"]}"']
    problem = tmp_path / "swept.toml"
    problem.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    code, stdout, err = run(["sweep", problem, "--max-joints", "1..2", "--workers", "1", "--out", out], capsys)
    assert code == 0, err
    table = pd.read_csv(out / "sweep.csv")
    assert len(table) == 2 * 2 * 2
    assert "in 1 search;" in stdout  # max_joints, min_link (paper) and the payload all share one search
    heavy, light = table[table.head_kg == 3.0], table[table.head_kg == 0.5]
    assert (heavy.rms_mm.to_numpy() == light.rms_mm.to_numpy()).all()
    assert (heavy.payload_kg.to_numpy() > light.payload_kg.to_numpy()).all()
    code, _, err = run(["sweep", problem, "--min-link", "60:abc", "--out", tmp_path / "bad"], capsys)
    assert "--min-link '60:abc'" in one_line_error(code, err)


@pytest.fixture(scope="module")
def paper_sweep(tmp_path_factory):
    """12 paper-mode cases, 2 searches, one of them with an infeasible corner."""
    axes = [Axis("constraints.max_joints", (1, 2, 4)), Axis("constraints.min_link_mm", (100.0, 140.0)),
            Axis("constraints.joint_range_deg", ([-3, 17], [-5, 20]))]
    cases = _cases(axes)
    out = tmp_path_factory.mktemp("sweep") / "paper"
    outcome = run_sweep(cases, out, SweepOptions(workers=2))
    return cases, out, outcome


@pytest.mark.slow
def test_shared_work_equals_one_optimize_per_case(paper_sweep, tmp_path):
    cases, out, outcome = paper_sweep
    table = outcome.table
    assert outcome.units == 2 and outcome.computed == 12
    infeasible = table[table.status == "infeasible"]
    assert set(infeasible.max_joints) == {4} and set(infeasible.min_link_mm) == {140.0}
    assert infeasible.reason.str.contains("fits at most 3 joint").all()
    for k in (1, 4, 9, 11):
        c, row = cases[k], table.iloc[k]
        spec = api.build_problem([], api.Overrides(
            mode="paper", max_joints=c.params["constraints.max_joints"],
            min_link_mm=c.params["constraints.min_link_mm"],
            joint_range=",".join(f"{v:g}" for v in c.params["constraints.joint_range_deg"])))
        if row.status != "ok":
            continue
        o = api.optimize(spec, tmp_path / f"case{k}")
        assert o.design.label == row.joints
        assert round(o.design.rms_m * 1000, 4) == row.rms_mm
        bom = pd.read_csv(tmp_path / f"case{k}" / "bom.csv")
        assert round(bom.total_cost_eur.sum(), 2) == row.cost_eur


@pytest.mark.slow
def test_every_executor_gives_the_same_table(paper_sweep, tmp_path):
    cases, out, _ = paper_sweep
    one = run_sweep(cases, tmp_path / "one", SweepOptions(workers=1))
    unshared = run_sweep(cases, tmp_path / "unshared", SweepOptions(workers=2, share=False))
    import distributed
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        dask = run_sweep(cases, tmp_path / "dask", SweepOptions(executor="dask", scheduler=cluster.scheduler_address))
    reference = (out / "sweep.csv").read_bytes()
    for o in (one, unshared, dask):
        assert (o.written[0].parent / "sweep.csv").read_bytes() == reference
    assert unshared.units == 12


@pytest.mark.slow
def test_a_second_run_recomputes_nothing(paper_sweep):
    cases, out, _ = paper_sweep
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "cases").iterdir()}
    again = run_sweep(cases, out, SweepOptions(workers=2))
    assert again.reused == 12 and again.computed == 0
    assert {p.name: p.stat().st_mtime_ns for p in (out / "cases").iterdir()} == stamps


@pytest.mark.slow
def test_plots_and_parquet(paper_sweep):
    _, out, outcome = paper_sweep
    import io
    from spinedesign.sweep.plots import build_error_vs_joints, build_heatmap, build_pareto
    axes = list(dict.fromkeys(k for c in outcome.cases for k in c.params))
    built = {"error_vs_joints.png": build_error_vs_joints(outcome.table, axes),
             "pareto.png": build_pareto(outcome.table), "heatmap.png": build_heatmap(outcome.table, axes)}
    for name, fig in built.items():  # each file is its figure (tests/test_plots_sweep.py checks their content)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", metadata={"Software": None})
        assert (out / name).read_bytes() == buf.getvalue(), name
    assert len(built["error_vs_joints.png"].axes[0].get_lines()) == 2 * 2  # min link x joint range
    ok = outcome.table[outcome.table.status == "ok"]
    every_count = built["pareto.png"].axes[0].collections[0]  # each ok case's best RMS at each joint count
    assert len(every_count.get_offsets()) == ok.filter(like="rms_mm_at_").notna().to_numpy().sum()
    assert built["heatmap.png"].axes[0].get_images()[0].get_array().count() == 2 * 3 - 1  # one corner infeasible
    if (out / "sweep.parquet").exists():
        back = pd.read_parquet(out / "sweep.parquet")
        assert back.case.tolist() == outcome.table.case.tolist()
    summary = json.loads((out / "sweep.json").read_text())
    assert summary["cases"] == 12 and summary["status"] == {"ok": 10, "infeasible": 2}


def test_pareto_front_is_the_non_dominated_points():
    import numpy as np
    pts = np.array([[1, 8.0], [2, 7.4], [2, 7.6], [3, 7.4], [4, 7.3], [3, 7.35]])
    assert sorted(pareto_front(pts).tolist()) == [0, 1, 4, 5]


@pytest.mark.slow
def test_workers_warnings_are_reported_once(tmp_path):
    axes = [Axis("constraints.max_joints", (1, 2)), Axis("plane.planarity_warn_mm", (0.1,))]
    outcome = run_sweep(_cases(axes), tmp_path / "w", SweepOptions(workers=1))
    assert outcome.warnings and all("out of the sagittal plane" in w for w in outcome.warnings)
    assert len(outcome.warnings) == len(set(outcome.warnings))


@pytest.mark.slow
def test_too_many_joints_fail_alone(tmp_path):
    """A joint count beyond the markers is infeasible on its own; the shared
    search still serves the counts that fit."""
    outcome = run_sweep(_cases([Axis("constraints.max_joints", (1, 9))]), tmp_path / "j", SweepOptions(workers=1))
    assert outcome.table.status.tolist() == ["ok", "infeasible"]
    assert "9 markers give only 8" in outcome.table.reason.iloc[1]


@pytest.mark.slow
def test_a_failing_case_is_recorded_and_the_others_finish(tmp_path):
    axes = [Axis("constraints.max_joints", (1, 2)), Axis("hardware.catalog", (None, str(tmp_path / "none.csv")))]
    outcome = run_sweep(_cases(axes), tmp_path / "f", SweepOptions(workers=1))
    bad = outcome.table[outcome.table.status == "failed"]
    assert len(bad) == 2 and bad.reason.str.contains("no such catalogue file").all()
    assert (outcome.table[outcome.table.status != "failed"].status == "ok").all()
    assert outcome.failed == 2


@pytest.mark.slow
def test_design_mode_sweep_shares_the_joint_counts(tmp_path):
    axes = [Axis("constraints.max_joints", (1, 2))]
    cases = _cases(axes, api.Overrides(mode="design"))
    outcome = run_sweep(cases, tmp_path / "d", SweepOptions(workers=1))
    assert outcome.units == 1
    row = outcome.table.iloc[1]
    o = api.optimize(api.build_problem([], api.Overrides(max_joints=2)), tmp_path / "opt")
    assert o.design.label == row.joints and round(o.design.rms_m * 1000, 4) == row.rms_mm
    assert outcome.table.iloc[0].rms_mm_at_1 == row.rms_mm_at_1


@pytest.mark.slow
def test_a_killed_sweep_resumes_without_losing_or_redoing_work(tmp_path):
    """Kill a real sweep process once it has stored a case; the same command
    again computes only what was missing and ends with the full table."""
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "spinedesign.cli", "sweep", "--mode", "paper", "--max-joints", "1..3",
           "--joint-range=-3,17;-4,18;-5,20;-6,22;-7,24", "--workers", "1", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if len(list((out / "cases").glob("[!.]*.json"))) >= 3:
            break
        time.sleep(0.05)
    assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    first = {p.name: p.stat().st_mtime_ns for p in (out / "cases").glob("[!.]*.json")}
    assert 3 <= len(first) < 15 and not (out / "sweep.csv").exists()
    for p in (out / "cases").glob("[!.]*.json"):
        json.loads(p.read_text())  # every stored case is whole (a half-written one is a hidden temp file)
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"{len(first)} already done, {15 - len(first)} computed" in " ".join(done.stdout.split())
    after = {p.name: p.stat().st_mtime_ns for p in (out / "cases").glob("[!.]*.json")}
    assert len(after) == 15 and all(after[k] == v for k, v in first.items())
    assert not list((out / "cases").glob(".*"))  # temp files of the killed run are cleared
    whole = tmp_path / "whole"
    full = subprocess.run(cmd[:-1] + [str(whole)], capture_output=True, text=True, timeout=300)
    assert full.returncode == 0, full.stderr[-2000:]
    assert (out / "sweep.csv").read_bytes() == (whole / "sweep.csv").read_bytes()


def test_cli_sweep_bad_input(capsys, tmp_path):
    code, _, err = run(["sweep", "--subjects", "some", "--out", tmp_path / "x"], capsys)
    assert "--subjects 'some'" in one_line_error(code, err)
    code, _, err = run(["sweep", "--executor", "spark", "--mode", "paper", "--max-joints", "1",
                        "--out", tmp_path / "y"], capsys)
    assert "--executor 'spark'" in one_line_error(code, err)


def test_subjects_each_runs_every_subject_alone(tmp_path):
    spec = api.build_problem([], PAPER)
    subjects = tuple(dict.fromkeys(t.subject for t in spec.trials))
    cases = plan_cases(spec, [Axis("constraints.max_joints", (2,)), Axis("subject", subjects)])
    assert [c.params["subject"] for c in cases] == list(subjects)
    for c in cases:
        assert {t["subject"] for t in c.raw["trials"]} == {c.params["subject"]}
    assert len(plan_units(cases)) == len(subjects)
