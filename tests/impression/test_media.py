"""Animations, the impression study and the ratings analysis, through the CLI."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from spinedesign.outputs import animations as animate
from _cli import one_line_error, run
from spinedesign.cli import main
from spinedesign.impression.workflow import load_measured, model_motions
from spinedesign.impression.ratings import SCALES
from spinedesign.robot.description import load_design

pytestmark = pytest.mark.slow  # every test uses the bundled study's designs (conftest: made, paper_made)


def test_animate_writes_gif_mp4_and_stroboscope(made, tmp_path, capsys):
    out = tmp_path / "anim"
    code, _, err = run(["animate", made / "design.json", "--trial", "S1_bow", "--out", out, "--fps", "15"], capsys)
    assert code == 0, err
    robot = load_design(made / "design.json")
    n = len(robot.motions[0].q)
    with Image.open(out / "S1_bow.gif") as gif:
        assert gif.n_frames == len(animate.resample_frames(n, robot.motions[0].rate_hz, 15))
    with Image.open(out / "S1_bow_stroboscope.png") as png:
        assert png.format == "PNG" and png.size == (550, 550)  # 5 x 5 in at 110 dpi
        rgb = np.asarray(png.convert("RGB")).astype(int)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    assert ((r - g > 80) & (r - b > 80)).any()  # red joint circles
    assert (b - r > 60).any()  # blue robot postures
    assert (rgb.sum(axis=2) < 150).any()  # black labels and the darkest posture
    if animate.ffmpeg_available():
        assert (out / "S1_bow.mp4").read_bytes()[4:8] == b"ftyp"
    code, _, err = run(["animate", made / "design.json", "--trial", "S1_bow", "--out", out], capsys)
    assert "--force" in one_line_error(code, err)
    code, _, err = run(["animate", made / "design.json", "--trial", "nope", "--out", tmp_path / "x"], capsys)
    assert "--trial 'nope'" in one_line_error(code, err)


def test_a_changed_recording_is_refused(made, tmp_path, capsys):
    d = json.loads((made / "design.json").read_text())
    d["data"][0]["sha256"] = "0" * 64
    path = tmp_path / "design.json"
    path.write_text(json.dumps(d))
    code, _, err = run(["animate", path, "--trial", "S1_bow", "--out", tmp_path / "a"], capsys)
    assert "changed since the design was made" in one_line_error(code, err)
    assert not (tmp_path / "a").exists() or not any((tmp_path / "a").iterdir())


def test_refitted_models_reproduce_the_design(made, paper_made):
    """The stimuli's models are refitted from design.json: the chosen one must
    be the design's own motion (design mode: the same optimum, to the fit's
    tolerance; paper mode: each subject's own posture, as fitted)."""
    robot = load_design(made / "design.json")
    models = {m.model: m for m in model_motions(robot, load_measured(robot))}
    assert set(models) == {"original", str(robot.n_joints)}
    for m in robot.motions:
        ours = robot.marker_positions(m.q) + robot.origin
        assert np.abs(models[str(robot.n_joints)].xy[m.trial] - ours).max() < 2e-4
    paper = load_design(paper_made / "design.json")
    models = model_motions(paper, load_measured(paper))
    assert [m.model for m in models] == ["original", "1", "2", "3"]
    for m in models[1:]:
        assert m.rms_mm == paper.record["best"][m.model]["rms_mm"]
    study = load_measured(paper)
    for m in models[1:]:
        err = np.concatenate([(m.xy[t.name] - t.xy).reshape(-1, 2) for t in study.trials])
        rms = np.sqrt(np.nanmean((err ** 2).sum(axis=1))) * 1000
        assert rms == pytest.approx(m.rms_mm, rel=1e-4)


@pytest.fixture(scope="module")
def prepared(paper_made, tmp_path_factory):
    out = tmp_path_factory.mktemp("study") / "study"
    assert main(["study", str(paper_made / "design.json"), "--out", str(out), "--seed", "3", "--raters", "4",
                 "--fps", "10"]) == 0
    return out


def test_study_stimuli_sheet_and_key(prepared, paper_made, tmp_path, capsys):
    made = paper_made
    key = pd.read_csv(prepared / "key.csv")
    robot = load_design(made / "design.json")
    motions = {m.motion for m in robot.motions}
    assert len(key) == 4 * len(motions)  # the original and the best model with 1, 2 and 3 joints
    assert not key.duplicated(["model", "motion"]).any()
    assert sorted(p.name for p in (prepared / "stimuli").iterdir()) == sorted(f.split("/")[1] for f in key.file)
    sheet = pd.read_csv(prepared / "rating_sheet.csv")
    assert list(sheet.columns[4:]) == list(SCALES)
    assert len(sheet) == 4 * len(key)
    text = (prepared / "rating_sheet.csv").read_text()
    assert "original" not in text  # blind
    sizes = {Image.open(prepared / f).size for f in key.file}
    assert len(sizes) == 1  # every stimulus looks alike
    plan = json.loads((prepared / "plan.json").read_text())
    assert plan["seed"] == 3 and plan["n_stimuli"] == len(key)
    again = tmp_path / "again"
    code, _, err = run(["study", made / "design.json", "--out", again, "--seed", "3", "--raters", "4",
                        "--fps", "10"], capsys)
    assert code == 0, err
    assert (again / "key.csv").read_bytes() == (prepared / "key.csv").read_bytes()
    other = tmp_path / "other"
    assert run(["study", made / "design.json", "--out", other, "--seed", "4", "--fps", "10"], capsys)[0] == 0
    assert (other / "key.csv").read_bytes() != (prepared / "key.csv").read_bytes()
    code, _, err = run(["study", made / "design.json", "--out", prepared], capsys)
    assert "--force" in one_line_error(code, err)


def test_ratings_of_a_filled_sheet(prepared, tmp_path, capsys):
    """Raters who find the original human-like and the models less so the
    fewer joints they have: the analysis must say so."""
    key = pd.read_csv(prepared / "key.csv", dtype={"model": str}).set_index("stimulus")
    sheet = pd.read_csv(prepared / "rating_sheet.csv")
    rng = np.random.default_rng(0)
    base_of = {"original": 1, "3": 3, "2": 5, "1": 7}
    for scale in SCALES:
        base = np.array([base_of[m] for m in key.loc[sheet.stimulus, "model"]])
        sheet[scale] = np.clip(base + rng.integers(-1, 2, len(sheet)), 1, 7)
    filled = tmp_path / "filled.csv"
    sheet.to_csv(filled, index=False)
    out = tmp_path / "analysis"
    code, stdout, err = run(["ratings", filled, "--key", prepared / "key.csv", "--out", out], capsys)
    assert code == 0, err
    friedman = pd.read_csv(out / "friedman.csv")
    pairwise = pd.read_csv(out / "pairwise.csv", dtype={"model_a": str, "model_b": str})
    assert len(friedman) == len(SCALES)
    assert friedman.n_blocks.min() == 4 * 4  # raters x motions, complete
    assert (friedman.p < 1e-6).all() and (friedman.kendall_w > 0.8).all()
    human = pairwise[pairwise.scale == "humanlike_machinelike"]
    assert len(human) == 6
    extreme = human[(human.model_a == "original") & (human.model_b == "1")].iloc[0]
    assert extreme.p_holm < 0.01 and abs(extreme.rank_biserial) == 1.0
    with Image.open(out / "ratings_boxplots.png") as img:
        assert img.size[0] > 500
    assert "Friedman" in (out / "ratings_report.md").read_text()
    sheet.loc[3, "smooth_jerky"] = 9
    bad = tmp_path / "bad.csv"
    sheet.to_csv(bad, index=False)
    code, _, err = run(["ratings", bad, "--key", prepared / "key.csv", "--out", tmp_path / "b"], capsys)
    line = one_line_error(code, err)
    assert "bad.csv line 5, column smooth_jerky" in line and "9" in line
    shutil.rmtree(tmp_path / "b", ignore_errors=True)
