"""The study's control envs show the rule planners the vehicles behind the ego (MOBIL's follower check).

highway-env's Kinematics observation defaults to ``see_behind=False``: the planner is never shown a follower, and
MOBIL changes lanes in front of cars it cannot know about. ``agents.study.grid.SCENARIO_CONFIG`` switches it on
for ``simvis/highway-fast-v0`` and ``simvis/merge-v0`` (the scenarios do so in their own default config).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401
from agents.observation import decode, kinematics_settings
from agents.study.grid import Arm


@pytest.mark.parametrize("scenario", ["simvis/highway-fast-v0", "simvis/merge-v0"])
def test_controls_see_behind_and_keep_the_rest_of_the_observation(scenario):
    default = gym.make(scenario)
    env = gym.make(scenario, config=Arm(scenario, "idm-mobil", "off", "oracle").env_config())
    default.reset(seed=2_000_000)
    obs, _ = env.reset(seed=2_000_000)
    ot, ot0 = env.unwrapped.observation_type, default.unwrapped.observation_type
    assert ot.see_behind and not ot0.see_behind
    # configure() replaces the whole "observation" dict: everything but see_behind must be the env's default
    assert ot.features == ot0.features and ot.vehicles_count == ot0.vehicles_count
    assert ot.normalize == ot0.normalize and ot.absolute == ot0.absolute
    assert type(ot) is type(ot0)
    ego = env.unwrapped.vehicle
    per = decode(obs, kinematics_settings(env), ego.position, ego.velocity)
    d = np.array([np.cos(ego.heading), np.sin(ego.heading)])
    behind = (per.xy - ego.position) @ d < 0
    truly_behind = [v for v in env.unwrapped.road.vehicles if v is not ego
                    and (v.position - ego.position) @ d < 0 and np.linalg.norm(v.position - ego.position) < 50]
    if truly_behind:
        assert behind.any(), "a vehicle within 50 m behind the ego must be listed"
    env.close()
    default.close()


@pytest.mark.parametrize("scenario", ["simvis/cutout-v0", "simvis/occluded-merge-v0", "simvis/left-turn-v0",
                                      "simvis/intersection-v0"])
def test_study_scenarios_keep_their_observation(scenario):
    """The study config of the scenarios leaves their observation alone (they set see_behind and, the occluded
    merge, the y range themselves)."""
    default = gym.make(scenario).unwrapped.config["observation"]
    cfg = Arm(scenario, "idm-mobil", "off", "oracle").env_config()
    assert dict(cfg.get("observation", default)) == default
