"""From dataset frames (``simvis.lidar_dataset`` / ``simvis.detect.synthetic``) to detector inputs and targets."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from .config import DetectorConfig
from .targets import object_cells


def crop_points(points: NDArray, config: DetectorConfig) -> NDArray[np.float32]:
    """The points (P, 3) float32 inside the detector's ``point_range`` (what the encoder would keep anyway)."""
    x0, y0, z0, x1, y1, z1 = config.point_range
    p = np.asarray(points, np.float32)[:, :3]
    inside = (p[:, 0] >= x0) & (p[:, 0] < x1) & (p[:, 1] >= y0) & (p[:, 1] < y1) & (p[:, 2] >= z0) & (p[:, 2] < z1)
    return np.ascontiguousarray(p[inside])


def ground_truth(frame: Mapping[str, NDArray], config: DetectorConfig, min_points: int = 1) -> dict[str, NDArray]:
    """Evaluation / training ground truth of a frame.

    Every box is kept; the ones whose centre lies off the detector's grid, and the ones with fewer than
    ``min_points`` lidar points (``num_points``), are flagged ``ignore`` (don't care: neither to be found nor a
    false positive when found; no training target). Returns ``boxes`` (N, 7) float64, ``labels`` (N,),
    ``visibility`` (N,), ``ignore`` (N,) bool and ``on_grid`` (N,) bool.
    """
    boxes = np.asarray(frame["boxes"], np.float64).reshape(-1, 7)
    _, on = object_cells(boxes, config)
    num = np.asarray(frame.get("num_points", np.full(len(boxes), min_points)))
    return {
        "boxes": boxes,
        "labels": np.asarray(frame["labels"], np.int64),
        "visibility": np.asarray(frame["visibility"], np.float64),
        "ignore": ~on | (num < min_points),
        "on_grid": on,
    }


def augment(
    points: NDArray[np.float32], gt: Mapping[str, NDArray], rng: np.random.Generator,
    flip: bool = True, max_rotation: float = 0.0,
) -> tuple[NDArray[np.float32], dict[str, NDArray]]:
    """Random mirror about the x axis (y -> -y) and rotation about the sensor's vertical axis.

    Both map the scene to one that is seen identically from the sensor, so the exact visibility labels stay
    valid (unlike copy-paste augmentation, which changes occlusion).
    """
    p = points.copy()
    b = np.array(gt["boxes"], np.float64, copy=True)
    if flip and rng.uniform() < 0.5:
        p[:, 1] *= -1
        b[:, 1] *= -1
        b[:, 6] *= -1
    if max_rotation > 0:
        a = rng.uniform(-max_rotation, max_rotation)
        c, s = np.cos(a), np.sin(a)
        x, y = p[:, 0].copy(), p[:, 1].copy()
        p[:, 0], p[:, 1] = c * x - s * y, s * x + c * y
        bx, by = b[:, 0].copy(), b[:, 1].copy()
        b[:, 0], b[:, 1] = c * bx - s * by, s * bx + c * by
        b[:, 6] += a
    return p, {**gt, "boxes": b}
