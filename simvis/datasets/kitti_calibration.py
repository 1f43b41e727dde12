"""KITTI's calibration files and the boxes of its labels in the velodyne frame.

A **calib** file (``<root>/training/calib/000000.txt``) has lines ``KEY: numbers``: ``P0`` ... ``P3`` (3 x 4
projections), ``R0_rect`` (3 x 3), ``Tr_velo_to_cam`` and ``Tr_imu_to_velo`` (3 x 4, row-major). A velodyne point
``p`` is at ``R0_rect @ (Tr_velo_to_cam @ [p, 1])`` in the rectified camera frame.

Conversion to simvis boxes ``[x, y, z, dx, dy, dz, heading]`` in the velodyne frame (sensor at the origin, x
forward, y left, z up): the box centre is the bottom centre raised by ``h / 2`` along the camera's up axis
(``-y``), mapped through the inverse of ``R0_rect @ Tr_velo_to_cam``; ``dx, dy, dz = l, w, h``; the heading is
the velodyne-frame azimuth of the box's length axis ``(cos ry, 0, -sin ry)``. For a calibration whose camera
axes are exactly the velodyne's (permuted) this is OpenPCDet's ``boxes3d_kitti_camera_to_lidar``
(``z += h / 2`` after the transform and ``heading = -(ry + pi / 2)``); for KITTI's real calibrations (the axes
tilted by about half a degree to a degree) the two differ by about 1 cm per metre of box height (OpenPCDet raises
the centre along the velodyne's z, KITTI's boxes stand along the camera's -y) and ~0.01 rad in heading; this
one is the exact rigid transform of the centre.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from simvis.boxes import wrap_angle
from simvis.outputs import read_text_file

from .kitti_frames import file_line

__all__ = ["ROTATION_TOL", "KittiCalib", "camera_to_velodyne", "read_calib", "velodyne_to_camera", "write_calib"]

# the calibration keys, their shapes, and the alternative spellings of KITTI's raw / tracking files
_CALIB_SHAPES = {
    "P0": (3, 4), "P1": (3, 4), "P2": (3, 4), "P3": (3, 4),
    "R0_rect": (3, 3), "Tr_velo_to_cam": (3, 4), "Tr_imu_to_velo": (3, 4),
}
_CALIB_ALIASES = {"R_rect": "R0_rect", "Tr_velo_cam": "Tr_velo_to_cam", "Tr_imu_velo": "Tr_imu_to_velo"}
_REQUIRED = ("R0_rect", "Tr_velo_to_cam")
#: Largest deviation from orthonormality accepted in a calibration's rotations (KITTI prints 7 digits).
ROTATION_TOL = 1e-3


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
            raise ValueError(f"{file_line(p, lineno)}: expected 'KEY: numbers', got {line[:60]!r}")
        values = []
        for tok in rest.split():
            try:
                v = float(tok)
            except ValueError:
                raise ValueError(f"{file_line(p, lineno)}: {key}: {tok!r} is not a number") from None
            if not math.isfinite(v):
                raise ValueError(f"{file_line(p, lineno)}: {key}: {tok!r} is not finite")
            values.append(v)
        if key in found:
            raise ValueError(f"{file_line(p, lineno)}: {key} given twice (first on line {found[key][1]})")
        shape = _CALIB_SHAPES.get(key)
        if shape is not None and len(values) != shape[0] * shape[1]:
            raise ValueError(
                f"{file_line(p, lineno)}: {key} has {len(values)} numbers, expected {shape[0] * shape[1]} "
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
            _check_rotation(m[:, :3], key, file_line(p, lineno))
    for key in ("P0", "P1", "P2", "P3"):
        if key in found:
            m, lineno = found[key]
            if not (m[0, 0] > 0 and m[1, 1] > 0 and np.allclose(m[2, :3], [0.0, 0.0, 1.0], atol=ROTATION_TOL)):
                raise ValueError(
                    f"{file_line(p, lineno)}: {key} is not a rectified camera projection (fx, fy > 0 and a last row "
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
