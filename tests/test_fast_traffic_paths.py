"""Per-function equality of the newer fast-traffic paths (envs.fast_traffic) with what they replace.

The reference is numpy's ``np.clip`` itself (bit for bit, type included) and highway-env's own vehicle code run
without the fast path on the same recorded states.
"""

from __future__ import annotations

import copy
import itertools

import gymnasium as gym
import numpy as np
import pytest
from highway_env.vehicle import behavior as hw_behavior
from highway_env.vehicle import controller as hw_controller

import envs  # noqa: F401  (registers the ids)
from envs.fast_traffic import scalar_clip, scalar_clips

SPECIAL = [0.0, -0.0, 1.0, -1.0, 0.5, -0.5, 1e-300, -1e-300, 5e-324, np.inf, -np.inf, np.nan, 3.0, -7.25, 1e308]


def _same(a, b) -> bool:
    """Bitwise equal and of the same type (NaN payloads included)."""
    return type(a) is type(b) and np.asarray(a).tobytes() == np.asarray(b).tobytes()


def test_scalar_clip_is_np_clip_bit_for_bit():
    rng = np.random.default_rng(0)
    bounds = SPECIAL + [0, 1, -1, np.int64(3), np.float64(-2.5)]
    cases = [(x, lo, hi) for a in SPECIAL for x in (float(a), np.float64(a)) for lo, hi in itertools.product(bounds, repeat=2)]
    cases += [(float(a), lo, hi) for a in rng.normal(scale=3.0, size=300) for lo, hi in ((-1, 1), (0.0, 2.5), (-2.0, -1.0))]
    for x, lo, hi in cases:
        assert _same(scalar_clip(x, lo, hi), np.clip(x, lo, hi)), (x, lo, hi)
    assert len(cases) > 10_000


@pytest.mark.parametrize("args", [(np.array([2.0, -3.0, np.nan]), -1, 1), (3, 0, 2), (np.float32(2.5), 0.0, 1.0),
                                  (2.5, None, 1.0), (True, 0, 1)])
def test_scalar_clip_passes_everything_else_to_np_clip(args):
    out, ref = scalar_clip(*args), np.clip(*args)
    assert type(out) is type(ref)
    np.testing.assert_array_equal(out, ref)


def test_scalar_clips_swaps_only_inside_and_restores_on_error():
    assert hw_behavior.np is np and hw_controller.np is np
    with pytest.raises(RuntimeError):
        with scalar_clips():
            assert hw_behavior.np.clip is scalar_clip and hw_controller.np.clip is scalar_clip
            assert hw_behavior.np.cos is np.cos and hw_behavior.np.linalg is np.linalg
            with scalar_clips():  # re-entrant
                pass
            assert hw_controller.np.clip is scalar_clip
            raise RuntimeError
    assert hw_behavior.np is np and hw_controller.np is np


@pytest.mark.parametrize("env_id", ["simvis/left-turn-v0", "simvis/occluded-merge-v0", "simvis/intersection-fast-v0"])
def test_vehicle_decisions_with_scalar_clips_are_highway_envs(env_id):
    check_decisions_with_scalar_clips(env_id)


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["simvis/cutout-v0", "simvis/highway-fast-v0", "simvis/merge-v0"])
def test_vehicle_decisions_with_scalar_clips_are_highway_envs_highways(env_id):
    check_decisions_with_scalar_clips(env_id)


def check_decisions_with_scalar_clips(env_id: str) -> None:
    """On states recorded from a key-off episode: every vehicle's ``act`` (IDM, MOBIL, steering) gives bitwise the
    same action and lane decisions with the fast clips as with numpy's (2 states, up to 6 vehicles each: each is
    deep-copied with its road, so that its neighbours are its own road's)."""
    env = gym.make(env_id, config={"fast_traffic": False, "perception": "oracle"}).unwrapped
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(2):
        for v in env.road.vehicles[:6]:
            a, b = copy.deepcopy(v), copy.deepcopy(v)
            a.act()
            with scalar_clips():
                b.act()
            assert a.action.keys() == b.action.keys()
            for k in a.action:
                assert _same(a.action[k], b.action[k]), (env_id, k, a.action[k], b.action[k])
            assert getattr(a, "target_lane_index", None) == getattr(b, "target_lane_index", None)
            checked += 1
        _, _, term, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
        if term or trunc:
            break
    assert checked > 0


def test_the_road_is_fast_from_its_creation_so_the_reset_warm_up_runs_fast():
    """The env's ``road`` setter installs the fast paths (key on) as a scenario's ``_make_road`` assigns it, before
    ``_make_vehicles`` simulates the junction's spawned traffic; key off leaves highway-env's classes."""
    from highway_env.road.road import Road, RoadNetwork

    from envs.fast_traffic import FastRoad, FastRoadNetwork

    on = gym.make("simvis/left-turn-v0").unwrapped
    for fast, road_cls, net_cls in ((False, Road, RoadNetwork), (True, FastRoad, FastRoadNetwork)):
        on.config["fast_traffic"] = fast
        on.road = Road(network=RoadNetwork.straight_road_network(lanes=2))
        assert type(on.road) is road_cls and type(on.road.network) is net_cls
    seen = []
    make_vehicles = type(on)._make_vehicles

    def spy(self, *args, **kwargs):
        seen.append(type(self.road).__name__)
        return make_vehicles(self, *args, **kwargs)

    type(on)._make_vehicles = spy
    try:
        on.reset(seed=0)
    finally:
        type(on)._make_vehicles = make_vehicles
    assert seen == ["FastRegulatedRoad"]
