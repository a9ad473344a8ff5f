"""Tests for spinedesign.impression.ratings: blinded sheets, reading, statistics and outputs."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from spinedesign.errors import DataError, OutputError
from spinedesign.impression.ratings import (ANALYSIS_FILES, SCALES, SD_PAIRS, analyse, holm, plot_boxes,
                                            rank_biserial, read_ratings, sheet_instructions, stimulus_plan,
                                            write_analysis, write_key, write_rating_sheet)

MODELS = ["original", "1", "2", "3", "4"]
MOTIONS = ["bowing", "stretching", "raising", "typing"]
N_RATERS = 5

# Model "1" is rated low, "4" high; the others in between.
BASE = {"original": 4, "1": 2, "2": 3, "3": 5, "4": 6}


# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------


def known_score(rater: str, model: str, motion: str, scale: str) -> int:
    """BASE plus deterministic noise in -1..1 (so "1" is in 1..3 and "4" in 5..7)."""
    r = int(rater[1:])
    noise = (r + MOTIONS.index(motion) + SCALES.index(scale) + MODELS.index(model)) % 3 - 1
    return int(np.clip(BASE[model] + noise, 1, 7))


def null_scorer(seed: int = 3):
    """Every model drawn from the same distribution (uniform 2..6), fixed seed.

    Under this null each of the 7 Friedman tests rejects at 0.05 about 5% of the
    time (checked over 200 seeds: 5.0%), so roughly a third of all seeds show at
    least one "significant" scale by chance; the seed is fixed to one that does not.
    """
    rng = np.random.default_rng(seed)
    cache: dict[tuple, int] = {}

    def score(rater, model, motion, scale):
        k = (rater, model, motion, scale)
        if k not in cache:
            cache[k] = int(rng.integers(2, 7))
        return cache[k]

    return score


def make_study(tmp_path: Path, scorer, seed: int = 7) -> tuple[pd.DataFrame, Path, Path]:
    """Plan, key and one filled CSV sheet for N_RATERS raters; returns (plan, key, sheet)."""
    plan = stimulus_plan(MODELS, MOTIONS, seed)
    key = write_key(tmp_path / "key.csv", plan)
    blank = write_rating_sheet(tmp_path / "blank.csv", plan, N_RATERS)
    sheet = pd.read_csv(blank, dtype=str, keep_default_na=False)
    model_of = dict(zip(plan["stimulus"], plan["model"]))
    motion_of = dict(zip(plan["stimulus"], plan["motion"]))
    for i, row in sheet.iterrows():
        for scale in SCALES:
            sheet.loc[i, scale] = str(scorer(row["rater"], model_of[row["stimulus"]],
                                             motion_of[row["stimulus"]], scale))
    filled = tmp_path / "filled.csv"
    sheet.to_csv(filled, index=False)
    return plan, key, filled


def read_rows(path: Path) -> list[list[str]]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.reader(f))


def write_rows(path: Path, rows: list[list[str]]) -> Path:
    with open(path, "w", newline="", encoding="utf-8") as f:
        csv.writer(f).writerows(rows)
    return path


@pytest.fixture
def study(tmp_path):
    return make_study(tmp_path, known_score)


@pytest.fixture
def known(study):
    _plan, key, sheet = study
    ratings = read_ratings([sheet], key)
    return ratings, analyse(ratings, models_order=MODELS)


# --------------------------------------------------------------------------
# plan, sheet, key
# --------------------------------------------------------------------------


def test_pairs_and_scales():
    assert len(SD_PAIRS) == len(SCALES) == 7
    assert SD_PAIRS[1] == ("Smooth", "Jerky") and SCALES[6] == "humanlike_machinelike"
    text = sheet_instructions()
    assert "1 = Human-like ... 7 = Machine-like" in text and "4 = neutral" in text


def test_plan_deterministic_and_complete():
    a = stimulus_plan(MODELS, MOTIONS, 3)
    b = stimulus_plan(MODELS, MOTIONS, 3)
    c = stimulus_plan(MODELS, MOTIONS, 4)
    pd.testing.assert_frame_equal(a, b)
    assert list(a["model"] + a["motion"]) != list(c["model"] + c["motion"])
    assert list(a.columns) == ["order", "stimulus", "model", "motion", "file"]
    assert list(a["order"]) == list(range(1, 21))
    assert list(a["stimulus"]) == [f"S{i:02d}" for i in range(1, 21)]
    assert list(a["file"]) == [f"stimuli/S{i:02d}.gif" for i in range(1, 21)]
    pairs = set(zip(a["model"], a["motion"]))
    assert pairs == {(m, t) for m in MODELS for t in MOTIONS} and len(a) == 20


@pytest.mark.parametrize("models, motions", [([], ["a"]), (["a", "a"], ["b"]), (["a"], ["b", "b"]),
                                             (["a", ""], ["b"])])
def test_plan_rejects_bad_names(models, motions):
    with pytest.raises(ValueError):
        stimulus_plan(models, motions, 0)


def test_sheet_is_blind(tmp_path):
    models = ["original", "joints_one", "joints_four"]
    plan = stimulus_plan(models, ["bowing", "typing"], 1)
    sheet = write_rating_sheet(tmp_path / "sheet.csv", plan, ["ann", "bob"])
    text = sheet.read_text()
    for name in models + ["bowing", "typing", "model", "motion"]:
        assert name not in text
    rows = read_rows(sheet)
    assert rows[0] == ["rater", "order", "stimulus", "file", *SCALES]
    assert len(rows) == 1 + 2 * 6
    assert [r[0] for r in rows[1:]] == ["ann"] * 6 + ["bob"] * 6
    assert [int(r[1]) for r in rows[1:7]] == list(range(1, 7))
    assert all(cell == "" for r in rows[1:] for cell in r[4:])
    assert not list(tmp_path.glob(".*tmp"))  # no temp file left behind
    sheet3 = write_rating_sheet(tmp_path / "three.csv", plan, 3)
    assert {r[0] for r in read_rows(sheet3)[1:]} == {"R1", "R2", "R3"}


# --------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------


def test_read_ratings_long_format(study, known):
    plan = study[0]
    ratings, _ = known
    assert list(ratings.columns) == ["rater", "stimulus", "model", "motion", "scale", "score"]
    assert len(ratings) == N_RATERS * 20 * 7
    assert ratings["score"].dtype == np.int64
    row = ratings.iloc[0]
    assert row["score"] == known_score(row["rater"], row["model"], row["motion"], row["scale"])
    assert ratings.attrs["models"] == list(dict.fromkeys(plan["model"]))


def test_xlsx_reads_like_csv(study, tmp_path):
    _plan, key, sheet = study
    frame = pd.read_csv(sheet)  # numeric scores, as a spreadsheet would hold them
    xlsx = tmp_path / "filled.xlsx"
    frame.to_excel(xlsx, index=False)
    a = read_ratings([sheet], key)
    b = read_ratings([xlsx], key)
    pd.testing.assert_frame_equal(a, b)


def test_multiple_sheets_and_duplicates_across_sheets(study, tmp_path):
    _plan, key, sheet = study
    rows = read_rows(sheet)
    first = write_rows(tmp_path / "a.csv", rows[:41])
    second = write_rows(tmp_path / "b.csv", [rows[0]] + rows[41:])
    assert len(read_ratings([first, second], key)) == N_RATERS * 20 * 7
    overlap = write_rows(tmp_path / "c.csv", [rows[0]] + rows[40:])
    with pytest.raises(DataError, match=r"c\.csv line 2, column rater/stimulus: .*twice .*a\.csv line 41"):
        read_ratings([first, overlap], key)


def bad_sheet(study, tmp_path, edit) -> tuple[Path, Path]:
    _plan, key, sheet = study
    rows = read_rows(sheet)
    edit(rows)
    return write_rows(tmp_path / "bad.csv", rows), key


def one_line_error(excinfo) -> str:
    msg = str(excinfo.value)
    assert "\n" not in msg
    return msg


def test_score_out_of_range(study, tmp_path):
    col = SCALES.index("smooth_jerky") + 4
    path, key = bad_sheet(study, tmp_path, lambda rows: rows[6].__setitem__(col, "8"))
    with pytest.raises(DataError) as exc:
        read_ratings([path], key)
    assert one_line_error(exc) == f"{path} line 7, column smooth_jerky: 8 is outside 1..7"


def test_score_not_integer(study, tmp_path):
    col = SCALES.index("fast_slow") + 4
    path, key = bad_sheet(study, tmp_path, lambda rows: rows[3].__setitem__(col, "x"))
    with pytest.raises(DataError) as exc:
        read_ratings([path], key)
    assert re.fullmatch(rf"{re.escape(str(path))} line 4, column fast_slow: 'x' is not a whole number 1\.\.7",
                        one_line_error(exc))
    path, key = bad_sheet(study, tmp_path, lambda rows: rows[3].__setitem__(col, "4.5"))
    with pytest.raises(DataError, match=r"bad\.csv line 4, column fast_slow: '4\.5'"):
        read_ratings([path], key)


def test_missing_column(study, tmp_path):
    def drop(rows):
        i = rows[0].index("careful_thoughtless")
        for r in rows:
            del r[i]

    path, key = bad_sheet(study, tmp_path, drop)
    with pytest.raises(DataError) as exc:
        read_ratings([path], key)
    msg = one_line_error(exc)
    assert str(path) in msg and "line 1" in msg and "missing column careful_thoughtless" in msg


def test_unknown_stimulus(study, tmp_path):
    path, key = bad_sheet(study, tmp_path, lambda rows: rows[5].__setitem__(2, "S99"))
    with pytest.raises(DataError) as exc:
        read_ratings([path], key)
    msg = one_line_error(exc)
    assert msg.startswith(f"{path} line 6, column stimulus: stimulus 'S99' is not in the key")


def test_duplicate_row(study, tmp_path):
    path, key = bad_sheet(study, tmp_path, lambda rows: rows.append(list(rows[3])))
    with pytest.raises(DataError) as exc:
        read_ratings([path], key)
    msg = one_line_error(exc)
    assert f"{path} line {N_RATERS * 20 + 2}, column rater/stimulus" in msg and "line 4" in msg


def test_blank_cell(study, tmp_path):
    col = SCALES.index("interesting_boring") + 4
    path, key = bad_sheet(study, tmp_path, lambda rows: rows[9].__setitem__(col, ""))
    with pytest.raises(DataError) as exc:
        read_ratings([path], key)
    assert one_line_error(exc).startswith(f"{path} line 10, column interesting_boring: blank score")
    ratings = read_ratings([path], key, allow_missing=True)
    assert len(ratings) == N_RATERS * 20 * 7 - 1


def test_missing_files(study, tmp_path):
    _plan, key, sheet = study
    with pytest.raises(DataError, match="nope.csv: rating sheet not found"):
        read_ratings([tmp_path / "nope.csv"], key)
    with pytest.raises(DataError, match="nokey.csv: key file not found"):
        read_ratings([sheet], tmp_path / "nokey.csv")


def test_blank_lines_keep_line_numbers(study, tmp_path):
    _plan, key, sheet = study
    col = SCALES.index("smooth_jerky") + 4
    rows = read_rows(sheet)
    rows[6][col] = "9"
    text = "\n".join(",".join(r) for r in rows[:3]) + "\n\n" + "\n".join(",".join(r) for r in rows[3:]) + "\n"
    path = tmp_path / "gappy.csv"
    path.write_text(text)
    with pytest.raises(DataError, match=r"gappy\.csv line 8, column smooth_jerky: 9 is outside"):
        read_ratings([path], key)


# --------------------------------------------------------------------------
# statistics
# --------------------------------------------------------------------------


def test_holm_hand_example():
    # sorted: 0.005*4 = 0.02, 0.01*3 = 0.03, 0.03*2 = 0.06, 0.04*1 = 0.04 -> max(0.06, 0.04) = 0.06
    np.testing.assert_allclose(holm([0.01, 0.04, 0.03, 0.005]), [0.03, 0.06, 0.06, 0.02])
    np.testing.assert_allclose(holm([0.5, 0.4]), [0.8, 0.8])
    out = holm([0.2, np.nan, 0.01])
    np.testing.assert_allclose(out[[0, 2]], [0.2, 0.02])
    assert np.isnan(out[1])


def test_rank_biserial_hand_example():
    # non-zero |d| = 1, 2, 3, 4 -> ranks 1..4; R+ = 1 + 3 + 4 = 8, R- = 2 -> (8 - 2) / 10
    assert rank_biserial([1, -2, 3, 0, 4]) == pytest.approx(0.6)
    # ties: |d| = 1, 1, 2 -> ranks 1.5, 1.5, 3; R+ = 4.5, R- = 1.5 -> 0.5
    assert rank_biserial([1, -1, 2]) == pytest.approx(0.5)
    assert rank_biserial([-3, -1, -2]) == -1.0
    assert rank_biserial([0, 0]) == 0.0


def test_known_effects(known):
    _ratings, res = known
    assert res.models == tuple(MODELS)
    fr = res.friedman.set_index("scale")
    assert list(fr.index) == list(SCALES)
    assert (fr["n_blocks"] == N_RATERS * len(MOTIONS)).all() and (fr["dropped_blocks"] == 0).all()
    assert (fr["k_models"] == 5).all() and (fr["df"] == 4).all()
    assert (fr["p"] < 1e-3).all()
    assert (fr["kendall_w"] > 0.7).all()
    pw = res.pairwise
    assert len(pw) == 7 * 10
    one_four = pw[(pw["model_a"] == "1") & (pw["model_b"] == "4")]
    assert len(one_four) == 7
    assert one_four["significant"].all()
    assert (one_four["rank_biserial"].abs() == 1).all() and (one_four["rank_biserial"] == -1).all()
    assert (one_four["median_diff"] < 0).all() and (one_four["n"] == 20).all()
    assert (one_four["p_holm"] >= one_four["p_raw"]).all()
    summ = res.summary.set_index(["scale", "model"])
    assert summ.loc[("smooth_jerky", "1"), "n"] == 20
    assert 1 <= summ.loc[("smooth_jerky", "1"), "median"] <= 3
    assert 5 <= summ.loc[("smooth_jerky", "4"), "median"] <= 7


def test_friedman_matches_scipy(known):
    ratings, res = known
    for scale in ("pleasant_unpleasant", "humanlike_machinelike"):
        m = (ratings[ratings["scale"] == scale]
             .pivot(index=["rater", "motion"], columns="model", values="score")[MODELS]
             .to_numpy(dtype=float))
        expected = stats.friedmanchisquare(*m.T)
        row = res.friedman.set_index("scale").loc[scale]
        assert row["chi2"] == pytest.approx(expected.statistic)
        assert row["p"] == pytest.approx(expected.pvalue)
        assert row["kendall_w"] == pytest.approx(expected.statistic / (m.shape[0] * 4))


def test_pairwise_matches_scipy_and_holm(known):
    ratings, res = known
    scale = "fast_slow"
    sub = ratings[ratings["scale"] == scale].pivot(index=["rater", "motion"], columns="model", values="score")
    pw = res.pairwise[res.pairwise["scale"] == scale]
    row = pw[(pw["model_a"] == "original") & (pw["model_b"] == "2")].iloc[0]
    d = (sub["original"] - sub["2"]).to_numpy(dtype=float)
    d = d[d != 0]
    ref = stats.wilcoxon(d, zero_method="wilcox", method="asymptotic")
    assert row["p_raw"] == pytest.approx(ref.pvalue)
    assert row["wilcoxon_T"] == pytest.approx(ref.statistic)
    np.testing.assert_allclose(pw["p_holm"], holm(pw["p_raw"].to_numpy()))


def test_null_case(tmp_path):
    _plan, key, sheet = make_study(tmp_path, null_scorer())
    res = analyse(read_ratings([sheet], key), models_order=MODELS)
    assert (res.friedman["p"] > 0.05).all()
    assert not res.pairwise["significant"].any()
    assert (res.pairwise["p_holm"] > 0.05).all()


def test_default_model_order_is_key_order(study):
    plan, key, sheet = study
    res = analyse(read_ratings([sheet], key))
    assert res.models == tuple(dict.fromkeys(plan["model"]))


def test_incomplete_blocks_dropped_and_counted(known):
    ratings, _ = known
    gone = ((ratings["rater"] == "R1") & (ratings["motion"] == "bowing") & (ratings["model"] == "3")) | (
        (ratings["rater"] == "R2") & (ratings["motion"] == "typing") & (ratings["model"] == "original")
        & (ratings["scale"] == "smooth_jerky"))
    res = analyse(ratings[~gone], models_order=MODELS)
    fr = res.friedman.set_index("scale")
    assert fr.loc["smooth_jerky", "dropped_blocks"] == 2 and fr.loc["smooth_jerky", "n_blocks"] == 18
    assert fr.loc["fast_slow", "dropped_blocks"] == 1 and fr.loc["fast_slow", "n_blocks"] == 19
    pw = res.pairwise
    n14 = pw[(pw["scale"] == "smooth_jerky") & (pw["model_a"] == "1") & (pw["model_b"] == "4")]["n"]
    n13 = pw[(pw["scale"] == "smooth_jerky") & (pw["model_a"] == "1") & (pw["model_b"] == "3")]["n"]
    assert n14.item() == 20 and n13.item() == 19  # pairwise tests use every block with both models


def test_too_few_models_or_blocks(known):
    ratings, _ = known
    res = analyse(ratings, models_order=["1", "4"])
    assert res.friedman["chi2"].isna().all() and res.friedman["p"].isna().all()
    assert res.friedman["note"].str.contains("at least 3 models").all()
    assert len(res.pairwise) == 7 and res.pairwise["significant"].all()
    one_block = ratings[(ratings["rater"] == "R1") & (ratings["motion"] == "bowing")]
    res = analyse(one_block, models_order=MODELS)
    assert res.friedman["p"].isna().all()
    assert res.friedman["note"].str.contains("2 complete").all()


def test_all_zero_differences(known):
    ratings, _ = known
    flat = ratings.assign(score=4)
    res = analyse(flat, models_order=MODELS)
    assert (res.pairwise["p_raw"] == 1).all() and (res.pairwise["rank_biserial"] == 0).all()
    assert (res.friedman["p"] == 1).all()
    assert not res.pairwise["significant"].any()


def test_bad_models_order(known):
    ratings, _ = known
    with pytest.raises(DataError, match="'9' has no ratings"):
        analyse(ratings, models_order=["1", "9"])


# --------------------------------------------------------------------------
# outputs
# --------------------------------------------------------------------------


def test_write_analysis(known, tmp_path):
    from PIL import Image

    ratings, res = known
    out = tmp_path / "out"
    paths = write_analysis(out, res, ratings)
    assert [p.name for p in paths] == list(ANALYSIS_FILES)
    assert all(p.is_file() and p.stat().st_size > 0 for p in paths)
    with Image.open(out / "ratings_boxplots.png") as img:
        img.verify()
    with Image.open(out / "ratings_boxplots.png") as img:
        assert img.size[0] > img.size[1] > 200
    friedman = pd.read_csv(out / "friedman.csv")
    assert list(friedman["scale"]) == list(SCALES)
    pairwise = pd.read_csv(out / "pairwise.csv", dtype={"model_a": str, "model_b": str})
    assert {"median_diff", "p_raw", "p_holm", "rank_biserial", "significant"} <= set(pairwise.columns)
    report = (out / "ratings_report.md").read_text()
    assert "Friedman" in report and "Holm" in report and "Small sample" in report
    assert "| Smooth / Jerky | 1 | 4 |" in report
    with pytest.raises(OutputError) as exc:
        write_analysis(out, res, ratings)
    assert "ratings_summary.csv" in str(exc.value) and "use output.force" in str(exc.value)
    assert write_analysis(out, res, ratings, force=True) == paths
    assert [p.name for p in out.glob(".*")] == [".spinedesign-manifest.json"]  # no scratch left


def test_plot_subset_of_scales(known, tmp_path):
    from PIL import Image

    ratings, _ = known
    path = plot_boxes(ratings, tmp_path / "two.png", models_order=MODELS, scales=["smooth_jerky", "fast_slow"])
    with Image.open(path) as img:
        assert img.format == "PNG"
