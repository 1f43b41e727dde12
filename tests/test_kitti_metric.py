"""KITTI's official AP (simvis.detect.kitti) on cases worked by hand from the devkit's rule.

Each case states the devkit's steps (thresholds from recall positions, matching, precision indexed by threshold
number) and the numbers they give; none is derived from the implementation under test.
"""

from __future__ import annotations

import numpy as np
import pytest

from simvis.detect.kitti import COUNTS, DONT_CARE, OTHER, frame_statistics, kitti_ap, kitti_thresholds


def diagonal_frames(n_gt: int, n_found: int, fp_scores=()):
    """One frame: ``n_gt`` boxes; the first ``n_found`` matched (IoU 0.9) by detections of decreasing score,
    plus false positives (IoU 0) with the given scores."""
    tp_scores = np.linspace(0.99, 0.5, n_found) if n_found else np.zeros(0)
    scores = np.concatenate([tp_scores, np.asarray(fp_scores, float)])
    ov = np.zeros((n_gt, len(scores)))
    ov[np.arange(n_found), np.arange(n_found)] = 0.9
    return [ov], [scores], [np.zeros(n_gt, np.int8)]


# ---------------------------------------------------------------- thresholds (step 2)
def test_thresholds_when_the_maximum_recall_lies_between_two_recall_positions():
    # 80 boxes, 53 found: recall 53/80 = 0.6625, between positions 26 (0.65) and 27 (0.675). Walking the sorted
    # true positives: i = 0 kept (position 0), then every second one (i = 1, 3, ..., 51 give recall k/40 for
    # k = 1..26) and the last (i = 52) always: 1 + 26 + 1 = 28 thresholds
    scores = np.linspace(0.99, 0.5, 53)
    t = kitti_thresholds(scores, 80)
    np.testing.assert_array_equal(t, scores[[0, *range(1, 52, 2), 52]])


def test_thresholds_of_a_tiny_ground_truth_count_keep_every_true_positive():
    np.testing.assert_array_equal(kitti_thresholds([0.3, 0.9, 0.5], 3), [0.9, 0.5, 0.3])  # sorted, all kept
    np.testing.assert_array_equal(kitti_thresholds([0.7], 10), [0.7])  # the last is always kept
    assert len(kitti_thresholds([], 5)) == 0
    with pytest.raises(ValueError, match="n_gt"):
        kitti_thresholds([0.5], 0)


def test_at_most_41_thresholds():
    for n in (41, 100, 1000):
        assert len(kitti_thresholds(np.linspace(1, 0, n), n)) == 41


# ---------------------------------------------------------------- AP (steps 3-4)
def test_max_recall_between_positions_credits_the_last_true_positive():
    # precision 1 at all 28 thresholds: entries 0..27 -> R40 = 27/40 (the textbook rule: 26/40, recall 0.6625
    # does not reach position 27); R11 entries 0, 4, ..., 24 -> 7/11
    r = kitti_ap(*diagonal_frames(80, 53), min_overlap=0.7)
    assert r["ap_r40"] == pytest.approx(67.5)
    assert r["ap_r11"] == pytest.approx(100 * 7 / 11)
    assert r["n_gt"] == 80 and r["recall"][27] == pytest.approx(53 / 80) and r["recall"][28] == 0.0


def test_tiny_ground_truth_count():
    # 3 boxes, found by the detections scored 0.99 and 0.5, a false positive at 0.7 between them: thresholds
    # [0.99, 0.5]; precision 1 (1 of 1) and 2/3 (2 of 3) at entries 0 and 1, 0 beyond.
    # R40 = (2/3) / 40; R11 = (1 + 0 ...) / 11
    r = kitti_ap(*diagonal_frames(3, 2, fp_scores=[0.7]), min_overlap=0.7)
    np.testing.assert_allclose(r["thresholds"], [0.99, 0.5])
    np.testing.assert_allclose(r["precision"][:3], [1.0, 2 / 3, 0.0])
    assert r["ap_r40"] == pytest.approx(100 * (2 / 3) / 40)
    assert r["ap_r11"] == pytest.approx(100 / 11)
    # 4 boxes, 3 found, no false positive: entries 0..2 -> R40 = 2/40, R11 = 1/11
    r = kitti_ap(*diagonal_frames(4, 3), min_overlap=0.7)
    assert r["ap_r40"] == pytest.approx(5.0) and r["ap_r11"] == pytest.approx(100 / 11)


def test_perfect_detection_scores_100_only_from_41_boxes():
    # 40 boxes: 40 thresholds, entries 0..39 -> 39/40; 41 boxes: 41 thresholds -> 40/40
    assert kitti_ap(*diagonal_frames(40, 40), min_overlap=0.7)["ap_r40"] == pytest.approx(97.5)
    assert kitti_ap(*diagonal_frames(41, 41), min_overlap=0.7)["ap_r40"] == pytest.approx(100.0)
    assert kitti_ap(*diagonal_frames(41, 41), min_overlap=0.7)["ap_r11"] == pytest.approx(100.0)


def test_false_positive_above_the_true_positives_and_running_maximum():
    # 100 boxes, all found (scores 0.99 .. 0.5), one false positive at 1.0 above all: every threshold keeps it.
    # The 41 thresholds are the true positives i = 0 (recall 0.01) and i = 2.5k - 1 rounded as the rule walks;
    # precision at threshold k: tp_k / (tp_k + 1), increasing with k -> the running maximum from the right makes
    # every entry the last one's, 100/101, except that entry 0 keeps max(...) too
    r = kitti_ap(*diagonal_frames(100, 100, fp_scores=[1.0]), min_overlap=0.7)
    assert len(r["thresholds"]) == 41 and r["tp"][-1] == 100 and r["fp"][-1] == 1
    np.testing.assert_allclose(r["precision"], 100 / 101)
    assert r["ap_r40"] == pytest.approx(100 * 100 / 101)


def test_no_ground_truth_is_nan_and_no_detection_is_zero():
    assert np.isnan(kitti_ap([np.zeros((0, 2))], [np.array([0.5, 0.4])], [np.zeros(0)], 0.7)["ap_r40"])
    r = kitti_ap([np.zeros((5, 0))], [np.zeros(0)], [np.zeros(5)], 0.7)
    assert r["ap_r40"] == 0.0 and r["ap_r11"] == 0.0


# ---------------------------------------------------------------- matching (steps 1 and 3)
def test_boxes_are_served_in_order_and_score_then_overlap_decide():
    # d0 overlaps A 0.8 and B 0.9; d1 overlaps B 0.75 only. In order [A, B]: A takes d0, B takes d1 -> 2 true
    # positives. In order [B, A]: B takes d0 (step 1: higher score; step 3: higher IoU), A finds nothing -> 1
    ov_ab = np.array([[0.8, 0.0], [0.9, 0.75]])
    scores = np.array([0.9, 0.6])
    counts = np.zeros(2, np.int8)
    assert frame_statistics(ov_ab, scores, counts, 0.7, None)[:3] == (2, 0, 0)
    assert frame_statistics(ov_ab, scores, counts, 0.7, 0.0)[:3] == (2, 0, 0)
    tp, fp, fn, pairs = frame_statistics(ov_ab[::-1], scores, counts, 0.7, 0.0)
    assert (tp, fp, fn) == (1, 1, 1) and pairs.tolist() == [[0, 0]]


def test_step1_takes_the_highest_score_step3_the_highest_overlap():
    ov = np.array([[0.95, 0.75]])  # d0: IoU 0.95, score 0.6; d1: IoU 0.75, score 0.9
    scores = np.array([0.6, 0.9])
    assert frame_statistics(ov, scores, np.zeros(1, np.int8), 0.7, None)[3].tolist() == [[0, 1]]
    tp, fp, fn, pairs = frame_statistics(ov, scores, np.zeros(1, np.int8), 0.7, 0.0)
    assert pairs.tolist() == [[0, 0]] and (tp, fp, fn) == (1, 1, 0)
    # at a threshold of 0.7, d0 is dropped: d1 is the true positive, no false positive
    assert frame_statistics(ov, scores, np.zeros(1, np.int8), 0.7, 0.7)[:3] == (1, 0, 0)


def test_overlap_must_exceed_the_threshold_strictly():
    ov = np.array([[0.7]])
    assert frame_statistics(ov, np.array([0.9]), np.zeros(1, np.int8), 0.7, 0.0)[:3] == (0, 1, 1)
    assert frame_statistics(ov, np.array([0.9]), np.zeros(1, np.int8), 0.69, 0.0)[:3] == (1, 0, 0)


def test_dont_care_absorbs_a_detection_and_other_classes_are_skipped():
    ov = np.array([[0.9], [0.9]])
    s = np.array([0.8])
    # a don't-care box first takes the detection: no true positive, no false positive, the box that counts is
    # missed
    assert frame_statistics(ov, s, np.array([DONT_CARE, COUNTS], np.int8), 0.7, 0.0)[:3] == (0, 0, 1)
    # a box of another class is skipped: the detection goes to the box that counts
    assert frame_statistics(ov, s, np.array([OTHER, COUNTS], np.int8), 0.7, 0.0)[:3] == (1, 0, 0)
    # a don't-care box is never missed
    assert frame_statistics(np.zeros((1, 0)), np.zeros(0), np.array([DONT_CARE], np.int8), 0.7, 0.0)[:3] == (0, 0, 0)


def test_scores_below_the_threshold_are_neither_matched_nor_false_positives():
    ov = np.array([[0.9, 0.0, 0.0]])
    s = np.array([0.5, 0.4, 0.6])
    assert frame_statistics(ov, s, np.zeros(1, np.int8), 0.7, 0.5)[:3] == (1, 1, 0)  # 0.4 dropped, 0.6 is a FP
    assert frame_statistics(ov, s, np.zeros(1, np.int8), 0.7, 0.55)[:3] == (0, 1, 1)


def test_bad_states_are_named():
    with pytest.raises(ValueError, match=r"gt_states\[0\]"):
        kitti_ap([np.zeros((1, 0))], [np.zeros(0)], [np.array([2])], 0.7)
