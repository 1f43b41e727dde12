"""Deadlocks of the rule planners (agents/rule_based.py rules 6-7): the merge ego that stopped at the end of the
acceleration lane for ever, the junction ego that waited at standstill with a clear conflict zone.

Seeded cases use the study's env config (``agents.study.grid.Arm.env_config``) on training seeds where the planner
deadlocked before the fix (IDM+MOBIL, oracle perception, 60 s horizon).
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import envs
from agents import metrics
from agents.observation import Perceived
from agents.rollout import record_episode
from agents.rule_based import IDMParams, make_planner
from agents.study.grid import SCENARIO_CONFIG, Arm


def _study_env(scenario: str, duration: float = 60.0):
    """The scenario with the study's config (:data:`SCENARIO_CONFIG`'s entry: the horizon) at ``duration`` seconds."""
    extra = {**SCENARIO_CONFIG.get(scenario, {}), "duration": duration}
    cfg = Arm(scenario, "idm-mobil", "off", "oracle", env_extra=json.dumps(extra)).env_config()
    return envs.make(scenario, cfg)


def _nobody() -> Perceived:
    z = np.zeros(0)
    return Perceived(np.zeros((0, 2)), np.zeros((0, 2)), z, z, z, z, False)


def test_lane_drop_is_read_from_the_map():
    env = _study_env("simvis/occluded-merge-v0")
    env.reset(seed=2_000_000)
    pl = make_planner("idm-mobil", env)
    u = env.unwrapped
    assert pl.lane_drop(u, ("b", "c", 2))  # the acceleration lane: road c -> d has 2 lanes
    assert not pl.lane_drop(u, ("b", "c", 1)) and not pl.lane_drop(u, ("m", "b", 0))
    assert not pl.lane_drop(u, ("c", "d", 1))  # the road ends: no lane drop
    env.close()
    cut = gym.make("simvis/cutout-v0")
    cut.reset(seed=0)
    assert not any(pl.lane_drop(cut.unwrapped, li) for li in cut.unwrapped.road.network.lanes_dict())
    cut.close()


def test_lane_end_obstacle_is_the_lane_end_not_a_leader():
    """Hand-built: the lane-end obstacle and a stopped car 20 m before it on the acceleration lane. The obstacle is
    the lane's end (no conflict, no leader); the stopped car stays an IDM leader."""
    env = _study_env("simvis/occluded-merge-v0")
    obs, _ = env.reset(seed=2_000_000)
    pl = make_planner("idm-mobil", env)
    u = env.unwrapped
    ego = u.vehicle
    ego.lane_index = ego.target_lane_index = ("m", "b", 0)  # on the ramp's last stretch, before the acceleration lane
    ego.position = u.road.network.get_lane(ego.lane_index).position(5.0, 0.0)
    end = np.asarray(u.road.objects[0].position, float)
    per = Perceived(np.array([end, end - [20.0, 0.0]]), np.zeros((2, 2)), np.zeros(2), np.array([2.0, 5.0]),
                    np.array([2.0, 2.0]), np.ones(2), False)
    assert pl._lane_end_mask(u, ego, per).tolist() == [True, False]
    lead, gap, _, _ = pl._neighbours(u, ego, per, ("b", "c", 2))
    assert lead == 1
    assert pl.lane_end_cap(u, ego, per) == np.inf  # not on the dropping lane yet
    env.close()


@pytest.mark.parametrize("seed", [2_000_005, 2_000_008])
def test_merge_ego_arrives_where_it_deadlocked(seed):
    """Before rule 7 the ego braked for the lane-end obstacle from the ramp on and stood at the end for 60 s."""
    env = _study_env("simvis/occluded-merge-v0")
    log = record_episode(env, make_planner("idm-mobil", env), seed=seed)
    env.close()
    assert metrics.outcome(log) == "arrival"


def test_start_up_from_standstill_on_a_clear_road():
    """Rule 6: stopped at the junction, nothing listed, IDM asks to go: FASTER (at 5 Hz ``v + a dt`` never rounds
    to the first non-zero target speed, so the ego used to wait for ever)."""
    env = _study_env("simvis/left-turn-v0")
    env.reset(seed=2_000_000)
    u = env.unwrapped
    ego = u.vehicle
    ego.speed = 0.0
    ego.speed_index = 0
    ego.target_speed = 0.0
    pl = make_planner("idm-mobil", env)
    actions = u.action_type.actions_indexes
    assert pl.decide(u, ego, _nobody()) == actions["FASTER"]
    # Far below the standstill threshold only: a slow-moving ego keeps the ordinary speed choice.
    slow = make_planner("idm-mobil", env, params=IDMParams(standstill_speed=0.0))  # v < 0 never: rule 6 off
    assert slow.decide(u, ego, _nobody()) != actions["FASTER"]
    env.close()


@pytest.mark.parametrize("seed", [2_000_000])
def test_left_turn_ego_does_not_stand_for_ever(seed):
    """Seed 2000000: before rule 6 the ego stood at the stop line for the whole 60 s after the stream had gone."""
    env = _study_env("simvis/left-turn-v0")
    log = record_episode(env, make_planner("idm-mobil", env), seed=seed)
    env.close()
    assert metrics.outcome(log) == "arrival"


def test_driving_lane_is_the_route_lane_inside_the_junction():
    """The closest lane inside the box may be the straight one; the planner follows its target (route) lane."""

    class Ego:
        lane_index = ("ir0", "il2", 0)
        target_lane_index = ("ir0", "il1", 0)

    from agents.rule_based import IDMMobilPlanner

    assert IDMMobilPlanner.driving_lane(Ego()) == ("ir0", "il1", 0)
    Ego.target_lane_index = ("ir0", "il2", 1)  # a lane change on the same road: still the lane it is on
    assert IDMMobilPlanner.driving_lane(Ego()) == ("ir0", "il2", 0)


@pytest.mark.parametrize("study", [True, False])
def test_occluded_merge_observation_keeps_the_two_main_lanes_apart(study):
    """highway-env sets the y range of the observation once, from the ego's first lane: on the one-lane ramp that
    is +-4 m, so both main lanes (4-14.5 m away) were clipped onto one line and lane 0's cars were taken for lane
    1's: the ego saw half the gaps there are. The env's own default gives the range (``gym.make`` without the
    study's config too); decoded = true positions."""
    from agents.observation import decode, kinematics_settings

    env = (_study_env("simvis/occluded-merge-v0") if study
           else gym.make("simvis/occluded-merge-v0", config={"perception": "oracle"}))
    obs, _ = env.reset(seed=2_000_000)
    u = env.unwrapped
    for _ in range(30):
        obs, *_ = env.step(u.action_type.actions_indexes["IDLE"])
    per = decode(obs, kinematics_settings(u), u.vehicle.position, u.vehicle.velocity)
    true = [o.position for o in list(u.road.vehicles) + list(u.road.objects) if o is not u.vehicle]
    assert len(per) > 2
    for xy in per.xy:
        assert min(np.hypot(*(t - xy)) for t in true) < 0.1
    env.close()


@pytest.mark.parametrize("seed", [2_000_000, 2_000_020])
def test_occluded_merge_ego_speeds_into_a_gap_instead_of_stopping(seed):
    """Before rule 7's gap choice the ego let every faster main-road car pass from 15 m/s, stopped at the lane's end
    and found no gap from standstill for 60 s on these training seeds (with the study's observation range too)."""
    env = _study_env("simvis/occluded-merge-v0")
    log = record_episode(env, make_planner("idm-mobil", env), seed=seed)
    env.close()
    assert metrics.outcome(log) == "arrival"


def test_gap_ahead_reachable_when_the_follower_is_far_enough():
    """Rule 7's gap choice on its own: from 15 m/s a 30 m/s follower 150 m back can be outrun on a free road with
    300 m of lane left, one 20 m back cannot, and nothing is reachable without room before the lane's end."""
    pl = make_planner("idm-mobil", None)
    per = _nobody()
    assert pl._gap_ahead_reachable(per, 15.0, 30.0, None, np.inf, 30.0, 150.0, 300.0)
    assert not pl._gap_ahead_reachable(per, 15.0, 30.0, None, np.inf, 30.0, 20.0, 300.0)
    assert not pl._gap_ahead_reachable(per, 15.0, 30.0, None, np.inf, 30.0, 150.0, 20.0)
