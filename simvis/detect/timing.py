"""Timing the detector's inference, stage by stage, against the plain forward pass (``scripts/bench_detector.py``).

:func:`alternated_times` times several ways of predicting on the same frames, alternating their order frame by
frame so that a change in the machine's load hits them alike; :func:`stage_times` splits the model's own path
into its stages; :func:`detections_difference` says whether two ways give the same detections.

Examples
--------
>>> import numpy as np
>>> from simvis.detect import Detector, DetectorConfig
>>> from simvis.detect.reference import reference_predict
>>> det = Detector(DetectorConfig())
>>> clouds = [np.random.default_rng(i).uniform([0, -10, -1], [60, 10, 3], (3000, 3)).astype(np.float32)
...           for i in range(3)]
>>> t = alternated_times({"model": det.predict, "reference": lambda p: reference_predict(det, p)}, clouds, warmup=1)
>>> sorted(t), len(t["model"]["cpu_ms"])
(['model', 'reference'], 3)
>>> sorted(stage_times(det, clouds[:1])) == sorted(stage_times(det, clouds[:1], plain=True))
True
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

from .detector import Detector, validate_points


def alternated_times(predictors: Mapping[str, Callable[[ArrayLike], Any]], clouds: Sequence[ArrayLike],
                     warmup: int = 3) -> dict[str, dict[str, list]]:
    """Per predictor and frame: wall and thread-CPU milliseconds of one call, and its output.

    The predictors run on every frame, in an order rotated by one each frame (two predictors: alternated), after
    ``warmup`` untimed calls each on the first frames.

    Returns
    -------
    dict : name -> ``{"wall_ms": [...], "cpu_ms": [...], "outputs": [...]}``, one entry per frame.
    """
    if not predictors:
        raise ValueError("alternated_times: no predictors")
    names = list(predictors)
    for c in clouds[:warmup]:
        for n in names:
            predictors[n](c)
    out: dict[str, dict[str, list]] = {n: {"wall_ms": [], "cpu_ms": [], "outputs": []} for n in names}
    for i, c in enumerate(clouds):
        for n in names[i % len(names):] + names[: i % len(names)]:
            t, cpu = time.perf_counter(), time.thread_time()
            r = predictors[n](c)
            out[n]["wall_ms"].append(1000 * (time.perf_counter() - t))
            out[n]["cpu_ms"].append(1000 * (time.thread_time() - cpu))
            out[n]["outputs"].append(r)
    return out


def stage_times(det: Detector, clouds: Sequence[ArrayLike], plain: bool = False) -> dict[str, float]:
    """Median thread-CPU milliseconds per frame of the stages of ``det``'s inference with the head: ``input
    check`` (validation, to torch), ``encoder`` (pillars, point features, scatter), ``backbone``, ``heads and
    decode`` (shared conv, heads, peaks, boxes, circle NMS), and ``total``. ``plain``: the stages of the plain
    pass (``simvis.detect.reference``: its encoder, the backbone on a channels-first canvas with each BatchNorm
    after its convolution, every head on every cell, ``decode``) instead of the model's own."""
    from .decode import decode
    from .reference import reference_backbone, reference_encode

    m = det.model.eval()
    acc: dict[str, list[float]] = {k: [] for k in ("input check", "encoder", "backbone", "heads and decode", "total")}
    with torch.inference_mode():
        for c in clouds:
            t0 = time.thread_time()
            x = [torch.from_numpy(validate_points(c))]
            t1 = time.thread_time()
            canvas = reference_encode(m.encoder, x) if plain else m.encoder(x)
            t2 = time.thread_time()
            feats = reference_backbone(m.backbone, canvas) if plain else m.backbone(canvas)
            t3 = time.thread_time()
            if plain:
                decode(m.head(feats), det.config)
            else:
                m.head.detect(feats, det.config)
            t4 = time.thread_time()
            for k, v in zip(acc, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t4 - t0)):
                acc[k].append(1000 * v)
    return {k: float(np.median(v)) for k, v in acc.items()}


def detections_difference(a: Mapping[str, NDArray], b: Mapping[str, NDArray]) -> dict[str, Any]:
    """How far two predictions of one frame are apart: ``same`` (the same number of detections and the same
    labels once matched), and, over the matched pairs, the largest box difference relative to ``max(1, |b|)``
    (``box_rel``), the largest absolute score and visibility differences, and ``reordered`` (the score order
    differs: near-equal scores swapped). Detections are matched per label by BEV centre distance (optimal
    assignment), so an order swap of two near-equal scores is not a difference.

    >>> p = {"boxes": np.array([[10.0, 0, 0, 4, 2, 1.5, 0], [20.0, 3, 0, 4, 2, 1.5, 0]]),
    ...      "labels": np.array([0, 0]), "scores": np.array([0.5, 0.5])}
    >>> q = {k: v[::-1].copy() for k, v in p.items()}
    >>> r = detections_difference(p, q)
    >>> r["same"], r["box_rel"], r["reordered"]
    (True, 0.0, True)
    """
    la, lb = np.asarray(a["labels"]), np.asarray(b["labels"])
    res: dict[str, Any] = {"same": len(la) == len(lb) and np.array_equal(np.sort(la), np.sort(lb)),
                           "box_rel": 0.0, "score_abs": 0.0, "visibility_abs": 0.0, "reordered": False}
    if not res["same"]:
        return res
    ia, ib = [], []
    for lab in np.unique(la):
        pa, pb = np.flatnonzero(la == lab), np.flatnonzero(lb == lab)
        d = np.linalg.norm(a["boxes"][pa, None, :2] - b["boxes"][None, pb, :2], axis=2)
        r, c = linear_sum_assignment(d)
        ia += pa[r].tolist()
        ib += pb[c].tolist()
    ia, ib = np.array(ia, int), np.array(ib, int)
    ba, bb = np.asarray(a["boxes"])[ia], np.asarray(b["boxes"])[ib]
    res["box_rel"] = float((np.abs(ba - bb) / np.maximum(1.0, np.abs(bb))).max(initial=0.0))
    res["score_abs"] = float(np.abs(np.asarray(a["scores"])[ia] - np.asarray(b["scores"])[ib]).max(initial=0.0))
    if "visibility" in a and "visibility" in b:
        res["visibility_abs"] = float(np.abs(np.asarray(a["visibility"])[ia] - np.asarray(b["visibility"])[ib])
                                      .max(initial=0.0))
    res["reordered"] = not np.array_equal(ia, ib)
    return res


def head_cost_times(det: Detector, clouds: Sequence[ArrayLike], without: Detector | None = None, passes: int = 3,
                    warmup: int = 3) -> dict[str, Any]:
    """What the visibility head adds to ``det``'s inference, and what the exact algorithm would add instead.

    Alternated on the same frames (:func:`alternated_times`, ``passes`` passes): ``with head``
    (``predict(visibility="head")``), ``head skipped`` (the same network, ``visibility="none"``: every stage
    but the head's MLP), ``algorithm`` (the network without the head, then ``simvis.visibility`` on the boxes:
    the post-prediction workflow) and, given ``without``, the model trained without the head (``"none"``).
    The head's cost is the paired per-frame difference ``with head - head skipped`` (the same network, so the
    same detections: only the head's cells differ); the algorithm's likewise ``algorithm - head skipped``.

    Returns
    -------
    dict : per way ``{"cpu_ms_median", "cpu_ms_p90", "wall_ms_median"}``; ``head_cpu_ms`` and
    ``algorithm_cpu_ms`` (median of the paired differences, with the 25th and 75th percentiles as
    ``*_iqr``), ``pass_head_cpu_ms`` (the head's median per pass), ``frames``, ``passes``, ``detections_median``.

    >>> import numpy as np
    >>> from simvis.detect import DetectorConfig
    >>> det = Detector(DetectorConfig())
    >>> clouds = [np.random.default_rng(0).uniform([0, -10, -1], [60, 10, 3], (2000, 3)).astype(np.float32)]
    >>> r = head_cost_times(det, clouds, passes=1, warmup=0)
    >>> sorted(r["ways"]), r["frames"]
    (['algorithm', 'head skipped', 'with head'], 1)
    """
    if not det.has_vis_head:
        raise ValueError("head_cost_times: det has no visibility head")
    if without is not None and without.has_vis_head:
        raise ValueError("head_cost_times: without= must be a model trained without the head")
    if passes < 1 or not len(clouds):
        raise ValueError(f"head_cost_times: need frames and passes >= 1 (got {len(clouds)} frames, {passes} passes)")
    ways: dict[str, Callable[[ArrayLike], Any]] = {
        "with head": lambda p: det.predict(p, visibility="head"),
        "head skipped": lambda p: det.predict(p, visibility="none"),
        "algorithm": lambda p: det.predict(p, visibility="algorithm"),
    }
    if without is not None:
        ways["no-head model"] = lambda p: without.predict(p, visibility="none")
    acc: dict[str, dict[str, list]] = {n: {"wall_ms": [], "cpu_ms": []} for n in ways}
    pass_head, n_det = [], []
    for i in range(passes):
        t = alternated_times(ways, clouds, warmup=warmup if i == 0 else 0)
        pass_head.append(float(np.median(np.subtract(t["with head"]["cpu_ms"], t["head skipped"]["cpu_ms"]))))
        for n in ways:
            acc[n]["wall_ms"] += t[n]["wall_ms"]
            acc[n]["cpu_ms"] += t[n]["cpu_ms"]
        n_det += [len(o["scores"]) for o in t["with head"]["outputs"]]
    res: dict[str, Any] = {"frames": len(clouds), "passes": passes, "detections_median": float(np.median(n_det)),
                           "ways": {n: {"cpu_ms_median": float(np.median(a["cpu_ms"])),
                                        "cpu_ms_p90": float(np.percentile(a["cpu_ms"], 90)),
                                        "wall_ms_median": float(np.median(a["wall_ms"]))} for n, a in acc.items()},
                           "pass_head_cpu_ms": pass_head}
    for name, way in (("head", "with head"), ("algorithm", "algorithm")):
        d = np.subtract(acc[way]["cpu_ms"], acc["head skipped"]["cpu_ms"])
        res[f"{name}_cpu_ms"] = float(np.median(d))
        res[f"{name}_cpu_ms_iqr"] = [float(np.percentile(d, 25)), float(np.percentile(d, 75))]
    return res


def head_stage_times(det: Detector, clouds: Sequence[ArrayLike], repeats: int = 5) -> dict[str, Any]:
    """The visibility head's own cost inside the heads-and-decode stage, with the contention filtered out.

    Per frame the backbone's features are computed once; then ``CenterHead.detect`` with every head and with
    the visibility head skipped run ``repeats`` times each, interleaved, and the fastest of each is kept (the
    minimum of repeated runs of the same work is the least disturbed by other processes). The head's cost is the
    per-frame difference of the two minima; returned as the median over frames (``head_cpu_ms``) with the 25th
    and 75th percentiles (``head_cpu_ms_iqr``), beside the stage's own median minimum (``stage_cpu_ms``).

    >>> import numpy as np
    >>> from simvis.detect import DetectorConfig
    >>> det = Detector(DetectorConfig())
    >>> r = head_stage_times(det, [np.random.default_rng(0).uniform([0, -10, -1], [60, 10, 3], (2000, 3))], repeats=2)
    >>> sorted(r)
    ['frames', 'head_cpu_ms', 'head_cpu_ms_iqr', 'repeats', 'stage_cpu_ms']
    """
    if not det.has_vis_head:
        raise ValueError("head_stage_times: det has no visibility head")
    if repeats < 1 or not len(clouds):
        raise ValueError(f"head_stage_times: need frames and repeats >= 1 (got {len(clouds)}, {repeats})")
    m = det.model.eval()
    diffs, stage = [], []
    with torch.inference_mode():
        for c in clouds:
            feats = m.backbone(m.encoder([torch.from_numpy(validate_points(c))]))
            best = {(): float("inf"), ("vis",): float("inf")}
            for _ in range(repeats):
                for skip in best:
                    t = time.thread_time()
                    m.head.detect(feats, det.config, skip)
                    best[skip] = min(best[skip], 1000 * (time.thread_time() - t))
            diffs.append(best[()] - best[("vis",)])
            stage.append(best[()])
    return {"frames": len(clouds), "repeats": repeats, "head_cpu_ms": float(np.median(diffs)),
            "head_cpu_ms_iqr": [float(np.percentile(diffs, 25)), float(np.percentile(diffs, 75))],
            "stage_cpu_ms": float(np.median(stage))}
