"""Decoding the head maps into boxes: 3x3 max-pool peaks, top-K, score threshold, optional circle NMS."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import Tensor

from .config import DetectorConfig
from .targets import SIGMOID_HEADS

#: Per head: how its gathered values (K, C) become output columns. ``center`` and ``center_z`` make the box
#: position, ``dim`` the sizes, ``rot`` the heading; any other head is returned under its own name (``vis`` ->
#: ``visibility``).
OUTPUT_NAMES: dict[str, str] = {"vis": "visibility"}


def _boxes_from(values: Mapping[str, Tensor], xs: Tensor, ys: Tensor, config: DetectorConfig) -> Tensor:
    s = config.out_stride
    vx, vy = config.pillar_size[0] * s, config.pillar_size[1] * s
    x0, y0 = config.point_range[0], config.point_range[1]
    off = values["center"]
    x = (xs.to(off.dtype) + off[:, 0]) * vx + x0
    y = (ys.to(off.dtype) + off[:, 1]) * vy + y0
    z = values["center_z"][:, 0]
    dims = values["dim"].clamp(max=5.0).exp()
    heading = torch.atan2(values["rot"][:, 0], values["rot"][:, 1])
    return torch.stack([x, y, z, dims[:, 0], dims[:, 1], dims[:, 2], heading], 1)


def circle_nms(centres: NDArray, scores: NDArray, labels: NDArray, distance: float) -> NDArray[np.intp]:
    """Greedy per-class suppression by BEV centre distance; returns kept indices, by decreasing score."""
    order = np.argsort(-scores, kind="stable")
    if distance <= 0 or len(order) == 0:
        return order
    c = centres[order]
    d2 = ((c[:, None, :] - c[None, :, :]) ** 2).sum(-1)
    same = labels[order][:, None] == labels[order][None, :]
    close = (d2 < distance**2) & same
    keep = np.ones(len(order), bool)
    for i in range(len(order)):
        if keep[i]:
            close_i = close[i].copy()
            close_i[: i + 1] = False
            keep[close_i] = False
    return order[keep]


#: The heads that make the box (the others are returned under their own names).
BOX_HEADS = ("center", "center_z", "dim", "rot")


def max_pool3x3(x: Tensor) -> Tensor:
    """``F.max_pool2d(x, 3, stride=1, padding=1)`` as two separable 3-wide maxima of shifted views: the same
    values (a max is exact), ~9x faster on CPU for a heatmap of 3 x 36 x 120 (0.35 -> 0.04 ms).

    >>> x = torch.rand(2, 3, 5, 7)
    >>> torch.equal(max_pool3x3(x), F.max_pool2d(x, 3, stride=1, padding=1))
    True
    """
    p = F.pad(x, (1, 1, 1, 1), value=float("-inf"))
    rows = torch.maximum(torch.maximum(p[..., :-2], p[..., 1:-1]), p[..., 2:])
    return torch.maximum(torch.maximum(rows[..., :-2, :], rows[..., 1:-1, :]), rows[..., 2:, :])


@torch.no_grad()
def select_peaks(hm_logits: Tensor, config: DetectorConfig) -> list[tuple[Tensor, Tensor, Tensor]]:
    """The detections of each frame on the heatmap logits (B, classes, ny, nx): sigmoid, 3x3 max-pool peaks, the
    ``config.top_k`` best, those scoring above ``config.score_threshold``. Per frame ``(scores, labels, cells)``
    (K,) each, by decreasing score; ``cells`` index the flattened ``ny * nx`` map."""
    hm = torch.sigmoid(hm_logits)
    hm = hm * (max_pool3x3(hm) == hm)
    b, ncls, ny, nx = hm.shape
    k = min(config.top_k, ncls * ny * nx)
    scores, idx = hm.reshape(b, -1).topk(k)
    labels = idx // (ny * nx)
    cell = idx % (ny * nx)
    out = []
    for i in range(b):
        keep = scores[i] > config.score_threshold
        out.append((scores[i][keep], labels[i][keep], cell[i][keep]))
    return out


@torch.no_grad()
def frame_detections(values: Mapping[str, Tensor], scores: Tensor, labels: Tensor, cells: Tensor,
                     config: DetectorConfig) -> dict[str, NDArray]:
    """One frame's output from the raw head values at its peak cells (name -> (K, C), as the heads give them:
    logits for the sigmoid heads): boxes, circle NMS, sorted by decreasing score; see :func:`decode`."""
    nx = config.out_size[0]
    vals = {name: torch.sigmoid(v) if name in SIGMOID_HEADS else v for name, v in values.items()}
    boxes = _boxes_from(vals, cells % nx, cells // nx, config).double().numpy()
    sc = scores.double().numpy()
    lab = labels.numpy().astype(np.int64)
    order = circle_nms(boxes[:, :2], sc, lab, config.nms_distance)
    frame = {"boxes": boxes[order], "labels": lab[order], "scores": sc[order]}
    for name, v in vals.items():
        if name not in BOX_HEADS:
            v = v.double().numpy()[order]
            frame[OUTPUT_NAMES.get(name, name)] = v[:, 0] if v.shape[1] == 1 else v
    return frame


@torch.no_grad()
def decode(preds: Mapping[str, Tensor], config: DetectorConfig) -> list[dict[str, NDArray]]:
    """Per frame a dict of ``boxes`` (K, 7) float64, ``labels`` (K,) int64, ``scores`` (K,) float64, and one
    array (K,) per extra head (``visibility`` for the vis head), sorted by decreasing score.

    ``preds``: the network's maps, name -> (B, C, ny, nx) (``hm``: class logits). :func:`select_peaks` finds the
    detections; :func:`frame_detections` reads the other maps at their cells.
    """
    out = []
    for i, (scores, labels, cells) in enumerate(select_peaks(preds["hm"], config)):
        values = {name: p[i].reshape(p.shape[1], -1)[:, cells].T for name, p in preds.items() if name != "hm"}
        out.append(frame_detections(values, scores, labels, cells, config))
    return out
