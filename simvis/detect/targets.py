"""Training targets (CenterPoint style) and the loss: Gaussian class heatmaps + masked L1 at object centres."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import Tensor

from .config import DetectorConfig

#: Per regression head: ``f(boxes (N, 7), attrs, cell (N, 2) float cell coordinates) -> (N, C)`` target.
#: ``attrs`` holds per-object extras such as ``"visibility"`` (N,). Adding a head = one entry here + one
#: entry in ``DetectorConfig.heads`` + its decode in ``simvis.detect.decode.DECODERS``.
TargetFn = Callable[[NDArray[np.float64], Mapping[str, NDArray[np.float64]], NDArray[np.float64]], NDArray]
REGRESSION_TARGETS: dict[str, TargetFn] = {
    "center": lambda b, a, cell: cell - np.floor(cell),
    "center_z": lambda b, a, cell: b[:, 2:3],
    "dim": lambda b, a, cell: np.log(b[:, 3:6]),
    "rot": lambda b, a, cell: np.stack([np.sin(b[:, 6]), np.cos(b[:, 6])], 1),
    "vis": lambda b, a, cell: np.asarray(a["visibility"], dtype=np.float64)[:, None],
}

#: Heads whose raw output goes through a sigmoid before the loss and at decode time.
SIGMOID_HEADS = frozenset({"vis"})


def gaussian_radius(height: NDArray, width: NDArray, min_overlap: float = 0.1) -> NDArray:
    """CenterNet's radius (in cells) so that a box shifted by it keeps IoU >= ``min_overlap`` (3 cases, min)."""
    h, w = np.asarray(height, float), np.asarray(width, float)
    b1 = h + w
    c1 = w * h * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + np.sqrt(b1**2 - 4 * c1)) / 2
    b2 = 2 * (h + w)
    c2 = (1 - min_overlap) * w * h
    r2 = (b2 + np.sqrt(b2**2 - 16 * c2)) / 2
    a3 = 4 * min_overlap
    b3 = -2 * min_overlap * (h + w)
    c3 = (min_overlap - 1) * w * h
    r3 = (b3 + np.sqrt(b3**2 - 4 * a3 * c3)) / 2
    return np.minimum(np.minimum(r1, r2), r3)


def draw_gaussian(heatmap: NDArray[np.float32], ix: int, iy: int, radius: int) -> None:
    """Max-blend a Gaussian peak (sigma = (2r+1)/6, value 1 at (iy, ix)) into ``heatmap`` (ny, nx) in place."""
    sigma = (2 * radius + 1) / 6
    r = np.arange(-radius, radius + 1)
    g = np.exp(-(r[None, :] ** 2 + r[:, None] ** 2) / (2 * sigma**2)).astype(np.float32)
    ny, nx = heatmap.shape
    x0, x1 = max(0, ix - radius), min(nx, ix + radius + 1)
    y0, y1 = max(0, iy - radius), min(ny, iy + radius + 1)
    if x0 >= x1 or y0 >= y1:
        return
    patch = g[y0 - iy + radius : y1 - iy + radius, x0 - ix + radius : x1 - ix + radius]
    np.maximum(heatmap[y0:y1, x0:x1], patch, out=heatmap[y0:y1, x0:x1])


def object_cells(boxes: NDArray[np.float64], config: DetectorConfig) -> tuple[NDArray, NDArray[np.bool_]]:
    """Continuous output-grid coordinates (N, 2) of the box centres, and which centres lie on the grid."""
    x0, y0 = config.point_range[0], config.point_range[1]
    s = config.out_stride
    vx, vy = config.pillar_size[0] * s, config.pillar_size[1] * s
    nx, ny = config.out_size
    cell = np.stack([(boxes[:, 0] - x0) / vx, (boxes[:, 1] - y0) / vy], 1)
    zlo, zhi = config.point_range[2], config.point_range[5]
    on = (cell[:, 0] >= 0) & (cell[:, 0] < nx) & (cell[:, 1] >= 0) & (cell[:, 1] < ny)
    on &= (boxes[:, 2] >= zlo) & (boxes[:, 2] < zhi)
    return cell, on


def frame_targets(
    boxes: NDArray[np.float64],
    labels: NDArray[np.int64],
    config: DetectorConfig,
    attrs: Mapping[str, NDArray[np.float64]] | None = None,
) -> dict[str, NDArray]:
    """Targets of one frame.

    Parameters
    ----------
    boxes : ndarray
        (N, 7) ground-truth boxes (ego frame).
    labels : ndarray
        (N,) class indices into ``config.classes``.
    config : DetectorConfig
    attrs : mapping, optional
        Per-object extras needed by the heads, e.g. ``{"visibility": (N,)}`` for ``vis``.

    Returns
    -------
    dict
        ``hm`` (n_classes, ny, nx) float32, ``ind`` (M,) flat cell index, and per regression head (M, C)
        float32, for the M objects whose centre lies on the grid.
    """
    attrs = dict(attrs or {})
    nx, ny = config.out_size
    hm = np.zeros((len(config.classes), ny, nx), np.float32)
    cell, on = object_cells(boxes, config)
    b, lab, cell = boxes[on], np.asarray(labels)[on], cell[on]
    attrs = {k: np.asarray(v)[on] for k, v in attrs.items()}
    s = config.out_stride
    h_cells = b[:, 3] / (config.pillar_size[0] * s)
    w_cells = b[:, 4] / (config.pillar_size[1] * s)
    radius = np.maximum(config.min_radius, gaussian_radius(h_cells, w_cells, config.gaussian_overlap).astype(int))
    ij = np.floor(cell).astype(np.int64)
    for k in range(len(b)):
        draw_gaussian(hm[lab[k]], int(ij[k, 0]), int(ij[k, 1]), int(radius[k]))
    out: dict[str, NDArray] = {"hm": hm, "ind": ij[:, 1] * nx + ij[:, 0]}
    for name, ch in config.all_heads.items():
        if name not in REGRESSION_TARGETS:
            raise ValueError(f"head {name!r}: no target encoder in REGRESSION_TARGETS")
        if name == "vis" and "visibility" not in attrs:
            raise ValueError("vis head: frame_targets needs attrs['visibility'] (N,)")
        out[name] = np.asarray(REGRESSION_TARGETS[name](b, attrs, cell), np.float32).reshape(len(b), ch)
    return out


def collate_targets(targets: Sequence[Mapping[str, NDArray]], config: DetectorConfig) -> dict[str, Tensor]:
    """Stack per-frame targets, padding objects to the batch maximum; adds ``mask`` (B, M) float32."""
    m = max(1, max(len(t["ind"]) for t in targets))
    out: dict[str, Tensor] = {"hm": torch.from_numpy(np.stack([t["hm"] for t in targets]))}
    ind = np.zeros((len(targets), m), np.int64)
    mask = np.zeros((len(targets), m), np.float32)
    regs = {n: np.zeros((len(targets), m, c), np.float32) for n, c in config.all_heads.items()}
    for i, t in enumerate(targets):
        k = len(t["ind"])
        ind[i, :k] = t["ind"]
        mask[i, :k] = 1
        for n in regs:
            regs[n][i, :k] = t[n]
    out["ind"], out["mask"] = torch.from_numpy(ind), torch.from_numpy(mask)
    out.update({n: torch.from_numpy(v) for n, v in regs.items()})
    return out


def focal_loss(logits: Tensor, target: Tensor) -> Tensor:
    """CenterNet's penalty-reduced focal loss (alpha 2, beta 4), normalised by the number of peaks."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target.eq(1).float()
    neg_w = (1 - target).pow(4) * (1 - pos)
    pos_loss = (torch.log(p) * (1 - p).pow(2) * pos).sum()
    neg_loss = (torch.log(1 - p) * p.pow(2) * neg_w).sum()
    return -(pos_loss + neg_loss) / pos.sum().clamp(min=1)


def gather(feat: Tensor, ind: Tensor) -> Tensor:
    """Values of ``feat`` (B, C, H, W) at flat cells ``ind`` (B, M) -> (B, M, C)."""
    b, c = feat.shape[:2]
    flat = feat.reshape(b, c, -1)
    return flat.gather(2, ind[:, None, :].expand(-1, c, -1)).transpose(1, 2)


def detection_loss(
    preds: Mapping[str, Tensor], targets: Mapping[str, Tensor], config: DetectorConfig
) -> tuple[Tensor, dict[str, float]]:
    """Total loss and its parts: focal loss on ``hm`` + per head L1 (summed over channels) at object centres;
    the ``vis`` terms weight each object by ``1 + config.vis_occlusion_weight * (1 - visibility)``."""
    parts = {"hm": focal_loss(preds["hm"], targets["hm"])}
    mask = targets["mask"][..., None]
    n = mask.sum().clamp(min=1)
    for name in config.all_heads:
        p = gather(preds[name], targets["ind"])
        w, n_w = mask, n
        if name == "vis" and config.vis_occlusion_weight:
            w = mask * (1.0 + config.vis_occlusion_weight * (1.0 - targets[name]))
            n_w = w.sum().clamp(min=1e-6)
        if name in SIGMOID_HEADS:
            bce_w = config.loss_weights.get(f"{name}_bce", 0.0)
            if bce_w:
                # soft-label BCE on the logit: its gradient (p - target) does not vanish where the sigmoid
                # saturates, which pure L1 through a sigmoid does (it stuck at "all visible" on highway data)
                bce = F.binary_cross_entropy_with_logits(p, targets[name], reduction="none")
                parts[f"{name}_bce"] = (bce * w).sum() / n_w
            p = torch.sigmoid(p)
        parts[name] = ((p - targets[name]).abs() * w).sum() / n_w
    total = sum(config.loss_weights.get(k, 1.0) * v for k, v in parts.items())
    return total, {k: float(v.detach()) for k, v in parts.items()}

