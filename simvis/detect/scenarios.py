"""Per-scenario evaluation of the visibility head against the exact algorithm, with unlabelled occluders.

Issue 10, item 3: where the occluders are *not* objects the detector outputs (corner buildings, barriers, parked
trucks and queued turners that are background), the exact algorithm run on the detector's boxes cannot know
them, while the head sees them in the points. Per frame this module compares, on the *same* true positives:

* ``head`` -- the model's visibility head on the detected box;
* ``algorithm`` -- the exact ``simvis.visibility`` on the detected boxes (score threshold, class-agnostic NMS:
  :func:`simvis.detect.baselines.select_detections`), blind to what the detector did not output;
* ``algorithm_gt`` -- the exact visibility on the frame's ground-truth *vehicle* boxes alone, ignoring the static
  occluders (the paper's reference: perfect boxes, no background);
* ``median`` -- the per-class median true visibility of the validation true positives (the best constant for
  absolute error);
* ``fused`` -- ``min(head, algorithm)`` (:func:`fused_visibility`): the algorithm sees only the occluders the
  detector output, so with good boxes it can only overstate the truth, while the head sees every occluder in the
  points but blurs the shadows of the detected ones; the smaller of the two keeps what each knows.

The truth is the label: ``simvis.visibility`` with every occluder (static occluders included). ``unlabeled`` is
how much visibility the static occluders take: ``algorithm_gt - truth`` (0 where only vehicles occlude).

Detections of background objects -- a box lying mostly (``BACKGROUND_IOA`` of its footprint) inside a static
occluder's footprint, e.g. a parked truck found as a truck -- are neither true nor false positives (don't care)
in the AP and the errors; they stay in the algorithm's input, since they are part of the detector's output.

Examples
--------
A building hides the left half of a car 20 m ahead (the truth 0.5); the detector finds the car and the head says
0.5, the algorithm on the detected box -- which knows no building -- says 1.0:

>>> import numpy as np, simvis
>>> car = np.array([[20.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0]])
>>> building = np.array([[15.0, 3.0, 3.0, 2.0, 6.0, 6.0, 0.0]])  # its right edge on the line of sight to y = 0
>>> origin = (0.0, 0.0, 1.8)
>>> truth = simvis.visibility(car, origin, occluders=building)
>>> gt = {"boxes": car, "labels": np.array([0]), "visibility": truth, "ignore": np.array([False])}
>>> pred = {"boxes": car.copy(), "labels": np.array([0]), "scores": np.array([0.9]), "visibility": truth.copy()}
>>> rec = frame_records(gt, pred, building, origin, ("car", "truck", "motorcycle"), score_threshold=0.3)
>>> round(float(rec["truth"][0]), 2), float(rec["head"][0]), float(rec["algorithm"][0])
(0.5, 0.5, 1.0)
>>> round(float(rec["unlabeled"][0]), 2), float(rec["fused"][0])
(0.5, 0.5)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import visibility as exact_visibility
from .. import visibility_level
from ..boxes import validate_boxes
from .baselines import NMS_IOU, select_detections
from .config import DetectorConfig
from .data import ground_truth
from .detector import Detector, algorithm_visibility
from .evaluation import DEFAULT_IOU_THRESHOLDS, bev_intersection, bev_iou, evaluate, gt_states
from .kitti import frame_statistics
from .scenario_data import frames_per_scenario, scenario_of

#: A detection whose footprint lies at least this share inside a static occluder's is a background detection.
BACKGROUND_IOA = 0.5
#: Range bins (BEV distance of the box centre from the sensor, m): ``[e_i, e_{i+1})``, the last open.
RANGE_EDGES: tuple[float, ...] = (0.0, 20.0, 40.0, 60.0)
#: An object counts as occluded by unlabelled occluders when they take at least this much of its visibility.
UNLABELED_MIN = 0.05
#: Score thresholds searched on validation for the algorithm on detections.
CANDIDATE_THRESHOLDS: tuple[float, ...] = (0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6)
#: The record columns of :func:`frame_records` (one row per true positive).
RECORD_KEYS = ("cls", "truth", "head", "algorithm", "algorithm_gt", "fused", "range", "unlabeled", "score")


def fused_visibility(head: ArrayLike, algorithm: ArrayLike) -> NDArray[np.float64]:
    """The head's and the algorithm's visibility of the same detections combined: their element-wise minimum.

    The exact algorithm on the detected boxes knows only the occluders the detector output, so it can only
    overstate a visibility that unlabelled occluders (buildings, background trucks) lower; the head sees those in
    the points but is less precise about the shadows of the detected vehicles. A missing head (NaN) gives NaN.

    >>> fused_visibility([0.5, 0.9, float("nan")], [1.0, 0.4, 0.7]).tolist()
    [0.5, 0.4, nan]
    """
    h = np.asarray(head, dtype=np.float64)
    a = np.asarray(algorithm, dtype=np.float64)
    if h.shape != a.shape:
        raise ValueError(f"fused_visibility: head has shape {h.shape}, algorithm {a.shape}")
    return np.minimum(h, a)


def background_detections(boxes: ArrayLike, occluders: ArrayLike, ioa: float = BACKGROUND_IOA) -> NDArray[np.bool_]:
    """Per detection: whether at least ``ioa`` of its footprint lies inside one static occluder's footprint.

    >>> background_detections([[10, 5, 2, 11, 2.5, 3.8, 0], [10, 0, 1, 4, 2, 1.5, 0]],
    ...                       [[10.3, 5, 2, 11, 2.5, 3.8, 0]]).tolist()
    [True, False]
    """
    b = validate_boxes(boxes, "detections")
    o = validate_boxes(occluders, "occluders")
    if len(b) == 0 or len(o) == 0:
        return np.zeros(len(b), dtype=bool)
    inter = bev_intersection(b, o)
    return (inter / (b[:, 3] * b[:, 4])[:, None] >= ioa).any(axis=1)


def vehicles_only_visibility(boxes: ArrayLike, origin: ArrayLike) -> NDArray[np.float64]:
    """The exact visibility of ground-truth vehicle boxes among themselves, no static occluders (depth ordering,
    as the labels; a box containing the sensor hides nothing and gets 0)."""
    b = validate_boxes(boxes, "ground-truth boxes")
    if len(b) == 0:
        return np.zeros(0)
    return np.asarray(exact_visibility(b, np.asarray(origin, float), ordering="depth", contains_sensor="zero"), float)


def range_bin(r: ArrayLike, edges: Sequence[float] = RANGE_EDGES) -> NDArray[np.int64]:
    """Index of the range bin ``[e_i, e_{i+1})`` (the last open to +inf) of distances ``r``.

    >>> range_bin([0.0, 19.9, 20.0, 75.0]).tolist()
    [0, 0, 1, 3]
    """
    return np.clip(np.searchsorted(np.asarray(edges, float), np.asarray(r, float), side="right") - 1, 0,
                   len(edges) - 1).astype(np.int64)


def range_names(edges: Sequence[float] = RANGE_EDGES) -> list[str]:
    """Labels of the range bins, e.g. ``['0-20 m', '20-40 m', '40-60 m', '>= 60 m']``."""
    return [f"{a:g}-{b:g} m" for a, b in zip(edges[:-1], edges[1:])] + [f">= {edges[-1]:g} m"]


def scored_detections(pred: Mapping[str, NDArray], occluders: ArrayLike, origin: ArrayLike,
                      score_threshold: float, nms_iou: float | None = NMS_IOU) -> dict[str, NDArray]:
    """The detections at ``score_threshold`` after class-agnostic NMS, with ``algorithm`` (the exact visibility
    on *all* of them, background detections included) and ``background`` (:func:`background_detections`)."""
    sel = select_detections(pred, score_threshold, nms_iou)
    boxes = np.asarray(sel["boxes"], np.float64).reshape(-1, 7)
    sel["algorithm"] = algorithm_visibility(boxes, origin)
    sel["background"] = background_detections(boxes, occluders)
    return sel


def frame_records(
    gt: Mapping[str, NDArray],
    pred: Mapping[str, NDArray],
    occluders: ArrayLike,
    origin: ArrayLike,
    classes: Sequence[str],
    score_threshold: float,
    nms_iou: float | None = NMS_IOU,
    iou_thresholds: Mapping[str, float] | None = None,
) -> dict[str, NDArray]:
    """One row per true positive of a frame (official KITTI BEV matching at ``score_threshold``, per class,
    background detections removed): the columns of ``RECORD_KEYS``.

    ``gt``: ``boxes``, ``labels``, ``visibility`` (the truth, every occluder included), optional ``ignore``.
    ``pred``: ``boxes``, ``labels``, ``scores``, optional ``visibility`` (the head; NaN in ``head`` without it).
    Also returns ``gt_index`` (the matched ground-truth row) and, per ground-truth object, ``objects``: a dict
    of ``truth``, ``range``, ``unlabeled``, ``cls``, ``matched`` and ``counted`` (not ignored).
    """
    thr = {**DEFAULT_IOU_THRESHOLDS, **(iou_thresholds or {})}
    gb = validate_boxes(gt["boxes"], "gt boxes")
    gl = np.asarray(gt["labels"], np.int64).reshape(-1)
    truth = np.asarray(gt["visibility"], float).reshape(-1)
    ign = np.asarray(gt.get("ignore", np.zeros(len(gb), bool)), bool).reshape(-1)
    if not (len(gl) == len(truth) == len(ign) == len(gb)):
        raise ValueError(f"gt: {len(gb)} boxes, {len(gl)} labels, {len(truth)} visibilities, {len(ign)} ignore")
    sel = scored_detections(pred, occluders, origin, score_threshold, nms_iou)
    keep = ~sel["background"]
    pb = np.asarray(sel["boxes"], np.float64).reshape(-1, 7)[keep]
    pl = np.asarray(sel["labels"], np.int64)[keep]
    ps = np.asarray(sel["scores"], float)[keep]
    head = np.asarray(sel["visibility"], float)[keep] if "visibility" in sel else np.full(len(pb), np.nan)
    alg = sel["algorithm"][keep]
    alg_gt = vehicles_only_visibility(gb, origin)
    rng = np.hypot(gb[:, 0], gb[:, 1])
    unl = alg_gt - truth
    rows: dict[str, list] = {k: [] for k in (*RECORD_KEYS, "gt_index")}
    matched = np.zeros(len(gb), bool)
    for c, name in enumerate(classes):
        pi = np.flatnonzero(pl == c)
        st = gt_states(gl, ign, c)
        ov = bev_iou(gb, pb[pi]) if len(gb) and len(pi) else np.zeros((len(gb), len(pi)))
        pairs = frame_statistics(ov, ps[pi], st, thr.get(name, 0.7), float(score_threshold))[3]
        g, d = pairs[:, 0], pi[pairs[:, 1]]
        matched[g] = True
        for key, val in (("cls", np.full(len(g), c)), ("truth", truth[g]), ("head", head[d]),
                         ("algorithm", alg[d]), ("algorithm_gt", alg_gt[g]),
                         ("fused", fused_visibility(head[d], alg[d])), ("range", rng[g]),
                         ("unlabeled", unl[g]), ("score", ps[d]), ("gt_index", g)):
            rows[key].append(val)
    out = {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in rows.items()}
    out["cls"] = out["cls"].astype(np.int64)
    out["gt_index"] = out["gt_index"].astype(np.int64)
    out["objects"] = {"truth": truth, "range": rng, "unlabeled": unl, "cls": gl, "matched": matched,
                      "counted": ~ign}
    return out


def collect(
    gts: Sequence[Mapping[str, NDArray]],
    preds: Sequence[Mapping[str, NDArray]],
    occluders: Sequence[ArrayLike],
    origins: Sequence[ArrayLike],
    scenarios: Sequence[str],
    classes: Sequence[str],
    score_threshold: float,
    nms_iou: float | None = NMS_IOU,
    iou_thresholds: Mapping[str, float] | None = None,
) -> dict[str, dict[str, NDArray]]:
    """:func:`frame_records` over frames, concatenated: ``{"tp": {column: (T,)}, "objects": {column: (N,)}}``,
    each with a ``scenario`` column (str) and a ``frame`` column."""
    n = len(gts)
    for name, seq in (("preds", preds), ("occluders", occluders), ("origins", origins), ("scenarios", scenarios)):
        if len(seq) != n:
            raise ValueError(f"collect: {n} ground-truth frames but {len(seq)} {name}")
    tp: dict[str, list] = {}
    obj: dict[str, list] = {}
    for f in range(n):
        r = frame_records(gts[f], preds[f], occluders[f], origins[f], classes, score_threshold, nms_iou,
                          iou_thresholds)
        objects = r.pop("objects")
        for dst, src in ((tp, r), (obj, objects)):
            m = len(next(iter(src.values())))
            for k, v in src.items():
                dst.setdefault(k, []).append(np.asarray(v))
            dst.setdefault("scenario", []).append(np.full(m, str(scenarios[f]), dtype=object))
            dst.setdefault("frame", []).append(np.full(m, f, dtype=np.int64))
    return {"tp": {k: np.concatenate(v) for k, v in tp.items()},
            "objects": {k: np.concatenate(v) for k, v in obj.items()}}


def class_medians(tp: Mapping[str, NDArray], classes: Sequence[str]) -> dict[str, float]:
    """Per class: the median true visibility of these true positives (1.0 for a class without any)."""
    return {c: float(np.median(tp["truth"][tp["cls"] == i])) if (tp["cls"] == i).any() else 1.0
            for i, c in enumerate(classes)}


def errors(tp: Mapping[str, NDArray], medians: Mapping[str, float], classes: Sequence[str],
           select: NDArray[np.bool_] | None = None) -> dict[str, float]:
    """Mean absolute error of ``head``, ``algorithm``, ``algorithm_gt``, ``fused``, ``median`` and ``one`` (1.0)
    over the selected true positives; ``n`` their count (NaN errors where 0); ``<key>_bias`` the mean signed
    error (estimate - truth) of ``head``, ``algorithm`` and ``fused``."""
    sel = np.ones(len(tp["truth"]), bool) if select is None else np.asarray(select, bool)
    t = tp["truth"][sel]
    med = np.array([medians[classes[c]] for c in tp["cls"][sel]], float)
    out: dict[str, float] = {"n": int(sel.sum())}
    for key, v in (("head", tp["head"][sel]), ("algorithm", tp["algorithm"][sel]),
                   ("algorithm_gt", tp["algorithm_gt"][sel]), ("fused", tp["fused"][sel]), ("median", med),
                   ("one", np.ones(len(t)))):
        out[key] = float(np.abs(v - t).mean()) if len(t) else float("nan")
        if key in ("head", "algorithm", "fused"):
            out[f"{key}_bias"] = float((v - t).mean()) if len(t) else float("nan")
    return out


def error_tables(tp: Mapping[str, NDArray], medians: Mapping[str, float], classes: Sequence[str],
                 range_edges: Sequence[float] = RANGE_EDGES) -> dict:
    """The AE tables: overall, per level (1-4), per range bin, per scenario x level, per scenario x range bin,
    and the same split for the true positives occluded by unlabelled occluders (``unlabeled >= UNLABELED_MIN``)
    and the others. Keys: ``all``, ``level``, ``range``, ``scenario`` (scenario -> {"all", "level", "range"}),
    ``unlabeled`` and ``vehicles_only`` (each {"all", "level", "range"})."""
    lv = visibility_level(tp["truth"]) if len(tp["truth"]) else np.zeros(0, np.int64)
    rb = range_bin(tp["range"], range_edges)
    names = range_names(range_edges)

    def split(mask: NDArray[np.bool_]) -> dict:
        return {"all": errors(tp, medians, classes, mask),
                "level": {f"v{k}": errors(tp, medians, classes, mask & (lv == k)) for k in (1, 2, 3, 4)},
                "levels_2_3": errors(tp, medians, classes, mask & ((lv == 2) | (lv == 3))),
                "range": {names[i]: errors(tp, medians, classes, mask & (rb == i)) for i in range(len(names))}}

    everything = np.ones(len(tp["truth"]), bool)
    unl = tp["unlabeled"] >= UNLABELED_MIN
    out = split(everything)
    out["scenario"] = {s: split(tp["scenario"] == s) for s in sorted(set(tp["scenario"].tolist()))}
    out["unlabeled"] = split(unl)
    out["vehicles_only"] = split(~unl)
    out["class"] = {c: errors(tp, medians, classes, tp["cls"] == i) for i, c in enumerate(classes)}
    return out


def recall_table(objects: Mapping[str, NDArray], range_edges: Sequence[float] = RANGE_EDGES) -> dict:
    """Per scenario (and ``all``) and level: counted objects and the share matched by a true positive."""
    counted = objects["counted"]
    lv = visibility_level(objects["truth"]) if len(objects["truth"]) else np.zeros(0, np.int64)
    out = {}
    for s in ["all", *sorted(set(objects["scenario"].tolist()))]:
        m = counted & ((objects["scenario"] == s) if s != "all" else True)
        row = {}
        for key, sel in [("all", m)] + [(f"v{k}", m & (lv == k)) for k in (1, 2, 3, 4)] + [
                ("unlabeled", m & (objects["unlabeled"] >= UNLABELED_MIN))]:
            n = int(sel.sum())
            row[key] = {"n": n, "recall": float(objects["matched"][sel].mean()) if n else float("nan")}
        out[s] = row
    return out


def choose_threshold(
    gts: Sequence[Mapping[str, NDArray]],
    preds: Sequence[Mapping[str, NDArray]],
    occluders: Sequence[ArrayLike],
    origins: Sequence[ArrayLike],
    classes: Sequence[str],
    candidates: Sequence[float] = CANDIDATE_THRESHOLDS,
    nms_iou: float | None = NMS_IOU,
    iou_thresholds: Mapping[str, float] | None = None,
) -> tuple[float, dict[float, float]]:
    """The score threshold (of ``candidates``) at which the algorithm on detections has the lowest mean AE over
    the true positives of these frames -- meant to be validation frames. Returns ``(best, {threshold: AE})``."""
    errs: dict[float, float] = {}
    scen = ["-"] * len(gts)
    for t in candidates:
        tp = collect(gts, preds, occluders, origins, scen, classes, t, nms_iou, iou_thresholds)["tp"]
        e = np.abs(tp["algorithm"] - tp["truth"])
        errs[float(t)] = float(e.mean()) if len(e) else float("inf")
    return min(errs, key=lambda k: (errs[k], k)), errs


def bootstrap_difference(a: ArrayLike, b: ArrayLike, groups: ArrayLike, n_boot: int = 2000,
                         seed: int = 0, level: float = 0.95) -> dict[str, float]:
    """Mean of ``a - b`` (paired per-sample values, e.g. the algorithm's and the head's absolute errors) with a
    percentile bootstrap interval that resamples whole ``groups`` (e.g. episodes: their frames are correlated).
    Returns ``{"n", "groups", "mean", "lo", "hi"}`` (NaN where there is no sample).

    >>> r = bootstrap_difference([0.3, 0.2, 0.4, 0.3], [0.1, 0.1, 0.2, 0.1], [0, 0, 1, 2])
    >>> round(r["mean"], 3), r["groups"], r["lo"] > 0
    (0.175, 3, True)
    """
    d = np.asarray(a, float) - np.asarray(b, float)
    g = np.asarray(groups).reshape(-1)
    if d.shape != g.shape:
        raise ValueError(f"bootstrap_difference: {d.shape} differences but {g.shape} groups")
    if len(d) == 0:
        return {"n": 0, "groups": 0, "mean": float("nan"), "lo": float("nan"), "hi": float("nan")}
    uniq, inv = np.unique(g, return_inverse=True)
    sums = np.bincount(inv, weights=d, minlength=len(uniq))
    counts = np.bincount(inv, minlength=len(uniq)).astype(float)
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, len(uniq), size=(n_boot, len(uniq)))
    means = sums[pick].sum(1) / counts[pick].sum(1)
    alpha = (1 - level) / 2
    return {"n": int(len(d)), "groups": int(len(uniq)), "mean": float(d.mean()),
            "lo": float(np.quantile(means, alpha)), "hi": float(np.quantile(means, 1 - alpha))}


def without_background(pred: Mapping[str, NDArray], occluders: ArrayLike) -> dict[str, NDArray]:
    """``pred`` without its background detections (:func:`background_detections`), every array filtered."""
    bg = background_detections(np.asarray(pred["boxes"], np.float64).reshape(-1, 7), occluders)
    return {k: np.asarray(v)[~bg] for k, v in pred.items()}


def scenario_ap(
    gts: Sequence[Mapping[str, NDArray]],
    preds: Sequence[Mapping[str, NDArray]],
    occluders: Sequence[ArrayLike],
    scenarios: Sequence[str],
    classes: Sequence[str],
) -> dict[str, dict]:
    """Official KITTI AP (``simvis.detect.evaluation.evaluate``) per scenario and over all frames (``all``),
    background detections removed: ``{scenario: {"ap", "ap_r11", "map", "map_r11", "n_gt"}}``."""
    clean = [without_background(p, o) for p, o in zip(preds, occluders)]
    out = {}
    for s in ["all", *sorted(set(scenarios))]:
        idx = [i for i, x in enumerate(scenarios) if s == "all" or x == s]
        ev = evaluate([gts[i] for i in idx], [clean[i] for i in idx], classes)
        out[s] = {k: ev[k] for k in ("ap", "ap_r11", "map", "map_r11", "n_gt")}
    return out


# --- one model on a mixed dataset: the library side of scripts/evaluate_detector_scenarios.py -----------------

#: The ``detector`` perception's operating point, reported beside the score threshold chosen on validation.
OPERATING_THRESHOLD = 0.3
#: The looser matching of the visibility tables beside the official one: BEV IoU above this for every class
#: (the calibration's and the detector perception's "found" rule is 0.5, class-agnostic).
LOOSE_IOU = 0.5
def _split_inputs(frames: Sequence[Mapping], preds: Sequence[Mapping], config: DetectorConfig,
                  min_points: int) -> dict[str, list]:
    if len(frames) != len(preds):
        raise ValueError(f"{len(frames)} frames but {len(preds)} predictions")
    return {
        "gts": [ground_truth(f, config, min_points) for f in frames],
        "preds": list(preds),
        "occ": [np.asarray(f["occluders"], np.float64).reshape(-1, 7) for f in frames],
        "origins": [(0.0, 0.0, float(f["sensor_height"])) for f in frames],
        "scen": [scenario_of(f["shard"]) for f in frames],
    }


def evaluate_scenario_model(
    det: Detector,
    model_path: str,
    frames: Mapping[str, Sequence[Mapping]],
    preds: Mapping[str, Sequence[Mapping]],
    min_points: int = 1,
) -> dict:
    """Everything the per-scenario evaluation reports for one model.

    The ``val`` frames choose the algorithm's score threshold (:func:`choose_threshold`) and the per-class median
    constants; everything reported is on the ``test`` frames: the official AP per scenario
    (:func:`scenario_ap`, both splits) and, for each matching (``official`` and ``iou0.5``: BEV IoU above
    ``LOOSE_IOU`` for every class) and each threshold (``chosen`` on validation and ``operating``, the detector
    perception's ``OPERATING_THRESHOLD``), the AE tables (:func:`error_tables`), the recall
    (:func:`recall_table`) and, with a head, the algorithm-minus-head AE difference with a bootstrap over
    episodes (shards) overall, on levels 2-3 and on the unlabelled-occluded true positives (all and per
    scenario).

    Parameters
    ----------
    det : the detector (its ``config`` gives the classes and the grid of the ground truth; ``meta`` and
        ``has_vis_head`` are reported).
    model_path : the model's file, reported as given.
    frames : ``{"val": [...], "test": [...]}`` dataset frames (``boxes``, ``labels``, ``visibility``,
        ``num_points``, ``occluders``, ``sensor_height``, ``shard``).
    preds : the same keys: one ``Detector.predict`` output per frame (:func:`cached_predictions`).
    min_points : ground truth with fewer lidar points is don't care.

    Returns
    -------
    dict : ``model``, ``meta``, ``has_vis_head``, ``threshold_search`` (per matching: ``{"0.10": AE, ...}``),
        ``ap`` (per split and scenario), ``visibility`` (``"<chosen|operating>_<matching>"`` -> results).

    Examples
    --------
    The building that hides half a car (module docstring), as a validation and a test frame:

    >>> from simvis.detect import DetectorConfig
    >>> car = np.array([[20.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0]])
    >>> building = np.array([[15.0, 3.0, 3.0, 2.0, 6.0, 6.0, 0.0]])
    >>> truth = exact_visibility(car, (0.0, 0.0, 1.8), occluders=building)
    >>> frame = {"boxes": car, "labels": np.array([0]), "visibility": truth, "num_points": np.array([50]),
    ...          "occluders": building, "sensor_height": 1.8, "shard": "intersection-fast-v0_d2_s1.npz"}
    >>> pred = {"boxes": car.copy(), "labels": np.array([0]), "scores": np.array([0.9]), "visibility": truth}
    >>> det = Detector(DetectorConfig())
    >>> m = evaluate_scenario_model(det, "m.pt", {"val": [frame], "test": [frame]}, {"val": [pred], "test": [pred]})
    >>> m["ap"]["test"]["intersection-fast-v0"]["n_gt"]["car"], m["visibility"]["chosen_official"]["score_threshold"]
    (1, 0.1)
    >>> e = m["visibility"]["operating_official"]["errors"]["unlabeled"]["all"]
    >>> e["n"], round(e["head"], 3), round(e["algorithm"], 2)
    (1, 0.0, 0.5)
    """
    classes = list(det.config.classes)
    if set(frames) != {"val", "test"} or set(preds) != {"val", "test"}:
        raise ValueError(f"frames and preds need the splits 'val' and 'test', got {sorted(frames)} and "
                         f"{sorted(preds)}")
    parts = {split: _split_inputs(frames[split], preds[split], det.config, min_points) for split in frames}
    v, t = parts["val"], parts["test"]
    shards = np.array([f["shard"] for f in frames["test"]], dtype=object)
    entry: dict = {"model": model_path, "meta": det.meta, "has_vis_head": det.has_vis_head, "threshold_search": {},
                   "ap": {s: scenario_ap(p["gts"], p["preds"], p["occ"], p["scen"], classes)
                          for s, p in parts.items()},
                   "visibility": {}}
    for match, ious in (("official", None), (f"iou{LOOSE_IOU:g}", {c: LOOSE_IOU for c in classes})):
        best, search = choose_threshold(v["gts"], v["preds"], v["occ"], v["origins"], classes,
                                        iou_thresholds=ious)
        entry["threshold_search"][match] = {f"{k:.2f}": e for k, e in search.items()}
        for which, thr in (("chosen", best), ("operating", OPERATING_THRESHOLD)):
            val_tp = collect(v["gts"], v["preds"], v["occ"], v["origins"], v["scen"], classes, thr,
                             iou_thresholds=ious)["tp"]
            medians = class_medians(val_tp, classes)
            rec = collect(t["gts"], t["preds"], t["occ"], t["origins"], t["scen"], classes, thr, iou_thresholds=ious)
            tp = rec["tp"]
            res = {"match": match, "iou_thresholds": ious or "official", "which": which, "score_threshold": thr,
                   "medians": medians, "errors": error_tables(tp, medians, classes),
                   "recall": recall_table(rec["objects"])}
            if det.has_vis_head and len(tp["truth"]):
                res["algorithm_minus_head"] = head_differences(tp, shards[tp["frame"]])
                res["head_minus_fused"] = head_differences(tp, shards[tp["frame"]], worse="head", better="fused")
            entry["visibility"][f"{which}_{match}"] = res
    return entry


def head_differences(tp: Mapping[str, NDArray], groups: ArrayLike, worse: str = "algorithm",
                     better: str = "head") -> dict[str, dict[str, float]]:
    """The AE of column ``worse`` minus that of column ``better`` on true positives (by default the algorithm's
    minus the head's: positive when the head is better), with :func:`bootstrap_difference` over ``groups`` (one
    per true positive, e.g. its episode), on ``all``, ``levels 2-3``, ``unlabelled-occluded`` and
    ``unlabelled-occluded, <scenario>``; empty subsets left out.

    >>> tp = {"truth": np.array([0.5, 1.0]), "head": np.array([0.5, 1.0]), "algorithm": np.array([1.0, 1.0]),
    ...       "unlabeled": np.array([0.5, 0.0]), "scenario": np.array(["a", "a"], dtype=object)}
    >>> d = head_differences(tp, ["e1", "e2"])
    >>> list(d), d["unlabelled-occluded"]["mean"]
    (['all', 'levels 2-3', 'unlabelled-occluded', 'unlabelled-occluded, a'], 0.5)
    """
    for key in (worse, better):
        if key not in tp:
            raise KeyError(f"head_differences: no column {key!r} in the true positives (have {sorted(tp)})")
    ea, eh = np.abs(tp[worse] - tp["truth"]), np.abs(tp[better] - tp["truth"])
    g = np.asarray(groups, dtype=object).reshape(-1)
    if len(g) != len(ea):
        raise ValueError(f"head_differences: {len(ea)} true positives but {len(g)} groups")
    lv = visibility_level(tp["truth"])
    unl = tp["unlabeled"] >= UNLABELED_MIN
    subsets = {"all": np.ones(len(ea), bool), "levels 2-3": (lv == 2) | (lv == 3), "unlabelled-occluded": unl}
    for s in sorted(set(tp["scenario"].tolist())):
        subsets[f"unlabelled-occluded, {s}"] = unl & (tp["scenario"] == s)
    return {k: bootstrap_difference(ea[m], eh[m], g[m]) for k, m in subsets.items() if m.any()}


def metrics_header(frames: Mapping[str, Sequence[Mapping]], data: str, classes: Sequence[str]) -> dict:
    """The model-independent part of the evaluation's ``metrics.json``: classes, range bins, the unlabelled
    threshold, and the frames (dataset, counts per split, test frames per scenario).

    >>> h = metrics_header({"val": [{"shard": "a_d2_s1.npz"}], "test": [{"shard": "b_d2_s2.npz"}] * 2}, "data/x",
    ...                    ("car",))
    >>> h["frames"], h["range_bins"][-1]
    ({'data': 'data/x', 'val': 1, 'test': 2, 'test_per_scenario': {'b': 2}}, '>= 60 m')
    """
    return {"classes": list(classes), "range_edges": list(RANGE_EDGES), "range_bins": range_names(),
            "unlabeled_min": UNLABELED_MIN,
            "frames": {"data": data, "val": len(frames["val"]), "test": len(frames["test"]),
                       "test_per_scenario": frames_per_scenario(frames["test"])}}
