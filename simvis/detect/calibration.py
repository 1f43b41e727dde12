"""Perception calibration: how the detector's misses and errors grow with occlusion and range.

The ``calibrated`` perception of the envs draws detections and state noise from a table indexed by the true
visibility of an object and its distance from the sensor. This module builds that table from an evaluation of
the detector on held-out frames:

1. :func:`match_objects` matches, per frame, the detections scoring at least the operating threshold to the
   ground-truth objects, class-agnostic (a car detected as a truck is still listed), greedy by score, rotated
   BEV IoU at least ``iou_threshold``; it returns one record per ground-truth object (its visibility, its
   range, whether it was found and, if so, the errors of the detection).
2. :func:`calibration_table` bins the records by visibility and range and reduces each bin: recall, RMS
   position / heading / visibility errors, visibility bias, counts. Bins with fewer than ``min_count`` samples
   take the values of the nearest populated bin (along range first, then along visibility), flagged in
   ``filled``.

The result is the content of ``simvis/data/perception_calibration.json`` (``scripts/calibrate_perception.py``
writes it). Bins:

* visibility ``[e_i, e_{i+1})``, the last one closed (visibility 1.0 falls in it);
* range (BEV distance of the box centre from the sensor) ``[e_i, e_{i+1})``, the last one open to +inf.

Examples
--------
>>> import numpy as np
>>> gt = {"boxes": np.array([[10.0, 0, 0.8, 4.5, 1.9, 1.6, 0.0]]), "visibility": np.array([0.9])}
>>> pred = {"boxes": np.array([[10.2, 0, 0.8, 4.5, 1.9, 1.6, 0.05]]), "scores": np.array([0.8]),
...         "visibility": np.array([0.85])}
>>> rec = match_objects([gt], [pred], score_threshold=0.3)
>>> bool(rec["matched"][0]), round(float(rec["dx"][0]), 3), round(float(rec["heading_error"][0]), 3)
(True, 0.2, 0.05)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..boxes import validate_boxes, wrap_angle
from .evaluation import bev_iou, greedy_match

#: Visibility bin edges: bins ``[e_i, e_{i+1})``, the last one closed.
VISIBILITY_EDGES: tuple[float, ...] = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
#: Range bin edges in metres (BEV distance of the centre from the sensor): ``[e_i, e_{i+1})``, the last bin
#: open to +inf.
RANGE_EDGES_M: tuple[float, ...] = (0.0, 20.0, 40.0, 60.0, 80.0, 120.0)
#: Class-agnostic BEV IoU a detection needs to count as finding an object.
MATCH_IOU = 0.5
#: Bins with fewer samples than this take the values of the nearest populated bin.
MIN_COUNT = 10
#: Version of the calibration file's schema.
SCHEMA_VERSION = 1

RECORD_KEYS = ("visibility", "range", "matched", "dx", "dy", "heading_error", "visibility_pred")


def wrap_half_turn(angle: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles to ``(-pi/2, pi/2]``: the heading error of boxes, which look the same turned by pi.

    >>> wrap_half_turn([0.1, np.pi - 0.1, -np.pi / 2, 3 * np.pi / 2]).round(3).tolist()
    [0.1, -0.1, 1.571, 1.571]
    """
    return np.asarray(wrap_angle(2.0 * np.asarray(angle, dtype=np.float64)), dtype=np.float64) / 2.0


def bin_index(values: ArrayLike, edges: Sequence[float], *, last: str, name: str = "values") -> NDArray[np.intp]:
    """Bin of each value for bins ``[e_i, e_{i+1})``.

    ``last="closed"``: the last bin also holds ``e_n`` (and nothing above it); ``last="open"``: the last bin
    extends to +inf. Values below ``e_0``, above a closed last edge, or not finite raise ``ValueError`` naming
    the first one.

    >>> bin_index([0.0, 0.2, 0.99, 1.0], VISIBILITY_EDGES, last="closed").tolist()
    [0, 1, 4, 4]
    >>> bin_index([5.0, 80.0, 500.0], RANGE_EDGES_M, last="open").tolist()
    [0, 4, 4]
    """
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    e = np.asarray(edges, dtype=np.float64)
    if e.ndim != 1 or len(e) < 2 or np.any(np.diff(e) <= 0):
        raise ValueError(f"{name}: bin edges {list(edges)} must be at least two increasing numbers")
    if last not in ("closed", "open"):
        raise ValueError(f"last: {last!r} is not one of 'closed', 'open'")
    bad = ~np.isfinite(v) | (v < e[0]) | ((v > e[-1]) if last == "closed" else False)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        hi = f"{e[-1]}]" if last == "closed" else "inf)"
        raise ValueError(f"{name}[{i}] = {v[i]}: outside the binned range [{e[0]}, {hi}")
    idx = np.searchsorted(e, v, side="right") - 1
    return np.minimum(idx, len(e) - 2).astype(np.intp)


def match_objects(
    gts: Sequence[Mapping[str, ArrayLike]],
    preds: Sequence[Mapping[str, ArrayLike]],
    *,
    score_threshold: float,
    iou_threshold: float = MATCH_IOU,
    sensor_xy: ArrayLike = (0.0, 0.0),
) -> dict[str, NDArray]:
    """One record per ground-truth object of all frames: found or not, and the errors of its detection.

    Parameters
    ----------
    gts : per frame ``boxes`` (N, 7) and ``visibility`` (N,) (true); optional ``ignore`` (N,) bool leaves
        objects out (neither records nor matches).
    preds : per frame ``boxes`` (K, 7), ``scores`` (K,), optional ``visibility`` (K,) (predicted).
    score_threshold : detections scoring below it are not reported (the perception's operating point).
    iou_threshold : class-agnostic rotated BEV IoU needed for a match.
    sensor_xy : the sensor's ground position in the boxes' frame, for the range.

    Returns
    -------
    dict of (R,) arrays: ``visibility`` (true), ``range`` (m), ``matched`` (bool), ``dx``, ``dy`` (predicted
    minus true centre, m), ``heading_error`` (wrapped to (-pi/2, pi/2]), ``visibility_pred``; the error
    columns are NaN where not matched (``visibility_pred`` also where the detector reports none).
    """
    if len(gts) != len(preds):
        raise ValueError(f"match_objects: {len(gts)} ground-truth frames but {len(preds)} prediction frames")
    if not 0.0 < iou_threshold <= 1.0:
        raise ValueError(f"iou_threshold: {iou_threshold} must be in (0, 1]")
    sensor = np.asarray(sensor_xy, dtype=np.float64).reshape(2)
    cols: dict[str, list[NDArray]] = {k: [] for k in RECORD_KEYS}
    for f, (g, p) in enumerate(zip(gts, preds)):
        gb = validate_boxes(g["boxes"], f"gts[{f}] boxes")
        gv = np.asarray(g["visibility"], dtype=np.float64).reshape(-1)
        if len(gv) != len(gb):
            raise ValueError(f"gts[{f}]: {len(gb)} boxes but {len(gv)} visibility values")
        ign = np.asarray(g.get("ignore", np.zeros(len(gb), bool)), bool).reshape(-1)
        pb = validate_boxes(p["boxes"], f"preds[{f}] boxes")
        ps = np.asarray(p["scores"], dtype=np.float64).reshape(-1)
        if len(ps) != len(pb):
            raise ValueError(f"preds[{f}]: {len(pb)} boxes but {len(ps)} scores")
        pv = np.asarray(p["visibility"], np.float64).reshape(-1) if "visibility" in p else np.full(len(pb), np.nan)
        keep = ps >= score_threshold
        pb, ps, pv = pb[keep], ps[keep], pv[keep]
        # don't-care objects are left out before matching: a detection of one neither helps nor hurts
        rows = np.flatnonzero(~ign)
        ious = bev_iou(gb[rows], pb) if len(rows) and len(pb) else np.zeros((len(rows), len(pb)))
        m = greedy_match(ious, ps, iou_threshold)
        found = np.full(len(rows), -1, dtype=np.intp)
        found[m[m >= 0]] = np.flatnonzero(m >= 0)
        hit = found >= 0
        d = found[hit]
        err = {k: np.full(len(rows), np.nan) for k in ("dx", "dy", "heading_error", "visibility_pred")}
        err["dx"][hit] = pb[d, 0] - gb[rows[hit], 0]
        err["dy"][hit] = pb[d, 1] - gb[rows[hit], 1]
        err["heading_error"][hit] = wrap_half_turn(pb[d, 6] - gb[rows[hit], 6])
        err["visibility_pred"][hit] = pv[d]
        cols["visibility"].append(gv[rows])
        cols["range"].append(np.hypot(gb[rows, 0] - sensor[0], gb[rows, 1] - sensor[1]))
        cols["matched"].append(hit)
        for k, v in err.items():
            cols[k].append(v)
    out = {k: np.concatenate(v) if v else np.zeros(0) for k, v in cols.items()}
    out["matched"] = out["matched"].astype(bool)
    return out


def fill_nearest(values: NDArray[np.float64], populated: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Replace the values of unpopulated bins (rows: visibility, columns: range) by the nearest populated bin's.

    Nearest: first along range in the same visibility row (the nearer range bin; on a tie the shorter range),
    and, where a row has no populated bin at all, the nearest populated row (on a tie the more visible row),
    along range within it the same way. ``ValueError`` if no bin is populated.

    >>> v = np.array([[1.0, 2.0, np.nan], [np.nan, np.nan, np.nan]])
    >>> fill_nearest(v, ~np.isnan(v)).tolist()
    [[1.0, 2.0, 2.0], [1.0, 2.0, 2.0]]
    """
    values = np.asarray(values, dtype=np.float64)
    populated = np.asarray(populated, dtype=bool)
    if values.shape != populated.shape or values.ndim != 2:
        raise ValueError(f"fill_nearest: values {values.shape} and populated {populated.shape} must be equal 2-D")
    if not populated.any():
        raise ValueError("fill_nearest: no populated bin to fill from (too few objects; evaluate more frames)")
    n_vis, n_range = values.shape
    out = values.copy()
    rows_with = np.flatnonzero(populated.any(axis=1))
    for i in range(n_vis):
        # the source row: this one if it has a populated bin, else the nearest one that does (ties: higher i)
        src = i if populated[i].any() else int(rows_with[np.lexsort((-rows_with, np.abs(rows_with - i)))[0]])
        cand = np.flatnonzero(populated[src])
        for j in range(n_range):
            if populated[i, j]:
                continue
            k = int(cand[np.lexsort((cand, np.abs(cand - j)))[0]])
            out[i, j] = values[src, k]
    return out


def calibration_table(
    records: Mapping[str, NDArray],
    *,
    visibility_edges: Sequence[float] = VISIBILITY_EDGES,
    range_edges: Sequence[float] = RANGE_EDGES_M,
    min_count: int = MIN_COUNT,
) -> dict[str, list]:
    """Reduce :func:`match_objects` records to the per-(visibility, range) bin table of the calibration file.

    Returns plain lists (n_vis, n_range): ``recall`` (matched / objects), ``position_sigma_m`` (RMS per-axis
    BEV centre error, sqrt(mean((dx^2 + dy^2) / 2))), ``heading_sigma_rad`` (RMS wrapped heading error),
    ``visibility_sigma`` (RMS of predicted - true visibility; it includes the bias), ``visibility_bias`` (mean
    predicted - true), ``counts`` (objects), ``matched`` (matched objects), ``filled`` (recall taken from
    another bin: fewer than ``min_count`` objects) and ``errors_filled`` (the error columns taken from another
    bin: fewer than ``min_count`` matched objects), plus the edges.
    """
    if min_count < 1:
        raise ValueError(f"min_count: {min_count} must be >= 1")
    for k in RECORD_KEYS:
        if k not in records:
            raise ValueError(f"records: missing key {k!r} (expected the output of match_objects)")
    vi = bin_index(records["visibility"], visibility_edges, last="closed", name="visibility")
    ri = bin_index(records["range"], range_edges, last="open", name="range")
    matched = np.asarray(records["matched"], bool)
    shape = (len(visibility_edges) - 1, len(range_edges) - 1)
    flat = np.ravel_multi_index((vi, ri), shape)
    size = shape[0] * shape[1]

    def per_bin(x: NDArray, sel: NDArray[np.bool_]) -> tuple[NDArray, NDArray]:
        s = np.bincount(flat[sel], weights=x[sel], minlength=size).reshape(shape)
        n = np.bincount(flat[sel], minlength=size).reshape(shape)
        return s, n

    counts = np.bincount(flat, minlength=size).reshape(shape)
    n_match = np.bincount(flat[matched], minlength=size).reshape(shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        recall = n_match / counts
        pos_sq, _ = per_bin((records["dx"] ** 2 + records["dy"] ** 2) / 2, matched)
        head_sq, _ = per_bin(records["heading_error"] ** 2, matched)
        has_vis = matched & np.isfinite(records["visibility_pred"])
        verr = records["visibility_pred"] - records["visibility"]
        vis_sq, n_vis = per_bin(verr**2, has_vis)
        vis_sum, _ = per_bin(verr, has_vis)
        position = np.sqrt(pos_sq / n_match)
        heading = np.sqrt(head_sq / n_match)
        vis_sigma = np.sqrt(vis_sq / n_vis)
        vis_bias = vis_sum / n_vis
    filled = counts < min_count
    errors_filled = n_match < min_count
    recall = fill_nearest(recall, ~filled)
    position, heading = fill_nearest(position, ~errors_filled), fill_nearest(heading, ~errors_filled)
    vis_ok = n_vis >= min_count
    if vis_ok.any():
        vis_sigma, vis_bias = fill_nearest(vis_sigma, vis_ok), fill_nearest(vis_bias, vis_ok)
    errors_filled = errors_filled | ~vis_ok
    return {
        "visibility_edges": [float(e) for e in visibility_edges],
        "range_edges_m": [float(e) for e in range_edges],
        "recall": recall.tolist(),
        "position_sigma_m": position.tolist(),
        "heading_sigma_rad": heading.tolist(),
        "visibility_sigma": vis_sigma.tolist(),
        "visibility_bias": vis_bias.tolist(),
        "counts": counts.tolist(),
        "matched": n_match.tolist(),
        "filled": filled.tolist(),
        "errors_filled": errors_filled.tolist(),
    }


def format_table(table: Mapping[str, list], keys: Sequence[str] = ("recall", "position_sigma_m",
                 "heading_sigma_rad", "visibility_sigma", "visibility_bias", "counts")) -> str:
    """The calibration table as markdown, one block per quantity; filled bins marked with ``*``."""
    ve, re_ = table["visibility_edges"], table["range_edges_m"]
    cols = [f"{re_[j]:g}-{re_[j + 1]:g} m" if j < len(re_) - 2 else f">= {re_[j]:g} m" for j in range(len(re_) - 1)]
    lines = []
    for key in keys:
        lines += [f"{key} (rows: visibility, columns: range; * filled from the nearest populated bin)", "",
                  "| visibility | " + " | ".join(cols) + " |", "|" + "---|" * (len(cols) + 1)]
        mask = table["errors_filled"] if key not in ("recall", "counts") else table["filled"]
        for i, row in enumerate(table[key]):
            closing = "]" if i == len(ve) - 2 else ")"
            cells = []
            for j, x in enumerate(row):
                s = f"{x:d}" if key == "counts" else (f"{x:.3f}" if np.isfinite(x) else "-")
                cells.append(s + ("*" if mask[i][j] and key != "counts" else ""))
            lines.append(f"| [{ve[i]:g}, {ve[i + 1]:g}{closing} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def calibrate(
    detector,
    frames: Sequence[Mapping[str, ArrayLike]],
    *,
    score_threshold: float,
    iou_threshold: float = MATCH_IOU,
    visibility_edges: Sequence[float] = VISIBILITY_EDGES,
    range_edges: Sequence[float] = RANGE_EDGES_M,
    min_count: int = MIN_COUNT,
) -> dict:
    """Run ``detector`` (a :class:`simvis.detect.Detector`) on dataset ``frames`` and build the calibration table.

    Ground truth: every object whose centre is on the detector's grid (its field of view; outside it the
    detector finds nothing), whatever its number of lidar points, with its exact visibility. Visibility
    reported: the head's if the model has one, else the exact algorithm on the detected boxes.

    Returns the table of :func:`calibration_table` plus ``matching`` (IoU, score threshold, rule) and
    ``field_of_view`` (the grid, metres).
    """
    from .data import crop_points, ground_truth

    cfg = detector.config
    mode = "head" if detector.has_vis_head else "algorithm"
    gts, preds = [], []
    for f in frames:
        gts.append(ground_truth(f, cfg, min_points=0))
        preds.append(detector.predict(crop_points(f["points"], cfg), visibility=mode))
    records = match_objects(gts, preds, score_threshold=score_threshold, iou_threshold=iou_threshold)
    table = calibration_table(records, visibility_edges=visibility_edges, range_edges=range_edges,
                              min_count=min_count)
    x0, y0, _, x1, y1, _ = cfg.point_range
    table["matching"] = {
        "iou_bev": float(iou_threshold),
        "score_threshold": float(score_threshold),
        "class_agnostic": True,
        "visibility_from": mode,
        "min_count": int(min_count),
        "rule": "per frame, detections scoring >= score_threshold, from the highest score down, take the unmatched "
        "ground-truth object of highest rotated BEV IoU if it reaches iou_bev (any class)",
    }
    table["field_of_view"] = {"x_m": [float(x0), float(x1)], "y_m": [float(y0), float(y1)],
                              "note": "ground truth counted: centres on the detector's grid; outside it the shipped "
                              "detector detects nothing"}
    return table
