"""The worst-case hidden road user planner (agents/phantom.py): kinematics against simulation, conflict geometry
against shapely, the control arm against IDM + MOBIL, and hand-built scenes where sight never opens or opens."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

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


def full_map(u, hidden=lambda li, lane, s: False, constant=False) -> RoadVisibility:
    """A hand-built map over every lane of the network: probes every ``SPACING`` m, hidden where ``hidden``."""
    lanes = []
    for a, tos in u.road.network.graph.items():
        for b, ls in tos.items():
            for k, lane in enumerate(ls):
                s = (np.arange(max(int(lane.length // SPACING), 1)) + 0.5) * SPACING
                h = np.array([bool(hidden((a, b, k), lane, x)) for x in s], bool)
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
    env = envs.make("simvis/intersection-fast-v0")
    with pytest.raises(ValueError, match="bogus"):
        make_worst_case_planner(env, bogus=1)
    p = make_planner("worst-case-hidden", env, hidden=HiddenRoadUserParams(reaction_time=0.9))
    assert isinstance(p, WorstCaseHiddenPlanner) and p.h.reaction_time == 0.9


# --------------------------------------------------------------------------------------- geometry


def _junction(seed=0):
    env = envs.make("simvis/intersection-fast-v0", {"initial_vehicle_count": 0, "spawn_probability": 0.0,
                                                    "duration": 40})
    env.reset(seed=seed)
    u = env.unwrapped
    u.road.vehicles = [u.vehicle]  # the ego alone: the scene is what the hand-built map says
    return env, u


def test_conflicts_match_shapely():
    env, u = _junction()
    ego = u.vehicle
    route = route_lanes(u, ego, ego.lane_index, 150.0)
    assert [li[:2] for li, _, _ in route] == [("o0", "ir0"), ("ir0", "il1"), ("il1", "o1")]  # the left turn

    def line(lane):
        return shapely.LineString([lane.position(s, 0.0) for s in np.linspace(0, lane.length, 400)])

    rline = shapely.LineString(np.concatenate([shapely.get_coordinates(line(lane)) for _, lane, _ in route]))
    nodes = {li[0] for li, _, _ in route} | {li[1] for li, _, _ in route}
    expect = {}
    for a, tos in u.road.network.graph.items():
        for b, lanes in tos.items():
            for k, lane in enumerate(lanes):
                if (a, b) in {li[:2] for li, _, _ in route} or a in nodes or b == route[0][0][0]:
                    continue
                near = rline.intersection(line(lane).buffer(3.0, quad_segs=64))
                if not near.is_empty:
                    pts = shapely.get_coordinates(near)
                    expect[(a, b, k)] = float(min(rline.project(shapely.Point(p)) for p in pts))
    got = {c.lane_index: c for c in route_conflicts(u.road.network, route, 3.0)}
    assert set(got) == set(expect)
    assert ("ir2", "il0", 0) in got  # the oncoming straight crosses the left turn
    assert ("ir0", "il2", 0) not in got and ("il0", "o0", 0) not in got  # a sibling; the parallel opposite lane
    for li, c in got.items():
        assert c.route_in == pytest.approx(expect[li], abs=1.0)  # the 1 m sampling
    # inside the junction, the lane the ego came from is behind it, not a conflict; the crossing lanes still are
    inside = {c.lane_index for c in route_conflicts(u.road.network, route_lanes(u, ego, ("ir0", "il1", 0), 150.0),
                                                    3.0)}
    assert ("o0", "ir0", 0) not in inside and ("ir2", "il0", 0) in inside


# ---------------------------------------------------------------------------------- control arm


def _actions(env, planner, seed, steps):
    obs, _ = env.reset(seed=seed)
    if hasattr(planner, "reset"):
        planner.reset()
    out = []
    for _ in range(steps):
        a = int(planner(obs))
        out.append(a)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            break
    return out


def _identical(scenario, seeds, steps):
    env = envs.make(scenario, {"perception": "calibrated"})
    idm = make_planner("idm-mobil", env)
    # the env's constant map, and a hand-built all-visible map that does not say it is constant
    wch_env = make_worst_case_planner(envs.make(scenario, {"perception": "calibrated",
                                                            "road_visibility_constant": True}))
    wch_hand = make_worst_case_planner(env)
    wch_hand.road_visibility = lambda u: full_map(u)
    for seed in seeds:
        ref = _actions(env, idm, seed, steps)
        assert _actions(wch_env.env, wch_env, seed, steps) == ref
        assert _actions(env, wch_hand, seed, steps) == ref


def test_all_visible_is_idm_mobil_fast():
    _identical("simvis/intersection-fast-v0", [0], 8)
    _identical("simvis/cutout-v0", [0], 8)


@pytest.mark.slow
def test_all_visible_is_idm_mobil():
    for scenario in ("simvis/intersection-fast-v0", "simvis/cutout-v0"):
        _identical(scenario, [1, 2, 3], 1000)


# ---------------------------------------------------------------------------- hand-built scenes


def _drive_junction(make, open_at: float, steps: int = 40):
    """The ego alone at the junction. The other arms' approaches are hidden in their last 60 m while the ego's
    front is more than ``open_at`` m before the first conflict zone; then the map shows everything. Returns the
    ego front's route arcs, the first zone's start, whether it arrived."""
    env, u = _junction()
    planner = make(env)
    ego = u.vehicle
    route = route_lanes(u, ego, ego.lane_index, 150.0)
    first = min(c.route_in for c in route_conflicts(u.road.network, route, 3.0))

    def front(e):
        for li, lane, off in route:
            if tuple(e.lane_index) == li:
                return off + float(lane.local_coordinates(e.position)[0]) + 0.5 * e.LENGTH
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


def test_never_enters_where_sight_never_opens():
    fronts, first, arrived, planner = _drive_junction(make_worst_case_planner, open_at=-np.inf)
    assert not arrived and np.all(fronts < first)  # never into the first conflict zone
    ego = planner.env.unwrapped.vehicle
    assert ego.speed < 0.1 and first - fronts[-1] < 8.0  # it came up to where it can still stop, and waits there
    # the scene matters: IDM + MOBIL (nothing listed, nothing to yield to) drives straight in
    fronts, first, arrived, _ = _drive_junction(lambda env: make_planner("idm-mobil", env), open_at=-np.inf)
    assert arrived and np.any(fronts > first)


def test_goes_where_sight_opens():
    # 1 Hz: from standstill the first step up (4.5 m/s) needs 5.8 m + 1 m margin to stop, so it waits 6.8 m out;
    # sight opening at 8 m is within its reach, and it must go
    fronts, first, arrived, planner = _drive_junction(make_worst_case_planner, open_at=8.0)
    assert arrived
    assert planner.rule_counts["conflict"] > 0  # it did slow for the hidden approaches first
