"""Small synthetic lidar frames for tests, smoke runs and development (random highway scenes).

``synthetic_frame`` places a random highway scene (``simvis.scenes.random_highway_scene``), labels it with the
exact ``simvis.visibility`` from the sensor, and makes points either with the simulated lidar
(``simvis.lidar.scan``, ``scanner="lidar"``) or, cheaper and independent of it, by sampling the faces of each box
that face the sensor plus a flat ground (``scanner="surface"``, no occlusion of points: only for unit tests).
The frame dict has the keys of ``simvis.lidar_dataset`` frames that the detector uses.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .. import visibility
from ..boxes import CORNER_SIGNS, FACES, front_faces, rotation_z
from ..scenes import DEFAULT_SENSOR, random_highway_scene


def _surface_points(boxes: NDArray, origin: NDArray, rng: np.random.Generator, density: float) -> tuple:
    pts, owner = [], []
    front = front_faces(boxes, origin)
    for i, b in enumerate(boxes):
        rng_dist = max(np.linalg.norm(b[:3] - origin), 1.0)
        for f in np.flatnonzero(front[i]):
            signs = CORNER_SIGNS[FACES[f]]  # (4, 3) corner signs of the face
            axis = np.flatnonzero(np.all(signs == signs[0], axis=0))[0]
            n = int(rng.poisson(density * 100.0 / rng_dist**2 * 4))
            if n == 0:
                continue
            local = rng.uniform(-1, 1, (n, 3))
            local[:, axis] = signs[0, axis]
            local *= 0.5 * b[3:6]
            pts.append(local @ rotation_z(b[6]).T + b[:3])
            owner.append(np.full(n, i))
    return pts, owner


def synthetic_frame(
    rng: np.random.Generator,
    n_objects: int = 12,
    *,
    scanner: str = "surface",
    extent: float = 60.0,
    ground_points: int = 3000,
    density: float = 30.0,
    sensor=DEFAULT_SENSOR,
) -> dict[str, NDArray]:
    """One random frame: ``points`` (P, 3) float32, ``point_box`` (P,), ``boxes`` (N, 7), ``labels`` (N,),
    ``visibility`` (N,) (exact, from ``sensor``), ``num_points`` (N,), ``sensor_height``."""
    boxes, labels = random_highway_scene(rng, n_objects, extent=extent, with_classes=True)
    origin = np.asarray(sensor, dtype=np.float64)
    vis = visibility(boxes, origin) if len(boxes) else np.zeros(0)
    if scanner == "lidar":
        from ..lidar import scan

        s = scan(boxes, origin=origin, rng=rng)
        points, point_box = s.points, s.box_index
    elif scanner == "surface":
        pts, owner = _surface_points(boxes, origin, rng, density)
        ground = np.column_stack(
            [rng.uniform(-extent, extent, ground_points), rng.uniform(-16, 16, ground_points),
             rng.normal(0, 0.02, ground_points)]
        )
        points = np.concatenate([*pts, ground]) if pts else ground
        point_box = np.concatenate([*owner, np.full(ground_points, -1)]).astype(np.int64)
    else:
        raise ValueError(f"scanner: {scanner!r} is not one of 'surface', 'lidar'")
    num = np.bincount(point_box[point_box >= 0], minlength=len(boxes))
    return {
        "points": points.astype(np.float32),
        "point_box": point_box,
        "boxes": boxes.astype(np.float32),
        "labels": labels,
        "visibility": vis.astype(np.float32),
        "num_points": num,
        "sensor_height": float(origin[2]),
    }
