"""The SECOND-style voxel backbone in plain torch (issue 31, item 2): the closest workable one on this CPU stack.

SECOND (Yan et al. 2018) voxelises the points, runs sparse 3D convolutions (spconv's ``SubMConv3d`` /
``SparseConv3d``) that stride the height away, and collapses what is left of the height into the channels of a
BEV map (OpenPCDet's ``HeightCompression``), on which a 2D backbone and the detection heads run. spconv 2.3.8 +
cumm 0.7.11 install next to torch 2.13.0+cpu and their forward pass runs on CPU, but every backward pass fails
(``spconv/pytorch/cppcore.py`` ``get_current_stream()`` calls ``torch.cuda.current_stream()`` unconditionally:
"Torch not compiled with CUDA enabled"), so SECOND cannot be *trained* with spconv here (docs/detector.md).

This module builds the same structure from dense torch ops on the coarse grid the pillar model already uses:

* :class:`VoxelEncoder` -- ``MeanVFE`` (OpenPCDet's SECOND encoder): per voxel of ``pillar_size`` x
  ``voxel_height`` the mean point offset from the voxel centre (in voxel units) and ``log1p`` of the point count;
  then ``Conv3d`` -> BN -> ReLU stages (``voxel_channels``): the first at stride 1 (SECOND's submanifold stem),
  each further one striding the height by 2 (SECOND's downsampling ``SparseConv3d``; x and y keep the pillar
  resolution so the BEV backbone and heads are the pillar model's, unchanged); the height that is left is
  folded into the channels (``HeightCompression``) and a 1x1 convolution maps it to ``vfe_channels``.
* :class:`VoxelNet` -- ``VoxelEncoder`` -> the pillar model's :class:`~simvis.detect.network.BEVBackbone` ->
  :class:`~simvis.detect.network.CenterHead` (the same heads, the visibility head included), from one
  :class:`~simvis.detect.DetectorConfig` with ``encoder="voxel"``; ``Detector``, training, decoding and the
  evaluation take it as they take ``PillarNet`` (:func:`simvis.detect.network.build_network`).

Dense instead of sparse: the 240 x 72 x 10 grid holds 173 k voxels, of which a frame fills a few per cent; the
dense convolutions compute the empty ones too (the cost measured by ``scripts/bench_voxel.py``), but need no
extension and train on CPU.

Examples
--------
>>> import torch
>>> from simvis.detect import DetectorConfig
>>> cfg = DetectorConfig(encoder="voxel", point_range=(0.0, -6.4, -1.0, 25.6, 6.4, 4.0))
>>> net = VoxelNet(cfg).eval()
>>> pts = torch.tensor([[10.0, 0.0, 0.5], [10.2, 0.3, 1.2], [10.1, -0.2, 0.9]])
>>> maps = net([pts])
>>> sorted(maps), tuple(maps["hm"].shape)
(['center', 'center_z', 'dim', 'hm', 'rot', 'vis'], (1, 3, 16, 32))
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .config import DetectorConfig
from .network import BEVDetectorNet

#: Features per voxel: the mean offset of its points from the voxel centre (3, in voxel units), log1p(count).
N_VOXEL_FEATURES = 4


def voxel_grid(config: DetectorConfig) -> tuple[int, int, int]:
    """The voxel grid (nx, ny, nz): the pillar grid times ``voxel_height`` layers over the z range.

    >>> voxel_grid(DetectorConfig(encoder="voxel"))
    (240, 72, 10)
    """
    nx, ny = config.grid_size
    z0, z1 = config.point_range[2], config.point_range[5]
    return nx, ny, int(round((z1 - z0) / config.voxel_height))


def mean_voxel_features(points: Sequence[Tensor], config: DetectorConfig) -> Tensor:
    """MeanVFE on the dense grid: (B, N_VOXEL_FEATURES, nz, ny, nx); empty voxels are 0.

    >>> cfg = DetectorConfig(encoder="voxel")
    >>> v = mean_voxel_features([torch.tensor([[0.1, 0.1, 0.1], [0.3, 0.3, 0.3]])], cfg)
    >>> tuple(v.shape), [round(float(x), 3) + 0.0 for x in v[0, :, 2, 36, 80]]   # the voxel [0, 0.4) x [0, 0.4) x [0, 0.5)
    ((1, 4, 10, 72, 240), [0.0, 0.0, -0.1, 1.099])
    """
    x0, y0, z0, x1, y1, z1 = config.point_range
    vx, vy = config.pillar_size
    vz = config.voxel_height
    nx, ny, nz = voxel_grid(config)
    batch = len(points)
    n_cells = nz * ny * nx
    size = torch.tensor([vx, vy, vz])
    lo = torch.tensor([x0, y0, z0])
    sums = torch.zeros(batch * n_cells, 3)
    counts = torch.zeros(batch * n_cells)
    for b, p in enumerate(points):
        p = p[:, :3].float()
        inside = (p[:, 0] >= x0) & (p[:, 0] < x1) & (p[:, 1] >= y0) & (p[:, 1] < y1) & (p[:, 2] >= z0) & (p[:, 2] < z1)
        p = p[inside]
        if not len(p):
            continue
        idx = ((p - lo) / size).floor().long()
        idx[:, 0].clamp_(0, nx - 1)
        idx[:, 1].clamp_(0, ny - 1)
        idx[:, 2].clamp_(0, nz - 1)
        key = ((b * nz + idx[:, 2]) * ny + idx[:, 1]) * nx + idx[:, 0]
        offset = (p - lo) / size - idx.float() - 0.5  # from the voxel centre, in voxel units
        sums.index_add_(0, key, offset)
        counts.index_add_(0, key, torch.ones(len(p)))
    mean = sums / counts.clamp_min(1.0)[:, None]
    feats = torch.cat([mean, torch.log1p(counts)[:, None]], 1)  # (B * cells, 4)
    return feats.view(batch, nz, ny, nx, N_VOXEL_FEATURES).permute(0, 4, 1, 2, 3).contiguous()


class VoxelEncoder(nn.Module):
    """Points -> BEV map (B, vfe_channels, ny, nx): MeanVFE, 3D conv stages striding the height, height folded
    into the channels, 1x1 conv."""

    def __init__(self, config: DetectorConfig) -> None:
        super().__init__()
        self.config = config
        layers: list[nn.Module] = []
        cin = N_VOXEL_FEATURES
        nz = voxel_grid(config)[2]
        for i, c in enumerate(config.voxel_channels):
            stride = (1, 1, 1) if i == 0 else (2, 1, 1)
            layers += [nn.Conv3d(cin, c, 3, stride=stride, padding=1, bias=False),
                       nn.BatchNorm3d(c, eps=1e-3, momentum=0.01), nn.ReLU(inplace=True)]
            if i:
                nz = (nz - 1) // 2 + 1
            cin = c
        self.middle = nn.Sequential(*layers)
        self.out_depth = nz
        self.compress = nn.Sequential(nn.Conv2d(cin * nz, config.vfe_channels, 1, bias=False),
                                      nn.BatchNorm2d(config.vfe_channels, eps=1e-3, momentum=0.1),
                                      nn.ReLU(inplace=True))

    def forward(self, points: Sequence[Tensor]) -> Tensor:
        v = mean_voxel_features(points, self.config)
        x = self.middle(v) if self.training else self.folded_middle(v)  # (B, C, nz', ny, nx)
        b, c, d, h, w = x.shape
        return self.compress(x.reshape(b, c * d, h, w))  # HeightCompression

    def folded_middle(self, x: Tensor) -> Tensor:
        """:attr:`middle` in eval mode, each ``Conv3d`` computed as one ``Conv2d`` over the layers it reads.

        A 3x3x3 kernel at height stride s reads 3 neighbouring layers for each output layer; stacking those
        3 layers' channels makes it a 3x3 ``Conv2d`` with ``3 * cin`` input channels, the output layers in the
        batch dimension. torch's CPU ``Conv3d`` is 4-5x slower than that ``Conv2d`` here (``scripts/
        bench_detector_head.py``). BatchNorm with its running statistics and ReLU act per element either way.
        The same values up to float32 round-off (sums in another order; ``tests/test_detect_voxel.py``);
        training keeps the plain ``Conv3d`` (batch statistics, autograd).
        """
        b = x.shape[0]
        for conv, bn, _ in zip(*[iter(self.middle)] * 3):
            cin, cout, s = conv.in_channels, conv.out_channels, conv.stride[0]
            win = F.pad(x, (0, 0, 0, 0, 1, 1)).unfold(2, 3, s)  # (B, cin, D', ny, nx, 3): the layers read
            d = win.shape[2]
            y = F.conv2d(win.permute(0, 2, 1, 5, 3, 4).reshape(b * d, cin * 3, *x.shape[3:]),
                         conv.weight.reshape(cout, cin * 3, 3, 3), padding=1)  # channels (cin, kz), as the weight
            y = F.relu(F.batch_norm(y, bn.running_mean, bn.running_var, bn.weight, bn.bias, False, 0.0, bn.eps))
            x = y.view(b, d, cout, *y.shape[2:]).transpose(1, 2)  # (B, cout, D', ny, nx)
        return x


class VoxelNet(BEVDetectorNet):
    """Points -> per-head maps: VoxelEncoder -> BEVBackbone -> CenterHead, from one ``DetectorConfig``
    (``encoder="voxel"``); the interface of :class:`~simvis.detect.network.PillarNet`."""

    def __init__(self, config: DetectorConfig) -> None:
        if config.encoder != "voxel":
            raise ValueError(f"VoxelNet: config.encoder is {config.encoder!r}, not 'voxel'")
        super().__init__(config, VoxelEncoder(config))
