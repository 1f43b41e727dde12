"""Detection evaluation: rotated BEV / 3D IoU (shapely 2), the official KITTI AP per class, visibility error.

Conventions:

* AP is KITTI's official AP|R40 and AP|R11 (``simvis.detect.kitti``: the devkit's matching, its score thresholds
  at recall positions and its interpolation by threshold index), BEV and 3D, per class, IoU strictly above the
  class threshold (default 0.7 car and truck, 0.5 motorcycle). Detections of another class are ignored; ground
  truth of another class is skipped.
* Ground-truth boxes flagged ``ignore`` (e.g. no lidar point on them, or a centre outside the detector's grid)
  are "don't care": a detection they take is neither a true nor a false positive, and they are never missed.
* ``ap_interpolated_r40`` is the textbook variant (greedy matching by score, interpolated precision at the 40
  recall levels); it is kept for comparison only and differs from the devkit by up to a few points.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from .. import visibility_level
from ..boxes import bev_corners, validate_boxes
from .kitti import COUNTS, DONT_CARE, OTHER, frame_statistics, kitti_ap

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


def ap_interpolated_r40(tp: NDArray[np.bool_], scores: NDArray[np.float64], n_gt: int,
                        recall_points: int = 40) -> float:
    """The textbook AP|R40 in percent (not KITTI's official one: see ``simvis.detect.kitti``).

    The mean over the recall levels 1/40, ..., 1 of the interpolated precision (maximum precision at any
    recall >= the level), from per-prediction true-positive flags and scores over all frames.
    """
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


def gt_states(labels: NDArray, ignore: NDArray[np.bool_], cls: int) -> NDArray[np.int8]:
    """Per ground-truth box, for class ``cls``: ``COUNTS``, ``DONT_CARE`` (ignored box of the class) or ``OTHER``."""
    return np.where(labels == cls, np.where(ignore, DONT_CARE, COUNTS), OTHER).astype(np.int8)


def evaluate(
    gts: Sequence[Mapping[str, NDArray]],
    preds: Sequence[Mapping[str, NDArray]],
    classes: Sequence[str],
    iou_thresholds: Mapping[str, float] | None = None,
    kinds: Sequence[str] = ("bev", "3d"),
    tp_score_threshold: float = 0.0,
) -> dict:
    """Official KITTI AP|R40 and AP|R11 per class and kind, and the visibility of the true positives.

    Parameters
    ----------
    gts : per frame ``boxes`` (N, 7), ``labels`` (N,), optional ``ignore`` (N,) bool and ``visibility`` (N,).
    preds : per frame ``boxes`` (K, 7), ``labels`` (K,), ``scores`` (K,), optional ``visibility`` (K,).
    classes : class names, indexed by the labels.
    iou_thresholds : class name -> IoU threshold (default ``DEFAULT_IOU_THRESHOLDS``, else 0.7).
    tp_score_threshold : the true positives whose visibility is returned are those of the devkit's matching
        (step 3 of ``simvis.detect.kitti``) at this score threshold, BEV.

    Returns
    -------
    ``{"ap": {kind: {class: AP|R40}}, "ap_r11": {...}, "map": {kind: mean AP|R40 over classes with ground
    truth}, "map_r11": {...}, "n_gt": {class: n}, "tp_visibility": {class: {"gt": [...], "pred": [...]}}}``
    (the last only where both sides carry visibility).
    """
    if len(gts) != len(preds):
        raise ValueError(f"evaluate: {len(gts)} ground-truth frames but {len(preds)} prediction frames")
    thr = {**DEFAULT_IOU_THRESHOLDS, **(iou_thresholds or {})}
    frames = []
    for f, (g, p) in enumerate(zip(gts, preds)):
        gb = validate_boxes(g["boxes"], f"gts[{f}] boxes")
        pb = validate_boxes(p["boxes"], f"preds[{f}] boxes")
        gl, pl = np.asarray(g["labels"]).reshape(-1), np.asarray(p["labels"]).reshape(-1)
        ps = np.asarray(p["scores"], float).reshape(-1)
        ign = np.asarray(g.get("ignore", np.zeros(len(gb), bool)), bool).reshape(-1)
        for name, arr, n in (("labels", gl, len(gb)), ("ignore", ign, len(gb))):
            if len(arr) != n:
                raise ValueError(f"gts[{f}]: {n} boxes but {len(arr)} {name}")
        if not (len(pl) == len(ps) == len(pb)):
            raise ValueError(f"preds[{f}]: {len(pb)} boxes, {len(pl)} labels, {len(ps)} scores")
        frames.append((g, p, gb, pb, gl, pl, ps, ign))
    out: dict = {"ap": {}, "ap_r11": {}, "map": {}, "map_r11": {}, "n_gt": {}, "tp_visibility": {}}
    for kind in kinds:
        out["ap"][kind], out["ap_r11"][kind] = {}, {}
        for c, name in enumerate(classes):
            t = thr.get(name, 0.7)
            ovs, scs, sts = [], [], []
            vis_gt, vis_pred = [], []
            for g, p, gb, pb, gl, pl, ps, ign in frames:
                pi = np.flatnonzero(pl == c)
                st = gt_states(gl, ign, c)
                o = iou(gb, pb[pi], kind) if len(gb) and len(pi) else np.zeros((len(gb), len(pi)))
                ovs.append(o)
                scs.append(ps[pi])
                sts.append(st)
                if kind == "bev" and "visibility" in g and "visibility" in p:
                    pairs = frame_statistics(o, ps[pi], st, t, float(tp_score_threshold))[3]
                    vis_gt.append(np.asarray(g["visibility"], float)[pairs[:, 0]])
                    vis_pred.append(np.asarray(p["visibility"], float)[pi[pairs[:, 1]]])
            r = kitti_ap(ovs, scs, sts, t)
            out["ap"][kind][name] = r["ap_r40"]
            out["ap_r11"][kind][name] = r["ap_r11"]
            out["n_gt"][name] = r["n_gt"]
            if kind == "bev" and vis_gt:
                out["tp_visibility"][name] = {"gt": np.concatenate(vis_gt), "pred": np.concatenate(vis_pred)}
        for key, src in (("map", "ap"), ("map_r11", "ap_r11")):
            vals = [v for v in out[src][kind].values() if np.isfinite(v)]
            out[key][kind] = float(np.mean(vals)) if vals else float("nan")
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
