"""The convex-piece kernel (``method="exact"``) against the shapely route (``method="exact-shapely"``).

Both routes share the charts and the pair ordering; they differ in every overlay: the kernel splits convex
pieces by half-planes (``simvis.kernel``), the shapely route runs GEOS differences. They must agree to 1e-9 on
every scene of the suite; Monte Carlo agreement is checked in test_visibility*.py on the default (kernel) route.
"""

from __future__ import annotations

import numpy as np
import pytest
from reference import rotate_about_z
from test_visibility import random_3d_scene
from test_visibility_adversarial import INTERPENETRATING, OCCLUDED, SCENES, car

import simvis
from simvis import kernel
from simvis.scenes import DEFAULT_SENSOR, random_highway_scene
from simvis.spherical import FACE_FRAMES

SENSOR = np.array(DEFAULT_SENSOR)


def assert_routes_agree(boxes, origin, occluders=None):
    for ordering in ("depth", "center"):
        new = simvis.visibility(boxes, origin, ordering=ordering, occluders=occluders)
        ref = simvis.visibility(boxes, origin, ordering=ordering, occluders=occluders, method="exact-shapely")
        np.testing.assert_allclose(new, ref, atol=1e-9, rtol=0, err_msg=f"ordering={ordering}")


@pytest.mark.parametrize("seed", range(6))
def test_routes_agree_on_random_highway_scenes(seed):
    rng = np.random.default_rng(seed)
    assert_routes_agree(random_highway_scene(rng, [10, 40, 120][seed % 3]), SENSOR)


@pytest.mark.parametrize("seed", range(6))
def test_routes_agree_on_random_3d_scenes_with_crashes_seam_and_pole(seed):
    # random_3d_scene's boxes interpenetrate, and it adds a box across the azimuth seam and one overhead
    rng = np.random.default_rng(200 + seed)
    assert_routes_agree(random_3d_scene(rng, 12), np.zeros(3))


@pytest.mark.parametrize("name", sorted(SCENES))
def test_routes_agree_on_the_degenerate_scenes(name):
    boxes, origin = SCENES[name]
    assert_routes_agree(np.asarray(boxes, dtype=float), origin)


@pytest.mark.parametrize("name", sorted(INTERPENETRATING))
def test_routes_agree_on_interpenetrating_boxes(name):
    assert_routes_agree(np.asarray(INTERPENETRATING[name][0], dtype=float), SENSOR)


@pytest.mark.parametrize("name", sorted(OCCLUDED))
def test_routes_agree_with_occluders(name):
    boxes, occ = OCCLUDED[name]
    assert_routes_agree(np.asarray(boxes, dtype=float), SENSOR, occluders=np.asarray(occ, dtype=float))


def test_routes_agree_on_crash_piles_and_rotated_scenes():
    rng = np.random.default_rng(5)
    for _ in range(4):
        # a pile-up: cars thrown together at random headings around one point, some interpenetrating
        c = rng.uniform(8, 30, 2) * rng.choice([-1, 1], 2)
        pile = np.array([car(c[0] + rng.normal(0, 2), c[1] + rng.normal(0, 1.5), rng.uniform(-np.pi, np.pi))
                         for _ in range(6)])
        assert_routes_agree(pile, SENSOR)
        assert_routes_agree(rotate_about_z(pile, rng.uniform(-np.pi, np.pi)), SENSOR)


# ------------------------------------------------------------------------------ the kernel's pieces


def _square(u0, v0, u1, v1):
    return np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]])


def _subtract(target, occluders, face=0):
    """Visible solid angle of a chart polygon minus others, through the kernel, and the target's own."""
    polys = [target, *occluders]
    uv = kernel.padded_polygons(np.array([np.pad(p, ((0, 6 - len(p)), (0, 0)), mode="edge") for p in polys]),
                                np.array([len(p) for p in polys]))
    nv = np.array([len(p) for p in polys], dtype=np.int64)
    faces = np.full(len(polys), face, dtype=np.intp)
    seen = kernel.subtract_occluders(uv, nv, faces, FACE_FRAMES, np.array([0]), np.array([0, len(occluders)]),
                                     np.arange(1, len(polys), dtype=np.int64))
    return seen[0], kernel.polygon_areas(uv[:1], faces[:1], FACE_FRAMES)[0]


def test_kernel_subtraction_matches_a_hand_computed_chart_area():
    # on the chart of +x, the square [-a, a]^2 subtends 4 asin(a^2 / (1 + a^2)); removing the centre square
    # [-b, b]^2 through a ring of pieces leaves the difference of the two closed forms
    a, b = 0.4, 0.15

    def omega(s):
        return 4 * np.arcsin(s * s / (1 + s * s))

    seen, whole = _subtract(_square(-a, -a, a, a), [_square(-b, -b, b, b)])
    assert whole == pytest.approx(omega(a), rel=1e-13)
    assert seen == pytest.approx(omega(a) - omega(b), rel=1e-12)
    # four overlapping occluders that tile the hole in different ways leave the same
    quarters = [_square(-b, -b, 0.01, 0.01), _square(-0.01, -b, b, 0.01), _square(-b, -0.01, 0.01, b),
                _square(-0.01, -0.01, b, b)]
    assert _subtract(_square(-a, -a, a, a), quarters)[0] == pytest.approx(omega(a) - omega(b), rel=1e-12)
    # an occluder covering everything, one that misses, one equal to the target, one sharing an edge
    assert _subtract(_square(-a, -a, a, a), [_square(-0.9, -0.9, 0.9, 0.9)])[0] == 0.0
    assert _subtract(_square(-a, -a, a, a), [_square(0.5, 0.5, 0.9, 0.9)])[0] == pytest.approx(omega(a), rel=1e-14)
    assert _subtract(_square(-a, -a, a, a), [_square(-a, -a, a, a)])[0] == 0.0
    assert _subtract(_square(-a, -a, a, a), [_square(a, -a, 0.9, a)])[0] == pytest.approx(omega(a), rel=1e-14)


def test_kernel_is_robust_to_one_ulp_and_sliver_occluders():
    a = 0.4
    t = _square(-a, -a, a, a)
    whole = _subtract(t, [])[0]
    nudged = t + np.array([[np.spacing(a), 0], [0, np.spacing(a)], [-np.spacing(a), 0], [0, 0]])
    assert _subtract(t, [nudged])[0] <= 1e-15 * whole
    # a sliver 1e-17 wide along the target's edge removes (at most) its own area
    sliver = np.array([[-a, -a], [a, -a], [a, -a + 1e-17], [-a, -a + 1e-17]])
    assert _subtract(t, [sliver])[0] == pytest.approx(whole, rel=1e-14)
    # many coincident occluders shifted by single ulps hide all of it, in any order
    many = [t + k * np.spacing(a) for k in (-2, -1, 1, 2)]
    assert _subtract(t, many)[0] <= 1e-14 * whole


def test_kernel_buffers_grow_for_many_pieces():
    # a target cut by a comb of 300 thin occluders leaves 301 strips: more pieces than the first buffers hold
    a = 0.5
    t = _square(-a, -a, a, a)
    xs = np.linspace(-a, a, 602)[1:-1]
    teeth = [_square(x0, -0.9, x1, 0.9) for x0, x1 in zip(xs[0::2], xs[1::2])]
    seen, whole = _subtract(t, teeth)
    assert 0 < seen < whole
    # against the same strips summed one by one
    gaps = np.concatenate([[-a], xs, [a]]).reshape(-1, 2)
    direct = sum(_subtract(_square(g0, -a, g1, a), [])[0] for g0, g1 in gaps)
    assert seen == pytest.approx(direct, rel=1e-10)


def test_kernel_ignores_the_direction_of_an_edge_of_rounding_length():
    # found by the slow fuzz (a crashed scene, rotated): an interpenetration piece with two vertices 1.4e-17
    # apart; the line through them points anywhere, and the kernel cut the target along it
    import shapely

    from simvis.spherical import chart_area

    target = np.array([[0.3118229158576269, -0.02313826380514637], [0.21071561053950813, -0.01719134498149348],
                       [0.10311013323378967, -0.017344869787670386], [0.10311013323378967, -0.1040692187260223],
                       [0.1677642334362542, -0.1405034282488147], [0.3118229158576269, -0.13882958283087818]])
    piece = np.array([[0.12046104037922949, -0.018974481790538567], [0.12046104037922947, -0.018974481790538567],
                      [0.1068831867684931, -0.018706503797148725], [0.10688318676849318, -0.11223902278289234],
                      [0.12046104037922949, -0.11384689074323139]])
    seen, whole = _subtract(target, [piece], face=1)
    want = chart_area(np.array([shapely.Polygon(target).difference(shapely.Polygon(piece))], dtype=object),
                      np.array([1]))[0]
    assert seen == pytest.approx(want, rel=1e-12)
    assert whole - seen > 1e-3  # the piece does hide part of the target
