"""Rule 2's perceived leaders (agents/phantom.py): a hidden road user cannot overtake a perceived one ahead of it on
its single-lane path to the conflict zone. Hand-worked arrival times, the kinematics against a step-by-step
simulation, and a junction scene where a stopped queue bounds the hidden approach behind it."""

from __future__ import annotations

import numpy as np
import pytest
from scenes import put_vehicle
from test_phantom import STRICT, _junction, full_map

from agents.observation import Perceived
from agents.phantom import make_worst_case_planner, reach_time, route_conflicts, route_lanes

NORTH = ("o2", "ir2", 0)  # the oncoming approach (100 m), into the junction at its end
STRAIGHT = ("ir2", "il0", 0)  # the oncoming straight: it crosses the ego's left turn


def _simulate_reach(distance, v, accel, v_max, h=1e-4):
    x, t = 0.0, 0.0
    while x < distance:
        w = min(v + accel * h, max(v_max, v))
        x, v, t = x + 0.5 * (v + w) * h, w, t + h
    return t


@pytest.mark.parametrize("distance, v", [(3.0, 0.0), (40.0, 0.0), (20.0, 4.0), (15.0, 12.0)])
def test_reach_time_matches_simulation(distance, v):
    assert reach_time(distance, v, 6.0, 10.0) == pytest.approx(_simulate_reach(distance, v, 6.0, 10.0), abs=1e-3)


def _perceived(u, lane_index, centres, length=5.0, speed=0.0, reverse=False):
    lane = u.road.network.get_lane(lane_index)
    xy = np.array([lane.position(s, 0.0) for s in centres], float)
    heading = np.array([lane.heading_at(s) + (np.pi if reverse else 0.0) for s in centres], float)
    n = len(centres)
    vxy = speed * np.stack([np.cos(heading), np.sin(heading)], 1)
    return Perceived(xy, vxy, heading, np.full(n, length), np.full(n, 2.0), np.ones(n), False)


def _straight_conflict(u):
    ego = u.vehicle
    route = route_lanes(u, ego, ego.lane_index, 150.0)
    return next(c for c in route_conflicts(u.road.network, route, 2.0, (ego.LENGTH, ego.WIDTH))
                if c.lane_index == STRAIGHT)


def test_a_stopped_leader_delays_the_phantom_behind_it():
    """The north approach hidden below s = 70 (last hidden probe at 69: the phantom's front at 71, 29 m + lane_in
    from the zone); a perceived stopped car (5 m) centred at s = 80, its rear 22.5 m before the approach's end.
    The strict phantom (12 m/s) alone arrives after (29 + lane_in) / 12 s. Behind the car it arrives no sooner
    than the car's rear can reach the approach's end (where the car may turn off its path: 22.5 m from rest at
    6 m/s^2 up to 10 m/s, 1 2/3 s for the first 8 1/3 m, then 14 1/6 m at 10 m/s), plus lane_in at 12 m/s."""
    env, u = _junction()
    c = _straight_conflict(u)
    p = STRICT(env)
    p.map = full_map(u, lambda li, lane, s: (li == NORTH) & (s < 70.0))
    alone = (29.0 + c.lane_in) / 12.0
    assert p.phantom_arrival(u, c) == pytest.approx(alone)  # no perceived road users: as before
    p.perceived = _perceived(u, NORTH, [80.0])
    behind = 5.0 / 3.0 + (22.5 - 25.0 / 3.0) / 10.0 + c.lane_in / 12.0
    assert p.phantom_arrival(u, c) == pytest.approx(behind)
    assert behind > alone + 0.5
    # a leader that drives: from 8 m/s it reaches 10 m/s after 1/3 s and 3 m, sooner than from rest
    p.perceived = _perceived(u, NORTH, [80.0], speed=8.0)
    moving = 1.0 / 3.0 + (22.5 - (8.0 / 3.0 + 1.0 / 3.0)) / 10.0 + c.lane_in / 12.0
    assert p.phantom_arrival(u, c) == pytest.approx(max(moving, alone))
    # switched off: as before
    off = make_worst_case_planner(env, phantom_speed_margin=2.0, phantom_decel=0.0, leader_accel=None)
    off.map, off.perceived = p.map, _perceived(u, NORTH, [80.0])
    assert off.phantom_arrival(u, c) == pytest.approx(alone)


def test_only_a_road_user_ahead_on_the_path_bounds_the_phantom():
    """A perceived car behind the hidden stretch (upstream of it), one driving the other way, one on a lane of
    another approach: none of them is ahead of the phantom on its path, the arrival is the phantom's own."""
    env, u = _junction()
    c = _straight_conflict(u)
    p = STRICT(env)
    p.map = full_map(u, lambda li, lane, s: (li == NORTH) & (s > 60.0) & (s < 70.0))
    alone = (29.0 + c.lane_in) / 12.0
    for per in (_perceived(u, NORTH, [40.0]), _perceived(u, NORTH, [80.0], reverse=True),
                _perceived(u, ("o1", "ir1", 0), [80.0])):
        p.perceived = per
        assert p.phantom_arrival(u, c) == pytest.approx(alone)
    # a leader on the conflict lane itself, before the zone: it may not turn off before it
    p.perceived = _perceived(u, STRAIGHT, [1.0])
    rear = c.lane_in - 1.0 + 2.5
    assert p.phantom_arrival(u, c) == pytest.approx(max(alone, reach_time(rear, 0.0, 6.0, 10.0)))


def _drive_behind_queue(make, steps=20):
    """The ego alone at the junction, turning left; five stopped cars (5 m, 2 m apart, real road users that never
    move) queue at the end of the north approach, centres at s = 95 ... 67, the last one's rear at 64.5 m; the
    approach is hidden behind them (s < 63), everything else is visible, and stays so: sight never opens. The
    strict phantom behind the queue is 45 m + lane_in from the oncoming straight's zone: alone it arrives after
    ~4.4 s, too soon for the ego to clear from standstill; behind the queue's last car, not before ~5.7 s."""
    env, u = _junction()
    lane = u.road.network.get_lane(NORTH)
    for s in (95.0, 88.0, 81.0, 74.0, 67.0):
        put_vehicle(u, lane, s, (5.0, 2.0, 1.5), "car").route = [NORTH]  # a route: the junction keeps it
    u.simvis_refresh()
    planner = make(env)
    planner.road_visibility = lambda u: full_map(u, lambda li, ln, s: (li == NORTH) & (s < 63.0))
    obs = u.observation_type.observe()
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(int(planner(obs)))
        if term or trunc:
            return bool(u.ego_arrived()) and not u.vehicle.crashed, bool(u.vehicle.crashed), planner
    return False, bool(u.vehicle.crashed), planner


def test_goes_behind_a_stopped_queue():
    arrived, crashed, planner = _drive_behind_queue(STRICT)
    assert arrived and not crashed  # it clears the zone before the phantom behind the queue could reach it


def test_waits_behind_a_stopped_queue_without_the_rule():
    off = lambda env: make_worst_case_planner(env, phantom_speed_margin=2.0, phantom_decel=0.0,  # noqa: E731
                                              leader_accel=None)
    arrived, crashed, planner = _drive_behind_queue(off, steps=15)  # 1 Hz: 15 s, it came up and waits
    assert not arrived and not crashed
    assert planner.rule_counts["conflict"] > 0  # the phantom behind the queue held it
    assert planner.env.unwrapped.vehicle.speed < 0.1  # waiting before the zone
