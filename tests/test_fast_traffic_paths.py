"""Per-function equality of the newer fast-traffic paths (envs.fast_traffic) with what they replace.

The reference is numpy's ``np.clip`` itself (bit for bit, type included) and highway-env's own vehicle code run
without the fast path on the same recorded states.
"""

from __future__ import annotations

import copy
import itertools

import gymnasium as gym
import numpy as np
import pytest
from highway_env.road.lane import SineLane, StraightLane
from highway_env.vehicle import behavior as hw_behavior
from highway_env.vehicle import controller as hw_controller

import envs  # noqa: F401  (registers the ids)
from envs import fast_traffic
from envs.fast_traffic import (
    lane_coordinates,
    lane_on_lane,
    scalar_clip,
    scalar_clips,
    straight_lane_rows,
)

SPECIAL = [0.0, -0.0, 1.0, -1.0, 0.5, -0.5, 1e-300, -1e-300, 5e-324, np.inf, -np.inf, np.nan, 3.0, -7.25, 1e308]


def _same(a, b) -> bool:
    """Bitwise equal and of the same type (NaN payloads included)."""
    return type(a) is type(b) and np.asarray(a).tobytes() == np.asarray(b).tobytes()


def test_scalar_clip_is_np_clip_bit_for_bit():
    rng = np.random.default_rng(0)
    bounds = SPECIAL + [0, 1, -1, np.int64(3), np.float64(-2.5)]
    cases = [(x, lo, hi) for a in SPECIAL for x in (float(a), np.float64(a)) for lo, hi in itertools.product(bounds, repeat=2)]
    cases += [(float(a), lo, hi) for a in rng.normal(scale=3.0, size=300) for lo, hi in ((-1, 1), (0.0, 2.5), (-2.0, -1.0))]
    for x, lo, hi in cases:
        assert _same(scalar_clip(x, lo, hi), np.clip(x, lo, hi)), (x, lo, hi)
    assert len(cases) > 10_000


@pytest.mark.parametrize("args", [(np.array([2.0, -3.0, np.nan]), -1, 1), (3, 0, 2), (np.float32(2.5), 0.0, 1.0),
                                  (2.5, None, 1.0), (True, 0, 1)])
def test_scalar_clip_passes_everything_else_to_np_clip(args):
    out, ref = scalar_clip(*args), np.clip(*args)
    assert type(out) is type(ref)
    np.testing.assert_array_equal(out, ref)


def test_scalar_clips_swaps_only_inside_and_restores_on_error():
    assert hw_behavior.np is np and hw_controller.np is np
    with pytest.raises(RuntimeError):
        with scalar_clips():
            assert hw_behavior.np.clip is scalar_clip and hw_controller.np.clip is scalar_clip
            assert hw_behavior.np.cos is np.cos and hw_behavior.np.linalg is np.linalg
            with scalar_clips():  # re-entrant
                pass
            assert hw_controller.np.clip is scalar_clip
            raise RuntimeError
    assert hw_behavior.np is np and hw_controller.np is np


@pytest.mark.parametrize("fast", [True, False])
def test_the_egos_action_clips_with_scalar_clip_only_with_the_key_on(fast):
    """The env's ``_simulate`` (the ego's action, then highway-env's frames) runs inside ``scalar_clips`` with the key
    on, outside it with the key off; numpy is back in highway-env's modules after the step either way."""
    env = gym.make("simvis/cutout-v0", config={"fast_traffic": fast}).unwrapped
    env.reset(seed=0)
    seen = []
    act = env.action_type.act

    def recording_act(action):
        seen.append(hw_controller.np.clip is scalar_clip)
        return act(action)

    env.action_type.act = recording_act
    env.add_frame_callback(lambda e: seen.append(hw_behavior.np.clip is scalar_clip))
    env.step(3)
    assert seen and set(seen) == {fast}
    assert hw_behavior.np is np and hw_controller.np is np


@pytest.mark.parametrize("env_id", ["simvis/left-turn-v0", "simvis/occluded-merge-v0", "simvis/intersection-fast-v0"])
def test_vehicle_decisions_with_scalar_clips_are_highway_envs(env_id):
    check_decisions_with_scalar_clips(env_id)


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["simvis/cutout-v0", "simvis/highway-fast-v0", "simvis/merge-v0"])
def test_vehicle_decisions_with_scalar_clips_are_highway_envs_highways(env_id):
    check_decisions_with_scalar_clips(env_id)


def check_decisions_with_scalar_clips(env_id: str) -> None:
    """On states recorded from a key-off episode: every vehicle's ``act`` (IDM, MOBIL, steering) gives bitwise the
    same action and lane decisions with the fast clips as with numpy's (2 states, up to 6 vehicles each: each is
    deep-copied with its road, so that its neighbours are its own road's)."""
    env = gym.make(env_id, config={"fast_traffic": False, "perception": "oracle"}).unwrapped
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(2):
        for v in env.road.vehicles[:6]:
            a, b = copy.deepcopy(v), copy.deepcopy(v)
            a.act()
            with scalar_clips():
                b.act()
            assert a.action.keys() == b.action.keys()
            for k in a.action:
                assert _same(a.action[k], b.action[k]), (env_id, k, a.action[k], b.action[k])
            assert getattr(a, "target_lane_index", None) == getattr(b, "target_lane_index", None)
            checked += 1
        _, _, term, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
        if term or trunc:
            break
    assert checked > 0


def test_the_road_is_fast_from_its_creation_so_the_reset_warm_up_runs_fast():
    """The env's ``road`` setter installs the fast paths (key on) as a scenario's ``_make_road`` assigns it, before
    ``_make_vehicles`` simulates the junction's spawned traffic; key off leaves highway-env's classes."""
    from highway_env.road.road import Road, RoadNetwork

    from envs.fast_traffic import FastRoad, FastRoadNetwork

    on = gym.make("simvis/left-turn-v0").unwrapped
    for fast, road_cls, net_cls in ((False, Road, RoadNetwork), (True, FastRoad, FastRoadNetwork)):
        on.config["fast_traffic"] = fast
        on.road = Road(network=RoadNetwork.straight_road_network(lanes=2))
        assert type(on.road) is road_cls and type(on.road.network) is net_cls
    seen = []
    make_vehicles = type(on)._make_vehicles

    def spy(self, *args, **kwargs):
        seen.append(type(self.road).__name__)
        return make_vehicles(self, *args, **kwargs)

    type(on)._make_vehicles = spy
    try:
        on.reset(seed=0)
    finally:
        type(on)._make_vehicles = make_vehicles
    assert seen == ["FastRegulatedRoad"]


# ------------------------------------------------------------------------------- scalar straight-lane route
def _numpy_lane_rows(lane, points: np.ndarray, margin: float) -> tuple[np.ndarray, list]:
    """The numpy route of ``_ActSnapshot.lane`` (itself checked bitwise against highway-env's ``local_coordinates``
    and ``on_lane`` in tests/test_fast_traffic.py)."""
    s, r = lane_coordinates(lane, points)
    rows = np.flatnonzero(lane_on_lane(lane, s, r, margin=margin))
    return s, rows[np.argsort(s[rows], kind="stable")].tolist()


def _probe_points(lane, rng) -> np.ndarray:
    """Points around a lane, with the on-lane boundaries hit exactly and repeated longitudinals (ties)."""
    s = np.concatenate([rng.uniform(-20, lane.length + 20, 24), [-lane.VEHICLE_LENGTH, lane.length + lane.VEHICLE_LENGTH,
                                                                  0.0, lane.length]])
    r = np.concatenate([rng.uniform(-6, 6, 24), [0.0, 0.0, lane.width / 2 + 1, -(lane.width / 2 + 1)]])
    pts = np.array([lane.position(a, b) for a, b in zip(s, r)])
    return np.vstack([pts, pts[:6], pts[:3] + [0.0, 1e-9]])  # exact duplicates: ties keep the row order


@pytest.mark.parametrize("env_id", ["simvis/cutout-v0", "simvis/intersection-v0", "simvis/merge-v0",
                                    "simvis/occluded-merge-v0"])
def test_straight_lane_rows_are_the_numpy_route_bit_for_bit(env_id):
    env = gym.make(env_id, config={"fast_traffic": False, "perception": "oracle"}).unwrapped
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    objs = [o.position for o in env.road.vehicles + env.road.objects]
    lanes = [ln for ln in env.road.network.lanes_list() if type(ln) in (StraightLane, SineLane)]
    assert lanes
    if "merge" in env_id:  # the merges' ramp: the sine branch is checked too
        assert any(type(ln) is SineLane for ln in lanes)
    checked = 0
    for lane in lanes:
        pts = np.vstack([np.array(objs).reshape(-1, 2), _probe_points(lane, rng)])
        for margin in (1, 0.0):
            s_ref, rows_ref = _numpy_lane_rows(lane, pts, margin)
            s, rows = straight_lane_rows(lane, pts.tolist(), margin=margin)
            assert np.array(s).tobytes() == s_ref.tobytes() and all(type(x) is float for x in s)
            assert rows == rows_ref, (env_id, lane)
            checked += len(rows)
    assert checked > 50


def test_straight_lane_rows_reject_a_wrong_answer():
    """The comparison above is not vacuous: a lateral test off by one margin, or an unstable tie order, differs."""
    lane = StraightLane([0.0, 0.0], [100.0, 0.0])
    pts = [[10.0, 2.9], [10.0, 3.1], [10.0, 0.0], [5.0, 0.0]]
    s, rows = straight_lane_rows(lane, pts, margin=1)
    assert rows == [3, 0, 2] and straight_lane_rows(lane, pts, margin=0)[1] == [3, 2]
    assert _numpy_lane_rows(lane, np.array(pts), 1)[1] == rows
    # a sine lane's lateral is measured from its curve: points 2.5 m off the straight line but on the curve are on it
    sine = SineLane([0.0, 0.0], [100.0, 0.0], 2.5, np.pi / 20, 0.0)
    on_curve = [[10.0, 2.5], [30.0, -2.5], [50.0, 2.5]]  # sin(pi/2), sin(3pi/2), sin(5pi/2): on the centre line
    assert straight_lane_rows(sine, on_curve, margin=0)[1] == [0, 1, 2] == _numpy_lane_rows(sine, np.array(on_curve), 0)[1]
    assert straight_lane_rows(StraightLane([0.0, 0.0], [100.0, 0.0], width=4.0), on_curve, margin=0)[1] == []
    assert straight_lane_rows(sine, [[10.0, -2.5]], margin=0)[1] == []  # 5 m off the curve


@pytest.mark.parametrize("env_id", ["simvis/cutout-v0", "simvis/intersection-v0"])
def test_act_snapshot_scalar_and_numpy_routes_agree(env_id, monkeypatch):
    """Every lane of the network through ``_ActSnapshot.lane``, scalar route (the default for these sizes) against
    the numpy route (forced with ``SCALAR_LANE_OBJECTS = 0``): the same coordinates, sorted values and rows."""
    env = gym.make(env_id).unwrapped
    env.reset(seed=2)
    for _ in range(3):
        env.step(1)
    road = env.road
    assert len(road.vehicles) + len(road.objects) <= fast_traffic.SCALAR_LANE_OBJECTS
    scalar = fast_traffic._ActSnapshot(road)
    monkeypatch.setattr(fast_traffic, "SCALAR_LANE_OBJECTS", 0)
    vector = fast_traffic._ActSnapshot(road)
    n = 0
    for lane in road.network.lanes_list():
        (a, sa, ra), (b, sb, rb) = scalar.lane(lane), vector.lane(lane)
        assert np.asarray(a, dtype=np.float64).tobytes() == np.asarray(b).tobytes()
        assert np.array(sa, dtype=np.float64).tobytes() == np.array(sb, dtype=np.float64).tobytes() and ra == rb
        n += type(lane) is StraightLane
    assert n > 0


# ------------------------------------------------------------------------------- scalar collision candidates
@pytest.mark.parametrize("env_id", ["simvis/intersection-v0", "simvis/merge-v0", "simvis/left-turn-v0",
                                    "simvis/cutout-v0"])
def test_collision_candidates_scalar_and_numpy_routes_agree(env_id, monkeypatch):
    """On recorded states, plus every pair moved to its pre-check radius (and 1 ulp / 1 nm either side): the loop
    (``SCALAR_COLLISION_PAIRS`` large) and the all-pairs numpy route (0) keep the same pairs in the same order."""
    env = gym.make(env_id, config={"fast_traffic": False, "perception": "oracle"}).unwrapped
    env.reset(seed=4)
    rng = np.random.default_rng(4)
    cases = 0
    for _ in range(3):
        vs, objs = list(env.road.vehicles), list(env.road.objects)
        for dt in (1 / 15, 0.2):
            _agree(vs, objs, dt, monkeypatch)
            cases += 1
        _, _, term, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
        if term or trunc:
            break
    # boundary cases: the second vehicle placed at the radius of the first, along a random direction
    v0, v1 = (copy.deepcopy(v) for v in env.road.vehicles[:2])
    dt = 1 / 15
    radius = (v0.diagonal + v1.diagonal) / 2 + v0.speed * dt + fast_traffic.COLLISION_SLACK
    kept = []
    for eps in (-1e-9, 0.0, 1e-9):
        for a in rng.uniform(-np.pi, np.pi, 5):
            v1.position = v0.position + (radius + eps) * np.array([np.cos(a), np.sin(a)])
            kept.append(_agree([v0, v1], [], dt, monkeypatch))
            cases += 1
    assert [(0, 1)] in kept and [] in kept  # both sides of the radius were reached
    assert cases >= 17


def _agree(vehicles, objects, dt, monkeypatch) -> list:
    monkeypatch.setattr(fast_traffic, "SCALAR_COLLISION_PAIRS", 10**9)
    scalar = fast_traffic.collision_candidates(vehicles, objects, dt)
    monkeypatch.setattr(fast_traffic, "SCALAR_COLLISION_PAIRS", 0)
    vector = fast_traffic.collision_candidates(vehicles, objects, dt)
    monkeypatch.undo()
    assert scalar == vector
    return scalar


@pytest.mark.parametrize("env_id", ["simvis/cutout-v0", "simvis/occluded-merge-v0", "simvis/merge-v0",
                                    "simvis/highway-fast-v0"])
def test_close_objects_scalar_and_numpy_routes_agree(env_id, monkeypatch):
    """``close_objects_to`` (the observation's query) on recorded states, for every vehicle on a straight lane and
    the observation's argument sets: the plain-float route (the default at these sizes) gives the numpy route's
    objects in its order."""
    env = gym.make(env_id).unwrapped
    env.reset(seed=6)
    rng = np.random.default_rng(6)
    n = 0
    for _ in range(3):
        road = env.road
        assert len(road.vehicles) + len(road.objects) <= fast_traffic.SCALAR_LANE_OBJECTS
        for v in road.vehicles:
            if type(getattr(v, "lane", None)) is not StraightLane:
                continue
            for kw in ({"distance": 200.0, "count": 9, "see_behind": True}, {"distance": 60.0, "see_behind": False},
                       {"distance": 120.0, "vehicles_only": True, "sort": False}, {"distance": 35.0}):
                a = road.close_objects_to(v, **kw)
                monkeypatch.setattr(fast_traffic, "SCALAR_LANE_OBJECTS", 0)
                b = road.close_objects_to(v, **kw)
                monkeypatch.undo()
                assert a == b, (env_id, kw)
                n += len(a)
        _, _, term, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
        if term or trunc:
            break
    assert n > 20
