"""The residual visibility head: a second stage after NMS that corrects the exact algorithm (issue 31, item 1).

The two first-stage estimates fail in opposite places: the exact ``simvis.visibility`` on the detected boxes
cannot know occluders the detector never output (buildings, barriers, missed vehicles), and the learned
``vis`` head has to relearn geometry the algorithm gets exactly. The residual head keeps the algorithm and
learns only its correction::

    visibility = clip(algorithm + residual(features), 0, 1)

For each detection kept by the operating point (score >= ``ResidualConfig.score_threshold``, class-agnostic NMS
:func:`~simvis.detect.baselines.select_detections`, the same selection as the evaluation's algorithm), the
features are (:func:`detection_features`):

* the exact algorithm's visibility over the kept detections, the head's visibility (if the detector has one),
  the score, the class, log range and log sizes;
* the point evidence pooled around the box in the sensor's view -- the **BEV sector map**: the box's azimuth
  span is cut into ``azimuth_bins`` sectors and its elevation span into a lower and an upper band, and in each
  of those cells the lidar points (ground removed) are counted by what they say about the box: *returns* (the
  point lies on the box: the box is seen there), *in front, explained* (nearer than the box and inside another
  kept detection: an occluder the algorithm already knows), *in front, unexplained* (nearer and inside no
  detection: an occluder the algorithm cannot know -- a building, a barrier, a missed car), *behind* (farther
  than the box: the ray went through where the box should be) and the cell being *empty* (no return at all
  where the box should return points). The shares per cell and the share of cells holding each kind are the
  features.

The last layer starts at zero, so an untrained head -- and any residual of zero -- reproduces the algorithm
exactly (tested). :func:`training_samples` builds the training set from the detector's own detections matched to
ground truth (BEV IoU >= ``match_iou``, class-agnostic, greedy by score, background detections dropped), with
jittered ground-truth boxes added when the matches are fewer than ``min_matches`` (:func:`jittered_frame`);
:func:`fit` trains it (L1 on the corrected visibility, early stopping on held-out frames).

Examples
--------
A car 20 m ahead whose left half a building hides (truth 0.5); the algorithm on the detected box says 1.0, an
untrained residual head repeats it exactly:

>>> import numpy as np
>>> from simvis.detect import DetectorConfig
>>> car = np.array([[20.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0]])
>>> pred = {"boxes": car, "labels": np.array([0]), "scores": np.array([0.9]), "visibility": np.array([0.6])}
>>> points = np.array([[17.8, -0.5, 1.0], [17.8, -0.8, 0.5]])   # returns from the car's visible right half
>>> res = ResidualHead(DetectorConfig())
>>> res.refine(points, pred).tolist()
[1.0]
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from torch import nn

from ..boxes import box_corners, to_local, validate_boxes, wrap_angle
from ..io import write_atomic
from .baselines import NMS_IOU, select_detections
from .config import DetectorConfig, PlainDictConfig
from .detector import algorithm_visibility
from .evaluation import bev_iou

CHECKPOINT_FORMAT = "simvis-residual-head/1"
#: The kinds of point evidence counted per sector cell (see the module docstring); "empty" is a flag per cell.
POINT_KINDS = ("return", "front_explained", "front_unexplained", "behind")


@dataclass(frozen=True)
class ResidualConfig(PlainDictConfig):
    """Hyper-parameters of the residual head (lengths in metres); the classes, the sensor height and the grid
    come from the detector's :class:`~simvis.detect.DetectorConfig`.

    ``score_threshold`` and ``nms_iou`` select the detections it refines and the occluders of the algorithm (the
    ``detector`` perception's operating point, 0.3). ``azimuth_bins`` x 2 elevation bands are the sector cells.
    A point lower than ``ground_z`` is ground; one within ``box_margin`` of a box lies on it. ``use_head``: the
    first-stage head's visibility is a feature (a detector without a head gets the algorithm's value there).
    ``hidden``: the MLP's hidden widths. Training: ``match_iou`` (BEV IoU to call a detection matched),
    ``min_matches`` (fewer matches than this: add ``jitter_copies`` jittered ground-truth frames per frame, with
    ``jitter_xy`` m, ``jitter_heading`` rad and ``jitter_size`` relative standard deviations).
    ``keep_clear``: a detection with nothing in front -- the algorithm's visibility is 1 (no other kept
    detection covers it) and no unexplained point lies in front of it in any sector cell -- keeps the
    algorithm's 1 instead of the corrected value (:func:`clear_in_front`): nothing the lidar saw hides it.
    Tried against the fully visible cars a fit lowered (docs/detector.md, "A gate against that fragility"),
    and rejected by validation there; off by default, so earlier checkpoints predict as they did.
    """

    score_threshold: float = 0.3
    nms_iou: float = NMS_IOU
    azimuth_bins: int = 8
    ground_z: float = 0.2
    box_margin: float = 0.2
    use_head: bool = True
    hidden: tuple[int, ...] = (64, 64)
    match_iou: float = 0.5
    min_matches: int = 2000
    jitter_copies: int = 1
    jitter_xy: float = 0.25
    jitter_heading: float = 0.05
    jitter_size: float = 0.05
    keep_clear: bool = False

    def __post_init__(self) -> None:
        if not 0 <= self.score_threshold < 1:
            raise ValueError(f"score_threshold: {self.score_threshold} must be in [0, 1)")
        if self.azimuth_bins < 1:
            raise ValueError(f"azimuth_bins: {self.azimuth_bins} must be >= 1")
        if self.box_margin < 0:
            raise ValueError(f"box_margin: {self.box_margin} must be >= 0")
        if not self.hidden or any(int(h) <= 0 for h in self.hidden):
            raise ValueError(f"hidden: {self.hidden} must be positive widths")
        if not 0 < self.match_iou <= 1:
            raise ValueError(f"match_iou: {self.match_iou} must be in (0, 1]")
        for name in ("min_matches", "jitter_copies"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: {getattr(self, name)} must be >= 0")


def feature_names(det_config: DetectorConfig, config: ResidualConfig) -> list[str]:
    """The names of the columns of :func:`detection_features`, in order."""
    names = ["algorithm", "head", "head_available", "score", "log_range", "log_dx", "log_dy", "log_dz",
             "azimuth_span", "elevation_span"]
    names += [f"class_{c}" for c in det_config.classes]
    for band in ("low", "high"):
        names += [f"cells_with_{k}_{band}" for k in (*POINT_KINDS, "empty")]
    for b in range(config.azimuth_bins):
        for band in ("low", "high"):
            names += [f"sector{b}_{band}_{k}" for k in (*POINT_KINDS, "empty")]
    return names


def clear_in_front(x: ArrayLike, algorithm: ArrayLike, names: Sequence[str]) -> NDArray[np.bool_]:
    """Which detections have nothing in front (K,) bool: the algorithm's visibility is 1 and no sector cell,
    low or high band, holds an unexplained point in front (the ``cells_with_front_unexplained_*`` columns of
    the features ``x``, whose column names are ``names``, are 0).

    >>> names = ["cells_with_front_unexplained_low", "cells_with_front_unexplained_high"]
    >>> clear_in_front([[0.0, 0.0], [0.0, 0.25], [0.0, 0.0]], [1.0, 1.0, 0.7], names).tolist()
    [True, False, False]
    """
    cols = [names.index(f"cells_with_front_unexplained_{band}") for band in ("low", "high")]
    x = np.asarray(x, np.float64).reshape(len(np.asarray(algorithm).reshape(-1)), -1)
    return (np.asarray(algorithm, np.float64).reshape(-1) >= 1.0) & np.all(x[:, cols] == 0.0, axis=1)


def sector_counts(points: ArrayLike, boxes: ArrayLike, occluders: ArrayLike, origin: ArrayLike,
                  config: ResidualConfig) -> NDArray[np.float64]:
    """Point evidence per box and sector cell: counts (K, azimuth_bins, 2, len(POINT_KINDS)).

    A point counts for box ``k`` when its direction from ``origin`` lies within the box's azimuth and elevation
    spans (those of its corners). It is a *return* if it lies on the box (within ``box_margin``), *in front* if
    it is nearer (BEV range) than the box's nearest corner -- *explained* when it lies on one of ``occluders``
    (the other kept detections), *unexplained* otherwise -- and *behind* if it is farther than the box's
    farthest corner. Points below ``ground_z`` are ground and ignored.

    >>> car = np.array([[20.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0]])
    >>> pts = np.array([[17.8, -0.5, 1.0], [15.0, 0.5, 1.0], [40.0, 0.1, 1.0], [18.0, 0.0, 0.05]])
    >>> c = sector_counts(pts, car, np.zeros((0, 7)), (0, 0, 1.8), ResidualConfig(azimuth_bins=2))
    >>> c.sum(axis=(1, 2)).tolist()   # return, front explained, front unexplained, behind (ground ignored)
    [[1.0, 0.0, 1.0, 1.0]]
    """
    b = validate_boxes(boxes, "boxes")
    occ = validate_boxes(occluders, "occluders")
    nb = config.azimuth_bins
    out = np.zeros((len(b), nb, 2, len(POINT_KINDS)))
    p = np.asarray(points, np.float64).reshape(-1, 3)
    p = p[p[:, 2] >= config.ground_z]
    if len(b) == 0 or len(p) == 0:
        return out
    o = np.asarray(origin, np.float64).reshape(3)
    rel = p - o
    az_p = np.arctan2(rel[:, 1], rel[:, 0])
    rho_p = np.hypot(rel[:, 0], rel[:, 1])
    el_p = np.arctan2(rel[:, 2], rho_p)
    crel = box_corners(b) - o  # (K, 8, 3)
    az0 = np.arctan2(b[:, 1] - o[1], b[:, 0] - o[0])
    daz_c = wrap_angle(np.arctan2(crel[..., 1], crel[..., 0]) - az0[:, None])
    lo, hi = daz_c.min(1), daz_c.max(1)
    rho_c = np.hypot(crel[..., 0], crel[..., 1])
    el_c = np.arctan2(crel[..., 2], rho_c)
    elo, ehi = el_c.min(1), el_c.max(1)
    daz = wrap_angle(az_p[None] - az0[:, None])  # (K, P)
    window = (daz >= lo[:, None]) & (daz <= hi[:, None]) & (el_p[None] >= elo[:, None]) & (el_p[None] <= ehi[:, None])
    k, j = np.nonzero(window)
    if len(k) == 0:
        return out
    # on its own box: the pair's point in the box frame
    rel_box = p[j] - b[k, :3]
    c, s = np.cos(b[k, 6]), np.sin(b[k, 6])
    lx, ly = c * rel_box[:, 0] + s * rel_box[:, 1], -s * rel_box[:, 0] + c * rel_box[:, 1]
    half = 0.5 * b[k, 3:6] + config.box_margin
    on_own = (np.abs(lx) <= half[:, 0]) & (np.abs(ly) <= half[:, 1]) & (np.abs(rel_box[:, 2]) <= half[:, 2])
    uj, inv = np.unique(j, return_inverse=True)
    if len(occ):
        loc = to_local(p[uj], occ)  # (M, U, 3)
        on_occ = (np.abs(loc) <= 0.5 * occ[:, None, 3:6] + config.box_margin).all(-1).any(0)[inv]
    else:
        on_occ = np.zeros(len(k), bool)
    front = ~on_own & (rho_p[j] < rho_c.min(1)[k])
    behind = ~on_own & (rho_p[j] > rho_c.max(1)[k])
    kind = np.full(len(k), -1)
    kind[behind] = 3
    kind[front & ~on_occ] = 2
    kind[front & on_occ] = 1
    kind[on_own] = 0
    span = np.maximum(hi - lo, 1e-9)
    az_bin = np.clip(((daz[k, j] - lo[k]) / span[k] * nb).astype(np.int64), 0, nb - 1)
    band = (el_p[j] >= 0.5 * (elo[k] + ehi[k])).astype(np.int64)
    keep = kind >= 0
    np.add.at(out, (k[keep], az_bin[keep], band[keep], kind[keep]), 1.0)
    return out


def detection_features(points: ArrayLike, boxes: ArrayLike, labels: ArrayLike, scores: ArrayLike,
                       algorithm: ArrayLike, head: ArrayLike | None, origin: ArrayLike,
                       det_config: DetectorConfig, config: ResidualConfig) -> NDArray[np.float32]:
    """The features (K, F) of kept detections (columns: :func:`feature_names`); the other kept detections are
    the explained occluders. ``head=None``: no first-stage head (its column gets the algorithm's value)."""
    b = validate_boxes(boxes, "boxes")
    n = len(b)
    a = np.asarray(algorithm, np.float64).reshape(-1)
    if head is None or not config.use_head:
        h, avail = a, np.zeros(n)
    else:
        h = np.asarray(head, np.float64).reshape(-1)
        avail = np.ones(n)
    cnt = sector_counts(points, b, b, origin, config)
    # the box itself is in the occluder set: its own returns are "return" (tested before "explained")
    total = cnt.sum(-1, keepdims=True)
    share = cnt / np.maximum(total, 1.0)
    empty = (total == 0).astype(np.float64)
    cells = np.concatenate([share, empty], -1)  # (K, bins, 2, kinds + 1)
    pooled = np.concatenate([(cnt > 0).mean(1), empty.mean(1)], -1)  # (K, 2, kinds + 1)
    o = np.asarray(origin, np.float64).reshape(3)
    crel = box_corners(b) - o
    az0 = np.arctan2(b[:, 1] - o[1], b[:, 0] - o[0])
    daz = wrap_angle(np.arctan2(crel[..., 1], crel[..., 0]) - az0[:, None]) if n else np.zeros((0, 8))
    el = np.arctan2(crel[..., 2], np.hypot(crel[..., 0], crel[..., 1])) if n else np.zeros((0, 8))
    lab = np.asarray(labels, np.int64).reshape(-1)
    onehot = np.zeros((n, len(det_config.classes)))
    onehot[np.arange(n), np.clip(lab, 0, len(det_config.classes) - 1)] = 1.0
    scal = np.column_stack([
        a, h, avail, np.asarray(scores, np.float64).reshape(-1),
        np.log1p(np.hypot(b[:, 0] - o[0], b[:, 1] - o[1])), np.log(np.maximum(b[:, 3:6], 1e-3)),
        daz.max(1) - daz.min(1) if n else np.zeros(0), el.max(1) - el.min(1) if n else np.zeros(0), onehot,
    ]) if n else np.zeros((0, 10 + len(det_config.classes)))
    flat = [v.reshape(n, int(np.prod(v.shape[1:]))) for v in (pooled, cells)]
    return np.concatenate([scal, *flat], 1).astype(np.float32)


class ResidualNet(nn.Module):
    """Standardised features -> MLP -> the residual (one number per detection). The last layer starts at zero:
    before training the residual is exactly 0 (the algorithm unchanged)."""

    def __init__(self, n_features: int, hidden: Sequence[int]) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        cin = n_features
        for h in hidden:
            layers += [nn.Linear(cin, int(h)), nn.ReLU()]
            cin = int(h)
        last = nn.Linear(cin, 1)
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)
        self.mlp = nn.Sequential(*layers, last)
        self.register_buffer("mean", torch.zeros(n_features))
        self.register_buffer("scale", torch.ones(n_features))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.mlp((x - self.mean) / self.scale).squeeze(-1)


class ResidualHead:
    """The trained second stage: :meth:`refine` a detector's output with the residual correction.

    Built from the detector's config (classes, sensor height) and a :class:`ResidualConfig`; saved and loaded
    like the detector (a plain dict loadable with ``weights_only=True``, written atomically).
    """

    def __init__(self, det_config: DetectorConfig, config: ResidualConfig | None = None,
                 net: ResidualNet | None = None, meta: dict[str, Any] | None = None) -> None:
        self.det_config = det_config
        self.config = config or ResidualConfig()
        self.feature_names = feature_names(det_config, self.config)
        self.n_features = len(self.feature_names)
        self.net = net if net is not None else ResidualNet(self.n_features, self.config.hidden)
        self.net.eval()
        self.meta: dict[str, Any] = dict(meta or {})

    def selected(self, pred: Mapping[str, NDArray]) -> NDArray[np.int64]:
        """Indices into ``pred`` of the detections the head refines (score threshold, class-agnostic NMS)."""
        n = len(np.asarray(pred["scores"]).reshape(-1))
        tagged = {"scores": pred["scores"], "boxes": np.asarray(pred["boxes"], np.float64).reshape(-1, 7),
                  "index": np.arange(n)}
        return select_detections(tagged, self.config.score_threshold, self.config.nms_iou)["index"].astype(np.int64)

    def features(self, points: ArrayLike, pred: Mapping[str, NDArray],
                 origin: ArrayLike | None = None) -> tuple[NDArray[np.int64], NDArray[np.float32], NDArray]:
        """(kept indices, their features, their algorithm visibility) for one frame."""
        origin = self.det_config.sensor_origin if origin is None else origin
        idx = self.selected(pred)
        boxes = np.asarray(pred["boxes"], np.float64).reshape(-1, 7)[idx]
        alg = algorithm_visibility(boxes, origin)
        head = np.asarray(pred["visibility"], np.float64)[idx] if "visibility" in pred else None
        x = detection_features(points, boxes, np.asarray(pred["labels"])[idx], np.asarray(pred["scores"])[idx],
                               alg, head, origin, self.det_config, self.config)
        return idx, x, alg

    @torch.no_grad()
    def predict_features(self, x: NDArray[np.float32], algorithm: NDArray) -> NDArray[np.float64]:
        """``clip(algorithm + residual(x), 0, 1)``; with ``config.keep_clear`` the algorithm's value where
        :func:`clear_in_front`."""
        if len(x) == 0:
            return np.zeros(0)
        self.net.eval()
        r = self.net(torch.from_numpy(np.ascontiguousarray(x, np.float32))).double().numpy()
        a = np.asarray(algorithm, np.float64)
        out = np.clip(a + r, 0.0, 1.0)
        if self.config.keep_clear:
            clear = clear_in_front(x, a, self.feature_names)
            out[clear] = a[clear]
        return out

    def refine(self, points: ArrayLike, pred: Mapping[str, NDArray], origin: ArrayLike | None = None
               ) -> NDArray[np.float64]:
        """The refined visibility (K,) of every detection of ``pred`` (a ``Detector.predict`` output).

        The kept detections (:meth:`selected`) get ``clip(algorithm + residual, 0, 1)``; the others -- below the
        score threshold or removed by NMS, so never true positives at the operating point -- keep the head's
        value, or, without a head, the exact algorithm over all detections. ``origin``: the sensor (default
        ``(0, 0, sensor_height)``).
        """
        n = len(np.asarray(pred["scores"]).reshape(-1))
        origin = self.det_config.sensor_origin if origin is None else origin
        if "visibility" in pred:
            out = np.asarray(pred["visibility"], np.float64).reshape(-1).copy()
        else:
            out = algorithm_visibility(np.asarray(pred["boxes"], np.float64).reshape(-1, 7), origin)
        if n == 0:
            return out
        idx, x, alg = self.features(points, pred, origin)
        out[idx] = self.predict_features(x, alg)
        return out

    # ---------------------------------------------------------------- persistence
    def state(self) -> dict[str, Any]:
        return {"format": CHECKPOINT_FORMAT, "detector_config": self.det_config.to_dict(),
                "config": self.config.to_dict(), "state_dict": self.net.state_dict(), "meta": self.meta}

    def save(self, path: str | os.PathLike) -> None:
        """Write the checkpoint atomically."""
        write_atomic(path, lambda f: torch.save(self.state(), f), mode="wb")

    @classmethod
    def load(cls, path: str | os.PathLike) -> ResidualHead:
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"residual head {str(path)!r}: no such file")
        state = torch.load(path, map_location="cpu", weights_only=True)
        if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
            fmt = state.get("format") if isinstance(state, dict) else type(state).__name__
            raise ValueError(f"{path}: format {fmt!r} is not {CHECKPOINT_FORMAT!r}")
        det_config = DetectorConfig.from_dict(state["detector_config"])
        config = ResidualConfig.from_dict(state["config"])
        head = cls(det_config, config, meta=state.get("meta"))
        head.net.load_state_dict(state["state_dict"])
        return head


# ---------------------------------------------------------------- training data and fit
def match_detections(boxes: ArrayLike, scores: ArrayLike, gt_boxes: ArrayLike, gt_ignore: ArrayLike,
                     iou: float) -> NDArray[np.int64]:
    """Per detection, the matched ground-truth row or -1: greedy by decreasing score, each detection takes the
    unmatched ground truth of highest BEV IoU if it is at least ``iou``, whatever the classes (the
    calibration's rule); ignored ground truth is never matched.

    >>> match_detections([[0, 0, 1, 4, 2, 1.5, 0], [0.3, 0, 1, 4, 2, 1.5, 0]], [0.5, 0.9],
    ...                  [[0.2, 0, 1, 4, 2, 1.5, 0]], [False], 0.5).tolist()
    [-1, 0]
    """
    b = validate_boxes(boxes, "detections")
    g = validate_boxes(gt_boxes, "ground truth")
    out = np.full(len(b), -1, np.int64)
    if len(b) == 0 or len(g) == 0:
        return out
    ov = bev_iou(b, g)
    ov[:, np.asarray(gt_ignore, bool).reshape(-1)] = -1.0
    taken = np.zeros(len(g), bool)
    for d in np.argsort(-np.asarray(scores, float).reshape(-1), kind="stable"):
        row = np.where(taken, -1.0, ov[d])
        m = int(np.argmax(row))
        if row[m] >= iou:
            out[d], taken[m] = m, True
    return out


def jittered_frame(gt: Mapping[str, NDArray], rng: np.random.Generator, config: ResidualConfig
                   ) -> dict[str, NDArray]:
    """A pseudo detector output of a frame's counted ground truth with jittered boxes (centre, heading, sizes),
    score 1, no head: extra training samples when the detector's own matches are few."""
    keep = ~np.asarray(gt["ignore"], bool)
    b = np.asarray(gt["boxes"], np.float64)[keep].copy()
    b[:, :2] += rng.normal(0.0, config.jitter_xy, (len(b), 2))
    b[:, 3:6] *= np.exp(rng.normal(0.0, config.jitter_size, (len(b), 3)))
    b[:, 6] = wrap_angle(b[:, 6] + rng.normal(0.0, config.jitter_heading, len(b)))
    return {"boxes": b, "labels": np.asarray(gt["labels"])[keep], "scores": np.ones(len(b))}


def training_samples(head: ResidualHead, points: Sequence[ArrayLike], preds: Sequence[Mapping[str, NDArray]],
                     gts: Sequence[Mapping[str, NDArray]], occluders: Sequence[ArrayLike],
                     origins: Sequence[ArrayLike], groups: Sequence[Any], rng: np.random.Generator | None = None,
                     jitter: bool | None = None) -> dict[str, NDArray]:
    """Features ``x``, algorithm ``algorithm``, truth ``truth``, ``group`` and ``jittered`` of the kept detections
    matched to ground truth (:func:`match_detections`; detections lying in a static occluder,
    ``simvis.detect.scenarios.background_detections``, dropped), over frames.

    ``jitter=None`` adds jittered ground-truth frames (:func:`jittered_frame`, ``config.jitter_copies`` per
    frame) only when the detector's matches are fewer than ``config.min_matches``; ``True`` / ``False`` force it.
    """
    from .scenarios import background_detections

    cfg = head.config
    if not (len(points) == len(preds) == len(gts) == len(occluders) == len(origins) == len(groups)):
        raise ValueError("training_samples: points, preds, gts, occluders, origins and groups differ in length")
    rows: dict[str, list] = {"x": [], "algorithm": [], "truth": [], "group": [], "jittered": []}

    def add(pts, pred, gt, occ, origin, group, jittered):
        idx, x, alg = head.features(pts, pred, origin)
        boxes = np.asarray(pred["boxes"], np.float64).reshape(-1, 7)[idx]
        m = match_detections(boxes, np.asarray(pred["scores"])[idx], gt["boxes"], gt["ignore"], cfg.match_iou)
        ok = (m >= 0) & ~background_detections(boxes, occ)
        rows["x"].append(x[ok])
        rows["algorithm"].append(alg[ok])
        rows["truth"].append(np.asarray(gt["visibility"], np.float64)[m[ok]])
        rows["group"].append(np.full(int(ok.sum()), group, dtype=object))
        rows["jittered"].append(np.full(int(ok.sum()), jittered))

    for f in range(len(preds)):
        add(points[f], preds[f], gts[f], occluders[f], origins[f], groups[f], False)
    n_matched = sum(len(t) for t in rows["truth"])
    if jitter is None:
        jitter = n_matched < cfg.min_matches
    if jitter:
        rng = rng or np.random.default_rng(0)
        for f in range(len(preds)):
            for _ in range(cfg.jitter_copies):
                add(points[f], jittered_frame(gts[f], rng, cfg), gts[f], occluders[f], origins[f], groups[f], True)
    nf = head.n_features
    return {"x": np.concatenate(rows["x"]) if rows["x"] else np.zeros((0, nf), np.float32),
            "algorithm": np.concatenate(rows["algorithm"]) if rows["x"] else np.zeros(0),
            "truth": np.concatenate(rows["truth"]) if rows["x"] else np.zeros(0),
            "group": np.concatenate(rows["group"]) if rows["x"] else np.zeros(0, object),
            "jittered": np.concatenate(rows["jittered"]).astype(bool) if rows["x"] else np.zeros(0, bool),
            "n_matched": n_matched, "jitter_added": bool(jitter)}


def fit(head: ResidualHead, train: Mapping[str, NDArray], val: Mapping[str, NDArray] | None = None, *,
        steps: int = 3000, batch_size: int = 512, lr: float = 2e-3, weight_decay: float = 1e-4, seed: int = 0,
        eval_every: int = 100) -> dict[str, Any]:
    """Train the residual net: AdamW on the L1 error of ``algorithm + residual`` against ``truth``, mini-batches
    drawn by a seeded generator; the features are standardised by the training set's mean and spread. With
    ``val``, the weights of the lowest validation error (checked every ``eval_every`` steps) are kept.
    With ``head.config.keep_clear`` the net is fitted to the samples the gate leaves to it (those not
    :func:`clear_in_front`), and validated with the gate. Returns the history (``step``, ``train_l1``,
    ``val_l1``) and the best step."""
    use = np.ones(len(train["truth"]), bool)
    if head.config.keep_clear:
        use = ~clear_in_front(train["x"], train["algorithm"], head.feature_names)
    x = torch.from_numpy(np.ascontiguousarray(np.asarray(train["x"])[use], np.float32))
    a = torch.from_numpy(np.asarray(train["algorithm"], np.float32)[use])
    t = torch.from_numpy(np.asarray(train["truth"], np.float32)[use])
    if len(x) == 0:
        raise ValueError("fit: no training samples")
    torch.manual_seed(seed)
    net = head.net
    with torch.no_grad():
        net.mean.copy_(x.mean(0))
        net.scale.copy_(x.std(0).clamp_min(1e-3))
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, steps))
    gen = torch.Generator().manual_seed(seed)

    def val_l1() -> float:
        if val is None or not len(val["truth"]):
            return float("nan")
        v = head.predict_features(val["x"], val["algorithm"])
        return float(np.abs(v - val["truth"]).mean())

    history: list[dict[str, float]] = []
    best = (val_l1(), 0, {k: v.clone() for k, v in net.state_dict().items()})
    history.append({"step": 0, "train_l1": float((a - t).abs().mean()), "val_l1": best[0]})
    run = 0.0
    for step in range(1, steps + 1):
        net.train()
        idx = torch.randint(0, len(x), (min(batch_size, len(x)),), generator=gen)
        loss = (a[idx] + net(x[idx]) - t[idx]).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        run += loss.item()
        if step % eval_every == 0 or step == steps:
            v = val_l1()
            history.append({"step": step, "train_l1": run / (step - history[-1]["step"]), "val_l1": v})
            run = 0.0
            if val is not None and v < best[0]:
                best = (v, step, {k: w.clone() for k, w in net.state_dict().items()})
    if val is not None and np.isfinite(best[0]):
        net.load_state_dict(best[2])
    net.eval()
    return {"history": history, "best_step": best[1] if val is not None else steps, "best_val_l1": best[0]}


# ---------------------------------------------------------------- evaluation against the two baselines
#: The issue's goal on levels 2-3 for the residual head's AE.
GOAL_23 = 0.08
#: The estimates compared on the same true positives.
ESTIMATES = ("residual", "head", "algorithm", "fused")


def compare_estimates(tp_head: Mapping[str, NDArray], tp_residual: Mapping[str, NDArray], groups: ArrayLike,
                      n_boot: int = 2000) -> dict[str, Any]:
    """The residual head against the plain head, the algorithm on detections and ``min(head, algorithm)`` on the
    same true positives, per subset, with the issue's goal check.

    ``tp_head`` / ``tp_residual``: :func:`simvis.detect.scenarios.collect`'s ``tp`` with the detector's own
    ``visibility`` (the head) and with the refined one; the matching depends only on boxes, labels and scores,
    so both hold the same true positives in the same order (checked). ``groups``: one per true positive (its
    episode), for the bootstrap.

    Subsets: ``all``, ``v1``-``v4``, ``levels 2-3``, each range bin, each scenario, ``unlabelled-occluded`` and
    ``vehicles-only``. Per subset: ``n``, the AE of each of ``ESTIMATES``, ``best`` (the better of head and
    algorithm there), and bootstraps over ``groups`` (:func:`~simvis.detect.scenarios.bootstrap_difference`) of
    the residual's AE minus the best baseline's, the head's and the algorithm's (negative: the residual better).
    ``goal``: ``no_subset_worse`` (no subset whose residual-minus-best interval lies above 0; the offenders
    listed), ``levels_2_3`` (AE <= ``GOAL_23`` and below both head and algorithm) and ``unlabelled`` (below both).

    >>> tp = {"truth": np.array([0.5, 1.0, 0.5]), "head": np.array([0.5, 0.9, 0.8]),
    ...       "algorithm": np.array([1.0, 1.0, 0.5]), "fused": np.array([0.5, 0.9, 0.5]),
    ...       "unlabeled": np.array([0.5, 0.0, 0.0]), "range": np.array([10.0, 30.0, 30.0]),
    ...       "scenario": np.array(["a", "a", "b"], dtype=object)}
    >>> r = compare_estimates(tp, {**tp, "head": np.array([0.5, 1.0, 0.5])}, ["e1", "e2", "e3"])
    >>> r["subsets"]["all"]["residual"], r["subsets"]["unlabelled-occluded"]["best"], r["goal"]["unlabelled"]
    (0.0, 'head', False)
    """
    from .. import visibility_level
    from .scenarios import UNLABELED_MIN, bootstrap_difference, range_bin, range_names

    t = np.asarray(tp_head["truth"], float)
    if not np.array_equal(t, np.asarray(tp_residual["truth"], float)):
        raise ValueError("compare_estimates: the head's and the residual's true positives differ")
    est = {"residual": np.asarray(tp_residual["head"], float), "head": np.asarray(tp_head["head"], float),
           "algorithm": np.asarray(tp_head["algorithm"], float), "fused": np.asarray(tp_head["fused"], float)}
    err = {k: np.abs(v - t) for k, v in est.items()}
    g = np.asarray(groups, dtype=object).reshape(-1)
    lv = visibility_level(t) if len(t) else np.zeros(0, np.int64)
    rb = range_bin(tp_head["range"])
    unl = np.asarray(tp_head["unlabeled"], float) >= UNLABELED_MIN
    subsets: dict[str, NDArray[np.bool_]] = {"all": np.ones(len(t), bool)}
    subsets.update({f"v{k}": lv == k for k in (1, 2, 3, 4)})
    subsets["levels 2-3"] = (lv == 2) | (lv == 3)
    subsets.update({f"range {name}": rb == i for i, name in enumerate(range_names())})
    scen = np.asarray(tp_head["scenario"], dtype=object)
    subsets.update({f"scenario {s}": scen == s for s in sorted(set(scen.tolist()))})
    subsets["unlabelled-occluded"] = unl
    subsets["vehicles-only"] = ~unl
    rows: dict[str, dict] = {}
    for name, m in subsets.items():
        n = int(m.sum())
        if not n:
            continue
        row: dict[str, Any] = {"n": n, **{k: float(err[k][m].mean()) for k in ESTIMATES}}
        best = "head" if row["head"] <= row["algorithm"] else "algorithm"
        row["best"] = best
        for other in ("best", "head", "algorithm"):
            key = best if other == "best" else other
            row[f"residual_minus_{other}"] = bootstrap_difference(err["residual"][m], err[key][m], g[m], n_boot)
        row["worse_than_best"] = bool(row["residual_minus_best"]["lo"] > 0)
        rows[name] = row
    worse = [k for k, r in rows.items() if r["worse_than_best"]]

    def beats_both(key: str) -> bool:
        r = rows.get(key)
        return bool(r is not None and r["residual"] < r["head"] and r["residual"] < r["algorithm"])

    l23 = rows.get("levels 2-3")
    goal = {"no_subset_worse": not worse, "worse_subsets": worse,
            "levels_2_3": bool(beats_both("levels 2-3") and l23["residual"] <= GOAL_23),
            "unlabelled": beats_both("unlabelled-occluded")}
    goal["met"] = goal["no_subset_worse"] and goal["levels_2_3"] and goal["unlabelled"]
    return {"subsets": rows, "goal": goal}


def comparison_markdown(cmp: Mapping[str, Any], title: str) -> list[str]:
    """The markdown table of :func:`compare_estimates` (one row per subset) and its goal line."""
    lines = [f"#### {title}", "",
             "| subset | n | residual | head | algorithm on detections | min(head, algorithm) | better baseline "
             "| residual - better [95 %] |", "|---|---|---|---|---|---|---|---|"]
    for name, r in cmp["subsets"].items():
        d = r["residual_minus_best"]
        mark = " (worse)" if r["worse_than_best"] else (" (better)" if d["hi"] < 0 else "")
        vals = " | ".join(f"{r[k]:.3f}" for k in ESTIMATES)
        lines.append(f"| {name} | {r['n']} | {vals} | {r['best']} | {d['mean']:+.3f} [{d['lo']:+.3f}, "
                     f"{d['hi']:+.3f}]{mark} |")
    g = cmp["goal"]
    lines += ["", f"Goal: no subset worse than the better baseline beyond its interval: "
              f"{'met' if g['no_subset_worse'] else 'NOT met (' + ', '.join(g['worse_subsets']) + ')'}; "
              f"levels 2-3 below both and <= {GOAL_23}: {'met' if g['levels_2_3'] else 'NOT met'}; "
              f"unlabelled-occluded below both: {'met' if g['unlabelled'] else 'NOT met'}.", ""]
    return lines


def subset_breakdown(tp: Mapping[str, NDArray], mask: ArrayLike, tol: float = 1e-3) -> dict[str, Any]:
    """Where the residual's AE on a subset of true positives comes from, against the algorithm's.

    ``tp``: the true positives of the refined predictions (:func:`simvis.detect.scenarios.collect`: ``truth``,
    ``head`` = the refined value, ``algorithm``); ``mask`` selects the subset. Counts: ``n``, ``not_fully_visible``
    (truth < 1 - tol), ``algorithm_exact`` (error <= 1e-9), ``residual_off`` (error > ``tol``), ``residual_off_01``
    (> 0.01), ``residual_better`` / ``residual_worse`` (paired, beyond 1e-9); the mean AEs; and the residual's
    largest errors with the algorithm's there (``largest``: up to 3 pairs).

    >>> tp = {"truth": np.ones(4), "head": np.array([1.0, 0.9995, 0.84, 1.0]), "algorithm": np.ones(4)}
    >>> b = subset_breakdown(tp, np.ones(4, bool))
    >>> b["residual_off"], b["residual_worse"], b["algorithm_exact"], round(b["residual_ae"], 4), b["largest"][0]
    (1, 2, 4, 0.0401, [0.16, 0.0])
    """
    m = np.asarray(mask, bool)
    t, r, a = (np.asarray(tp[k], float)[m] for k in ("truth", "head", "algorithm"))
    er, ea = np.abs(r - t), np.abs(a - t)
    order = np.argsort(-er)[:3]
    return {"n": int(m.sum()), "not_fully_visible": int((t < 1 - tol).sum()), "algorithm_exact": int((ea <= 1e-9).sum()),
            "residual_off": int((er > tol).sum()), "residual_off_01": int((er > 0.01).sum()),
            "residual_better": int((er < ea - 1e-9).sum()), "residual_worse": int((er > ea + 1e-9).sum()),
            "residual_ae": float(er.mean()) if len(er) else float("nan"),
            "algorithm_ae": float(ea.mean()) if len(ea) else float("nan"),
            "largest": [[round(float(er[i]), 4), round(float(ea[i]), 4)] for i in order]}
