"""Adversarial tests of ``simvis.visibility`` (exact method, both orderings, occluders).

Degenerate and unusual configurations -- collinear chart edges, touching and interpenetrating boxes, cube-face
boundaries and corners, the poles, edge-on faces, extreme sizes and distances, many boxes -- checked against
the Monte Carlo reference of ``tests/reference.py`` (tolerance 0.01 with >= 40k hits per box) and against the
invariants (values in [0, 1], a lone box is exactly 1, adding a box never raises another's visibility,
rotation about the vertical axis through the origin, permutation equivariance, ``occluders=X`` equals scoring X
and dropping its rows, the same box written with another heading).

Reference ties: the reference counts a tie (equal entry depth) as visible, but it tests ``t_me <= t_min``
exactly, so where two boxes with different headings share a face plane the tie is decided by rounding in the
two slab tests. Scenes with shared faces use ``mc_ties``, the same ray casting (the reference's own
``slab_entry`` and ``sample_cap``) with a relative tie tolerance of 1e-9.

The last section holds the reproducers of three bugs this file found (fixed in 74b7610), as regressions.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reference import monte_carlo_visibility, rotate_about_z, sample_cap, slab_entry

import simvis
from simvis.boxes import points_in_boxes
from simvis.occlusion import visible_regions

SENSOR = np.array([0.0, 0.0, 1.8])
ORIGIN = np.zeros(3)
PI = np.pi


def car(x, y, heading=0.0, z=0.75):
    return [x, y, z, 4.5, 1.9, 1.5, heading]


def mc_ties(boxes, origin, occluders=None, hits_wanted=40_000, seed=0, rtol=1e-9):
    """Depth-order Monte Carlo visibility like ``monte_carlo_visibility``, with ties (entry depths within
    ``rtol``) counted as visible whatever the rounding of the slab tests."""
    rng = np.random.default_rng(seed)
    origin = np.asarray(origin, dtype=float)
    boxes = np.asarray(boxes, dtype=float)
    allb = boxes if occluders is None else np.concatenate([boxes, np.asarray(occluders, dtype=float)])
    rel = allb[:, :3] - origin
    dist = np.linalg.norm(rel, axis=1)
    axes = rel / dist[:, None]
    halves = np.arcsin(np.minimum(np.linalg.norm(allb[:, 3:6], axis=1) / 2 / dist, 1.0))
    vis, hits = np.ones(len(boxes)), np.zeros(len(boxes), dtype=int)
    for i in range(len(boxes)):
        cand = np.flatnonzero(np.arccos(np.clip(axes @ axes[i], -1, 1)) <= halves + halves[i] + 1e-9)
        me = int(np.flatnonzero(cand == i)[0])
        own_total = first_total = 0
        while own_total < hits_wanted:
            t = slab_entry(origin, sample_cap(axes[i], halves[i], 40_000, rng), allb[cand])
            own = np.isfinite(t[me])
            own_total += int(own.sum())
            first_total += int((own & (t[me] <= t.min(axis=0) * (1 + rtol))).sum())
        hits[i], vis[i] = own_total, first_total / own_total
    return vis, hits


def assert_matches_mc(boxes, origin, ordering="depth", occluders=None, seed=0, ties=False):
    boxes = np.asarray(boxes, dtype=float)
    occ = None if occluders is None else np.asarray(occluders, dtype=float)
    exact = simvis.visibility(boxes, origin, ordering=ordering, occluders=occ)
    if ties:
        assert ordering == "depth"
        mc, hits = mc_ties(boxes, origin, occluders=occ, seed=seed)
    else:
        mc, hits = monte_carlo_visibility(boxes, origin, occluders=occ, seed=seed, ordering=ordering)
    assert hits.min() >= 40_000
    assert exact.shape == (len(boxes),)
    assert np.all((exact >= 0) & (exact <= 1))
    np.testing.assert_allclose(exact, mc, atol=0.01)
    return exact


rotate = rotate_about_z


def _at_azimuth(az_deg, dist, size, el_deg=0.0, heading=None):
    a, e = np.radians(az_deg), np.radians(el_deg)
    d = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    return [*(dist * d), size, size, size, a if heading is None else heading]


# ------------------------------------------------------------------------------ scenes against Monte Carlo

SCENES = {
    # identical cars in a lane: identical widths/heights make chart edges exactly collinear
    "lane_of_identical_cars": ([car(10 * k, 0) for k in range(1, 6)], SENSOR),
    "adjacent_lane_identical_cars": ([car(8 * k, 3.5) for k in range(1, 6)], SENSOR),
    # gap 0
    "touching_side_by_side": ([car(10, 0), car(10, 1.9), car(10, -1.9)], SENSOR),
    "touching_stacked": ([car(10, 0), car(10, 0, z=2.25), car(20, 0)], SENSOR),
    "touching_bumper_to_bumper": ([car(10, 3.5), car(14.5, 3.5), car(19, 3.5), car(10, 0), car(14.5, 0)], SENSOR),
    # cube-face boundaries (azimuth 45, 135, ..., 180 deg) and cube corners (elevation +-35.26 deg)
    "cube_face_boundaries": (
        [_at_azimuth(az, d, s) for az in (45, 135, -45, -135, 180) for d, s in ((10, 2), (20, 3))]
        + [[15 * np.cos(np.radians(az)), 15 * np.sin(np.radians(az)), 0.3, 2, 2, 2, 0] for az in (45, -135)],
        ORIGIN,
    ),
    "cube_corners": (
        [_at_azimuth(45, 10 * np.sqrt(3), 2, 35.26439, PI / 4), _at_azimuth(45, 20 * np.sqrt(3), 3, 35.26439),
         _at_azimuth(135, 10 * np.sqrt(3), 2, -35.26439, 0.0), _at_azimuth(135, 17 * np.sqrt(3), 3, -35.26439, 0.2)],
        ORIGIN,
    ),
    # corners exactly on the cube-corner rays +-(1, 1, 1): boxes on the diagonal, the near one hides the next
    "cube_corner_rays": (
        [[1.25, 1.25, 1.25, 0.5, 0.5, 0.5, 0], [2.5, 2.5, 2.5, 1, 1, 1, 0], [4, 4, 4, 1.5, 1.5, 1.5, 0.3],
         [-1.25, -1.25, -1.25, 0.5, 0.5, 0.5, 0], [-2.5, -2.5, -2.5, 1, 1, 1, 0], [-2.5, -3, -3, 1, 1, 1, 0]],
        ORIGIN,
    ),
    # the poles
    "overhead_stack": ([[0, 0, 5, 2, 2, 1, 0], [0, 0, 8, 4, 4, 1, 0.3], [0.5, 0.5, 10, 6, 6, 1, 0.5]], ORIGIN),
    "below_stack": ([[0, 0, -5, 2, 2, 1, 0], [0, 0, -8, 4, 4, 1, 0.3], [0.5, 0.5, -10, 6, 6, 1, 0.5]], ORIGIN),
    "overhead_off_axis": ([[1.5, 0, 5, 2, 2, 1, 0], [0, 1.5, 8, 4, 4, 1, 0.3]], ORIGIN),
    "bridge_across_the_vertical_axis": (
        [[0, 0, 6, 10, 30, 1, 0], [10, 0, 0.75, 4.5, 1.9, 1.5, 0], [0, 0, 9, 3, 3, 1, 0.2]], SENSOR),
    # edge-on faces (exact in floating point): sensor at the height of tops, of bottoms, in a side plane
    "sensor_at_roof_height": (
        [[10, 0, 0.75, 4.5, 1.9, 1.5, 0], [20, 0.5, 0.75, 4.5, 1.9, 1.5, 0], [15, 3, 1.5, 4.5, 1.9, 3, 0]],
        (0, 0, 1.5)),
    "sensor_at_bottom_height": (
        [[10, 0, 2.25, 4.5, 1.9, 1.5, 0], [20, 0.5, 2.25, 4.5, 1.9, 1.5, 0], [15, 3, 1.5, 4.5, 1.9, 3, 0]],
        (0, 0, 1.5)),
    "sensor_in_side_planes": (
        [[10, 0.95, 0.75, 4.5, 1.9, 1.5, 0], [20, 0.95, 0.75, 4.5, 1.9, 1.5, 0],
         [30, -0.95, 0.75, 4.5, 1.9, 1.5, 0]], SENSOR),
    # extreme sizes and distances
    "thin_plates": ([[10, 0, 0.5, 4, 2, 0.01, 0], [12, 0, 0.3, 4, 2, 0.01, 0], [10, 2, 1, 0.01, 2, 2, 0]], SENSOR),
    "huge_wall_500m": ([[0, 5, 5, 500, 1, 10, 0], [10, 8, 0.75, 4.5, 1.9, 1.5, 0], [-30, 3, 0.75, 4.5, 1.9, 1.5, 0]],
                       SENSOR),
    "huge_block_500m": ([[260, 0, 0, 500, 500, 500, 0], [5, 0, 0.75, 4.5, 1.9, 1.5, 0]], SENSOR),
    "ground_slab_under_the_sensor": ([[0, 0, -1, 500, 500, 1, 0], [10, 0, 0.75, 4.5, 1.9, 1.5, 0]], SENSOR),
    "tiny_boxes_at_300m": ([[300, 0, 1.8, 0.3, 0.3, 0.3, 0], [300.5, 0.1, 1.8, 0.3, 0.3, 0.3, 0],
                            [299, 0.05, 1.8, 0.3, 0.3, 0.3, 0.7], [200, 0, 0.75, 4.5, 1.9, 1.5, 0]], SENSOR),
    "far_boxes_at_10km": ([[1e4, 0, 0, 5, 5, 5, 0], [2e4, 0, 0, 10, 10, 10, 0.3]], SENSOR),
    # headings of exactly 0, pi/2, pi, -pi (no face plane through the sensor)
    "exact_headings": (
        [car(10, 0.4, 0.0), car(14, 0.6, PI), car(12, -2.5, -PI), car(9, 2.6, PI / 2), car(16, 2.0, -PI / 2)],
        SENSOR),
}


# scenes where the centre rule gives other values than the depth order, and a few where it must not
CENTER_MC = {"exact_headings", "ground_slab_under_the_sensor", "huge_wall_500m", "cube_face_boundaries",
             "overhead_stack", "touching_bumper_to_bumper", "sensor_at_roof_height"}


@pytest.mark.parametrize("name", sorted(SCENES))
def test_degenerate_scenes_match_monte_carlo(name):
    boxes, origin = SCENES[name]
    depth = assert_matches_mc(boxes, origin)
    if name in CENTER_MC:
        assert_matches_mc(boxes, origin, ordering="center")
    else:
        # the nearer centre is also first along every shared ray here (checked against the centre-order
        # Monte Carlo once; repeating it would double this file's run time)
        np.testing.assert_allclose(simvis.visibility(boxes, origin, ordering="center"), depth, atol=1e-12)


INTERPENETRATING = {
    # (boxes, origin, expected exact values where the per-ray answer is obvious)
    "duplicate_boxes": ([car(10, 0), car(10, 0)], [1.0, 1.0]),
    "three_copies": ([car(10, 0)] * 3, [1.0] * 3),
    "one_inside_another": ([car(10, 0), [10, 0, 0.75, 2, 1, 1, 0]], [1.0, 0.0]),
    "inside_sharing_the_bottom": ([car(10, 0), [10, 0, 0.35, 4.5, 1.9, 0.7, 0]], [1.0, None]),
    "crossing_at_right_angles": ([car(10, 0), car(10, 0, PI / 2)], None),
    "crossing_at_45_deg": ([car(10, 2), car(10, 2, PI / 4)], None),
    "crash_nose_into_side": ([car(12, 1.0), car(14.2, 2.2, 1.2), car(25, 0.5)], None),
}


@pytest.mark.parametrize("name", sorted(INTERPENETRATING))
def test_interpenetrating_boxes_match_monte_carlo(name):
    boxes, expected = INTERPENETRATING[name]
    exact = assert_matches_mc(boxes, SENSOR, ties=True)
    if expected is not None:
        for v, e in zip(exact, expected):
            if e is not None:
                assert v == pytest.approx(e, abs=1e-9)


OCCLUDED = {
    "occluder_equal_to_the_target": ([car(10, 0)], [car(10, 0)]),
    "occluder_containing_the_target": ([car(10, 0)], [[10, 0, 1, 6, 3, 2, 0]]),
    "occluder_inside_the_target": ([car(10, 0)], [[10, 0, 0.75, 2, 1, 1, 0]]),
    "occluder_crossing_targets": ([car(10, 0), [20, 0.5, 0.75, 4.5, 1.9, 1.5, 0]], [car(10, 0, PI / 2)]),
    "wall_through_targets": ([car(10, 0), [14, 3, 0.75, 4.5, 1.9, 1.5, 0.3]], [[12, 0, 2, 0.3, 30, 4, 0]]),
    "ground_slab_occluder": ([car(10, 0)], [[0, 0, -0.5, 200, 200, 1.0, 0]]),
    "touching_occluders": ([car(10, 0)], [car(10, 1.9), [6.75, 0, 0.75, 2, 1.9, 1.5, 0]]),
}


@pytest.mark.parametrize("name", sorted(OCCLUDED))
def test_occluders_overlapping_targets_match_monte_carlo(name):
    boxes, occ = OCCLUDED[name]
    assert_matches_mc(boxes, SENSOR, occluders=occ, ties=True)
    # occluders=X is the same as scoring X and dropping its rows
    together = simvis.visibility(np.concatenate([boxes, occ]), SENSOR)[: len(boxes)]
    np.testing.assert_allclose(simvis.visibility(boxes, SENSOR, occluders=occ), together, atol=1e-9)


# ------------------------------------------------------------------------------ exact values


@pytest.mark.parametrize("ordering", ["depth", "center"])
def test_equal_angular_widths_far_away_give_the_analytic_share(ordering):
    # two face-on cubes at 1000 km, the far one twice the size at twice the distance: their near faces have
    # exactly the same angular width (collinear chart edges); vertically the far one's face spans
    # [-6.8, 3.2] / (2e6 - 5) and the near one's [-8.6, 1.4] / (2e6 - 5), so 1.8 of its 10 stay visible
    boxes = [[1e6, 0, 0, 5, 5, 5, 0], [2e6, 0, 0, 10, 10, 10, 0]]
    v = simvis.visibility(boxes, SENSOR, ordering=ordering)
    np.testing.assert_allclose(v, [1.0, 0.18], atol=1e-6)


@pytest.mark.parametrize("ordering", ["depth", "center"])
@pytest.mark.parametrize("heading", [0.0, 0.4, PI / 2, -PI])
def test_a_scaled_copy_behind_has_the_same_cone_and_is_hidden_exactly(ordering, heading):
    # scaling a box about the origin keeps its cone: the copy at twice the distance is exactly covered
    near = np.array([6.0, 2.0, 1.0, 1.5, 0.8, 0.6, heading])
    far = near.copy()
    far[:6] *= 2
    np.testing.assert_allclose(simvis.visibility([near, far], ORIGIN, ordering=ordering), [1.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(simvis.visibility([far, near], ORIGIN, ordering=ordering), [0.0, 1.0], atol=1e-9)


def test_micrometre_boxes_on_one_ray():
    v = simvis.visibility([[10, 0, 1.8, 1e-6, 1e-6, 1e-6, 0], [20, 0, 1.8, 1e-6, 1e-6, 1e-6, 0]], SENSOR)
    np.testing.assert_array_equal(v, [1.0, 0.0])


def test_box_touching_the_sensor_hides_its_half_of_the_sphere():
    v = simvis.visibility([[1.0 + 1e-9, 0, 1.8, 2, 2, 2, 0], [5, 0, 1.8, 1, 1, 1, 0], [-5, 0, 1.8, 1, 1, 1, 0]],
                          SENSOR)
    np.testing.assert_allclose(v, [1.0, 0.0, 1.0], atol=1e-12)


def test_300_boxes_in_a_row():
    # cars in three lanes, 300 in all: the first 7 against Monte Carlo and against fewer boxes (monotonicity)
    boxes = np.array([car(8 + 6 * k, 3.5 * (k % 3 - 1)) for k in range(300)])
    v = simvis.visibility(boxes, SENSOR)
    assert v.shape == (300,) and np.all((v >= 0) & (v <= 1))
    np.testing.assert_array_equal(v[:3], 1.0)
    first = simvis.visibility(boxes[:7], SENSOR)
    assert np.all(v[:7] <= first + 1e-7)
    mc, hits = monte_carlo_visibility(boxes[:7], SENSOR, seed=3)
    assert hits.min() >= 40_000
    np.testing.assert_allclose(first, mc, atol=0.01)
    # one lane, bumper to bumper
    lane = np.array([car(3 + 4.5 * k, 3.5) for k in range(300)])
    w = simvis.visibility(lane, SENSOR)
    assert w[0] == 1.0 and np.all((w >= 0) & (w <= 1))
    np.testing.assert_allclose(w[:6], simvis.visibility(lane[:6], SENSOR), atol=1e-12)  # no car hides one nearer


def test_sensor_on_a_surface_within_rounding_is_rejected():
    # 2.2e-16 outside the box's -x face: the sensor touches the box, whose cone would be a whole hemisphere
    with pytest.raises(ValueError, match=r"boxes row 1: the origin .* inside"):
        simvis.visibility([car(10, 0), [1.0000000000000002, 0, 0, 2, 2, 2, 0]], ORIGIN)
    with pytest.raises(ValueError, match=r"occluders row 0: the origin .* inside"):
        simvis.visibility([car(10, 0)], ORIGIN, occluders=[[0.0, 0.0, 1.0000000000000002, 2, 2, 2, PI]])


def test_lone_boxes_in_degenerate_places_are_exactly_one():
    lone = [box for boxes, _ in SCENES.values() for box in boxes] + [
        [1.0 + 1e-9, 0, 1.8, 2, 2, 2, 0], [0, 0, 1e6, 1, 1, 1, 0], [0, 0, -1e6, 1, 1, 1, 0.3]]
    for box in lone:
        assert simvis.visibility([box], SENSOR)[0] == 1.0
        assert simvis.visibility([box], SENSOR, ordering="center")[0] == 1.0


# ------------------------------------------------------------------------------ properties on lattices

# Lattice scenes: centres on half-integers, sizes 0.5, 1.5 or 2.5, headings multiples of pi/2 (0, pi and -pi
# all present). Boxes touch, share faces, duplicate each other, interpenetrate, put corners exactly on the
# cube-face boundaries |x| = |y|; faces lie on odd quarters, so no face plane passes through the sensor (edge-on
# faces within rounding are the subject of the regression tests below).
HEADINGS = [0.0, PI / 2, PI, -PI, -PI / 2]
lattice_box = st.tuples(
    st.integers(-10, 9), st.integers(-10, 9), st.integers(-2, 3),
    st.sampled_from([0.5, 1.5, 2.5]), st.sampled_from([0.5, 1.5, 2.5]), st.sampled_from([0.5, 1.5, 2.5]),
    st.sampled_from(HEADINGS),
)
sensor_height = st.sampled_from([0.0, 0.5, 1.0])
LATTICE = settings(max_examples=25, deadline=None, derandomize=True,
                   suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])


def lattice_scene(raw, z0):
    b = np.array([[x + 0.5, y + 0.5, z + 0.5, dx, dy, dz, h] for x, y, z, dx, dy, dz, h in raw], dtype=float)
    origin = np.array([0.0, 0.0, z0])
    return b[~points_in_boxes(origin[None], b)[:, 0]], origin


@LATTICE
@given(st.lists(lattice_box, min_size=2, max_size=9), sensor_height, st.randoms(use_true_random=False))
def test_lattice_invariants(raw, z0, rnd):
    b, o = lattice_scene(raw, z0)
    if len(b) == 0:
        return
    for ordering in ("depth", "center"):
        v = simvis.visibility(b, o, ordering=ordering)
        assert np.all((v >= 0) & (v <= 1))
        for angle in (PI / 2, PI, -PI / 2, 0.3, -2.0):
            np.testing.assert_allclose(simvis.visibility(rotate(b, angle), o, ordering=ordering), v, atol=1e-7)
        k = rnd.randrange(len(b))
        rest = np.delete(b, k, axis=0)
        np.testing.assert_allclose(
            simvis.visibility(rest, o, ordering=ordering, occluders=b[k:k + 1]), np.delete(v, k), atol=1e-9)
        # adding a box (the last row, which keeps the other rows' order) never raises another's visibility
        assert np.all(v[:-1] <= simvis.visibility(b[:-1], o, ordering=ordering) + 1e-7)
        perm = list(range(len(b)))
        rnd.shuffle(perm)
        np.testing.assert_allclose(simvis.visibility(b[perm], o, ordering=ordering), v[perm], atol=1e-9)
    v = simvis.visibility(b, o)
    assert np.all(v[1:] <= simvis.visibility(b[1:], o) + 1e-7)
    # the same boxes written with other headings: h + pi (same box), h + pi/2 with dx and dy swapped
    same = b.copy()
    same[:, 6] = np.where(b[:, 6] > 0, b[:, 6] - PI, b[:, 6] + PI)
    np.testing.assert_allclose(simvis.visibility(same, o), v, atol=1e-7)
    turned = b.copy()
    turned[:, 3], turned[:, 4], turned[:, 6] = b[:, 4], b[:, 3], b[:, 6] + PI / 2
    np.testing.assert_allclose(simvis.visibility(turned, o), v, atol=1e-7)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_lattice_scenes_match_monte_carlo(seed):
    rng = np.random.default_rng(1000 + seed)
    o = np.array([0.0, 0.0, [0.0, 0.5, 1.0][seed % 3]])
    raw = [(*rng.integers(-6, 6, 2), rng.integers(-2, 3), *rng.choice([0.5, 1.5, 2.5], 3), rng.choice(HEADINGS))
           for _ in range(6)]
    b, o = lattice_scene(raw, o[2])
    assert_matches_mc(b, o, seed=seed, ties=True)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(st.floats(-PI, PI), st.floats(2.0, 40.0), st.floats(0.2, 3.0))
def test_same_box_any_heading_spelling(az, dist, width):
    # a car and a truck beside it, each written with heading h, h + pi, h - pi and h + 2 pi
    truck = [dist * np.cos(az), dist * np.sin(az), 1.9, 12.0, 2.5, 3.8, az + 0.1]
    other = [truck[0] + 3 * np.cos(az) + width, truck[1] + 3 * np.sin(az) + 1.5, 0.8, 4.6, 1.9, 1.6, -az]
    b = np.array([truck, other, [2 * truck[0], 2 * truck[1], 1.0, 4.5, 1.9, 1.5, az]])
    b = b[~points_in_boxes(SENSOR[None], b)[:, 0]]
    v = simvis.visibility(b, SENSOR)
    for shift in (PI, -PI, 2 * PI):
        s = b.copy()
        s[:, 6] += shift
        np.testing.assert_allclose(simvis.visibility(s, SENSOR), v, atol=1e-7)


# ------------------------------------------------------------------------------ regressions of reported bugs

# Bugs 1-3 were found by this file and fixed in 74b7610; the tests below were strict xfails until then.

# Bug 1: a box with a face in a coordinate plane through the sensor (x, y or z equal to the sensor's) that
# rounding puts a few ulp on the near side: its corners' components along that cube face's axis are ~1e-16, so
# ``box_chart_polygons`` takes the "whole box ahead of the face" path and projects them gnomonically to ~1e16
# in the chart. That polygon is valid, but ``shapely.clip_by_rect`` (GEOS 3.14 RectangleIntersection) clips it
# wrongly at such coordinates (here nearly the complement: up to x13 the box's solid angle), and the wrong
# polygon hides unrelated boxes (``shapely.intersection`` with the square gives the right polygon). Fixed by
# clipping boxes with corners near a face's plane exactly in 3D. Typical triggers: a roof 1 ulp below the
# sensor height, any face at x = 0 or y = 0 after a rotation (cos(pi/2) = 6e-17).

EDGE_ULP_BOXES = [
    # (box, origin): faces at -2.2e-16 of the sensor's x, z, z
    ([-1.5000000000000002, -3.0, 0.5, 3.0, 1.0, 0.5, 0.0], ORIGIN),
    ([1.7079328270985457, 3.2293763007352965, -1.883845865670361, 0.8977260848078789, 2.4480607035278683,
      3.7676917313407214, 0.0], ORIGIN),
    # a 3 m tall box whose roof is at 1.7999999999999998 with the sensor at 1.8
    ([-2.194109646734095, 4.394745467314806, 0.2999999999999998, 4.5, 1.9, 3.0, 0.9246708494744524], SENSOR),
]


@pytest.mark.parametrize("k", range(len(EDGE_ULP_BOXES)))
def test_chart_polygons_of_a_face_one_ulp_off_the_sensor_plane(k):
    box, origin = EDGE_ULP_BOXES[k]
    r = visible_regions([box], origin)
    assert r.area.sum() == pytest.approx(simvis.solid_angle([box], origin)[0], rel=1e-6)


def test_face_one_ulp_off_the_plane_x0_hides_nothing_else():
    boxes = [[-1.5000000000000002, -3.0, 0.5, 3.0, 1.0, 0.5, 0.0], [-4.5, 3.0, 2.5, 1.0, 2.0, 0.5, 0.0]]
    np.testing.assert_array_equal(simvis.visibility(boxes, ORIGIN), [1.0, 1.0])


def test_rotation_by_a_right_angle_keeps_visibility():
    o = np.array([0.0, 0.0, 0.5])
    b = np.array([[-3.0, 1.5, 1.0, 1.0, 3.0, 0.5, 0.0], [3.0, 4.5, 2.5, 1.0, 2.0, 0.5, PI / 2]])
    v = simvis.visibility(b, o)
    np.testing.assert_array_equal(v, [1.0, 1.0])
    np.testing.assert_allclose(simvis.visibility(rotate(b, PI / 2), o), v, atol=1e-7)


@pytest.mark.parametrize("ordering", ["depth", "center"])
def test_roof_one_ulp_below_the_sensor(ordering):
    boxes = [EDGE_ULP_BOXES[2][0], [1.0, -1.0, 0.3, 1.0, 1.0, 0.6, 0.0], car(0.0, -2.5)]
    assert_matches_mc(boxes, SENSOR, ordering=ordering)


# Bug 2: interpenetrating boxes where one has a face whose plane passes through the sensor and rounding makes
# ``front_faces`` call it front-facing (heading pi instead of 0 or -pi: sin(pi) = 1.2e-16). In
# ``_interpenetration_pieces`` that edge-on face's cone is built from four corners coplanar with the origin, so
# its edge planes (signs from ``edge_n @ centre`` ~ 0) make a large wedge instead of an empty set, and the other
# box is hidden where it is actually in front. Fixed by a relative tolerance in the front-face test.


def test_interpenetration_with_an_edge_on_face_heading_pi():
    boxes = [[4.0, 1.0, 1.0, 0.5, 2.0, 3.0, PI], [4.5, 1.5, 1.0, 3.0, 2.0, 2.0, 0.0]]
    same = [[4.0, 1.0, 1.0, 0.5, 2.0, 3.0, 0.0], [4.5, 1.5, 1.0, 3.0, 2.0, 2.0, 0.0]]
    np.testing.assert_allclose(simvis.visibility(boxes, ORIGIN), simvis.visibility(same, ORIGIN), atol=1e-9)
    assert_matches_mc(boxes, ORIGIN, ties=True)


def test_interpenetration_with_an_edge_on_face_heading_half_pi():
    o = np.array([0.0, 0.0, 1.0])
    boxes = [[1.0, -4.0, 2.5, 2.0, 3.0, 2.0, PI / 2], [1.0, -3.0, 1.5, 1.0, 2.0, 0.5, PI / 2]]
    assert_matches_mc(boxes, o, ties=True)


# Bug 3: ordering="center" breaks ties between equal centre distances by row index (``j < i`` occludes), so
# permuting the rows changes the answer, and the documented rule ("j occludes i ... if j's centre is nearer")
# and the reference (ties: neither occludes) both say that neither hides the other.


def test_center_ordering_ties_are_symmetric():
    boxes = np.array([car(10, 0), car(10, 0, PI / 2)])
    v = simvis.visibility(boxes, SENSOR, ordering="center")
    np.testing.assert_allclose(simvis.visibility(boxes[::-1], SENSOR, ordering="center"), v[::-1], atol=1e-9)
    assert_matches_mc(boxes, SENSOR, ordering="center")
