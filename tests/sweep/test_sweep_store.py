"""The sweep's case store: a case id covers the bytes of every input file
(so a resumed sweep recomputes what a changed recording or catalogue
touches), and a stored record is checked when read (a corrupt or forged one
is recomputed, with one warning naming it)."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import pandas as pd
import pytest

from spinedesign import api
from spinedesign.robot.sizing import default_catalog_path
from spinedesign.study.problem import problem_from_dict
from spinedesign.sweep.run import Axis, SweepOptions, _record_problem, plan_cases, run_sweep

ONE = SweepOptions(workers=1)


def _study(folder: Path):
    """The bundled paper-mode problem reading a copy of its recordings and catalogue in ``folder``."""
    spec = api.build_problem([], api.Overrides(mode="paper"))
    data = folder / "data"
    if not data.exists():
        shutil.copytree(spec.base_dir, data)
        shutil.copy(default_catalog_path(), folder / "catalog.csv")
    raw = spec.model_dump(mode="json")
    raw["base_dir"] = str(data)
    raw["hardware"]["catalog"] = str(folder / "catalog.csv")
    return problem_from_dict(raw)


def _plan(folder: Path, counts: tuple[int, ...] = (1,)):
    return plan_cases(_study(folder), [Axis("constraints.max_joints", counts)])


@pytest.fixture
def said():
    """The warnings logged under ``spinedesign`` (the command line's setup stops them propagating)."""
    records: list[logging.LogRecord] = []
    handler = logging.Handler(logging.WARNING)
    handler.emit = records.append
    logger = logging.getLogger("spinedesign")
    logger.addHandler(handler)
    yield lambda: [r.getMessage() for r in records]
    logger.removeHandler(handler)


def test_unchanged_inputs_reuse_every_case(tmp_path):
    first = run_sweep(_plan(tmp_path), tmp_path / "out", ONE)
    assert [c.id for c in _plan(tmp_path)] == [c.id for c in first.cases]
    again = run_sweep(_plan(tmp_path), tmp_path / "out", ONE)
    assert (again.reused, again.computed) == (1, 0)


def test_a_changed_recording_is_a_new_case(tmp_path):
    before = _plan(tmp_path)
    first = run_sweep(before, tmp_path / "out", ONE)
    data = tmp_path / "data"
    shutil.copy(data / "S2_bow.trc", data / "S1_bow.trc")  # same name, other bytes
    after = _plan(tmp_path)
    assert after[0].id != before[0].id and after[0].raw == before[0].raw
    again = run_sweep(after, tmp_path / "out", ONE)
    assert (again.reused, again.computed) == (0, 1)
    assert again.table.rms_mm.iloc[0] != first.table.rms_mm.iloc[0]


def test_a_changed_price_is_recomputed_at_the_new_cost(tmp_path):
    first = run_sweep(_plan(tmp_path), tmp_path / "out", ONE)
    catalog = pd.read_csv(tmp_path / "catalog.csv", comment="#", dtype=str)
    for column in ("unit_cost_eur", "cost_per_m_eur"):
        catalog[column] = pd.to_numeric(catalog[column]) * 3
    catalog.to_csv(tmp_path / "catalog.csv", index=False)
    again = run_sweep(_plan(tmp_path), tmp_path / "out", ONE)
    assert (again.reused, again.computed) == (0, 1)
    assert again.table.cost_eur.iloc[0] == pytest.approx(3 * first.table.cost_eur.iloc[0], abs=0.03)
    assert again.table.rms_mm.iloc[0] == first.table.rms_mm.iloc[0]


def _ok_record(case_id: str) -> dict:
    row = {"joints": "SACR", "n_joints": 1, "rms_mm": 8.2, "max_mm": 43.6, "buildable": True, "shortfall": "",
           "active_constraints": "", "link_lengths_mm": "[]", "mass_kg": 0.69, "payload_kg": 2.24,
           "cost_eur": 153.64, "rms_mm_at_1": 8.2, "joints_at_1": "SACR"}
    return {"id": case_id, "params": {"constraints.max_joints": 1}, "status": "ok", "reason": "", "row": row,
            "version": "0.2.0", "seconds": {"unit_search": 1.0, "case": 0.5}, "warnings": []}


CASE = "0123456789abcdef"


def _edited(change) -> bytes:
    record = _ok_record(CASE)
    change(record)
    return json.dumps(record).encode()


#: Corrupt or forged records, as bytes, and what the warning says of each.
BAD = {
    "negative rms": (_edited(lambda r: r["row"].update(rms_mm=-1.0)), "rms_mm is negative"),
    "negative cost": (_edited(lambda r: r["row"].update(cost_eur=-5)), "cost_eur is negative"),
    "nan rms": (_edited(lambda r: r["row"].update(rms_mm=float("nan"))), "rms_mm is not finite"),
    "negative rms at a count": (_edited(lambda r: r["row"].update(rms_mm_at_1=-2.0)), "rms_mm_at_1 is negative"),
    "id only": (json.dumps({"id": CASE}).encode(), "status is missing"),
    "ok without a row": (_edited(lambda r: r.pop("row")), "row is missing"),
    "a list": (json.dumps([_ok_record(CASE)]).encode(), "not a JSON object"),
    "bad utf-8": (b'{"id": "' + CASE.encode() + b'", "reason": "\xff\xfe"}', "not UTF-8 text"),
    "deeply nested": (b'{"id": "' + CASE.encode() + b'", "params": {"x": ' + b"[" * 100_000 + b"]" * 100_000 + b"}}",
                      "nested too deeply"),
    "cut short": (json.dumps(_ok_record(CASE)).encode()[:-20], "not JSON"),
    "another case's": (json.dumps(_ok_record("fedcba9876543210")).encode(), "is not its file's"),
    "a string rms": (_edited(lambda r: r["row"].update(rms_mm="8.2")), "rms_mm"),
    "an unknown status": (_edited(lambda r: r.update(status="great")), "status is not ok, infeasible or failed"),
    "a failure with results": (_edited(lambda r: r.update(status="failed")), "row"),
}


@pytest.mark.parametrize("kind", list(BAD))
def test_a_bad_record_is_named(tmp_path, kind):
    data, said = BAD[kind]
    path = tmp_path / f"{CASE}.json"
    path.write_bytes(data)
    record, problem = _record_problem(path, CASE)
    assert record is None and said in problem and "\n" not in problem and len(problem) < 200


def test_a_good_record_is_read_as_stored(tmp_path):
    path = tmp_path / f"{CASE}.json"
    path.write_text(json.dumps(_ok_record(CASE), indent=1))
    assert _record_problem(path, CASE) == (_ok_record(CASE), None)
    failed = {**_ok_record(CASE), "status": "infeasible", "reason": "too many joints", "row": {}}
    path.write_text(json.dumps(failed))
    assert _record_problem(path, CASE) == (failed, None)
    assert _record_problem(tmp_path / "none.json", CASE) == (None, None)


def test_corrupt_and_forged_records_are_recomputed(tmp_path, said):
    """Each stored case spoiled a different way: every one is computed again,
    with one warning naming its file, and sweep.csv is the sweep's own."""
    # Paper mode: the four cases share one search.
    cases = plan_cases(_study(tmp_path), [Axis("constraints.max_joints", (1, 2)),
                                          Axis("constraints.min_link_mm", (100.0, 120.0))])
    out = tmp_path / "out"
    run_sweep(cases, out, ONE)
    reference = (out / "sweep.csv").read_bytes()
    kinds = ["negative rms", "a list", "bad utf-8", "deeply nested"]
    for case, kind in zip(cases, kinds):
        bad, _ = BAD[kind]
        (out / "cases" / f"{case.id}.json").write_bytes(bad.replace(CASE.encode(), case.id.encode()))
    again = run_sweep(cases, out, ONE)
    assert (again.reused, again.computed) == (0, 4) and again.units == 1
    assert said() == [f"sweep: cases/{c.id}.json: invalid record ({BAD[k][1]}); recomputed"
                                 for c, k in zip(cases, kinds)]
    assert (out / "sweep.csv").read_bytes() == reference
    for c in cases:
        assert _record_problem(out / "cases" / f"{c.id}.json", c.id)[1] is None
