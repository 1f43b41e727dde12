"""BEV backbone and CenterPoint-style heads, and the whole network built from one config."""

from __future__ import annotations

import copy
from collections.abc import Sequence

import torch
from torch import Tensor, nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from .config import DetectorConfig
from .decode import frame_detections, select_peaks
from .pillars import PillarEncoder


def _conv_bn_relu(cin: int, cout: int, stride: int = 1) -> list[nn.Module]:
    return [
        nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(cout, eps=1e-3, momentum=0.1),
        nn.ReLU(inplace=True),
    ]


def fold_batchnorm(layers: nn.Sequential) -> nn.Sequential:
    """A copy of ``layers`` for eval mode with each (transposed) convolution and the BatchNorm after it as one
    convolution (``torch.nn.utils.fusion.fuse_conv_bn_eval``); the other layers are shared, not copied.

    With its running statistics a BatchNorm is a fixed per-channel affine map, ``s * y + t``, so a convolution
    followed by it is the convolution with its weights scaled by ``s`` per output channel and bias ``t`` (plus
    ``s`` times its own bias): one pass over the map instead of two. Equal to ``layers`` in eval mode to float32
    round-off (``tests/test_detect_speed.py``). The folded weights are stored channels-last.
    """
    mods, out, i = list(layers), [], 0
    with torch.inference_mode(False), torch.no_grad():  # ordinary tensors, usable outside inference mode too
        while i < len(mods):
            m, bn = mods[i], mods[i + 1] if i + 1 < len(mods) else None
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)) and isinstance(bn, nn.BatchNorm2d):
                fused = fuse_conv_bn_eval(copy.deepcopy(m).eval(), bn, transpose=isinstance(m, nn.ConvTranspose2d))
                # channels-last like the inference canvas: torch would otherwise convert the weight on every call
                fused.weight.data = fused.weight.data.contiguous(memory_format=torch.channels_last)
                out.append(fused.requires_grad_(False))
                i += 2
            else:
                out.append(m)
                i += 1
    return nn.Sequential(*out)


def _clear_folded_after_load(module: FoldedInference, incompatible_keys) -> None:
    module.clear_folded()


class FoldedInference(nn.Module):
    """Base of the modules whose eval-mode pass uses :func:`fold_batchnorm` copies of some of their layers.

    The copies are made on the first eval-mode pass and kept (building them per call costs as much as folding
    saves: measured ~0.9 ms a frame either way) until the weights may change: a switch to training mode, a
    ``load_state_dict``, or a change of the weights' device or dtype. Weights edited in place in eval mode are
    not seen: call ``.train()`` and ``.eval()`` after such an edit. The copies are not submodules (no
    ``state_dict`` entries).
    """

    def __init__(self) -> None:
        super().__init__()
        self.folded_cache: tuple | None = None
        self.register_load_state_dict_post_hook(_clear_folded_after_load)  # a module-level function: picklable

    def clear_folded(self) -> None:
        self.folded_cache = None

    def train(self, mode: bool = True) -> FoldedInference:
        if mode:
            self.clear_folded()
        return super().train(mode)

    def folded(self, build) -> tuple:
        """The cached folded layers, ``build()`` (a tuple of them) when there are none for the current weights."""
        w = next(self.parameters())
        key = (w.device, w.dtype)
        if self.folded_cache is None or self.folded_cache[0] != key:
            self.folded_cache = (key, build())
        return self.folded_cache[1]


class BEVBackbone(FoldedInference):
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
        blocks, ups = (self.blocks, self.ups) if self.training else self.folded(
            lambda: ([fold_batchnorm(b) for b in self.blocks], [fold_batchnorm(u) for u in self.ups]))
        outs = []
        for block, up in zip(blocks, ups):
            x = block(x)
            outs.append(up(x))
        return torch.cat(outs, 1)


class CenterHead(FoldedInference):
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
        shared = (self.shared if self.training else self.folded(lambda: (fold_batchnorm(self.shared),))[0])(x)
        feats = shared.permute(0, 2, 3, 1).contiguous()  # (B, H, W, C), one copy for every head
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
