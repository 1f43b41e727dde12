"""What an episode means is the env's: outcome and arrival in info, scenario facts, time limits (envs.episode)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs
from agents.arm_env import env_config, has_junction
from agents.study.grid import has_goal
from envs.episode import DurationCheck, episode_steps

IDLE = 1


def test_every_id_registers_the_time_limit_of_its_default_duration():
    for env_id in envs.ENV_IDS:
        spec = gym.spec(env_id)
        cfg = envs.episode.env_class(env_id).default_config()
        assert spec.max_episode_steps == episode_steps(cfg["duration"], cfg["policy_frequency"]), env_id
        assert any(w.entry_point == "envs.episode:DurationCheck" for w in spec.additional_wrappers)


def test_episode_steps_follow_highway_envs_float_clock():
    """The step at which ``time >= duration`` first holds, time summed as highway-env sums it (brute force)."""
    for duration, freq in [(14, 5), (20, 5), (30, 5), (15, 5), (40, 1), (13, 1), (1.0, 3), (7.3, 15)]:
        t, steps = 0.0, 0
        while True:
            t += 1 / freq
            steps += 1
            if t >= duration:
                break
        assert episode_steps(duration, freq) == steps


def test_cutout_ends_with_a_timeout_at_its_registered_step():
    """Without the jam the lead never cuts out and IDLE is safe: the env and its TimeLimit stop at step 71
    (14 s at 5 Hz in highway-env's float clock), and only the last info says "timeout"."""
    env = gym.make("simvis/cutout-v0", config={"hazard_probability": 0.0})
    _, info = env.reset(seed=0)
    assert info["outcome"] is None and info["arrived"] is False
    outcomes = []
    for _ in range(71):
        _, _, terminated, truncated, info = env.step(IDLE)
        outcomes.append(info["outcome"])
        if terminated or truncated:
            break
    assert len(outcomes) == 71 and truncated and not terminated
    assert outcomes[-1] == "timeout" and set(outcomes[:-1]) == {None}
    assert env.unwrapped._is_truncated()  # the env's own reading, not just the wrapper's


def test_merge_ends_its_episodes_and_arrives_past_the_ramp():
    env = envs.make("simvis/merge-v0", {"duration": 3})
    assert env.spec.max_episode_steps == 3
    env.reset(seed=0)
    for k in range(3):
        _, _, terminated, truncated, info = env.step(IDLE)
        assert (truncated and info["outcome"] == "timeout") == (k == 2) or info["outcome"] == "crash"
    env.reset(seed=0)
    u = env.unwrapped
    u.road.vehicles[:] = [u.vehicle]  # alone on the road
    u.vehicle.position = np.array([371.0, 4.0])  # past x = 370: highway-env's merge ends here
    _, _, terminated, truncated, info = env.step(IDLE)
    assert terminated and info["arrived"] and info["outcome"] == "arrival"
    assert gym.spec("simvis/merge-v0").max_episode_steps == 60  # highway-env's merge never truncated


def test_longer_duration_is_refused_under_the_registered_limit_and_kept_under_envs_make():
    env = gym.make("simvis/intersection-v0", config={"duration": 40})
    with pytest.raises(ValueError, match=r"duration 40 s is 40 policy steps, but the registered TimeLimit cuts at 13"):
        env.reset(seed=0)
    assert envs.make("simvis/intersection-v0", {"duration": 40}).spec.max_episode_steps == 40
    short = gym.make("simvis/intersection-v0", config={"duration": 40}, max_episode_steps=5)
    short.reset(seed=0)  # a limit the caller chose is kept
    # a longer duration through reset(options) is refused as well
    env = gym.make("simvis/intersection-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="registered TimeLimit"):
        env.reset(seed=0, options={"config": {"duration": 20}})
    assert isinstance(env, DurationCheck)


def test_scenario_facts_not_names():
    """A look-alike id with "merge" and "intersection" in its name but the highway's class has no goal and no
    junction: agents read the facts (the study's ``has_goal``, the arm config's ``has_junction``), not the name."""
    look_alike = "simvis-test/merge-intersection-lookalike-v0"
    if look_alike not in gym.registry:
        gym.register(look_alike, entry_point="envs.core:SimvisHighwayEnvFast")
    assert not has_goal(look_alike) and not has_junction(look_alike)
    assert env_config(look_alike, "on", "oracle")["action"]["target_speeds"] == list(envs.HIGHWAY_TARGET_SPEEDS)
    expected = {
        "simvis/highway-v0": (False, False), "simvis/highway-fast-v0": (False, False), "simvis/merge-v0": (True, False),
        "simvis/intersection-v0": (True, True), "simvis/intersection-fast-v0": (True, True),
        "simvis/cutout-v0": (False, False), "simvis/occluded-merge-v0": (True, False),
        "simvis/left-turn-v0": (True, True),
    }
    for env_id, (goal, junction) in expected.items():
        facts = envs.scenario_facts(env_id)
        assert (facts.has_goal, facts.has_junction) == (goal, junction), env_id
    # the junctions' target speeds are the ones their env drives with by default
    for env_id in ("simvis/intersection-v0", "simvis/left-turn-v0"):
        env = gym.make(env_id)
        assert tuple(env.unwrapped.config["action"]["target_speeds"]) == envs.scenario_facts(env_id).target_speeds
    with pytest.raises(ValueError, match="no scenario facts"):
        envs.scenario_facts(gym.make("highway-fast-v0"))


def test_committed_episodes_without_an_outcome_column_read_through_the_alias():
    """results/study-v1 was recorded before the outcome column: reading it gives each row the outcome its flags
    say (the study's statistics read the column and never guess)."""
    from pathlib import Path

    from agents.study import output

    path = Path(__file__).resolve().parents[1] / "results" / "study-v1" / "episodes.csv"
    if not path.exists():
        pytest.skip("results/study-v1 is not in this checkout")
    rows, _ = output.read_episodes(path)
    assert rows and "outcome" not in path.read_text().splitlines()[0].split(",")
    for r in rows:
        assert r["outcome"] == ("crash" if r["collided"] else "arrival" if r["arrived"] else "timeout")


def test_conflict_lanes_and_approaches_are_lanes_of_the_map():
    """Each env's conflict lanes exist in its road network and are not the lane its ego starts on; a junction's
    ego starts on an approach (the facts name the map's own nodes)."""
    for env_id in envs.ENV_IDS:
        env = gym.make(env_id)
        env.reset(seed=0)
        u, facts = env.unwrapped, envs.scenario_facts(env_id)
        for lane in facts.conflict_lanes:
            assert u.road.network.get_lane(lane).length > 0, (env_id, lane)
            assert tuple(lane) != tuple(u.vehicle.lane_index), (env_id, lane)
        assert facts.is_approach(u.vehicle.lane_index) == facts.has_junction, env_id
