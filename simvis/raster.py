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


#: Most pixels the z-buffer may scan over all boxes' windows (about 20 bytes each while it runs): finer
#: resolutions or boxes very near the sensor are refused with a ``ValueError`` instead of exhausting memory.
MAX_PIXELS = 40_000_000

#: A box whose centre rays hit fewer pixels than this is resampled on a ``SUBPIXEL_GRID`` x ``SUBPIXEL_GRID``
#: grid of rays over its own angular window (else a box smaller than a pixel would be missed, or scored 1).
MIN_PIXELS = 64
SUBPIXEL_GRID = 32

#: Relative tolerance of a tie in entry depth: tied boxes are all visible along that ray (the exact method's
#: tie rule, and the Monte Carlo reference's).
TIE_RTOL = 1e-9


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
    entry depth (``"depth"``) or its centre distance (``"center"``) as key; per pixel the smallest key wins,
    and keys within ``TIE_RTOL`` of it tie (all visible). Each pixel carries its exact solid angle
    ``d_az * (sin el_top - sin el_bottom)``. Boxes hitting fewer than ``MIN_PIXELS`` pixels are resampled on
    a finer grid of their own; more than ``MAX_PIXELS`` pixels in all raise ``ValueError``.
    """
    res = np.deg2rad(resolution_deg)
    n_az = int(np.ceil(2 * np.pi / res))
    n_el = int(np.ceil(np.pi / res))
    az_step, el_step = 2 * np.pi / n_az, np.pi / n_el
    el_edges = -np.pi / 2 + el_step * np.arange(n_el + 1)
    pix_sa_row = az_step * np.diff(np.sin(el_edges))  # exact solid angle of a pixel in each row
    az_c, az_half, el_lo, el_hi = _pixel_windows(allb, origin, pad=2 * res)
    dist = np.linalg.norm(allb[:, :3] - origin, axis=1)

    r0 = np.maximum(np.floor((el_lo + np.pi / 2) / el_step).astype(np.int64), 0)
    r1 = np.minimum(np.ceil((el_hi + np.pi / 2) / el_step).astype(np.int64), n_el)
    c0 = np.floor((az_c - az_half + np.pi) / az_step).astype(np.int64)
    c1 = np.ceil((az_c + az_half + np.pi) / az_step).astype(np.int64)
    n_cols = np.where(az_half >= np.pi, n_az, np.minimum(c1 - c0, n_az))
    window = np.maximum(r1 - r0, 0) * n_cols
    if window.sum() > MAX_PIXELS:
        big = int(np.argmax(window))
        raise ValueError(
            f"resolution_deg: {resolution_deg} deg needs {int(window.sum()):,} pixels (more than MAX_PIXELS = "
            f"{MAX_PIXELS:,}); row {big} alone spans {int(window[big]):,} (it is {dist[big]:.3g} m from the "
            "sensor); use a coarser resolution_deg or method='exact'"
        )

    pixels, keys, owner = [], [], []
    for i in range(len(allb)):
        if az_half[i] >= np.pi:
            cols = np.arange(n_az)  # around a pole: every azimuth
        else:
            cols = np.arange(c0[i], c0[i] + n_cols[i]) % n_az  # wraps across the seam at +-180 deg
        rows = np.arange(r0[i], r1[i])
        step = max(1, _CHUNK // max(len(cols), 1))
        for s in range(0, len(rows), step):
            rr = np.repeat(rows[s : s + step], len(cols))
            cc = np.tile(cols, len(rr) // len(cols))
            el = -np.pi / 2 + (rr + 0.5) * el_step
            az = -np.pi + (cc + 0.5) * az_step
            d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)
            t = ray_box_entry(origin, d, allb[i : i + 1])[:, 0]
            hit = np.isfinite(t)
            pixels.append(rr[hit].astype(np.int64) * n_az + cc[hit])
            keys.append(t[hit] if ordering == "depth" else np.full(hit.sum(), dist[i]))
            owner.append(np.full(hit.sum(), i, dtype=np.int32))
    pixels, keys, owner = np.concatenate(pixels), np.concatenate(keys), np.concatenate(owner)
    sa = pix_sa_row[pixels // n_az]
    total = np.bincount(owner, weights=sa, minlength=len(allb))
    seen = np.zeros(len(allb))
    if len(pixels):
        srt = np.lexsort((keys, pixels))  # per pixel: smallest key first
        ps, ks = pixels[srt], keys[srt]
        start = np.flatnonzero(np.r_[True, ps[1:] != ps[:-1]])
        nearest = np.repeat(ks[start], np.diff(np.r_[start, len(ps)]))
        win = srt[ks <= nearest * (1.0 + TIE_RTOL)]
        seen = np.bincount(owner[win], weights=sa[win], minlength=len(allb))
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(total > 0, seen / np.where(total > 0, total, 1.0), 1.0)[:n_targets]
    counts = np.bincount(owner, minlength=len(allb))[:n_targets]
    for i in np.flatnonzero(counts < MIN_PIXELS):
        out[i] = _subpixel_visibility(allb, origin, i, ordering, dist, (az_c, az_half, el_lo, el_hi), 2 * res)
    return np.clip(out, 0.0, 1.0)


def _subpixel_visibility(allb, origin, i, ordering, dist, windows, pad) -> float:
    """Visibility of box ``i`` from a ``SUBPIXEL_GRID`` square grid of rays over its own (unpadded) angular
    window, each weighted by its solid angle (``cos el``), against the boxes whose windows meet it."""
    az_c, az_half, el_lo, el_hi = windows
    a0, a1 = az_c[i] - (az_half[i] - pad), az_c[i] + (az_half[i] - pad)
    e0, e1 = max(el_lo[i] + pad, -np.pi / 2), min(el_hi[i] - pad, np.pi / 2)
    if az_half[i] >= np.pi:  # around a pole (not sub-pixel in practice): the whole azimuth range
        a0, a1 = -np.pi, np.pi
    g = (np.arange(SUBPIXEL_GRID) + 0.5) / SUBPIXEL_GRID
    az, el = np.meshgrid(a0 + (a1 - a0) * g, e0 + (e1 - e0) * g, indexing="ij")
    az, el = az.ravel(), el.ravel()
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)
    near = np.abs(wrap_angle(az_c - az_c[i])) <= az_half + az_half[i] + 1e-12
    near &= (el_lo <= e1 + 1e-12) & (el_hi >= e0 - 1e-12)
    near[i] = True
    cand = np.flatnonzero(near)
    t = ray_box_entry(origin, d, allb[cand])  # (rays, candidates)
    me = int(np.flatnonzero(cand == i)[0])
    own = np.isfinite(t[:, me])
    if not own.any():  # thinner than the grid: the centre ray decides
        d = allb[i, :3] - origin
        t = ray_box_entry(origin, (d / np.linalg.norm(d))[None], allb[cand])
        own = np.isfinite(t[:, me])
        if not own.any():
            return 1.0
        az = np.zeros(1)
        el = np.zeros(1)
    if ordering == "depth":
        first = own & (t[:, me] <= t.min(axis=1) * (1.0 + TIE_RTOL))
    else:
        nearer = dist[cand] < dist[i]
        first = own & ~np.isfinite(t[:, nearer]).any(axis=1)
    w = np.cos(el)
    return float((w * first).sum() / (w * own).sum())
