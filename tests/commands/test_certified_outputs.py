"""What the outputs say about optimality: structures.csv's certificate
columns and design.json's claim, in both modes, as a user gets them."""

from __future__ import annotations

import json

import pandas as pd
import pytest


@pytest.mark.parametrize("which", ["made", "paper_made"])
def test_outputs_state_the_certificate(which, request):
    out = request.getfixturevalue(which)
    table = pd.read_csv(out / "structures.csv")
    record = json.loads((out / "design.json").read_text())
    opt = record["optimality"]
    assert {"certified", "certified_frames", "certificate_gap_mm"} <= set(table.columns)
    angles = opt["angles"]
    frames = angles["frames"]
    assert frames == sum(t["n_frames"] for t in record["data"])  # every frame of every trial
    assert angles["certified_frames"] <= frames
    if angles["all_certified"]:
        assert opt["claim"].startswith(f"angles certified optimal in all {frames} frames")
        assert angles["rms_gap_mm"] is not None and angles["rms_gap_mm"] < 1e-6
    else:
        assert "certified optimal" not in opt["claim"]
    fitted = table[table["certified"].astype(str).isin(["True", "False"])]
    assert len(fitted) >= 1
    # a structure is "certified" exactly when all its frames are
    for _, row in fitted.iterrows():
        assert (str(row["certified"]) == "True") == (row["certified_frames"] == frames)


@pytest.mark.slow
def test_time_limit_from_the_command_line_reports_the_gap(tmp_path, capsys):
    """--time-limit stops the design search after one fit per joint count;
    design.json says it is not exact and gives each count's proven gap."""
    from spinedesign.cli import main

    out = tmp_path / "r"
    assert main(["optimize", "--max-joints", "2", "--time-limit", "0.001", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    record = json.loads((out / "design.json").read_text())
    search = record["search"]
    assert search["exact"] is False and search["time_limit_s"] == 0.001 and search["unsettled"] > 0
    for gap in search["gap_per_joint_count"].values():
        assert gap["bound_rms_mm"] <= gap["best_rms_mm"] and gap["gap_mm"] >= 0
    assert record["optimality"]["search"].startswith("not exact")
    assert "unsettled" in printed
    table = pd.read_csv(out / "structures.csv")
    assert (table["status"] == "unsettled").sum() == search["unsettled"]
