"""Raster visibility: a z-buffer over an azimuth x elevation grid with exact per-pixel solid angles.

This is the cross-check of the exact method and what a user would otherwise write. Each target is scanned over
the pixels of its bounding cone only (conservative near the poles and across the azimuth seam); a pixel belongs
to the target when its centre ray hits it, and is visible when no other box is entered first along that ray
(``ordering="depth"``) or no box with a nearer centre is hit at all (``ordering="center"``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .raycast import ray_box_entry

_CHUNK = 1 << 20


def _bounding_cones(boxes: NDArray[np.float64], origin: NDArray[np.float64]):
    rel = boxes[:, :3] - origin
    dist = np.linalg.norm(rel, axis=1)
    radius = 0.5 * np.linalg.norm(boxes[:, 3:6], axis=1)
    half = np.where(dist > radius, np.arcsin(np.clip(radius / np.maximum(dist, 1e-300), 0, 1)), np.pi)
    axis = rel / np.maximum(dist, 1e-300)[:, None]
    return axis, half


def raster_visibility(
    allb: NDArray[np.float64],
    origin: NDArray[np.float64],
    n_targets: int,
    *,
    ordering: str = "depth",
    resolution_deg: float = 0.1,
) -> NDArray[np.float64]:
    """Raster visibility of the first ``n_targets`` rows of ``allb`` (the rest are occluders only)."""
    res = np.deg2rad(resolution_deg)
    n_az = int(np.ceil(2 * np.pi / res))
    n_el = int(np.ceil(np.pi / res))
    az_step, el_step = 2 * np.pi / n_az, np.pi / n_el
    el_edges = -np.pi / 2 + el_step * np.arange(n_el + 1)
    pix_sa_row = az_step * np.diff(np.sin(el_edges))  # exact solid angle of a pixel in each row
    axis, half = _bounding_cones(allb, origin)
    el_c = np.arcsin(np.clip(axis[:, 2], -1, 1))
    az_c = np.arctan2(axis[:, 1], axis[:, 0])
    dist = np.linalg.norm(allb[:, :3] - origin, axis=1)
    cosang = np.clip(axis @ axis.T, -1, 1)
    overlap = np.arccos(cosang) < half[:, None] + half[None, :] + 2 * res

    vis = np.ones(n_targets)
    for i in range(n_targets):
        lo_el, hi_el = max(el_c[i] - half[i] - res, -np.pi / 2), min(el_c[i] + half[i] + res, np.pi / 2)
        rows = np.arange(
            max(int(np.floor((lo_el + np.pi / 2) / el_step)), 0), min(int(np.ceil((hi_el + np.pi / 2) / el_step)), n_el)
        )
        cos_el = np.cos(el_c[i])
        if half[i] >= np.pi / 2 or hi_el >= np.pi / 2 - 1e-12 or lo_el <= -np.pi / 2 + 1e-12:
            cols = np.arange(n_az)
        else:
            ratio = np.sin(half[i]) / max(cos_el, 1e-300)
            if ratio >= 1:
                cols = np.arange(n_az)
            else:
                w = np.arcsin(ratio) + res
                c0 = int(np.floor((az_c[i] - w + np.pi) / az_step))
                c1 = int(np.ceil((az_c[i] + w + np.pi) / az_step))
                cols = np.arange(c0, c1) % n_az  # wraps across the seam at +-180 deg
        others = np.flatnonzero(overlap[i])
        others = others[others != i]
        if ordering == "center":
            others = others[dist[others] < dist[i]]
        hit_sa = vis_sa = 0.0
        rr, cc = np.meshgrid(rows, cols, indexing="ij")
        rr, cc = rr.ravel(), cc.ravel()
        for s in range(0, len(rr), _CHUNK):
            r, c = rr[s : s + _CHUNK], cc[s : s + _CHUNK]
            el = -np.pi / 2 + (r + 0.5) * el_step
            az = -np.pi + (c + 0.5) * az_step
            d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)
            t_i = ray_box_entry(origin, d, allb[i : i + 1])[:, 0]
            hit = np.isfinite(t_i)
            if not hit.any():
                continue
            d, t_i, sa = d[hit], t_i[hit], pix_sa_row[r[hit]]
            blocked = np.zeros(len(d), dtype=bool)
            if len(others):
                t_o = ray_box_entry(origin, d, allb[others]).T
                blocked = (t_o < t_i[None]).any(0) if ordering == "depth" else np.isfinite(t_o).any(0)
            hit_sa += sa.sum()
            vis_sa += sa[~blocked].sum()
        vis[i] = vis_sa / hit_sa if hit_sa > 0 else 1.0
    return vis
