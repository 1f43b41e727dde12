"""simvis's visibility labels of KITTI's objects: one row per object (``simvis.datasets.table.COLUMNS``).

Visibility is simvis's exact spherical visibility from the velodyne (``simvis.visibility_many`` over a batch of
frames, equal to ``simvis.visibility`` per frame; depth ordering), over every object of the frame that
``OBJECT_RULE`` scores (:mod:`simvis.datasets.kitti_labels`), its box converted by
:mod:`simvis.datasets.kitti_calibration`; KITTI's ``occluded`` is judged by annotators in the left colour image,
and ``truncated`` is about the image border, which simvis's all-round sensor does not have.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from simvis.occlusion import visibility_level, visibility_many

from .kitti_calibration import camera_to_velodyne, read_calib
from .kitti_frames import frame_ids, label_paths
from .kitti_labels import KITTI_TO_SIMVIS, OBJECT_RULE, difficulty, read_labels

__all__ = ["SENSORS", "iter_frames", "label_frame", "label_frames"]

#: Where visibility can be seen from (``label_frame``'s ``sensor``).
SENSORS = ("velodyne", "camera")


def label_frame(
    label_path: str | os.PathLike,
    calib_path: str | os.PathLike,
    *,
    frame: str | None = None,
    contains_sensor: str = "zero",
    sensor: str = "velodyne",
) -> list[dict[str, Any]]:
    """Label rows (``simvis.datasets.table.COLUMNS``) of one KITTI frame, one per object that is not
    ``DontCare``, in file order.

    Parameters
    ----------
    label_path, calib_path : path-like
        The frame's ``label_2`` and ``calib`` files.
    frame : str, optional
        The frame id stored in the rows (default: the label file's stem).
    contains_sensor : {"zero", "one", "raise"}
        The ``simvis.visibility`` policy for a box that contains the velodyne (an annotation error):
        visibility 0 by default. (``"drop"`` is not offered: every object keeps its row.)
    sensor : {"velodyne", "camera"}
        Where visibility is seen from: the velodyne (the origin of the rows' boxes; default) or the left colour
        camera's centre (``KittiCalib.camera_centre(2)``, where KITTI's ``occluded`` was judged). The boxes and
        ``distance`` stay in the velodyne frame either way.
    """
    return label_frames([(label_path, calib_path, frame)], contains_sensor=contains_sensor, sensor=sensor)[0]


def label_frames(
    frames: Sequence[tuple[str | os.PathLike, str | os.PathLike, str | None]],
    *,
    contains_sensor: str = "zero",
    sensor: str = "velodyne",
) -> list[list[dict[str, Any]]]:
    """``label_frame`` of many frames ``(label path, calib path, frame id or None)``, the visibility of all
    of them in one ``simvis.visibility_many`` call (equal to one call per frame); one list of rows per frame."""
    if contains_sensor not in ("zero", "one", "raise"):
        raise ValueError(f"contains_sensor = {contains_sensor!r}: must be 'zero', 'one' or 'raise'")
    if sensor not in SENSORS:
        raise ValueError(f"sensor = {sensor!r}: must be one of {SENSORS}")
    parsed = []
    for label_path, calib_path, frame in frames:
        labels = read_labels(label_path)
        calib = read_calib(calib_path)
        try:
            origin = np.zeros(3) if sensor == "velodyne" else calib.camera_centre(2)
        except ValueError as exc:
            raise ValueError(f"{calib_path}: sensor 'camera': {exc}") from None
        idx = np.flatnonzero([OBJECT_RULE[t] == "scored" for t in labels.type])
        boxes = camera_to_velodyne(labels.dims[idx], labels.location[idx], labels.rotation_y[idx], calib)
        fid = Path(label_path).stem if frame is None else str(frame)
        parsed.append((label_path, labels, idx, boxes, origin, fid))
    try:
        vis_all = visibility_many(
            [p[3] for p in parsed], [p[4] for p in parsed], contains_sensor=contains_sensor
        ) if parsed else []
    except ValueError as exc:  # "scenes[k] ...": name the frame's label file instead
        k = _frame_index(str(exc))
        where = parsed[k][0] if k is not None and k < len(parsed) else "frames"
        raise ValueError(f"{where}: {exc}") from None
    return [_rows(sensor, *p[1:3], p[3], vis, p[5]) for p, vis in zip(parsed, vis_all)]


def _frame_index(message: str) -> int | None:
    m = re.match(r"(?:scenes|origins)\[(\d+)\]", message)
    return int(m.group(1)) if m else None


def _rows(sensor, labels, idx, boxes, vis, fid) -> list[dict[str, Any]]:
    levels = visibility_level(vis) if len(idx) else np.zeros(0, dtype=np.int64)
    diff = difficulty(labels.bbox[idx], labels.occluded[idx], labels.truncated[idx])
    rows = []
    for k, i in enumerate(idx):
        b = boxes[k]
        rows.append(
            {
                "dataset": "kitti",
                "sensor": sensor,
                "frame": fid,
                "object": str(int(labels.line[i])),
                "type": labels.type[i],
                "simvis_class": KITTI_TO_SIMVIS.get(labels.type[i], ""),
                **{c: float(v) for c, v in zip(("x", "y", "z", "dx", "dy", "dz", "heading"), b)},
                "distance": float(np.linalg.norm(b[:3])),
                "visibility": float(vis[k]),
                "simvis_level": int(levels[k]),
                "dataset_level": int(labels.occluded[i]),
                "truncated": float(labels.truncated[i]),
                "occluded": int(labels.occluded[i]),
                "difficulty": diff[k],
                "num_lidar_pts": -1,
            }
        )
    return rows


def iter_frames(
    root: str | os.PathLike,
    skip: set[str] | frozenset[str] = frozenset(),
    *,
    sensor: str = "velodyne",
    batch: int = 64,
) -> Iterator[tuple[str, list[dict]]]:
    """``(frame id, rows)`` for every frame of a KITTI root not in ``skip``, in sorted order; ``batch`` frames
    at a time go through one ``label_frames`` (one ``visibility_many`` call)."""
    todo = [fid for fid in frame_ids(root) if fid not in skip]
    for start in range(0, len(todo), batch):
        ids = todo[start : start + batch]
        rows = label_frames([(*label_paths(root, fid), fid) for fid in ids], sensor=sensor)
        yield from zip(ids, rows)
