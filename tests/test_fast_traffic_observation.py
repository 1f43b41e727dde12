"""The observation's feature path (``SimvisKinematicObservation._feature_dict``) against highway-env's ``to_dict``.

The observation reads only the features it lists from highway-env's vehicle properties instead of calling
``to_dict`` (twice per row, for the row and its origin). The reference is highway-env's own ``to_dict`` on the
same recorded states: every value bit for bit, and whole observations equal to the ones the old path (one
``to_dict`` per row) builds.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from highway_env.vehicle.kinematics import Vehicle

import envs  # noqa: F401  (registers the ids)
from envs.observation import _VEHICLE_DICT_KEYS, SimvisKinematicObservation

ALL_FEATURES = sorted(_VEHICLE_DICT_KEYS) + ["length", "width", "height"]


def _bits(x) -> bytes:
    return np.asarray(x, dtype=np.float64).tobytes()


class _ToDictObservation(SimvisKinematicObservation):
    """The old path: highway-env's whole ``to_dict`` for every row, and each row's state index looked up again
    (``state.row``) wherever it is read."""

    def _feature_dict(self, obj, origin=None, observe_intentions: bool = True) -> dict:
        return obj.to_dict(origin, observe_intentions=observe_intentions)

    def _perceived_dict(self, state, obj, origin, r=None) -> dict:
        return super()._perceived_dict(state, obj, origin)

    def _row(self, obj, d, state=None, r=None) -> list:
        return super()._row(obj, d, state)


def _states(env_id: str, steps: int, config: dict | None = None):
    env = gym.make(env_id, config=config or {})
    rng = np.random.default_rng(3)
    for seed in (0, 1):
        env.reset(seed=seed)
        for a in rng.integers(0, 5, size=steps):
            yield env.unwrapped
            _, _, term, trunc, _ = env.step(int(a) % env.action_space.n)
            if term or trunc:
                break


@pytest.mark.parametrize("env_id", ["simvis/cutout-v0", "simvis/left-turn-v0", "simvis/merge-v0"])
@pytest.mark.parametrize("intentions", [True, False])
def test_feature_dict_is_to_dict_bit_for_bit(env_id, intentions):
    checked = 0
    for u in _states(env_id, 4):
        obs = u.observation_type
        obs.features = list(ALL_FEATURES)
        ego = u.vehicle
        for o in u.road.vehicles + u.road.objects:
            for origin in (None, ego):
                ref = o.to_dict(origin, observe_intentions=intentions)
                got = obs._feature_dict(o, origin, intentions)
                for f in ALL_FEATURES:
                    assert (f in got) == (f in ref), (type(o).__name__, f)
                    if f in ref:
                        assert _bits(got[f]) == _bits(ref[f]), (env_id, type(o).__name__, f, got[f], ref[f])
                checked += type(o).to_dict is Vehicle.to_dict
    assert checked > 20


def test_feature_dict_reads_only_the_listed_features():
    u = next(_states("simvis/cutout-v0", 1))
    obs = u.observation_type
    obs.features = ["presence", "x", "vx"]
    other = next(v for v in u.road.vehicles if v is not u.vehicle)
    d = obs._feature_dict(other, u.vehicle)
    assert {"presence", "x", "vx"} <= set(d) and not set(d) & {"cos_d", "long_off", "heading"}
    ref = other.to_dict(u.vehicle)
    assert (d["x"], d["vx"]) == (ref["x"], ref["vx"]) and d["x"] != other.position[0]  # relative to the ego


@pytest.mark.parametrize(
    "env_id, config",
    [
        ("simvis/cutout-v0", {}),
        ("simvis/left-turn-v0", {}),
        ("simvis/occluded-merge-v0", {"perception": "calibrated"}),  # perceived poses replace the true ones
        ("simvis/highway-fast-v0", {"observation": {"type": "Kinematics", "features": ALL_FEATURES,
                                                    "observe_intentions": True, "vehicles_count": 8}}),
    ],
)
def test_observations_equal_the_to_dict_path(env_id, config):
    n = 0
    for u in _states(env_id, 5, config):
        fast = u.observation_type
        kin = fast.kinematics if hasattr(fast, "kinematics") else fast
        ref = _ToDictObservation.__new__(_ToDictObservation)
        ref.__dict__.update(kin.__dict__)
        a, b = kin.observe(), ref.observe()
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), env_id
        assert ref.last_row_index == kin.last_row_index
        # the rows and the visibility column as the state's own readers define them
        state = u.simvis_state()
        cand = u.road.close_objects_to(u.vehicle, u.PERCEPTION_DISTANCE, count=None, see_behind=kin.see_behind,
                                       sort=kin.order == "sorted", vehicles_only=not kin.include_obstacles)
        listed = [o for o in cand if state.is_listed(o)][: kin.vehicles_count - 1]
        assert kin.last_rows == listed
        if kin.visibility_feature == "on":
            assert a[1 : 1 + len(listed), -1].tolist() == np.float32([state.observed_visibility(o) for o in listed]).tolist()
        n += 1
    assert n >= 5
