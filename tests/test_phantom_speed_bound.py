"""The phantom's speed bound is a scenario fact (``env.unwrapped.road_user_speed_bound()``): what the occluded merge
spawns, checked against highway-env's own traffic; the speed limit where the env knows no bound."""

from __future__ import annotations

import pytest

import envs
from agents.phantom import make_worst_case_planner
from envs.scenarios.merge import SPEED_JITTER

MERGE = "simvis/occluded-merge-v0"


def test_merge_bound_is_the_top_of_its_speed_range():
    env = envs.make(MERGE)
    env.reset(seed=0)
    assert env.unwrapped.road_user_speed_bound() == pytest.approx(32.0 + SPEED_JITTER)
    env = envs.make(MERGE, {"main_speed": [20.0, 24.0]})
    env.reset(seed=0)
    assert env.unwrapped.road_user_speed_bound() == pytest.approx(24.0 + SPEED_JITTER)


def test_merge_traffic_never_drives_faster_than_the_bound():
    """highway-env's IDM vehicles, driven for 6 s on 3 seeds with the fastest lane speeds the config allows: none
    is faster than the bound, and the bound is tight (a vehicle comes within the jitter of it)."""
    env = envs.make(MERGE, {"main_speed": [32.0, 32.0]})
    top = 0.0
    for seed in range(3):
        env.reset(seed=seed)
        u = env.unwrapped
        bound = u.road_user_speed_bound()
        for _ in range(30):
            env.step(1)  # IDLE
            top = max(top, max(v.speed for v in u.road.vehicles if v is not u.vehicle))
        assert top <= bound + 1e-9
    assert top > bound - 2.0 * SPEED_JITTER * 0.25  # a draw in the top quarter of the jitter on 3 x ~40 vehicles


def test_phantom_speed_uses_the_bound_below_the_limit():
    env = envs.make(MERGE)
    env.reset(seed=0)
    u = env.unwrapped
    p = make_worst_case_planner(env, phantom_speed_margin=-2.0)
    main, ramp = u.road.network.get_lane(("b", "c", 1)), u.road.network.get_lane(("j", "k", 0))
    assert main.speed_limit == 40.0 and ramp.speed_limit == 30.0
    assert p.phantom_speed(main) == pytest.approx(33.0 - 2.0)  # the bound, not the 40 m/s limit
    assert p.phantom_speed(ramp) == pytest.approx(30.0 - 2.0)  # the limit where it is lower
    # no bound (the junction): the lane's limit, as before
    j = envs.make("simvis/intersection-v0")
    j.reset(seed=0)
    assert j.unwrapped.road_user_speed_bound() is None
    lane = j.unwrapped.road.network.get_lane(("o1", "ir1", 0))
    assert make_worst_case_planner(j).phantom_speed(lane) == pytest.approx(lane.speed_limit - 2.0)
