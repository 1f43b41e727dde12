"""Tests of simvis.lidar and simvis.raycast against analytic scenes and the brute-force slab test."""

from __future__ import annotations

import numpy as np
import pytest

from simvis.boxes import bev_corners, points_in_boxes
from simvis.lidar import (
    HDL64E,
    SURFACE_BOX,
    SURFACE_GROUND,
    SURFACE_OCCLUDER,
    VLP16,
    BeamPattern,
    scan,
    scan_reference,
)
from simvis.raycast import ray_box_entry

ORIGIN = (0.0, 0.0, 1.8)
EXACT = {"noise_std": 0.0, "drop_prob": 0.0}
SMALL = BeamPattern(elevations_deg=tuple(np.linspace(-20, 4, 24)), azimuth_steps=720, max_range=100.0)


def _random_scene(rng: np.random.Generator, n: int, spread: float = 40.0) -> np.ndarray:
    """Random boxes (any heading, some lifted, some near, some overhead), none containing the sensor."""
    boxes = []
    while len(boxes) < n:
        x, y = rng.uniform(-spread, spread, 2)
        dx, dy, dz = rng.uniform(0.5, 6.0), rng.uniform(0.5, 3.0), rng.uniform(0.5, 4.0)
        z = dz / 2 + (rng.uniform(0, 3) if rng.random() < 0.2 else 0.0)
        if rng.random() < 0.05:  # a box above the sensor whose footprint contains it (a gantry)
            x, y, z, dz = rng.uniform(-1, 1), rng.uniform(-1, 1), 4.0, 1.0
        box = [x, y, z, dx, dy, dz, rng.uniform(-np.pi, np.pi)]
        if not points_in_boxes(np.array([ORIGIN]), np.array([box]))[0, 0]:
            boxes.append(box)
    return np.array(boxes)


def _assert_same_scan(a, b) -> None:
    assert len(a) == len(b)
    np.testing.assert_array_equal(a.ring, b.ring)
    np.testing.assert_array_equal(a.column, b.column)
    np.testing.assert_array_equal(a.box_index, b.box_index)
    np.testing.assert_array_equal(a.surface, b.surface)
    np.testing.assert_array_equal(a.occluder_index, b.occluder_index)
    np.testing.assert_allclose(a.points, b.points, atol=1e-4)
    np.testing.assert_allclose(a.ranges, b.ranges, rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(a.intensity, b.intensity, atol=1e-5)


# ---------------------------------------------------------------------------------------------- ray_box_entry


def test_ray_box_entry_axis_aligned_known_distances():
    boxes = np.array([[10.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0], [0.0, -5.0, 0.0, 1.0, 1.0, 1.0, np.pi / 4]])
    dirs = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]])
    t = ray_box_entry(np.zeros(3), dirs, boxes)
    assert t[0, 0] == pytest.approx(9.0)
    assert np.isinf(t[1, 0]) and np.isinf(t[2, 0]) and np.isinf(t[3, 0])
    # the rotated unit cube shows an edge to the ray: at 5 - sqrt(2)/2
    assert t[2, 1] == pytest.approx(5 - np.sqrt(0.5))
    assert np.isinf(t[0, 1])


def test_ray_box_entry_against_point_sampling():
    """The entry point lies on the box surface and no point of the ray before it is inside the box."""
    rng = np.random.default_rng(3)
    boxes = _random_scene(rng, 8, spread=10.0)
    o = np.array(ORIGIN)
    aims = boxes[rng.integers(0, len(boxes), 300), :3] + rng.normal(
        0, 0.7, (300, 3)
    )  # most rays aim near a box
    dirs = np.concatenate([aims - o, rng.normal(size=(100, 3))])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    t = ray_box_entry(o, dirs, boxes)
    assert np.isfinite(t).any(1).sum() > 150
    samples = np.linspace(0.0, 1.0, 400)
    for m in range(len(boxes)):
        big = boxes[m : m + 1].copy()
        big[0, 3:6] += 2e-6
        small = boxes[m : m + 1].copy()
        small[0, 3:6] -= 2e-6
        for r in range(len(dirs)):
            if np.isfinite(t[r, m]):
                p = o + t[r, m] * dirs[r]
                assert points_in_boxes(p[None], big)[0, 0]
                before = o + (samples[:-1, None] * t[r, m]) * dirs[r]
                assert not points_in_boxes(before, small).any()
            else:  # a miss: no sampled point along 60 m of the ray is inside the box
                along = o + (samples[:, None] * 60.0) * dirs[r]
                assert not points_in_boxes(along, small).any()


def test_ray_box_entry_bad_input():
    with pytest.raises(ValueError, match="dirs row 1"):
        ray_box_entry(np.zeros(3), [[1, 0, 0], [0, 0, 0]], np.zeros((0, 7)))
    with pytest.raises(ValueError, match="dirs: expected shape"):
        ray_box_entry(np.zeros(3), [1, 0, 0], np.zeros((0, 7)))
    with pytest.raises(ValueError, match="boxes row 0"):
        ray_box_entry(np.zeros(3), [[1, 0, 0]], [[1, 1, 1, 0, 1, 1, 0]])


# ---------------------------------------------------------------------------------------------- scan, analytic


def test_wall_at_known_range():
    wall = np.array([[30.25, 0.0, 5.0, 0.5, 40.0, 10.0, 0.0]])  # front face at x = 30
    s = scan(wall, ORIGIN, pattern=HDL64E, **EXACT)
    on = s.box_index == 0
    assert on.sum() > 1000
    np.testing.assert_allclose(s.points[on, 0], 30.0, atol=1e-4)
    # along column 0 (azimuth 0) the range is 30 / cos(elevation)
    elev = HDL64E.elevations[s.ring]
    col0 = on & (s.column == 0)
    # the beams of column 0 that reach x = 30 before the ground (and below the top at 10 m) hit the wall
    reach = np.tan(HDL64E.elevations) >= -ORIGIN[2] / 30.0
    assert 10 < reach.sum() < HDL64E.num_beams
    assert set(s.ring[col0].tolist()) == set(np.flatnonzero(reach).tolist())
    np.testing.assert_allclose(s.ranges[col0], 30.0 / np.cos(elev[col0]), rtol=1e-6)
    # the range is the distance to the sensor for every point
    np.testing.assert_allclose(s.ranges, np.linalg.norm(s.points - np.array(ORIGIN), axis=1), rtol=1e-5)
    # nothing is returned from beyond the wall inside its azimuth span
    assert (s.points[np.abs(np.arctan2(s.points[:, 1], s.points[:, 0])) < 0.5, 0] <= 30.0 + 1e-4).all()


def test_ground_points_at_the_right_range():
    s = scan(np.zeros((0, 7)), ORIGIN, pattern=HDL64E, **EXACT)
    elev = HDL64E.elevations
    ground_range = np.where(elev < 0, ORIGIN[2] / np.sin(-np.clip(elev, None, -1e-9)), np.inf)
    expected_beams = np.flatnonzero(ground_range <= HDL64E.max_range)
    assert 0 < len(expected_beams) < HDL64E.num_beams  # the upper beams see nothing, the lowest the ground
    assert len(s) == len(expected_beams) * HDL64E.azimuth_steps
    assert set(np.unique(s.ring).tolist()) == set(expected_beams.tolist())
    assert (s.surface == SURFACE_GROUND).all() and (s.box_index == -1).all()
    np.testing.assert_allclose(s.points[:, 2], 0.0, atol=1e-5)
    np.testing.assert_allclose(s.ranges, ground_range[s.ring], rtol=1e-6)
    # intensity of the ground: reflectivity 0.3 x |sin elevation|
    np.testing.assert_allclose(s.intensity, 0.3 * np.abs(np.sin(elev[s.ring])), rtol=1e-5)


def test_box_behind_another_gets_no_points():
    truck = [15.0, 0.0, 1.9, 12.0, 2.5, 3.8, 0.0]
    car_behind = [35.0, 0.0, 0.75, 4.5, 1.8, 1.5, 0.0]  # within the truck's shadow
    s = scan(np.array([truck, car_behind]), ORIGIN, **EXACT)
    assert (s.box_index == 0).sum() > 100
    assert (s.box_index == 1).sum() == 0
    # moved out of the shadow, it is hit
    car_aside = [35.0, 8.0, 0.75, 4.5, 1.8, 1.5, 0.0]
    s2 = scan(np.array([truck, car_aside]), ORIGIN, **EXACT)
    assert (s2.box_index == 1).sum() > 50


@pytest.mark.parametrize("offset_deg", [0.0, -180.0, 90.0])
@pytest.mark.parametrize("x", [-15.0, 15.0])
def test_seam_box_across_the_x_axis(x, offset_deg):
    """A box straddling azimuth +-180 deg (atan2's seam) or 0 deg, with the column wrap anywhere."""
    pattern = BeamPattern(HDL64E.elevations_deg, 1800, 120.0, azimuth_offset_deg=offset_deg)
    box = np.array([[x, 0.0, 0.8, 4.5, 2.0, 1.6, 0.1]])
    s = scan(box, ORIGIN, pattern=pattern, **EXACT)
    ref = scan_reference(box, ORIGIN, pattern=pattern)
    _assert_same_scan(s, ref)
    on = s.box_index == 0
    assert on.sum() > 200
    az = np.arctan2(s.points[on, 1], s.points[on, 0])
    if x < 0:  # both sides of the seam are hit
        assert (az > 3.0).any() and (az < -3.0).any()
    else:
        assert (az > 0.01).any() and (az < -0.01).any()
    # every column whose azimuth falls in the box's angular span returns a box point
    cols = np.unique(s.column[on])
    corners = bev_corners(box)[0]
    centre = np.pi if x < 0 else 0.0
    corner_rel = (np.arctan2(corners[:, 1], corners[:, 0]) - centre + np.pi) % (2 * np.pi) - np.pi
    az_cols = np.radians(offset_deg) + cols * (2 * np.pi / 1800)
    rel = (az_cols - centre + np.pi) % (2 * np.pi) - np.pi
    assert corner_rel.min() - 1e-9 <= rel.min() and rel.max() <= corner_rel.max() + 1e-9
    assert len(cols) >= int((corner_rel.max() - corner_rel.min()) / (2 * np.pi / 1800))


# ---------------------------------------------------------------------------------------------- scan vs brute force


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_culled_scan_equals_brute_force_hdl64(seed):
    rng = np.random.default_rng(seed)
    boxes = _random_scene(rng, 30)
    occluders = _random_scene(rng, 3)
    s = scan(boxes, ORIGIN, occluders=occluders, **EXACT)
    ref = scan_reference(boxes, ORIGIN, occluders=occluders)
    _assert_same_scan(s, ref)
    assert (s.surface == SURFACE_BOX).sum() > 1000
    # independent of both: every box point lies on its box's surface, every ground point on z = 0
    on = np.flatnonzero(s.box_index >= 0)
    grown, shrunk = boxes.copy(), boxes.copy()
    grown[:, 3:6] += 2e-3
    shrunk[:, 3:6] -= 2e-3
    pts = s.points[on].astype(np.float64)
    inside_grown = points_in_boxes(pts, grown)[s.box_index[on], np.arange(len(on))]
    inside_shrunk = points_in_boxes(pts, shrunk)[s.box_index[on], np.arange(len(on))]
    assert inside_grown.all() and not inside_shrunk.any()
    np.testing.assert_allclose(s.points[s.surface == SURFACE_GROUND, 2], 0.0, atol=1e-4)


@pytest.mark.parametrize("seed", range(6))
def test_culled_scan_equals_brute_force_other_patterns(seed):
    """Unsorted elevations (some above the sensor), an offset azimuth grid, other sensor positions."""
    rng = np.random.default_rng(100 + seed)
    elev = rng.permutation(np.concatenate([rng.uniform(-30, 25, 20), [0.0]]))
    pattern = BeamPattern(
        tuple(elev), int(rng.integers(300, 900)), 60.0, azimuth_offset_deg=rng.uniform(-180, 180)
    )
    origin = np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(0.5, 3.0)])
    boxes = _random_scene(rng, 25, spread=30.0) + np.array([origin[0], origin[1], 0, 0, 0, 0, 0])
    keep = ~points_in_boxes(origin[None], boxes)[:, 0]
    s = scan(boxes[keep], origin, pattern=pattern, **EXACT)
    ref = scan_reference(boxes[keep], origin, pattern=pattern)
    _assert_same_scan(s, ref)


def test_vlp16_brute_force_and_range_limit():
    far = [150.0, 0.0, 0.8, 4.5, 2.0, 1.6, 0.0]
    near = [20.0, 3.0, 0.8, 4.5, 2.0, 1.6, 0.3]
    s = scan(np.array([far, near]), ORIGIN, pattern=VLP16, **EXACT)
    _assert_same_scan(s, scan_reference(np.array([far, near]), ORIGIN, pattern=VLP16))
    assert (s.box_index == 0).sum() == 0 and (s.box_index == 1).sum() > 0
    assert s.ranges.max() <= VLP16.max_range + 1e-4


def test_occluder_blocks_and_is_labelled():
    occluder = [10.0, 0.0, 2.0, 1.0, 6.0, 4.0, 0.0]
    car = [25.0, 0.0, 0.8, 4.5, 2.0, 1.6, 0.0]
    s = scan(np.array([car]), ORIGIN, occluders=np.array([occluder]), **EXACT)
    occ = s.surface == SURFACE_OCCLUDER
    assert occ.sum() > 100
    assert (s.box_index[occ] == -1).all() and (s.occluder_index[occ] == 0).all()
    assert (s.box_index == 0).sum() == 0  # hidden behind the occluder
    assert (s.occluder_index[~occ] == -1).all()


# ---------------------------------------------------------------------------------------------- noise and drop


def test_noise_and_drop_are_seeded_and_have_the_right_size():
    boxes = _random_scene(np.random.default_rng(5), 20)
    a = scan(boxes, ORIGIN, rng=7, noise_std=0.05, drop_prob=0.1)
    b = scan(boxes, ORIGIN, rng=np.random.default_rng(7), noise_std=0.05, drop_prob=0.1)
    c = scan(boxes, ORIGIN, rng=8, noise_std=0.05, drop_prob=0.1)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.box_index, b.box_index)
    assert len(a) != len(c) or not np.array_equal(a.points, c.points)
    exact = scan(boxes, ORIGIN, **EXACT)
    # drop: the kept share is binomial around 0.9
    n = len(exact)
    assert abs(len(a) / n - 0.9) < 5 * np.sqrt(0.09 / n)
    # the kept returns are a subset of the exact rays; their range error is N(0, 0.05), direction unchanged
    key_exact = exact.ring.astype(np.int64) * 10_000 + exact.column
    key = a.ring.astype(np.int64) * 10_000 + a.column
    order = np.argsort(key_exact)
    pos = order[np.minimum(np.searchsorted(key_exact[order], key), len(order) - 1)]
    assert np.array_equal(key_exact[pos], key)
    np.testing.assert_array_equal(a.box_index, exact.box_index[pos])
    err = a.ranges - exact.ranges[pos]
    assert abs(err.mean()) < 5 * 0.05 / np.sqrt(len(err))
    assert err.std() == pytest.approx(0.05, rel=0.02)
    o = np.array(ORIGIN)
    u_noisy = (a.points - o) / np.linalg.norm(a.points - o, axis=1, keepdims=True)
    u_exact = (exact.points[pos] - o) / np.linalg.norm(exact.points[pos] - o, axis=1, keepdims=True)
    np.testing.assert_allclose(u_noisy, u_exact, atol=1e-4)


def test_pattern_defaults_apply_noise():
    boxes = np.array([[20.0, 0.0, 0.8, 4.5, 2.0, 1.6, 0.0]])
    s = scan(boxes, ORIGIN, rng=0)  # HDL64E: 2 cm noise, 5 % drop
    exact = scan(boxes, ORIGIN, **EXACT)
    assert len(s) < len(exact)
    assert abs(len(s) / len(exact) - 0.95) < 0.01


# ---------------------------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"boxes": [[1, 2, 3]]}, "expected shape"),
        ({"boxes": [[10, 0, 1, 4, 2, np.nan, 0]]}, "boxes row 0.*'dz'"),
        ({"boxes": [[10, 0, 1, 4, 2, 2, 0], [0, 0, 1.5, 4, 2, 2, 0]]}, "boxes row 1.*origin"),
        ({"occluders": [[0, 0, 1.5, 4, 2, 2, 0]]}, "occluders row 0"),
        ({"origin": (0, 0)}, "origin"),
        ({"origin": (0, 0, -1.0)}, "above the ground"),
        ({"pattern": "hdl64e"}, "pattern"),
        ({"noise_std": -0.1}, "noise_std"),
        ({"drop_prob": 1.0}, "drop_prob"),
        ({"rng": "seed"}, "rng"),
        ({"reflectivity": 2.0}, "reflectivity"),
        ({"reflectivity": [0.5, 0.5]}, "reflectivity"),
    ],
)
def test_bad_input_errors(kwargs, match):
    args = {"boxes": [[10.0, 0.0, 1.0, 4.0, 2.0, 2.0, 0.0]], "origin": ORIGIN} | kwargs
    boxes, origin = args.pop("boxes"), args.pop("origin")
    with pytest.raises(ValueError, match=match):
        scan(boxes, origin, **args)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"elevations_deg": (95.0,)}, r"elevations_deg\[0\]"),
        ({"elevations_deg": ()}, "at least one"),
        ({"azimuth_steps": 0}, "azimuth_steps"),
        ({"azimuth_steps": 10.5}, "azimuth_steps"),
        ({"max_range": 0.0}, "max_range"),
        ({"noise_std": -1.0}, "noise_std"),
        ({"drop_prob": 1.5}, "drop_prob"),
    ],
)
def test_bad_beam_pattern(kwargs, match):
    args = {"elevations_deg": (0.0, -5.0), "azimuth_steps": 100, "max_range": 50.0} | kwargs
    with pytest.raises(ValueError, match=match):
        BeamPattern(**args)


def test_small_pattern_directions_are_unit_and_ordered():
    d = SMALL.directions()
    assert d.shape == (24, 720, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0)
    np.testing.assert_allclose(np.degrees(np.arcsin(d[:, 0, 2])), np.linspace(-20, 4, 24), atol=1e-9)


def test_built_in_patterns_match_their_datasheets():
    from simvis.lidar import HDL64E_2083, PATTERNS

    assert HDL64E.num_beams == 64 and HDL64E.azimuth_steps == 1800 and HDL64E.max_range == 120.0
    assert max(HDL64E.elevations_deg) == 2.0 and min(HDL64E.elevations_deg) == -24.9
    spacing = -np.diff(HDL64E.elevations_deg)
    assert np.allclose(spacing[:31], 1 / 3, atol=1e-3) and np.allclose(spacing[32:], 0.518, atol=1e-3)
    assert HDL64E_2083.azimuth_steps == 2083 and abs(360 / 2083 - 0.173) < 1e-3
    assert (
        VLP16.num_beams == 16 and np.allclose(np.diff(VLP16.elevations_deg), 2.0) and VLP16.max_range == 100.0
    )
    assert set(PATTERNS) == {"hdl64e", "hdl64e-2083", "hdl64e-s2", "vlp16"}
    assert all(p.range_reflectivity == 0 for k, p in PATTERNS.items() if k != "hdl64e-s2")  # defaults unchanged


def test_scan_repr_and_lazy_fields_are_consistent():
    boxes = np.array([[12.0, 2.0, 0.8, 4.5, 2.0, 1.6, 0.2]])
    occ = np.array([[-10.0, 0.0, 2.0, 1.0, 8.0, 4.0, 0.0]])
    s = scan(boxes, ORIGIN, occluders=occ, **EXACT)
    assert "points" in repr(s)
    assert ((s.surface == SURFACE_BOX) == (s.box_index >= 0)).all()
    assert ((s.surface == SURFACE_OCCLUDER) == (s.occluder_index >= 0)).all()
    assert (s.surface == SURFACE_GROUND).sum() > 0
    # each point lies along its ray: the azimuth of its column, the elevation of its ring
    az = np.arctan2(s.points[:, 1], s.points[:, 0])
    d_az = (az - HDL64E.azimuths[s.column] + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(d_az).max() < 1e-5
    rel = s.points - np.array(ORIGIN, dtype=np.float32)
    el = np.arctan2(rel[:, 2], np.hypot(rel[:, 0], rel[:, 1]))
    np.testing.assert_allclose(el, HDL64E.elevations[s.ring], atol=1e-5)


@pytest.mark.parametrize(("grazing", "far"), [(1.0, 0.0), (0.0, 1.0), (0.5, 0.5)])
def test_grazing_and_range_drop_follow_their_model(grazing, far):
    """Ground only: a beam's returns share one incidence (|sin elevation|) and one range, so its kept share is
    binomial around 1 - clip(drop + grazing (1 - cos) + range_drop (range / max_range)^2)."""
    s = scan(
        np.zeros((0, 7)), ORIGIN, rng=11, noise_std=0.0, drop_prob=0.05, grazing_drop=grazing, range_drop=far
    )
    elev = HDL64E.elevations
    with np.errstate(divide="ignore"):
        rng_ground = np.where(elev < 0, ORIGIN[2] / np.sin(-elev), 1e9)
    beams = np.flatnonzero(rng_ground <= HDL64E.max_range)
    p = np.clip(
        0.05 + grazing * (1 - np.abs(np.sin(elev))) + far * (rng_ground / HDL64E.max_range) ** 2, 0, 1
    )
    counts = np.bincount(s.ring, minlength=HDL64E.num_beams)
    n = HDL64E.azimuth_steps
    for b in beams:
        keep = 1 - p[b]
        assert abs(counts[b] / n - keep) <= 5 * np.sqrt(keep * (1 - keep) / n) + 1e-9, (
            b,
            counts[b] / n,
            keep,
        )
    assert counts[np.setdiff1d(np.arange(HDL64E.num_beams), beams)].sum() == 0


def test_drop_model_errors():
    with pytest.raises(ValueError, match="grazing_drop"):
        scan(np.zeros((0, 7)), ORIGIN, grazing_drop=-0.1)
    with pytest.raises(ValueError, match="range_drop"):
        BeamPattern((0.0,), 10, 10.0, range_drop=float("nan"))


# ---------------------------------------------------------------------------------------------- shared faces


TWO_CARS_SHARING_Y0 = np.array([[10.0, 1.0, 0.75, 4.5, 2.0, 1.5, 0.0], [10.0, -1.0, 0.75, 4.5, 2.0, 1.5, 0.0]])


def test_rays_in_a_shared_face_plane_hit_the_boxes():
    """Regression (issue 13): two touching cars share the plane y = 0, which contains the rays of azimuth
    column 0. Boxes are closed, so the column sees the pair as one solid 4 m wide box (independent reference:
    that box, whose interior contains the rays); those rays used to pass between the cars to the ground."""
    union = np.array([[10.0, 0.0, 0.75, 4.5, 4.0, 1.5, 0.0]])
    expect = scan(union, ORIGIN, **EXACT)
    e0 = expect.column == 0
    assert (expect.box_index[e0] == 0).sum() >= 8
    for s in (scan(TWO_CARS_SHARING_Y0, ORIGIN, **EXACT), scan_reference(TWO_CARS_SHARING_Y0, ORIGIN)):
        col0 = s.column == 0
        np.testing.assert_array_equal(s.ring[col0], expect.ring[e0])
        np.testing.assert_allclose(s.points[col0], expect.points[e0], atol=1e-5)
        np.testing.assert_array_equal(s.box_index[col0] >= 0, expect.box_index[e0] >= 0)
        # a tie between equal entries (the shared edge at x = 7.75) goes to the first row
        assert (s.box_index[col0][np.abs(s.points[col0, 0] - 7.75) < 1e-4] == 0).all()
    _assert_same_scan(scan(TWO_CARS_SHARING_Y0, ORIGIN, **EXACT), scan_reference(TWO_CARS_SHARING_Y0, ORIGIN))


def test_touching_boxes_are_opaque_from_every_side():
    """The same in the other orientations: shared faces in x, in y, rotated, and a box on top of another at
    the sensor's height (the zero-elevation beam lies in the shared plane z = 1.8)."""
    pat = BeamPattern(elevations_deg=(-10.0, -2.0, 0.0, 2.0), azimuth_steps=360, max_range=100.0)
    scenes = [
        TWO_CARS_SHARING_Y0[:, [1, 0, 2, 4, 3, 5, 6]] * [1, 1, 1, 1, 1, 1, 1],  # sharing x = 0, ahead on +y
        np.array([[20.0, 0.0, 0.9, 4.0, 2.0, 1.8, 0.0], [20.0, 0.0, 2.7, 4.0, 2.0, 1.8, 0.0]]),  # stacked
        np.array([[-15.0, 2.0, 1.0, 6.0, 4.0, 2.0, 0.0], [-15.0, -2.0, 1.0, 6.0, 4.0, 2.0, 0.0]]),  # behind
    ]
    for boxes in scenes:
        fast, ref = scan(boxes, ORIGIN, pattern=pat, **EXACT), scan_reference(boxes, ORIGIN, pattern=pat)
        _assert_same_scan(fast, ref)
        # no ray reaches beyond the pair where it is aimed at the pair's union
        d = pat.directions().reshape(-1, 3)
        union = np.array(
            [[*(0.5 * (boxes[:, :3].min(0) + boxes[:, :3].max(0))),
              *(boxes[:, :3].max(0) - boxes[:, :3].min(0) + boxes[0, 3:6]), 0.0]]
        )
        t_union = ray_box_entry(ORIGIN, d, union)[:, 0]
        hit = np.isfinite(t_union)
        assert hit.sum() > 0
        t_pair = ray_box_entry(ORIGIN, d, boxes).min(1)
        np.testing.assert_allclose(t_pair[hit], t_union[hit], rtol=1e-12)


def test_slab_interval_rays_on_and_off_a_plane():
    from simvis.raycast import slab_interval

    lo, hi = slab_interval(np.array([0.0, -1.0, 0.5, -2.0]), np.array([2.0, 0.0, 1.0, -1.0]), np.zeros(4))
    np.testing.assert_array_equal(lo, [-np.inf, -np.inf, np.inf, np.inf])
    np.testing.assert_array_equal(hi, [np.inf, np.inf, -np.inf, -np.inf])


# ---------------------------------------------------------------------------------------------- realism options


def test_hdl64e_s2_has_its_calibrated_irregular_elevations():
    from simvis.lidar import HDL64E_S2

    e = np.array(HDL64E_S2.elevations_deg)
    assert HDL64E_S2.num_beams == 64 and len(np.unique(e)) == 64
    # the datasheet's field of view, +2 to -24.9 deg; the upper block (lasers 0-31) above -8.6 deg
    assert 1.9 < e.max() < 2.1 and -24.9 <= e.min() < -24.6
    assert e[:32].min() > -8.6 and e[32:].max() < -8.4
    spacing = np.diff(np.sort(e))
    assert spacing.std() > 0.05  # irregular, unlike the evenly spaced HDL64E
    # ring i is laser i: the scan's rings carry the lasers' elevations
    s = scan(np.zeros((0, 7)), ORIGIN, pattern=HDL64E_S2, **EXACT, range_reflectivity=0)
    el = np.degrees(np.arctan2(s.points[:, 2] - ORIGIN[2], np.hypot(s.points[:, 0], s.points[:, 1])))
    np.testing.assert_allclose(el, e[s.ring], atol=1e-3)


def test_reflectivity_limited_range_follows_the_sqrt_law():
    """Ground of reflectivity 0.3 and reference 0.6 at max range 100 m: seen to 100 sqrt(0.5) = 70.7 m."""
    pat = BeamPattern(elevations_deg=tuple(np.linspace(-10, -0.5, 60)), azimuth_steps=90, max_range=100.0)
    full = scan(np.zeros((0, 7)), ORIGIN, pattern=pat, **EXACT)
    lim = scan(np.zeros((0, 7)), ORIGIN, pattern=pat, **EXACT, range_reflectivity=0.6, ground_reflectivity=0.3)
    reach = 100.0 * np.sqrt(0.3 / 0.6)
    assert full.ranges.max() > 90 and lim.ranges.max() <= reach + 1e-3
    np.testing.assert_array_equal(np.sort(lim.ranges), np.sort(full.ranges[full.ranges <= reach]))
    # a dark car (reflectivity 0.1) at 60 m is beyond the HDL-64E S2's 50 m on 10 % targets; at 45 m it is seen
    from simvis.lidar import HDL64E_S2

    for x, seen in ((60.0, False), (45.0, True)):
        car = np.array([[x, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0]])
        s = scan(car, ORIGIN, pattern=HDL64E_S2, **EXACT, reflectivity=0.1)
        assert ((s.box_index == 0).sum() > 0) == seen
        assert (scan(car, ORIGIN, pattern=HDL64E_S2, **EXACT, reflectivity=0.6).box_index == 0).sum() > 0
    boxes = _random_scene(np.random.default_rng(21), 12)
    kw = {"range_reflectivity": 0.9, "reflectivity": np.linspace(0.05, 1.0, 12)}
    _assert_same_scan(scan(boxes, ORIGIN, pattern=SMALL, **EXACT, **kw), scan_reference(boxes, ORIGIN, pattern=SMALL, **kw))


def test_ego_body_blocks_the_low_beams():
    """A sensor 0.3 m above its car's roof: a downward ray is blocked exactly when it meets the roof plane
    z = 1.5 inside the footprint (outside it, it moves away from the convex footprint and never meets the car);
    those rays return nothing, every other ray is as without the ego."""
    ego = np.array([[0.0, 0.0, 0.75, 4.5, 1.9, 1.5, 0.0]])
    cars = np.array([[15.0, 3.0, 0.8, 4.5, 1.9, 1.6, 0.3], [-12.0, -1.0, 0.8, 4.5, 1.9, 1.6, 0.0]])
    free = scan(cars, ORIGIN, **EXACT)
    body = scan(cars, ORIGIN, **EXACT, ego_box=ego)
    d = HDL64E.directions()  # (E, A, 3)
    with np.errstate(divide="ignore", invalid="ignore"):  # upward rays: never blocked (inf * 0 is NaN)
        t = np.where(d[..., 2] < 0, -0.3 / d[..., 2], np.inf)
        px, py = t * d[..., 0], t * d[..., 1]
    blocked = (np.abs(px) <= 2.25) & (np.abs(py) <= 0.95)
    assert blocked[np.argmin(HDL64E.elevations)].all() and blocked.sum() > 3000 and not blocked.all()
    kept = ~blocked[free.ring, free.column]
    np.testing.assert_array_equal(body.points, free.points[kept])
    np.testing.assert_array_equal(body.box_index, free.box_index[kept])
    assert not blocked[body.ring, body.column].any()
    _assert_same_scan(body, scan_reference(cars, ORIGIN, ego_box=ego))
    with pytest.raises(ValueError, match="ego_box row 0: the origin"):
        scan(cars, (0.0, 0.0, 1.2), ego_box=ego)
    with pytest.raises(ValueError, match="ego_box: expected one box"):
        scan(cars, ORIGIN, ego_box=np.vstack([ego, ego]))


def test_a_lattice_of_touching_boxes_is_one_solid_block():
    """Eight boxes tiling a 4 x 4 x 3 m block, the sensor level with the shared planes y = 0 and z = 1.5: the
    ray of azimuth 0 and elevation 0 runs along the edge four boxes share. Every ray sees what it sees of the
    single block (the independent reference), in the fast path and the brute force alike."""
    lattice = np.array(
        [[x, y, z, 2.0, 2.0, 1.5, 0.0] for x in (15.0, 17.0) for y in (-1.0, 1.0) for z in (0.75, 2.25)]
    )
    block = np.array([[16.0, 0.0, 1.5, 4.0, 4.0, 3.0, 0.0]])
    pat = BeamPattern(elevations_deg=(-10.0, -5.0, -1.0, 0.0, 1.0, 5.0), azimuth_steps=720, max_range=60.0)
    origin = (0.0, 0.0, 1.5)
    expect = scan(block, origin, pattern=pat, **EXACT)
    for s in (scan(lattice, origin, pattern=pat, **EXACT), scan_reference(lattice, origin, pattern=pat)):
        np.testing.assert_array_equal(s.ring, expect.ring)
        np.testing.assert_array_equal(s.column, expect.column)
        np.testing.assert_allclose(s.points, expect.points, atol=1e-5)
        np.testing.assert_array_equal(s.box_index >= 0, expect.box_index >= 0)
        np.testing.assert_allclose(s.intensity, expect.intensity, atol=1e-6)
    _assert_same_scan(scan(lattice, origin, pattern=pat, **EXACT), scan_reference(lattice, origin, pattern=pat))


def _touching_scene(rng: np.random.Generator) -> tuple[np.ndarray, tuple[float, float, float]]:
    """Two or three boxes sharing face planes that contain the sensor (x, y or z level with it), headings that
    are exact multiples of pi / 2 so the shared planes hold rays of some columns exactly."""
    origin = (0.0, 0.0, float(rng.choice([1.5, 1.8])))
    az = rng.choice([0.0, 0.5, 1.0, 1.5]) * np.pi  # along +x, +y, -x or -y
    d = rng.uniform(8.0, 30.0)
    cx, cy = d * np.cos(az), d * np.sin(az)
    length, width, height = rng.uniform(2, 6), rng.uniform(1, 3), rng.uniform(0.5, 1.5)
    along = np.array([np.cos(az), np.sin(az)])
    across = np.array([-along[1], along[0]])
    boxes = []
    for k in (-1, 1):  # a pair whose shared plane (across = 0) contains the sensor's ray
        c = np.array([cx, cy]) + k * across * width / 2
        boxes.append([c[0], c[1], height / 2, length, width, height, az])
    if rng.random() < 0.5:  # a third box stacked on one, its bottom level with the sensor
        b = list(boxes[0])
        b[2] = origin[2] + height / 2
        boxes.append(b)
    return np.round(np.array(boxes), 12), origin


@pytest.mark.parametrize("seed", range(4))
def test_touching_boxes_fuzz_fast_equals_brute_force(seed):
    pat = BeamPattern(elevations_deg=(-12.0, -6.0, -2.0, 0.0, 2.0), azimuth_steps=360, max_range=80.0)
    rng = np.random.default_rng(seed)
    for _ in range(5):
        boxes, origin = _touching_scene(rng)
        _assert_same_scan(scan(boxes, origin, pattern=pat, **EXACT), scan_reference(boxes, origin, pattern=pat))


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(40))
def test_touching_boxes_fuzz_fast_equals_brute_force_long(seed):
    pat = BeamPattern(elevations_deg=tuple(np.linspace(-15, 3, 19)), azimuth_steps=720, max_range=80.0)
    rng = np.random.default_rng(1000 + seed)
    for _ in range(10):
        boxes, origin = _touching_scene(rng)
        _assert_same_scan(scan(boxes, origin, pattern=pat, **EXACT), scan_reference(boxes, origin, pattern=pat))
