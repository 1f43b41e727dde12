"""The plain forward pass that :meth:`simvis.detect.Detector.predict` must reproduce: the test oracle of its
optimisations and the baseline of ``scripts/bench_detector.py``.

:func:`reference_encode` is PointPillars' scatter written out directly -- pillars by ``torch.unique`` (a sort),
the 9 point features by concatenation, Linear -> BatchNorm -> ReLU on every point, the channel-wise max per
pillar, a contiguous channels-first canvas -- and :func:`reference_detect` runs the backbone on it (each
convolution, then its BatchNorm), every head on every cell, then :func:`simvis.detect.decode.decode`. The model's
own path (``PillarNet.detect``) finds pillars by counting, computes the pillar layer from offsets without forming
the features and normalises pillars instead of points, hands the backbone a channels-last canvas, folds each
BatchNorm into its convolution and runs the regression heads only at the detections: the same pillars and point
subset to the bit, the canvas and boxes equal to float32 round-off (``tests/test_detect_speed.py``).

Examples
--------
>>> import numpy as np, torch
>>> from simvis.detect import Detector, DetectorConfig
>>> det = Detector(DetectorConfig())
>>> pts = torch.from_numpy(np.random.default_rng(0).uniform([0, -10, -1], [60, 10, 3], (5000, 3)).astype(np.float32))
>>> with torch.inference_mode():
...     diff = (reference_encode(det.model.encoder, [pts]) - det.model.encoder([pts])).abs().max()
>>> bool(diff < 1e-5)
True
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from numpy.typing import ArrayLike, NDArray
from torch import Tensor

from .decode import decode
from .detector import Detector, validate_points
from .network import BEVBackbone, PillarNet
from .pillars import PillarEncoder, cap_points, pillar_indices, point_features


@torch.no_grad()
def reference_encode(encoder: PillarEncoder, points: Sequence[Tensor]) -> Tensor:
    """The pseudo-image (B, C, ny, nx), contiguous, of ``encoder`` (eval mode: its BN's running statistics) on
    per-frame point clouds (P_i, 3), computed the plain way (see the module docstring)."""
    cfg = encoder.config
    nx, ny = cfg.grid_size
    c = cfg.vfe_channels
    pts, keys, cells = pillar_indices(points, cfg)
    canvas = pts.new_zeros(len(points) * ny * nx, c)
    if len(pts):
        uniq, inverse, counts = torch.unique(keys, return_inverse=True, return_counts=True)
        if cfg.max_points_per_pillar and int(counts.max()) > cfg.max_points_per_pillar:
            keep = cap_points(inverse, counts, cfg.max_points_per_pillar)
            pts, cells, inverse = pts[keep], cells[keep], inverse[keep]
            counts = counts.clamp(max=cfg.max_points_per_pillar)
        feats = point_features(pts, inverse, counts, cells, cfg)
        pad = (-feats.shape[1]) % 16  # the model's GEMM width (simvis.detect.pillars.pillar_point_features)
        w = encoder.linear.weight
        h = torch.nn.functional.linear(torch.nn.functional.pad(feats, (0, pad)), torch.nn.functional.pad(w, (0, pad)))
        h = torch.relu(torch.nn.functional.batch_norm(h, encoder.norm.running_mean, encoder.norm.running_var,
                                                      encoder.norm.weight, encoder.norm.bias, False, 0.0,
                                                      encoder.norm.eps))
        pillars = h.new_zeros(len(uniq), c).scatter_reduce(0, inverse[:, None].expand(-1, c), h, reduce="amax",
                                                           include_self=False)
        canvas[uniq] = pillars
    return canvas.view(len(points), ny, nx, c).permute(0, 3, 1, 2).contiguous()


@torch.no_grad()
def reference_detect(model: PillarNet, points: Sequence[Tensor], skip: Sequence[str] = ()) -> list[dict[str, NDArray]]:
    """Per frame the decoded detections of ``model`` (eval mode) the plain way: :func:`reference_encode`, the
    backbone on the channels-first canvas, every head on every cell, :func:`~simvis.detect.decode.decode`."""
    maps = model.head(reference_backbone(model.backbone, reference_encode(model.encoder, points)), skip)
    return decode(maps, model.config)


@torch.no_grad()
def reference_backbone(backbone: BEVBackbone, x: Tensor) -> Tensor:
    """The BEV backbone's output the plain way: every convolution, then its BatchNorm (running statistics)."""
    outs = []
    for block, up in zip(backbone.blocks, backbone.ups):
        x = block(x)
        outs.append(up(x))
    return torch.cat(outs, 1)


def reference_predict(det: Detector, points: ArrayLike, visibility: str = "head") -> dict[str, NDArray]:
    """:meth:`Detector.predict` the plain way (:func:`reference_detect`), for ``visibility`` ``"head"`` or
    ``"none"``: the baseline of ``scripts/bench_detector.py``."""
    if visibility not in ("head", "none"):
        raise ValueError(f"visibility: {visibility!r} is not 'head' or 'none' (the reference has no algorithm mode)")
    if visibility == "head" and not det.has_vis_head:
        raise ValueError("visibility='head': this model was trained without the visibility head")
    cloud = torch.from_numpy(validate_points(points))
    skip = ("vis",) if visibility == "none" and det.has_vis_head else ()
    det.model.eval()
    with torch.inference_mode():
        return reference_detect(det.model, [cloud], skip)[0]
