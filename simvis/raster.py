"""Raster visibility: a z-buffer over an azimuth x elevation grid with exact per-pixel solid angles.

This is the cross-check of the exact method and what a user would otherwise write. Each target is scanned over
the pixels of its bounding cone only (conservative near the poles and across the azimuth seam); a pixel belongs
to the target when its centre ray hits it, and is visible when no other box is entered first along that ray
(``ordering="depth"``) or no box with a nearer centre is hit at all (``ordering="center"``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .boxes import EDGES, box_corners, wrap_angle
from .raycast import ray_box_entry

_CHUNK = 1 << 20


def _pixel_windows(boxes: NDArray[np.float64], origin: NDArray[np.float64], pad: float):
    """Conservative azimuth/elevation windows (radians) of each box: ``(az_centre, az_half, el_lo, el_hi)``.

    The box's outline is its 12 edges, sampled densely in 3D (their images are great-circle arcs, so the
    extremes of the samples miss the true extremes by far less than ``pad``). A box that a vertical ray from
    the origin hits contains a pole: every azimuth, elevation up to +-90 degrees.
    """
    corners = box_corners(boxes) - origin  # (N, 8, 3)
    t = np.linspace(0.0, 1.0, 65)[None, None, :, None]
    pts = corners[:, EDGES[:, 0], None] * (1 - t) + corners[:, EDGES[:, 1], None] * t  # (N, 12, 65, 3)
    pts = pts.reshape(len(boxes), -1, 3)
    el = np.arctan2(pts[..., 2], np.hypot(pts[..., 0], pts[..., 1]))
    centre = boxes[:, :3] - origin
    az_c = np.arctan2(centre[:, 1], centre[:, 0])
    daz = wrap_angle(np.arctan2(pts[..., 1], pts[..., 0]) - az_c[:, None])
    az_half = np.abs(daz).max(axis=1) + pad
    el_lo, el_hi = el.min(axis=1) - pad, el.max(axis=1) + pad
    up = np.isfinite(ray_box_entry(origin, np.array([[0.0, 0, 1]]), boxes)[0])
    down = np.isfinite(ray_box_entry(origin, np.array([[0.0, 0, -1]]), boxes)[0])
    el_hi = np.where(up, np.pi / 2, el_hi)
    el_lo = np.where(down, -np.pi / 2, el_lo)
    az_half = np.where(up | down | (az_half >= np.pi), np.pi, az_half)
    return az_c, az_half, np.maximum(el_lo, -np.pi / 2), np.minimum(el_hi, np.pi / 2)


def raster_visibility(
    allb: NDArray[np.float64],
    origin: NDArray[np.float64],
    n_targets: int,
    *,
    ordering: str = "depth",
    resolution_deg: float = 0.1,
) -> NDArray[np.float64]:
    """Raster visibility of the first ``n_targets`` rows of ``allb`` (the rest are occluders only).

    A z-buffer kept sparse: every box lists the pixels of its bounding cone that its centre rays hit, with the
    entry depth (``"depth"``) or its centre distance (``"center"``) as key; per pixel the smallest key wins.
    Each pixel carries its exact solid angle ``d_az * (sin el_top - sin el_bottom)``.
    """
    res = np.deg2rad(resolution_deg)
    n_az = int(np.ceil(2 * np.pi / res))
    n_el = int(np.ceil(np.pi / res))
    az_step, el_step = 2 * np.pi / n_az, np.pi / n_el
    el_edges = -np.pi / 2 + el_step * np.arange(n_el + 1)
    pix_sa_row = az_step * np.diff(np.sin(el_edges))  # exact solid angle of a pixel in each row
    az_c, az_half, el_lo, el_hi = _pixel_windows(allb, origin, pad=2 * res)
    dist = np.linalg.norm(allb[:, :3] - origin, axis=1)

    pixels, keys, owner = [], [], []
    for i in range(len(allb)):
        r0 = max(int(np.floor((el_lo[i] + np.pi / 2) / el_step)), 0)
        r1 = min(int(np.ceil((el_hi[i] + np.pi / 2) / el_step)), n_el)
        if az_half[i] >= np.pi:
            cols = np.arange(n_az)  # around a pole: every azimuth
        else:
            c0 = int(np.floor((az_c[i] - az_half[i] + np.pi) / az_step))
            c1 = int(np.ceil((az_c[i] + az_half[i] + np.pi) / az_step))
            cols = np.arange(c0, c1) % n_az  # wraps across the seam at +-180 deg
        rows = np.arange(r0, r1)
        for s in range(0, len(rows), max(1, _CHUNK // max(len(cols), 1))):
            rr = np.repeat(rows[s : s + max(1, _CHUNK // max(len(cols), 1))], len(cols))
            cc = np.tile(cols, len(rr) // len(cols))
            el = -np.pi / 2 + (rr + 0.5) * el_step
            az = -np.pi + (cc + 0.5) * az_step
            d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)
            t = ray_box_entry(origin, d, allb[i : i + 1])[:, 0]
            hit = np.isfinite(t)
            pixels.append(rr[hit].astype(np.int64) * n_az + cc[hit])
            keys.append(t[hit] if ordering == "depth" else np.full(hit.sum(), dist[i]))
            owner.append(np.full(hit.sum(), i, dtype=np.int64))
    pixels, keys, owner = np.concatenate(pixels), np.concatenate(keys), np.concatenate(owner)
    sa = pix_sa_row[pixels // n_az]
    total = np.bincount(owner, weights=sa, minlength=len(allb))
    srt = np.lexsort((owner, keys, pixels))  # per pixel: smallest key first (ties: lower row)
    first = np.r_[True, pixels[srt][1:] != pixels[srt][:-1]]
    win = srt[first]
    seen = np.bincount(owner[win], weights=sa[win], minlength=len(allb))
    out = np.where(total > 0, seen / np.where(total > 0, total, 1.0), 1.0)[:n_targets]
    return np.clip(out, 0.0, 1.0)
