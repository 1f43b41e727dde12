"""Tests of the occlusion scenarios (envs/scenarios): seeded determinism, hidden-then-revealed hazards (true
visibility from info), gymnasium's env checker, config validation, and the bench's hidden-hazard measurement."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from highway_env.vehicle.behavior import IDMVehicle

import envs  # noqa: F401  (registers the ids)
from envs.scenarios import SCENARIO_IDS

IF = "simvis/intersection-fast-v0"


def rollout(env, seed: int, actions, n_steps: int):
    """Reset with ``seed`` and step ``n_steps`` (or to the end); returns (infos, ego positions, observations)."""
    obs, info = env.reset(seed=seed)
    infos, pos, obss = [info], [np.array(env.unwrapped.vehicle.position)], [obs]
    for k in range(n_steps):
        obs, _, terminated, truncated, info = env.step(actions(k))
        infos.append(info)
        pos.append(np.array(env.unwrapped.vehicle.position))
        obss.append(obs)
        if terminated or truncated:
            break
    return infos, np.array(pos), np.array(obss)


# ----------------------------------------------------------------------------------------------- registration
def test_every_scenario_id_is_registered():
    for env_id in SCENARIO_IDS:
        assert env_id in gym.registry and env_id in envs.ENV_IDS


# ----------------------------------------------------------------------------------------------- intersection-fast
def test_intersection_fast_runs_at_5_hz_with_buildings():
    env = gym.make(IF)
    u = env.unwrapped
    assert u.config["simulation_frequency"] == 5 and u.config["policy_frequency"] == 1
    env.reset(seed=3)
    assert len(u.static_occluders) == 4  # corner buildings, as simvis/intersection-v0
    others = [v for v in u.road.vehicles if v is not u.vehicle]
    assert others and not any(v.check_collisions for v in others)
    assert u.vehicle.check_collisions


def test_intersection_fast_keeps_idm_class_attributes():
    before = {k: getattr(IDMVehicle, k) for k in ("DISTANCE_WANTED", "COMFORT_ACC_MAX", "COMFORT_ACC_MIN")}
    env = gym.make(IF)
    env.reset(seed=0)
    env.step(1)
    after = {k: getattr(IDMVehicle, k) for k in before}
    assert after == before


def test_intersection_fast_deterministic():
    env = gym.make(IF)
    a = rollout(env, 11, lambda k: 2, 6)
    b = rollout(env, 11, lambda k: 2, 6)
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(a[2], b[2])


# ----------------------------------------------------------------------------------------------- env checker
@pytest.mark.parametrize("perception", ["oracle", "occluded"])
@pytest.mark.parametrize("env_id", sorted(SCENARIO_IDS))
def test_gymnasium_checker(env_id, perception):
    env = gym.make(env_id, config={"perception": perception})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # unbounded Box spaces (highway-env's own)
        gym_check_env(env.unwrapped, skip_render_check=True)
    env.close()
