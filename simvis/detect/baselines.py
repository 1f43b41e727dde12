"""Baselines for the visibility head: the exact algorithm on detected boxes, and constants.

The post-prediction workflow computes ``simvis.visibility`` on the detector's boxes. Fed every decoded box, it
sees duplicates: the decoder's NMS runs per class, so a car and a truck box on the same vehicle both survive and
the one behind is "hidden" by its twin. :func:`algorithm_on_detections` therefore keeps the boxes scoring at
least a threshold, removes overlapping ones across classes (:func:`class_agnostic_nms`: real vehicles do not
overlap, so any BEV IoU above ``nms_iou`` marks a duplicate), and computes the exact visibility of the rest.
:func:`choose_score_threshold` picks the threshold on validation frames only.

Examples
--------
A car and a truck duplicate of the same vehicle (the issue's case): without NMS the car is hidden behind the
truck twin; after class-agnostic NMS the truck (higher score) is kept alone and fully visible.

>>> import numpy as np
>>> pred = {"boxes": np.array([[15.3, 0, 1.0, 5.5, 2.1, 2.0, 0], [15, 0, 0.8, 4.5, 1.9, 1.6, 0]]),
...         "labels": np.array([1, 0]), "scores": np.array([0.6, 0.5])}
>>> out = algorithm_on_detections(pred, score_threshold=0.3, origin=(0, 0, 1.8))
>>> out["labels"].tolist(), out["visibility"].round(2).tolist()
([1], [1.0])
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..boxes import validate_boxes
from .detector import algorithm_visibility
from .evaluation import bev_iou

#: Default BEV IoU above which a lower-scoring box (any class) is a duplicate.
NMS_IOU = 0.1


def class_agnostic_nms(boxes: ArrayLike, scores: ArrayLike, iou_threshold: float = NMS_IOU) -> NDArray[np.intp]:
    """Indices of the boxes kept by greedy NMS over all classes (rotated BEV IoU), by decreasing score.

    >>> class_agnostic_nms([[0, 0, 1, 4, 2, 1.5, 0], [0.5, 0, 1, 4, 2, 1.5, 0], [10, 0, 1, 4, 2, 1.5, 0]],
    ...                    [0.9, 0.95, 0.3]).tolist()
    [1, 2]
    """
    b = validate_boxes(boxes, "boxes")
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    if len(s) != len(b):
        raise ValueError(f"class_agnostic_nms: {len(b)} boxes but {len(s)} scores")
    order = np.argsort(-s, kind="stable")
    if len(order) == 0:
        return order.astype(np.intp)
    ious = bev_iou(b[order], b[order])
    keep: list[int] = []
    suppressed = np.zeros(len(order), dtype=bool)
    for k in range(len(order)):
        if suppressed[k]:
            continue
        keep.append(k)
        suppressed |= ious[k] > iou_threshold
    return order[np.asarray(keep, dtype=np.intp)]


def select_detections(pred: Mapping[str, NDArray], score_threshold: float,
                      nms_iou: float | None = NMS_IOU) -> dict[str, NDArray]:
    """The detections scoring at least ``score_threshold``, after class-agnostic NMS (``nms_iou=None``: none),
    sorted by decreasing score; every per-detection array of ``pred`` is filtered alike."""
    s = np.asarray(pred["scores"], dtype=np.float64)
    idx = np.flatnonzero(s >= score_threshold)
    if nms_iou is not None and len(idx):
        idx = idx[class_agnostic_nms(np.asarray(pred["boxes"])[idx], s[idx], nms_iou)]
    idx = idx[np.argsort(-s[idx], kind="stable")]
    return {k: np.asarray(v)[idx] for k, v in pred.items()}


def algorithm_on_detections(pred: Mapping[str, NDArray], score_threshold: float, origin: ArrayLike,
                            nms_iou: float | None = NMS_IOU) -> dict[str, NDArray]:
    """:func:`select_detections`, then the exact ``simvis.visibility`` of the kept boxes seen from ``origin``
    (a box containing the origin gets 0). Returns the kept detections with ``visibility`` replaced."""
    out = select_detections(pred, score_threshold, nms_iou)
    out["visibility"] = algorithm_visibility(np.asarray(out["boxes"], np.float64).reshape(-1, 7), origin)
    return out


def choose_score_threshold(
    gts: Sequence[Mapping[str, NDArray]],
    preds: Sequence[Mapping[str, NDArray]],
    classes: Sequence[str],
    origin: ArrayLike,
    candidates: Sequence[float] = (0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6),
    nms_iou: float | None = NMS_IOU,
) -> tuple[float, dict[float, float]]:
    """The score threshold (of ``candidates``) at which the algorithm on detections has the lowest mean absolute
    visibility error over the true positives of all classes (official matching, BEV), on these frames -- meant
    to be validation frames. Returns ``(best, {threshold: error})``."""
    from .evaluation import evaluate

    errors: dict[float, float] = {}
    for t in candidates:
        alg = [algorithm_on_detections(p, t, origin, nms_iou) for p in preds]
        tv = evaluate(gts, alg, classes, kinds=("bev",), tp_score_threshold=t)["tp_visibility"]
        err = np.concatenate([np.abs(v["pred"] - v["gt"]) for v in tv.values()]) if tv else np.zeros(0)
        errors[float(t)] = float(err.mean()) if len(err) else float("inf")
    best = min(errors, key=lambda k: (errors[k], k))
    return best, errors
