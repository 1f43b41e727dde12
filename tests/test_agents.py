"""Rule-based planners: they plan from what the observation lists, and drive every simvis id."""

import gymnasium as gym
import numpy as np
import pytest
from highway_env.vehicle.kinematics import Vehicle

import envs  # noqa: F401
from agents.observation import decode, kinematics_settings
from agents.ppo import env_config
from agents.rule_based import (
    IDMMobilPlanner,
    IDMParams,
    VisibilityAwarePlanner,
    idm_acceleration,
    make_planner,
    shadowed,
    static_occluders,
)
from envs.vehicles import simvis_id


def hidden_stopped_car(perception: str):
    """Ego alone on a one-lane road (no lane change to escape to) at 25 m/s; a stopped car 70 m ahead; a wall (static occluder) 45 m ahead between.

    After one IDLE step (the ego drives ~25 m) the car is ~45 m ahead, behind the wall from the sensor.
    """
    cfg = {**env_config("simvis/highway-fast-v0", "on", perception), "vehicles_count": 1, "vehicle_mix": None,
           "lanes_count": 1}
    env = gym.make("simvis/highway-fast-v0", config=cfg)
    env.reset(seed=3)
    x0, y0 = env.unwrapped.vehicle.position  # the same seed puts the ego at the same place again
    env.unwrapped.configure({"occluders": {"boxes": [[x0 + 45.0, y0, 2.5, 1.0, 6.0, 5.0, 0.0]]}})
    env.reset(seed=3)
    u = env.unwrapped
    ego = u.vehicle
    assert np.allclose(ego.position, (x0, y0))
    u.road.vehicles[:] = [ego]
    car = Vehicle(u.road, [x0 + 70.0, y0], heading=0.0, speed=0.0)
    u.road.vehicles.append(car)
    u.simvis_refresh()
    obs, _, _, _, info = env.step(u.action_type.actions_indexes["IDLE"])
    return env, obs, info, car


@pytest.mark.parametrize("perception", ["oracle", "occluded"])
def test_idm_reacts_only_to_what_it_sees(perception):
    env, obs, info, car = hidden_stopped_car(perception)
    u = env.unwrapped
    row = np.flatnonzero(info["vehicles"]["id"] == simvis_id(car))
    assert row.size == 1
    assert info["vehicles"]["visibility"][row[0]] == 0.0  # truly behind the wall
    planner = IDMMobilPlanner(env)
    action = planner.act(obs)
    per = decode(obs, kinematics_settings(u), u.vehicle.position, u.vehicle.velocity)
    slower = u.action_type.actions_indexes["SLOWER"]
    if perception == "oracle":
        assert len(per) == 1 and np.allclose(per.xy[0], car.position, atol=0.1)
        assert action == slower  # a stopped car 45 m ahead at 25 m/s: brake
    else:
        assert bool(info["vehicles"]["hidden"][row[0]])
        assert len(per) == 0
        assert action != slower  # it does not know the car is there


def test_idm_acceleration_formula():
    p = IDMParams()
    # Free road at the desired speed: zero; below it: a_max (1 - (v/v0)^4).
    assert idm_acceleration(30.0, 30.0, np.inf, None, p) == pytest.approx(0.0)
    assert idm_acceleration(15.0, 30.0, np.inf, None, p) == pytest.approx(3.0 * (1 - 0.5**4))
    # Same speed as the leader at the desired gap s* = s0 + v T: the interaction term is exactly -a_max.
    v = 20.0
    gap = p.s0 + v * p.time_gap
    assert idm_acceleration(v, 30.0, gap, v, p) == pytest.approx(3.0 * (1 - (20 / 30) ** 4) - 3.0)


def test_shadow_geometry():
    # A 2 x 2 m box centred 10 m ahead: it shadows points straight behind it, not beside or in front of it.
    corners = np.array([[[9.0, -1.0], [11.0, -1.0], [11.0, 1.0], [9.0, 1.0]]])
    pts = np.array([[20.0, 0.0], [20.0, 1.9], [20.0, 2.1], [5.0, 0.0], [20.0, -5.0], [-20.0, 0.0]])
    # Shadow edges are the rays through (9, +-1): y = +-x/9 -> at x = 20, |y| <= 2.22.
    np.testing.assert_array_equal(shadowed(pts, np.zeros(2), corners), [True, True, True, False, False, False])


def test_visibility_rule_gap_grows_with_low_visibility():
    env = gym.make("simvis/merge-v0", config=env_config("simvis/merge-v0", "on", "occluded"))
    env.reset(seed=0)
    vp = VisibilityAwarePlanner(env)
    from agents.observation import Perceived

    per = Perceived(np.array([[30.0, 0.0]]), np.array([[20.0, 0.0]]), np.zeros(1), np.array([5.0]),
                    np.array([2.0]), np.array([0.3]), True)
    gap, vl, tg, s0 = vp.leader_terms(per, 0, 25.0)
    assert tg == pytest.approx(1.5 * (1 + 0.7)) and s0 == pytest.approx(5.0 + 5.0 * 0.7)
    assert gap == pytest.approx(25.0 - 2.0)  # V4: phantom margin behind a barely visible leader
    per.visibility[:] = 1.0
    assert vp.leader_terms(per, 0, 25.0) == IDMMobilPlanner(env).leader_terms(per, 0, 25.0)


@pytest.mark.parametrize("env_id", ["simvis/highway-v0", "simvis/highway-fast-v0", "simvis/merge-v0",
                                    "simvis/intersection-v0"])
@pytest.mark.parametrize("name", ["idm-mobil", "visibility-rule"])
def test_planners_drive_every_id(env_id, name):
    env = gym.make(env_id, config=env_config(env_id, "on", "occluded"))
    obs, _ = env.reset(seed=1)
    planner = make_planner(name, env)
    allowed = set(env.unwrapped.action_type.actions_indexes.values())
    if "intersection" in env_id:
        assert set(env.unwrapped.action_type.actions_indexes) == {"SLOWER", "IDLE", "FASTER"}
    for _ in range(2):
        a = planner.act(obs)
        assert a in allowed and env.action_space.contains(a)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            break


def test_unknown_planner():
    with pytest.raises(ValueError, match="unknown planner 'nope'"):
        make_planner("nope", None)


def test_visibility_rule_refuses_lane_change_into_shadow():
    env = gym.make("simvis/highway-fast-v0", config={**env_config("simvis/highway-fast-v0", "on", "occluded"),
                                                     "initial_lane_id": 1})
    env.reset(seed=0)
    u = env.unwrapped
    ego = u.vehicle
    assert static_occluders(u).shape == (0, 7)  # highway-fast: no static occluders by default
    left = (ego.lane_index[0], ego.lane_index[1], ego.lane_index[2] - 1)
    lane = u.road.network.get_lane(left)
    x0 = ego.position[0]
    from agents.observation import Perceived

    def one(x, y, vis):
        return Perceived(np.array([[x, y]]), np.array([[20.0, 0.0]]), np.zeros(1), np.array([12.0]),
                         np.array([2.5]), np.array([vis]), True)

    vp = VisibilityAwarePlanner(env)
    empty = Perceived(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), True)
    assert vp.lane_change_allowed(u, ego, empty, left)
    # A truck in the ego's own lane 8 m ahead, offset half a lane left: it shadows the left lane ahead of it.
    y_mid = 0.5 * (ego.position[1] + lane.position(0, 0)[1])
    assert not vp.lane_change_allowed(u, ego, one(x0 + 14.0, y_mid, 1.0), left)
    # A fully visible truck far ahead (beyond the checked stretch) casts no shadow on it.
    assert vp.lane_change_allowed(u, ego, one(x0 + 150.0, ego.position[1], 1.0), left)
    # A listed object with low visibility inside the stretch of the target lane blocks the change (rule V2a).
    assert not vp.lane_change_allowed(u, ego, one(x0 - 10.0, lane.position(0, 0)[1], 0.2), left)
    assert IDMMobilPlanner(env).lane_change_allowed(u, ego, one(x0 - 10.0, lane.position(0, 0)[1], 0.2), left)


def test_ablations_and_creep_control():
    from agents.observation import Perceived
    from agents.rule_based import ColumnRulesPlanner, CreepIDMPlanner, ShadowRulesPlanner, VisibilityParams

    env = gym.make("simvis/intersection-v0", config=env_config("simvis/intersection-v0", "on", "occluded"))
    obs, _ = env.reset(seed=0)
    per = Perceived(np.array([[30.0, 0.0]]), np.array([[20.0, 0.0]]), np.zeros(1), np.array([5.0]),
                    np.array([2.0]), np.array([0.3]), True)
    # Shadow rules only: a barely visible leader gets IDM's plain terms; column rules only: V1/V4 apply.
    assert ShadowRulesPlanner(env).leader_terms(per, 0, 25.0) == IDMMobilPlanner(env).leader_terms(per, 0, 25.0)
    assert ColumnRulesPlanner(env).leader_terms(per, 0, 25.0) == VisibilityAwarePlanner(env).leader_terms(per, 0, 25.0)
    with pytest.raises(ValueError, match="both off"):
        VisibilityParams(shadow_rules=False, column_rules=False)
    # The creep control: the ego drives until it is within 30 m of the junction, then never above the creep speed.
    creep = CreepIDMPlanner(env)
    u = env.unwrapped
    capped = []
    for _ in range(30):
        obs, _, term, trunc, _ = env.step(creep.act(obs))
        capped.append(np.isfinite(creep.speed_cap(u, u.vehicle, per)))
        if capped[-1]:
            assert u.vehicle.target_speed <= min(s for s in u.vehicle.target_speeds if s > 0) + 1e-6
        if term or trunc:
            break
    assert any(capped), "the ego never got within 30 m of the junction"


def test_planner_registry_and_lazy_calibrated_planner():
    from agents.rule_based import PLANNERS, register_planner

    env = gym.make("simvis/intersection-v0", config=env_config("simvis/intersection-v0", "on", "calibrated"))
    env.reset(seed=0)
    pl = make_planner("visibility-calibrated", env)  # imported and registered on first use
    assert pl.name == "visibility-calibrated" and "visibility-calibrated" in PLANNERS
    register_planner("test-idm", IDMMobilPlanner)
    try:
        assert isinstance(make_planner("test-idm", env), IDMMobilPlanner)
        with pytest.raises(ValueError, match="already registered"):
            register_planner("test-idm", VisibilityAwarePlanner)
    finally:
        del PLANNERS["test-idm"]
    with pytest.raises(ValueError, match="visibility-calibrated"):
        make_planner("nope", env)


def test_visibility_rule_counts_which_rules_held():
    from agents.rollout import record_episode

    env = gym.make("simvis/intersection-v0", config=env_config("simvis/intersection-v0", "on", "occluded"))
    vp = VisibilityAwarePlanner(env)
    log = record_episode(env, vp, seed=10_000_000)
    c = vp.rule_counts
    assert c["decisions"] == log.meta["steps"] and set(c) == {"decisions", *VisibilityAwarePlanner.RULES}
    assert all(0 <= c[r] <= c["decisions"] for r in VisibilityAwarePlanner.RULES)
    assert c["V3a"] > 0  # the corner buildings shadow another incoming lane on the approach
    assert c["V2a"] == c["V2b"] == 0  # no lane changes at the intersection
    vp.reset()
    assert vp.rule_counts["decisions"] == 0
