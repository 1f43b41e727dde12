"""The lane-change guard: MOBIL's safety test on the perceived objects, in front of a policy's lane changes."""

import numpy as np
import pytest

from agents import metrics
from agents.lane_change_guard import GuardedPolicy, LaneChangeGuard
from agents.ppo import PPOConfig, env_config, make_env, make_train_env
from agents.rollout import record_episode

CUTOUT = "simvis/cutout-v0"


def always_left(env):
    a = env.unwrapped.action_type.actions_indexes
    return lambda obs: a["LANE_LEFT"]


@pytest.fixture(scope="module")
def episodes():
    """Always LANE_LEFT in the cut-out under oracle perception, with and without the guard, seeds 0-11."""
    out = {}
    for guarded in (False, True):
        env = make_env(CUTOUT, env_config(CUTOUT, "off", "oracle"))
        if guarded:
            env = LaneChangeGuard(env, "SLOWER")
        out[guarded] = [metrics.episode_metrics(record_episode(env, always_left(env), seed)) for seed in range(12)]
        env.close()
    return out


@pytest.mark.slow  # 24 full episodes (fast twin: test_guard_reports_vetoes_and_passes_other_actions)
def test_guard_stops_the_lane_changes_into_traffic(episodes):
    """Unguarded, pressing LANE_LEFT from the first decision runs into left-lane traffic in some of these seeds;
    guarded, no collision is with other traffic (a guarded ego may still meet the hazard or the lead)."""
    plain = [r["partner_role"] for r in episodes[False] if r["collided"]]
    assert plain.count("other") >= 2, plain  # the reference: the unguarded habit does crash into traffic
    guarded = [r["partner_role"] for r in episodes[True] if r["collided"]]
    assert "other" not in guarded, guarded


@pytest.mark.slow  # the same 24 episodes (fast twin: test_guard_reports_vetoes_and_passes_other_actions)
def test_guard_lets_safe_lane_changes_through(episodes):
    """The guard vetoes, it does not forbid: guarded episodes still change lane where the gap is there (a guard
    that vetoed every lane change would leave all 12 in the middle lane). Pressing LANE_LEFT while every veto
    slows the ego down makes the gap rarer, so only some do."""
    changed = [r["lane_changes"] > 0 for r in episodes[True]]
    assert sum(changed) >= 2, changed
    assert all(r["lane_changes"] > 0 for r in episodes[False])


def test_guard_reports_vetoes_and_passes_other_actions():
    env = LaneChangeGuard(make_env(CUTOUT, env_config(CUTOUT, "off", "oracle")), "IDLE")
    a = env.unwrapped.action_type.actions_indexes
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(a["IDLE"])
    env.reset(seed=0)
    for name in ("IDLE", "FASTER", "SLOWER"):
        assert env.guarded(a[name]) == a[name]
    _, _, _, _, info = env.step(a["SLOWER"])
    assert info["lane_change_vetoed"] is False
    env.close()


def test_bad_veto_and_config_are_named():
    env = make_env(CUTOUT, env_config(CUTOUT, "off", "oracle"))
    with pytest.raises(ValueError, match="veto must be one of"):
        LaneChangeGuard(env, "BRAKE")
    env.close()
    with pytest.raises(ValueError, match=r"PPOConfig.lane_change_guard must be None or one of \['SLOWER', 'IDLE'\]"):
        PPOConfig(lane_change_guard="slower")


def test_config_puts_the_guard_in_the_env_and_the_name():
    cfg = PPOConfig(env_id=CUTOUT, visibility="on", perception="calibrated", lane_change_guard="SLOWER")
    assert cfg.name == "cutout-v0-on-calibrated-guard-slower-s0"
    assert PPOConfig(env_id=CUTOUT, visibility="on", perception="calibrated").name == "cutout-v0-on-calibrated-s0"
    env = make_train_env(cfg, monitor=False)
    inner, found = env, False
    while hasattr(inner, "env"):
        found = found or isinstance(inner, LaneChangeGuard)
        inner = inner.env
    env.close()
    assert found


@pytest.mark.slow  # 12 full episodes (fast twin: test_guarded_policy_on_the_bare_env_is_the_wrapper_fast)
def test_guarded_policy_on_the_bare_env_is_the_wrapper():
    """The study steps the bare env with GuardedPolicy; training stepped LaneChangeGuard: same actions reach the
    env, so the same episodes (always LANE_LEFT, calibrated perception, seeds 0-5; the fixture's seeds show that
    the guard vetoes there)."""
    cfg = env_config(CUTOUT, "on", "calibrated")
    wrapped = LaneChangeGuard(make_env(CUTOUT, cfg), "SLOWER")
    bare = make_env(CUTOUT, cfg)
    policy = GuardedPolicy(always_left(bare), bare, "SLOWER")
    assert policy.name == "policy+guard-slower"
    vetoes = 0
    for seed in range(6):
        a = record_episode(wrapped, always_left(wrapped), seed)
        b = record_episode(bare, policy, seed)
        np.testing.assert_array_equal(a.ego_xy, b.ego_xy)
        np.testing.assert_array_equal(a.rewards, b.rewards)
        assert a.partner == b.partner
        vetoes += metrics.episode_metrics(a)["lane_changes"] == 0
    assert vetoes >= 1  # some episode where every LANE_LEFT was vetoed: the check is not vacuous
    wrapped.close()
    bare.close()


def test_guarded_policy_on_the_bare_env_is_the_wrapper_fast():
    """Fast twin of the test above: the first 12 steps of seeds 0-1 (always LANE_LEFT, calibrated), stepped in
    lockstep, give the same observations and rewards through LaneChangeGuard and through GuardedPolicy."""
    cfg = env_config(CUTOUT, "on", "calibrated")
    wrapped = LaneChangeGuard(make_env(CUTOUT, cfg), "SLOWER")
    bare = make_env(CUTOUT, cfg)
    policy = GuardedPolicy(always_left(bare), bare, "SLOWER")
    left = wrapped.unwrapped.action_type.actions_indexes["LANE_LEFT"]
    vetoes = steps = 0
    for seed in range(2):
        obs_w, _ = wrapped.reset(seed=seed)
        obs_b, _ = bare.reset(seed=seed)
        policy.reset()
        for _ in range(12):
            np.testing.assert_array_equal(obs_w, obs_b)
            obs_w, r_w, term_w, trunc_w, info = wrapped.step(left)
            obs_b, r_b, term_b, trunc_b, _ = bare.step(policy(obs_b))
            assert (r_w, term_w, trunc_w) == (r_b, term_b, trunc_b)
            vetoes += bool(info["lane_change_vetoed"])
            steps += 1
            if term_w or trunc_w:
                break
    assert vetoes >= 1, steps  # the guard acted: the equality is not that of two unguarded runs
    wrapped.close()
    bare.close()
