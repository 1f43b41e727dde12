"""Plain ray against box intersection (the slab test), every ray against every box.

This is the simple, general reference: no culling, any ray directions. ``simvis.lidar`` uses a much faster
formulation for a rotating lidar and is checked against this one.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from simvis.boxes import to_local, validate_boxes, validate_origin

__all__ = ["ray_box_entry", "rotate_to_local", "slab_bounds", "slab_interval"]


def slab_interval(
    num_lo: ArrayLike, num_hi: ArrayLike, denom: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The ray parameters ``(t_lo, t_hi)`` over which a ray is inside one slab ``lo <= o + t d <= hi``.

    Parameters
    ----------
    num_lo, num_hi : array_like
        ``lo - o`` and ``hi - o``: the slab's bounds relative to the ray's start, along the slab's axis.
    denom : array_like
        ``d``: the ray direction's component along that axis (all three broadcast together).

    Returns
    -------
    t_lo, t_hi : ndarray
        The interval ``t_lo <= t <= t_hi`` (empty where ``t_lo > t_hi``). A ray parallel to the slab
        (``d == 0``) is inside it for every ``t`` if ``lo <= o <= hi`` -- *including* a ray lying in one of
        the slab's bounding planes, so that a ray along the face shared by two touching boxes hits them
        (boxes are closed) -- and for no ``t`` otherwise.

    Examples
    --------
    >>> [float(t) for t in slab_interval(-1.0, 1.0, 0.5)]
    [-2.0, 2.0]
    >>> [float(t) for t in slab_interval(0.0, 2.0, 0.0)]  # a ray in the slab's lower plane
    [-inf, inf]
    >>> [float(t) for t in slab_interval(1.0, 2.0, 0.0)]  # parallel, outside
    [inf, -inf]
    """
    lo, hi, d = np.asarray(num_lo, dtype=np.float64), np.asarray(num_hi, dtype=np.float64), np.asarray(denom)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = lo / d, hi / d
    t_lo, t_hi = np.fmin(t1, t2), np.fmax(t1, t2)
    parallel = d == 0
    if np.any(parallel):  # 0 / 0 is NaN on a bounding plane; decide "inside" without dividing
        inside = (lo <= 0) & (hi >= 0)
        t_lo = np.where(parallel, np.where(inside, -np.inf, np.inf), t_lo)
        t_hi = np.where(parallel, np.where(inside, np.inf, -np.inf), t_hi)
    return t_lo, t_hi


def slab_bounds(origin: ArrayLike, boxes: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Each box's three slabs relative to ``origin``, in the box's frame: ``(lo - o, hi - o)``, each (M, 3).

    x and y: ``-+half size - origin_local`` (``simvis.boxes.to_local``); z, which the heading does not rotate:
    ``(bottom or top) - origin z``, the arithmetic of ``simvis.lidar``'s fast path, so that the brute force and
    the fast path decide alike whether a level ray lies in a bottom or top plane (1 ulp decides it).

    >>> lo, hi = slab_bounds([0.0, 0.0, 1.5], [[10.0, 0.0, 2.0, 4.0, 2.0, 1.0, 0.0]])
    >>> lo.tolist(), hi.tolist()
    ([[8.0, -1.0, 0.0]], [[12.0, 1.0, 1.0]])
    """
    o = np.asarray(origin, dtype=np.float64)
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    o_local = to_local(o, b)
    half = 0.5 * b[:, 3:6]
    lo, hi = -half - o_local, half - o_local
    lo[:, 2] = b[:, 2] - half[:, 2] - o[2]
    hi[:, 2] = b[:, 2] + half[:, 2] - o[2]
    return lo, hi


def rotate_to_local(vectors: ArrayLike, boxes: ArrayLike) -> NDArray[np.float64]:
    """Directions (free vectors, not points) in each box's frame, shape (N, ..., 3).

    ``simvis.boxes.to_local`` without the translation: the same rotation, applied to boxes moved to the origin.

    Examples
    --------
    >>> box = np.array([[5.0, 5.0, 1.0, 4.0, 2.0, 1.5, np.pi / 2]])
    >>> np.round(rotate_to_local([[0.0, 1.0, 0.0]], box), 12) + 0.0
    array([[[1., 0., 0.]]])
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    return to_local(vectors, np.concatenate([np.zeros((len(b), 3)), b[:, 3:]], axis=1))


def ray_box_entry(
    origin: ArrayLike, dirs: ArrayLike, boxes: ArrayLike, *, chunk: int = 8192
) -> NDArray[np.float64]:
    """Entry distance of each ray into each box, shape (R, M); ``inf`` where the ray misses the box.

    Parameters
    ----------
    origin : (3,) the common start point of the rays, metres (ego frame).
    dirs : (R, 3) ray directions. The result is the ray parameter ``t`` of the entry point
        ``origin + t * dir``, so with unit directions it is a distance in metres. Zero rows are rejected.
    boxes : (M, 7) boxes ``[x, y, z, dx, dy, dz, heading]`` (see ``simvis.boxes``).
    chunk : rays processed at once (bounds the memory to about ``chunk * M * 100`` bytes).

    Only hits at ``t >= 0`` count (a box behind the origin is missed). A ray starting inside a box gets 0.
    Boxes are closed: a ray that lies exactly in a face plane and crosses the face hits it (see
    ``slab_interval``), so a ray along the face shared by two touching boxes does not pass between them. A ray
    that only grazes an edge at rounding distance may count as hit or missed.

    Examples
    --------
    >>> ray_box_entry([0.0, 0.0, 0.0], [[1.0, 0.0, 0.0]], [[10.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]])
    array([[9.]])
    """
    o = validate_origin(origin)
    b = validate_boxes(boxes)
    try:
        d = np.asarray(dirs, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"dirs: cannot be read as an array of numbers ({exc})") from None
    if d.ndim != 2 or d.shape[1] != 3:
        raise ValueError(f"dirs: expected shape (R, 3), got {d.shape}")
    bad = ~np.isfinite(d).all(1)
    if bad.any():
        raise ValueError(f"dirs row {int(np.flatnonzero(bad)[0])}: must be finite")
    zero = ~(d != 0).any(1)
    if zero.any():
        raise ValueError(f"dirs row {int(np.flatnonzero(zero)[0])}: is the zero vector")
    if int(chunk) < 1:
        raise ValueError(f"chunk: must be >= 1, got {chunk}")
    out = np.full((len(d), len(b)), np.inf)
    if len(b) == 0 or len(d) == 0:
        return out
    lo_num, hi_num = slab_bounds(o, b)  # (M, 3) each
    for start in range(0, len(d), int(chunk)):
        dc = d[start : start + int(chunk)]
        dl = rotate_to_local(dc, b).transpose(1, 0, 2)  # (r, M, 3) directions in each box's frame
        t_lo, t_hi = slab_interval(lo_num[None], hi_num[None], dl)
        t_near = t_lo.max(axis=-1)
        t_far = t_hi.min(axis=-1)
        hit = (t_near <= t_far) & (t_far >= 0)
        out[start : start + len(dc)] = np.where(hit, np.maximum(t_near, 0.0), np.inf)
    return out
