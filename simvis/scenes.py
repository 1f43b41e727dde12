"""Random scenes in the box convention, for benchmarks, tests and examples."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .classes import CAR, CAR_SIZE_RANGE, MOTORCYCLE, MOTORCYCLE_SIZE, TRUCK, TRUCK_SIZE

__all__ = ["DEFAULT_SENSOR", "random_highway_scene", "sample_highway_scene"]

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

    Examples
    --------
    >>> import numpy as np
    >>> boxes, classes = random_highway_scene(np.random.default_rng(0), 20, with_classes=True)
    >>> boxes.shape, classes.shape
    ((20, 7), (20,))
    >>> bool(np.allclose(boxes[:, 2], boxes[:, 5] / 2))  # on the ground
    True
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


def sample_highway_scene() -> tuple[np.ndarray, np.ndarray]:
    """A fixed highway scene with trucks hiding cars: ``(boxes (10, 7), classes (10,))``, sensor at 1.8 m.

    Row 1 is the paper's failure case: a car two lanes over whose centre is nearer than the truck's, yet the
    truck hides half of it.

    Examples
    --------
    >>> import simvis
    >>> boxes, classes = sample_highway_scene()
    >>> boxes.shape, classes.tolist()
    ((10, 7), [1, 0, 0, 0, 0, 2, 0, 1, 0, 0])
    >>> vis = simvis.visibility(boxes, DEFAULT_SENSOR)
    >>> bool(0.2 < vis[1] < 0.8)  # half hidden by the truck although its centre is nearer
    True
    """
    boxes = np.array(
        [
            [9.0, 4.0, 1.9, 12.0, 2.5, 3.8, 0.0],  # truck in the left lane, just ahead
            [5.0, 8.0, 0.8, 4.6, 1.9, 1.6, 0.0],  # car two lanes over, behind the truck (centre nearer!)
            [26.0, 8.2, 0.75, 4.4, 1.8, 1.5, 0.02],  # car far left, hidden
            [18.0, 0.2, 0.75, 4.7, 1.9, 1.5, 0.0],  # car ahead in the ego lane
            [38.0, -0.1, 0.8, 4.5, 1.9, 1.6, 0.0],  # car behind it, mostly hidden
            [14.0, -4.0, 0.75, 2.2, 0.8, 1.5, 0.05],  # motorcycle in the right lane
            [-14.0, 0.0, 0.75, 4.5, 1.9, 1.5, 0.0],  # car behind the ego
            [-30.0, 4.0, 1.9, 12.0, 2.5, 3.8, 0.0],  # truck behind, left
            [-45.0, 4.3, 0.8, 4.8, 2.0, 1.6, 0.0],  # car hidden behind that truck
            [60.0, -4.0, 0.75, 4.5, 1.9, 1.5, -0.02],  # far car in the right lane
        ]
    )
    classes = np.array([1, 0, 0, 0, 0, 2, 0, 1, 0, 0])
    return boxes, classes
