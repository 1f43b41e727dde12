"""The one configuration of the pillar detector.

Every part of the model (pillar encoder, BEV backbone, heads), its targets, loss and decoding is built from a
single :class:`DetectorConfig`. ``vis_head`` switches the visibility head on or off and changes nothing else:
two configs that differ only in ``vis_head`` build identical encoders, backbones and detection heads, which
draw the same random initial weights for the same seed (the visibility head is built last).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Self

from ..classes import CLASS_NAMES

#: Regression heads of the detector: name -> number of output channels. The class heatmap ("hm") is separate
#: (one channel per class). Each head needs a target encoder in ``simvis.detect.targets.REGRESSION_TARGETS``.
DEFAULT_HEADS: dict[str, int] = {"center": 2, "center_z": 1, "dim": 3, "rot": 2}

#: The visibility head, added to the heads when ``vis_head`` is on.
VIS_HEAD: dict[str, int] = {"vis": 1}


class PlainDictConfig:
    """``to_dict`` / ``from_dict`` of a frozen dataclass config, for checkpoints and JSON: tuples are written as
    lists and read back as tuples, and unknown keys are refused by name (the detector's and the residual head's
    configs).

    >>> DetectorConfig.from_dict(DetectorConfig(top_k=7).to_dict()) == DetectorConfig(top_k=7)
    True
    >>> DetectorConfig.from_dict({"top_k": 7, "topk": 7})
    Traceback (most recent call last):
    ...
    ValueError: DetectorConfig: unknown keys ['topk']
    """

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the fields (lists for tuples), e.g. for checkpoints and JSON."""
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}  # type: ignore[arg-type]

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Self:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError`` naming them."""
        names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown keys {unknown}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


@dataclass(frozen=True)
class DetectorConfig(PlainDictConfig):
    """Hyper-parameters of the pillar detector (lengths in metres, angles in radians).

    Grid: pillars of ``pillar_size`` over ``point_range`` = (x_min, y_min, z_min, x_max, y_max, z_max) in the
    ego frame (origin on the ground below the sensor, x forward, y left, z up). Points outside it are dropped.
    The default covers 96 m along the road (32 m behind to 64 m ahead) and +-14.4 m across it (four 4 m lanes
    either side of the ego's), i.e. a 240 x 72 canvas of 0.4 m pillars.
    """

    classes: tuple[str, ...] = CLASS_NAMES
    point_range: tuple[float, float, float, float, float, float] = (-32.0, -14.4, -1.0, 64.0, 14.4, 4.0)
    pillar_size: tuple[float, float] = (0.4, 0.4)
    # pillar encoder; a pillar keeps at most ``max_points_per_pillar`` points (a random subset: fresh in
    # training, a fixed-seed one at inference), 0 keeps all
    vfe_channels: int = 32
    max_points_per_pillar: int = 16
    # the encoder: "pillar" (PointPillars: simvis.detect.pillars) or "voxel" (SECOND-style, simvis.detect.voxel:
    # mean voxel features on pillar_size x voxel_height voxels, 3D conv stages of voxel_channels -- the first at
    # stride 1, each further one halving the height -- the height folded into the channels, 1x1 to vfe_channels);
    # the BEV backbone and the heads are the same for both
    encoder: str = "pillar"
    voxel_height: float = 0.5
    voxel_channels: tuple[int, ...] = (16, 16, 32)
    # BEV backbone: one block per entry (strided first conv, then layers-1 convs), each upsampled to
    # ``out_stride`` and concatenated
    backbone_layers: tuple[int, ...] = (2, 3, 3)
    backbone_strides: tuple[int, ...] = (2, 2, 2)
    backbone_channels: tuple[int, ...] = (32, 64, 128)
    upsample_channels: tuple[int, ...] = (32, 32, 32)
    out_stride: int = 2
    # heads: a shared 3x3 conv, then per head a 1x1 -> ReLU -> 1x1 MLP on each cell
    head_channels: int = 64
    head_hidden: int = 32
    heads: dict[str, int] = field(default_factory=lambda: dict(DEFAULT_HEADS))
    vis_head: bool = True
    heatmap_bias: float = -2.19
    # targets and loss
    min_radius: int = 2
    gaussian_overlap: float = 0.1
    loss_weights: dict[str, float] = field(
        default_factory=lambda: {
            "hm": 1.0, "center": 1.0, "center_z": 1.0, "dim": 1.0, "rot": 1.0, "vis": 1.0, "vis_bce": 1.0
        }
    )  # "vis": L1 on the sigmoid at object centres; "vis_bce": soft-label BCE on its logit (0 switches it off)
    # each object's weight in the visibility losses is ``1 + vis_occlusion_weight * (1 - visibility)``: ~90 % of
    # the objects are fully visible, so unweighted the head regresses partly hidden ones towards 1 (0 = unweighted)
    vis_occlusion_weight: float = 0.0
    # decoding
    top_k: int = 100
    score_threshold: float = 0.1
    nms_distance: float = 1.0  # circle NMS by centre distance per class, metres; 0 switches it off
    # sensor position (0, 0, sensor_height) in the ego frame: the origin of the algorithm's visibility for a
    # model without the head (the post-prediction workflow)
    sensor_height: float = 1.8

    def __post_init__(self) -> None:
        if len(self.classes) == 0:
            raise ValueError("classes: need at least one class")
        if len(self.point_range) != 6:
            raise ValueError(f"point_range: expected 6 numbers, got {len(self.point_range)}")
        lo, hi = self.point_range[:3], self.point_range[3:]
        for axis, a, b in zip("xyz", lo, hi):
            if not (math.isfinite(a) and math.isfinite(b) and a < b):
                raise ValueError(f"point_range: {axis} range [{a}, {b}] must be finite and increasing")
        if self.max_points_per_pillar < 0:
            raise ValueError(f"max_points_per_pillar: {self.max_points_per_pillar} must be >= 0 (0: no cap)")
        if self.encoder not in ("pillar", "voxel"):
            raise ValueError(f"encoder: {self.encoder!r} is not 'pillar' or 'voxel'")
        nz = (self.point_range[5] - self.point_range[2]) / self.voxel_height if self.voxel_height > 0 else 0.0
        if not (self.voxel_height > 0 and abs(nz - round(nz)) < 1e-6):
            raise ValueError(f"voxel_height: {self.voxel_height} must be positive and divide the z range "
                             f"[{self.point_range[2]}, {self.point_range[5]}]")
        if not self.voxel_channels or any(int(c) <= 0 for c in self.voxel_channels):
            raise ValueError(f"voxel_channels: {self.voxel_channels} must be one or more positive widths")
        if len(self.pillar_size) != 2 or not all(s > 0 for s in self.pillar_size):
            raise ValueError(f"pillar_size: {self.pillar_size} must be two positive numbers")
        n = len(self.backbone_layers)
        for name in ("backbone_strides", "backbone_channels", "upsample_channels"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name}: needs {n} entries like backbone_layers, got {getattr(self, name)}")
        total = 1
        for i, s in enumerate(self.backbone_strides):
            total *= int(s)
            if total < self.out_stride or total % self.out_stride:
                raise ValueError(
                    f"backbone_strides: block {i} has stride {total}, which must be a multiple of "
                    f"out_stride={self.out_stride}"
                )
        nx, ny = self.grid_size
        if nx % total or ny % total:
            raise ValueError(
                f"grid {nx} x {ny} pillars must be divisible by the total backbone stride {total}; "
                "adjust point_range or pillar_size"
            )
        if "hm" in self.heads or "vis" in self.heads:
            raise ValueError("heads: 'hm' and 'vis' are reserved (class heatmap and the vis_head switch)")
        for name, ch in self.all_heads.items():
            if int(ch) <= 0:
                raise ValueError(f"heads[{name!r}]: {ch} channels must be positive")
        if not (math.isfinite(self.vis_occlusion_weight) and self.vis_occlusion_weight >= 0):
            raise ValueError(f"vis_occlusion_weight: {self.vis_occlusion_weight} must be finite and >= 0")
        if not 0 <= self.score_threshold < 1:
            raise ValueError(f"score_threshold: {self.score_threshold} must be in [0, 1)")
        if self.top_k <= 0:
            raise ValueError(f"top_k: {self.top_k} must be positive")

    @property
    def sensor_origin(self) -> tuple[float, float, float]:
        return (0.0, 0.0, float(self.sensor_height))

    @property
    def grid_size(self) -> tuple[int, int]:
        """Pillar grid (nx, ny)."""
        nx = round((self.point_range[3] - self.point_range[0]) / self.pillar_size[0])
        ny = round((self.point_range[4] - self.point_range[1]) / self.pillar_size[1])
        return int(nx), int(ny)

    @property
    def out_size(self) -> tuple[int, int]:
        """Output (head) grid (nx, ny) at ``out_stride``."""
        nx, ny = self.grid_size
        return nx // self.out_stride, ny // self.out_stride

    @property
    def all_heads(self) -> dict[str, int]:
        """Regression heads actually built: ``heads`` plus ``vis`` when ``vis_head`` is on."""
        return {**self.heads, **(VIS_HEAD if self.vis_head else {})}

    def replace(self, **changes: Any) -> DetectorConfig:
        """A copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)


def _plain(v: Any) -> Any:
    if isinstance(v, tuple):
        return list(v)
    if isinstance(v, dict):
        return dict(v)
    return v
