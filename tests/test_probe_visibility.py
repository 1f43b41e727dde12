"""simvis.probe_visibility: probes scored against occluders only, against Monte Carlo and against
``visibility([probe], occluders=...)`` one probe at a time."""

from __future__ import annotations

import numpy as np
import pytest
from reference import monte_carlo_visibility
from test_visibility import random_3d_scene

import simvis
from simvis.scenes import DEFAULT_SENSOR, random_highway_scene

SENSOR = np.array(DEFAULT_SENSOR)
MOTO = (2.2, 0.8, 1.5)


def lane_probes(xs, ys, size=MOTO, heading=0.0) -> np.ndarray:
    """Probe boxes on the ground at every (x, y) of the grid."""
    return np.array([[x, y, size[2] / 2, *size, heading] for y in ys for x in xs], dtype=float)


def one_at_a_time(probes, origin, occluders, **kw) -> np.ndarray:
    return np.array([simvis.visibility([p], origin, occluders=occluders, **kw)[0] for p in probes])


def test_equals_visibility_of_each_probe_alone_on_highway_scenes():
    rng = np.random.default_rng(0)
    occ = random_highway_scene(rng, 50)
    probes = lane_probes(np.arange(-60.0, 90.0, 7.0), (-5.25, -1.75, 1.75, 5.25))
    probes = probes[~simvis.contains_origin(probes, SENSOR)]
    got = simvis.probe_visibility(probes, SENSOR, occluders=occ)
    ref = one_at_a_time(probes, SENSOR, occ)
    np.testing.assert_allclose(got, ref, atol=1e-9, rtol=0)
    assert 0.1 < got.mean() < 0.9  # a scene with hidden, partly hidden and visible probes
    # and as real boxes the probes would hide each other: the probe rule matters here
    assert np.abs(simvis.visibility(probes, SENSOR, occluders=occ) - got).max() > 0.1


@pytest.mark.parametrize("ordering", ["depth", "center"])
@pytest.mark.parametrize("method", ["exact", "exact-shapely"])
def test_equals_visibility_of_each_probe_alone_in_3d_with_crashes(ordering, method):
    # any heading, interpenetrating occluders, a box across the azimuth seam, one overhead; probes that overlap
    # occluders and each other
    rng = np.random.default_rng(11)
    occ = random_3d_scene(rng, 10)
    probes = random_3d_scene(rng, 12)
    got = simvis.probe_visibility(probes, (0, 0, 0), occluders=occ, ordering=ordering, method=method)
    ref = one_at_a_time(probes, (0, 0, 0), occ, ordering=ordering, method=method)
    np.testing.assert_allclose(got, ref, atol=1e-9, rtol=0)


def _monte_carlo_case():
    rng = np.random.default_rng(4)
    occ = random_highway_scene(rng, 12, extent=40.0)
    occ = np.concatenate([occ, [[15.0, 9.0, 1.0, 25.0, 0.5, 2.0, 0.0]]])  # a 2 m wall beside the road
    probes = lane_probes(np.arange(-30.0, 45.0, 9.0), (-1.75, 5.25, 12.0))
    return probes[~simvis.contains_origin(probes, SENSOR)], occ


def _check_against_monte_carlo(probes, occ):
    got = simvis.probe_visibility(probes, SENSOR, occluders=occ)
    for k, p in enumerate(probes):
        mc, hits = monte_carlo_visibility(p[None], SENSOR, occluders=occ, seed=k)
        assert hits[0] >= 40_000
        # 40,000 hits: the estimate's standard deviation is at most 0.0025; 0.01 is four of them
        assert abs(got[k] - mc[0]) <= 0.01, (k, got[k], mc[0])
    return got


@pytest.mark.slow
def test_matches_monte_carlo():
    got = _check_against_monte_carlo(*_monte_carlo_case())
    assert ((got > 0.05) & (got < 0.95)).sum() >= 3  # partly hidden probes are among them


def test_matches_monte_carlo_fast():
    probes, occ = _monte_carlo_case()
    part = simvis.probe_visibility(probes, SENSOR, occluders=occ)
    pick = np.flatnonzero((part > 0.05) & (part < 0.95))[:2]  # two partly hidden probes
    assert len(pick) == 2
    _check_against_monte_carlo(probes[pick], occ)


def test_probes_never_occlude_each_other():
    near = [10.0, 0.0, 0.75, *MOTO, 0.0]
    far = [20.0, 0.0, 0.75, *MOTO, 0.0]
    np.testing.assert_array_equal(simvis.probe_visibility([near, far], SENSOR, occluders=None), [1.0, 1.0])
    assert simvis.visibility([near, far], SENSOR)[1] < 0.9  # as real boxes the near one hides the far one


def test_depth_ordering_an_occluder_behind_the_probe_hides_nothing():
    probe = [10.0, 0.0, 0.75, *MOTO, 0.0]
    behind = [[30.0, 0.0, 2.0, 2.0, 20.0, 4.0, 0.0]]  # far bigger in angle, but farther away
    assert simvis.probe_visibility([probe], SENSOR, occluders=behind)[0] == 1.0
    # a 12 m truck in the next lane whose centre is farther than the probe's, but whose near end hides it
    truck = [[9.0, 4.0, 1.9, 12.0, 2.5, 3.8, 0.0]]
    side = [5.0, 8.0, 0.8, 4.6, 1.9, 1.6, 0.0]
    depth = simvis.probe_visibility([side], SENSOR, occluders=truck)[0]
    centre = simvis.probe_visibility([side], SENSOR, occluders=truck, ordering="center")[0]
    assert depth == pytest.approx(0.471, abs=5e-4) and centre == 1.0  # the module example of simvis.visibility


def test_a_probe_overlapping_an_occluder_uses_the_interpenetration_rule():
    car = [20.0, 0.0, 0.75, 4.5, 1.9, 1.5, 0.0]
    probe = [22.0, 0.5, 0.75, *MOTO, 0.4]  # sticks out behind and beside the car
    got = simvis.probe_visibility([probe], SENSOR, occluders=[car])[0]
    assert got == simvis.visibility([probe], SENSOR, occluders=[car])[0]
    mc, _ = monte_carlo_visibility(np.array([probe]), SENSOR, occluders=np.array([car]), seed=3)
    assert abs(got - mc[0]) <= 0.01 and 0.05 < got < 0.95


def test_a_coincident_occluder_ties_and_hides_nothing():
    box = [15.0, 2.0, 0.75, 4.5, 1.9, 1.5, 0.3]
    twin = [15.0, 2.0, 0.75, 1.9, 4.5, 1.5, 0.3 + np.pi / 2]  # the same box, spelled another way
    assert simvis.probe_visibility([box], SENSOR, occluders=[twin])[0] == 1.0


def test_the_one_sensor_policy():
    ego = [0.0, 0.0, 0.75, 4.5, 1.9, 1.5, 0.0]  # contains the sensor at 1.0 m
    probe = [12.0, 0.0, 0.75, *MOTO, 0.0]
    o = (0.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="boxes row 0"):
        simvis.probe_visibility([ego, probe], o, occluders=[])
    with pytest.raises(ValueError, match="occluders row 0"):
        simvis.probe_visibility([probe], o, occluders=[ego])
    np.testing.assert_array_equal(simvis.probe_visibility([ego, probe], o, occluders=[], contains_sensor="one"),
                                  [1.0, 1.0])
    np.testing.assert_array_equal(simvis.probe_visibility([ego, probe], o, occluders=[], contains_sensor="zero"),
                                  [0.0, 1.0])
    np.testing.assert_array_equal(simvis.probe_visibility([ego, probe], o, occluders=[], contains_sensor="drop"),
                                  [1.0])
    # an occluder containing the sensor is dropped, as in visibility
    assert simvis.probe_visibility([probe], o, occluders=[ego], contains_sensor="one")[0] == 1.0


def test_empty_inputs_and_bad_rows():
    assert simvis.probe_visibility(np.zeros((0, 7)), SENSOR, occluders=[[5, 0, 1, 1, 1, 1, 0]]).shape == (0,)
    np.testing.assert_array_equal(simvis.probe_visibility([[5, 0, 1, 1, 1, 1, 0]], SENSOR, occluders=None), [1.0])
    with pytest.raises(ValueError, match="occluders row 1"):
        simvis.probe_visibility([[5, 0, 1, 1, 1, 1, 0]], SENSOR, occluders=[[9, 0, 1, 1, 1, 1, 0], [9, 3, 1, 1, 1, -1, 0]])
    with pytest.raises(ValueError, match="method"):
        simvis.probe_visibility([[5, 0, 1, 1, 1, 1, 0]], SENSOR, occluders=None, method="fast")


def test_raster_cross_check():
    rng = np.random.default_rng(2)
    occ = random_highway_scene(rng, 8, extent=30.0)
    probes = lane_probes([8.0, 16.0, 24.0], (5.25,))
    exact = simvis.probe_visibility(probes, SENSOR, occluders=occ)
    assert ((exact > 0.05) & (exact < 0.95)).any()
    raster = simvis.probe_visibility(probes, SENSOR, occluders=occ, method="raster", resolution_deg=0.1)
    np.testing.assert_allclose(raster, exact, atol=0.03)  # 0.1 deg pixels on a probe ~2 x 3 deg wide


def _touching_boxes(rng, n):
    """Boxes around the origin, a third of them with a face through the sensor (within rounding) or a corner on it."""
    b = random_3d_scene(rng, n)[:n]
    b[:, :3] = rng.uniform(-3, 3, (n, 3))
    touch = rng.random(n) < 0.35
    # move the box so that its local +x face passes through the origin
    c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
    b[touch, 0] = -0.5 * b[touch, 3] * c[touch] + rng.choice([0.0, 1e-13, -1e-13], touch.sum())
    b[touch, 1] = -0.5 * b[touch, 3] * s[touch]
    return b


def test_the_compiled_sensor_test_equals_contains_origin():
    # the policy's test runs compiled (simvis.kernel.contains_origin); it must decide exactly as the reference
    from simvis import boxes, kernel

    rng = np.random.default_rng(5)
    b = np.concatenate([_touching_boxes(rng, 4000), random_highway_scene(rng, 200)])
    o = np.zeros(3)
    got = kernel.contains_origin(b, o, np.cos(b[:, 6]), np.sin(b[:, 6]), boxes._SURFACE_TOL)
    ref = simvis.contains_origin(b, o)
    np.testing.assert_array_equal(got, ref)
    assert 50 < ref.sum() < len(b) - 50  # both answers occur, touching cases among them


def test_one_pass_kernel_is_the_one_probe_route_bit_for_bit():
    # simvis.kernel.probe_visibility replays the one-probe route's pairs, order and arithmetic: equal values, not
    # only within 1e-9 (on highway scenes with probes inside vehicles, and on 3D scenes with any heading)
    rng = np.random.default_rng(8)
    for _ in range(2):
        occ = random_highway_scene(rng, 30)
        probes = lane_probes(np.arange(-80.0, 120.0, 8.0), (-1.75, 5.25))
        probes = probes[~simvis.contains_origin(probes, SENSOR)]
        for ordering in ("depth", "center"):
            got = simvis.probe_visibility(probes, SENSOR, occluders=occ, ordering=ordering)
            ref = one_at_a_time(probes, SENSOR, occ, ordering=ordering)
            np.testing.assert_array_equal(got, ref)
    occ, probes = random_3d_scene(rng, 10), random_3d_scene(rng, 12)
    got = simvis.probe_visibility(probes, (0, 0, 0), occluders=occ)
    np.testing.assert_array_equal(got, one_at_a_time(probes, (0, 0, 0), occ))
