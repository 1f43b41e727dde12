"""BEV backbone and CenterPoint-style heads, and the whole network built from one config."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from .config import DetectorConfig
from .decode import frame_detections, select_peaks
from .pillars import PillarEncoder


def _conv_bn_relu(cin: int, cout: int, stride: int = 1) -> list[nn.Module]:
    return [
        nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(cout, eps=1e-3, momentum=0.1),
        nn.ReLU(inplace=True),
    ]


class BEVBackbone(nn.Module):
    """Strided 3x3 conv blocks; each block's output is resampled to ``out_stride`` and all are concatenated.

    Input (B, vfe_channels, ny, nx); output (B, sum(upsample_channels), ny / out_stride, nx / out_stride).
    """

    def __init__(self, config: DetectorConfig) -> None:
        super().__init__()
        cin = config.vfe_channels
        self.blocks = nn.ModuleList()
        self.ups = nn.ModuleList()
        total = 1
        for n, s, c, cu in zip(
            config.backbone_layers, config.backbone_strides, config.backbone_channels, config.upsample_channels
        ):
            layers = _conv_bn_relu(cin, c, s)
            for _ in range(n - 1):
                layers += _conv_bn_relu(c, c)
            self.blocks.append(nn.Sequential(*layers))
            total *= s
            k = total // config.out_stride
            up: nn.Module = (
                nn.ConvTranspose2d(c, cu, k, stride=k, bias=False) if k > 1 else nn.Conv2d(c, cu, 1, bias=False)
            )
            self.ups.append(nn.Sequential(up, nn.BatchNorm2d(cu, eps=1e-3, momentum=0.1), nn.ReLU(inplace=True)))
            cin = c
        self.out_channels = sum(config.upsample_channels)

    def forward(self, x: Tensor) -> Tensor:
        outs = []
        for block, up in zip(self.blocks, self.ups):
            x = block(x)
            outs.append(up(x))
        return torch.cat(outs, 1)


class CenterHead(nn.Module):
    """A shared 3x3 conv, then the class heatmap and one small per-cell MLP (Linear -> ReLU -> Linear) per head.

    The heads come from ``config.all_heads`` (name -> channels): a new head is one more entry there plus a
    target encoder. The heatmap's last bias starts at ``heatmap_bias`` (-2.19: prior 0.1). The MLPs act on the
    channels of each cell (a 1x1 convolution, computed as a matrix product on channels-last features, which is
    several times faster on CPU than torch's 1x1 ``Conv2d`` here).
    Outputs are raw (logits for ``hm``; ``vis`` is a logit too, the sigmoid is applied in the loss and decode).
    """

    def __init__(self, config: DetectorConfig, in_channels: int) -> None:
        super().__init__()
        c, h = config.head_channels, config.head_hidden
        self.shared = nn.Sequential(*_conv_bn_relu(in_channels, c))
        self.heads = nn.ModuleDict()
        for name, ch in {"hm": len(config.classes), **config.all_heads}.items():
            mlp = nn.Sequential(nn.Linear(c, h), nn.ReLU(inplace=True), nn.Linear(h, ch))
            if name == "hm":
                nn.init.constant_(mlp[-1].bias, config.heatmap_bias)
            self.heads[name] = mlp

    def forward(self, x: Tensor, skip: Sequence[str] = ()) -> dict[str, Tensor]:
        x = self.shared(x).permute(0, 2, 3, 1)  # (B, H, W, C)
        return {name: head(x).permute(0, 3, 1, 2) for name, head in self.heads.items() if name not in skip}

    def detect(self, x: Tensor, config: DetectorConfig, skip: Sequence[str] = ()) -> list[dict]:
        """:func:`~simvis.detect.decode.decode` of :meth:`forward` without the maps nobody reads: the heatmap
        on every cell, the other heads only on the cells of its detections (at most ``top_k`` of the
        ``ny * nx / 4`` cells; the per-cell MLPs give the same values there)."""
        feats = self.shared(x).permute(0, 2, 3, 1).contiguous()  # (B, H, W, C), one copy for every head
        b, h, w, c = feats.shape
        hm = self.heads["hm"](feats).permute(0, 3, 1, 2).contiguous()  # max-pooling a channels-last map: slower
        out = []
        for i, (scores, labels, cells) in enumerate(select_peaks(hm, config)):
            rows = feats[i].view(h * w, c).index_select(0, cells)
            values = {name: head(rows) for name, head in self.heads.items() if name != "hm" and name not in skip}
            out.append(frame_detections(values, scores, labels, cells, config))
        return out


class BEVDetectorNet(nn.Module):
    """Points -> per-head maps: an encoder to a BEV map -> :class:`BEVBackbone` -> :class:`CenterHead`, all from
    one ``DetectorConfig``; the encoder is what tells the backbones apart (:class:`PillarNet`,
    :class:`~simvis.detect.voxel.VoxelNet`). The submodules are built encoder first, then backbone and head, so
    a seed draws the same initial weights and the checkpoints' keys are ``encoder.*``, ``backbone.*``, ``head.*``.
    """

    def __init__(self, config: DetectorConfig, encoder: nn.Module) -> None:
        super().__init__()
        self.config = config
        self.encoder = encoder
        self.backbone = BEVBackbone(config)
        self.head = CenterHead(config, self.backbone.out_channels)

    def forward(self, points: Sequence[Tensor], skip: Sequence[str] = ()) -> dict[str, Tensor]:
        """``points``: per frame (P_i, 3) float32. Returns name -> (B, C, ny/out_stride, nx/out_stride)."""
        return self.head(self.backbone(self.encoder(points)), skip)

    @torch.no_grad()
    def detect(self, points: Sequence[Tensor], skip: Sequence[str] = ()) -> list[dict]:
        """Per frame the decoded detections (``simvis.detect.decode.decode`` of :meth:`forward`), computing the
        regression heads only where there are detections (:meth:`CenterHead.detect`)."""
        return self.head.detect(self.backbone(self.encoder(points)), self.config, skip)


class PillarNet(BEVDetectorNet):
    """PointPillars: :class:`~simvis.detect.pillars.PillarEncoder` -> BEVBackbone -> CenterHead."""

    def __init__(self, config: DetectorConfig) -> None:
        super().__init__(config, PillarEncoder(config))


def build_network(config: DetectorConfig) -> nn.Module:
    """The network ``config.encoder`` names: :class:`PillarNet` (``"pillar"``) or the SECOND-style
    :class:`~simvis.detect.voxel.VoxelNet` (``"voxel"``); both take per-frame point tensors and return the same
    head maps and detections."""
    if config.encoder == "voxel":
        from .voxel import VoxelNet  # voxel builds on this module's backbone and heads

        return VoxelNet(config)
    return PillarNet(config)
