"""KITTI object detection: labels and calibration, boxes in the velodyne frame, simvis visibility per object.

The KITTI layout (``<root>/training/label_2/000000.txt`` and ``<root>/training/calib/000000.txt``; ``root``
may also be the ``training`` folder itself):

* a **label** line has 15 fields (16 with a detection score)::

      type truncated occluded alpha left top right bottom h w l x y z rotation_y [score]

  ``type`` is one of ``KITTI_TYPES``; ``truncated`` in [0, 1] (the share outside the image); ``occluded``
  0 fully visible, 1 partly occluded, 2 largely occluded, 3 unknown; the 2D box in pixels; the 3D box as
  height, width, length (metres) and the *bottom centre* ``(x, y, z)`` in the rectified camera frame (x right,
  y down, z forward), ``rotation_y`` about the camera's y axis (0: the length along the camera's x).
* a **calib** file has lines ``KEY: numbers``: ``P0`` ... ``P3`` (3 x 4 projections), ``R0_rect`` (3 x 3),
  ``Tr_velo_to_cam`` and ``Tr_imu_to_velo`` (3 x 4, row-major). A velodyne point ``p`` is at
  ``R0_rect @ (Tr_velo_to_cam @ [p, 1])`` in the rectified camera frame.

Conversion to simvis boxes ``[x, y, z, dx, dy, dz, heading]`` in the velodyne frame (sensor at the origin, x
forward, y left, z up): the box centre is the bottom centre raised by ``h / 2`` along the camera's up axis
(``-y``), mapped through the inverse of ``R0_rect @ Tr_velo_to_cam``; ``dx, dy, dz = l, w, h``; the heading is
the velodyne-frame azimuth of the box's length axis ``(cos ry, 0, -sin ry)``. For a calibration whose camera
axes are exactly the velodyne's (permuted) this is OpenPCDet's ``boxes3d_kitti_camera_to_lidar``
(``z += h / 2`` after the transform and ``heading = -(ry + pi / 2)``); for KITTI's real calibrations (the axes
tilted by about half a degree to a degree) the two differ by about 1 cm per metre of box height (OpenPCDet raises
the centre along the velodyne's z, KITTI's boxes stand along the camera's -y) and ~0.01 rad in heading; this
one is the exact rigid transform of the centre.

Objects and the rule for ``DontCare`` and ``Misc`` (``OBJECT_RULE``):

* ``DontCare`` regions are ignored entirely: they have no 3D box (KITTI writes ``-1`` sizes and a location of
  ``-1000``), mark image areas left unlabeled, and are neither scored nor occluders.
* ``Misc`` objects (trailers, segways, ...) and all other types are real 3D objects: each gets a row with its
  visibility, and each occludes the others. ``Misc``, ``Pedestrian``, ``Person_sitting`` and ``Tram`` have no
  simvis class (``simvis_class == ""``); ``Car`` and ``Van`` are ``car``, ``Truck`` is ``truck``, ``Cyclist``
  (a two-wheeler with its rider) is ``motorcycle``.

Visibility is simvis's exact spherical visibility from the velodyne (``simvis.visibility_many`` over a batch of
frames, equal to ``simvis.visibility`` per frame; depth ordering),
over every object of the frame; KITTI's ``occluded`` is judged by annotators in the left colour image, and
``truncated`` is about the image border, which simvis's all-round sensor does not have.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from simvis.boxes import wrap_angle
from simvis.occlusion import visibility_level, visibility_many
from simvis.outputs import read_text_file

__all__ = [
    "KITTI_TYPES",
    "SENSORS",
    "KITTI_TO_SIMVIS",
    "OCCLUDED_LEVELS",
    "OBJECT_RULE",
    "KittiCalib",
    "KittiLabels",
    "read_calib",
    "read_labels",
    "write_calib",
    "write_labels",
    "camera_to_velodyne",
    "velodyne_to_camera",
    "difficulty",
    "label_frame",
    "label_frames",
    "frame_ids",
    "label_paths",
    "iter_frames",
]

#: The object types of KITTI's label files.
KITTI_TYPES = ("Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc", "DontCare")

#: KITTI type -> simvis class (``simvis.classes``); the types missing here have no simvis class.
KITTI_TO_SIMVIS = {"Car": "car", "Van": "car", "Truck": "truck", "Cyclist": "motorcycle"}

#: KITTI's ``occluded`` levels.
OCCLUDED_LEVELS = {0: "fully visible", 1: "partly occluded", 2: "largely occluded", 3: "unknown"}

#: Where visibility can be seen from (``label_frame``'s ``sensor``).
SENSORS = ("velodyne", "camera")

#: How each type takes part in the labels: ``"ignored"`` (no row, no occluder) or ``"scored"`` (a row, and an
#: occluder of the other objects).
OBJECT_RULE = {t: ("ignored" if t == "DontCare" else "scored") for t in KITTI_TYPES}

# the calibration keys, their shapes, and the alternative spellings of KITTI's raw / tracking files
_CALIB_SHAPES = {
    "P0": (3, 4), "P1": (3, 4), "P2": (3, 4), "P3": (3, 4),
    "R0_rect": (3, 3), "Tr_velo_to_cam": (3, 4), "Tr_imu_to_velo": (3, 4),
}
_CALIB_ALIASES = {"R_rect": "R0_rect", "Tr_velo_cam": "Tr_velo_to_cam", "Tr_imu_velo": "Tr_imu_to_velo"}
_REQUIRED = ("R0_rect", "Tr_velo_to_cam")
#: Largest deviation from orthonormality accepted in a calibration's rotations (KITTI prints 7 digits).
ROTATION_TOL = 1e-3

# KITTI's difficulties (the object devkit): min 2D box height (px), max occluded, max truncated
_DIFFICULTIES = (("easy", 40.0, 0, 0.15), ("moderate", 25.0, 1, 0.30), ("hard", 25.0, 2, 0.50))


# ---------------------------------------------------------------------------------------------- calibration


@dataclass(frozen=True)
class KittiCalib:
    """One frame's calibration (matrices as in the file; missing optional ones are ``None``).

    Examples
    --------
    >>> calib = KittiCalib.axis_aligned()
    >>> calib.velo_to_rect([[10.0, 2.0, -1.0]]).round(6).tolist()   # 10 m ahead, 2 m left, 1 m down
    [[-2.0, 1.0, 10.0]]
    """

    R0_rect: NDArray[np.float64]
    Tr_velo_to_cam: NDArray[np.float64]
    P0: NDArray[np.float64] | None = None
    P1: NDArray[np.float64] | None = None
    P2: NDArray[np.float64] | None = None
    P3: NDArray[np.float64] | None = None
    Tr_imu_to_velo: NDArray[np.float64] | None = None

    @staticmethod
    def axis_aligned(translation: ArrayLike = (0.0, 0.0, 0.0)) -> KittiCalib:
        """A calibration whose camera axes are the velodyne's: camera x = -y, y = -z, z = x (plus a
        translation in camera coordinates); ``R0_rect`` the identity."""
        tr = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
        tr[:, 3] = np.asarray(translation, dtype=np.float64)
        return KittiCalib(R0_rect=np.eye(3), Tr_velo_to_cam=tr)

    @property
    def velo_to_rect_matrix(self) -> NDArray[np.float64]:
        """(4, 4) homogeneous velodyne -> rectified camera transform, ``R0_rect @ Tr_velo_to_cam``."""
        r0 = np.eye(4)
        r0[:3, :3] = self.R0_rect
        tr = np.eye(4)
        tr[:3] = self.Tr_velo_to_cam
        return r0 @ tr

    @property
    def rect_to_velo_matrix(self) -> NDArray[np.float64]:
        """(4, 4) inverse of ``velo_to_rect_matrix``."""
        return np.linalg.inv(self.velo_to_rect_matrix)

    def velo_to_rect(self, points: ArrayLike) -> NDArray[np.float64]:
        """(N, 3) velodyne points -> rectified camera frame."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        m = self.velo_to_rect_matrix
        return p @ m[:3, :3].T + m[:3, 3]

    def rect_to_velo(self, points: ArrayLike) -> NDArray[np.float64]:
        """(N, 3) rectified camera points -> velodyne frame."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        m = self.rect_to_velo_matrix
        return p @ m[:3, :3].T + m[:3, 3]

    def camera_centre(self, camera: int = 2) -> NDArray[np.float64]:
        """(3,) the optical centre of camera ``camera`` (``P0``..``P3``; 2 is the left colour camera, whose
        image KITTI's annotators judged ``occluded`` in) in the velodyne frame.

        ``P = K [I | t]`` in the rectified frame, so a point ``X`` projects as ``K (X + t)`` and the centre is
        ``-t = -K^-1 P[:, 3]``.

        >>> p2 = np.hstack([np.eye(3), [[-0.06], [0.0], [0.0]]])       # 6 cm right of camera 0
        >>> calib = KittiCalib(R0_rect=np.eye(3), Tr_velo_to_cam=KittiCalib.axis_aligned().Tr_velo_to_cam, P2=p2)
        >>> calib.camera_centre(2).round(6).tolist()
        [0.0, -0.06, 0.0]
        """
        p = getattr(self, f"P{camera}", None) if camera in (0, 1, 2, 3) else None
        if p is None:
            raise ValueError(f"camera {camera!r}: this calibration has no P{camera}")
        centre_rect = -np.linalg.solve(p[:, :3], p[:, 3])
        return self.rect_to_velo(centre_rect)[0]


def _where(path: os.PathLike | str, line: int | None) -> str:
    return f"{path}" if line is None else f"{path}, line {line}"


def _check_rotation(m: NDArray[np.float64], name: str, where: str) -> None:
    dev = float(np.abs(m.T @ m - np.eye(3)).max())
    if not dev <= ROTATION_TOL or not np.linalg.det(m) > 0:
        raise ValueError(
            f"{where}: {name} is not a rotation (|R^T R - I| = {dev:.2g}, det = {np.linalg.det(m):.4g}); "
            "is this a KITTI calibration file?"
        )


def read_calib(path: str | os.PathLike) -> KittiCalib:
    """Read a KITTI calibration file.

    Raises
    ------
    ValueError
        Naming the file and line: a line that is not ``KEY: numbers``, a token that is not a finite number, a
        known key with the wrong count of numbers, a key given twice, a missing ``R0_rect`` or
        ``Tr_velo_to_cam``, or a rotation part that is not a rotation (wrong calibration).
    """
    p = Path(path)
    text = read_text_file(p, "calibration")  # names the file when it is missing, unreadable or binary
    found: dict[str, tuple[NDArray[np.float64], int]] = {}
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        key = _CALIB_ALIASES.get(key.strip(), key.strip())
        if not sep or not key or " " in key:
            raise ValueError(f"{_where(p, lineno)}: expected 'KEY: numbers', got {line[:60]!r}")
        values = []
        for tok in rest.split():
            try:
                v = float(tok)
            except ValueError:
                raise ValueError(f"{_where(p, lineno)}: {key}: {tok!r} is not a number") from None
            if not math.isfinite(v):
                raise ValueError(f"{_where(p, lineno)}: {key}: {tok!r} is not finite")
            values.append(v)
        if key in found:
            raise ValueError(f"{_where(p, lineno)}: {key} given twice (first on line {found[key][1]})")
        shape = _CALIB_SHAPES.get(key)
        if shape is not None and len(values) != shape[0] * shape[1]:
            raise ValueError(
                f"{_where(p, lineno)}: {key} has {len(values)} numbers, expected {shape[0] * shape[1]} "
                f"({shape[0]} x {shape[1]}, row-major)"
            )
        if shape is not None:
            found[key] = (np.array(values, dtype=np.float64).reshape(shape), lineno)
        else:
            found[key] = (np.array(values, dtype=np.float64), lineno)  # an unknown key is kept out of the way
    for key in _REQUIRED:
        if key not in found:
            raise ValueError(f"{p}: no {key} line (a KITTI calibration has P0..P3, R0_rect, Tr_velo_to_cam, Tr_imu_to_velo)")
    for key in ("R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo"):
        if key in found:
            m, lineno = found[key]
            _check_rotation(m[:, :3], key, _where(p, lineno))
    for key in ("P0", "P1", "P2", "P3"):
        if key in found:
            m, lineno = found[key]
            if not (m[0, 0] > 0 and m[1, 1] > 0 and np.allclose(m[2, :3], [0.0, 0.0, 1.0], atol=ROTATION_TOL)):
                raise ValueError(
                    f"{_where(p, lineno)}: {key} is not a rectified camera projection (fx, fy > 0 and a last row "
                    f"[0, 0, 1, t]; got {m.round(4).tolist()})"
                )
    return KittiCalib(**{k: found[k][0] for k in _CALIB_SHAPES if k in found})


def write_calib(path: str | os.PathLike, calib: KittiCalib) -> Path:
    """Write a calibration in KITTI's layout (missing projections as the identity-intrinsic ``P = [I | 0]``,
    a missing ``Tr_imu_to_velo`` as the identity), atomically."""
    from simvis.io import write_atomic

    default_p = np.hstack([np.eye(3), np.zeros((3, 1))])
    mats = {
        "P0": calib.P0, "P1": calib.P1, "P2": calib.P2, "P3": calib.P3, "R0_rect": calib.R0_rect,
        "Tr_velo_to_cam": calib.Tr_velo_to_cam, "Tr_imu_to_velo": calib.Tr_imu_to_velo,
    }
    lines = []
    for key, m in mats.items():
        if m is None:
            m = default_p if key.startswith("P") else np.hstack([np.eye(3), np.zeros((3, 1))])
        lines.append(f"{key}: " + " ".join(f"{v:.12e}" for v in np.asarray(m, dtype=np.float64).ravel()))
    return write_atomic(path, lambda f: f.write("\n".join(lines) + "\n\n"))


# ---------------------------------------------------------------------------------------------- labels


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
        where = _where(p, lineno)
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
        raise ValueError(f"{_where(p, first)}: some lines have a score (16 fields) and others not")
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


# ---------------------------------------------------------------------------------------------- conversion


def camera_to_velodyne(
    dims: ArrayLike, location: ArrayLike, rotation_y: ArrayLike, calib: KittiCalib
) -> NDArray[np.float64]:
    """KITTI camera-frame boxes -> simvis boxes (N, 7) in the velodyne frame.

    Parameters
    ----------
    dims : array_like, shape (N, 3)
        Height, width, length, metres (KITTI's order).
    location : array_like, shape (N, 3)
        Bottom centre in the rectified camera frame.
    rotation_y : array_like, shape (N,)
        Rotation about the camera's y axis, radians.
    calib : KittiCalib

    Returns
    -------
    ndarray, shape (N, 7)
        ``[x, y, z, dx, dy, dz, heading]``: the centre, ``(l, w, h)``, heading in (-pi, pi].

    Examples
    --------
    A car 20 m ahead of an axis-aligned camera, 1.65 m below it, its length along the camera's x:

    >>> calib = KittiCalib.axis_aligned()
    >>> camera_to_velodyne([[1.5, 1.6, 4.0]], [[1.0, 1.65, 20.0]], [0.0], calib).round(4).tolist()
    [[20.0, -1.0, -0.9, 4.0, 1.6, 1.5, -1.5708]]
    """
    d = np.asarray(dims, dtype=np.float64).reshape(-1, 3)
    loc = np.asarray(location, dtype=np.float64).reshape(-1, 3)
    ry = np.asarray(rotation_y, dtype=np.float64).reshape(-1)
    if not len(d) == len(loc) == len(ry):
        raise ValueError(f"dims, location, rotation_y: {len(d)}, {len(loc)}, {len(ry)} rows; need one each")
    h, w, length = d[:, 0], d[:, 1], d[:, 2]
    centre_rect = loc - np.stack([np.zeros_like(h), h / 2, np.zeros_like(h)], 1)  # camera y points down
    centre = calib.rect_to_velo(centre_rect)
    axis_rect = np.stack([np.cos(ry), np.zeros_like(ry), -np.sin(ry)], 1)  # the box's length axis
    axis = axis_rect @ calib.rect_to_velo_matrix[:3, :3].T
    heading = wrap_angle(np.arctan2(axis[:, 1], axis[:, 0]))
    return np.column_stack([centre, length, w, h, heading])


def velodyne_to_camera(
    boxes: ArrayLike, calib: KittiCalib
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """simvis boxes in the velodyne frame -> KITTI ``(dims (N, 3) h w l, location (N, 3), rotation_y (N,))``.

    The inverse of ``camera_to_velodyne``: exact for an axis-aligned calibration; for a tilted one the heading
    comes back to second order in the tilt (the box's vertical is the velodyne's z, KITTI's the camera's y).

    Examples
    --------
    >>> dims, loc, ry = velodyne_to_camera([[20.0, -1.0, -0.9, 4.0, 1.6, 1.5, -np.pi / 2]], KittiCalib.axis_aligned())
    >>> dims.tolist(), loc.round(6).tolist(), ry.round(6).tolist()
    ([[1.5, 1.6, 4.0]], [[1.0, 1.65, 20.0]], [0.0])
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    centre_rect = calib.velo_to_rect(b[:, :3])
    h = b[:, 5]
    loc = centre_rect + np.stack([np.zeros_like(h), h / 2, np.zeros_like(h)], 1)
    axis = np.stack([np.cos(b[:, 6]), np.sin(b[:, 6]), np.zeros(len(b))], 1) @ calib.velo_to_rect_matrix[:3, :3].T
    ry = wrap_angle(np.arctan2(-axis[:, 2], axis[:, 0]))
    return np.column_stack([h, b[:, 4], b[:, 3]]), loc, np.asarray(ry, dtype=np.float64).reshape(-1)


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


# ---------------------------------------------------------------------------------------------- labelling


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
    import re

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


def _split_dir(root: str | os.PathLike) -> Path:
    r = Path(root)
    if (r / "label_2").is_dir():
        return r
    if (r / "training" / "label_2").is_dir():
        return r / "training"
    raise ValueError(f"{r}: no label_2 folder here or in {r / 'training'} (the KITTI object layout)")


def frame_ids(root: str | os.PathLike) -> list[str]:
    """The frame ids (label file stems) of a KITTI root, sorted; ``ValueError`` if a frame has no calib."""
    split = _split_dir(root)
    ids = sorted(p.stem for p in (split / "label_2").glob("*.txt"))
    missing = [i for i in ids if not (split / "calib" / f"{i}.txt").is_file()]
    if missing:
        raise ValueError(f"{split / 'calib'}: no calibration for frame(s) {missing[:5]}{' ...' if len(missing) > 5 else ''}")
    return ids


def label_paths(root: str | os.PathLike, frame: str) -> tuple[Path, Path]:
    """``(label_2 path, calib path)`` of one frame of a KITTI root."""
    split = _split_dir(root)
    return split / "label_2" / f"{frame}.txt", split / "calib" / f"{frame}.txt"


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
