"""Spine points (study.markers): parsing marker specs, spine positions from a
trial, and the spine's length, on small hand-built inputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from spinedesign.errors import MarkerError
from spinedesign.recordings.trial import Trial
from spinedesign.study.markers import SpinePoint, parse_markers, spine_length, spine_positions


def _one_line(excinfo) -> str:
    """The message of a MarkerError, checked to be one line."""
    msg = str(excinfo.value)
    assert "\n" not in msg and msg.strip() == msg, msg
    return msg


# --- parse_markers: what is accepted -----------------------------------------------------------------


def test_plain_labels_bottom_to_top():
    assert parse_markers("L5,T10,C7") == (SpinePoint("L5", ("L5",)), SpinePoint("T10", ("T10",)),
                                          SpinePoint("C7", ("C7",)))


def test_named_virtual_marker_is_the_mean_of_its_labels():
    points = parse_markers("SACR=mean(LPSI,RPSI),T10,C7")
    assert points[0] == SpinePoint("SACR", ("LPSI", "RPSI"))
    assert [p.name for p in points] == ["SACR", "T10", "C7"]
    assert points[1].labels == ("T10",)


def test_unnamed_mean_is_named_after_its_labels():
    points = parse_markers("mean(LPSI,RPSI),C7")
    assert points[0] == SpinePoint("mean(LPSI,RPSI)", ("LPSI", "RPSI"))
    # The mean of one label is just that label.
    assert parse_markers("mean(L5),C7")[0] == SpinePoint("L5", ("L5",))


def test_a_plain_label_may_be_named():
    assert parse_markers("BASE=L5,TOP=C7") == (SpinePoint("BASE", ("L5",)), SpinePoint("TOP", ("C7",)))


def test_outer_whitespace_is_removed_inner_spaces_are_kept():
    points = parse_markers("  SACR = mean( LPSI ,  RPSI ) ,\tr should , T10  ")
    assert points == (SpinePoint("SACR", ("LPSI", "RPSI")), SpinePoint("r should", ("r should",)),
                      SpinePoint("T10", ("T10",)))


def test_a_trailing_comma_and_empty_mean_entries_are_ignored():
    assert parse_markers("A,B,") == (SpinePoint("A", ("A",)), SpinePoint("B", ("B",)))
    assert parse_markers("S=mean(A,,B),C")[0] == SpinePoint("S", ("A", "B"))
    assert parse_markers('S=mean(A,"",B),C')[0] == SpinePoint("S", ("A", "B"))  # an empty quoted label too


def test_quoted_labels_hold_commas_brackets_and_outer_spaces():
    points = parse_markers('"a,b",SACR=mean("l asis","r asis"),"Skel 1:(L4)"," C7 "')
    assert points == (SpinePoint("a,b", ("a,b",)), SpinePoint("SACR", ("l asis", "r asis")),
                      SpinePoint("Skel 1:(L4)", ("Skel 1:(L4)",)), SpinePoint(" C7 ", (" C7 ",)))


def test_a_list_of_point_strings_is_stripped_and_not_split():
    points = parse_markers([" SACR=mean(LPSI,RPSI) ", "T10", "C7 "])
    assert [p.name for p in points] == ["SACR", "T10", "C7"]
    assert points[0].labels == ("LPSI", "RPSI")
    # A list item is one point even when it holds a comma (it is then not a label).
    with pytest.raises(MarkerError, match="cannot read 'A,B'"):
        parse_markers(["A,B", "C"])


# --- parse_markers: what is refused, in one line naming the option and the marker --------------------


@pytest.mark.parametrize("spec, needle", [
    ("C7", "need at least 2 spine markers, bottom to top (got 1)"),
    ("", "need at least 2 spine markers, bottom to top (got 0)"),
    ("T10,T10", "marker 'T10' appears twice"),
    ("S=L5,S=C7", "marker 'S' appears twice"),
    ("SACR=mean(LPSI,RPSI),LPSI", "recorded marker 'LPSI' is used by two spine points"),
    ("A=mean(L5,T10),B=mean(T10,C7)", "recorded marker 'T10' is used by two spine points"),
    ("mean(LPSI,LPSI),C7", "'mean(LPSI,LPSI)' lists a marker twice"),
    ("mean(),C7", "'mean()' averages no markers"),
    ('mean(""),C7', "'mean(\"\")' averages no markers"),
    ("S=mean( , ),C7", "'S=mean( , )' averages no markers"),
    ("L5,,C7", "cannot read ''; expected LABEL, mean(A,B) or NAME=mean(A,B)"),
    ("L5, ,C7", "cannot read ''"),
    ("L5(1),C7", "cannot read 'L5(1)'"),
    ("max(A,B),C7", "cannot read 'max(A,B)'"),
    ("=mean(A,B),C7", "cannot read '=mean(A,B)'"),
    ("S=mean(A,B,C7", "cannot read 'S=mean(A,B,C7'"),
    ("A=B=C,C7", "cannot read 'A=B=C'"),
    ('"L5,C7', "cannot read '\"L5,C7'; a double quote is not closed"),
])
def test_bad_specs_are_refused_in_one_line(spec, needle):
    with pytest.raises(MarkerError) as excinfo:
        parse_markers(spec)
    msg = _one_line(excinfo)
    assert msg.startswith("problem.markers: ")
    assert needle in msg


def test_the_message_names_the_option_given():
    with pytest.raises(MarkerError) as excinfo:
        parse_markers("C7", option="markers (problem.toml)")
    assert _one_line(excinfo).startswith("markers (problem.toml): need at least 2")


# --- spine_positions ---------------------------------------------------------------------------------


def _trial(n: int = 4, source: Path | None = None, **labels_extra) -> Trial:
    """Four markers that move by frame: LPSI and RPSI 0.2 m apart in y around
    x = 0.1 k, T10 and C7 above them; positions[k] known exactly."""
    labels = ("LPSI", "RPSI", "T10", "C7")
    pos = np.empty((n, 4, 3))
    for k in range(n):
        x = 0.1 * k
        pos[k] = [[x, 0.1, 1.0], [x, -0.1, 1.0], [x - 0.05, 0.0, 1.3], [x - 0.02, 0.0, 1.5]]
    return Trial("walk", labels, pos, 100.0, source=source)


def test_spine_positions_take_plain_markers_and_means():
    t = _trial()
    out = spine_positions(t, parse_markers("SACR=mean(LPSI,RPSI),T10,C7"))
    assert out.shape == (4, 3, 3)
    np.testing.assert_allclose(out[:, 0], [[0.1 * k, 0.0, 1.0] for k in range(4)], atol=1e-15)
    np.testing.assert_array_equal(out[:, 1], t.positions[:, 2])
    np.testing.assert_array_equal(out[:, 2], t.positions[:, 3])
    np.testing.assert_allclose(out[2], [[0.2, 0.0, 1.0], [0.15, 0.0, 1.3], [0.18, 0.0, 1.5]])


def test_a_mean_is_missing_where_any_of_its_markers_is():
    t = _trial()
    t.positions[1, 0] = np.nan  # LPSI missing in frame 1
    t.positions[3, 3] = np.nan  # C7 missing in frame 3
    out = spine_positions(t, parse_markers("SACR=mean(LPSI,RPSI),T10,C7"))
    assert np.isnan(out[1, 0]).all()
    assert not np.isnan(out[[0, 2, 3], 0]).any()
    assert np.isnan(out[3, 2]).all() and not np.isnan(out[:3, 2]).any()
    assert not np.isnan(out[:, 1]).any()
    np.testing.assert_allclose(out[2, 0], [0.2, 0.0, 1.0])


def test_an_unknown_marker_is_named_with_the_file_and_its_labels():
    t = _trial(source=Path("lab") / "walk.trc")
    with pytest.raises(MarkerError) as excinfo:
        spine_positions(t, parse_markers("SACR=mean(LPSI,RASI),C7"))
    msg = _one_line(excinfo)
    assert msg == f"{Path('lab') / 'walk.trc'}: no marker 'RASI' (has: LPSI, RPSI, T10, C7)"


def test_without_a_source_the_trial_name_is_used():
    with pytest.raises(MarkerError) as excinfo:
        spine_positions(_trial(), parse_markers("L5,C7"))
    assert _one_line(excinfo).startswith("walk: no marker 'L5'")


def test_a_long_label_list_is_cut_and_odd_labels_are_quoted():
    labels = tuple(f"M{i}" for i in range(20))
    odd = ("bad\nlabel",) + labels[1:]
    t = Trial("t", odd, np.zeros((3, 20, 3)), 100.0)
    with pytest.raises(MarkerError) as excinfo:
        spine_positions(t, parse_markers("X,M2"))
    msg = _one_line(excinfo)
    assert msg.startswith("t: no marker 'X' (has: 'bad\\nlabel', M1, M2, ")
    assert msg.endswith("M11, ... (20 in all))")
    assert "M12" not in msg


def test_a_label_repeated_in_the_file_is_ambiguous():
    t = Trial("rep", ("L5", "C7", "C7"), np.zeros((2, 3, 3)), 100.0)
    with pytest.raises(MarkerError) as excinfo:
        spine_positions(t, parse_markers("L5,C7"))
    msg = _one_line(excinfo)
    assert msg.startswith("rep: marker label 'C7' appears 2 times in the file")


def test_a_point_never_observed_is_refused():
    t = _trial()
    t.positions[:, 3] = np.nan
    with pytest.raises(MarkerError) as excinfo:
        spine_positions(t, parse_markers("SACR=mean(LPSI,RPSI),C7"))
    assert _one_line(excinfo) == "walk: marker 'C7' is missing in every frame"
    # A mean whose markers are never seen together is never observed either.
    t = _trial()
    t.positions[::2, 0] = np.nan
    t.positions[1::2, 1] = np.nan
    with pytest.raises(MarkerError, match="marker 'SACR' is missing in every frame"):
        spine_positions(t, parse_markers("SACR=mean(LPSI,RPSI),C7"))


# --- spine_length ------------------------------------------------------------------------------------


def test_spine_length_is_the_median_summed_length_over_frames():
    pos = np.zeros((3, 3, 3))
    for k, top in enumerate((0.3, 0.6, 0.35)):  # lengths 0.3, 0.6, 0.35: median 0.35 (the mean would be 0.417)
        pos[k] = [[0, 0, 0], [0.0, 0.0, 0.1], [0.0, 0.0, top]]
    assert spine_length(pos) == pytest.approx(0.35)
    # Along a bent line the segments add up: 3-4-5 triangles.
    bent = np.array([[[0, 0, 0], [0.3, 0.0, 0.4], [0.3, 0.0, 0.9]]], float)
    assert spine_length(bent) == pytest.approx(1.0)


def test_spine_length_works_in_the_plane():
    xy = np.array([[[0.0, 0.0], [0.03, 0.04], [0.03, 0.14]]] * 2)
    assert spine_length(xy) == pytest.approx(0.15)


def test_spine_length_skips_frames_without_a_complete_pair():
    nan = np.nan
    pos = np.array([
        [[0, 0, 0], [0, 0, 0.1], [0, 0, 0.3]],        # 0.3
        [[0, 0, 0], [nan, nan, nan], [0, 0, 0.3]],    # no complete pair: does not count
        [[0, 0, 0], [0, 0, 0.1], [nan, nan, nan]],    # only the first pair: 0.1
        [[0, 0, 0], [0, 0, 0.2], [0, 0, 0.6]],        # 0.6
    ])
    assert spine_length(pos) == pytest.approx(0.3)  # median of 0.3, 0.1, 0.6 (a NaN frame as 0 would make it 0.2)
    assert spine_length(pos[[0, 1, 2]]) == pytest.approx(0.2)  # median of 0.3, 0.1


def test_spine_length_is_nan_without_any_measured_frame():
    pos = np.full((4, 3, 3), np.nan)
    pos[:, 0] = 0.0
    assert np.isnan(spine_length(pos))
