"""The official KITTI average precision (AP|R40 and AP|R11) by the devkit's rule.

The rule of KITTI's object devkit, as its Python port in OpenPCDet (``kitti_object_eval_python/eval.py``:
``get_thresholds``, ``compute_statistics_jit``, ``eval_class``, ``get_mAP``, ``get_mAP_R40``) applies it,
re-implemented here for boxes in the ``simvis.boxes`` convention, per class, one difficulty level:

1. **True positives at score 0.** In each frame, every ground-truth box of the class in turn (input order) takes,
   among the detections of the class not yet taken, the one with the *highest score* whose IoU is *strictly
   above* the threshold. A box flagged ``ignore`` (don't care) that takes a detection only removes it; a box
   that counts makes it a true positive and records its score; a box that counts and finds none is a miss.
2. **Score thresholds from recall positions** (``kitti_thresholds``): the true-positive scores, sorted in
   decreasing order, are walked with a running recall position ``c`` (0, then +1/40 per threshold kept); the
   ``i``-th score is kept unless the recall one step further, ``(i + 2) / n_gt``, is nearer to ``c`` than the
   recall ``(i + 1) / n_gt`` it gives; the last true positive's score is always kept. So at most 41 thresholds.
3. **Precision at each threshold.** The detections scoring below it are dropped; in each frame every
   ground-truth box in turn takes, among the detections not yet taken, the one of *highest IoU* strictly above
   the threshold; true positives, misses and false positives (detections of the class left over) are summed
   over the frames: ``precision = tp / (tp + fp)``.
4. **Interpolation by index**: a 41-long array holds the precision of threshold ``k`` at index ``k`` (0 beyond
   the last threshold) and is replaced by its running maximum from the right. AP|R40 is the mean of entries
   1 ... 40, AP|R11 the mean of entries 0, 4, ..., 40 (11 entries), in percent.

Step 4 indexes precision by *threshold number*, not by recall: with many ground-truth boxes the two agree, but
the last true positive is credited at the next recall position even when the maximum recall lies between two
positions, and with fewer than 40 ground-truth boxes each true positive fills one entry, so AP|R40 is at most
``100 (n_tp - 1) / 40``. That is what the devkit reports, and so does this module. Differences: no image-plane
difficulty levels or 2D ``DontCare`` regions (the devkit applies those only to the 2D metric); a class without
ground truth gives NaN (the devkit divides by zero).

Examples
--------
Three cars, the two found are the top-scoring detections, one false positive in between:

>>> import numpy as np
>>> ov = [np.array([[0.9, 0.0, 0.0], [0.0, 0.0, 0.8], [0.0, 0.0, 0.0]])]   # (ground truth, detections)
>>> r = kitti_ap(ov, [np.array([0.9, 0.85, 0.8])], [np.zeros(3, np.int8)], min_overlap=0.7)
>>> r["thresholds"].tolist(), r["precision"][:3].round(3).tolist()
([0.9, 0.8], [1.0, 0.667, 0.0])
>>> round(r["ap_r40"], 3), round(r["ap_r11"], 3)
(1.667, 9.091)
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Number of recall sample points of the devkit (0, 1/40, ..., 1).
N_SAMPLE_POINTS = 41

#: ``gt_state`` values: a box of the class that counts, a don't-care box, a box of another class.
COUNTS, DONT_CARE, OTHER = 0, 1, -1


def kitti_thresholds(tp_scores: ArrayLike, n_gt: int, n_sample_points: int = N_SAMPLE_POINTS) -> NDArray[np.float64]:
    """Score thresholds at the recall positions (step 2 of the rule), in decreasing order.

    >>> kitti_thresholds([0.9, 0.8, 0.7], 4).tolist()      # fewer than 40 boxes: every true positive
    [0.9, 0.8, 0.7]
    >>> len(kitti_thresholds(np.linspace(1, 0.01, 100), 100))  # 100 true positives of 100: 41 positions
    41
    """
    if n_gt <= 0:
        raise ValueError(f"n_gt: {n_gt} must be positive (no ground truth: no recall positions)")
    s = np.sort(np.asarray(tp_scores, dtype=np.float64).reshape(-1))[::-1]
    step = 1.0 / (n_sample_points - 1.0)
    current = 0.0
    kept: list[float] = []
    last = len(s) - 1
    for i, score in enumerate(s):
        left = (i + 1) / n_gt
        right = (i + 2) / n_gt if i < last else left
        if i < last and (right - current) < (current - left):
            continue
        kept.append(float(score))
        current += step
    return np.array(kept, dtype=np.float64)


@numba.njit(cache=True)
def _frame_statistics(overlaps, scores, gt_state, min_overlap, threshold, counting):  # pragma: no cover (numba)
    n_gt, n_det = overlaps.shape
    taken = np.zeros(n_det, dtype=np.bool_)
    if counting:
        for j in range(n_det):
            if scores[j] < threshold:
                taken[j] = True  # dropped detections: never taken, never false positives
    pairs = np.empty((n_gt, 2), dtype=np.intp)
    tp = 0
    fn = 0
    for i in range(n_gt):
        if gt_state[i] == OTHER:
            continue
        best = -1
        best_key = -np.inf
        for j in range(n_det):
            if taken[j] or not overlaps[i, j] > min_overlap:
                continue
            key = overlaps[i, j] if counting else scores[j]
            if key > best_key:  # strict: the first of equal keys wins, as in the devkit
                best, best_key = j, key
        if best >= 0:
            taken[best] = True
            if gt_state[i] == COUNTS:
                pairs[tp, 0] = i
                pairs[tp, 1] = best
                tp += 1
        elif gt_state[i] == COUNTS:
            fn += 1
    fp = 0
    if counting:
        for j in range(n_det):
            if not taken[j]:
                fp += 1
    return tp, fp, fn, pairs[:tp]


def frame_statistics(
    overlaps: NDArray[np.float64],
    scores: NDArray[np.float64],
    gt_state: NDArray[np.integer],
    min_overlap: float,
    threshold: float | None,
) -> tuple[int, int, int, NDArray[np.intp]]:
    """True positives, false positives, misses and the true-positive pairs of one frame and class.

    ``overlaps`` (G, D): IoU of the ground-truth boxes with the detections *of the class*; ``gt_state`` (G,):
    ``COUNTS``, ``DONT_CARE`` or ``OTHER``. ``threshold=None`` is step 1 of the rule (no score cut, highest
    score wins, false positives not counted: returned as 0); a number is step 3 (detections below it dropped,
    highest IoU wins). ``pairs`` (T, 2): (ground-truth row, detection column) of each true positive.
    """
    ov = np.ascontiguousarray(overlaps, dtype=np.float64)
    sc = np.ascontiguousarray(scores, dtype=np.float64).reshape(-1)
    st = np.ascontiguousarray(gt_state, dtype=np.int64).reshape(-1)
    counting = threshold is not None
    tp, fp, fn, pairs = _frame_statistics(ov.reshape(len(st), len(sc)), sc, st, float(min_overlap),
                                          float(threshold) if counting else 0.0, counting)
    return int(tp), int(fp), int(fn), pairs


def kitti_ap(
    overlaps: Sequence[NDArray[np.float64]],
    scores: Sequence[ArrayLike],
    gt_states: Sequence[ArrayLike],
    min_overlap: float,
) -> dict:
    """AP|R40 and AP|R11 (percent) of one class over frames, by the devkit's rule.

    Parameters
    ----------
    overlaps : per frame (G, D) IoU of every ground-truth box with the detections of the class.
    scores : per frame (D,) scores of those detections.
    gt_states : per frame (G,) ``COUNTS`` (0), ``DONT_CARE`` (1) or ``OTHER`` (-1, another class: skipped).
    min_overlap : IoU a match must exceed (strictly).

    Returns
    -------
    dict: ``ap_r40``, ``ap_r11`` (NaN without ground truth), ``n_gt``, ``thresholds`` (K,), ``precision`` and
    ``recall`` (41,) after the running maximum, ``tp``, ``fp``, ``fn`` (K,) per threshold.
    """
    if not (len(overlaps) == len(scores) == len(gt_states)):
        raise ValueError(f"kitti_ap: {len(overlaps)} overlap, {len(scores)} score and {len(gt_states)} state frames")
    ovs, scs, sts = [], [], []
    for f, (o, s, g) in enumerate(zip(overlaps, scores, gt_states)):
        s = np.asarray(s, dtype=np.float64).reshape(-1)
        g = np.asarray(g).reshape(-1).astype(np.int64)
        o = np.asarray(o, dtype=np.float64).reshape(len(g), len(s))
        if not np.isin(g, (COUNTS, DONT_CARE, OTHER)).all():
            raise ValueError(f"gt_states[{f}]: values must be 0 (counts), 1 (don't care) or -1 (other class)")
        ovs.append(o)
        scs.append(s)
        sts.append(g)
    n_gt = int(sum((g == COUNTS).sum() for g in sts))
    nan = float("nan")
    if n_gt == 0:
        z = np.zeros(N_SAMPLE_POINTS)
        return {"ap_r40": nan, "ap_r11": nan, "n_gt": 0, "thresholds": np.zeros(0), "precision": z, "recall": z,
                "tp": np.zeros(0, int), "fp": np.zeros(0, int), "fn": np.zeros(0, int)}
    tp_scores = [s[frame_statistics(o, s, g, min_overlap, None)[3][:, 1]] for o, s, g in zip(ovs, scs, sts)]
    thresholds = kitti_thresholds(np.concatenate(tp_scores) if tp_scores else np.zeros(0), n_gt)
    if len(thresholds) > N_SAMPLE_POINTS:  # cannot happen by the rule; guards the indexing below
        raise RuntimeError(f"kitti_ap: {len(thresholds)} thresholds > {N_SAMPLE_POINTS}")
    counts = np.zeros((len(thresholds), 3), dtype=np.int64)
    for k, t in enumerate(thresholds):
        for o, s, g in zip(ovs, scs, sts):
            tp, fp, fn, _ = frame_statistics(o, s, g, min_overlap, float(t))
            counts[k] += (tp, fp, fn)
    tp, fp, fn = counts.T
    precision = np.zeros(N_SAMPLE_POINTS)
    recall = np.zeros(N_SAMPLE_POINTS)
    with np.errstate(invalid="ignore", divide="ignore"):
        precision[: len(thresholds)] = np.where(tp + fp > 0, tp / np.maximum(tp + fp, 1), 0.0)
        recall[: len(thresholds)] = tp / (tp + fn)
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    recall = np.maximum.accumulate(recall[::-1])[::-1]
    return {
        "ap_r40": float(100.0 * precision[1:].sum() / 40.0),
        "ap_r11": float(100.0 * precision[::4].sum() / 11.0),
        "n_gt": n_gt,
        "thresholds": thresholds,
        "precision": precision,
        "recall": recall,
        "tp": tp,
        "fp": fp,
        "fn": fn,
    }
