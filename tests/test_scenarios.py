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
from envs.scenarios.cutout import CutOutVehicle
from envs.vehicles import simvis_class, simvis_height, simvis_id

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


# ----------------------------------------------------------------------------------------------- cut-out
CUTOUT = "simvis/cutout-v0"
MERGE = "simvis/occluded-merge-v0"
LEFT = "simvis/left-turn-v0"


def _row(info, oid):
    """True visibility and listed flag of simvis id ``oid`` in ``info["vehicles"]`` (None if not in range)."""
    table = info["vehicles"]
    m = np.asarray(table["id"]) == int(oid)
    if not m.any():
        return None
    return float(np.asarray(table["visibility"])[m][0])


def test_cutout_drawn_parameters_within_their_ranges_and_seeded():
    env = gym.make(CUTOUT)
    draws = []
    for seed in range(6):
        _, info = env.reset(seed=seed)
        sc = info["scenario"]
        assert 1.5 <= sc["cutout_ttc"] <= 4.0 and 2.8 <= sc["lead_height"] <= 4.0
        assert sc["speed"] in (20.0, 25.0, 30.0) and sc["cut_side"] in (-1.0, 1.0)
        assert all(isinstance(v, float) for v in sc.values())
        lead = [v for v in env.unwrapped.road.vehicles if simvis_id(v) == sc["lead_id"]][0]
        assert simvis_class(lead) == ("van" if sc["lead_height"] < 3.2 else "truck")
        assert simvis_height(lead) == pytest.approx(sc["lead_height"])
        draws.append(sc["cutout_ttc"])
    assert len(set(draws)) == 6  # the seed changes the draw
    _, again = env.reset(seed=2)
    assert again["scenario"]["cutout_ttc"] == draws[2]


@pytest.mark.parametrize(("env_id", "seed", "steps"), [(CUTOUT, 4, 30), (MERGE, 3, 25), (LEFT, 7, 25)])
def test_same_seed_same_trajectory(env_id, seed, steps):
    env = gym.make(env_id)
    a = rollout(env, seed, lambda k: 1, steps)
    b = rollout(env, seed, lambda k: 1, steps)
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(a[2], b[2])
    assert a[0][-1]["scenario"] == b[0][-1]["scenario"]


def test_cutout_lead_cuts_out_at_its_drawn_ttc():
    env = gym.make(CUTOUT)
    _, info = env.reset(seed=1)
    u = env.unwrapped
    lead = [v for v in u.road.vehicles if simvis_id(v) == info["scenario"]["lead_id"]][0]
    ttcs = []
    for _ in range(40):
        ttcs.append(lead.hazard_ttc())
        _, _, term, trunc, info = env.step(1)
        if lead.cut_started:
            break
    assert lead.cut_started and lead.target_lane_index[2] == 1 + int(info["scenario"]["cut_side"])
    # triggered on the first frame whose TTC fell below the threshold (the lead closes in at constant speed)
    thr = info["scenario"]["cutout_ttc"]
    assert ttcs[-1] <= thr < ttcs[-2] + 1e-9
    assert info["scenario"]["cutout_time"] > 0


def test_cutout_hazard_hidden_then_revealed():
    """True visibility (info) of the stopped vehicle: ~0 behind the lead, then visible after the cut-out."""
    env = gym.make(CUTOUT, config={"perception": "occluded"})
    _, info = env.reset(seed=0)
    hid = info["scenario"]["hazard_id"]
    vis, listed = [], []
    for _ in range(60):
        _, _, term, trunc, info = env.step(1)
        v = _row(info, hid)
        if v is not None:
            vis.append(v)
            m = np.asarray(info["vehicles"]["id"]) == hid
            listed.append(bool(np.asarray(info["vehicles"]["listed"])[m][0]))
        if term or trunc or (vis and vis[-1] > 0.9):
            break
    assert vis and vis[0] < 0.1 and not listed[0]  # in range, hidden behind the van / truck
    assert max(vis) > 0.9 and listed[-1]  # revealed by the cut-out
    assert info["scenario"]["cutout_time"] > 0


def _scene(env):
    """(x, y, speed, length) of every road vehicle, in road order."""
    return [(float(v.position[0]), float(v.position[1]), float(v.speed), float(v.LENGTH))
            for v in env.unwrapped.road.vehicles]


def test_cutout_default_episodes_unchanged_draw_for_draw():
    """hazard_probability's default draws nothing: seeds 0 and 7 give the scenes of the release before it
    (numbers recorded from commit d8f9647)."""
    env = gym.make(CUTOUT)
    for seed, ttc, n, x_sum in ((0, 3.7575749751174783, 33, 11024.616602111777),
                                (7, 2.879685370092872, 27, 8301.111109240288)):
        _, info = env.reset(seed=seed)
        assert info["scenario"]["cutout_ttc"] == ttc and info["scenario"]["hazard_present"] == 1.0
        assert len(env.unwrapped.road.vehicles) == n
        assert sum(v.position[0] for v in env.unwrapped.road.vehicles) == pytest.approx(x_sum, abs=1e-9)


def test_cutout_hazard_probability_removes_only_the_jam():
    """Presence is the reset's last draw: an episode without the jam is the full scene minus the stopped cars, one
    with it is the full scene; about half the episodes have it at 0.5; none at 0."""
    full, half, none = (gym.make(CUTOUT, config={"hazard_probability": p}) for p in (1.0, 0.5, 0.0))
    present = []
    for seed in range(40):
        _, info_full = full.reset(seed=seed)
        _, info = half.reset(seed=seed)
        sc = info["scenario"]
        stopped = [r for r in _scene(full) if r[2] == 0.0]
        assert len(stopped) == int(info_full["scenario"]["jam_length"]) >= 1
        if sc["hazard_present"]:
            assert _scene(half) == _scene(full) and sc["hazard_id"] >= 0
        else:
            assert _scene(half) == [r for r in _scene(full) if r[2] != 0.0]
            assert sc["hazard_id"] == -1.0 and sc["jam_length"] == 0.0
        others = {k: v for k, v in sc.items() if k not in ("hazard_present", "hazard_id", "jam_length", "lead_id")}
        assert others == {k: info_full["scenario"][k] for k in others}
        present.append(sc["hazard_present"])
        _, info_none = none.reset(seed=seed)
        assert info_none["scenario"]["hazard_present"] == 0.0
    # Binomial(40, 0.5): 10..30 holds with probability > 0.998
    assert 10 <= sum(present) <= 30


def test_cutout_without_the_jam_the_lead_never_cuts_and_following_is_safe():
    env = gym.make(CUTOUT, config={"hazard_probability": 0.0})
    for seed in range(3):
        env.reset(seed=seed)
        lead = [v for v in env.unwrapped.road.vehicles if isinstance(v, CutOutVehicle)][0]
        term = trunc = False
        while not (term or trunc):
            _, _, term, trunc, info = env.step(1)  # IDLE: hold the lead's speed in its lane
        assert trunc and not info["crashed"] and not lead.cut_started
        assert info["scenario"]["cutout_time"] == -1.0


@pytest.mark.parametrize("key,value,match", [
    ("cutout_ttc", [4.0, 1.5], "'cutout_ttc'"),
    ("lead_height", "tall", "'lead_height'"),
    ("speed", [20.0, 90.0], "'speed'"),
    ("ego_max_braking", [6.0, 7.0], "'ego_max_braking'"),
    ("lanes_count", 4, "'lanes_count'"),
    ("hazard_probability", 1.5, "'hazard_probability'"),
])
def test_cutout_bad_config_names_the_key(key, value, match):
    with pytest.raises(ValueError, match=match):
        gym.make(CUTOUT, config={key: value})


# ----------------------------------------------------------------------------------------------- occluded merge


def test_merge_drawn_parameters_seeded_and_barrier_built():
    env = gym.make(MERGE)
    _, a = env.reset(seed=5)
    u = env.unwrapped
    sc = a["scenario"]
    assert 235.0 <= sc["merge_start"] <= 260.0 and sc["barrier_end"] <= sc["merge_start"]
    assert 15.0 <= sc["ramp_speed"] <= 20.0 and u.vehicle.lane_index[0] == "j"
    wall = u.static_occluders[-1]
    assert wall[0] + wall[3] / 2 == pytest.approx(sc["barrier_end"]) and wall[5] == pytest.approx(sc["barrier_height"])
    lane = u.road.network.get_lane(("b", "c", 2))
    assert lane.start[0] == pytest.approx(sc["merge_start"])  # the acceleration lane begins at the drawn x
    _, b = env.reset(seed=5)
    assert b["scenario"] == sc
    _, c = env.reset(seed=6)
    assert c["scenario"] != sc


def test_merge_conflict_vehicle_hidden_by_barrier_then_revealed():
    """The conflict car on main lane 1 is in range but hidden (true visibility ~0) while the ego drives beside the
    barrier (from the converging part on; from the straight ramp the main road far behind the wall's start at x = 0
    is in sight), and seen once the ego is on the acceleration lane."""
    env = gym.make(MERGE, config={"perception": "occluded"})
    _, info = env.reset(seed=0)
    hid = info["scenario"]["hazard_id"]
    assert hid >= 0
    u = env.unwrapped
    beside, after = [], []
    for _ in range(100):
        _, _, term, trunc, info = env.step(1)
        v = _row(info, hid)
        x = float(u.vehicle.position[0])
        if v is not None:
            if 150.0 <= x < info["scenario"]["barrier_end"] - 15:  # converging / parallel part, wall in between
                beside.append(v)
            elif x >= info["scenario"]["merge_start"]:
                after.append(v)
        if term or trunc:
            break
    assert beside and max(beside) < 0.1
    assert after and max(after) > 0.5


# ----------------------------------------------------------------------------------------------- left turn


def test_left_turn_drawn_parameters_seeded_and_occluders_built():
    env = gym.make(LEFT)
    _, a = env.reset(seed=2)
    u = env.unwrapped
    sc = a["scenario"]
    assert u.vehicle.route[-1][1] == "o1"  # the ego turns left (south -> west)
    assert 2 <= sc["turner_count"] <= 3 and 0 <= sc["parked_count"] <= 4
    # 4 corner buildings + the queued turners + the parked vehicles
    assert len(u.static_occluders) == 4 + int(sc["turner_count"]) + int(sc["parked_count"])
    _, b = env.reset(seed=2)
    assert b["scenario"] == sc
    np.testing.assert_array_equal(env.unwrapped.static_occluders, u.static_occluders)
    counts = set()
    for seed in range(12):
        _, info = env.reset(seed=seed)
        counts.add(info["scenario"]["parked_count"])
    assert len(counts) > 1  # the occlusion level is randomized


def test_left_turn_through_car_hidden_then_revealed():
    """The oncoming conflict car is in range but hidden behind the queued turners, then seen as it passes them."""
    env = gym.make(LEFT, config={"perception": "occluded", "conflict_offset": [1.0, 1.0]})
    _, info = env.reset(seed=3)
    hid = info["scenario"]["hazard_id"]
    vis = [_row(info, hid)]
    for _ in range(40):
        _, _, term, trunc, info = env.step(1)
        vis.append(_row(info, hid))
        if term or trunc:
            break
    vis = [v for v in vis if v is not None]
    assert vis[0] < 0.1
    assert max(vis) > 0.9


# ----------------------------------------------------------------------------------------------- bench library
def _rows(collided, hidden, cpu=0.5):
    return [{"seed": i, "collided": c, "partner": 1 if c else None, "lad_status": "avoidable" if c else "no_collision",
             "hidden_hazard": h, "partner_visibility": 0.0, "steps": 10, "cpu_s": cpu}
            for i, (c, h) in enumerate(zip(collided, hidden))]


def test_summarize_arm_rates_and_wilson_interval_match_the_reference():
    from agents.scenario_bench import summarize_arm
    from agents.stats import wilson_interval

    s = summarize_arm(_rows([True] * 7 + [False] * 13, [True] * 3 + [False] * 17, cpu=0.25))
    assert s["episodes"] == 20 and s["collisions"] == 7 and s["hidden_hazard"] == 3
    assert s["collision_rate"] == pytest.approx(0.35) and s["hidden_hazard_share"] == pytest.approx(0.15)
    np.testing.assert_allclose(s["collision_ci95"], wilson_interval(7, 20), atol=1e-9)  # statsmodels vs scipy route
    np.testing.assert_allclose(s["hidden_hazard_ci95"], wilson_interval(3, 20), atol=1e-9)
    assert s["cpu_s_median"] == 0.25 and s["lad_status"] == {"avoidable": 7, "no_collision": 13}


def test_bar_hand_worked():
    from agents.scenario_bench import bar, summarize_arm

    ora = summarize_arm(_rows([True] * 2 + [False] * 18, [False] * 20))  # 10 %
    occ = summarize_arm(_rows([True] * 6 + [False] * 14, [True] * 5 + [False] * 15))  # 30 %, hidden 25 %
    b = bar({"oracle": ora, "occluded": occ})
    assert b["rate_ratio"] == pytest.approx(3.0) and b["rate_ratio_ok"] and b["hidden_share_ok"] and b["met"]
    occ_low = summarize_arm(_rows([True] * 6 + [False] * 14, [True] * 4 + [False] * 16))  # hidden 20 %
    assert not bar({"oracle": ora, "occluded": occ_low})["met"]
    occ_close = summarize_arm(_rows([True] * 3 + [False] * 17, [True] * 3 + [False] * 17))  # 15 % = 1.5 x
    assert not bar({"oracle": ora, "occluded": occ_close})["rate_ratio_ok"]
    none = summarize_arm(_rows([False] * 20, [False] * 20))
    b0 = bar({"oracle": none, "occluded": occ})  # oracle never collides: any occluded collision rate is > 2 x
    assert b0["rate_ratio"] is None and b0["rate_ratio_ok"]
    assert not bar({"oracle": none, "occluded": none})["rate_ratio_ok"]
    slow = summarize_arm(_rows([True] * 6 + [False] * 14, [True] * 5 + [False] * 15, cpu=2.0))
    assert not bar({"oracle": ora, "occluded": slow})["cpu_ok"]


def test_run_episode_records_outcome_and_cpu():
    from agents.rule_based import make_planner
    from agents.scenario_bench import run_episode

    env = gym.make(LEFT, config={"perception": "occluded"})
    row = run_episode(env, make_planner("idm-mobil", env), 9_000_003)
    assert set(row) >= {"seed", "collided", "lad_status", "hidden_hazard", "cpu_s", "steps"}
    assert row["cpu_s"] > 0 and row["steps"] >= 1
    assert row["hidden_hazard"] <= row["collided"]  # no hidden hazard without a collision partner


def test_every_scenario_key_is_documented_from_its_table():
    """docs/scenarios.md's key tables are generated from each scenario's one table (envs.scenarios.schema)."""
    from pathlib import Path

    from envs.scenarios.cutout import SimvisCutOutEnv
    from envs.scenarios.left_turn import SimvisLeftTurnEnv
    from envs.scenarios.merge import SimvisOccludedMergeEnv
    from envs.scenarios.schema import keys_markdown

    text = (Path(__file__).resolve().parents[1] / "docs" / "scenarios.md").read_text()
    for env_id, cls in ((CUTOUT, SimvisCutOutEnv), (MERGE, SimvisOccludedMergeEnv), (LEFT, SimvisLeftTurnEnv)):
        start, end = f"<!-- keys:{env_id}:start -->\n", f"\n<!-- keys:{env_id}:end -->"
        assert start in text and end in text, f"docs/scenarios.md lost the key-table markers of {env_id}"
        assert text[text.index(start) + len(start): text.index(end)] == keys_markdown(cls.SCENARIO_KEYS), env_id
        defaults = gym.make(env_id).unwrapped.config
        for key in cls.SCENARIO_KEYS:  # the table's defaults are the env's
            assert defaults[key.name] == key.default, (env_id, key.name)


def test_a_refused_reconfigure_rolls_back_completely():
    """The issue's example: a bad scenario key through reset(options) is refused and leaves nothing behind, so a
    later valid reconfigure works (it used to fail with the old error)."""
    env = gym.make(CUTOUT)
    env.reset(seed=0)
    before = dict(env.unwrapped.config)
    for bad, match in (({"hazard_probability": 1.5}, "'hazard_probability'"),
                       ({"speed": [20, 25], "duration": -1}, "'duration'"),
                       ({"perception": "oracle", "lanes_count": 4}, "'lanes_count'")):
        with pytest.raises(ValueError, match=match):
            env.reset(seed=0, options={"config": bad})
        assert env.unwrapped.config == before, bad
    _, info = env.reset(seed=0, options={"config": {"speed": [20, 25]}})
    assert env.unwrapped.config["speed"] == [20, 25] and info["scenario"]["speed"] in (20.0, 25.0)
    assert env.unwrapped.scenario_ranges["speed"] == (20.0, 25.0)


def test_speed_ranges_must_hold_a_target_speed():
    """``speed: [31, 40]`` drew 39.6 m/s, a speed the ego cannot hold: refused, naming the key and the grid."""
    with pytest.raises(ValueError, match=r"'speed': \[31, 40\] holds none of the ego's target speeds"):
        gym.make(CUTOUT, config={"speed": [31, 40]})
    with pytest.raises(ValueError, match="'ramp_speed'"):
        gym.make(MERGE, config={"ramp_speed": [16, 19]})
    env = gym.make(CUTOUT, config={"speed": [26, 40]})  # holds 30: drawn from the grid only
    assert all(env.reset(seed=s)[1]["scenario"]["speed"] == 30.0 for s in range(3))


def test_left_turn_bad_turner_classes_named():
    with pytest.raises(ValueError, match="'turner_classes'"):
        gym.make(LEFT, config={"turner_classes": {"bus": 1.0}})
    with pytest.raises(ValueError, match="'turner_count'"):
        gym.make(LEFT, config={"turner_count": [3, 2]})


def test_merge_reward_finite_with_ego_waiting_at_the_lane_end():
    """merge-v0's altruistic reward term divides by the target speed: it must stay finite for an ego at 0 m/s."""
    env = gym.make(MERGE, config={"perception": "oracle"})
    env.reset(seed=0)
    u = env.unwrapped
    ego = u.vehicle
    lane = u.road.network.get_lane(("b", "c", 2))
    ego.position = lane.position(lane.length - 12.0, 0.0)
    ego.heading, ego.speed = 0.0, 0.0
    ego.speed_index, ego.target_speed = 0, 0.0
    u.simvis_refresh()
    _, reward, _, _, info = env.step(1)
    assert u.vehicle.lane_index == ("b", "c", 2) and np.isfinite(reward)
    assert all(np.isfinite(v) for v in info["rewards"].values())
