"""The one box convention of simvis, and everything derived from it.

A box is a row ``[x, y, z, dx, dy, dz, heading]`` (OpenPCDet's convention):

* ``x, y, z`` -- the centre of the box (z is the *centre*, not the bottom), metres;
* ``dx, dy, dz`` -- full sizes: ``dx`` along the heading, ``dy`` across it, ``dz`` vertical, metres;
* ``heading`` -- rotation about +z, radians, counter-clockwise seen from above, 0 along +x.

Boxes are expressed in the ego frame: origin on the ground below the sensor, x forward, y left, z up.
Corners, faces, edges and validation live here and nowhere else.

Corner order (``box_corners``): bottom ring counter-clockwise seen from above, then the top ring above it::

        7 -------- 6          z
       /|         /|          |  y
      4 -------- 5 |          | /
      | 3 -------|-2          |/____ x (heading)
      |/         |/
      0 -------- 1
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

BOX_DIM = 7
"""Number of columns of a box row."""

BOX_COLUMNS = ("x", "y", "z", "dx", "dy", "dz", "heading")

#: Largest coordinate or size accepted, metres: far beyond any sensor range, well before solid angles underflow.
MAX_EXTENT = 1e8

#: Smallest size accepted, relative to a box's distance scale ``max(1 m, |x|, |y|, |z|)``: a size at the rounding
#: of the centre coordinates (or a denormal) gives corners that coincide, hence no cone.
MIN_REL_SIZE = 1e-12

#: Relative tolerance of "on a face plane": a sensor this close to a box's surface is treated as touching it.
_SURFACE_TOL = 1e-12

#: Corner signs in units of the half sizes, in the corner order documented above.
CORNER_SIGNS = np.array(
    [
        [-1, -1, -1],
        [1, -1, -1],
        [1, 1, -1],
        [-1, 1, -1],
        [-1, -1, 1],
        [1, -1, 1],
        [1, 1, 1],
        [-1, 1, 1],
    ],
    dtype=np.float64,
)

#: Faces as corner indices, counter-clockwise seen from outside (right-hand rule gives the outward normal).
#: Order: -x (back), +x (front), -y (right), +y (left), -z (bottom), +z (top).
FACES = np.array(
    [
        [3, 0, 4, 7],
        [1, 2, 6, 5],
        [0, 1, 5, 4],
        [2, 3, 7, 6],
        [0, 3, 2, 1],
        [4, 5, 6, 7],
    ],
    dtype=np.intp,
)

#: Outward face normals in the box's local frame, same order as ``FACES``.
FACE_NORMALS_LOCAL = np.array(
    [[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]], dtype=np.float64
)

#: The 12 edges as corner index pairs, and the two faces (indices into ``FACES``) that share each edge.
EDGES = np.array(
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]],
    dtype=np.intp,
)
EDGE_FACES = np.array(
    [[2, 4], [1, 4], [3, 4], [0, 4], [2, 5], [1, 5], [3, 5], [0, 5], [0, 2], [1, 2], [1, 3], [0, 3]],
    dtype=np.intp,
)


def _as_real_array(values: ArrayLike, name: str) -> NDArray[np.float64]:
    """``values`` as float64, refusing what ``np.asarray(..., float)`` would silently change: complex numbers
    (cut to their real part), masked entries (their mask lost), booleans and non-numbers."""
    if np.ma.isMaskedArray(values):
        mask = np.ma.getmaskarray(values)
        if mask.any():
            where = tuple(int(i) for i in np.argwhere(mask)[0])
            raise ValueError(f"{name}: entry {where} is masked; fill or drop masked entries before calling")
        values = np.ma.getdata(values)
    try:
        raw = np.asarray(values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: cannot be read as an array of numbers ({exc})") from None
    if raw.dtype.kind == "c" or (raw.dtype == object and any(isinstance(v, complex) for v in raw.ravel())):
        raise ValueError(f"{name}: complex numbers are not coordinates (got dtype {raw.dtype})")
    if raw.dtype.kind == "b":
        raise ValueError(f"{name}: booleans are not coordinates")
    try:
        return np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: cannot be read as an array of numbers ({exc})") from None


def validate_boxes(boxes: ArrayLike, name: str = "boxes") -> NDArray[np.float64]:
    """Check and convert boxes to a float64 array of shape (N, 7).

    Parameters
    ----------
    boxes : array_like, shape (N, 7)
        Rows ``[x, y, z, dx, dy, dz, heading]``. ``[]`` and shape (0, 7) mean no boxes.
    name : str
        What to call the input in error messages.

    Returns
    -------
    ndarray of float64, shape (N, 7)

    Raises
    ------
    ValueError
        Naming the offending row and column: a wrong shape (also empty ones such as (3, 0) or (0, 7, 3)),
        complex, masked or boolean input, a NaN or infinite value, a coordinate beyond ``MAX_EXTENT``, or a size
        that is not at least ``MIN_REL_SIZE`` times the box's distance scale ``max(1, |x|, |y|, |z|)`` (sizes
        at or below rounding of the centre, denormals included, have no cone to speak of).

    Examples
    --------
    >>> validate_boxes([[10, 0, 0.75, 4.5, 1.9, 1.5, 0]]).shape
    (1, 7)
    >>> validate_boxes([[10, 0, 0.75, 4.5, 0, 1.5, 0]])
    Traceback (most recent call last):
    ...
    ValueError: boxes row 0: size 'dy' is 0.0 (must be at least 1e-12 x max(1, |centre|) = 1e-11 m)
    """
    arr = _as_real_array(boxes, name)
    if arr.size == 0:
        if arr.shape in ((0,), (0, BOX_DIM)):
            return np.zeros((0, BOX_DIM))
        raise ValueError(f"{name}: expected shape (N, {BOX_DIM}), got the empty shape {arr.shape}")
    if arr.ndim == 1 and arr.shape[0] == BOX_DIM:
        raise ValueError(
            f"{name}: expected shape (N, {BOX_DIM}), got a single row of shape {arr.shape}; "
            "wrap it as [box]"
        )
    if arr.ndim != 2 or arr.shape[1] != BOX_DIM:
        raise ValueError(
            f"{name}: expected shape (N, {BOX_DIM}) with columns {list(BOX_COLUMNS)}, got {arr.shape}"
        )
    bad = ~np.isfinite(arr)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise ValueError(
            f"{name} row {row}: column {BOX_COLUMNS[col]!r} is {arr[row, col]} (must be finite)"
        )
    far = np.abs(arr[:, :6]) > MAX_EXTENT
    if far.any():
        row, col = np.argwhere(far)[0]
        raise ValueError(
            f"{name} row {row}: column {BOX_COLUMNS[col]!r} is {arr[row, col]} (beyond {MAX_EXTENT:.0e} m, where "
            "solid angles underflow)"
        )
    sizes = arr[:, 3:6]
    least = MIN_REL_SIZE * np.maximum(1.0, np.abs(arr[:, :3]).max(axis=1))
    small = ~(sizes >= least[:, None])
    if small.any():
        row, col = np.argwhere(small)[0]
        raise ValueError(
            f"{name} row {row}: size {BOX_COLUMNS[3 + col]!r} is {sizes[row, col]} (must be at least "
            f"{MIN_REL_SIZE:g} x max(1, |centre|) = {least[row]:g} m)"
        )
    return arr


def validate_origin(origin: ArrayLike, name: str = "origin") -> NDArray[np.float64]:
    """Check a sensor position: three finite real numbers (metres, ego frame); a ``ValueError`` otherwise."""
    o = _as_real_array(origin, name)
    if o.shape != (3,):
        raise ValueError(f"{name}: expected 3 coordinates (x, y, z), got shape {o.shape}")
    if not np.isfinite(o).all():
        raise ValueError(f"{name}: {o.tolist()} must be finite")
    if (np.abs(o) > MAX_EXTENT).any():
        raise ValueError(f"{name}: {o.tolist()} lies beyond {MAX_EXTENT:.0e} m")
    return o


def wrap_angle(angle: ArrayLike) -> NDArray[np.float64] | float:
    """Angles wrapped to the interval (-pi, pi], radians: the one angle wrapping of simvis.

    Parameters
    ----------
    angle : array_like
        Angles in radians, any shape.

    Returns
    -------
    ndarray or float
        ``angle + 2 pi k`` for the integer ``k`` that puts it in (-pi, pi]; same shape (a float for a scalar).
        ``-pi`` maps to ``pi``.

    Examples
    --------
    >>> import numpy as np
    >>> wrap_angle(3 * np.pi / 2)
    -1.5707963267948966
    >>> wrap_angle([-np.pi, np.pi, 0.0, 7.0])
    array([3.14159265, 3.14159265, 0.        , 0.71681469])
    """
    a = np.asarray(angle, dtype=np.float64)
    w = np.remainder(a + np.pi, 2.0 * np.pi) - np.pi  # [-pi, pi)
    w = np.where(w <= -np.pi, w + 2.0 * np.pi, w)
    return float(w) if w.ndim == 0 else w


def rotation_z(heading: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrices about +z, shape (..., 3, 3); columns are the box's local x, y, z axes."""
    h = np.asarray(heading, dtype=np.float64)
    c, s = np.cos(h), np.sin(h)
    zero, one = np.zeros_like(h), np.ones_like(h)
    return np.stack(
        [np.stack([c, -s, zero], -1), np.stack([s, c, zero], -1), np.stack([zero, zero, one], -1)], -2
    )


def box_corners(boxes: ArrayLike) -> NDArray[np.float64]:
    """Corners of each box, shape (N, 8, 3), in the order documented in the module docstring."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, BOX_DIM)
    local = CORNER_SIGNS[None] * (0.5 * b[:, None, 3:6])  # (N, 8, 3)
    c, s = np.cos(b[:, 6:7]), np.sin(b[:, 6:7])
    x = c * local[..., 0] - s * local[..., 1] + b[:, 0:1]
    y = s * local[..., 0] + c * local[..., 1] + b[:, 1:2]
    return np.stack([x, y, local[..., 2] + b[:, 2:3]], axis=-1)


def bev_corners(boxes: ArrayLike) -> NDArray[np.float64]:
    """Footprint corners in the xy plane, shape (N, 4, 2), counter-clockwise seen from above."""
    return box_corners(boxes)[:, :4, :2]


def face_normals(boxes: NDArray[np.float64]) -> NDArray[np.float64]:
    """Outward unit normals of the 6 faces, shape (N, 6, 3), in ``FACES`` order."""
    return np.einsum("nij,fj->nfi", rotation_z(boxes[:, 6]), FACE_NORMALS_LOCAL)


def front_faces(boxes: NDArray[np.float64], origin: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Which faces face the origin, shape (N, 6) in ``FACES`` order: the origin lies strictly outside the
    face's plane (a face seen edge-on counts as a back face). ``origin`` is (3,) or one per box (N, 3)."""
    if np.ndim(origin) == 2:  # one origin per box (frames labelled together)
        rel = origin - boxes[:, :3]
        c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
        o = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], -1)
    else:
        o = to_local(origin[None], boxes)[:, 0]  # (N, 3)
    # a face whose plane passes within rounding of the origin is edge-on: it hides nothing, and counting it as
    # front (sin(pi) = 1.2e-16 can put the origin 1 ulp beyond it) would give a cone of coplanar corners
    half = 0.5 * boxes[:, 3:6] * (1.0 + _SURFACE_TOL) + _SURFACE_TOL * np.abs(boxes[:, :3]).max(axis=1, keepdims=True)
    return np.stack(
        [o[:, 0] < -half[:, 0], o[:, 0] > half[:, 0], o[:, 1] < -half[:, 1], o[:, 1] > half[:, 1],
         o[:, 2] < -half[:, 2], o[:, 2] > half[:, 2]],
        axis=1,
    )


def to_local(points: ArrayLike, boxes: ArrayLike) -> NDArray[np.float64]:
    """Points expressed in each box's local frame: centre at 0, x along the heading, y across, z up.

    The one rotation into a box frame (raycasts, lidar and the front-face test use it).

    Parameters
    ----------
    points : array_like, shape (..., 3)
        Points in the boxes' frame, metres.
    boxes : array_like, shape (N, 7)
        Boxes ``[x, y, z, dx, dy, dz, heading]`` (not validated here: a hot path; see ``validate_boxes``).

    Returns
    -------
    ndarray, shape (N, ..., 3)
        One leading axis per box: ``out[n, ...]`` is ``points`` in box ``n``'s frame.

    Examples
    --------
    >>> import numpy as np
    >>> box = np.array([[10.0, 0.0, 1.0, 4.0, 2.0, 1.5, np.pi / 2]])
    >>> np.round(to_local([[10.0, 1.0, 1.0], [0.0, 0.0, 0.0]], box), 12) + 0.0
    array([[[ 1.,  0.,  0.],
            [ 0., 10., -1.]]])
    """
    p = np.asarray(points, dtype=np.float64)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, BOX_DIM)
    rel = p[None] - boxes.reshape((-1,) + (1,) * (p.ndim - 1) + (BOX_DIM,))[..., :3]
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    shape = (-1,) + (1,) * (p.ndim - 1)
    c, s = c.reshape(shape), s.reshape(shape)
    x = c * rel[..., 0] + s * rel[..., 1]
    y = -s * rel[..., 0] + c * rel[..., 1]
    return np.stack([x, y, rel[..., 2]], -1)


def points_in_boxes(points: ArrayLike, boxes: ArrayLike) -> NDArray[np.bool_]:
    """Whether each point lies inside (or on) each box, shape (N_boxes, N_points)."""
    b = validate_boxes(boxes)
    local = to_local(np.asarray(points, dtype=np.float64).reshape(-1, 3), b)
    return (np.abs(local) <= 0.5 * b[:, None, 3:6]).all(-1)


def contains_origin(boxes: NDArray[np.float64], origin: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Which boxes contain the sensor position, or touch it within rounding, shape (N,).

    The test of ``check_origin_outside`` and of ``simvis.visibility``'s ``contains_sensor`` policy: a box
    contains the origin when none of its faces faces it (the tolerance of ``front_faces``), so a box 1 ulp
    away from the sensor counts as containing it.

    Examples
    --------
    >>> import numpy as np
    >>> contains_origin(np.array([[0.0, 0, 0.75, 4.5, 1.9, 1.5, 0], [10, 0, 0.75, 4.5, 1.9, 1.5, 0]]),
    ...                 np.array([0.0, 0.0, 1.0]))
    array([ True, False])
    """
    if len(boxes) == 0:
        return np.zeros(0, dtype=bool)
    return ~front_faces(boxes, origin).any(axis=1)


def check_origin_outside(boxes: NDArray[np.float64], origin: NDArray[np.float64], name: str = "boxes") -> None:
    """Raise ``ValueError`` naming the first box that contains the origin (its cone would be the whole sphere)."""
    inside = contains_origin(boxes, origin)
    if inside.any():
        row = int(np.flatnonzero(inside)[0])
        raise ValueError(
            f"{name} row {row}: the origin {origin.tolist()} lies inside (or on the surface of) this box; leave "
            "the ego's own box out of the scene, or choose a policy with contains_sensor="
        )
