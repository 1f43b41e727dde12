"""The worst-case hidden road user planner (agents/phantom.py): kinematics against simulation, conflict geometry
against shapely, the control arm against IDM + MOBIL, and hand-built scenes where sight never opens or opens."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
import shapely.affinity
from scenes import ego_alone, episode_actions

import envs
from agents.phantom import (
    HiddenRoadUserParams,
    WorstCaseHiddenPlanner,
    clearing_time,
    make_worst_case_planner,
    route_conflicts,
    route_lanes,
    stopping_distance,
)
from agents.rule_based import make_planner
from envs.road_visibility import LaneVisibility, RoadVisibility, merge_stretches

SPACING = 2.0
PROBE = (4.0, 1.8, 1.5)


def STRICT(env):  # noqa: N802  (a planner factory like the others)
    """The pure worst case of issue 25 (a phantom at the speed limit + 2 m/s that never brakes): the hand-worked
    numbers below are for it, whatever the tuned defaults."""
    return make_worst_case_planner(env, phantom_speed_margin=2.0, phantom_decel=0.0)


def full_map(u, hidden=lambda li, lane, s: False, constant=False) -> RoadVisibility:
    """A hand-built map over every lane of the network: probes every ``SPACING`` m, hidden where
    ``hidden(lane_index, lane, s)`` (``s``: the probes' arc positions, an array) is true."""
    lanes = []
    for a, tos in u.road.network.graph.items():
        for b, ls in tos.items():
            for k, lane in enumerate(ls):
                s = (np.arange(max(int(lane.length // SPACING), 1)) + 0.5) * SPACING
                h = np.broadcast_to(np.asarray(hidden((a, b, k), lane, s), bool), s.shape).copy()
                lanes.append(LaneVisibility((a, b, k), s, np.where(h, 0.0, 1.0), np.zeros(len(s), bool), h,
                                            merge_stretches(s, h, SPACING, float(lane.length)), np.ones(len(s), bool)))
    return RoadVisibility(tuple(lanes), 0.5, SPACING, PROBE, "car", constant=constant)


# ------------------------------------------------------------------------------------- kinematics


def _simulate(v, target, dt, tau, reaction=0.0, decel=None, distance=None, h=1e-4):
    """Step-by-step (trapezoidal, step ``h``) highway-env's speed control toward ``target`` for ``dt`` (toward a
    lower target: speed kept, the planner's pessimistic case), then ``reaction`` s at that speed, then braking at
    ``decel`` to a stop: the distance; or, with ``distance``, the time to cover it holding ``target`` (toward a
    lower target: at it at once)."""
    x, w = 0.0, (target if distance is not None and target < v else v)
    if distance is None:
        for _ in range(int(round(dt / h))):
            w_new = w + h * (target - w) / tau if target > v else w
            x += 0.5 * (w + w_new) * h
            w = w_new
        return x + w * reaction + w * w / (2 * decel)
    t = 0.0
    while x < distance and t < 100:
        w_new = w + h * (target - w) / tau if target > w else w
        step = 0.5 * (w + w_new) * h
        if x + step >= distance:
            return t + h * (distance - x) / step
        x, w, t = x + step, w_new, t + h
    return np.inf


@pytest.mark.parametrize("v, target, dt", [(0.0, 4.5, 1.0), (0.0, 4.5, 0.2), (10.0, 15.0, 0.2), (10.0, 5.0, 0.2)])
def test_stopping_distance_matches_simulation(v, target, dt):
    got = stopping_distance(v, target, dt, 0.6, 0.5, 4.0)
    assert got == pytest.approx(_simulate(v, target, dt, 0.6, 0.5, 4.0), abs=2e-3)


@pytest.mark.parametrize("v, target, dist", [(0.0, 4.5, 17.0), (3.0, 9.0, 25.0), (10.0, 5.0, 20.0), (9.0, 9.0, 1.0)])
def test_clearing_time_matches_simulation(v, target, dist):
    assert clearing_time(v, target, dist, 0.6) == pytest.approx(_simulate(v, target, 0.0, 0.6, distance=dist),
                                                                 abs=2e-3)


def test_params_are_checked_by_name():
    for bad in ({"reaction_time": -1.0}, {"comfort_decel": 0.0}, {"visibility_threshold": 1.5},
                {"creep_speed": float("nan")}, {"lookahead": "far"}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            HiddenRoadUserParams(**bad)
    assert HiddenRoadUserParams(phantom_speed_margin=-3.0).phantom_speed_margin == -3.0
    env = None  # the planner keeps the env for its decisions only
    with pytest.raises(ValueError, match="bogus"):
        make_worst_case_planner(env, bogus=1)
    p = make_planner("worst-case-hidden", env, hidden=HiddenRoadUserParams(reaction_time=0.9))
    assert isinstance(p, WorstCaseHiddenPlanner) and p.h.reaction_time == 0.9


# --------------------------------------------------------------------------------------- geometry


def _junction(seed=0):
    env = envs.make("simvis/intersection-fast-v0", {"initial_vehicle_count": 0, "spawn_probability": 0.0,
                                                    "duration": 40})
    u, _, _ = ego_alone(env, seed)  # the scene is what the hand-built map says
    return env, u


def test_conflicts_match_shapely():
    env, u = _junction()
    ego = u.vehicle
    route = route_lanes(u, ego, ego.lane_index, 150.0)
    assert [li[:2] for li, _, _ in route] == [("o0", "ir0"), ("ir0", "il1"), ("il1", "o1")]  # the left turn

    def line(lane):
        return shapely.LineString([lane.position(s, 0.0) for s in np.linspace(0, lane.length, 400)])

    # the reference: the ego's footprint (a shapely rectangle) every 0.25 m along the route, exact distances
    arcs, boxes, offset = [], [], 0.0
    for _, lane, _ in route:
        for s in np.arange(0.0, lane.length, 0.25):
            x, y = lane.position(s, 0.0)
            box = shapely.box(-0.5 * ego.LENGTH, -0.5 * ego.WIDTH, 0.5 * ego.LENGTH, 0.5 * ego.WIDTH)
            box = shapely.affinity.translate(shapely.affinity.rotate(box, lane.heading_at(s), use_radians=True), x, y)
            arcs.append(offset + s)
            boxes.append(box)
        offset += lane.length
    arcs, boxes = np.array(arcs), np.array(boxes)
    nodes = {li[0] for li, _, _ in route} | {li[1] for li, _, _ in route}
    expect = {}
    for a, tos in u.road.network.graph.items():
        for b, lanes in tos.items():
            for k, lane in enumerate(lanes):
                if (a, b) in {li[:2] for li, _, _ in route} or a in nodes or b == route[0][0][0]:
                    continue
                near = shapely.distance(boxes, line(lane)) < 2.0
                if near.any():
                    expect[(a, b, k)] = float(arcs[near].min())
    got = {c.lane_index: c for c in route_conflicts(u.road.network, route, 2.0, (ego.LENGTH, ego.WIDTH))}
    assert set(got) == set(expect)
    assert ("ir2", "il0", 0) in got  # the oncoming straight crosses the left turn
    assert ("ir0", "il2", 0) not in got and ("il0", "o0", 0) not in got  # a sibling; the parallel opposite lane
    for li, c in got.items():
        assert c.route_in == pytest.approx(expect[li], abs=1.0)  # the 1 m sampling
    # inside the junction, the lane the ego came from is behind it, not a conflict; the crossing lanes still are
    inside = {c.lane_index for c in route_conflicts(u.road.network, route_lanes(u, ego, ("ir0", "il1", 0), 150.0),
                                                    2.0, (ego.LENGTH, ego.WIDTH))}
    assert ("o0", "ir0", 0) not in inside and ("ir2", "il0", 0) in inside


# ---------------------------------------------------------------------------------- control arm


def _identical(scenario, seeds, steps, env_key=False):
    env = envs.make(scenario, {"perception": "calibrated"})
    idm = make_planner("idm-mobil", env)
    # H3's constant map (the env's map, all_visible()), and a hand-built all-visible map that does not say it is
    # constant (the rules themselves must then impose nothing)
    wch_const = make_worst_case_planner(env)
    wch_const.road_visibility = lambda u: u.road_visibility().all_visible()
    wch_hand = make_worst_case_planner(env)
    wch_hand.road_visibility = lambda u: full_map(u)
    for seed in seeds:
        ref = episode_actions(env, idm, seed, steps)
        assert episode_actions(env, wch_const, seed, steps) == ref
        assert episode_actions(env, wch_hand, seed, steps) == ref
    if env_key:  # the control arm as the study runs it: the env's own key
        env_c = envs.make(scenario, {"perception": "calibrated", "road_visibility_constant": True})
        wch = make_worst_case_planner(env_c)
        for seed in seeds:
            assert episode_actions(env_c, wch, seed, steps) == episode_actions(env, idm, seed, steps)


def test_all_visible_is_idm_mobil_fast():
    _identical("simvis/intersection-fast-v0", [0], 6)


@pytest.mark.slow
def test_all_visible_is_idm_mobil():
    for scenario in ("simvis/intersection-fast-v0", "simvis/cutout-v0"):
        _identical(scenario, [1, 2, 3], 1000, env_key=True)


# ---------------------------------------------------------------------------- hand-built scenes


def _drive_junction(make, open_at: float, steps: int = 40):
    """The ego alone at the junction. The other arms' approaches are hidden in their last 60 m while the ego is
    more than ``open_at`` m before the first conflict zone; then the map shows everything. Returns the route arcs
    of the ego's centre, the first zone's start (centre arc), whether it arrived, the planner."""
    env, u = _junction()
    planner = make(env)
    ego = u.vehicle
    route = route_lanes(u, ego, ego.lane_index, 150.0)
    first = min(c.route_in for c in route_conflicts(u.road.network, route, 2.0, (ego.LENGTH, ego.WIDTH)))

    def front(e):  # the route arc of the ego's centre (the zones' arcs are of the centre)
        for li, lane, off in route:
            if tuple(e.lane_index) == li:
                return off + float(lane.local_coordinates(e.position)[0])
        return np.inf

    def rv(u):
        blocked = first - front(u.vehicle) > open_at
        return full_map(u, lambda li, lane, s: blocked and li[0].startswith("o") and li[0] != "o0"
                        and s > lane.length - 60.0)

    planner.road_visibility = rv
    obs = u.observation_type.observe()
    fronts, arrived = [], False
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(int(planner(obs)))
        fronts.append(front(u.vehicle))
        if term or trunc:
            arrived = bool(u.ego_arrived()) and not u.vehicle.crashed
            break
    return np.array(fronts), first, arrived, planner


TUNED = make_worst_case_planner  # the tuned defaults: a phantom 2 m/s under the limit that brakes at 4 m/s^2


@pytest.mark.parametrize("make", [STRICT, TUNED], ids=["pure-worst-case", "tuned"])
def test_never_enters_where_sight_never_opens(make):
    fronts, first, arrived, planner = _drive_junction(make, open_at=-np.inf)
    assert not arrived and np.all(fronts < first)  # never into the first conflict zone
    ego = planner.env.unwrapped.vehicle
    assert ego.speed < 0.1 and first - fronts[-1] < 8.0  # it came up to where it can still stop, and waits there
    # the scene matters: IDM + MOBIL (nothing listed, nothing to yield to) drives straight in
    fronts, first, arrived, _ = _drive_junction(lambda env: make_planner("idm-mobil", env), open_at=-np.inf)
    assert arrived and np.any(fronts > first)


@pytest.mark.parametrize("make", [STRICT, TUNED], ids=["pure-worst-case", "tuned"])
def test_goes_where_sight_opens(make):
    # 1 Hz: from standstill the first step up (4.5 m/s) needs 5.8 m + 1 m margin to stop, so it waits 6.8 m out;
    # sight opening at 8 m is within its reach, and it must go
    fronts, first, arrived, planner = _drive_junction(make, open_at=8.0)
    assert arrived
    assert planner.rule_counts["conflict"] > 0  # it did slow for the hidden approaches first


def _road(scenario="simvis/cutout-v0"):
    env = envs.make(scenario, {"duration": 14})
    u, _, _ = ego_alone(env)  # the ego alone on the three-lane road (lane 1, x = 200 m, 25 m/s)
    return env, u, u.observation_type.observe()


def test_stops_behind_a_stopped_phantom():
    """A hidden stretch of the ego's lane from x = 300 m: a phantom's rear at 298 m (probe length 4). The ego
    (25 m/s, front at 202.5 m) needs 25 (0.2 + 0.5) + 25^2 / 8 = 95.6 m to stop, has 94.5: it brakes at once, stops
    before 298 m and stays; IDM + MOBIL (nothing listed) drives through."""
    for name, stops in (("worst-case-hidden", True), ("idm-mobil", False)):
        env, u, obs = _road()
        planner = make_planner(name, env)
        planner.road_visibility = lambda u: full_map(u, lambda li, lane, s: (li == ("0", "1", 1)) & (s >= 300.0))
        fronts = []
        for _ in range(60):
            obs, *_ = env.step(int(planner(obs)))
            fronts.append(u.vehicle.position[0] + 0.5 * u.vehicle.LENGTH)
        assert (max(fronts) < 298.0) == stops
        if stops:
            assert u.vehicle.speed < 0.1


def test_keeps_the_assured_clear_distance_and_keeps_moving():
    """Hidden from 40 m ahead of the ego's centre, always: the first hidden probe is 40-42 m ahead, so the clear
    distance is at least 40 - 2 - 2.5 - 1 = 34.5 m and at most 36.5 m. Target 10 m/s needs
    10 (0.2 + 0.5) + 10^2 / 8 = 19.5 m, target 15 needs 10.5 + 28.1 = 38.6 m: it settles at 10 m/s, and moves on."""
    env, u, obs = _road()
    planner = make_worst_case_planner(env)

    def rv(u):
        x = u.vehicle.position[0]
        return full_map(u, lambda li, lane, s: (li == ("0", "1", 1)) & (s > x + 40.0))

    planner.road_visibility = rv
    speeds = []
    for _ in range(50):
        obs, *_ = env.step(int(planner(obs)))
        speeds.append(float(u.vehicle.speed))
    assert max(speeds[-15:]) <= 10.0 + 0.2 and min(speeds[-15:]) >= 9.0


def test_lane_change_needs_a_phantom_follower_that_can_stop():
    """The right lane hidden behind the ego: a phantom at 30 + 2 m/s closing on the 25 m/s ego needs
    7 * 0.5 + 7^2 / 8 + 1 = 10.6 m to stop. Hidden up to 20 m behind the ego's centre (bumper gap 15.5 m): the lane
    change is allowed; up to 10 m behind (gap 5.5 m) or beside the ego: refused. The left lane stays visible."""
    env, u, obs = _road()
    planner = STRICT(env)
    ego = u.vehicle
    per = planner.perceive(obs)
    x = float(ego.position[0])
    right, left = ("0", "1", 2), ("0", "1", 0)
    for behind, allowed in ((20.0, True), (10.0, False), (-3.0, False)):
        planner.map = full_map(u, lambda li, lane, s, b=behind: (li == right) & (s >= x - b - 30.0) & (s <= x - b))
        assert planner.lane_change_allowed(u, ego, per, right) == allowed, behind
        assert planner.lane_change_allowed(u, ego, per, left)


def test_a_yielding_phantom_far_enough_out_does_not_restrict():
    """The west approach hidden up to 41 m before its end (last hidden probe at s = 59 of 100): a phantom there
    (front 2 m ahead of the probe) is 41 - 2 + lane_in m from the straight crossing's zone. At 12 m/s it arrives in
    that / 12 s; at 8 m/s braking at 4 m/s^2 it stops within 8 * 0.5 + 8^2 / 8 = 12 m: no phantom."""
    env, u = _junction()
    ego = u.vehicle
    route = route_lanes(u, ego, ego.lane_index, 150.0)
    conflict = next(c for c in route_conflicts(u.road.network, route, 2.0, (ego.LENGTH, ego.WIDTH))
                    if c.lane_index == ("ir1", "il3", 0))
    rv = full_map(u, lambda li, lane, s: (li == ("o1", "ir1", 0)) & (s < 60.0))
    strict = STRICT(env)
    strict.map = rv
    assert strict.phantom_arrival(u, conflict) == pytest.approx((41.0 - 2.0 + conflict.lane_in) / 12.0)
    yielding = make_worst_case_planner(env, phantom_speed_margin=-2.0, phantom_decel=4.0)
    yielding.map = rv
    assert yielding.phantom_arrival(u, conflict) == np.inf
    # hidden up to 5 m before the end: 5 - 2 + lane_in < 12 m, it cannot stop: it counts
    yielding.map = full_map(u, lambda li, lane, s: (li == ("o1", "ir1", 0)) & (s < 96.0))
    assert yielding.phantom_arrival(u, conflict) == pytest.approx((5.0 - 2.0 + conflict.lane_in) / 8.0)
