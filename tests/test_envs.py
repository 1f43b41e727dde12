"""Tests of envs/: registration, frames, vehicle mix, IDM gap, occlusion, perception, info, render, isolation."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

import envs
import simvis
from envs.core import INTERSECTION_IDM
from envs.perception import Perception, register_perception, unregister_perception
from envs.vehicles import LengthAwareIDMVehicle, set_size, simvis_class, simvis_height, simvis_id
from simvis.boxes import bev_corners, validate_boxes

FAST = "simvis/highway-fast-v0"
IDLE, FASTER = 1, 3


def make(env_id=FAST, **config):
    return gym.make(env_id, config=config)


# ----------------------------------------------------------------------------------------------- registration
def test_import_registers_all_ids():
    for env_id in ("simvis/highway-v0", "simvis/highway-fast-v0", "simvis/merge-v0", "simvis/intersection-v0"):
        assert env_id in gym.registry


# ----------------------------------------------------------------------------------------------- scripted scene
def scripted_scene(perception: str, **config):
    """Ego in lane 0; a truck in lane 1 six metres ahead; a car in lane 2 eight metres ahead, behind the truck."""
    env = make(FAST, vehicles_count=0, initial_lane_id=0, perception=perception, **config)
    env.reset(seed=0)
    u = env.unwrapped
    ego = u.vehicle
    assert ego.lane_index == ("0", "1", 0) and ego.speed == 25.0
    s0 = u.road.network.get_lane(ego.lane_index).local_coordinates(ego.position)[0]
    added = []
    for lane_id, ahead, size in ((1, 6.0, (12.0, 2.5, 3.8, "truck")), (2, 8.0, (4.5, 1.8, 1.5, "car"))):
        lane = u.road.network.get_lane(("0", "1", lane_id))
        v = LengthAwareIDMVehicle(u.road, lane.position(s0 + ahead, 0.0), lane.heading_at(s0), 25.0)
        v.target_speed = 25.0
        v.enable_lane_change = False
        set_size(v, *size)
        u.road.vehicles.append(v)
        added.append(v)
    u.simvis_refresh()
    return env, added


@pytest.mark.parametrize("perception", ["oracle", "occluded"])
def test_scripted_truck_hides_car(perception):
    env, (truck, car) = scripted_scene(perception)
    obs, _, _, _, info = env.step(IDLE)
    scene = envs.scene_boxes(env)
    assert scene.boxes.shape == (2, 7) and list(scene.classes) == ["truck", "car"]
    # the truck is one lane to the right: y < 0 in the (right-handed, y-left) ego frame
    assert scene.boxes[0, 0] == pytest.approx(6.0, abs=1e-6)
    assert scene.boxes[0, 1] == pytest.approx(-4.0, abs=1e-6)
    assert scene.boxes[0, 2] == pytest.approx(1.9)
    np.testing.assert_allclose(scene.boxes[0, 3:6], [12.0, 2.5, 3.8])
    # independent reference: the core on the scene boxes
    ref = simvis.visibility(scene.boxes, envs.sensor_origin(env))
    assert ref[1] < 0.1 < ref[0]
    v = info["vehicles"]
    ids = list(v["id"])
    i_truck, i_car = ids.index(simvis_id(truck)), ids.index(simvis_id(car))
    np.testing.assert_allclose(v["visibility"][[i_truck, i_car]], ref, atol=1e-12)
    # truck row: first after the ego, its visibility column equals the core's value
    assert v["obs_row"][i_truck] == 1
    assert obs[1, 0] == 1.0 and obs[1, -1] == pytest.approx(ref[0], abs=1e-6)
    if perception == "oracle":
        assert not v["hidden"].any()
        assert v["obs_row"][i_car] == 2
        assert obs[2, 0] == 1.0 and obs[2, -1] == pytest.approx(ref[1], abs=1e-6)
    else:
        assert v["hidden"][i_car] and not v["hidden"][i_truck]
        assert envs.perceived_objects(env) == [truck]
        assert v["obs_row"][i_car] == -1
        np.testing.assert_array_equal(obs[2:], 0.0)  # the car is absent: padding only


def test_scripted_min_visibility_zero_lists_everything_within_range():
    env, _ = scripted_scene("occluded", min_visibility=0.0)
    obs, *_ = env.step(IDLE)
    assert obs[2, 0] == 1.0


def test_perception_range_hides_far_objects():
    env, _ = scripted_scene("occluded", perception_range=8.0)  # truck at 7.2 m in range, car at 11.3 m not
    _, _, _, _, info = env.step(IDLE)
    assert list(info["vehicles"]["class"]) == ["truck"]


def test_render_draws_hidden_car_as_outline():
    frames = {}
    for mode in ("oracle", "occluded"):
        env, (_, car) = scripted_scene(mode)
        env.unwrapped.render_mode = "rgb_array"
        env.step(IDLE)
        img = env.unwrapped.render()
        assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
        surf = env.unwrapped.viewer.sim_surface
        px, py = surf.vec2pix(car.position)
        frames[mode] = img[py, px].astype(int)
        env.close()
    # filled under oracle (car body colour), not filled under occluded (road / shadow shows through)
    assert np.abs(frames["oracle"] - frames["occluded"]).sum() > 60


# ----------------------------------------------------------------------------------------------- frames
def test_scene_boxes_match_highway_env_footprints():
    env = make(FAST, vehicles_count=8)
    env.reset(seed=3)
    for _ in range(2):
        env.step(IDLE)
    scene = envs.scene_boxes(env)
    objs = envs.scene_objects(env)
    u = env.unwrapped
    assert len(objs) == len(u.road.vehicles) - 1 and all(o is not u.vehicle for o in objs)
    validate_boxes(scene.boxes)
    assert len(set(scene.ids.tolist())) == len(scene.ids) and 0 not in scene.ids
    np.testing.assert_allclose(scene.boxes[:, 2], scene.boxes[:, 5] / 2)
    ours = bev_corners(scene.boxes)  # (N, 4, 2) in the ego frame
    for k, o in enumerate(objs):
        theirs = envs.world_to_ego(env, o.polygon()[:4])
        # same corner set (order may differ after the reflection)
        d = np.linalg.norm(ours[k][:, None] - theirs[None], axis=-1)
        assert d.min(axis=1).max() < 1e-9


def test_scene_boxes_on_bare_highway_env():
    env = gym.make("highway-fast-v0", config={"vehicles_count": 5})
    env.reset(seed=0)
    scene = envs.scene_boxes(env)
    assert scene.boxes.shape == (5, 7) and scene.occluders.shape == (0, 7)
    np.testing.assert_allclose(scene.boxes[:, 3:6], [[5.0, 2.0, 1.5]] * 5)


# ----------------------------------------------------------------------------------------------- vehicles
def test_vehicle_mix_sizes_per_instance():
    env = make(FAST, vehicles_count=40)
    env.reset(seed=5)
    u = env.unwrapped
    others = [v for v in u.road.vehicles if v is not u.vehicle]
    classes = [simvis_class(v) for v in others]
    assert {"car", "truck"} <= set(classes)  # 40 draws at 75 % / 15 %
    for v in others:
        poly = v.polygon()[:4]
        assert np.linalg.norm(poly[2] - poly[1]) == pytest.approx(v.LENGTH)  # collisions use the real footprint
        assert v.diagonal == pytest.approx(np.hypot(v.LENGTH, v.WIDTH))
        if simvis_class(v) == "truck":
            assert (v.LENGTH, v.WIDTH, simvis_height(v)) == (12.0, 2.5, 3.8)
        elif simvis_class(v) == "car":
            assert 4.2 <= v.LENGTH <= 5.0 and 1.8 <= v.WIDTH <= 2.0 and 1.4 <= simvis_height(v) <= 1.7
    assert Vehicle.LENGTH == 5.0 and Vehicle.WIDTH == 2.0  # class constants untouched


def test_default_mix_sampler_shares_and_ranges():
    from envs.vehicles import DEFAULT_VEHICLE_MIX, parse_vehicle_mix, sample_sizes

    mix = parse_vehicle_mix(DEFAULT_VEHICLE_MIX)
    rng = np.random.default_rng(0)
    draws = [sample_sizes(mix, rng) for _ in range(4000)]
    names = np.array([d[0] for d in draws])
    for name, p in (("car", 0.75), ("truck", 0.15), ("motorcycle", 0.10)):
        sigma = np.sqrt(p * (1 - p) / len(draws))
        assert abs((names == name).mean() - p) < 4 * sigma, name
    cars = np.array([d[1:] for d in draws if d[0] == "car"])
    assert cars.min(0) == pytest.approx([4.2, 1.8, 1.4], abs=0.01)
    assert cars.max(0) == pytest.approx([5.0, 2.0, 1.7], abs=0.01)
    assert {d[1:] for d in draws if d[0] == "motorcycle"} == {(2.2, 0.8, 1.5)}


def test_vehicle_mix_shares():
    env = make(FAST, vehicles_count=60, vehicle_mix={
        "car": {"share": 1, "length": 4.5, "width": 1.8, "height": 1.5},
        "van": {"share": 1, "length": [5.5, 6.0], "width": 2.1, "height": [2.2, 2.6]},
    })
    counts = {"car": 0, "van": 0}
    for seed in range(3):
        env.reset(seed=seed)
        for v in env.unwrapped.road.vehicles[1:]:
            counts[simvis_class(v)] += 1
    share = counts["van"] / sum(counts.values())
    assert 0.35 < share < 0.65  # 180 draws at p = 0.5: 4 sigma band


def test_length_aware_gap_counts_real_lengths():
    env = make(FAST, vehicles_count=0)
    env.reset(seed=0)
    road = env.unwrapped.road
    lane = road.network.get_lane(("0", "1", 2))
    car = LengthAwareIDMVehicle(road, lane.position(100, 0), 0.0, 20.0)
    front_car = LengthAwareIDMVehicle(road, lane.position(130, 0), 0.0, 20.0)
    truck = LengthAwareIDMVehicle(road, lane.position(130, 0), 0.0, 20.0)
    set_size(car, 5.0, 2.0, 1.5, "car")
    set_size(front_car, 5.0, 2.0, 1.5, "car")
    set_size(truck, 12.0, 2.5, 3.8, "truck")
    plain = IDMVehicle(road, lane.position(100, 0), 0.0, 20.0)
    # 5 m pair: exactly highway-env's IDM
    assert car.desired_gap(car, front_car) == plain.desired_gap(car, front_car)
    assert car.desired_gap(car, truck) - car.desired_gap(car, front_car) == pytest.approx((12.0 - 5.0) / 2)


def test_car_stops_behind_truck_with_the_jam_gap():
    env = make(FAST, vehicles_count=0)
    env.reset(seed=0)
    road = env.unwrapped.road
    lane = road.network.get_lane(("0", "1", 2))
    truck = LengthAwareIDMVehicle(road, lane.position(300, 0), 0.0, 0.0, target_speed=0.0)
    car = LengthAwareIDMVehicle(road, lane.position(240, 0), 0.0, 15.0, target_speed=15.0)
    for v, size in ((truck, (12.0, 2.5, 3.8, "truck")), (car, (4.6, 1.9, 1.5, "car"))):
        v.enable_lane_change = False
        set_size(v, *size)
    road.vehicles += [truck, car]
    for _ in range(15 * 30):
        truck.act(), car.act()
        truck.step(1 / 15), car.step(1 / 15)
    bumper_gap = (truck.position[0] - car.position[0]) - (truck.LENGTH + car.LENGTH) / 2
    jam = IDMVehicle.DISTANCE_WANTED - Vehicle.LENGTH  # 5 m
    assert not car.crashed and abs(car.speed) < 0.5
    assert jam - 1.0 < bumper_gap < jam + 1.0  # plain IDM would stop at 10 - 8.3 = 1.7 m


# ----------------------------------------------------------------------------------------------- features
@pytest.mark.parametrize("feature", ["on", "constant", "off"])
def test_visibility_feature_modes(feature):
    env = make(FAST, vehicles_count=15, visibility_feature=feature, perception="oracle")
    obs, _ = env.reset(seed=2)
    base = len(env.unwrapped.observation_type.features)
    assert env.observation_space.shape == (5, base + (feature != "off"))
    for _ in range(3):
        obs, _, _, _, info = env.step(IDLE)
        assert env.observation_space.contains(obs)
        if feature == "off":
            continue
        col, presence = obs[:, -1], obs[:, 0]
        assert col[0] == 1.0
        if feature == "constant":
            np.testing.assert_array_equal(col, presence)
        else:
            v = info["vehicles"]
            for r, vis in zip(v["obs_row"], v["visibility"]):
                if r > 0:
                    assert col[r] == pytest.approx(vis, abs=1e-6)
            assert (col[presence == 0] == 0).all()


def test_oracle_without_mix_equals_bare_highway_env():
    """With 5 x 2 m cars, oracle perception and no feature, the observation is highway-env's, bit for bit."""
    cfg = {"vehicles_count": 12}
    sim = make(FAST, vehicle_mix=None, perception="oracle", visibility_feature="off", **cfg)
    bare = gym.make("highway-fast-v0", config=cfg)
    o1, _ = sim.reset(seed=7)
    o2, _ = bare.reset(seed=7)
    np.testing.assert_array_equal(o1, o2)
    for a in [FASTER, IDLE, 0, IDLE, 2, FASTER]:
        o1, r1, t1, _, _ = sim.step(a)
        o2, r2, t2, _, _ = bare.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert (r1, t1) == (r2, t2)


def test_size_features():
    env, (truck, car) = scripted_scene("oracle", observation={"features": ["presence", "x", "length", "width",
                                                                           "height"]})
    obs, *_ = env.step(IDLE)
    np.testing.assert_allclose(obs[0, 2:5], [5.0, 2.0, 1.5])  # the ego
    np.testing.assert_allclose(obs[1, 2:5], [12.0, 2.5, 3.8], rtol=1e-6)
    np.testing.assert_allclose(obs[2, 2:5], [4.5, 1.8, 1.5], rtol=1e-6)


def test_vehicles_count_one_is_ego_only():
    env = make(FAST, vehicles_count=10, observation={"vehicles_count": 1})
    obs, _ = env.reset(seed=0)
    assert obs.shape == (1, 6) == env.observation_space.shape


def test_obstacle_rows_have_no_nan():
    env = make("simvis/merge-v0", observation={"features": ["presence", "x", "y", "heading", "lat_off"],
                                                "vehicles_count": 8})
    env.reset(seed=0)
    for _ in range(6):
        obs, *_ = env.step(IDLE)
        assert np.isfinite(obs).all()


# ----------------------------------------------------------------------------------------------- reproducibility
def rollout(env, seed, n=6):
    obs, info = env.reset(seed=seed)
    out = [obs]
    vis = [info["vehicles"]["visibility"]]
    n_actions = env.action_space.n
    for a in [FASTER, IDLE, 2, 0, IDLE, FASTER][:n]:
        obs, r, term, trunc, info = env.step(a % n_actions)
        out.append(obs)
        vis.append(info["vehicles"]["visibility"])
        if term or trunc:
            break
    return out, vis


@pytest.mark.parametrize("env_id", [FAST, "simvis/intersection-v0"])
def test_reset_seed_reproduces_episode(env_id):
    cfg = {"vehicles_count": 12} if env_id == FAST else {"initial_vehicle_count": 6}
    a, b = make(env_id, **cfg), make(env_id, **cfg)
    oa, va = rollout(a, 11)
    a.reset(seed=99)
    a.step(IDLE)  # perturb the state in between
    ob, vb = rollout(a, 11)
    oc, vc = rollout(b, 11)
    for x, y, z in zip(oa, ob, oc):
        np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(x, z)
    for x, y in zip(va, vc):
        np.testing.assert_array_equal(x, y)
    od, _ = rollout(b, 12)
    assert any(not np.array_equal(x, y) for x, y in zip(oa, od))


def test_same_seed_same_traffic_as_bare_env():
    """simvis's own RNG never touches highway-env's: the ego's start is the bare env's for the same seed."""
    sim = make(FAST, vehicles_count=10)
    bare = gym.make("highway-fast-v0", config={"vehicles_count": 10})
    sim.reset(seed=4)
    bare.reset(seed=4)
    np.testing.assert_array_equal(sim.unwrapped.vehicle.position, bare.unwrapped.vehicle.position)
    s = [v.position for v in sim.unwrapped.road.vehicles]
    b = [v.position for v in bare.unwrapped.road.vehicles]
    np.testing.assert_array_equal(s[0], b[0])


# ----------------------------------------------------------------------------------------------- crash
def test_crash_step_raises_nothing_and_names_the_partner():
    env = make(FAST, vehicles_count=0)
    env.reset(seed=0)
    u = env.unwrapped
    ego = u.vehicle
    lane = u.road.network.get_lane(ego.lane_index)
    s0 = lane.local_coordinates(ego.position)[0]
    truck = LengthAwareIDMVehicle(u.road, lane.position(s0 + 3.0, 0), lane.heading_at(s0), 0.0, target_speed=0.0)
    set_size(truck, 12.0, 2.5, 3.8, "truck")  # its box contains the ego's sensor
    u.road.vehicles.append(truck)
    u.simvis_refresh()
    obs, reward, terminated, truncated, info = env.step(FASTER)
    assert terminated and info["crashed"]
    assert np.isfinite(obs).all()
    assert info["collision_id"] == simvis_id(truck)
    v = info["vehicles"]
    assert v["visibility"][list(v["id"]).index(simvis_id(truck))] == 1.0


def test_random_crashes_raise_nothing():
    env = make(FAST, vehicles_count=25, vehicles_density=2.0)
    crashed = 0
    for seed in range(3):
        env.reset(seed=seed)
        for _ in range(12):
            obs, _, term, trunc, info = env.step(env.action_space.sample())
            assert np.isfinite(obs).all()
            if term:
                crashed += 1
                assert isinstance(info["collision_id"], int) and isinstance(info["collision_hidden"], bool)
                break
    assert crashed >= 1


# ----------------------------------------------------------------------------------------------- occluders
def test_intersection_buildings_block_sight():
    env = make("simvis/intersection-v0")
    env.reset(seed=0)
    scene = envs.scene_boxes(env)
    assert scene.occluders.shape == (4, 7)
    np.testing.assert_allclose(scene.occluders[:, 5], 10.0)
    assert not any(c == "building" for c in scene.classes)  # not tracked
    bare = make("simvis/intersection-v0", occluders=None)
    assert envs.scene_boxes(bare.unwrapped).occluders.shape == (0, 7)


def test_buildings_reduce_visibility_at_intersection():
    with_b, without = [], []
    for occ, acc in ((None, without), ({"buildings": True}, with_b)):
        env = make("simvis/intersection-v0", occluders=occ)
        for seed in range(3):
            _, info = env.reset(seed=seed)
            acc.extend(info["vehicles"]["visibility"].tolist())
    assert len(with_b) == len(without)
    assert np.mean(with_b) < np.mean(without)
    assert (np.array(with_b) <= np.array(without) + 1e-9).all()  # an extra occluder never raises visibility


def test_parked_trucks_on_shoulder():
    env = make(FAST, vehicles_count=5, occluders={"parked_truck_spacing": 40.0})
    env.reset(seed=0)
    u = env.unwrapped
    occ = u.static_occluders
    assert len(occ) > 10
    lanes = u.config["lanes_count"]
    # off the road: beyond the rightmost lane's edge, never touching a lane
    assert (occ[:, 1] - occ[:, 4] / 2 > (lanes - 1) * 4 + 2).all()
    scene = envs.scene_boxes(env)
    assert (scene.occluders[:, 1] < 0).all()  # on the ego's right
    assert scene.boxes.shape[0] == 5  # not tracked
    env2 = make("simvis/merge-v0", occluders={"parked_truck_spacing": 50.0})
    env2.reset(seed=0)
    assert (env2.unwrapped.static_occluders[:, 1] < -2).all()  # merge: left shoulder


def test_user_occluder_box():
    env = make(FAST, vehicles_count=0, occluders={"boxes": [[50.0, -10.0, 2.0, 4.0, 4.0, 4.0, 0.0]]})
    env.reset(seed=0)
    assert env.unwrapped.static_occluders.shape == (1, 7)


# ----------------------------------------------------------------------------------------------- perception plug-in
def test_custom_perception_mode():
    seen = {}

    def nothing(ctx):
        seen["config"] = dict(ctx.config)
        seen["n"] = len(ctx.scene.boxes)
        return Perception(listed=np.zeros(len(ctx.scene.boxes), dtype=bool))

    register_perception("test-nothing", nothing, defaults={"threshold": 0.5})
    try:
        env = make(FAST, vehicles_count=6, perception="test-nothing", perception_config={"threshold": 0.7})
        obs, info = env.reset(seed=0)
        assert seen["config"] == {"threshold": 0.7} and seen["n"] == 6
        np.testing.assert_array_equal(obs[1:], 0.0)
        assert info["vehicles"]["hidden"].all()
        with pytest.raises(ValueError, match="'perception_config'.*'thr'"):
            make(FAST, perception="test-nothing", perception_config={"thr": 1})
        with pytest.raises(ValueError, match="already registered"):
            register_perception("test-nothing", nothing)
    finally:
        unregister_perception("test-nothing")
    assert "test-nothing" not in envs.available_perceptions()


def test_custom_perception_bad_answer_is_named():
    register_perception("test-bad", lambda ctx: Perception(listed=np.ones(3, dtype=bool)))
    try:
        with pytest.raises(ValueError, match="test-bad.*'listed' has shape"):
            make(FAST, vehicles_count=6, perception="test-bad")
    finally:
        unregister_perception("test-bad")


def test_custom_perception_visibility_goes_to_the_column():
    register_perception("test-half", lambda ctx: Perception(
        listed=np.ones(len(ctx.scene.boxes), dtype=bool), visibility=np.full(len(ctx.scene.boxes), 0.5)))
    try:
        env = make(FAST, vehicles_count=6, perception="test-half")
        obs, _ = env.reset(seed=0)
        np.testing.assert_array_equal(obs[1:, -1][obs[1:, 0] == 1], 0.5)
    finally:
        unregister_perception("test-half")


# ----------------------------------------------------------------------------------------------- info
def test_info_lists_every_vehicle_within_range():
    env = make(FAST, vehicles_count=15, perception_range=80.0)
    env.reset(seed=1)
    for _ in range(3):
        obs, _, _, _, info = env.step(IDLE)
    v = info["vehicles"]
    scene = envs.scene_boxes(env)
    d = np.hypot(scene.boxes[:, 0], scene.boxes[:, 1])
    assert sorted(v["id"].tolist()) == sorted(scene.ids[d <= 80.0].tolist())
    n = len(v["id"])
    for key in ("class", "visibility", "hidden", "obs_row", "x", "y", "vx", "vy", "speed", "lane", "length"):
        assert len(v[key]) == n, key
    np.testing.assert_array_equal(v["hidden"], v["visibility"] < 0.1)
    assert ((v["visibility"] >= 0) & (v["visibility"] <= 1)).all()
    assert (v["distance"] <= 80.0).all()
    # hidden ones have no row; a listed vehicle's obs x (relative, normalised by 200 m) matches its position
    assert (v["obs_row"][v["hidden"]] == -1).all()
    u = env.unwrapped
    for k in np.flatnonzero(v["obs_row"] > 0):
        obj = u.simvis_state().objects[list(u.simvis_state().scene.ids).index(v["id"][k])]
        assert obs[v["obs_row"][k], 1] == pytest.approx((obj.position[0] - u.vehicle.position[0]) / 200, abs=1e-5)
    assert info["ego"]["lane"] == u.vehicle.lane_index[2]


# ----------------------------------------------------------------------------------------------- isolation
def test_intersection_does_not_change_later_highway_envs():
    names = list(INTERSECTION_IDM)
    before = {c: {k: getattr(c, k) for k in names} for c in (IDMVehicle, LengthAwareIDMVehicle)}

    def highway_run():
        env = make(FAST, vehicles_count=10)
        obs, _ = rollout(env, 3)
        return obs

    first = highway_run()
    inter = make("simvis/intersection-v0", initial_vehicle_count=6)
    inter.reset(seed=0)
    for _ in range(3):
        inter.step(IDLE)
    idm = [v for v in inter.unwrapped.road.vehicles if isinstance(v, IDMVehicle)]
    assert idm and all(v.DISTANCE_WANTED == 7.0 and v.COMFORT_ACC_MIN == -3.0 for v in idm)
    after = {c: {k: getattr(c, k) for k in names} for c in (IDMVehicle, LengthAwareIDMVehicle)}
    assert after == before
    for x, y in zip(first, highway_run()):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("blind", [False, True])
def test_collision_hidden_tells_whether_the_partner_was_seen(blind):
    register_perception("test-blind", lambda ctx: Perception(listed=np.zeros(len(ctx.scene.boxes), dtype=bool)),
                        overwrite=True)
    try:
        env = make(FAST, vehicles_count=0, perception="test-blind" if blind else "occluded")
        env.reset(seed=0)
        u = env.unwrapped
        ego = u.vehicle
        lane = u.road.network.get_lane(ego.lane_index)
        s0 = lane.local_coordinates(ego.position)[0]
        truck = LengthAwareIDMVehicle(u.road, lane.position(s0 + 40.0, 0), lane.heading_at(s0), 0.0, target_speed=0.0)
        set_size(truck, 12.0, 2.5, 3.8, "truck")
        u.road.vehicles.append(truck)
        u.simvis_refresh()
        _, _, term, _, info = env.step(IDLE)  # 40 m ahead, stopped: not yet hit
        assert not term and info["collision_id"] == -1
        assert info["vehicles"]["hidden"].tolist() == [blind]
        for _ in range(3):
            _, _, term, _, info = env.step(IDLE)
            if term:
                break
        assert term
        assert info["collision_id"] == simvis_id(truck)
        assert info["collision_hidden"] is blind
    finally:
        unregister_perception("test-blind")
