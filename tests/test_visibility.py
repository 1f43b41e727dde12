"""Exact solid angle and spherical visibility against independent references and properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reference import monte_carlo_visibility, rotate_about_z

import simvis
from simvis.scenes import DEFAULT_SENSOR, random_highway_scene

SENSOR = np.array(DEFAULT_SENSOR)


def random_3d_scene(rng: np.random.Generator, n: int) -> np.ndarray:
    """Boxes with any heading anywhere around the origin (they may interpenetrate), plus a box across the
    -x axis (the azimuth seam of azimuth/elevation maps) and one above the sensor."""
    out = []
    while len(out) < n:
        c = rng.uniform(-12, 12, 3)
        s = rng.uniform(0.5, 5, 3)
        if np.all(np.abs(c) < s / 2 + 0.3):
            continue
        out.append([*c, *s, rng.uniform(-np.pi, np.pi)])
    out.append([-9.0, 0.0, 0.2, 3.0, 4.0, 2.0, 0.3])  # straddles azimuth +-180 deg
    out.append([0.4, -0.3, 6.0, 3.0, 3.0, 1.0, 0.7])  # overhead
    return np.array(out)


# ---------------------------------------------------------------------------------------------- solid angle


@pytest.mark.parametrize("a,d", [(0.5, 1.0), (1.0, 1.0), (2.0, 7.5), (10.0, 0.5)])
def test_solid_angle_face_on_square(a, d):
    thin = 1e-9 * d
    box = [[d + thin / 2, 0.0, 0.0, thin, 2 * a, 2 * a, 0.0]]
    expected = 4 * np.arcsin(a**2 / (a**2 + d**2))
    assert simvis.solid_angle(box)[0] == pytest.approx(expected, rel=1e-9)


def test_solid_angle_cube_from_centre_direction_and_rotation():
    # a unit cube seen along its axis: only the near face counts
    box = [[3.5, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0]]
    a, d = 0.5, 3.0
    assert simvis.solid_angle(box)[0] == pytest.approx(4 * np.arcsin(a**2 / (a**2 + d**2)), rel=1e-12)
    # six thin plates on the faces of a cube around the origin each subtend a sixth of the sphere, at any heading
    t = 1e-9
    plates = np.array(
        [[1 + t / 2, 0, 0, t, 2, 2, 0], [-1 - t / 2, 0, 0, t, 2, 2, 0], [0, 1 + t / 2, 0, 2, t, 2, 0],
         [0, -1 - t / 2, 0, 2, t, 2, 0], [0, 0, 1 + t / 2, 2, 2, t, 0], [0, 0, -1 - t / 2, 2, 2, t, 0]]
    )
    assert simvis.solid_angle(plates) == pytest.approx(np.full(6, 4 * np.pi / 6), rel=1e-7)
    turned = plates.copy()
    turned[:, :2] = plates[:, :2] @ np.array([[np.cos(0.7), np.sin(0.7)], [-np.sin(0.7), np.cos(0.7)]])
    turned[:, 6] = 0.7
    assert simvis.solid_angle(turned) == pytest.approx(np.full(6, 4 * np.pi / 6), rel=1e-7)


def test_solid_angle_matches_monte_carlo_hit_fraction():
    rng = np.random.default_rng(3)
    boxes = random_3d_scene(rng, 4)
    from reference import sample_cap, slab_entry

    for b in boxes:
        rel = b[:3]
        r = np.linalg.norm(b[3:6]) / 2
        d = np.linalg.norm(rel)
        half = np.arcsin(min(r / d, 1.0)) if d > r else np.pi
        dirs = sample_cap(rel, half, 200_000, rng)
        frac = np.isfinite(slab_entry(np.zeros(3), dirs, b[None])[0]).mean()
        cap = 2 * np.pi * (1 - np.cos(half))
        assert simvis.solid_angle(b[None])[0] == pytest.approx(frac * cap, rel=0.02)


# ---------------------------------------------------------------------------------------------- Monte Carlo


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("ordering", ["depth", "center"])
def test_exact_matches_monte_carlo_on_highway_scenes(seed, ordering):
    rng = np.random.default_rng(seed)
    boxes = random_highway_scene(rng, 14, extent=45.0)
    exact = simvis.visibility(boxes, SENSOR, ordering=ordering)
    mc, hits = monte_carlo_visibility(boxes, SENSOR, seed=seed, ordering=ordering)
    assert hits.min() >= 40_000
    np.testing.assert_allclose(exact, mc, atol=0.01)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exact_matches_monte_carlo_on_random_3d_scenes(seed):
    rng = np.random.default_rng(100 + seed)
    boxes = random_3d_scene(rng, 8)
    exact = simvis.visibility(boxes, (0, 0, 0))
    mc, hits = monte_carlo_visibility(boxes, (0, 0, 0), seed=seed)
    assert hits.min() >= 40_000
    np.testing.assert_allclose(exact, mc, atol=0.01)


def test_occluders_block_but_are_not_scored_monte_carlo():
    rng = np.random.default_rng(7)
    boxes = random_highway_scene(rng, 8, extent=40.0)
    walls = np.array([[20.0, 9.0, 4.0, 30.0, 1.0, 8.0, 0.0], [-25.0, -8.0, 3.0, 10.0, 6.0, 6.0, 0.4]])
    exact = simvis.visibility(boxes, SENSOR, occluders=walls)
    mc, _ = monte_carlo_visibility(boxes, SENSOR, occluders=walls, seed=7)
    assert exact.shape == (len(boxes),)
    np.testing.assert_allclose(exact, mc, atol=0.01)


def test_interpenetrating_boxes_keep_the_per_ray_answer():
    # a crash: two cars overlapping by 1.5 m, and a truck driven into a car's side
    boxes = np.array(
        [
            [12.0, 1.0, 0.75, 4.5, 1.9, 1.5, 0.0],
            [15.0, 1.6, 0.75, 4.5, 1.9, 1.5, 0.4],
            [9.0, -5.0, 1.9, 12.0, 2.5, 3.8, 0.2],
            [10.0, -7.0, 0.75, 4.5, 1.9, 1.5, 1.3],
            [30.0, 0.0, 0.75, 4.5, 1.9, 1.5, 0.0],
        ]
    )
    exact = simvis.visibility(boxes, SENSOR)
    mc, _ = monte_carlo_visibility(boxes, SENSOR, hits_wanted=60_000, seed=1)
    np.testing.assert_allclose(exact, mc, atol=0.01)
    assert np.all((exact >= 0) & (exact <= 1))


def test_centre_rule_fails_beside_a_long_truck_and_depth_does_not():
    # a car two lanes over, behind a 12 m truck in the adjacent lane whose centre is farther away
    truck = [9.0, 4.0, 1.9, 12.0, 2.5, 3.8, 0.0]
    car = [5.0, 8.0, 0.8, 4.6, 1.9, 1.6, 0.0]
    boxes = np.array([car, truck])
    assert np.linalg.norm(np.array(truck[:3]) - SENSOR) > np.linalg.norm(np.array(car[:3]) - SENSOR)
    depth = simvis.visibility(boxes, SENSOR)
    centre = simvis.visibility(boxes, SENSOR, ordering="center")
    mc, _ = monte_carlo_visibility(boxes, SENSOR, hits_wanted=60_000, seed=2)
    assert centre[0] == 1.0
    assert depth[0] == pytest.approx(mc[0], abs=0.01)
    assert depth[0] < 0.6


# ---------------------------------------------------------------------------------------------- raster


def test_raster_converges_to_exact():
    rng = np.random.default_rng(11)
    boxes = random_highway_scene(rng, 10, extent=35.0)
    exact = simvis.visibility(boxes, SENSOR)
    errs = []
    for res in (0.8, 0.4, 0.2):
        r = simvis.visibility(boxes, SENSOR, method="raster", resolution_deg=res)
        errs.append(np.abs(r - exact).mean())
    assert errs[2] < errs[0]
    assert errs[2] < 0.01
    assert np.abs(r - exact).max() < 0.1


def test_raster_handles_the_seam_and_the_pole():
    boxes = np.array([[-9.0, 0.0, 0.2, 3.0, 4.0, 2.0, 0.3], [0.4, -0.3, 6.0, 3.0, 3.0, 1.0, 0.7], [-15, 0.5, 0, 2, 2, 2, 0]])
    exact = simvis.visibility(boxes, (0, 0, 0))
    r = simvis.visibility(boxes, (0, 0, 0), method="raster", resolution_deg=0.25)
    np.testing.assert_allclose(r, exact, atol=0.01)


# ---------------------------------------------------------------------------------------------- properties

coord = st.floats(-15, 15, allow_nan=False)
size = st.floats(0.3, 6, allow_nan=False)
box_st = st.tuples(coord, coord, st.floats(-3, 5), size, size, size, st.floats(-np.pi, np.pi))


def _scene(raw) -> np.ndarray:
    b = np.array(raw, dtype=float).reshape(-1, 7)
    inside = np.all(np.abs(simvis.boxes.to_local(np.zeros((1, 3)), b)[:, 0]) <= b[:, 3:6] / 2 + 0.05, axis=1)
    return b[~inside]


PROP = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])


@PROP
@given(st.lists(box_st, min_size=1, max_size=9))
def test_values_in_unit_interval_and_lone_box_is_one(raw):
    b = _scene(raw)
    v = simvis.visibility(b)
    assert v.shape == (len(b),) and v.dtype == np.float64
    assert np.all((v >= 0) & (v <= 1))
    for row in b[:3]:
        assert simvis.visibility(row[None])[0] == 1.0


@PROP
@given(st.lists(box_st, min_size=1, max_size=8), box_st)
def test_adding_a_box_never_raises_visibility(raw, extra):
    b = _scene(raw)
    more = _scene(list(raw) + [extra])
    if len(more) == len(b):  # the extra box was kept
        assert np.all(simvis.visibility(more)[: len(b)] <= simvis.visibility(b) + 1e-7)


@PROP
@given(st.lists(box_st, min_size=1, max_size=8), st.floats(-np.pi, np.pi))
def test_rotation_about_the_vertical_axis_changes_nothing(raw, angle):
    b = _scene(raw)
    r = rotate_about_z(b, angle)
    np.testing.assert_allclose(simvis.visibility(r), simvis.visibility(b), atol=1e-7)


@PROP
@given(st.lists(box_st, min_size=1, max_size=8), st.randoms(use_true_random=False))
def test_permuting_rows_permutes_results(raw, rnd):
    b = _scene(raw)
    perm = list(range(len(b)))
    rnd.shuffle(perm)
    np.testing.assert_allclose(simvis.visibility(b[perm]), simvis.visibility(b)[perm], atol=1e-9)


@PROP
@given(st.lists(box_st, min_size=1, max_size=6), st.lists(box_st, min_size=0, max_size=4))
def test_occluders_equal_scoring_them_and_dropping_their_rows(raw, raw_occ):
    b, x = _scene(raw), _scene(raw_occ)
    with_occ = simvis.visibility(b, occluders=x)
    together = simvis.visibility(np.concatenate([b, x]))[: len(b)]
    np.testing.assert_allclose(with_occ, together, atol=1e-9)


# ---------------------------------------------------------------------------------------------- errors


def test_zero_boxes_give_an_empty_array():
    assert simvis.visibility(np.zeros((0, 7))).shape == (0,)
    assert simvis.visibility([]).shape == (0,)
    assert simvis.solid_angle([]).shape == (0,)


@pytest.mark.parametrize(
    "boxes,match",
    [
        (np.zeros((3, 6)), r"expected shape \(N, 7\)"),
        ([1, 2, 3, 4, 5, 6, 7], "single row"),
        ([[5, 0, 0, 1, 1, 1, 0], [5, np.nan, 0, 1, 1, 1, 0]], r"boxes row 1: column 'y' is nan"),
        ([[5, 0, 0, 1, 1, 1, np.inf]], r"boxes row 0: column 'heading' is inf"),
        ([[5, 0, 0, 1, 1, 1, 0], [9, 0, 0, 1, 0, 1, 0]], r"boxes row 1: size 'dy' is 0.0"),
        ([[5, 0, 0, 1, 1, -2, 0]], r"boxes row 0: size 'dz' is -2.0"),
        ([[5, 0, 0, 1, 1, 1, 0], [0.5, 0, 0, 4, 2, 2, 0]], r"boxes row 1: the origin .* inside"),
        ([["a", 0, 0, 1, 1, 1, 0]], "cannot be read"),
        ([[5, 0, 0, 1, 1, 1, 0], [1e150, 0, 0, 1, 1, 1, 0]], r"boxes row 1: column 'x' is 1e\+150 \(beyond"),
    ],
)
def test_bad_input_names_the_row(boxes, match):
    with pytest.raises(ValueError, match=match):
        simvis.visibility(boxes)


def test_bad_occluders_origin_and_options():
    ok = [[5, 0, 0, 1, 1, 1, 0]]
    with pytest.raises(ValueError, match=r"occluders row 0: the origin"):
        simvis.visibility(ok, occluders=[[0, 0, 0, 2, 2, 2, 0]])
    with pytest.raises(ValueError, match="origin"):
        simvis.visibility(ok, origin=(0, np.nan, 0))
    with pytest.raises(ValueError, match="origin"):
        simvis.visibility(ok, origin=(0, 0))
    with pytest.raises(ValueError, match="ordering"):
        simvis.visibility(ok, ordering="nearest")
    with pytest.raises(ValueError, match="method"):
        simvis.visibility(ok, method="fast")
    with pytest.raises(ValueError, match="resolution_deg"):
        simvis.visibility(ok, method="raster", resolution_deg=0)


def test_visibility_level_bins():
    v = [0.0, 0.39, 0.4, 0.59, 0.6, 0.8, 1.0]
    np.testing.assert_array_equal(simvis.visibility_level(v), [1, 1, 2, 2, 3, 4, 4])
    with pytest.raises(ValueError, match="index 1"):
        simvis.visibility_level([0.5, 1.2])


def test_broad_phase_finds_exactly_the_overlapping_bounds():
    from simvis.occlusion import candidate_pairs
    from simvis.spherical import box_chart_polygons

    rng = np.random.default_rng(4)
    boxes = np.concatenate([random_highway_scene(rng, 60), random_3d_scene(rng, 10)])
    n_targets = 50
    pb, pf, polys, _ = box_chart_polygons(boxes, SENSOR)
    import shapely

    bounds = shapely.bounds(polys)
    pa, pq = candidate_pairs(pb, pf, bounds, n_targets)
    got = {frozenset(x) for x in zip(pa.tolist(), pq.tolist())}
    want = {
        frozenset((p, q))
        for p in range(len(polys))
        for q in range(p + 1, len(polys))
        if (pb[p] < n_targets or pb[q] < n_targets) and pf[p] == pf[q]
        and bounds[p, 0] < bounds[q, 2] and bounds[q, 0] < bounds[p, 2]
        and bounds[p, 1] < bounds[q, 3] and bounds[q, 1] < bounds[p, 3]
    }
    assert got == want and len(got) == len(pa)


@PROP
@given(st.lists(box_st, min_size=1, max_size=6))
def test_chart_polygons_tile_each_box_exactly(raw):
    """The per-face polygons of a box add up to its solid angle (front faces, computed without charts), also
    for boxes so near that the origin is inside their bounding sphere."""
    from simvis.occlusion import visible_regions

    b = _scene(raw)
    r = visible_regions(b)
    total = np.bincount(r.box, weights=r.area, minlength=len(b))
    np.testing.assert_allclose(total, simvis.solid_angle(b), rtol=1e-9, atol=1e-12)


def test_near_field_box_beside_an_overhead_box():
    # found by the rotation property: a box whose bounding sphere holds the origin reaches faces its cap misses
    from simvis.occlusion import visible_regions

    b = np.array([[0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 0.0], [1.375, -0.5, 0.0, 3.0, 2.0, 2.0, 0.5]])
    r = visible_regions(b)
    np.testing.assert_allclose(np.bincount(r.box, weights=r.area), simvis.solid_angle(b), rtol=1e-9)
    mc, _ = monte_carlo_visibility(b, (0, 0, 0), hits_wanted=400_000, seed=5)
    np.testing.assert_allclose(simvis.visibility(b), mc, atol=0.002)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(5))
def test_exact_matches_monte_carlo_on_dense_highway_scenes_slow(seed):
    """The slow version of the Monte Carlo check: 40 boxes over +-80 m, more hits per box."""
    rng = np.random.default_rng(1000 + seed)
    boxes = random_highway_scene(rng, 40)
    exact = simvis.visibility(boxes, SENSOR)
    mc, hits = monte_carlo_visibility(boxes, SENSOR, hits_wanted=80_000, seed=seed)
    assert hits.min() >= 80_000
    np.testing.assert_allclose(exact, mc, atol=0.01)


@pytest.mark.slow
@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(st.lists(box_st, min_size=1, max_size=9), st.floats(-np.pi, np.pi))
def test_rotation_and_tiling_many_examples_slow(raw, angle):
    """The slow version of the rotation and tiling properties (400 examples each run)."""
    from simvis.occlusion import visible_regions

    b = _scene(raw)
    r = rotate_about_z(b, angle)
    np.testing.assert_allclose(simvis.visibility(r), simvis.visibility(b), atol=1e-7)
    reg = visible_regions(b)
    np.testing.assert_allclose(np.bincount(reg.box, weights=reg.area, minlength=len(b)), simvis.solid_angle(b),
                               rtol=1e-9, atol=1e-12)


# ---------------------------------------------------------------------------------------------- sensor policy


def test_contains_sensor_policies():
    ego = [0.0, 0.0, 0.75, 4.5, 1.9, 1.5, 0.0]  # contains the sensor at (0, 0, 1)
    car = [10.0, 0.0, 0.75, 4.5, 1.9, 1.5, 0.0]
    behind = [20.0, 0.0, 0.75, 4.5, 1.9, 1.5, 0.0]  # hidden by car: its near face is covered
    o = (0.0, 0.0, 1.0)
    base = simvis.visibility([car, behind], o)
    with pytest.raises(ValueError, match=r"boxes row 0: the origin .* inside.*contains_sensor"):
        simvis.visibility([ego, car, behind], o)
    np.testing.assert_array_equal(simvis.visibility([ego, car, behind], o, contains_sensor="zero"), [0.0, *base])
    np.testing.assert_array_equal(simvis.visibility([car, ego, behind], o, contains_sensor="one"),
                                  [base[0], 1.0, base[1]])
    np.testing.assert_array_equal(simvis.visibility([car, ego, behind], o, contains_sensor="drop"), base)
    assert simvis.contains_origin(np.array([car, ego, behind]), np.array(o)).tolist() == [False, True, False]
    # an occluder containing the sensor is dropped under every policy but "raise"
    with pytest.raises(ValueError, match=r"occluders row 0: the origin"):
        simvis.visibility([car, behind], o, occluders=[ego])
    for policy in ("zero", "one", "drop"):
        np.testing.assert_array_equal(simvis.visibility([car, behind], o, occluders=[ego], contains_sensor=policy),
                                      base)
    with pytest.raises(ValueError, match="contains_sensor"):
        simvis.visibility([car], o, contains_sensor="ignore")
    # all boxes contain the sensor
    assert simvis.visibility([ego], o, contains_sensor="drop").shape == (0,)
    np.testing.assert_array_equal(simvis.visibility([ego], o, contains_sensor="zero"), [0.0])


def test_wrap_angle_interval_and_to_local():
    a = np.array([-np.pi, np.pi, 0.0, 3 * np.pi, -3 * np.pi, 2 * np.pi, 1e-300, -1e-300, 7.0, -7.0])
    w = simvis.wrap_angle(a)
    assert np.all((w > -np.pi) & (w <= np.pi))
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    assert w[0] == np.pi and w[1] == np.pi and w[5] == 0.0
    assert isinstance(simvis.wrap_angle(4.0), float)
    rng = np.random.default_rng(0)
    big = rng.uniform(-100, 100, 1000)
    wb = simvis.wrap_angle(big)
    assert np.all((wb > -np.pi) & (wb <= np.pi)) and np.allclose(np.exp(1j * wb), np.exp(1j * big))
    # to_local: a box turned by 90 degrees sees +y of the world as its +x
    box = np.array([[1.0, 2.0, 3.0, 4.0, 2.0, 1.0, np.pi / 2]])
    np.testing.assert_allclose(simvis.to_local([[1.0, 3.0, 3.5]], box)[0, 0], [1.0, 0.0, 0.5], atol=1e-12)


# ---------------------------------------------------------------------------------------------- refused input


@pytest.mark.parametrize(
    "boxes,match",
    [
        (np.zeros((3, 0)), r"boxes: expected shape \(N, 7\), got the empty shape \(3, 0\)"),
        (np.zeros((0, 7, 3)), r"empty shape \(0, 7, 3\)"),
        (np.zeros((0, 0)), r"empty shape \(0, 0\)"),
        (np.array([[10, 0, 0, 1, 1, 1, 0]], dtype=complex), "complex"),
        ([[10, 0, 0, 1 + 1j, 1, 1, 0]], "complex"),
        (np.ma.masked_array([[10.0, 0, 0, 1, 1, 1, 0]], mask=[[0, 0, 0, 1, 0, 0, 0]]), r"entry \(0, 3\) is masked"),
        ([[10, 0, 0, 1, 1, 1, 0], [10, 5, 0, 5e-324, 1, 1, 0]], r"boxes row 1: size 'dx' is 5e-324 \(must be at"),
        ([[1e6, 0, 0, 1e-7, 1, 1, 0]], r"boxes row 0: size 'dx' is 1e-07"),
        (np.ones((2, 7), dtype=bool), "booleans"),
    ],
)
def test_silently_changed_input_is_refused(boxes, match):
    with pytest.raises(ValueError, match=match):
        simvis.visibility(boxes)


def test_unmasked_masked_array_and_tiny_but_resolvable_boxes_are_accepted():
    b = np.ma.masked_array([[10.0, 0, 0, 1, 1, 1, 0]], mask=False)
    assert simvis.visibility(b)[0] == 1.0
    # a 1 micrometre box 1 m away, hidden behind a 1 mm plate: exact keeps it (0), also under occluders=
    v = simvis.visibility([[1.0, 0, 0, 1e-6, 1e-6, 1e-6, 0], [0.5, 0, 0, 1e-3, 1e-3, 1e-3, 0]])
    np.testing.assert_array_equal(v, [0.0, 1.0])


@pytest.mark.parametrize("method", ["exact", "exact-shapely", "raster"])
@pytest.mark.parametrize("res,match", [(True, "not a number"), ("0.1", "not a number"), (None, "not a number"),
                                       (0.0, r"must be in \(0, 10\]"), (np.nan, "must be in"), (11, "must be in"),
                                       (1j, "not a number")])
def test_resolution_deg_is_checked_for_every_method(method, res, match):
    with pytest.raises(ValueError, match=rf"resolution_deg: .*{match}"):
        simvis.visibility([[10, 0, 0, 1, 1, 1, 0]], method=method, resolution_deg=res)


def test_origin_refuses_complex_and_masked():
    with pytest.raises(ValueError, match="origin: complex"):
        simvis.visibility([[10, 0, 0, 1, 1, 1, 0]], origin=np.array([0, 0, 1j]))
    with pytest.raises(ValueError, match="origin: entry"):
        simvis.visibility([[10, 0, 0, 1, 1, 1, 0]], origin=np.ma.masked_array([0.0, 0, 0], mask=[0, 1, 0]))


def test_import_simvis_and_visibility_need_no_heavy_dependencies():
    import subprocess
    import sys

    code = ("import sys, simvis; simvis.visibility([[10, 0, 0, 1, 1, 1, 0], [20, 0, 0, 2, 2, 2, 0]]); "
            "simvis.visibility_many([[[10, 0, 0, 1, 1, 1, 0]]]); "
            "print(sorted(m for m in ('torch', 'highway_env', 'gymnasium', 'matplotlib', 'simvis.plot', "
            "'simvis.lidar', 'simvis.detect', 'stable_baselines3') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
