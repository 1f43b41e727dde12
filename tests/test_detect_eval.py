"""Rotated IoU against hand-computed cases, official AP on perfect / shifted / partial predictions, visibility error.

The official rule itself is tested in tests/test_kitti_metric.py."""

import numpy as np
import pytest

from simvis.detect.evaluation import (
    ap_interpolated_r40,
    bev_iou,
    evaluate,
    iou_3d,
    uniform_random_error,
    visibility_errors,
)

CAR = [10.0, 2.0, 0.8, 4.0, 2.0, 1.6, 0.3]


def test_iou_hand_computed():
    a = np.array([CAR])
    assert bev_iou(a, a)[0, 0] == pytest.approx(1.0)
    assert iou_3d(a, a)[0, 0] == pytest.approx(1.0)
    # shifted by half its length along its own heading: overlap 1/2, union 3/2 -> 1/3
    h = CAR[6]
    shifted = np.array([[CAR[0] + 2.0 * np.cos(h), CAR[1] + 2.0 * np.sin(h), *CAR[2:]]])
    assert bev_iou(a, shifted)[0, 0] == pytest.approx(1 / 3)
    # same footprint, half its height higher: 3D IoU 1/3, BEV IoU 1
    up = np.array([[*CAR[:2], CAR[2] + 0.8, *CAR[3:]]])
    assert bev_iou(a, up)[0, 0] == pytest.approx(1.0)
    assert iou_3d(a, up)[0, 0] == pytest.approx(1 / 3)
    # a 4 x 2 cross: the same box turned by 90 deg about its centre overlaps in a 2 x 2 square: 4 / (8 + 8 - 4)
    turned = np.array([[*CAR[:6], CAR[6] + np.pi / 2]])
    assert bev_iou(a, turned)[0, 0] == pytest.approx(1 / 3)
    # heading + pi is the same footprint
    flipped = np.array([[*CAR[:6], CAR[6] + np.pi]])
    assert bev_iou(a, flipped)[0, 0] == pytest.approx(1.0)
    # disjoint
    far = np.array([[CAR[0] + 10, *CAR[1:]]])
    assert bev_iou(a, far)[0, 0] == 0.0 and iou_3d(a, far)[0, 0] == 0.0
    # shapes (N, M), empty sides
    assert bev_iou(np.array([CAR, CAR]), np.zeros((0, 7))).shape == (2, 0)


def test_iou_rejects_bad_boxes_by_row():
    with pytest.raises(ValueError, match="row 1"):
        bev_iou(np.array([CAR, [0, 0, 0, -1, 1, 1, 0]]), np.array([CAR]))


def _scene(rng, n=6):
    boxes = np.column_stack(
        [rng.uniform(-30, 30, n), rng.uniform(-10, 10, n), np.full(n, 0.8),
         rng.uniform(4, 5, n), rng.uniform(1.8, 2, n), rng.uniform(1.4, 1.7, n), rng.uniform(-0.1, 0.1, n)]
    )
    boxes[:, 0] = np.arange(n) * 12.0 - 30  # well apart
    return boxes


def _frames(rng, n_frames=30):
    gts = []
    for f in range(n_frames):
        b = _scene(rng)
        # 60 boxes of each class over the 30 frames: above 40, so a perfect detector scores 100 (see below)
        gts.append({"boxes": b, "labels": (np.arange(len(b)) + f) % 3, "visibility": rng.uniform(0, 1, len(b))})
    return gts


def test_ap_perfect_is_100_and_shifted_beyond_threshold_is_0():
    rng = np.random.default_rng(0)
    gts = _frames(rng)
    perfect = [{**g, "scores": rng.uniform(0.2, 1, len(g["boxes"]))} for g in gts]
    res = evaluate(gts, perfect, ["car", "truck", "motorcycle"])
    for kind in ("bev", "3d"):
        for c in ("car", "truck", "motorcycle"):
            assert res["ap"][kind][c] == pytest.approx(100.0)
            assert res["ap_r11"][kind][c] == pytest.approx(100.0)
    assert res["n_gt"] == {"car": 60, "truck": 60, "motorcycle": 60}
    # a lateral shift of 0.3 of the width keeps the BEV IoU at 0.7/1.3 = 0.54: below 0.7, above 0.5
    shifted = []
    for p in perfect:
        b = p["boxes"].copy()
        b[:, 0] += 0.3 * b[:, 3] * np.cos(b[:, 6])
        b[:, 1] += 0.3 * b[:, 3] * np.sin(b[:, 6])
        shifted.append({**p, "boxes": b})
    res = evaluate(gts, shifted, ["car", "truck", "motorcycle"])
    assert res["ap"]["bev"]["car"] == 0.0 and res["ap"]["bev"]["truck"] == 0.0
    assert res["ap"]["bev"]["motorcycle"] == pytest.approx(100.0)  # IoU 0.5 threshold
    # visibility of the true positives is carried through unchanged
    tv = res["tp_visibility"]["motorcycle"]
    assert len(tv["gt"]) == 60 and np.allclose(tv["gt"], tv["pred"])


def test_perfect_detection_of_few_boxes_is_below_100_as_in_the_devkit():
    # the devkit indexes precision by threshold number: 10 true positives fill entries 0..9 -> 9 / 40
    rng = np.random.default_rng(1)
    gts = _frames(rng, n_frames=5)  # 10 boxes per class
    perfect = [{**g, "scores": rng.uniform(0.2, 1, len(g["boxes"]))} for g in gts]
    res = evaluate(gts, perfect, ["car", "truck", "motorcycle"])
    assert res["ap"]["bev"]["car"] == pytest.approx(100 * 9 / 40)
    assert res["ap_r11"]["bev"]["car"] == pytest.approx(100 * 3 / 11)  # entries 0, 4, 8


def test_ap_partial_recall_false_positives_duplicates_and_classes():
    cars = [[x, 2.0, 0.8, 4.0, 2.0, 1.6, 0.0] for x in np.arange(0, 800, 10.0)]  # 80 cars in one frame
    gt = [{"boxes": np.array(cars), "labels": np.zeros(80, int)}]
    # the first 40 found, precision 1: 40 / 80 = recall position 20 -> entries 0..20 are 1 -> 20 / 40
    pred = [{"boxes": np.array(cars[:40]), "labels": np.zeros(40, int), "scores": np.linspace(0.9, 0.5, 40)}]
    assert evaluate(gt, pred, ["car"])["ap"]["bev"]["car"] == pytest.approx(50.0)
    # a duplicate of each found box scored 1e-3 below it (the score spacing is 0.0103): the thresholds are the
    # scores of true positives i = 0, 1, 3, ..., 39 (recall positions 0..20); at the score of true positive i,
    # i + 1 true and i duplicate boxes pass -> entry k (i = 2k - 1) has precision 2k / (4k - 1)
    dup = [{"boxes": np.array(cars[:40] * 2), "labels": np.zeros(80, int),
            "scores": np.concatenate([np.linspace(0.9, 0.5, 40), np.linspace(0.9, 0.5, 40) - 1e-3])}]
    expected = 100 * sum(2 * k / (4 * k - 1) for k in range(1, 21)) / 40
    assert evaluate(gt, dup, ["car"])["ap"]["bev"]["car"] == pytest.approx(expected)
    # wrong class is not a match
    wrong = [{**pred[0], "labels": np.ones(40, int)}]
    assert evaluate(gt, wrong, ["car", "truck"])["ap"]["bev"]["car"] == 0.0
    assert np.isnan(evaluate(gt, wrong, ["car", "truck"])["ap"]["bev"]["truck"])  # no truck ground truth


def test_ignored_ground_truth_is_neither_missed_nor_a_false_positive():
    cars = np.array([[x, 2.0, 0.8, 4.0, 2.0, 1.6, 0.0] for x in np.arange(0, 500, 10.0)])  # 50 cars
    ignore = np.zeros(50, bool)
    ignore[-1] = True
    gt = [{"boxes": cars, "labels": np.zeros(50, int), "ignore": ignore}]
    scores = np.linspace(0.9, 0.2, 50)
    only_counted = [{"boxes": cars[:49], "labels": np.zeros(49, int), "scores": scores[:49]}]
    both = [{"boxes": cars, "labels": np.zeros(50, int), "scores": scores[::-1]}]
    assert evaluate(gt, only_counted, ["car"])["ap"]["bev"]["car"] == pytest.approx(100.0)
    assert evaluate(gt, both, ["car"])["ap"]["bev"]["car"] == pytest.approx(100.0)
    no_ignore = [{"boxes": cars, "labels": np.zeros(50, int)}]
    assert evaluate(no_ignore, only_counted, ["car"])["ap"]["bev"]["car"] < 100.0


def test_textbook_ap_direct():
    assert ap_interpolated_r40(np.array([True, True]), np.array([0.9, 0.8]), 2) == pytest.approx(100.0)
    assert ap_interpolated_r40(np.array([False, True]), np.array([0.9, 0.8]), 1) == pytest.approx(50.0)
    assert ap_interpolated_r40(np.zeros(0, bool), np.zeros(0), 3) == 0.0
    assert np.isnan(ap_interpolated_r40(np.zeros(0, bool), np.zeros(0), 0))


def test_evaluate_names_bad_frames():
    gt = [{"boxes": np.array([CAR]), "labels": np.array([0, 0])}]
    with pytest.raises(ValueError, match=r"gts\[0\]: 1 boxes but 2 labels"):
        evaluate(gt, [{"boxes": np.zeros((0, 7)), "labels": [], "scores": []}], ["car"])


def test_uniform_random_error_matches_monte_carlo():
    rng = np.random.default_rng(0)
    for v in (0.0, 0.3, 0.5, 0.9, 1.0):
        mc = np.abs(rng.uniform(0, 1, 200_000) - v).mean()
        assert uniform_random_error(v) == pytest.approx(mc, abs=0.003)


def test_visibility_errors_per_level():
    gt = np.array([0.1, 0.5, 0.7, 0.95, 1.0])
    pred = gt + np.array([0.1, -0.1, 0.0, 0.05, -0.2])
    res = visibility_errors(gt, pred, train_mean=0.8)
    assert res["all"]["n"] == 5 and res["all"]["model"] == pytest.approx(0.09)
    assert res["v1"]["n"] == 1 and res["v1"]["model"] == pytest.approx(0.1)
    assert res["v4"]["n"] == 2 and res["v4"]["model"] == pytest.approx(0.125)
    assert res["v4"]["mean"] == pytest.approx((0.15 + 0.2) / 2)
    assert res["v2"]["random"] == pytest.approx(0.25)
    with pytest.raises(ValueError, match="not in"):
        visibility_errors([1.5], [1.0], 0.5)
