"""Baselines of the visibility head: class-agnostic NMS, the algorithm on detections, the threshold choice,
and off-grid ground truth as don't-care."""

from __future__ import annotations

import numpy as np
import pytest

from simvis import visibility
from simvis.detect import DetectorConfig
from simvis.detect.baselines import (
    algorithm_on_detections,
    choose_score_threshold,
    class_agnostic_nms,
    select_detections,
)
from simvis.detect.data import ground_truth
from simvis.detect.evaluation import evaluate

ORIGIN = (0.0, 0.0, 1.8)
CAR_AT_15 = [15.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0]
TRUCK_TWIN = [15.3, 0.0, 1.0, 5.5, 2.1, 2.0, 0.0]


def test_nms_removes_duplicates_across_classes_and_keeps_apart_boxes():
    boxes = np.array([CAR_AT_15, TRUCK_TWIN, [40.0, 0, 0.8, 4.5, 1.9, 1.6, 0], [40.0, 3.5, 0.8, 4.5, 1.9, 1.6, 0]])
    assert class_agnostic_nms(boxes, [0.5, 0.6, 0.4, 0.3]).tolist() == [1, 2, 3]
    assert class_agnostic_nms(boxes, [0.7, 0.6, 0.4, 0.3]).tolist() == [0, 2, 3]
    assert len(class_agnostic_nms(np.zeros((0, 7)), [])) == 0
    with pytest.raises(ValueError, match="2 boxes but 1 scores"):
        class_agnostic_nms(boxes[:2], [0.5])


def test_the_issue_duplicate_hides_the_car_without_nms_but_not_with_it():
    pred = {"boxes": np.array([CAR_AT_15, TRUCK_TWIN]), "labels": np.array([0, 1]), "scores": np.array([0.5, 0.45])}
    raw = algorithm_on_detections(pred, 0.3, ORIGIN, nms_iou=None)
    assert raw["visibility"][0] == pytest.approx(0.0, abs=1e-9)  # the car sits inside its truck twin's shadow
    kept = algorithm_on_detections(pred, 0.3, ORIGIN)
    assert kept["labels"].tolist() == [0] and kept["visibility"][0] == pytest.approx(1.0)


def test_select_filters_every_column_by_score_and_sorts():
    pred = {"boxes": np.array([CAR_AT_15, [40.0, 0, 0.8, 4.5, 1.9, 1.6, 0], [-20.0, 4, 0.8, 4.5, 1.9, 1.6, 0]]),
            "labels": np.array([0, 1, 2]), "scores": np.array([0.2, 0.9, 0.5]), "visibility": np.array([0.1, 0.2, 0.3])}
    s = select_detections(pred, 0.3)
    assert s["labels"].tolist() == [1, 2] and s["visibility"].tolist() == [0.2, 0.3]


def test_algorithm_on_exact_detections_equals_the_exact_visibility():
    boxes = np.array([CAR_AT_15, [30.0, 0.3, 0.8, 4.5, 1.9, 1.6, 0], [22.0, -4, 0.8, 4.5, 1.9, 1.6, 0]])
    pred = {"boxes": boxes, "labels": np.zeros(3, int), "scores": np.array([0.9, 0.8, 0.7])}
    out = algorithm_on_detections(pred, 0.3, ORIGIN)
    np.testing.assert_allclose(out["visibility"], visibility(boxes, ORIGIN))


def test_threshold_choice_prefers_the_threshold_that_drops_a_false_occluder():
    # 41 frames of one car in front of another; a ghost box (score 0.2) sits in front of the near car. Above
    # 0.2 the algorithm sees the scene exactly; at 0.1 the ghost hides the near car
    near, far = [12.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0], [30.0, 0.2, 0.8, 4.5, 1.9, 1.6, 0.0]
    ghost = [6.0, 0.0, 0.8, 1.0, 1.9, 1.6, 0.0]
    gt_boxes = np.array([near, far])
    v = visibility(gt_boxes, ORIGIN)
    gts = [{"boxes": gt_boxes, "labels": np.zeros(2, int), "visibility": v}] * 41
    preds = [{"boxes": np.array([near, far, ghost]), "labels": np.zeros(3, int), "scores": np.array([0.9, 0.8, 0.12]),
              "visibility": np.zeros(3)}] * 41
    best, errors = choose_score_threshold(gts, preds, ["car"], ORIGIN, candidates=(0.1, 0.3))
    assert best == 0.3 and errors[0.3] == pytest.approx(0.0, abs=1e-9) and errors[0.1] > 0.1


def test_off_grid_ground_truth_is_dont_care():
    cfg = DetectorConfig()
    frame = {"boxes": np.array([CAR_AT_15, [70.0, 0, 0.8, 4.5, 1.9, 1.6, 0]]), "labels": np.array([0, 0]),
             "visibility": np.array([1.0, 1.0]), "num_points": np.array([50, 10])}
    gt = ground_truth(frame, cfg)
    assert gt["ignore"].tolist() == [False, True] and gt["on_grid"].tolist() == [True, False]
    assert len(gt["boxes"]) == 2
    # a detection of the off-grid car (say at the grid's edge) is neither a true nor a false positive: 41 frames
    # so the official AP reaches 100 when every counted car is found
    gts = [gt] * 41
    preds = [{"boxes": frame["boxes"], "labels": np.array([0, 0]), "scores": np.array([0.9, 0.8])}] * 41
    assert evaluate(gts, preds, ["car"])["ap"]["bev"]["car"] == pytest.approx(100.0)
    dropped = [{**gt, "ignore": np.array([False, False])}] * 41  # the same box counted would be found, too
    lone = [{"boxes": frame["boxes"][:1], "labels": np.array([0]), "scores": np.array([0.9])}] * 41
    assert evaluate(dropped, lone, ["car"])["ap"]["bev"]["car"] < 60.0
