"""Plain ray against box intersection (the slab test), every ray against every box.

This is the simple, general reference: no culling, any ray directions. ``simvis.lidar`` uses a much faster
formulation for a rotating lidar and is checked against this one.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from simvis.boxes import validate_boxes, validate_origin

__all__ = ["ray_box_entry"]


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
    A ray that only grazes an edge or lies in a face plane may count as hit or missed.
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
    c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
    rel = o[None] - b[:, :3]  # (M, 3)
    o_local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], -1)
    half = 0.5 * b[:, 3:6]
    lo_num = -half - o_local  # (M, 3)
    hi_num = half - o_local
    for start in range(0, len(d), int(chunk)):
        dc = d[start : start + int(chunk)]
        dl = np.stack(
            [
                dc[:, None, 0] * c[None] + dc[:, None, 1] * s[None],
                -dc[:, None, 0] * s[None] + dc[:, None, 1] * c[None],
                np.broadcast_to(dc[:, None, 2], (len(dc), len(b))),
            ],
            -1,
        )  # (r, M, 3) directions in each box's frame
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / dl
            t1 = lo_num[None] * inv
            t2 = hi_num[None] * inv
        # fmin/fmax ignore the NaN of 0 * inf (a ray lying in a slab's boundary plane)
        t_near = np.fmax.reduce(np.fmin(t1, t2), axis=-1)
        t_far = np.fmin.reduce(np.fmax(t1, t2), axis=-1)
        hit = (t_near <= t_far) & (t_far >= 0)
        out[start : start + len(dc)] = np.where(hit, np.maximum(t_near, 0.0), np.inf)
    return out
