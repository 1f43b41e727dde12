"""Road visibility from the lidar itself (``road_visibility_source="lidar"``, under ``perception="detector"``).

The box-based map (:mod:`envs.road_visibility`) scores each probe against what perception *lists*. The lidar map
asks the sensor directly: a probe is seen where the lidar's rays reach it, and hidden

* where the rays toward it return earlier (something nearer, listed or not, stopped them), and
* where no ray reaches it at all (between the beams, below the lowest beam, beyond ``max_range``).

For each probe, the rays of the pattern that pass through the probe's box within ``max_range`` are found (its
angular bounds select the candidate rings and columns, the slab test decides), and the probe's lidar visibility
is the share of those rays whose return is not earlier than the ray's entry into the probe (a return inside the
probe, or beyond it, or none within range: nothing stood in front). No ray through it: visibility 0. It is a
share of rays, the lidar's sampling of the solid angle the exact map measures.

The scan is the detector's pattern (``perception_config["pattern"]``) over the same scene (vehicles, occluders,
the boxes containing the sensor left out, as ``envs.detector_perception`` scans it), cast without noise or
drop: the map is the rays' geometry, deterministic for a state, not one draw of the noise.

The per-ray work (the slab test of every candidate ray of every probe, and the count of those that reach it) is
one compiled pass (:func:`_count_rays`, numba): no (probe, ray) arrays are built. Its arithmetic is
``simvis.raycast.slab_interval``'s, term by term, on the directions' cosines and sines computed by numpy once per
call, so its counts equal those of the vectorized slab test (``tests/test_probe_lidar.py`` checks it on recorded
env states).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from simvis.boxes import contains_origin, wrap_angle
from simvis.raycast import slab_bounds

#: Metres a return may fall short of a probe's entry and still count as reaching it (range rounding of the
#: float32 points, well below a road user's size).
RANGE_TOLERANCE = 0.05


def ray_range_grid(scan, pattern, origin=None) -> np.ndarray:
    """The measured range of every ray of ``pattern`` (E, A) from a ``simvis.lidar.LidarScan``: ``inf`` where
    the ray returned nothing (nothing within ``max_range``, or a sky ray).

    With the scan's ``origin`` (3,) given, the ranges are computed from the points in one compiled pass
    (:func:`_scatter_ranges`: ``LidarScan.ranges``'s float32 arithmetic, the same values); without it they are
    ``LidarScan.ranges``.

    >>> from simvis.lidar import VLP16, scan
    >>> s = scan(np.array([[20.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0]]), (0.0, 0.0, 1.8), pattern=VLP16, noise_std=0,
    ...          drop_prob=0)
    >>> g = ray_range_grid(s, VLP16)
    >>> g.shape, bool(np.isinf(g[-1]).all())  # the top beam (+15 deg) sees the sky only
    ((16, 1800), True)
    >>> round(float(g[7, 0]), 2), float(g[7, 900])  # the -1 deg beam: the car's rear ahead; behind, the ground
    (17.75, inf)
    >>> # lies at 103 m, beyond the VLP-16's 100 m: no return
    """
    grid = np.full((pattern.num_beams, pattern.azimuth_steps), np.inf)
    if origin is None:
        grid[np.asarray(scan.ring, dtype=np.intp), np.asarray(scan.column, dtype=np.intp)] = scan.ranges
    else:
        _scatter_ranges(np.ascontiguousarray(scan.points, dtype=np.float32),
                        np.asarray(origin, dtype=np.float64).astype(np.float32), scan.ring, scan.column, grid)
    return grid


@njit(cache=True, nogil=True)
def _scatter_ranges(points, origin32, ring, column, grid):
    """``grid[ring[k], column[k]] = |points[k] - origin32|`` in float32 as ``LidarScan.ranges`` computes it
    (``np.linalg.norm`` over the row: the squares summed x, y, z in order, then the square root)."""
    for k in range(points.shape[0]):
        dx, dy, dz = points[k, 0] - origin32[0], points[k, 1] - origin32[1], points[k, 2] - origin32[2]
        grid[ring[k], column[k]] = np.sqrt(dx * dx + dy * dy + dz * dz)


def lidar_probe_visibility(probes: np.ndarray, origin: np.ndarray, ranges: np.ndarray, pattern,
                           tolerance: float = RANGE_TOLERANCE) -> tuple[np.ndarray, np.ndarray]:
    """Lidar visibility of each probe box: the share of the pattern's rays through it whose return is not
    earlier than the ray's entry into the probe, and the number of such rays.

    Parameters
    ----------
    probes : (K, 7)
        Probe boxes, ego frame (none containing the sensor).
    origin : (3,)
        The sensor.
    ranges : (E, A)
        Each ray's measured range (:func:`ray_range_grid`; ``inf``: no return).
    pattern : simvis.lidar.BeamPattern
        The rays.
    tolerance : float
        Metres a return may fall short of the entry and still reach the probe.

    Returns
    -------
    visibility : (K,) float64 in [0, 1]
        0 where no ray passes through the probe within ``max_range``.
    rays : (K,) int
        Rays through each probe.

    Examples
    --------
    A wall 10 m ahead hides a probe behind it; a probe beside the wall is seen:

    >>> from simvis.lidar import VLP16, scan
    >>> wall = np.array([[10.0, 0.0, 1.5, 0.5, 6.0, 3.0, 0.0]])
    >>> o = np.array([0.0, 0.0, 1.8])
    >>> g = ray_range_grid(scan(np.zeros((0, 7)), o, occluders=wall, pattern=VLP16, noise_std=0, drop_prob=0), VLP16)
    >>> probes = np.array([[20.0, 0.0, 0.75, 2.2, 0.8, 1.5, 0.0], [20.0, 15.0, 0.75, 2.2, 0.8, 1.5, 0.0]])
    >>> vis, rays = lidar_probe_visibility(probes, o, g, VLP16)
    >>> vis.tolist(), bool((rays > 0).all())
    ([0.0, 1.0], True)
    """
    p = np.asarray(probes, dtype=np.float64).reshape(-1, 7)
    o = np.asarray(origin, dtype=np.float64)
    k = len(p)
    vis, count = np.zeros(k), np.zeros(k, dtype=np.int64)
    if k == 0:
        return vis, count
    rel = p[:, :3] - o
    dist = np.hypot(rel[:, 0], rel[:, 1])
    half = 0.5 * np.hypot(p[:, 3], p[:, 4])
    # conservative angular bounds of each probe: azimuth of its centre +- the angle of its bounding circle,
    # elevation of its bottom and top seen from the nearest and the farthest point of that circle
    far_enough = dist > half
    az_c = np.arctan2(rel[:, 1], rel[:, 0])
    az_half = np.where(far_enough, np.arcsin(np.minimum(half / np.maximum(dist, 1e-12), 1.0)), np.pi)
    r_lo, r_hi = np.maximum(dist - half, 1e-9), dist + half
    z_lo, z_hi = rel[:, 2] - 0.5 * p[:, 5], rel[:, 2] + 0.5 * p[:, 5]
    el = np.arctan2(np.stack([z_lo, z_lo, z_hi, z_hi]), np.stack([r_lo, r_hi, r_lo, r_hi]))
    el_lo, el_hi = el.min(axis=0), el.max(axis=0)

    step = 2.0 * np.pi / pattern.azimuth_steps
    offset = float(pattern.azimuths[0])
    c_lo = np.floor(wrap_angle(az_c - az_half - offset) / step).astype(np.int64)
    n_cols = np.minimum(np.ceil(2.0 * az_half / step).astype(np.int64) + 2, pattern.azimuth_steps)
    elev, azim = pattern.elevations, pattern.azimuths
    # the directions' factors and the probes' frames by numpy (the values the vectorized slab test used)
    cos_e, sin_e, cos_a, sin_a = np.cos(elev), np.sin(elev), np.cos(azim), np.sin(azim)
    lo, hi = slab_bounds(o, p)
    count, clear = _count_rays(np.ascontiguousarray(lo), np.ascontiguousarray(hi), np.cos(p[:, 6]), np.sin(p[:, 6]),
                               el_lo, el_hi, c_lo, n_cols, elev, cos_e, sin_e, cos_a, sin_a,
                               np.ascontiguousarray(ranges, dtype=np.float64), float(pattern.max_range),
                               float(tolerance))
    vis = np.where(count > 0, clear / np.maximum(count, 1), 0.0)
    return vis, count


@njit(cache=True, nogil=True, error_model="numpy")
def _count_rays(lo, hi, cos_h, sin_h, el_lo, el_hi, c_lo, n_cols, elev, cos_e, sin_e, cos_a, sin_a, ranges,
                max_range, tolerance):
    """Per probe ``i``: the rays of rings with ``el_lo[i] <= elevation <= el_hi[i]`` and columns ``c_lo[i] ..
    c_lo[i] + n_cols[i] - 1`` (mod the columns) that pass through the probe (slab test in its frame: ``lo, hi``
    (K, 3) from ``slab_bounds``) within ``max_range``, and of those the ones whose range is not shorter than
    their entry minus ``tolerance``; returns both counts (K,)."""
    k = lo.shape[0]
    n_az = cos_a.shape[0]
    count = np.zeros(k, dtype=np.int64)
    clear = np.zeros(k, dtype=np.int64)
    for i in range(k):
        c, s = cos_h[i], sin_h[i]
        for r in range(elev.shape[0]):
            if not (elev[r] >= el_lo[i] and elev[r] <= el_hi[i]):
                continue
            for j in range(n_cols[i]):
                col = (c_lo[i] + j) % n_az
                d0, d1, d2 = cos_e[r] * cos_a[col], cos_e[r] * sin_a[col], sin_e[r]
                t_in, t_out = -np.inf, np.inf
                for ax in range(3):
                    if ax == 0:
                        dl = c * d0 + s * d1
                    elif ax == 1:
                        dl = -s * d0 + c * d1
                    else:
                        dl = d2
                    if dl == 0.0:  # parallel: inside the slab for every t, or for none (slab_interval's rule)
                        if lo[i, ax] <= 0.0 and hi[i, ax] >= 0.0:
                            t_lo, t_hi = -np.inf, np.inf
                        else:
                            t_lo, t_hi = np.inf, -np.inf
                    else:
                        t1, t2 = lo[i, ax] / dl, hi[i, ax] / dl
                        t_lo, t_hi = min(t1, t2), max(t1, t2)
                    t_in, t_out = max(t_in, t_lo), min(t_out, t_hi)
                if t_in <= t_out and t_out >= 0.0 and t_in <= max_range:
                    count[i] += 1
                    if ranges[r, col] >= max(t_in, 0.0) - tolerance:
                        clear[i] += 1
    return count, clear


def lidar_scorer(scene, origin: np.ndarray, pattern):
    """The probe scorer of the lidar map for one state: a noise-free scan of ``scene`` (an ``envs.scene.Scene``,
    ego frame; boxes and occluders containing the sensor left out) with ``pattern``, and a function of the probes
    (K, 7) returning their lidar visibility (:func:`lidar_probe_visibility`)."""
    from simvis.lidar import scan

    o = np.asarray(origin, dtype=np.float64)
    boxes, occ = scene.boxes, scene.occluders
    boxes = boxes[~contains_origin(boxes, o)] if len(boxes) else boxes
    occ = occ[~contains_origin(occ, o)] if len(occ) else occ
    grid = ray_range_grid(scan(boxes, o, occluders=occ, pattern=pattern, noise_std=0.0, drop_prob=0.0), pattern, o)
    return lambda probes: lidar_probe_visibility(probes, o, grid, pattern)[0]


def perception_pattern(config: dict):
    """The ``simvis.lidar.BeamPattern`` of an env config's detector perception (``perception_config["pattern"]``
    over the mode's defaults)."""
    from simvis.lidar import PATTERNS

    from . import detector_perception  # noqa: F401  (registers the mode)
    from .perception import resolve_perception_config

    return PATTERNS[resolve_perception_config("detector", config.get("perception_config") or {})["pattern"]]


def map_agreement(a, b) -> dict:
    """How two road-visibility maps of one state (the same probes, e.g. the lidar map and the box map) agree:
    probe counts and the share of probes on which ``hidden`` is the same, over all probes and over the probes
    within range that neither map marks occupied; the hidden shares of each.

    >>> from envs.road_visibility import LaneVisibility, RoadVisibility
    >>> lane = lambda hidden: LaneVisibility(("a", "b", 0), np.arange(4.0), np.zeros(4), np.zeros(4, bool),
    ...                                      np.array(hidden), (), np.ones(4, bool))
    >>> map_agreement(RoadVisibility((lane([1, 1, 0, 0]),), 0.1), RoadVisibility((lane([1, 0, 0, 0]),), 0.1))
    {'probes': 4, 'agree': 3, 'scored': 4, 'agree_scored': 3, 'hidden_a': 2, 'hidden_b': 1}
    """
    if a.lane_indices != b.lane_indices:
        raise ValueError("map_agreement: the maps have different lanes")
    def cat(rv, field):
        return np.concatenate([getattr(lv, field) for lv in rv.lanes]) if rv.lanes else np.zeros(0, bool)

    ha, hb = cat(a, "hidden").astype(bool), cat(b, "hidden").astype(bool)
    if len(ha) != len(hb):
        raise ValueError("map_agreement: the maps have different probes")
    scored = cat(a, "in_range").astype(bool) & ~cat(a, "occupied").astype(bool) & ~cat(b, "occupied").astype(bool)
    same = ha == hb
    return {"probes": int(len(ha)), "agree": int(same.sum()), "scored": int(scored.sum()),
            "agree_scored": int(same[scored].sum()), "hidden_a": int(ha.sum()), "hidden_b": int(hb.sum())}
