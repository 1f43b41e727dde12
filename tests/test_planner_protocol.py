"""One planner protocol (agents.Planner): the rule planners, PPOPolicy and a user's class satisfy it."""

from __future__ import annotations

import glob

import gymnasium as gym
import pytest

import agents
import envs  # noqa: F401
from agents import Planner, make_planner, register_planner
from agents.rule_based import LAZY_PLANNERS, PLANNERS, IDMMobilPlanner


class KeepLane:
    """A user's planner: IDLE always."""

    def __init__(self, env, action: str = "IDLE") -> None:
        self.index = env.unwrapped.action_type.actions_indexes[action]
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def __call__(self, obs) -> int:
        return self.index


class NoReset:
    def __call__(self, obs) -> int:
        return 1


def test_every_registered_planner_and_a_user_class_are_planners():
    env = gym.make("simvis/intersection-v0")
    obs, _ = env.reset(seed=0)
    for name in sorted(set(PLANNERS) | set(LAZY_PLANNERS)):
        planner = make_planner(name, env)
        assert isinstance(planner, Planner), name
        planner.reset()
        assert planner(obs) in env.unwrapped.action_type.actions_indexes.values(), name
    register_planner("test-keep-lane", KeepLane, overwrite=True)
    try:
        mine = make_planner("test-keep-lane", env, action="SLOWER")
        assert isinstance(mine, Planner) and mine(obs) == env.unwrapped.action_type.actions_indexes["SLOWER"]
    finally:
        PLANNERS.pop("test-keep-lane")
    assert not isinstance(NoReset(), Planner)  # the protocol has teeth
    assert agents.Planner is Planner


def test_ppo_policy_is_a_planner():
    runs = sorted(glob.glob("results/ppo/cutout/*-s0/model.zip"))
    if not runs:
        pytest.skip("no committed PPO run")
    from agents.ppo import PPOPolicy

    assert isinstance(PPOPolicy(runs[0].rsplit("/", 1)[0]), Planner)


def test_idm_mobil_is_composed_of_its_concepts():
    from agents.idm import IDMLongitudinal
    from agents.lane_drop import LaneDropRule
    from agents.mobil import MobilLaneChoice

    assert issubclass(IDMMobilPlanner, (LaneDropRule)) and issubclass(IDMMobilPlanner, MobilLaneChoice)
    assert IDMMobilPlanner.__mro__[1:4] == (LaneDropRule, MobilLaneChoice, IDMLongitudinal)
    # the longitudinal base alone knows no lane drop; the rule planner reads it from the map
    env = gym.make("simvis/occluded-merge-v0")
    env.reset(seed=0)
    u = env.unwrapped
    assert not IDMLongitudinal.lane_drop(u, ("b", "c", 2)) and IDMMobilPlanner.lane_drop(u, ("b", "c", 2))


def test_the_visibility_parameters_keep_their_old_name():
    env = gym.make("simvis/intersection-v0")
    for name in ("visibility-rule", "idm-creep"):
        planner = make_planner(name, env)
        assert planner.v is planner.vis_params  # the old single-letter name still reads
