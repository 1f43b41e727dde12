"""``clear_crashed_after``: other vehicles that crashed without the ego are removed after a delay (issue 12: at the
junction NPC wrecks blocked the IDM+MOBIL ego until the horizon); the ego's own collision is untouched."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from scenes import ego_alone, put_vehicle

import envs  # noqa: F401  (registers the ids)
from agents.rule_based import IDMMobilPlanner
from envs.config import simvis_defaults
from envs.vehicles import LengthAwareIDMVehicle, simvis_id

IX = "simvis/intersection-v0"


def junction_with_wreck(clear):
    """The intersection with no traffic but two NPC cars crashed into each other 30-36 m ahead of the ego, on its
    lane (the blocked approach of the issue), and the IDM+MOBIL planner."""
    env = envs.make(IX, {"perception": "oracle", "spawn_probability": 0.0, "duration": 30,
                         "clear_crashed_after": clear, "destination": "o2"})
    u, lane, s_ego = ego_alone(env, seed=3)
    wreck = [put_vehicle(u, lane, s_ego + ds, (4.5, 1.9, 1.5), "car", vehicle_class=LengthAwareIDMVehicle)
             for ds in (30.0, 36.0)]
    for v in wreck:
        v.plan_route_to("o2")
        v.crashed = True  # as highway-env leaves both vehicles of a crash: crashed, braking to a stop for good
    u.simvis_refresh()
    return env, u, wreck


def drive(env, n: int):
    planner = IDMMobilPlanner(env)
    obs = env.unwrapped.observation_type.observe()
    for _ in range(n):
        obs, _, terminated, truncated, info = env.step(planner(obs))
        if terminated or truncated:
            return terminated, info
    return False, None


def test_default_is_on_at_the_junction_only():
    assert simvis_defaults("intersection")["clear_crashed_after"] == 5.0
    assert simvis_defaults("highway")["clear_crashed_after"] is None
    assert simvis_defaults("merge")["clear_crashed_after"] is None
    assert gym.make(IX).unwrapped.config["clear_crashed_after"] == 5.0
    assert gym.make("simvis/cutout-v0").unwrapped.config["clear_crashed_after"] is None


@pytest.mark.parametrize("bad", [-1.0, float("nan"), "5", True])
def test_bad_delay_is_refused_naming_the_key(bad):
    with pytest.raises(ValueError, match="clear_crashed_after"):
        gym.make(IX, config={"clear_crashed_after": bad})


def test_wreck_is_cleared_after_the_delay_and_the_ego_gets_through():
    env, u, wreck = junction_with_wreck(3.0)
    ids = [simvis_id(v) for v in wreck]
    for k in range(1, 5):  # 1 Hz policy: first seen crashed at t = 1 s, removed at the first step >= 3 s later
        env.step(u.action_type.actions_indexes["SLOWER"])
        present = [simvis_id(v) for v in u.road.vehicles]
        assert not u.vehicle.crashed
        assert all(i in present for i in ids) == (k < 4), (k, present)
    assert simvis_id(u.vehicle) == 0
    terminated, info = drive(env, 26)
    assert terminated and not u.vehicle.crashed and u.has_arrived(u.vehicle)


def test_without_clearing_the_wreck_blocks_the_ego_for_good():
    env, u, wreck = junction_with_wreck(None)
    terminated, _ = drive(env, 40)
    assert not terminated and all(v in u.road.vehicles for v in wreck)
    assert not u.has_arrived(u.vehicle)


def test_nothing_is_removed_once_the_ego_has_crashed():
    env, u, wreck = junction_with_wreck(0.0)
    u.vehicle.crashed = True  # e.g. it hit the wreck: its partner must stay for the collision's attribution
    env.step(u.action_type.actions_indexes["IDLE"])
    assert all(v in u.road.vehicles for v in wreck)


def test_clearing_reproduces_with_the_seed():
    """Default junction traffic (NPC crashes among them) with clearing on: the same seed, the same episode."""
    def run():
        env = gym.make(IX, config={"perception": "oracle", "clear_crashed_after": 0.0})
        env.reset(seed=2_000_000)
        u = env.unwrapped
        out = []
        for _ in range(12):
            env.step(u.action_type.actions_indexes["SLOWER"])
            out.append(sorted((simvis_id(v), *np.round(v.position, 6)) for v in u.road.vehicles))
        return out

    assert run() == run()
