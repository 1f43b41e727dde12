"""Road visibility (envs.road_visibility): hand-built scenes with analytic answers, occupancy, range, the 2D
ablation, what the ego knows (a missed vehicle occludes nothing), the env hooks and the observation option."""

from __future__ import annotations

from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from highway_env.road.lane import StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.kinematics import Vehicle
from scenes import ego_alone, put_vehicle

import envs  # noqa: F401  (registers the ids)
import simvis
from envs.perception import Perception, register_perception, unregister_perception
from envs.road_visibility import (
    LaneVisibility,
    RoadVisibility,
    env_road_visibility,
    merge_stretches,
    probe_reference,
    road_visibility,
)
from envs.scene import sensor_origin

SENSOR = np.array([0.0, 0.0, 1.8])
CAR = (4.2, 1.8, 1.4)
TRUCK = (12.0, 2.5, 3.8)


def straight_scene(length: float = 200.0):
    """One straight lane along world x from 0; the ego at x = 0 on it, heading along it (ego frame = world)."""
    net = RoadNetwork()
    net.add_lane("a", "b", StraightLane([0.0, 0.0], [length, 0.0]))
    road = Road(network=net)
    ego = Vehicle(road, [0.0, 0.0], 0.0, 0.0)
    road.vehicles.append(ego)
    env = SimpleNamespace(vehicle=ego, road=road)
    env.unwrapped = env
    return env


def rv_of(env, occluders=(), perceived=(), size=CAR, spacing=5.0, reach=200.0, shadow="3d", threshold=0.1):
    return road_visibility(
        env, perceived_boxes=np.asarray(perceived, dtype=float).reshape(-1, 7),
        static_occluders=np.asarray(occluders, dtype=float).reshape(-1, 7), origin=SENSOR,
        perception_range=reach, spacing=spacing, probe_size=size, probe_class="test", threshold=threshold,
        shadow=shadow,
    )


#: A 2 m barrier across the lane 20 m ahead (x 19.75..20.25, 12 m wide): above the 1.8 m sensor, below a truck.
BARRIER = [20.0, 0.0, 1.0, 0.5, 12.0, 2.0, 0.0]


def test_empty_road_every_probe_visible_and_the_ego_is_no_occluder():
    lv = rv_of(straight_scene()).lanes[0]
    np.testing.assert_array_equal(lv.s, np.arange(40) * 5.0 + 2.5)
    free = ~lv.occupied
    assert lv.occupied[0] and free[1:].all()  # the probe at s = 2.5 overlaps the ego (x in [-2.5, 2.5])
    assert (lv.visibility[free] == 1.0).all()  # the ego's own body (1.5 m under the sensor) hides nothing
    assert not lv.hidden.any() and lv.stretches == ()


def test_probe_behind_a_wall_is_hidden_and_in_front_visible():
    wall = [20.0, 0.0, 2.5, 0.5, 12.0, 5.0, 0.0]
    lv = rv_of(straight_scene(), occluders=[wall]).lanes[0]
    front = lv.s + 0.5 * CAR[0] < 19.75
    behind = lv.s - 0.5 * CAR[0] > 20.25
    assert (lv.visibility[front & ~lv.occupied] == 1.0).all()
    assert (lv.visibility[behind] == 0.0).all() and lv.hidden[behind].all()
    # the stretch starts half a spacing before the first hidden probe and runs to the lane's end
    first = lv.s[lv.hidden][0]
    assert lv.stretches == ((first - 2.5, 200.0),)
    assert first <= 22.5  # the probe centred at 22.5 reaches back to 20.4 m: wholly behind the wall


def test_low_barrier_hides_a_car_but_not_a_truck_and_2d_hides_both():
    env = straight_scene()
    car3, car2 = (rv_of(env, [BARRIER], size=CAR, shadow=sh).lanes[0] for sh in ("3d", "2d"))
    truck3, truck2 = (rv_of(env, [BARRIER], size=TRUCK, shadow=sh).lanes[0] for sh in ("3d", "2d"))
    behind = car3.s - 0.5 * TRUCK[0] > 21.0
    assert (car3.visibility[behind] == 0.0).all()
    # a truck is 3.8 m high: over a 2 m barrier the 1.8 m sensor sees its upper part (less of it farther back,
    # where the grazing ray over the barrier is higher)
    near = behind & (car3.s < 100.0)  # (at 200 m the grazing ray is at 3.8 m: the truck is hidden there too)
    assert (truck3.visibility[near] > 0.1).all() and not truck3.hidden[near].any()
    assert np.all(np.diff(truck3.visibility[behind]) < 0)
    # the 2D ablation: footprints of infinite height hide the truck too
    assert (truck2.visibility[behind] == 0.0).all() and truck2.hidden[behind].all()
    # and where height does not matter (the car: every sensor-to-probe ray stays below the barrier's top) 2D is 3D
    np.testing.assert_allclose(car2.visibility, car3.visibility, atol=1e-12, rtol=0)


def test_2d_equals_infinitely_tall_occluders_in_the_core():
    env = straight_scene()
    lv = rv_of(env, [BARRIER], size=TRUCK, shadow="2d").lanes[0]
    probes = np.array([[s, 0.0, TRUCK[2] / 2, *TRUCK, 0.0] for s in lv.s])
    tall = np.array([[20.0, 0.0, 500.0, 0.5, 12.0, 1000.0, 0.0]])
    ok = ~lv.occupied
    ref = simvis.probe_visibility(probes[ok], SENSOR, occluders=tall)
    np.testing.assert_allclose(lv.visibility[ok], ref, atol=1e-9, rtol=0)


def test_occupied_is_reported_apart_from_hidden():
    env = straight_scene()
    parked = [60.0, 0.0, 0.75, 4.5, 1.9, 1.5, 0.0]  # a perceived car on the lane
    lv = rv_of(env, perceived=[parked]).lanes[0]
    over = np.abs(lv.s - 60.0) < 0.5 * (4.5 + CAR[0])
    np.testing.assert_array_equal(lv.occupied[2:], over[2:])
    assert not lv.hidden[over].any()
    # a car-sized probe right behind a perceived car is hidden by it (the sensor sees over it only farther back)
    just_behind = np.flatnonzero(~over & (lv.s > 60.0))[0]
    assert lv.hidden[just_behind]
    # occupied probes are still scored, by the interpenetration rule of simvis.visibility
    k = np.flatnonzero(over)[0]
    probe = [[lv.s[k], 0.0, CAR[2] / 2, *CAR, 0.0]]
    np.testing.assert_allclose(lv.visibility[k], simvis.visibility(probe, SENSOR, occluders=[parked])[0], atol=1e-9)


def test_beyond_perception_range_is_hidden():
    lv = rv_of(straight_scene(), reach=50.0).lanes[0]
    far = lv.s - 0.5 * np.hypot(*CAR[:2]) > 50.0
    assert far.any() and (~lv.in_range == far).all()
    assert lv.hidden[far].all() and (lv.visibility[far] == 0.0).all()
    assert not lv.hidden[~far].any()


def test_stretches_merge_runs_and_extend_by_half_a_spacing():
    s = np.arange(6) * 2.0 + 1.0
    assert merge_stretches(s, np.array([0, 1, 1, 0, 0, 1], bool), 2.0, 12.0) == ((2.0, 6.0), (10.0, 12.0))
    assert merge_stretches(s, np.zeros(6, bool), 2.0, 12.0) == ()
    assert merge_stretches(s, np.ones(6, bool), 2.0, 12.0) == ((0.0, 12.0),)


def test_all_visible_and_lane_lookup():
    rv = rv_of(straight_scene(), occluders=[BARRIER])
    assert rv.lane(("a", "b", 0)) is rv.lanes[0] and rv.lane(("a", "b", 1)) is None
    c = rv.all_visible()
    assert c.constant and c.lanes[0].stretches == () and (c.lanes[0].visibility == 1).all()
    np.testing.assert_array_equal(c.lanes[0].occupied, rv.lanes[0].occupied)
    assert rv == rv_of(straight_scene(), occluders=[BARRIER]) and rv != c


def test_probe_reference_default_is_the_smallest_spawnable_class():
    mix = {"car": {"share": 1, "length": [4, 5], "width": 2, "height": 1.5},
           "moto": {"share": 0, "length": 2, "width": 0.8, "height": 1.4}}
    assert probe_reference({"vehicle_mix": mix, "road_visibility_class": None}) == ("car", (4.0, 2.0, 1.5))
    assert probe_reference({"vehicle_mix": None, "road_visibility_class": None}) == ("car", (5.0, 2.0, 1.5))
    assert probe_reference({"vehicle_mix": mix, "road_visibility_class": "truck"}) == ("truck", TRUCK)
    with pytest.raises(ValueError, match="road_visibility_class.*'bus'"):
        probe_reference({"vehicle_mix": mix, "road_visibility_class": "bus"})


# ------------------------------------------------------------------------------------------------ the env


def _env_with_truck_ahead(perception: str):
    """highway-fast with one lane, the ego, and a truck 20 m ahead of it on the lane (the rest removed)."""
    env = gym.make("simvis/highway-fast-v0", config={"lanes_count": 1, "vehicles_count": 1, "perception": perception,
                                                     "road_visibility": True})
    u, lane, s0 = ego_alone(env)
    put_vehicle(u, lane, s0 + 20.0, TRUCK, "truck")
    u.simvis_refresh()
    return env, lane, s0


@pytest.fixture
def list_nothing():
    register_perception("test-nothing", lambda ctx: Perception(listed=np.zeros(len(ctx.scene.boxes), bool)))
    yield "test-nothing"
    unregister_perception("test-nothing")


def test_a_missed_vehicle_occludes_nothing(list_nothing):
    seen, lane, s0 = _env_with_truck_ahead("oracle")
    missed, _, _ = _env_with_truck_ahead(list_nothing)
    a, b = (e.unwrapped.road_visibility().lane(e.unwrapped.vehicle.lane_index) for e in (seen, missed))
    behind = (a.s > s0 + 30.0) & (a.s < s0 + 60.0)
    assert a.hidden[behind].all() and (a.visibility[behind] == 0).all()  # the perceived truck hides the road
    assert not b.hidden[behind].any() and (b.visibility[behind] == 1).all()  # the missed one hides nothing
    over = np.abs(a.s - (s0 + 20.0)) < 0.5 * (TRUCK[0] + 2.2)
    assert a.occupied[over].all() and not b.occupied[over].any()


def test_env_hook_info_and_calibrated_use_the_perceived_boxes():
    env = gym.make("simvis/intersection-fast-v0", config={"perception": "calibrated", "road_visibility": True})
    _, info = env.reset(seed=3)
    for _ in range(3):
        _, _, _, _, info = env.step(1)
    u = env.unwrapped
    rv = u.road_visibility()
    assert info["road_visibility"] is rv and env_road_visibility(env) is rv  # once per step
    st = u.simvis_state()
    ref = road_visibility(u, perceived_boxes=st.perceived_boxes[st.listed], static_occluders=st.scene.occluders,
                          origin=sensor_origin(u), perception_range=200.0, spacing=5.0,
                          probe_size=(2.2, 0.8, 1.5), probe_class="motorcycle", threshold=0.1)
    assert rv == ref
    assert rv.probe_class == "motorcycle" and rv.threshold == 0.1
    assert {lv.lane_index for lv in rv.lanes} == {
        (a, b, i) for a, t in u.road.network.graph.items() for b, ls in t.items() for i in range(len(ls))}
    for lv in rv.lanes:
        assert np.all(lv.hidden == (~lv.occupied & ((lv.visibility < 0.1) | ~lv.in_range)))


def test_default_observation_is_unchanged_and_info_has_no_road_visibility():
    plain = gym.make("simvis/intersection-fast-v0")
    on = gym.make("simvis/intersection-fast-v0", config={"road_visibility": True})
    o1, i1 = plain.reset(seed=5)
    o2, i2 = on.reset(seed=5)
    np.testing.assert_array_equal(o1, o2)
    assert "road_visibility" not in i1 and "road_visibility" in i2
    assert plain.observation_space == on.observation_space


def test_observation_option_passes_check_env_and_reads_the_map():
    env = gym.make("simvis/intersection-fast-v0", config={"road_visibility_observation": True})
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=1)
    road = obs["road_visibility"]
    assert road.shape == (20, 4) and road.dtype == np.float32 and env.observation_space.contains(obs)
    rv = env.unwrapped.road_visibility()
    net = env.unwrapped.road.network
    lanes = [(a, b, i) for a, t in net.graph.items() for b, ls in t.items() for i in range(len(ls))]
    ego = env.unwrapped.vehicle.position
    n_hidden = 0
    for k, index in enumerate(lanes):
        lv = rv.lane(index)
        assert road[k, 0] == (lv is not None)
        if lv is None:
            continue
        # from the probes themselves: the nearest hidden probe's near edge (half a spacing) from the projection
        lane = net.get_lane(index)
        s_e = np.clip(lane.local_coordinates(ego)[0], 0, lane.length)
        h = lv.s[lv.hidden]
        down = np.clip(h[h + 2.5 > s_e] - 2.5 - s_e, 0, None).min(initial=200.0)
        up = np.clip(s_e - h[h - 2.5 < s_e] - 2.5, 0, None).min(initial=200.0)
        np.testing.assert_allclose(road[k, 2:], np.clip([down / 200.0, up / 200.0], 0, 1), atol=1e-6)
        n_hidden += len(h) > 0
    assert n_hidden >= 4  # the corner buildings hide parts of the cross roads
    const = gym.make("simvis/intersection-fast-v0", config={"road_visibility_observation": True,
                                                             "road_visibility_constant": True})
    oc, _ = const.reset(seed=1)
    assert (oc["road_visibility"][:, 2:][oc["road_visibility"][:, 0] == 1] == 1).all()
    np.testing.assert_array_equal(oc["kinematics"], obs["kinematics"])


def test_observation_option_in_a_vector_env():
    venv = gym.vector.SyncVectorEnv([lambda: gym.make("simvis/cutout-v0", config={
        "road_visibility_observation": True, "road_visibility": True}) for _ in range(2)])
    obs, info = venv.reset(seed=[0, 1])
    assert obs["road_visibility"].shape == (2, 20, 4)
    obs, *_, info = venv.step(venv.action_space.sample())
    assert venv.single_observation_space.contains({k: v[0] for k, v in obs.items()})
    assert all(isinstance(rv, RoadVisibility) for rv in info["road_visibility"])
    venv.close()


def test_bad_keys_are_refused_by_name():
    for cfg, key in (({"road_visibility_class": "bus"}, "road_visibility_class"),
                     ({"shadow": "flat"}, "shadow"),
                     ({"road_visibility_threshold": 2}, "road_visibility_threshold"),
                     ({"road_visibility_spacing": 0}, "road_visibility_spacing"),
                     ({"road_visibility": "yes"}, "road_visibility")):
        with pytest.raises(ValueError, match=key):
            gym.make("simvis/highway-fast-v0", config=cfg)
    with pytest.raises(ValueError, match="road_visibility_lanes.*20 lanes"):  # highway-env resets in __init__
        gym.make("simvis/intersection-fast-v0", config={"road_visibility_observation": True,
                                                        "road_visibility_lanes": 4})


def test_dataclass_equality_is_elementwise():
    mk = lambda v: LaneVisibility(("a", "b", 0), np.array([1.0]), np.array([v]), np.zeros(1, bool),  # noqa: E731
                                  np.zeros(1, bool), (), np.ones(1, bool))
    assert RoadVisibility((mk(0.5),), 0.1) == RoadVisibility((mk(0.5),), 0.1)
    assert RoadVisibility((mk(0.5),), 0.1) != RoadVisibility((mk(0.6),), 0.1)


def test_footprint_overlap_matches_shapely():
    import shapely

    from envs.road_visibility import footprints_overlap
    from simvis.boxes import bev_corners

    rng = np.random.default_rng(0)

    def boxes(n):
        return np.c_[rng.uniform(-10, 10, (n, 2)), np.zeros(n), rng.uniform(0.5, 6, (n, 2)), np.ones(n),
                     rng.uniform(-4, 4, n)]

    a, b = boxes(300), boxes(20)
    pa, pb = shapely.polygons(bev_corners(a)), shapely.polygons(bev_corners(b))
    ref = np.array([(shapely.area(shapely.intersection(p, pb)) > 1e-9).any() for p in pa])
    got = footprints_overlap(a, b)
    assert 0 < ref.sum() < len(a)
    np.testing.assert_array_equal(got, ref)


def test_stretches_of_many_lanes_at_once_equal_a_naive_scan():
    from envs.road_visibility import stretches_by_lane

    def naive(s, h, spacing, length):
        out, k = [], 0
        while k < len(h):
            if h[k]:
                j = k
                while j + 1 < len(h) and h[j + 1]:
                    j += 1
                out.append((max(s[k] - spacing / 2, 0.0), min(s[j] + spacing / 2, length)))
                k = j + 1
            else:
                k += 1
        return tuple(out)

    rng = np.random.default_rng(0)
    for _ in range(200):
        n_lanes = int(rng.integers(1, 6))
        counts, lengths = rng.integers(1, 12, n_lanes), rng.uniform(5, 60, n_lanes)
        ss = [np.sort(rng.uniform(0, length, c)) for c, length in zip(counts, lengths)]
        hs = [rng.random(c) < 0.5 for c in counts]
        got = stretches_by_lane(np.concatenate(ss), np.concatenate(hs), np.repeat(np.arange(n_lanes), counts),
                                 lengths, 3.0)
        assert got == [naive(s, h, 3.0, length) for s, h, length in zip(ss, hs, lengths)]


def test_hidden_stretches_are_drawn_on_a_world_surface():
    import pygame
    from highway_env.road.graphics import WorldSurface

    from envs.render import HIDDEN_ROAD_COLOR, draw_hidden_stretches

    env = gym.make("simvis/intersection-fast-v0")
    env.reset(seed=1)
    surf = WorldSurface((300, 300), 0, pygame.Surface((300, 300)))
    surf.move_display_window_to(np.array([0.0, 0.0]))  # the junction, whose cross roads the buildings hide
    draw_hidden_stretches(env.unwrapped, surf)
    frame = pygame.surfarray.array3d(surf)
    assert (frame == np.array(HIDDEN_ROAD_COLOR)).all(axis=-1).sum() > 500
    env.unwrapped.config["road_visibility_constant"] = True  # nothing hidden: nothing drawn
    surf.fill((0, 0, 0))
    draw_hidden_stretches(env.unwrapped, surf)
    assert not (pygame.surfarray.array3d(surf) == np.array(HIDDEN_ROAD_COLOR)).all(axis=-1).any()


@pytest.mark.slow
def test_render_draws_the_hidden_stretches(monkeypatch):
    from envs.render import HIDDEN_ROAD_COLOR

    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    env = gym.make("simvis/intersection-fast-v0", render_mode="rgb_array")
    env.reset(seed=1)
    for _ in range(3):  # until the cross road is on screen
        env.step(1)
    frame = env.render()
    drawn = (frame == np.array(HIDDEN_ROAD_COLOR, dtype=frame.dtype)).all(axis=-1)
    assert drawn.sum() > 1000  # the cross roads behind the corner buildings (the legend's swatch is 100)
    u = env.unwrapped
    u.config["road_visibility_constant"] = True  # nothing hidden: nothing drawn
    u.simvis_refresh()
    frame = env.render()
    assert (frame == np.array(HIDDEN_ROAD_COLOR, dtype=frame.dtype)).all(axis=-1).sum() == 100  # the legend only
    env.close()


def test_observation_wrapper_delegates_and_copies():
    import copy

    env = gym.make("simvis/cutout-v0", config={"road_visibility_observation": True})
    env.reset(seed=0)
    ot = env.unwrapped.observation_type
    assert ot.vehicles_count == 10 and ot.features == ot.kinematics.features  # the Kinematics attributes
    assert copy.deepcopy(ot).vehicles_count == 10


def test_demo_writes_one_frame_with_the_hidden_stretches(tmp_path, capsys):
    import imageio.v2 as imageio

    from agents.commands.demo import road_demo
    from envs.render import HIDDEN_ROAD_COLOR

    path = road_demo(tmp_path)
    assert path == tmp_path / "road_visibility.png" and path.stat().st_size > 10_000
    frame = imageio.imread(path)
    magenta = np.all(frame[..., :3] == HIDDEN_ROAD_COLOR, axis=-1)
    assert magenta.sum() > 2000  # hidden stretches drawn (the legend's swatch alone is 100 pixels)
    assert "hidden in" in capsys.readouterr().out
