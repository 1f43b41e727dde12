"""The perception calibration table (simvis.detect.calibration): matching, binning and filling on hand-built cases."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from simvis.detect import calibration as cal

ROOT = Path(__file__).resolve().parents[1]
CAR = [4.5, 1.9, 1.6]


def box(x, y, heading=0.0, size=CAR):
    return [x, y, size[2] / 2, *size, heading]


# ---------------------------------------------------------------- binning
def test_bins_half_open_last_visibility_bin_closed_last_range_bin_open():
    v = cal.bin_index([0.0, 0.1999, 0.2, 0.8, 0.9999, 1.0], cal.VISIBILITY_EDGES, last="closed")
    assert v.tolist() == [0, 0, 1, 4, 4, 4]
    r = cal.bin_index([0.0, 19.99, 20.0, 79.9, 80.0, 120.0, 1e4], cal.RANGE_EDGES_M, last="open")
    assert r.tolist() == [0, 0, 1, 3, 4, 4, 4]


@pytest.mark.parametrize("values,last,msg", [([0.5, 1.01], "closed", r"visibility\[1\] = 1.01"),
                                             ([-0.1], "closed", r"visibility\[0\] = -0.1"),
                                             ([0.3, np.nan], "open", r"visibility\[1\] = nan")])
def test_values_outside_the_bins_are_named(values, last, msg):
    with pytest.raises(ValueError, match=msg):
        cal.bin_index(values, cal.VISIBILITY_EDGES, last=last, name="visibility")


def test_heading_error_wraps_to_a_half_turn():
    got = cal.wrap_half_turn([0.0, 0.3, np.pi - 0.05, -np.pi + 0.05, np.pi / 2, -np.pi / 2, 2 * np.pi + 0.1])
    np.testing.assert_allclose(got, [0.0, 0.3, -0.05, 0.05, np.pi / 2, np.pi / 2, 0.1], atol=1e-12)


# ---------------------------------------------------------------- matching
def hand_frames():
    """Two frames worked by hand (threshold 0.3, IoU 0.5, class-agnostic)."""
    gts = [
        {"boxes": np.array([box(10, 0), box(30, 4)]), "visibility": np.array([0.9, 0.1])},
        {"boxes": np.array([box(50, 0), box(-25, 4)]), "visibility": np.array([0.5, 0.5]),
         "ignore": np.array([True, False])},
    ]
    preds = [
        # A found (0.3 m, 0.1 m, 0.1 rad off); its duplicate at 0.5 finds nothing; B's detection scores 0.2 < 0.3
        {"boxes": np.array([box(10.3, 0.1, 0.1), box(10.1, 0.0), box(30, 4)]), "scores": np.array([0.9, 0.5, 0.2]),
         "visibility": np.array([0.8, 0.7, 0.1])},
        # the don't-care object's detection makes no record; D is detected 0.2 m short, turned by pi - 0.05
        {"boxes": np.array([box(50, 0), box(-25.2, 4.0, np.pi - 0.05)]), "scores": np.array([0.95, 0.6]),
         "visibility": np.array([0.3, 0.55])},
    ]
    return gts, preds


def test_match_objects_on_hand_worked_frames():
    gts, preds = hand_frames()
    rec = cal.match_objects(gts, preds, score_threshold=0.3)
    assert rec["matched"].tolist() == [True, False, True]  # A, B, D (C is don't-care)
    np.testing.assert_allclose(rec["visibility"], [0.9, 0.1, 0.5])
    np.testing.assert_allclose(rec["range"], [10.0, np.hypot(30, 4), np.hypot(25, 4)])
    np.testing.assert_allclose(rec["dx"], [0.3, np.nan, -0.2], atol=1e-12)
    np.testing.assert_allclose(rec["dy"], [0.1, np.nan, 0.0], atol=1e-12)
    np.testing.assert_allclose(rec["heading_error"], [0.1, np.nan, -0.05], atol=1e-12)
    np.testing.assert_allclose(rec["visibility_pred"], [0.8, np.nan, 0.55])


def test_a_lower_threshold_finds_the_low_scoring_detection_and_iou_gates_matches():
    gts, preds = hand_frames()
    assert cal.match_objects(gts, preds, score_threshold=0.1)["matched"].tolist() == [True, True, True]
    far = [{"boxes": np.array([box(11.4, 0)]), "visibility": np.array([1.0])}]
    pr = [{"boxes": np.array([box(10, 0)]), "scores": np.array([0.9])}]
    # a 1.4 m shift of a 4.5 m car: IoU 3.1 / (4.5 + 4.5 - 3.1) = 0.525 -> matched at 0.5, not at 0.53
    assert cal.match_objects(far, pr, score_threshold=0.3, iou_threshold=0.5)["matched"].tolist() == [True]
    assert cal.match_objects(far, pr, score_threshold=0.3, iou_threshold=0.53)["matched"].tolist() == [False]


def test_match_objects_names_bad_input():
    gts, preds = hand_frames()
    with pytest.raises(ValueError, match="2 ground-truth frames but 1"):
        cal.match_objects(gts, preds[:1], score_threshold=0.3)
    bad = [{**preds[0], "scores": np.array([0.9])}, preds[1]]
    with pytest.raises(ValueError, match=r"preds\[0\]: 3 boxes but 1 scores"):
        cal.match_objects(gts, bad, score_threshold=0.3)


# ---------------------------------------------------------------- table and fill
def records(groups):
    """Records from (n, visibility, range, n_matched, dx, dy, heading_error, vis_error) groups."""
    cols = {k: [] for k in cal.RECORD_KEYS}
    for n, v, r, m, dx, dy, he, ve in groups:
        hit = np.arange(n) < m
        cols["visibility"] += [v] * n
        cols["range"] += [r] * n
        cols["matched"] += hit.tolist()
        for key, x in (("dx", dx), ("dy", dy), ("heading_error", he), ("visibility_pred", v + ve)):
            cols[key] += np.where(hit, x, np.nan).tolist()
    return {k: np.asarray(v) for k, v in cols.items()}


def test_table_statistics_and_fill_worked_by_hand():
    # bin (4, 0): 12 objects, 10 found with dx = 0.3, dy = -0.1, heading error alternating +-0.02, visibility
    # error +0.05; bin (0, 2): 10 objects, 3 found
    rec = records([(12, 0.9, 10.0, 10, 0.3, -0.1, 0.02, 0.05), (10, 0.1, 50.0, 3, 1.0, 1.0, 0.2, 0.3)])
    rec["heading_error"][1:10:2] *= -1
    t = cal.calibration_table(rec)
    counts = np.array(t["counts"])
    assert counts.shape == (5, 5) and counts.sum() == 22 and counts[4, 0] == 12 and counts[0, 2] == 10
    recall = np.array(t["recall"])
    assert recall[4, 0] == pytest.approx(10 / 12) and recall[0, 2] == pytest.approx(0.3)
    # recall: row 0 fills along range from its one populated bin; row 1 from the nearest row (0); row 2 ties
    # rows 0 and 4 and takes the more visible one; row 3 from row 4
    np.testing.assert_allclose(recall[0], 0.3)
    np.testing.assert_allclose(recall[1], 0.3)
    np.testing.assert_allclose(recall[2:], 10 / 12)
    filled = np.array(t["filled"])
    assert filled.sum() == 23 and not filled[4, 0] and not filled[0, 2]
    pos = np.array(t["position_sigma_m"])
    np.testing.assert_allclose(pos, np.sqrt((0.3**2 + 0.1**2) / 2))  # every bin from (4, 0): 3 matches < 10
    np.testing.assert_allclose(t["heading_sigma_rad"], 0.02)
    np.testing.assert_allclose(t["visibility_sigma"], 0.05)
    np.testing.assert_allclose(t["visibility_bias"], 0.05)
    ef = np.array(t["errors_filled"])
    assert ef.sum() == 24 and not ef[4, 0]
    assert np.array(t["matched"])[0, 2] == 3


def test_fill_prefers_the_nearer_range_then_the_shorter_range():
    v = np.array([[1.0, np.nan, 3.0, np.nan, np.nan]])
    np.testing.assert_allclose(cal.fill_nearest(v, np.isfinite(v)), [[1.0, 1.0, 3.0, 3.0, 3.0]])
    with pytest.raises(ValueError, match="no populated bin"):
        cal.fill_nearest(v, np.zeros_like(v, bool))


def test_bias_and_sigma_differ_for_mixed_errors():
    rec = records([(10, 0.5, 30.0, 10, 0.0, 0.0, 0.0, 0.1), (10, 0.5, 30.0, 10, 0.0, 0.0, 0.0, -0.3)])
    t = cal.calibration_table(rec)
    assert t["visibility_bias"][2][1] == pytest.approx(-0.1)
    assert t["visibility_sigma"][2][1] == pytest.approx(np.sqrt((0.1**2 + 0.3**2) / 2))


def test_table_names_missing_keys():
    rec = records([(10, 0.5, 30.0, 10, 0.0, 0.0, 0.0, 0.1)])
    del rec["dx"]
    with pytest.raises(ValueError, match="missing key 'dx'"):
        cal.calibration_table(rec)


# ---------------------------------------------------------------- the shipped file
def test_shipped_calibration_file_has_the_schema():
    path = ROOT / "simvis" / "data" / "perception_calibration.json"
    d = json.loads(path.read_text())
    assert d["version"] == cal.SCHEMA_VERSION
    assert d["visibility_edges"] == list(cal.VISIBILITY_EDGES) and d["range_edges_m"] == list(cal.RANGE_EDGES_M)
    for key in ("detector", "frames", "seeds", "commit", "command"):
        assert key in d["source"], key
    assert min(d["source"]["seeds"]) >= 100_000  # held out: training seeds start at 0 and stay below
    shape = (len(d["visibility_edges"]) - 1, len(d["range_edges_m"]) - 1)
    for key in ("recall", "position_sigma_m", "heading_sigma_rad", "visibility_sigma", "visibility_bias", "counts",
                "filled"):
        a = np.array(d[key])
        assert a.shape == shape, key
        if key != "filled":
            assert np.isfinite(a).all(), key
    r = np.array(d["recall"])
    assert ((r >= 0) & (r <= 1)).all()
    assert np.array_equal(np.array(d["filled"]), np.array(d["counts"]) < d["matching"]["min_count"])
    assert (np.array(d["position_sigma_m"]) > 0).all() and (np.abs(d["heading_sigma_rad"]) <= np.pi / 2).all()
