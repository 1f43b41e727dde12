"""Random scenes in the box convention, for benchmarks, tests and examples."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .classes import CAR, CAR_SIZE_RANGE, MOTORCYCLE, MOTORCYCLE_SIZE, TRUCK, TRUCK_SIZE

__all__ = ["DEFAULT_SENSOR", "random_highway_scene"]

#: Default sensor position in the ego frame (metres): on the ego's roof, 1.8 m above the ground.
DEFAULT_SENSOR = (0.0, 0.0, 1.8)


def random_highway_scene(
    rng: np.random.Generator,
    n: int,
    *,
    extent: float | None = None,
    lanes: int = 4,
    lane_width: float = 4.0,
    truck_share: float = TRUCK.share,
    motorcycle_share: float = MOTORCYCLE.share,
    with_classes: bool = False,
) -> NDArray[np.float64] | tuple[NDArray[np.float64], NDArray[np.int64]]:
    """A random highway scene around the ego: ``n`` boxes (N, 7) that neither overlap each other nor the ego.

    Vehicles sit on the ground (z = dz / 2) in ``lanes`` lanes of ``lane_width`` metres centred on the ego's
    lateral position, within ``+-extent`` metres along x (default ``max(80, 1.2 n)``). Sizes: cars 4.2-5 x
    1.8-2 x 1.4-1.7 m, trucks 12 x 2.5 x 3.8 m (share ``truck_share``), motorcycles 2.2 x 0.8 x 1.5 m (share
    ``motorcycle_share``). Headings are within +-0.05 rad of the road. With ``with_classes`` also returns class
    ids (``simvis.classes``: 0 car, 1 truck, 2 motorcycle). Fewer boxes are returned only if the road is too full to place them.
    """
    extent = max(80.0, 1.2 * n) if extent is None else float(extent)
    centres = (np.arange(lanes) - (lanes - 1) / 2) * lane_width
    boxes: list[list[float]] = []
    classes: list[int] = []
    tries = 0
    while len(boxes) < n and tries < 100 * max(n, 1):
        tries += 1
        u = rng.uniform()
        if u < truck_share:
            size, cls = TRUCK_SIZE, TRUCK.label
        elif u < truck_share + motorcycle_share:
            size, cls = MOTORCYCLE_SIZE, MOTORCYCLE.label
        else:
            size, cls = tuple(rng.uniform(lo, hi) for lo, hi in CAR_SIZE_RANGE), CAR.label
        x = rng.uniform(-extent, extent)
        y = rng.choice(centres) + rng.uniform(-0.3, 0.3)
        if abs(x) < size[0] / 2 + 3.5 and abs(y) < lane_width / 2 + size[1] / 2:  # keep the ego's space clear
            continue
        if any(abs(b[0] - x) < (b[3] + size[0]) / 2 + 1.0 and abs(b[1] - y) < (b[4] + size[1]) / 2 + 0.3 for b in boxes):
            continue
        boxes.append([x, y, size[2] / 2, *size, rng.uniform(-0.05, 0.05)])
        classes.append(cls)
    arr = np.array(boxes, dtype=np.float64).reshape(-1, 7)
    return (arr, np.array(classes, dtype=np.int64)) if with_classes else arr
