"""Pillar detector with a visibility head (PointPillars encoder -> BEV CNN -> CenterPoint heads), plain torch.

Parts (all built from one :class:`DetectorConfig`): :class:`PillarEncoder`, :class:`BEVBackbone`,
:class:`CenterHead`, assembled in :class:`PillarNet`; targets and loss in ``simvis.detect.targets``; decoding in
``simvis.detect.decode``; evaluation (rotated IoU, AP|R40, visibility error) in ``simvis.detect.evaluation``;
the user-facing :class:`Detector` (load / save / predict); the second stage :class:`ResidualHead` that
corrects the exact algorithm's visibility on the detections (``simvis.detect.residual``).
"""

from .config import DetectorConfig
from .detector import Detector, validate_points
from .network import BEVBackbone, CenterHead, PillarNet
from .pillars import PillarEncoder
from .residual import ResidualConfig, ResidualHead

__all__ = [
    "BEVBackbone",
    "CenterHead",
    "Detector",
    "DetectorConfig",
    "PillarEncoder",
    "PillarNet",
    "ResidualConfig",
    "ResidualHead",
    "validate_points",
]
