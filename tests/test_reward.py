"""The safety-first reward: hand-worked steps, one reward for every arm, and the ranking of known policies."""

import numpy as np
import pytest

from agents.ppo import PPOConfig, env_config, make_env
from agents.reward import RewardConfig, RewardScale, SafetyReward, episode_return, reward_scale, step_reward
from agents.rule_based import make_planner

SCALE = RewardScale(v_ref=10.0, horizon=10, dt=1.0)


def _info(speed=10.0, crashed=False, arrived=False, on_road=True):
    return {"speed": speed, "crashed": crashed, "arrived": arrived, "rewards": {"on_road_reward": on_road}}


def test_hand_worked_steps():
    cfg = RewardConfig(collision_penalty=7.0, comfort_weight=0.2, comfort_accel=2.0)
    # half speed: progress 0.5 / 10; a 1 m/s change in 1 s at comfort_accel 2: half the comfort weight
    r, t = step_reward(_info(speed=5.0), 6.0, SCALE, cfg)
    assert t["progress"] == pytest.approx(0.05) and t["comfort"] == pytest.approx(-0.2 * 0.5 / 10)
    assert r == pytest.approx(0.05 - 0.01)
    # above v_ref progress is capped, a big jolt capped at the full weight
    r, t = step_reward(_info(speed=30.0), 0.0, SCALE, cfg)
    assert t["progress"] == pytest.approx(0.1) and t["comfort"] == pytest.approx(-0.02)
    # a crash: the penalty once, no progress, no comfort term
    r, t = step_reward(_info(crashed=True), 10.0, SCALE, cfg)
    assert r == -7.0 and t == {"progress": 0.0, "comfort": 0.0, "arrival": 0.0, "collision": -7.0}
    assert step_reward(_info(crashed=True), 10.0, SCALE, cfg, was_crashed=True)[0] == 0.0
    # arrival once; off the road no progress
    assert step_reward(_info(arrived=True), 10.0, SCALE, cfg)[1]["arrival"] == 1.0
    assert step_reward(_info(arrived=True), 10.0, SCALE, cfg, had_arrived=True)[1]["arrival"] == 0.0
    assert step_reward(_info(on_road=False), 10.0, SCALE, cfg)[1]["progress"] == 0.0
    assert step_reward({"speed": 10.0, "crashed": False, "arrived": True}, None, SCALE, cfg)[1]["arrival"] == 1.0


def test_one_collision_outweighs_any_progress():
    cfg = RewardConfig()
    full = [_info()] * SCALE.horizon * 3  # three horizons at full speed, never crashing
    crash_late = [_info()] * (SCALE.horizon * 3 - 1) + [_info(crashed=True)]
    assert episode_return(full, SCALE, cfg, start_speed=10.0) == pytest.approx(3.0)
    assert episode_return(crash_late, SCALE, cfg, start_speed=10.0) < 0
    # the penalty is the Pareto knob: the return moves by exactly its change per crash
    a = episode_return(crash_late, SCALE, RewardConfig(collision_penalty=10.0), start_speed=10.0)
    b = episode_return(crash_late, SCALE, RewardConfig(collision_penalty=25.0), start_speed=10.0)
    assert a - b == pytest.approx(15.0)


ENV = "simvis/intersection-fast-v0"
SEEDS = range(200, 216)


def _record(env, policy, seed):
    obs, info = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset()
    infos, env_rewards, done = [], [], False
    while not done:
        obs, r, terminated, truncated, info = env.step(policy(obs))
        infos.append(info)
        env_rewards.append(float(r))
        done = terminated or truncated
    return infos, env_rewards


@pytest.fixture(scope="module")
def recorded():
    """IDM+MOBIL with oracle perception, and a reckless driver (always FASTER) on the same seeds."""
    env = make_env(ENV, env_config(ENV, "off", "oracle"))
    faster = env.unwrapped.action_type.actions_indexes["FASTER"]
    policies = {"idm-mobil": make_planner("idm-mobil", env), "reckless": lambda obs: faster}
    out = {name: [_record(env, pol, s) for s in SEEDS] for name, pol in policies.items()}
    out["scale"] = reward_scale(env)
    env.close()
    return out


def test_reward_ranks_idm_mobil_above_a_policy_that_crashes_in_half_its_episodes(recorded):
    gamma = PPOConfig().gamma
    scale, cfg = recorded["scale"], RewardConfig()
    crash = {k: np.mean([any(i["crashed"] for i in infos) for infos, _ in recorded[k]]) for k in ("idm-mobil", "reckless")}
    # the premise, measured on these recorded episodes: the reckless driver crashes in about half of them
    assert 0.3 <= crash["reckless"] <= 0.7 and crash["idm-mobil"] < crash["reckless"], crash
    ours = {k: np.mean([episode_return(infos, scale, cfg, gamma) for infos, _ in recorded[k]])
            for k in ("idm-mobil", "reckless")}
    assert ours["idm-mobil"] > ours["reckless"] + 0.5, ours
    # highway-env's own reward with gamma 0.8 ranks them the other way on the same episodes: the case to fix
    theirs = {k: np.mean([sum(r * 0.8**t for t, r in enumerate(rs)) for _, rs in recorded[k]])
              for k in ("idm-mobil", "reckless")}
    assert theirs["reckless"] > theirs["idm-mobil"], theirs


def test_wrapper_gives_the_same_reward_for_every_visibility_arm():
    """Same seed and actions: the reward does not depend on the visibility column (one reward for every arm)."""
    returns = {}
    for vis in ("on", "off", "constant"):
        env = SafetyReward(make_env(ENV, env_config(ENV, vis, "oracle")))
        obs, info = env.reset(seed=7)
        v0 = info["speed"]
        infos, rs, done, t = [], [], False, 0
        while not done:
            obs, r, terminated, truncated, info = env.step([2, 1, 2, 0][t % 4])
            infos.append(info)
            rs.append(r)
            done, t = terminated or truncated, t + 1
        # the wrapper's rewards are the pure function's over the recorded infos
        assert sum(rs) == pytest.approx(episode_return(infos, env.scale, env.reward_config, start_speed=v0))
        returns[vis] = rs
        env.close()
    assert returns["on"] == returns["off"] == returns["constant"]
