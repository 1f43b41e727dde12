"""nuScenes: simvis visibility from LIDAR_TOP for every sample annotation, beside nuScenes' visibility token.

Needs the optional ``nuscenes-devkit`` (``pip install 'simvis[nuscenes]'``); importing this module works
without it, and ``open_dataset`` says what to install.

Each keyframe's annotations are taken in the LIDAR_TOP frame by the devkit (``NuScenes.get_sample_data``), so
the sensor is at the origin; a devkit ``Box`` (centre, ``wlh`` = width, length, height, orientation) becomes the
simvis box ``[x, y, z, l, w, h, yaw]`` (``box_from_devkit``). Every annotation is scored and occludes the
others (nuScenes has no ``DontCare``). nuScenes' own ``visibility_token`` (1: 0-40 %, 2: 40-60 %, 3: 60-80 %,
4: 80-100 % of the object visible in the six cameras, judged by annotators) goes to ``dataset_level``; simvis's
``simvis_level`` uses the same bins (``simvis.visibility_level``), from the lidar.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from simvis.boxes import wrap_angle
from simvis.occlusion import visibility, visibility_level

__all__ = ["NUSCENES_TO_SIMVIS", "box_from_devkit", "open_dataset", "label_sample", "iter_samples"]

#: nuScenes category -> simvis class (``simvis.classes``); other categories have no simvis class.
NUSCENES_TO_SIMVIS = {
    "vehicle.car": "car",
    "vehicle.emergency.police": "car",
    "vehicle.truck": "truck",
    "vehicle.bus.bendy": "truck",
    "vehicle.bus.rigid": "truck",
    "vehicle.trailer": "truck",
    "vehicle.construction": "truck",
    "vehicle.emergency.ambulance": "truck",
    "vehicle.motorcycle": "motorcycle",
    "vehicle.bicycle": "motorcycle",
}


def box_from_devkit(center: ArrayLike, wlh: ArrayLike, yaw: float) -> NDArray[np.float64]:
    """One devkit box (centre, width-length-height, yaw about z) -> the simvis row ``[x, y, z, l, w, h, yaw]``.

    >>> box_from_devkit([10.0, 2.0, 0.5], [1.9, 4.6, 1.6], 3.5).round(4).tolist()
    [10.0, 2.0, 0.5, 4.6, 1.9, 1.6, -2.7832]
    """
    c = np.asarray(center, dtype=np.float64).reshape(3)
    w, length, h = np.asarray(wlh, dtype=np.float64).reshape(3)
    return np.array([c[0], c[1], c[2], length, w, h, float(wrap_angle(float(yaw)))])


def open_dataset(root: str | os.PathLike, version: str = "v1.0-mini") -> Any:
    """``nuscenes.NuScenes(version, dataroot=root)``; ``ImportError`` saying what to install without the devkit,
    ``ValueError`` naming the folder when it holds no such version."""
    try:
        from nuscenes.nuscenes import NuScenes
    except ImportError:
        raise ImportError(
            "simvis.datasets.nuscenes needs nuscenes-devkit, which is not installed: pip install 'simvis[nuscenes]'"
        ) from None
    if not os.path.isdir(os.path.join(os.fspath(root), version)):
        raise ValueError(f"{root}: no {version} folder (the nuScenes dataroot holds one per version)")
    return NuScenes(version=version, dataroot=os.fspath(root), verbose=False)


def label_sample(nusc: Any, sample_token: str, *, contains_sensor: str = "zero") -> list[dict[str, Any]]:
    """Label rows (``simvis.datasets.table.COLUMNS``) of one sample: every annotation, seen from LIDAR_TOP."""
    sample = nusc.get("sample", sample_token)
    _, devkit_boxes, _ = nusc.get_sample_data(sample["data"]["LIDAR_TOP"])
    boxes = np.array(
        [box_from_devkit(b.center, b.wlh, b.orientation.yaw_pitch_roll[0]) for b in devkit_boxes], dtype=np.float64
    ).reshape(-1, 7)
    vis = visibility(boxes, (0.0, 0.0, 0.0), contains_sensor=contains_sensor) if len(boxes) else np.zeros(0)
    levels = visibility_level(vis) if len(boxes) else np.zeros(0, dtype=np.int64)
    rows = []
    for k, b in enumerate(devkit_boxes):
        ann = nusc.get("sample_annotation", b.token)
        box = boxes[k]
        rows.append(
            {
                "dataset": "nuscenes",
                "sensor": "LIDAR_TOP",
                "frame": sample_token,
                "object": b.token,
                "type": ann["category_name"],
                "simvis_class": NUSCENES_TO_SIMVIS.get(ann["category_name"], ""),
                **{c: float(v) for c, v in zip(("x", "y", "z", "dx", "dy", "dz", "heading"), box)},
                "distance": float(np.linalg.norm(box[:3])),
                "visibility": float(vis[k]),
                "simvis_level": int(levels[k]),
                "dataset_level": int(ann["visibility_token"]),
                "truncated": float("nan"),
                "occluded": -1,
                "difficulty": "",
                "num_lidar_pts": int(ann["num_lidar_pts"]),
            }
        )
    return rows


def iter_samples(nusc: Any, skip: set[str] | frozenset[str] = frozenset()) -> Iterator[tuple[str, list[dict]]]:
    """``(sample token, rows)`` for every sample of an opened dataset not in ``skip``."""
    for s in nusc.sample:
        if s["token"] not in skip:
            yield s["token"], label_sample(nusc, s["token"])
