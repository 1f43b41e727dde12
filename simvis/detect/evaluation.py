"""Detection evaluation: rotated BEV / 3D IoU (shapely 2), AP|R40 per class, visibility error on true positives.

Conventions (KITTI-like, adapted to simulated scenes):

* Matching is greedy by score within each frame: each prediction, from the highest score down, takes the
  unmatched ground-truth box of its class with the highest IoU, if that IoU reaches the class threshold
  (default 0.7 car and truck, 0.5 motorcycle).
* Ground-truth boxes flagged ``ignore`` (e.g. no lidar point on them, or a centre outside the detector's grid)
  are "don't care": they are not counted as misses, and predictions matched to them are dropped (neither true
  nor false positives).
* AP|R40: the mean, over the 40 recall levels 1/40, 2/40, ..., 1, of the interpolated precision (the maximum
  precision at any recall >= the level), as in KITTI's R40 protocol. Reported in percent.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from .. import visibility_level
from ..boxes import bev_corners, validate_boxes

#: Default IoU thresholds per class name (KITTI: 0.7 for cars, 0.5 for the small classes).
DEFAULT_IOU_THRESHOLDS: dict[str, float] = {"car": 0.7, "truck": 0.7, "motorcycle": 0.5}


def bev_polygons(boxes: ArrayLike) -> NDArray[np.object_]:
    """Shapely polygons (N,) of the box footprints."""
    b = validate_boxes(boxes)
    if len(b) == 0:
        return np.empty(0, dtype=object)
    return shapely.polygons(bev_corners(b))


def bev_intersection(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Areas (N, M) of the footprint intersections, m^2 (vectorised ``shapely.intersection``)."""
    pa, pb = bev_polygons(a), bev_polygons(b)
    if len(pa) == 0 or len(pb) == 0:
        return np.zeros((len(pa), len(pb)))
    return shapely.area(shapely.intersection(pa[:, None], pb[None, :]))


def bev_iou(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Rotated bird's-eye-view IoU (N, M) of boxes ``a`` (N, 7) and ``b`` (M, 7)."""
    a, b = validate_boxes(a, "a"), validate_boxes(b, "b")
    inter = bev_intersection(a, b)
    area_a, area_b = a[:, 3] * a[:, 4], b[:, 3] * b[:, 4]
    return inter / (area_a[:, None] + area_b[None, :] - inter)


def iou_3d(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """3D IoU (N, M) of boxes rotating about z: footprint intersection x vertical overlap / union of volumes."""
    a, b = validate_boxes(a, "a"), validate_boxes(b, "b")
    inter = bev_intersection(a, b)
    lo = np.maximum((a[:, 2] - a[:, 5] / 2)[:, None], (b[:, 2] - b[:, 5] / 2)[None, :])
    hi = np.minimum((a[:, 2] + a[:, 5] / 2)[:, None], (b[:, 2] + b[:, 5] / 2)[None, :])
    inter = inter * np.clip(hi - lo, 0.0, None)
    va, vb = a[:, 3] * a[:, 4] * a[:, 5], b[:, 3] * b[:, 4] * b[:, 5]
    return inter / (va[:, None] + vb[None, :] - inter)


def iou(a: ArrayLike, b: ArrayLike, kind: str = "bev") -> NDArray[np.float64]:
    """``bev_iou`` or ``iou_3d`` by ``kind`` ("bev" or "3d")."""
    if kind == "bev":
        return bev_iou(a, b)
    if kind == "3d":
        return iou_3d(a, b)
    raise ValueError(f"kind: {kind!r} is not one of 'bev', '3d'")


def greedy_match(ious: NDArray[np.float64], scores: NDArray[np.float64], threshold: float) -> NDArray[np.intp]:
    """For each prediction (columns of ``ious`` (G, P)) the matched ground-truth row, or -1; greedy by score."""
    match = np.full(ious.shape[1], -1, dtype=np.intp)
    if ious.shape[0] == 0:
        return match
    taken = np.zeros(ious.shape[0], bool)
    for p in np.argsort(-scores, kind="stable"):
        cand = np.where(taken, -1.0, ious[:, p])
        g = int(np.argmax(cand))
        if cand[g] >= threshold:
            match[p] = g
            taken[g] = True
    return match


def ap_r40(tp: NDArray[np.bool_], scores: NDArray[np.float64], n_gt: int, recall_points: int = 40) -> float:
    """AP|R40 in percent from per-prediction true-positive flags and scores over all frames."""
    if n_gt == 0:
        return float("nan")
    if len(tp) == 0:
        return 0.0
    order = np.argsort(-scores, kind="stable")
    t = np.asarray(tp, bool)[order]
    ctp = np.cumsum(t)
    cfp = np.cumsum(~t)
    recall = ctp / n_gt
    precision = ctp / (ctp + cfp)
    # interpolated precision: max precision at any recall >= r
    prec_env = np.maximum.accumulate(precision[::-1])[::-1]
    levels = np.arange(1, recall_points + 1) / recall_points
    idx = np.searchsorted(recall, levels - 1e-12, side="left")
    vals = np.where(idx < len(recall), prec_env[np.minimum(idx, len(recall) - 1)], 0.0)
    return float(100.0 * vals.mean())


@dataclass
class FrameMatches:
    """Per class of one frame: predictions' match (-1 none, -2 matched to an ignored box) and their scores."""

    match: NDArray[np.intp]
    scores: NDArray[np.float64]
    n_gt: int


def match_frame(
    gt_boxes: NDArray, gt_labels: NDArray, gt_ignore: NDArray[np.bool_], pred_boxes: NDArray,
    pred_labels: NDArray, pred_scores: NDArray, cls: int, threshold: float, kind: str,
) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp], int]:
    """Match the class-``cls`` predictions of one frame.

    Returns ``(pred_idx, gt_idx, match, n_gt)``: the prediction rows and ground-truth rows of the class, for
    each of those predictions its matched index into ``gt_idx`` (-1: false positive, -2: matched to an
    ignored box) and the number of non-ignored ground-truth boxes.
    """
    gi = np.flatnonzero(gt_labels == cls)
    pi = np.flatnonzero(pred_labels == cls)
    ious = iou(gt_boxes[gi], pred_boxes[pi], kind) if len(gi) and len(pi) else np.zeros((len(gi), len(pi)))
    ign = gt_ignore[gi]
    # first the boxes that count, then the don't-care ones take what is left (as KITTI's DontCare)
    real = np.flatnonzero(~ign)
    m_real = greedy_match(ious[real], pred_scores[pi], threshold)
    m = np.where(m_real >= 0, real[np.maximum(m_real, 0)] if len(real) else -1, -1)
    left = m < 0
    if ign.any() and left.any():
        m_ign = greedy_match(ious[ign][:, left], pred_scores[pi][left], threshold)
        m[np.flatnonzero(left)[m_ign >= 0]] = -2
    return pi, gi, m, int((~ign).sum())


def evaluate(
    gts: Sequence[Mapping[str, NDArray]],
    preds: Sequence[Mapping[str, NDArray]],
    classes: Sequence[str],
    iou_thresholds: Mapping[str, float] | None = None,
    kinds: Sequence[str] = ("bev", "3d"),
) -> dict:
    """AP|R40 per class and kind, and the visibility error on true positives.

    Args:
        gts: per frame ``boxes`` (N, 7), ``labels`` (N,), optional ``ignore`` (N,) bool and ``visibility`` (N,).
        preds: per frame ``boxes`` (K, 7), ``labels`` (K,), ``scores`` (K,), optional ``visibility`` (K,).
        classes: class names, indexed by the labels.
        iou_thresholds: class name -> IoU threshold (default ``DEFAULT_IOU_THRESHOLDS``, else 0.7).

    Returns:
        ``{"ap": {kind: {class: AP}}, "map": {kind: mean AP over classes with ground truth},
        "n_gt": {class: n}, "tp_visibility": {class: {"gt": [...], "pred": [...]}}`` (the last from BEV matching,
        only where both sides carry visibility).
    """
    if len(gts) != len(preds):
        raise ValueError(f"evaluate: {len(gts)} ground-truth frames but {len(preds)} prediction frames")
    thr = {**DEFAULT_IOU_THRESHOLDS, **(iou_thresholds or {})}
    out: dict = {"ap": {}, "map": {}, "n_gt": {}, "tp_visibility": {}}
    for kind in kinds:
        out["ap"][kind] = {}
        for c, name in enumerate(classes):
            t = thr.get(name, 0.7)
            tps, scs, n_gt = [], [], 0
            vis_gt, vis_pred = [], []
            for f, (g, p) in enumerate(zip(gts, preds)):
                gb = validate_boxes(g["boxes"], f"gts[{f}] boxes")
                pb = validate_boxes(p["boxes"], f"preds[{f}] boxes")
                gl, pl = np.asarray(g["labels"]), np.asarray(p["labels"])
                ign = np.asarray(g.get("ignore", np.zeros(len(gb), bool)), bool)
                ps = np.asarray(p["scores"], float)
                pi, gi, m, ng = match_frame(gb, gl, ign, pb, pl, ps, c, t, kind)
                keep = m != -2
                tps.append(m[keep] >= 0)
                scs.append(ps[pi][keep])
                n_gt += ng
                if kind == "bev" and "visibility" in g and "visibility" in p:
                    ok = m >= 0
                    vis_gt.append(np.asarray(g["visibility"], float)[gi[m[ok]]])
                    vis_pred.append(np.asarray(p["visibility"], float)[pi[ok]])
            out["ap"][kind][name] = ap_r40(np.concatenate(tps) if tps else np.zeros(0, bool),
                                           np.concatenate(scs) if scs else np.zeros(0), n_gt)
            out["n_gt"][name] = n_gt
            if kind == "bev" and vis_gt:
                out["tp_visibility"][name] = {"gt": np.concatenate(vis_gt), "pred": np.concatenate(vis_pred)}
        vals = [v for v in out["ap"][kind].values() if np.isfinite(v)]
        out["map"][kind] = float(np.mean(vals)) if vals else float("nan")
    return out


def uniform_random_error(v: ArrayLike) -> NDArray[np.float64]:
    """Expected |u - v| for u ~ U(0, 1): (v^2 + (1 - v)^2) / 2."""
    v = np.asarray(v, float)
    return (v**2 + (1 - v) ** 2) / 2


def visibility_errors(
    gt: ArrayLike, pred: ArrayLike, train_mean: float
) -> dict[str, dict[str, float]]:
    """Mean absolute visibility error of the predictions, the uniform-random and the constant-mean baselines,
    overall and per nuScenes visibility level (``simvis.visibility.visibility_level`` of the ground truth).

    Returns ``{"all": {...}, "v1": {...}, ..., "v4": {...}}``, each with keys ``n``, ``model``, ``random``,
    ``mean`` (NaN where ``n`` is 0).
    """
    g, p = np.asarray(gt, float), np.asarray(pred, float)
    if g.shape != p.shape:
        raise ValueError(f"visibility_errors: gt {g.shape} and pred {p.shape} differ in shape")
    levels = visibility_level(g) if len(g) else np.zeros(0, np.int64)
    res = {}
    for key, sel in [("all", np.ones(len(g), bool))] + [(f"v{k}", levels == k) for k in (1, 2, 3, 4)]:
        n = int(sel.sum())
        res[key] = {
            "n": n,
            "model": float(np.abs(p[sel] - g[sel]).mean()) if n else float("nan"),
            "random": float(uniform_random_error(g[sel]).mean()) if n else float("nan"),
            "mean": float(np.abs(train_mean - g[sel]).mean()) if n else float("nan"),
        }
    return res
