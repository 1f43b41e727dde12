"""simvis's facts about highway-env's road objects live in a side table keyed by the object, not on the object."""

from __future__ import annotations

import gc

import gymnasium as gym
from highway_env.vehicle.kinematics import Vehicle

import envs  # noqa: F401
from envs import vehicles
from envs.vehicles import set_size, simvis_class, simvis_height, simvis_id


def test_no_attribute_is_stamped_onto_road_objects():
    env = gym.make("simvis/merge-v0")
    env.reset(seed=1)
    env.step(1)
    u = env.unwrapped
    objs = list(u.road.vehicles) + list(u.road.objects)
    assert objs and all(not any(k.startswith("simvis_") for k in vars(o)) for o in objs)
    ids = [simvis_id(o) for o in objs]
    assert simvis_id(u.vehicle) == 0 and len(set(ids)) == len(ids) and None not in ids
    assert simvis_class(u.vehicle) == "car" and simvis_height(u.vehicle) == vehicles.DEFAULT_HEIGHT


def test_a_freed_vehicle_leaves_the_table_and_a_hand_sized_one_keeps_its_size():
    env = gym.make("simvis/highway-fast-v0", config={"vehicles_count": 3})
    env.reset(seed=0)
    u = env.unwrapped
    lane = u.road.network.get_lane(u.vehicle.lane_index)
    v = Vehicle(u.road, lane.position(80.0, 0.0), lane.heading_at(80.0), 20.0)
    set_size(v, 6.0, 2.1, 3.0, "van")
    assert simvis_id(v) is None and simvis_class(v) == "van"  # sized, not adopted yet
    u.road.vehicles.append(v)
    u.simvis_refresh()
    assert simvis_id(v) > 0 and (simvis_class(v), simvis_height(v)) == ("van", 3.0)  # adopted, size kept
    gc.collect()  # objects of earlier envs of this process leave first
    n = len(vehicles._TAGS)
    u.road.vehicles.remove(v)
    del v
    u._simvis_cache = None  # the cached state of this step still holds it
    gc.collect()
    assert len(vehicles._TAGS) == n - 1
