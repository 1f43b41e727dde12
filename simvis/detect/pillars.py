"""Pillar encoder (PointPillars' PillarVFE) and the scatter to a BEV canvas, in plain torch.

Per point the features are ``[x, y, z, offsets to the pillar's point mean (3), offsets to the pillar centre (3)]``
(9 numbers; the simulated lidar has no intensity). They go through Linear -> BatchNorm -> ReLU, and each pillar
keeps the channel-wise maximum over its points. Pillars are found with ``torch.unique(return_inverse=True)``,
means with ``index_add_`` and maxima with ``scatter_reduce(reduce="amax")``: no CUDA ops, no fixed
points-per-pillar cap.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from .config import DetectorConfig

N_POINT_FEATURES = 9


def pillar_indices(
    points: Sequence[Tensor], config: DetectorConfig
) -> tuple[Tensor, Tensor, Tensor]:
    """Concatenate a batch of point clouds and find each point's pillar.

    Parameters
    ----------
    points : sequence of Tensor
        Per frame a float tensor (P_i, 3) of ``x, y, z`` (metres, ego frame).
    config : DetectorConfig
        The grid definition.

    Returns
    -------
    tuple of Tensor
        ``(pts, keys, cells)``: the points inside ``point_range`` (P, 3); their flat pillar key
        ``b * ny * nx + iy * nx + ix`` (P,) int64; and ``(ix, iy)`` (P, 2) int64.
    """
    x0, y0, z0, x1, y1, z1 = config.point_range
    vx, vy = config.pillar_size
    nx, ny = config.grid_size
    pts_all, keys_all, cells_all = [], [], []
    for b, p in enumerate(points):
        p = p[:, :3]
        inside = (p[:, 0] >= x0) & (p[:, 0] < x1) & (p[:, 1] >= y0) & (p[:, 1] < y1)
        inside &= (p[:, 2] >= z0) & (p[:, 2] < z1)
        p = p[inside]
        ix = ((p[:, 0] - x0) / vx).floor().long().clamp_(0, nx - 1)
        iy = ((p[:, 1] - y0) / vy).floor().long().clamp_(0, ny - 1)
        pts_all.append(p)
        keys_all.append(b * (nx * ny) + iy * nx + ix)
        cells_all.append(torch.stack([ix, iy], 1))
    return torch.cat(pts_all), torch.cat(keys_all), torch.cat(cells_all)


def point_features(pts: Tensor, inverse: Tensor, counts: Tensor, cells: Tensor, config: DetectorConfig) -> Tensor:
    """The 9 per-point features (P, 9) given each point's pillar (``inverse`` into the unique pillars)."""
    x0, y0, z0, _, _, z1 = config.point_range
    vx, vy = config.pillar_size
    sums = torch.zeros(len(counts), 3, dtype=pts.dtype, device=pts.device).index_add_(0, inverse, pts)
    mean = sums / counts.to(pts.dtype)[:, None]
    centre = torch.stack(
        [
            (cells[:, 0].to(pts.dtype) + 0.5) * vx + x0,
            (cells[:, 1].to(pts.dtype) + 0.5) * vy + y0,
            torch.full_like(pts[:, 2], 0.5 * (z0 + z1)),
        ],
        1,
    )
    return torch.cat([pts, pts - mean[inverse], pts - centre], 1)


class PillarEncoder(nn.Module):
    """Points -> BEV pseudo-image (B, C, ny, nx): PillarVFE (one Linear-BN-ReLU layer, max over points) + scatter."""

    def __init__(self, config: DetectorConfig) -> None:
        super().__init__()
        self.config = config
        c = config.vfe_channels
        self.linear = nn.Linear(N_POINT_FEATURES, c, bias=False)
        self.norm = nn.BatchNorm1d(c, eps=1e-3, momentum=0.1)

    def _linear(self, feats: Tensor) -> Tensor:
        # the same product as self.linear(feats), with features and weights zero-padded to 16 columns: MKL's
        # GEMM with an inner size of 9 took 2-3x longer here (forward and backward)
        pad = (-feats.shape[1]) % 16
        return nn.functional.linear(nn.functional.pad(feats, (0, pad)), nn.functional.pad(self.linear.weight, (0, pad)))

    def forward(self, points: Sequence[Tensor]) -> Tensor:
        cfg = self.config
        nx, ny = cfg.grid_size
        c = cfg.vfe_channels
        batch = len(points)
        pts, keys, cells = pillar_indices(points, cfg)
        canvas = pts.new_zeros(batch * ny * nx, c)
        if len(pts):
            uniq, inverse, counts = torch.unique(keys, return_inverse=True, return_counts=True)
            if cfg.max_points_per_pillar and int(counts.max()) > cfg.max_points_per_pillar:
                keep = cap_points(inverse, counts, cfg.max_points_per_pillar, shuffle=self.training)
                pts, cells, inverse = pts[keep], cells[keep], inverse[keep]
                counts = counts.clamp(max=cfg.max_points_per_pillar)
            feats = point_features(pts, inverse, counts, cells, cfg)
            h = torch.relu(self.norm(self._linear(feats)))
            pillars = h.new_zeros(len(uniq), c).scatter_reduce(
                0, inverse[:, None].expand(-1, c), h, reduce="amax", include_self=False
            )
            canvas[uniq] = pillars
        return canvas.view(batch, ny, nx, c).permute(0, 3, 1, 2).contiguous()


#: Seed of the fixed random subset of a crowded pillar's points at inference.
CAP_SEED = 0


def cap_points(inverse: Tensor, counts: Tensor, cap: int, shuffle: bool = False) -> Tensor:
    """Mask (P,) keeping at most ``cap`` points per pillar: those ranking first in a random order of the points.

    The order is drawn from the global torch RNG when ``shuffle`` (training), else from a generator seeded with
    ``CAP_SEED`` (inference: the same points give the same subset).
    """
    n = len(inverse)
    if shuffle:
        prio = torch.rand(n)
    else:
        prio = torch.rand(n, generator=torch.Generator().manual_seed(CAP_SEED))
    # sort by (pillar, priority): rank of each point within its pillar
    order = torch.argsort(inverse.to(torch.float64) + prio.to(torch.float64) * 0.5)
    starts = torch.cumsum(counts, 0) - counts
    rank = torch.empty_like(inverse)
    rank[order] = torch.arange(n) - starts[inverse[order]]
    return rank < cap
