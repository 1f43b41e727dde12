"""Regressions of the bugs found by the differential fuzz of issue 13, and the fuzz itself.

Every case is checked against the Monte Carlo reference of ``tests/reference.py`` (ties counted visible, as the
exact method's one tie rule says) on both exact routes: the convex-piece kernel (``method="exact"``) and the
shapely route (``method="exact-shapely"``, guarded by a grid relative to each polygon's size). The fuzz draws
touching, duplicated, nested, crashed, seam, pole, far and thin scenes and checks mirror, translation,
rotation and scale invariance, and (a few scenes per run) Monte Carlo agreement; ``test_fuzz_long`` is its slow
version.
"""

from __future__ import annotations

import numpy as np
import pytest
from reference import rotate_about_z
from test_visibility_adversarial import car, mc_ties

import simvis

ROUTES = ["exact", "exact-shapely"]
SENSOR = np.array([0.0, 0.0, 1.8])


def both_routes_match_mc(boxes, origin, hits=100_000, atol=0.006, seed=0):
    """Both routes against Monte Carlo (``hits`` per box; 100k hits: noise std <= 0.0016)."""
    boxes = np.asarray(boxes, dtype=float)
    mc, n = mc_ties(boxes, origin, hits_wanted=hits, seed=seed)
    assert n.min() >= hits
    out = {}
    for method in ROUTES:
        v = simvis.visibility(boxes, origin, method=method)
        np.testing.assert_allclose(v, mc, atol=atol, err_msg=method)
        out[method] = v
    return out


def mirror_y(boxes, origin):
    b = np.array(boxes, dtype=float)
    b[:, 1], b[:, 6] = -b[:, 1], -b[:, 6]
    return b, np.array([origin[0], -origin[1], origin[2]])


def mirror_z(boxes, origin, z0):
    b = np.array(boxes, dtype=float)
    b[:, 2] = 2 * z0 - b[:, 2]
    return b, np.array([origin[0], origin[1], 2 * z0 - origin[2]])


# ------------------------------------------------------------------------------ the reported cases

CRASH_TRANSLATED = (
    np.array([123.25, -57.5, 4.8]),
    [[136.3312622540077, -52.74837389393153, 3.835677793976669, 4.717593127514655, 1.8295608769484917,
      1.6713555879533382, 1.2601818617898752],
     [133.37879897781602, -53.060350512025316, 3.8290312527972654, 4.646506577381362, 1.9682195840573231,
      1.6580625055945313, 2.830978188584772]],
)
CRASH_MIRRORED = (np.array([0.0, 0.0, 1.8]),
                  [[14.8664, 4.4912, 0.777, 4.7546, 1.9852, 1.5541, -1.3329],
                   [12.5782, 4.248, 0.7957, 4.5462, 1.9664, 1.5914, 0.8336]])
SEAM = (np.zeros(3), [[-8.1097, 0, 1.8, 3.3745, 2.9326, 5.7388, 6.2832],
                      [-10.3621, 0, 1.8, 3.1972, 4.0, 3.2231, -2.2468]])


def test_crash_pair_translated_with_its_sensor():
    # shapely gave [0.0, 0.955] (MC [0.268, 0.954]): GEOS returned an empty A - B
    origin, boxes = CRASH_TRANSLATED
    v = both_routes_match_mc(boxes, origin)
    assert v["exact"][0] > 0.25
    # the same scene moved back to the origin gives the same values
    shifted = np.array(boxes) - np.r_[origin, 0, 0, 0, 0]
    np.testing.assert_allclose(simvis.visibility(shifted, np.zeros(3)), v["exact"], atol=1e-9)


def test_crash_pair_mirrored_in_y():
    origin, boxes = CRASH_MIRRORED
    v = both_routes_match_mc(boxes, origin)
    assert v["exact"][0] > 0.05  # was 0.0, MC 0.089
    mb, mo = mirror_y(boxes, origin)
    for method in ROUTES:
        np.testing.assert_allclose(simvis.visibility(mb, mo, method=method), v["exact"], atol=1e-9)


def test_seam_behind_the_sensor_mirrored_in_z():
    origin, boxes = SEAM
    v = both_routes_match_mc(boxes, origin)
    mb, mo = mirror_z(boxes, origin, 1.8)
    for method in ROUTES:
        np.testing.assert_allclose(simvis.visibility(mb, mo, method=method), v["exact"], atol=1e-9)
    assert v["exact"][1] > 0.04  # mirrored, it was 0 (MC 0.0475)


def test_one_box_in_three_spellings_is_fully_visible():
    x, y, z = 10.913826452052767, 0.2964274891844294, 0.8049767220675711
    a, b, h = 1.8250781034367285, 4.757049578153692, 1.6099534441351422
    boxes = np.array([[x, y, z, a, b, h, 3 * np.pi / 2], [x, y, z, a, b, h, 3 * np.pi / 2], [x, y, z, b, a, h, np.pi]])
    for method in ROUTES:  # was 0.966 for all three
        np.testing.assert_array_equal(simvis.visibility(boxes, SENSOR, method=method), [1.0, 1.0, 1.0])
    # the tie rule keeps "adding a box never raises another's visibility", with a car in front
    front = np.array([car(6.0, 0.6)])
    with_front = simvis.visibility(np.concatenate([boxes, front]), SENSOR)
    for k in range(3):
        alone = simvis.visibility(np.concatenate([boxes[k : k + 1], front]), SENSOR)
        np.testing.assert_allclose(with_front[k], alone[0], atol=1e-12)
        assert with_front[k] <= 1.0
    both_routes_match_mc(np.concatenate([boxes, front]), SENSOR, hits=40_000, atol=0.01)


def test_three_car_crash_with_one_heading_and_crash_pairs():
    # three cars pushed into each other, all with the same heading (was off by 0.005), and pairs at angles
    pile = [car(15.0, 1.0, 0.3), car(17.5, 2.0, 0.3), car(16.0, 3.2, 0.3)]
    both_routes_match_mc(pile, SENSOR, hits=200_000, atol=0.004)
    rng = np.random.default_rng(13)
    for _ in range(3):
        c = rng.uniform(8, 20, 2) * rng.choice([-1, 1], 2)
        pair = [car(c[0], c[1], rng.uniform(-np.pi, np.pi)),
                car(c[0] + rng.uniform(-2, 2), c[1] + rng.uniform(-1.5, 1.5), rng.uniform(-np.pi, np.pi))]
        both_routes_match_mc(pair, SENSOR, hits=60_000, atol=0.008)


def test_crashed_scene_rotated_keeps_its_values():
    # found by the slow fuzz: at some headings an interpenetration piece had an edge of rounding length, and
    # the kernel cut along its arbitrary direction (box 0 was off by 7.5e-5)
    b = np.array([[-14.38895911226912, 5.512473059413402, 0.75, 4.5, 1.9, 1.5, -0.6374469891856882],
                  [-16.369950602587807, 5.4079889617083525, 0.75, 4.5, 1.9, 1.5, -2.8260654560276306],
                  [-15.23389820010752, 2.311679555507391, 0.75, 4.5, 1.9, 1.5, -1.5635352713213861]])
    v = simvis.visibility(b, SENSOR)
    for angle in (0.49432960404235393, 0.5560618996853934, 1.9268958540792998, 2.0491038083039426):
        rb = rotate_about_z(b, angle)
        for method in ROUTES:
            np.testing.assert_allclose(simvis.visibility(rb, SENSOR, method=method), v, atol=1e-9)


def test_400_identical_boxes():
    # 145 s in a Python loop over interpenetrating pairs before; now coincident pairs tie at once
    v = simvis.visibility(np.tile(car(10.0, 0.0), (400, 1)), SENSOR)
    np.testing.assert_array_equal(v, 1.0)


# ------------------------------------------------------------------------------ raster


def test_raster_a_box_that_no_pixel_centre_hits():
    # was IndexError: a box at 10 km covers no pixel centre
    np.testing.assert_array_equal(simvis.visibility([[1e4, 0, 0, 1, 1, 1, 0]], method="raster"), [1.0])
    # a box behind it, inside its cone (3.75e-5 rad against 5e-5 rad): hidden, as exact says
    pair = [[1e4, 0, 0, 1, 1, 1, 0], [2e4, 0, 0, 1.5, 1.5, 1.5, 0]]
    np.testing.assert_array_equal(simvis.visibility(pair, method="raster"), [1.0, 0.0])
    np.testing.assert_array_equal(simvis.visibility(pair), [1.0, 0.0])


def test_raster_sub_pixel_boxes_are_resampled():
    # a 1 mm plate behind a wall was 1 in raster, 0 exact; half behind the wall's edge gives half
    hidden = [[20, 0, 1.8, 1e-3, 1e-3, 1e-3, 0], [10, 0, 1.8, 0.3, 4, 4, 0]]
    np.testing.assert_array_equal(simvis.visibility(hidden, SENSOR, method="raster"), [0.0, 1.0])
    # the wall's front face at x = 10 ends at y = 2: its edge passes through the plate at (20, 4)
    half = [[20, 4.0, 1.8, 1e-3, 1e-3, 1e-3, 0], [10.15, 1.0, 1.8, 0.3, 2.0, 4, 0]]
    exact = simvis.visibility(half, SENSOR)
    np.testing.assert_allclose(simvis.visibility(half, SENSOR, method="raster"), exact, atol=0.05)
    assert 0.3 < exact[0] < 0.7


def test_raster_ties_duplicates_like_exact():
    np.testing.assert_array_equal(simvis.visibility([car(10, 0)] * 2, SENSOR, method="raster"), [1.0, 1.0])


def test_raster_refuses_instead_of_exhausting_memory():
    # a box 1 cm from the sensor spans a hemisphere: 0.02 deg would need 57 million pixels (5.5 GB before)
    with pytest.raises(ValueError, match=r"resolution_deg: 0.02 deg needs .* pixels .*row 0"):
        simvis.visibility([[0.11, 0, 1.8, 0.2, 4, 4, 0]], SENSOR, method="raster", resolution_deg=0.02)


# ------------------------------------------------------------------------------ scale


@pytest.mark.slow  # thousands of boxes (fast twin: test_fuzz_fast)
def test_many_boxes_use_memory_near_linearly():
    # the pair stages run in chunks: a 3000-box highway stays far below the 8.9 GB that 10,000 boxes took
    import tracemalloc

    from simvis.scenes import random_highway_scene

    rng = np.random.default_rng(0)
    peaks = []
    for n in (750, 3000):
        b = random_highway_scene(rng, n)
        tracemalloc.start()
        v = simvis.visibility(b, SENSOR)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        assert v.shape == (len(b),) and np.all((v >= 0) & (v <= 1))
    assert peaks[1] < 8 * peaks[0]  # 4x the boxes, well under 16x (quadratic) the memory
    assert peaks[1] < 400e6


# ------------------------------------------------------------------------------ the fuzz

KINDS = ("touching", "duplicated", "nested", "crashed", "seam", "pole", "far", "thin")


def fuzz_scene(kind: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    o = np.array([0.0, 0.0, rng.choice([0.0, 1.8])])
    if kind == "touching":
        x, y = rng.uniform(6, 25), rng.uniform(-6, 6)
        b = [car(x, y), car(x + 4.5, y), car(x, y + 1.9), [x, y, 2.25, 4.5, 1.9, 1.5, 0.0]]
    elif kind == "duplicated":
        c = car(rng.uniform(6, 25), rng.uniform(-6, 6), rng.uniform(-np.pi, np.pi))
        other = [c[0], c[1], c[2], c[4], c[3], c[5], c[6] + np.pi / 2]  # the same box, other spelling
        b = [c, c, other, car(c[0] + rng.uniform(3, 8), c[1] + rng.uniform(-2, 2))]
    elif kind == "nested":
        c = car(rng.uniform(6, 25), rng.uniform(-6, 6), rng.uniform(-np.pi, np.pi))
        b = [c, [c[0], c[1], c[2], 2.0, 1.0, 1.0, c[6] + rng.uniform(-0.3, 0.3)], [c[0], c[1], c[2], 6, 3, 2.5, c[6]]]
    elif kind == "crashed":
        x, y = rng.uniform(6, 20) * rng.choice([-1, 1]), rng.uniform(-6, 6)
        b = [car(x + rng.normal(0, 1.5), y + rng.normal(0, 1), rng.uniform(-np.pi, np.pi)) for _ in range(3)]
    elif kind == "seam":
        b = [[-rng.uniform(5, 15), rng.uniform(-0.5, 0.5), rng.uniform(0, 3), *rng.uniform(1, 5, 3),
              rng.uniform(-np.pi, np.pi)] for _ in range(3)]
    elif kind == "pole":
        b = [[rng.uniform(-1, 1), rng.uniform(-1, 1), o[2] + s * rng.uniform(4, 9), *rng.uniform(1, 6, 3),
              rng.uniform(-np.pi, np.pi)] for s in (1, 1, -1)]
    elif kind == "far":
        d = rng.uniform(300, 3000)
        b = [[d + k * rng.uniform(5, 30), rng.uniform(-3, 3), 0.75, 4.5, 1.9, 1.5, rng.uniform(-0.1, 0.1)]
             for k in range(4)]
    else:  # thin
        x = rng.uniform(5, 20)
        b = [[x, 0, 1.0, 1e-3, 3, 2, rng.uniform(-0.2, 0.2)], [x + 3, 0.5, 1.0, 4, 2, 1e-3, 0.0],
             car(x + 6, rng.uniform(-1, 1))]
    b = np.array(b, dtype=float)
    return b[~simvis.contains_origin(b, o)], o


def check_invariants(b, o, rng):
    v = simvis.visibility(b, o)
    assert np.all((v >= 0) & (v <= 1))
    mb, mo = mirror_y(b, o)
    np.testing.assert_allclose(simvis.visibility(mb, mo), v, atol=1e-7, err_msg="mirror")
    shift = np.r_[rng.uniform(-200, 200, 3), 0, 0, 0, 0]
    np.testing.assert_allclose(simvis.visibility(b + shift, o + shift[:3]), v, atol=1e-7, err_msg="translate")
    angle = rng.uniform(-np.pi, np.pi)
    rb = rotate_about_z(b - np.r_[o, 0, 0, 0, 0], angle) + np.r_[o, 0, 0, 0, 0]
    np.testing.assert_allclose(simvis.visibility(rb, o), v, atol=1e-7, err_msg="rotate")
    k = rng.uniform(0.1, 10)
    sb = b.copy()
    sb[:, :3] = o + k * (b[:, :3] - o)
    sb[:, 3:6] *= k
    np.testing.assert_allclose(simvis.visibility(sb, o), v, atol=1e-7, err_msg="scale")
    np.testing.assert_allclose(simvis.visibility(b, o, method="exact-shapely"), v, atol=1e-9, err_msg="routes")
    return v


def run_fuzz(n_scenes: int, n_mc: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    for s in range(n_scenes):
        kind = KINDS[s % len(KINDS)]
        b, o = fuzz_scene(kind, rng)
        if len(b) == 0:
            continue
        v = check_invariants(b, o, rng)
        if s < n_mc:
            mc, hits = mc_ties(b, o, hits_wanted=40_000, seed=s)
            np.testing.assert_allclose(v, mc, atol=0.01, err_msg=f"{kind} scene {s}: {b.tolist()} from {o}")


def test_fuzz_fast():
    run_fuzz(n_scenes=24, n_mc=8, seed=0)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(4))
def test_fuzz_long(seed):
    run_fuzz(n_scenes=400, n_mc=40, seed=100 + seed)
