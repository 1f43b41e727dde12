"""``fast_traffic`` (envs.fast_traffic): the same traffic as highway-env's own code, function by function and
episode by episode, for every registered id.

The independent reference is highway-env itself: each fast path is compared with the highway-env method it
replaces, on states recorded from real episodes (``fast_traffic=False`` env, random actions), and whole episodes
with the key on are compared with the same episodes with it off.

Tolerances: discrete answers (neighbours, closest lane, conflicts, collision effects) exactly equal; floats
within 1e-12 per function and 1e-9 per episode. The fast paths use highway-env's arithmetic term by term (the
lane coordinates are bitwise equal, checked below), so no decision can flip at a near-tie: the episode test
allows no divergence at all, stricter than the issue's 2 % of traced near-ties.
"""

from __future__ import annotations

import copy
import math

import gymnasium as gym
import numpy as np
import pytest
from highway_env.road.lane import StraightLane
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.objects import Landmark

import envs
from envs.fast_traffic import (
    FastRegulatedRoad,
    FastRoad,
    FastRoadNetwork,
    StraightCoordinates,
    _ActSnapshot,
    closest_lanes_kernel,
    collision_candidates,
    conflict_matrix,
    install_fast_traffic,
    lane_coordinates,
    lane_on_lane,
    libm_matches_numpy,
    rectangles_intersect,
    route_prediction,
    surely_apart,
)

IDS = list(envs.ENV_IDS)
POS_TOL = 1e-9
FUNC_TOL = 1e-12


def make(env_id: str, fast: bool, **config):
    return gym.make(env_id, config={"fast_traffic": fast, **config}).unwrapped


def actions(env, seed: int, n: int) -> list[int]:
    return [int(a) for a in np.random.default_rng(seed).integers(0, env.action_space.n, size=n)]


# ------------------------------------------------------------------------------------------- per function
def check_state(road: Road, rng: np.random.Generator) -> dict:
    """Compare every fast path with highway-env's method on one road state; returns counts of what was checked."""
    net = road.network
    fast_net = copy.copy(net)
    fast_net.__class__ = FastRoadNetwork
    lanes = net.lanes_list()
    objs = [o for o in road.vehicles + road.objects if not isinstance(o, Landmark)]
    pos = np.array([o.position for o in objs]).reshape(-1, 2)
    counts = {"coords": 0, "closest": 0, "neighbours": 0, "predictions": 0, "conflicts": 0, "collision_pairs": 0,
              "apart": 0}
    # lane coordinates and on-lane: bitwise, every lane x every object (plus points around them)
    near = pos[rng.permutation(len(pos))[:12]]
    probe = np.vstack([pos, near + rng.normal(scale=3.0, size=near.shape)])
    for lane in lanes:
        s, r = lane_coordinates(lane, probe)
        ref = np.array([lane.local_coordinates(p) for p in probe], dtype=float).reshape(-1, 2)
        np.testing.assert_array_equal(s, ref[:, 0])
        np.testing.assert_array_equal(r, ref[:, 1])
        if type(lane) is StraightLane:  # the fast road's per-lane local_coordinates: bitwise highway-env's
            fast = StraightCoordinates(lane)
            assert [fast(p) for p in probe] == [StraightLane.local_coordinates(lane, p) for p in probe]
        on = lane_on_lane(lane, s, r, margin=1)
        assert on.tolist() == [bool(lane.on_lane(p, si, ri, margin=1)) for p, si, ri in zip(probe, s, r)]
        counts["coords"] += len(probe)
    # closest lane, with and without heading
    headings = [getattr(o, "heading", 0.0) for o in objs] + list(rng.uniform(-np.pi, np.pi, size=len(near)))
    for p, h in zip(probe, headings):
        for hh in (h, None):
            assert fast_net.get_closest_lane_index(p, hh) == RoadNetwork.get_closest_lane_index(net, p, hh)
            counts["closest"] += 1
    batch = fast_net.closest_lane_indexes(probe, np.array(headings))
    assert batch == [RoadNetwork.get_closest_lane_index(net, p, h) for p, h in zip(probe, headings)]
    table = fast_net.lane_table()
    for p, h in zip(probe[:5], headings[:5]):
        ref = [lane.distance_with_heading(p, h) for lane in lanes]
        np.testing.assert_allclose(table.distances(p, h), ref, rtol=0, atol=FUNC_TOL)
    # the compiled search: every distance bitwise the numpy route's, with and without headings, on a machine where
    # the C library's functions are numpy's; elsewhere the table must not use it (the numpy route, checked above)
    assert table.kernel_rows is not None  # every registered id's lanes are straight, sine or circular
    assert (table.kernel is not None) == libm_matches_numpy()
    for hh in (np.array(headings, dtype=float), None):
        out = np.empty((len(probe), table.count))
        use = hh is not None
        best = closest_lanes_kernel(probe, hh if use else np.zeros(len(probe)), use, *table.kernel_rows, out)
        if table.kernel is None:
            np.testing.assert_allclose(out, table.distances_many(probe, hh), rtol=0, atol=FUNC_TOL)
            continue
        np.testing.assert_array_equal(out, table.distances_many(probe, hh))
        assert best.tolist() == np.argmin(table.distances_many(probe, hh), axis=1).tolist()
    # neighbours on the own lane and both side lanes, as highway-env's vehicles ask during act
    fast = copy.copy(road)
    fast.__class__ = FastRoad
    fast._fast_act = _ActSnapshot(road)
    for v in road.vehicles[:20]:  # the first 20 (highway-v0 has 50)
        if not v.lane_index:
            continue
        queries = [None, *net.side_lanes(v.lane_index)]
        for li in queries:
            assert fast.neighbour_vehicles(v, li) == Road.neighbour_vehicles(road, v, li)
            counts["neighbours"] += 1
    # the observation's close objects, as highway-env's observations ask (with and without the rear)
    for v in road.vehicles[:8]:
        if v.lane is None:
            continue
        for kw in ({"distance": 200.0, "count": 9, "see_behind": True}, {"distance": 60.0, "see_behind": False},
                   {"distance": 120.0, "vehicles_only": True, "sort": False}):
            assert fast.close_objects_to(v, **kw) == Road.close_objects_to(road, v, **kw)
            counts["neighbours"] += 1
    # route predictions: highway-env's per-time loop against the vectorized walk down the route
    times = np.arange(0.25, 3, 0.25)
    for v in road.vehicles:
        if isinstance(v, ControlledVehicle):
            ref_p, ref_h = ControlledVehicle.predict_trajectory_constant_speed(v, times)
            p, h = route_prediction(v, times)
            np.testing.assert_allclose(p, np.array(ref_p), rtol=0, atol=FUNC_TOL)
            np.testing.assert_allclose(h, np.array(ref_h), rtol=0, atol=FUNC_TOL)
            counts["predictions"] += 1
    # junction conflicts: every ordered pair
    vs = road.vehicles
    if isinstance(road, RegulatedRoad):  # every pair at the junction; a sample of 40 on the long highways
        row, matrix = conflict_matrix(vs)
        pairs = [(i, j) for i in range(len(vs) - 1) for j in range(i + 1, len(vs))]
    else:
        row, matrix = conflict_matrix(vs[:9])
        pairs = [(i, j) for i in range(8) for j in range(i + 1, min(9, len(vs)))]
    for i, j in pairs:
        assert matrix[i, j] == bool(RegulatedRoad.is_conflict_possible(vs[i], vs[j])), (i, j)
        counts["conflicts"] += 1
    # collisions: the pairs dropped are the ones highway-env's handle_collisions leaves untouched
    dt = 1 / 15
    others = road.vehicles + road.objects
    kept = set(collision_candidates(road.vehicles, road.objects, dt))
    dropped = [(i, k) for i in range(len(road.vehicles)) for k in range(i + 1, len(others)) if (i, k) not in kept]
    # the closest dropped pairs (those a wrong radius would drop first), and a random sample of the rest
    dropped.sort(key=lambda ik: np.linalg.norm(others[ik[0]].position - others[ik[1]].position))
    rest = dropped[30:]
    sample = dropped[:30] + [rest[i] for i in rng.permutation(len(rest))[:30]]
    for i, k in sample:
        v = road.vehicles[i]
        a, b = copy.copy(v), copy.copy(others[k])
        a.impact = b.impact = None
        a.handle_collisions(b, dt)
        assert (a.impact, b.impact, a.crashed, b.crashed, a.hit, b.hit) == (
            None, None, v.crashed, others[k].crashed, v.hit, others[k].hit,
        ), (i, k)
        counts["collision_pairs"] += 1
    # the pairs kept that surely_apart skips: highway-env's own polygon test finds them apart, now and after dt
    from highway_env import utils

    near = [(i, k) for i in range(len(road.vehicles)) for k in range(i + 1, len(others))
            if np.linalg.norm(others[k].position - road.vehicles[i].position) < 12.0]
    for i, k in sorted(kept | set(near))[:60]:
        a, b = road.vehicles[i], others[k]
        if surely_apart(a, b, dt):
            hit = utils.are_polygons_intersecting(a.polygon(), b.polygon(), a.velocity * dt, b.velocity * dt)
            assert hit[:2] == (False, False), (i, k)
            counts["apart"] += 1
    return counts


#: Policy steps before the second recorded state in the fast version (highway-v0: 15 frames of 50 vehicles a step).
STEPS_BEFORE_SECOND_STATE = {"simvis/highway-v0": 0, "simvis/intersection-v0": 0}


def check_episode_states(env_id: str, seed: int, steps: int, every: int) -> dict:
    """``check_state`` at reset and every ``every`` policy steps of one ``fast_traffic=False`` episode."""
    env = make(env_id, fast=False, perception="oracle", visibility_feature="off")  # traffic only
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    total = dict.fromkeys(("coords", "closest", "neighbours", "predictions", "conflicts", "collision_pairs", "apart"), 0)
    for t, a in enumerate([None, *actions(env, seed, steps)]):
        if a is not None:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                break
        if t % every == 0 or t == steps:
            for k, n in check_state(env.road, rng).items():
                total[k] += n
    assert total["coords"] and total["closest"] and total["neighbours"] and total["collision_pairs"]
    assert total["predictions"]
    if env.SIMVIS_KIND == "intersection":
        assert total["conflicts"] > 0
    return total


@pytest.mark.parametrize("env_id", IDS)
def test_functions_match_highway_env_on_recorded_states(env_id):
    check_episode_states(env_id, 3, STEPS_BEFORE_SECOND_STATE.get(env_id, 2), every=100)


@pytest.mark.slow
@pytest.mark.parametrize("env_id", IDS)
def test_functions_match_highway_env_on_recorded_states_full(env_id):
    for seed in range(5):
        check_episode_states(env_id, seed, 40, every=5)


def test_lane_coordinates_bitwise_on_every_lane_type():
    from highway_env.road.lane import CircularLane, PolyLaneFixedWidth, SineLane, StraightLane

    rng = np.random.default_rng(1)
    p = rng.uniform(-60, 160, size=(500, 2))
    lanes = [
        StraightLane([3.3, -7.1], [120.7, 33.3]),
        SineLane([0, 0], [300, 0], 3.5, np.pi / 200, 0.3),
        CircularLane([10.5, -3.2], 13.7, np.pi / 2, np.pi, clockwise=False),
        CircularLane([-4.0, 2.0], 21.0, 0.0, -np.pi / 2, clockwise=True),
        PolyLaneFixedWidth([(0, 0), (30, 5), (60, 0), (90, -8)]),
    ]
    for lane in lanes:
        s, r = lane_coordinates(lane, p)
        ref = np.array([lane.local_coordinates(q) for q in p], dtype=float)
        np.testing.assert_array_equal(s, ref[:, 0], err_msg=type(lane).__name__)
        np.testing.assert_array_equal(r, ref[:, 1], err_msg=type(lane).__name__)


def test_rectangles_intersect_is_highway_envs_test():
    """Random pairs, and pairs touching exactly (a corner on an edge: the vectorized test defers to highway-env)."""
    from highway_env import utils

    rng = np.random.default_rng(5)
    k = 4000
    c1, c2 = rng.uniform(-6, 6, size=(k, 2)), rng.uniform(-6, 6, size=(k, 2))
    l1, l2, w1, w2 = (rng.uniform(1, 9, size=k) for _ in range(4))
    a1, a2 = rng.uniform(-np.pi, np.pi, size=k), rng.uniform(-np.pi, np.pi, size=k)
    touch = np.arange(k) % 4 == 0  # axis-aligned, side by side at exactly the half lengths
    c2[touch] = c1[touch] + np.stack([(l1[touch] + l2[touch]) / 2, np.zeros(touch.sum())], axis=1)
    a1[touch] = a2[touch] = 0.0
    got = rectangles_intersect((c1, l1, w1, a1), (c2, l2, w2, a2))
    ref = [utils.rotated_rectangles_intersect((c1[i], l1[i], w1[i], a1[i]), (c2[i], l2[i], w2[i], a2[i])) for i in range(k)]
    assert got.tolist() == [bool(r) for r in ref]
    assert 0 < got.sum() < k


def test_closest_lanes_kernel_is_np_argmin_ties_and_nan_included():
    """Random tables with repeated lanes (exact ties: the first wins) and NaN parameters (the first NaN wins, as
    ``np.argmin``); the distances bitwise the numpy route's on highway-env lanes of every type it compiles."""
    from highway_env.road.lane import CircularLane, SineLane

    rng = np.random.default_rng(3)
    net = RoadNetwork()
    lanes = [StraightLane([0, 0], [100, 0]), StraightLane([0, 0], [100, 0]), SineLane([0, 4], [200, 4], 2.0, 0.05, 0.3),
             CircularLane([50, 50], 20.0, -np.pi / 2, 0.0), CircularLane([50, 50], 20.0, 0.0, -np.pi / 2, clockwise=False),
             StraightLane([0, 4], [100, 4])]
    for k, lane in enumerate(lanes):
        net.add_lane(f"n{k}", f"m{k}", lane)
    net.__class__ = FastRoadNetwork
    table = net.lane_table()
    p = np.vstack([rng.uniform(-30, 130, size=(400, 2)), [[50.0, 0.0]] * 3])  # the last on lanes 0 and 1 exactly
    h = rng.uniform(-4, 4, size=len(p))
    for hh in (h, None):
        ref = table.distances_many(p, hh)
        assert table.closest(p, hh).tolist() == np.argmin(ref, axis=1).tolist()
        assert [net.get_closest_lane_index(q, None if hh is None else hh[i]) for i, q in enumerate(p)] == [
            RoadNetwork.get_closest_lane_index(net, q, None if hh is None else hh[i]) for i, q in enumerate(p)]
    assert table.closest(p[-1:], None).tolist() == [0]  # lanes 0 and 1 tie: the first
    kinds, params = table.kernel_rows
    for bad in ([1], [3, 5], [0]):  # NaN lanes: the first NaN column, as np.argmin
        prm = params.copy()
        prm[bad, 0] = np.nan
        out = np.empty((len(p), len(kinds)))
        best = closest_lanes_kernel(p, h, True, kinds, prm, out)
        assert best.tolist() == np.argmin(out, axis=1).tolist()
        assert set(best.tolist()) == {bad[0]}  # the first NaN always wins
    out = np.empty((1, len(kinds)))
    assert closest_lanes_kernel(np.array([[np.nan, 0.0]]), h[:1], True, kinds, params, out).tolist() == [0]


def test_libm_check_sees_a_planted_difference(monkeypatch):
    """``libm_matches_numpy`` compares every probe: numpy functions replaced by the C library's make it True; one
    last-bit change in one ``arctan2`` value (what AVX-512's SIMD loops do to some inputs) makes it False, and the
    lane table then leaves the kernel unused and answers by the numpy route."""
    import envs.fast_traffic as ft

    def by_libm(f):  # element by element, any shape (highway-env's lanes call these on scalars too)
        def g(*args):
            b = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in args))
            flat = [f(*v) for v in zip(*(a.ravel().tolist() for a in b))]
            return np.array(flat, dtype=np.float64).reshape(b[0].shape)
        return g

    def off_by_one_ulp(y, x):
        out = by_libm(math.atan2)(y, x)
        out[17] = np.nextafter(out[17], np.inf)
        return out

    net = RoadNetwork()
    net.add_lane("a", "b", StraightLane([0, 0], [100, 0]))
    net.__class__ = FastRoadNetwork
    for name, f in (("arctan", math.atan), ("sin", math.sin), ("cos", math.cos)):
        monkeypatch.setattr(ft.np, name, by_libm(f))
    try:
        ft.libm_matches_numpy.cache_clear()
        monkeypatch.setattr(ft.np, "arctan2", by_libm(math.atan2))
        assert ft.libm_matches_numpy() is True
        ft.libm_matches_numpy.cache_clear()
        monkeypatch.setattr(ft.np, "arctan2", off_by_one_ulp)
        assert ft.libm_matches_numpy() is False
        table = net.lane_table()
        assert table.kernel is None and table.kernel_rows is not None
    finally:
        monkeypatch.undo()
        ft.libm_matches_numpy.cache_clear()
    assert table.closest(np.array([[10.0, 1.0], [50.0, 3.0]]), None).tolist() == [0, 0]


def test_straight_coordinates_installed_and_copied():
    """The fast road's straight lanes answer ``local_coordinates`` by :class:`StraightCoordinates` (bitwise
    highway-env's), through deep copies and pickles; other lane types keep their own method."""
    import pickle

    env = make("simvis/merge-v0", True, perception="oracle", visibility_feature="off")
    env.reset(seed=0)
    lanes = env.road.network.lanes_list()
    straight = [ln for ln in lanes if type(ln) is StraightLane]
    assert straight and all(isinstance(ln.__dict__.get("local_coordinates"), StraightCoordinates) for ln in straight)
    assert all("local_coordinates" not in ln.__dict__ for ln in lanes if type(ln) is not StraightLane)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-100, 900, size=(300, 2))
    for ln in straight:
        assert [ln.local_coordinates(q) for q in pts] == [StraightLane.local_coordinates(ln, q) for q in pts]
    for twin in (copy.deepcopy(env.road.network), pickle.loads(pickle.dumps(env.road.network))):
        for ln, tw in zip(straight, [ln for ln in twin.lanes_list() if type(ln) is StraightLane]):
            assert [tw.local_coordinates(q) for q in pts[:20]] == [StraightLane.local_coordinates(ln, q) for q in pts[:20]]
    off = make("simvis/merge-v0", False)
    off.reset(seed=0)
    assert all("local_coordinates" not in ln.__dict__ for ln in off.road.network.lanes_list())


def test_surely_apart_only_where_highway_env_finds_no_contact():
    """Random rectangles near contact (side by side, nose to tail, turned, closing or opening at up to 40 m/s):
    wherever ``surely_apart`` says so, highway-env's polygon test answers not intersecting and not about to; and it
    says so for most of the pairs that highway-env finds apart by more than a few cm."""
    from highway_env import utils
    from highway_env.vehicle.kinematics import Vehicle

    rng = np.random.default_rng(11)
    road = Road(RoadNetwork.straight_road_network(lanes=2))
    dt = 1 / 15
    skipped = apart = clear = 0
    for _ in range(6000):
        a = Vehicle(road, rng.uniform(-5, 5, size=2), rng.uniform(-np.pi, np.pi), rng.uniform(-5, 40))
        b = Vehicle(road, a.position + rng.normal(scale=4.0, size=2), a.heading + rng.choice([0, rng.normal(scale=0.6)]),
                    rng.uniform(-5, 40))
        a.LENGTH, a.WIDTH, b.LENGTH, b.WIDTH = rng.uniform(0.5, 12), rng.uniform(0.5, 3), rng.uniform(0.5, 12), rng.uniform(0.5, 3)
        hit = utils.are_polygons_intersecting(a.polygon(), b.polygon(), a.velocity * dt, b.velocity * dt)
        sure = surely_apart(a, b, dt)
        if sure:
            assert hit[:2] == (False, False)
            skipped += 1
        if hit[:2] == (False, False):
            apart += 1
        if sure or hit[0] or hit[1]:
            continue
        # apart per highway-env but not skipped: only where the separation is within the margin's reach of zero,
        # which random pairs rarely are
        clear += 1
    assert skipped > 0.9 * apart  # the filter is not vacuous
    assert clear < 0.1 * apart
    # exact contact, and contact after dt only: never skipped
    a = Vehicle(road, [0.0, 0.0], 0.0, 0.0)
    assert not surely_apart(a, Vehicle(road, [a.LENGTH, 0.0], 0.0, 0.0), dt)  # nose touches tail
    assert surely_apart(a, Vehicle(road, [a.LENGTH + 1e-3, 0.0], 0.0, 0.0), dt)
    assert not surely_apart(Vehicle(road, [0.0, 0.0], 0.0, 20.0), Vehicle(road, [a.LENGTH + 1.0, 0.0], 0.0, 0.0), dt)
    assert not surely_apart(Vehicle(road, [0.0, 0.0], 0.0, 0.0), Vehicle(road, [a.LENGTH + 1.0, 0.0], np.pi, 20.0), dt)
    zero = Vehicle(road, [0.0, 30.0], 0.0, 0.0)
    zero.WIDTH = 0.0
    assert not surely_apart(a, zero, dt)  # a degenerate rectangle is highway-env's to judge


def test_neighbour_ties_follow_highway_env():
    """Two vehicles at the same longitudinal place: highway-env keeps the last front and the first rear."""
    from highway_env.vehicle.kinematics import Vehicle

    net = RoadNetwork.straight_road_network(lanes=1)
    road = Road(network=net)
    lane = net.get_lane(("0", "1", 0))
    ego = Vehicle(road, lane.position(50, 0))
    f1, f2 = Vehicle(road, lane.position(60, 0.5)), Vehicle(road, lane.position(60, -0.5))
    r1, r2 = Vehicle(road, lane.position(40, 0.5)), Vehicle(road, lane.position(40, -0.5))
    road.vehicles = [r1, f1, ego, f2, r2]
    ref = Road.neighbour_vehicles(road, ego)
    assert ref == (f2, r1)
    side = Vehicle(road, lane.position(50, 1.0))  # level with the ego: highway-env counts it in front
    install_fast_traffic(road)
    road._fast_act = _ActSnapshot(road)
    assert road.neighbour_vehicles(ego) == ref
    road.vehicles = [side, r1, f1, ego, f2, r2]
    road._fast_act = _ActSnapshot(road)
    assert road.neighbour_vehicles(ego) == Road.neighbour_vehicles(road, ego) == (side, r1)
    assert road.neighbour_vehicles(side) == Road.neighbour_vehicles(road, side) == (ego, r1)


def test_a_copy_made_during_act_answers_from_its_own_state():
    """highway-env deep-copies vehicles (and their road) to predict them; the copy must not use the original's
    act-time snapshot, whose positions it no longer shares."""
    env = make("simvis/highway-fast-v0", True, perception="oracle", visibility_feature="off")
    env.reset(seed=0)
    road = env.road
    road._fast_act = _ActSnapshot(road)
    v = road.vehicles[1]
    twin = copy.deepcopy(v)
    assert twin.road._fast_act is None
    twin.road.vehicles[2].position[0] += 1000.0  # moved in the copy only
    assert twin.road.neighbour_vehicles(twin.road.vehicles[1]) == Road.neighbour_vehicles(twin.road, twin.road.vehicles[1])
    road._fast_act = None


def test_install_keeps_the_episode_and_key_off_runs_highway_env():
    on, off = make("simvis/intersection-fast-v0", True), make("simvis/intersection-fast-v0", False)
    on.reset(seed=0)
    off.reset(seed=0)
    assert type(on.road) is FastRegulatedRoad and type(on.road.network) is FastRoadNetwork
    assert type(off.road) is RegulatedRoad and type(off.road.network) is RoadNetwork
    with pytest.raises(ValueError, match="fast_traffic"):
        gym.make("simvis/highway-fast-v0", config={"fast_traffic": "yes"})


# ------------------------------------------------------------------------------------------- per episode
def _diff(a, b, path: str) -> str | None:
    """The first difference between two step outputs (floats within POS_TOL, everything else exactly)."""
    if isinstance(a, dict) or hasattr(a, "keys"):
        if list(a.keys()) != list(b.keys()):
            return f"{path}: keys {list(a.keys())} != {list(b.keys())}"
        for k in a.keys():
            d = _diff(a[k], b[k], f"{path}[{k!r}]")
            if d:
                return d
        return None
    if isinstance(a, (list, tuple)) and not (a and isinstance(a[0], (float, np.floating))):
        if len(a) != len(b):
            return f"{path}: length {len(a)} != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b)):
            d = _diff(x, y, f"{path}[{i}]")
            if d:
                return d
        return None
    if isinstance(a, np.ndarray) or isinstance(a, (float, np.floating, list, tuple)):
        x, y = np.asarray(a), np.asarray(b)
        if x.shape != y.shape:
            return f"{path}: shape {x.shape} != {y.shape}"
        if x.dtype.kind == "f":
            if not np.allclose(x, y, rtol=0, atol=POS_TOL, equal_nan=True):
                return f"{path}: max |diff| {np.nanmax(np.abs(x - y))}"
            return None
        if x.dtype.kind == "O":
            return None if all(_diff(p, q, path) is None for p, q in zip(x.ravel(), y.ravel())) else f"{path}"
        return None if np.array_equal(x, y) else f"{path}: {x} != {y}"
    return None if a == b else f"{path}: {a!r} != {b!r}"


def _traffic(env) -> dict:
    vs = env.road.vehicles
    return {
        "n": len(vs),
        "position": np.array([v.position for v in vs]).reshape(-1, 2),
        "speed": np.array([v.speed for v in vs], dtype=float),
        "heading": np.array([v.heading for v in vs], dtype=float),
        "crashed": [bool(v.crashed) for v in vs],
        "lane_index": [v.lane_index for v in vs],
        "target_lane_index": [getattr(v, "target_lane_index", None) for v in vs],
    }


def compare_episode(env_id: str, seed: int, steps: int) -> dict:
    """Run one episode with the key on and off, same seed and actions; the first divergence and what happened."""
    on, off = make(env_id, True), make(env_id, False)
    out = {"env_id": env_id, "seed": seed, "steps": 0, "divergence": None, "crashes": 0, "lane_changes": 0,
           "added": 0}
    (obs_on, info_on), (obs_off, info_off) = on.reset(seed=seed), off.reset(seed=seed)
    for info in (info_on, info_off):  # reset's info rates a random action_space sample (unseeded), not traffic
        del info["action"], info["rewards"]
    d = _diff([obs_on, info_on], [obs_off, info_off], "reset") or _diff(_traffic(on), _traffic(off), "traffic")
    seen = {id(v) for v in off.road.vehicles}
    last_lane = {id(v): v.lane_index for v in off.road.vehicles}
    if d:
        out["divergence"] = (0, d)
        return out
    for t, a in enumerate(actions(off, seed, steps), start=1):
        r_on, r_off = on.step(a), off.step(a)
        d = _diff(list(r_on), list(r_off), "step") or _diff(_traffic(on), _traffic(off), "traffic")
        out["steps"] = t
        for v in off.road.vehicles:
            if id(v) not in seen:
                seen.add(id(v))
                out["added"] += 1
            elif last_lane.get(id(v)) not in (None, v.lane_index) and last_lane[id(v)][:2] == v.lane_index[:2]:
                out["lane_changes"] += 1
            last_lane[id(v)] = v.lane_index
        out["crashes"] = max(out["crashes"], sum(bool(v.crashed) for v in off.road.vehicles))
        if d:
            out["divergence"] = (t, d)
            return out
        if r_off[2] or r_off[3]:
            break
    return out


def _episodes(seeds, steps: int) -> list[dict]:
    return [compare_episode(env_id, s, steps) for env_id in IDS for s in seeds]


def _assert_no_divergence(rows: list[dict]) -> None:
    bad = [r for r in rows if r["divergence"]]
    assert not bad, "diverged episodes:\n" + "\n".join(
        f"  {r['env_id']} seed {r['seed']} step {r['divergence'][0]}: {r['divergence'][1]}" for r in bad
    )


#: The default suite's episode ids: highway-v0 and intersection-v0 are highway-fast's and intersection-fast's
#: classes at 15 Hz (3 to 5 times the frames a step); the slow test runs them too.
QUICK_EPISODE_IDS = [i for i in IDS if i not in ("simvis/highway-v0", "simvis/intersection-v0")]


@pytest.mark.parametrize("env_id", QUICK_EPISODE_IDS)
def test_episode_same_with_key_on_and_off_fast(env_id):
    rows = [compare_episode(env_id, 11, 3)]
    _assert_no_divergence(rows)
    assert rows[0]["steps"] >= 1


def test_episode_events_covered_fast():
    """Episodes that see spawned traffic and crashes at the junction, lane changes and a crash on the highway."""
    junction = compare_episode("simvis/intersection-fast-v0", 1, 8)
    highway = compare_episode("simvis/highway-fast-v0", 0, 4)
    _assert_no_divergence([junction, highway])
    assert junction["added"] > 0 and junction["crashes"] > 0
    assert highway["lane_changes"] > 0


#: The slow test's reset seeds per id, in chunks over all ids: one test of all 50 ran ~20 CPU-minutes on one
#: worker (most of `make test-slow`); ten chunks spread over the xdist workers.
FULL_SEEDS, FULL_CHUNK = 50, 5


@pytest.mark.slow
@pytest.mark.parametrize("first_seed", range(0, FULL_SEEDS, FULL_CHUNK))
def test_episodes_same_with_key_on_and_off_full(first_seed):
    """50 reset seeds per id, each to its end (at most 200 steps); each chunk of 5 seeds (all ids) also sees
    crashes, lane changes and spawned traffic."""
    rows = _episodes(range(first_seed, first_seed + FULL_CHUNK), 200)
    _assert_no_divergence(rows)
    assert sum(r["crashes"] > 0 for r in rows) > 0
    assert sum(r["lane_changes"] for r in rows) > 0
    assert sum(r["added"] for r in rows) > 0
