"""Pillar encoder (PointPillars' PillarVFE) and the scatter to a BEV canvas, in plain torch.

Per point the features are ``[x, y, z, offsets to the pillar's point mean (3), offsets to the pillar centre (3)]``
(9 numbers; the simulated lidar has no intensity). They go through Linear -> BatchNorm -> ReLU, and each pillar
keeps the channel-wise maximum over its points. Pillars are found by counting the points' pillar keys
(:func:`unique_keys`, what ``torch.unique(return_inverse=True)`` gives, without its sort), means with
``index_add_`` and maxima with ``scatter_reduce(reduce="amax")``: no CUDA ops, no fixed points-per-pillar tensor.
At inference the layer is computed from the points' offsets to their pillar's centre without forming the
features, the maximum is taken before the (then fixed, affine) normalisation and the canvas is handed over
channels-last (:meth:`PillarEncoder.pillar_features_eval`); ``simvis.detect.reference`` is the plain pass it
reproduces (the same pillars and point subset to the bit, the canvas to float32 round-off).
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

    def forward(self, points: Sequence[Tensor]) -> Tensor:
        cfg = self.config
        nx, ny = cfg.grid_size
        c = cfg.vfe_channels
        batch = len(points)
        pts, keys = pillar_keys(points, cfg)
        canvas = pts.new_zeros(batch * ny * nx, c)
        if len(pts):
            uniq, inverse, counts = unique_keys(keys, batch * ny * nx)
            if cfg.max_points_per_pillar and int(counts.max()) > cfg.max_points_per_pillar:
                keep = torch.nonzero(cap_points(inverse, counts, cfg.max_points_per_pillar, shuffle=self.training))
                keep = keep.squeeze(1)
                pts, inverse = pts.index_select(0, keep), inverse.index_select(0, keep)
                counts = counts.clamp(max=cfg.max_points_per_pillar)
            index = inverse[:, None].expand(-1, c)
            if self.training:  # batch statistics: the normalisation needs every point
                feats = pillar_point_features(pts, inverse, counts, uniq, cfg)
                weight = nn.functional.pad(self.linear.weight, (0, feats.shape[1] - self.linear.weight.shape[1]))
                h = torch.relu(self.norm(nn.functional.linear(feats, weight)))
                pillars = h.new_zeros(len(uniq), c).scatter_reduce(0, index, h, reduce="amax", include_self=False)
            else:
                pillars = self.pillar_features_eval(pts, inverse, counts, uniq, index)
            canvas.index_copy_(0, uniq, pillars)
        canvas = canvas.view(batch, ny, nx, c).permute(0, 3, 1, 2)
        # at inference the canvas goes to the backbone as it is, channels-last (no copy): torch's CPU convolutions
        # are ~20 % faster on it here, and the values differ only by float32 round-off; training keeps the
        # contiguous channels-first layout its models were trained with
        return canvas.contiguous() if self.training else canvas

    def pillar_features_eval(self, pts: Tensor, inverse: Tensor, counts: Tensor, uniq: Tensor,
                             index: Tensor) -> Tensor:
        """The pillars' features (U, C) at inference, with the running statistics: the layer's value on the 9
        point features without forming them.

        With ``q = p - centre`` (the point's offset from its pillar's centre) the features are ``[q + centre,
        q - (mean - centre), q]``, so ``W @ f = A @ q + (W1 @ centre - W2 @ (mean - centre))`` with ``A = W1 + W2
        + W3``: one 3-column product per point plus a term per pillar, which is constant over the pillar's
        points and so leaves the max. BN with its running statistics is a fixed per-channel affine map and ReLU
        is monotone, so the max is taken before them -- of the negated values for channels of negative scale,
        whose max is the min -- and the ~6k pillars are normalised instead of the ~50k points. Working with
        offsets of a few decimetres rather than coordinates of tens of metres, this is as close to the float64
        value as the plain pass (``tests/test_detect_speed.py``).
        """
        centre = pillar_centres(uniq, self.config, pts.dtype)
        q = pts - centre.index_select(0, inverse)
        mean_q = torch.zeros_like(centre).index_add_(0, inverse, q) / counts.to(pts.dtype)[:, None]
        sign = torch.where(self.norm.weight < 0, -1.0, 1.0)
        w = self.linear.weight * sign[:, None]  # (C, 9): [W1 | W2 | W3], the columns of p, p - mean, p - centre
        h = q @ (w[:, 0:3] + w[:, 3:6] + w[:, 6:9]).T
        top = h.new_zeros(len(uniq), h.shape[1]).scatter_reduce(0, index, h, reduce="amax", include_self=False)
        top += centre @ w[:, 0:3].T - mean_q @ w[:, 3:6].T
        return torch.relu(self.norm(top * sign))


def pillar_keys(points: Sequence[Tensor], config: DetectorConfig) -> tuple[Tensor, Tensor]:
    """:func:`pillar_indices` without the cells: the points inside ``point_range`` (P, 3) and their flat pillar
    keys (P,) int64 (the same values; a frame with every point inside is not copied)."""
    x0, y0, z0, x1, y1, z1 = config.point_range
    vx, vy = config.pillar_size
    nx, ny = config.grid_size
    pts_all, keys_all = [], []
    for b, p in enumerate(points):
        p = p[:, :3]
        inside = (p[:, 0] >= x0) & (p[:, 0] < x1) & (p[:, 1] >= y0) & (p[:, 1] < y1)
        inside &= (p[:, 2] >= z0) & (p[:, 2] < z1)
        if not bool(inside.all()):
            p = p[inside]
        ix = ((p[:, 0] - x0) / vx).floor().long().clamp_(0, nx - 1)
        iy = ((p[:, 1] - y0) / vy).floor().long().clamp_(0, ny - 1)
        pts_all.append(p)
        keys_all.append(iy.mul_(nx).add_(ix).add_(b * (nx * ny)))
    if len(pts_all) == 1:
        return pts_all[0], keys_all[0]
    return torch.cat(pts_all), torch.cat(keys_all)


def unique_keys(keys: Tensor, n_keys: int) -> tuple[Tensor, Tensor, Tensor]:
    """``torch.unique(keys, return_inverse=True, return_counts=True)`` for integer keys in ``[0, n_keys)``, by
    counting instead of sorting (the pillar keys of a frame are bounded by the grid; a sort of ~10^5 keys was
    a sixth of the forward pass).

    >>> uniq, inverse, counts = unique_keys(torch.tensor([5, 2, 5, 7]), 8)
    >>> uniq.tolist(), inverse.tolist(), counts.tolist()
    ([2, 5, 7], [1, 0, 1, 2], [1, 2, 1])
    """
    all_counts = torch.bincount(keys, minlength=n_keys)
    if len(all_counts) > n_keys:
        raise ValueError(f"unique_keys: a key is {int(keys.max())}, outside [0, {n_keys})")
    uniq = torch.nonzero(all_counts).squeeze(1)
    # index_select / index_copy_ rather than ``t[idx]``: several times faster on CPU for 1-D integer indices
    lookup = torch.empty(n_keys, dtype=torch.long, device=keys.device)
    lookup.index_copy_(0, uniq, torch.arange(len(uniq), device=keys.device))
    return uniq, lookup.index_select(0, keys), all_counts.index_select(0, uniq)


def pillar_centres(uniq: Tensor, config: DetectorConfig, dtype: torch.dtype) -> Tensor:
    """The centres (U, 3) of the pillars with flat keys ``uniq`` (``b * ny * nx + iy * nx + ix``): x and y of the
    cell's middle, z the middle of ``point_range``'s height."""
    x0, y0, z0, _, _, z1 = config.point_range
    vx, vy = config.pillar_size
    nx, ny = config.grid_size
    cell = uniq % (nx * ny)
    return torch.stack(
        [
            ((cell % nx).to(dtype) + 0.5) * vx + x0,
            ((cell // nx).to(dtype) + 0.5) * vy + y0,
            torch.full((len(uniq),), 0.5 * (z0 + z1), dtype=dtype, device=uniq.device),
        ],
        1,
    )


def pillar_point_features(pts: Tensor, inverse: Tensor, counts: Tensor, uniq: Tensor,
                          config: DetectorConfig) -> Tensor:
    """:func:`point_features` zero-padded to 16 columns (P, 16), the pillar centres taken from the pillars' keys
    ``uniq`` (one per pillar, not per point). The padding is for MKL's GEMM: with an inner size of 9 it took
    2-3x longer here (forward and backward); written in place, without the concatenation and the pad copies."""
    sums = torch.zeros(len(counts), 3, dtype=pts.dtype, device=pts.device).index_add_(0, inverse, pts)
    mean = sums / counts.to(pts.dtype)[:, None]
    centre = pillar_centres(uniq, config, pts.dtype)
    feats = pts.new_zeros(len(pts), 16)
    feats[:, :3] = pts
    torch.sub(pts, mean.index_select(0, inverse), out=feats[:, 3:6])
    torch.sub(pts, centre.index_select(0, inverse), out=feats[:, 6:9])
    return feats


#: Seed of the fixed random subset of a crowded pillar's points at inference.
CAP_SEED = 0


_priority_stream = torch.empty(0)


def inference_priority(n: int) -> Tensor:
    """``torch.rand(n, generator=torch.Generator().manual_seed(CAP_SEED))``, the priorities of :func:`cap_points`
    at inference, without drawing them for every frame: torch's CPU generator fills the vector element by
    element, so the first ``n`` of a longer draw are the draw of ``n`` (``tests/test_detect_speed.py`` checks
    it for this torch). The longest draw so far is kept (4 bytes a point) and grown by doubling.

    >>> torch.equal(inference_priority(5), torch.rand(5, generator=torch.Generator().manual_seed(CAP_SEED)))
    True
    """
    global _priority_stream
    if n > len(_priority_stream):
        _priority_stream = torch.rand(max(n, 2 * len(_priority_stream), 1 << 17),
                                      generator=torch.Generator().manual_seed(CAP_SEED))
    return _priority_stream[:n]


def cap_points(inverse: Tensor, counts: Tensor, cap: int, shuffle: bool = False) -> Tensor:
    """Mask (P,) keeping at most ``cap`` points per pillar: those ranking first in a random order of the points.

    The order is drawn from the global torch RNG when ``shuffle`` (training), else from a generator seeded with
    ``CAP_SEED`` (inference: the same points give the same subset; :func:`inference_priority`).
    """
    n = len(inverse)
    prio = torch.rand(n) if shuffle else inference_priority(n)
    # rank of each point within its pillar by (pillar, priority); only the points of pillars over the cap need
    # one, and sorting just those gives them the same ranks as sorting all points (pillars do not interleave)
    over = counts > cap
    keep = torch.ones(n, dtype=torch.bool)
    sub = torch.nonzero(over.index_select(0, inverse)).squeeze(1)
    if len(sub) == 0:
        return keep
    inv = inverse.index_select(0, sub)
    # the order of (pillar, priority) as one int64 key: a priority in [0, 1) is a non-negative float32, whose
    # bit pattern orders as its value; torch sorts int64 by radix sort, 2x faster here than the float64 key
    # ``inverse + 0.5 * prio`` of the same order
    order = torch.argsort((inv << 31) | prio.index_select(0, sub).view(torch.int32).to(torch.int64), stable=True)
    size = torch.where(over, counts, 0)
    starts = torch.cumsum(size, 0) - size
    rank = torch.empty_like(inv)
    rank.index_copy_(0, order, torch.arange(len(sub)) - starts.index_select(0, inv.index_select(0, order)))
    return keep.index_copy_(0, sub, rank < cap)
