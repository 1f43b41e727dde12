"""Independent references for the visibility tests: Monte Carlo ray casting with its own slab test.

Nothing here imports simvis's geometry (only the box convention is restated, deliberately, as the thing
under test must agree with it): directions are sampled uniformly in each box's bounding cap, the first box
hit along each ray is found by a slab test, and a box's visibility is the share of its own hits where it is
hit first.
"""

from __future__ import annotations

import numpy as np


def slab_entry(origin: np.ndarray, dirs: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(M, R) entry distances of rays ``origin + t dirs`` into boxes; inf where missed."""
    out = np.full((len(boxes), len(dirs)), np.inf)
    for m, (x, y, z, dx, dy, dz, h) in enumerate(boxes):
        c, s = np.cos(h), np.sin(h)
        rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # world -> local
        o = rot @ (origin - np.array([x, y, z]))
        d = dirs @ rot.T
        half = np.array([dx, dy, dz]) / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-half - o) / d
            t2 = (half - o) / d
        lo = np.where(d == 0, np.where(np.abs(o) <= half, -np.inf, np.inf), np.minimum(t1, t2))
        hi = np.where(d == 0, np.where(np.abs(o) <= half, np.inf, -np.inf), np.maximum(t1, t2))
        tmin = np.maximum(lo.max(axis=1), 0.0)
        tmax = hi.min(axis=1)
        out[m] = np.where(tmin <= tmax, tmin, np.inf)
    return out


def sample_cap(axis: np.ndarray, half_angle: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """Directions uniform in solid angle within ``half_angle`` of ``axis``."""
    cos_t = rng.uniform(np.cos(half_angle), 1.0, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    sin_t = np.sqrt(1 - cos_t**2)
    a = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0, 0]) if abs(a[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(a, helper)
    u /= np.linalg.norm(u)
    v = np.cross(a, u)
    return (cos_t[:, None] * a + sin_t[:, None] * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v))


def _cap(box: np.ndarray, origin: np.ndarray) -> tuple[np.ndarray, float]:
    rel = box[:3] - origin
    r = np.linalg.norm(box[3:6]) / 2
    d = np.linalg.norm(rel)
    return rel / d, (np.arcsin(min(r / d, 1.0)) if d > r else np.pi)


def monte_carlo_visibility(
    boxes: np.ndarray,
    origin=(0.0, 0.0, 0.0),
    occluders: np.ndarray | None = None,
    hits_wanted: int = 40_000,
    seed: int = 0,
    ordering: str = "depth",
    batch: int = 40_000,
    tie_rtol: float = 1e-9,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-ray visibility estimate and the number of own hits, for each of ``boxes``.

    Rays are drawn in batches in each box's bounding cap until ``hits_wanted`` of them hit the box; only boxes
    whose bounding caps overlap can be hit by those rays, so only they are tested.
    """
    rng = np.random.default_rng(seed)
    origin = np.asarray(origin, dtype=float)
    allb = boxes if occluders is None or len(occluders) == 0 else np.concatenate([boxes, occluders])
    caps = [_cap(b, origin) for b in allb]
    axes = np.array([c[0] for c in caps])
    halves = np.array([c[1] for c in caps])
    dist = np.linalg.norm(allb[:, :3] - origin, axis=1)
    vis = np.ones(len(boxes))
    hits = np.zeros(len(boxes), dtype=int)
    for i in range(len(boxes)):
        ang = np.arccos(np.clip(axes @ axes[i], -1, 1))
        cand = np.flatnonzero(ang <= halves + halves[i] + 1e-9)
        me = int(np.flatnonzero(cand == i)[0])
        own_total = first_total = 0
        for _ in range(50):
            dirs = sample_cap(axes[i], halves[i], batch, rng)
            t = slab_entry(origin, dirs, allb[cand])
            own = np.isfinite(t[me])
            if ordering == "depth":
                # ties (a shared face plane) are visible whatever the rounding of the two slab tests
                first = own & (t[me] <= t.min(axis=0) * (1 + tie_rtol))
            else:
                nearer = dist[cand] < dist[i]
                first = own & ~np.isfinite(t[nearer]).any(axis=0)
            own_total += int(own.sum())
            first_total += int(first.sum())
            if own_total >= hits_wanted:
                break
        hits[i] = own_total
        vis[i] = first_total / max(own_total, 1)
    return vis, hits


def rotate_about_z(boxes: np.ndarray, angle: float) -> np.ndarray:
    """The scene turned by ``angle`` (rad) about the vertical axis through the origin (positions and headings)."""
    b = np.asarray(boxes, dtype=float)
    c, s = np.cos(angle), np.sin(angle)
    r = b.copy()
    r[:, 0], r[:, 1] = c * b[:, 0] - s * b[:, 1], s * b[:, 0] + c * b[:, 1]
    r[:, 6] = b[:, 6] + angle
    return r
