"""KITTI's label files (``<root>/training/label_2/000000.txt``): read, write, and the devkit's difficulty.

A **label** line has 15 fields (16 with a detection score)::

    type truncated occluded alpha left top right bottom h w l x y z rotation_y [score]

``type`` is one of ``KITTI_TYPES``; ``truncated`` in [0, 1] (the share outside the image); ``occluded`` 0 fully
visible, 1 partly occluded, 2 largely occluded, 3 unknown; the 2D box in pixels; the 3D box as height, width,
length (metres) and the *bottom centre* ``(x, y, z)`` in the rectified camera frame (x right, y down, z forward),
``rotation_y`` about the camera's y axis (0: the length along the camera's x).

Objects and the rule for ``DontCare`` and ``Misc`` (``OBJECT_RULE``):

* ``DontCare`` regions are ignored entirely: they have no 3D box (KITTI writes ``-1`` sizes and a location of
  ``-1000``), mark image areas left unlabeled, and are neither scored nor occluders.
* ``Misc`` objects (trailers, segways, ...) and all other types are real 3D objects: each gets a row with its
  visibility, and each occludes the others. ``Misc``, ``Pedestrian``, ``Person_sitting`` and ``Tram`` have no
  simvis class (``simvis_class == ""``); ``Car`` and ``Van`` are ``car``, ``Truck`` is ``truck``, ``Cyclist``
  (a two-wheeler with its rider) is ``motorcycle``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from simvis.outputs import read_text_file

from .kitti_frames import file_line

__all__ = [
    "KITTI_TO_SIMVIS", "KITTI_TYPES", "OBJECT_RULE", "OCCLUDED_LEVELS", "KittiLabels", "difficulty", "read_labels",
    "write_labels",
]

#: The object types of KITTI's label files.
KITTI_TYPES = ("Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc", "DontCare")

#: KITTI type -> simvis class (``simvis.classes``); the types missing here have no simvis class.
KITTI_TO_SIMVIS = {"Car": "car", "Van": "car", "Truck": "truck", "Cyclist": "motorcycle"}

#: KITTI's ``occluded`` levels.
OCCLUDED_LEVELS = {0: "fully visible", 1: "partly occluded", 2: "largely occluded", 3: "unknown"}

#: How each type takes part in the labels: ``"ignored"`` (no row, no occluder) or ``"scored"`` (a row, and an
#: occluder of the other objects).
OBJECT_RULE = {t: ("ignored" if t == "DontCare" else "scored") for t in KITTI_TYPES}

# KITTI's difficulties (the object devkit): min 2D box height (px), max occluded, max truncated
_DIFFICULTIES = (("easy", 40.0, 0, 0.15), ("moderate", 25.0, 1, 0.30), ("hard", 25.0, 2, 0.50))


@dataclass(frozen=True)
class KittiLabels:
    """The objects of one label file, as columns (one entry per line, in file order, ``DontCare`` included).

    ``line`` is each object's 1-based line number in the file; ``bbox`` is (N, 4) left, top, right, bottom in
    pixels; ``dims`` (N, 3) height, width, length; ``location`` (N, 3) the bottom centre in the rectified
    camera frame; ``score`` NaN where the file has none.
    """

    path: str
    type: tuple[str, ...]
    truncated: NDArray[np.float64]
    occluded: NDArray[np.int64]
    alpha: NDArray[np.float64]
    bbox: NDArray[np.float64]
    dims: NDArray[np.float64]
    location: NDArray[np.float64]
    rotation_y: NDArray[np.float64]
    score: NDArray[np.float64]
    line: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.type)


def read_labels(path: str | os.PathLike) -> KittiLabels:
    """Read a KITTI ``label_2`` file.

    Raises
    ------
    ValueError
        Naming the file and line: a wrong count of fields, an unknown type, a field that is not a number,
        ``truncated`` outside [0, 1] or ``occluded`` outside 0-3 (-1 is accepted for ``DontCare``), a
        non-positive size or a non-finite number on an object that is not ``DontCare``.
    """
    p = Path(path)
    text = read_text_file(p, "labels")  # names the file when it is missing, unreadable or binary
    rows: list[tuple[str, list[float], int]] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        f = line.split()
        if not f:
            continue
        where = file_line(p, lineno)
        if len(f) not in (15, 16):
            raise ValueError(f"{where}: {len(f)} fields, a KITTI label line has 15 (16 with a score)")
        kind = f[0]
        if kind not in KITTI_TYPES:
            raise ValueError(f"{where}: unknown type {kind!r}; KITTI's are {', '.join(KITTI_TYPES)}")
        try:
            nums = [float(v) for v in f[1:]]
        except ValueError:
            bad = next(v for v in f[1:] if not _is_float(v))
            raise ValueError(f"{where}: {bad!r} is not a number") from None
        trunc, occ = nums[0], nums[1]
        if kind == "DontCare":
            rows.append((kind, nums, lineno))
            continue
        if not all(math.isfinite(v) for v in nums):
            raise ValueError(f"{where}: a field is not finite: {line.strip()!r}")
        if not 0.0 <= trunc <= 1.0:
            raise ValueError(f"{where}: truncated = {f[1]} must be in [0, 1]")
        if occ not in (0.0, 1.0, 2.0, 3.0):
            raise ValueError(f"{where}: occluded = {f[2]} must be 0, 1, 2 or 3")
        h, w, length = nums[7:10]
        if not (h > 0 and w > 0 and length > 0):
            raise ValueError(f"{where}: dimensions h, w, l = {f[8]}, {f[9]}, {f[10]} must be > 0")
        rows.append((kind, nums, lineno))
    widths = {len(r[1]) for r in rows}
    if len(widths) > 1:
        first = next(r[2] for r in rows if len(r[1]) != len(rows[0][1]))
        raise ValueError(f"{file_line(p, first)}: some lines have a score (16 fields) and others not")
    n = np.array([r[1] for r in rows], dtype=np.float64).reshape(len(rows), -1) if rows else np.zeros((0, 14))
    score = n[:, 14] if n.shape[1] == 15 else np.full(len(rows), np.nan)
    return KittiLabels(
        path=str(p),
        type=tuple(r[0] for r in rows),
        truncated=n[:, 0].copy(),
        occluded=n[:, 1].astype(np.int64),
        alpha=n[:, 2].copy(),
        bbox=n[:, 3:7].copy(),
        dims=n[:, 7:10].copy(),
        location=n[:, 10:13].copy(),
        rotation_y=n[:, 13].copy(),
        score=score,
        line=np.array([r[2] for r in rows], dtype=np.int64),
    )


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def write_labels(
    path: str | os.PathLike,
    types: Sequence[str],
    dims: ArrayLike,
    location: ArrayLike,
    rotation_y: ArrayLike,
    *,
    truncated: ArrayLike | None = None,
    occluded: ArrayLike | None = None,
    bbox: ArrayLike | None = None,
    alpha: ArrayLike | None = None,
) -> Path:
    """Write objects as a KITTI label file (15 fields per line), atomically. Defaults: truncated 0, occluded 0,
    a 2D box ``0 0 100 100`` (100 px high) and ``alpha = rotation_y``."""
    from simvis.io import write_atomic

    n = len(types)
    d = np.asarray(dims, dtype=np.float64).reshape(n, 3)
    loc = np.asarray(location, dtype=np.float64).reshape(n, 3)
    ry = np.asarray(rotation_y, dtype=np.float64).reshape(n)
    tr = np.zeros(n) if truncated is None else np.asarray(truncated, dtype=np.float64).reshape(n)
    oc = np.zeros(n, dtype=np.int64) if occluded is None else np.asarray(occluded).astype(np.int64).reshape(n)
    bb = np.tile([0.0, 0.0, 100.0, 100.0], (n, 1)) if bbox is None else np.asarray(bbox, dtype=np.float64).reshape(n, 4)
    al = ry if alpha is None else np.asarray(alpha, dtype=np.float64).reshape(n)
    lines = []
    for i in range(n):
        nums = [tr[i], oc[i], al[i], *bb[i], *d[i], *loc[i], ry[i]]
        lines.append(" ".join([types[i]] + [f"{v:.2f}" if k == 0 else (str(int(v)) if k == 1 else f"{v:.6f}") for k, v in enumerate(nums)]))
    return write_atomic(path, lambda f: f.write("".join(s + "\n" for s in lines)))


def difficulty(bbox: ArrayLike, occluded: ArrayLike, truncated: ArrayLike) -> list[str]:
    """KITTI's difficulty of each object: the easiest of easy / moderate / hard whose limits it meets (2D box
    height >= 40 / 25 / 25 px, occluded <= 0 / 1 / 2, truncated <= 0.15 / 0.30 / 0.50), else ``"none"``.

    >>> difficulty([[0, 0, 10, 50], [0, 0, 10, 30], [0, 0, 10, 20]], [0, 0, 0], [0.0, 0.0, 0.0])
    ['easy', 'moderate', 'none']
    """
    bb = np.asarray(bbox, dtype=np.float64).reshape(-1, 4)
    occ = np.asarray(occluded).reshape(-1)
    tr = np.asarray(truncated, dtype=np.float64).reshape(-1)
    height = bb[:, 3] - bb[:, 1]
    out = []
    for hgt, o, t in zip(height, occ, tr):
        out.append(next((name for name, h0, o0, t0 in _DIFFICULTIES if hgt >= h0 and 0 <= o <= o0 and t <= t0), "none"))
    return out
