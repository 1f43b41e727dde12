"""nuScenes: simvis visibility from LIDAR_TOP for every sample annotation, beside nuScenes' visibility token.

The tables are read directly from nuScenes' JSON files (``<dataroot>/<version>/*.json``, the public schema of the
devkit's ``docs/schema_nuscenes.md``): no ``nuscenes-devkit`` is needed (it pins ``numpy<2``; it stays an
optional cross-check in a venv of its own, docs/lidar.md). Only the tables below are read; the sensor data files
(``samples/``, ``sweeps/``) and maps are not.

Each annotation (global frame) is taken into the frame of its sample's LIDAR_TOP key frame as the devkit's
``get_sample_data`` does: minus the ego pose's translation, by the inverse of its rotation, minus the lidar's
calibrated translation, by the inverse of its rotation. The sensor is then at the origin. The box ``size``
(width, length, height) becomes the simvis box ``[x, y, z, l, w, h, heading]`` (``box_from_devkit``), with the
heading of the box's forward axis projected into the sensor's x-y plane (the devkit's ``quaternion_yaw``). Every
annotation is scored and occludes the others (nuScenes has no ``DontCare``). nuScenes' own ``visibility_token``
(1: 0-40 %, 2: 40-60 %, 3: 60-80 %, 4: 80-100 % of the object visible in the six cameras, judged by annotators;
empty where not annotated, written 0) goes to ``dataset_level``; ``simvis_level`` uses the same bins
(``simvis.visibility_level``), from the lidar.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from simvis.boxes import wrap_angle
from simvis.occlusion import visibility, visibility_level

__all__ = [
    "NUSCENES_TO_SIMVIS", "TABLES", "NuScenesTables", "box_from_devkit", "quaternion_matrix", "lidar_boxes",
    "open_dataset", "label_sample", "iter_samples",
]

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

#: The tables read, each with the fields used (the schema has more).
TABLES: dict[str, tuple[str, ...]] = {
    "category": ("token", "name"),
    "instance": ("token", "category_token"),
    "sensor": ("token", "channel"),
    "calibrated_sensor": ("token", "sensor_token", "translation", "rotation"),
    "ego_pose": ("token", "translation", "rotation"),
    "sample": ("token",),
    "sample_data": ("token", "sample_token", "ego_pose_token", "calibrated_sensor_token", "is_key_frame"),
    "sample_annotation": ("token", "sample_token", "instance_token", "visibility_token", "translation", "size",
                          "rotation", "num_lidar_pts"),
}

LIDAR = "LIDAR_TOP"


def box_from_devkit(center: ArrayLike, wlh: ArrayLike, yaw: float) -> NDArray[np.float64]:
    """One box (centre, width-length-height as nuScenes' ``size``, yaw about z) -> the simvis row
    ``[x, y, z, l, w, h, heading]``.

    >>> box_from_devkit([10.0, 2.0, 0.5], [1.9, 4.6, 1.6], 3.5).round(4).tolist()
    [10.0, 2.0, 0.5, 4.6, 1.9, 1.6, -2.7832]
    """
    c = np.asarray(center, dtype=np.float64).reshape(3)
    w, length, h = np.asarray(wlh, dtype=np.float64).reshape(3)
    return np.array([c[0], c[1], c[2], length, w, h, float(wrap_angle(float(yaw)))])


def quaternion_matrix(q: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) in nuScenes' order ``w, x, y, z`` (normalised here).

    >>> quaternion_matrix([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]).round(12).tolist()  # 90 deg about z
    [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    """
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def _field(record: Mapping, key: str, table: str, path: Path) -> Any:
    try:
        return record[key]
    except (KeyError, TypeError):
        token = record.get("token", "?") if isinstance(record, Mapping) else "?"
        raise ValueError(f"{path}: {table} record {token!r} has no {key!r}") from None


def _vector(record: Mapping, key: str, n: int, table: str, path: Path) -> NDArray[np.float64]:
    v = _field(record, key, table, path)
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        a = np.zeros(0)
    if a.shape != (n,) or not np.isfinite(a).all() or (key == "rotation" and not np.linalg.norm(a) > 0):
        raise ValueError(f"{path}: {table} record {record.get('token')!r}: {key!r} must be {n} finite numbers"
                         f"{' (a nonzero quaternion w, x, y, z)' if key == 'rotation' else ''}, got {v!r}")
    return a


class NuScenesTables:
    """The nuScenes tables of one version (``<root>/<version>/<table>.json``), indexed by token.

    ``sample`` is the sample table in file order. :meth:`get` returns one record; :meth:`annotations` a sample's
    annotations (file order), :meth:`lidar_frame` its LIDAR_TOP key frame with the ego pose and calibration.
    ``ValueError`` names the file (and record, key or line) of a missing table, bad JSON, a missing field or a
    dangling foreign key.
    """

    def __init__(self, root: str | os.PathLike, version: str = "v1.0-mini") -> None:
        self.root = Path(root)
        self.version = version
        self.folder = self.root / version
        if not self.folder.is_dir():
            raise ValueError(f"{self.root}: no {version} folder (the nuScenes dataroot holds one per version)")
        self._tables = {name: self._load(name) for name in TABLES}
        self._by_token = {name: self._index(name) for name in TABLES}
        self.sample: list[dict] = self._tables["sample"]
        self._anns: dict[str, list[dict]] = {s["token"]: [] for s in self.sample}
        for ann in self._tables["sample_annotation"]:
            self._anns.setdefault(ann["sample_token"], []).append(ann)
        self._lidar: dict[str, dict] = {}
        for sd in self._tables["sample_data"]:
            if sd["is_key_frame"] and self._channel(sd) == LIDAR:
                self._lidar[sd["sample_token"]] = sd

    def path(self, table: str) -> Path:
        return self.folder / f"{table}.json"

    def _load(self, name: str) -> list[dict]:
        path = self.path(name)
        if not path.is_file():
            raise ValueError(f"{path}: no such table (a nuScenes {self.version} folder holds {name}.json)")
        try:
            with open(path, encoding="utf-8") as f:
                records = json.load(f)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}, line {e.lineno}: not valid JSON ({e.msg})") from None
        except UnicodeDecodeError:
            raise ValueError(f"{path}: not a text file (a nuScenes table is UTF-8 JSON)") from None
        if not isinstance(records, list):
            raise ValueError(f"{path}: a nuScenes table is a JSON list of records, got {type(records).__name__}")
        for r in records:
            for key in TABLES[name]:
                _field(r, key, name, path)
        return records

    def _index(self, name: str) -> dict[str, dict]:
        return {r["token"]: r for r in self._tables[name]}

    def get(self, table: str, token: str) -> dict:
        """The record of ``table`` with this token; ``ValueError`` naming the table file where there is none."""
        try:
            return self._by_token[table][token]
        except KeyError:
            if table not in self._by_token:
                raise ValueError(f"table {table!r} is not read (one of {sorted(TABLES)})") from None
            raise ValueError(f"{self.path(table)}: no record with token {token!r}") from None

    def _channel(self, sample_data: Mapping) -> str:
        calib = self.get("calibrated_sensor", sample_data["calibrated_sensor_token"])
        return self.get("sensor", calib["sensor_token"])["channel"]

    def annotations(self, sample_token: str) -> list[dict]:
        """The sample's annotations, in the order of ``sample_annotation.json``."""
        self.get("sample", sample_token)
        return self._anns.get(sample_token, [])

    def category(self, annotation: Mapping) -> str:
        """The category name of an annotation (through its instance)."""
        return self.get("category", self.get("instance", annotation["instance_token"])["category_token"])["name"]

    def lidar_frame(self, sample_token: str) -> tuple[dict, dict, dict]:
        """``(sample_data, ego_pose, calibrated_sensor)`` of the sample's LIDAR_TOP key frame."""
        self.get("sample", sample_token)
        sd = self._lidar.get(sample_token)
        if sd is None:
            raise ValueError(f"{self.path('sample_data')}: sample {sample_token!r} has no {LIDAR} key frame")
        return sd, self.get("ego_pose", sd["ego_pose_token"]), self.get("calibrated_sensor", sd["calibrated_sensor_token"])


def lidar_boxes(nusc: NuScenesTables, sample_token: str) -> tuple[list[dict], NDArray[np.float64]]:
    """A sample's annotations and their simvis boxes (N, 7) in its LIDAR_TOP frame (module docstring)."""
    anns = nusc.annotations(sample_token)
    _, pose, calib = nusc.lidar_frame(sample_token)
    if not anns:
        return anns, np.zeros((0, 7))
    ann_path, pose_path, calib_path = (nusc.path(t) for t in ("sample_annotation", "ego_pose", "calibrated_sensor"))
    t_pose = _vector(pose, "translation", 3, "ego_pose", pose_path)
    r_pose = quaternion_matrix(_vector(pose, "rotation", 4, "ego_pose", pose_path))
    t_cal = _vector(calib, "translation", 3, "calibrated_sensor", calib_path)
    r_cal = quaternion_matrix(_vector(calib, "rotation", 4, "calibrated_sensor", calib_path))
    centers = np.array([_vector(a, "translation", 3, "sample_annotation", ann_path) for a in anns])
    sizes = np.array([_vector(a, "size", 3, "sample_annotation", ann_path) for a in anns])
    rot = quaternion_matrix(np.array([_vector(a, "rotation", 4, "sample_annotation", ann_path) for a in anns]))
    bad = np.flatnonzero((sizes <= 0).any(axis=1))
    if len(bad):
        a = anns[bad[0]]
        raise ValueError(f"{ann_path}: sample_annotation record {a['token']!r}: size {a['size']!r} must be positive")
    to_sensor = r_cal.T @ r_pose.T  # global -> ego -> sensor, rotations as the devkit's Box.rotate applies them
    local = ((centers - t_pose) @ r_pose - t_cal) @ r_cal  # row vectors: v @ R == R.T @ v
    forward = (to_sensor @ rot)[:, :, 0]  # each box's +x (length) axis in the sensor frame
    yaw = np.arctan2(forward[:, 1], forward[:, 0])
    boxes = np.array([box_from_devkit(c, s, y) for c, s, y in zip(local, sizes, yaw)], dtype=np.float64)
    return anns, boxes.reshape(-1, 7)


def open_dataset(root: str | os.PathLike, version: str = "v1.0-mini") -> NuScenesTables:
    """The tables of ``<root>/<version>``; ``ValueError`` naming the folder when it holds no such version."""
    return NuScenesTables(root, version)


def _level(token: Any, where: str) -> int:
    if token in ("", None):
        return 0  # not annotated
    try:
        level = int(token)
    except (TypeError, ValueError):
        level = -1
    if level not in (1, 2, 3, 4):
        raise ValueError(f"{where}: visibility_token {token!r} is not one of '1'-'4' (or '' for none)")
    return level


def label_sample(nusc: NuScenesTables, sample_token: str, *, contains_sensor: str = "zero") -> list[dict[str, Any]]:
    """Label rows (``simvis.datasets.table.COLUMNS``) of one sample: every annotation, seen from LIDAR_TOP."""
    anns, boxes = lidar_boxes(nusc, sample_token)
    vis = visibility(boxes, (0.0, 0.0, 0.0), contains_sensor=contains_sensor) if len(boxes) else np.zeros(0)
    levels = visibility_level(vis) if len(boxes) else np.zeros(0, dtype=np.int64)
    where = str(nusc.path("sample_annotation"))
    rows = []
    for k, ann in enumerate(anns):
        box = boxes[k]
        category = nusc.category(ann)
        rows.append(
            {
                "dataset": "nuscenes",
                "sensor": LIDAR,
                "frame": sample_token,
                "object": ann["token"],
                "type": category,
                "simvis_class": NUSCENES_TO_SIMVIS.get(category, ""),
                **{c: float(v) for c, v in zip(("x", "y", "z", "dx", "dy", "dz", "heading"), box)},
                "distance": float(np.linalg.norm(box[:3])),
                "visibility": float(vis[k]),
                "simvis_level": int(levels[k]),
                "dataset_level": _level(ann["visibility_token"], f"{where}: record {ann['token']!r}"),
                "truncated": float("nan"),
                "occluded": -1,
                "difficulty": "",
                "num_lidar_pts": int(ann["num_lidar_pts"]),
            }
        )
    return rows


def iter_samples(nusc: NuScenesTables, skip: Sequence[str] | set[str] | frozenset[str] = frozenset()
                 ) -> Iterator[tuple[str, list[dict]]]:
    """``(sample token, rows)`` for every sample of an opened dataset not in ``skip``."""
    skip = set(skip)
    for s in nusc.sample:
        if s["token"] not in skip:
            yield s["token"], label_sample(nusc, s["token"])
