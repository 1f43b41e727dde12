"""gymnasium's and stable-baselines3's env checkers on every simvis id and perception/feature mode,
and every error path of the config."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import envs

#: Small scenes so the checkers stay fast (highway-v0 at 50 vehicles is ~0.4 s per step).
SMALL = {
    "simvis/highway-v0": {"vehicles_count": 8},
    "simvis/highway-fast-v0": {"vehicles_count": 8},
    "simvis/merge-v0": {},
    "simvis/intersection-v0": {"initial_vehicle_count": 5},
}
MODES = [
    {"perception": "oracle", "visibility_feature": "off"},
    {"perception": "oracle", "visibility_feature": "on"},
    {"perception": "occluded", "visibility_feature": "on"},
    {"perception": "occluded", "visibility_feature": "constant"},
]


@pytest.mark.parametrize("mode", MODES, ids=lambda m: f"{m['perception']}-{m['visibility_feature']}")
@pytest.mark.parametrize("env_id", list(SMALL))
def test_gymnasium_and_sb3_checkers(env_id, mode):
    config = {**SMALL[env_id], **mode}
    env = gym.make(env_id, config=config)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the checkers warn about unbounded Box spaces (highway-env's own)
        gym_check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(env, warn=False)
    env.close()


def test_render_check_rgb_array():
    env = gym.make("simvis/highway-fast-v0", render_mode="rgb_array", config={"vehicles_count": 5})
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (150, 600, 3) and img.dtype == np.uint8 and img.max() > 0


def test_render_not_black_under_dummy_video_driver(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # highway-env's own viewer returns black frames here
    env = gym.make("simvis/highway-fast-v0", render_mode="rgb_array", config={"vehicles_count": 5})
    env.reset(seed=0)
    assert env.render().max() > 0


# ----------------------------------------------------------------------------------------------- config errors
FAST = "simvis/highway-fast-v0"
BAD = [
    ({"no_such_key": 1}, "unknown config key 'no_such_key'"),
    ({"vehicles_count": "many"}, "'vehicles_count': expected an integer"),
    ({"vehicles_count": 2.5}, "'vehicles_count': expected an integer"),
    ({"lanes_count": 0}, "'lanes_count': expected an integer > 0"),
    ({"duration": "long"}, "'duration': expected a number"),
    ({"duration": 0}, "'duration': expected a number > 0, got 0"),
    ({"duration": -5.0}, "'duration': expected a number > 0, got -5.0"),
    ({"show_trajectories": 1}, "'show_trajectories': expected a bool"),
    ({"reward_speed_range": 20}, "'reward_speed_range': expected a list"),
    ({"initial_lane_id": "left"}, "'initial_lane_id'"),
    ({"other_vehicles_type": "no.such.Vehicle"}, "'other_vehicles_type': cannot import"),
    ({"other_vehicles_type": "numpy.ndarray"}, "'other_vehicles_type'.*not a highway-env Vehicle"),
    ({"action": "fast"}, "'action'"),
    ({"observation": {"type": "Kinematics", "vehicle_count": 5}}, "unknown Kinematics key.*'vehicle_count'"),
    ({"observation": {"features": ["presence", "visibility"]}}, "'visibility' is added by visibility_feature"),
    ({"observation": {"features": ["presence", "speed"]}}, "unknown feature.*'speed'"),
    ({"observation": {"vehicles_count": 0}}, "'vehicles_count': expected an integer >= 1"),
    ({"observation": {"order": "random"}}, "'order'"),
    ({"observation": {"features_range": {"x": [1, -1]}}}, "'features_range', feature 'x'"),
    ({"observation": {"normalize": "yes"}}, "'normalize': expected a bool"),
    ({"observation": {"type": "OccupancyGrid"}}, "'observation'.*not 'Kinematics'"),
    ({"vehicle_mix": "cars"}, "'vehicle_mix': expected a non-empty dict"),
    ({"vehicle_mix": {}}, "'vehicle_mix': expected a non-empty dict"),
    ({"vehicle_mix": {"car": {"share": 1, "length": 4, "width": 2}}}, "class 'car': missing field.*'height'"),
    ({"vehicle_mix": {"car": {"share": 1, "length": 4, "width": 2, "height": 1, "mass": 1}}}, "unknown field.*mass"),
    ({"vehicle_mix": {"car": {"share": -1, "length": 4, "width": 2, "height": 1}}}, "class 'car': 'share'"),
    ({"vehicle_mix": {"car": {"share": 0, "length": 4, "width": 2, "height": 1}}}, "shares sum to 0"),
    ({"vehicle_mix": {"car": {"share": 1, "length": [5, 4], "width": 2, "height": 1}}}, "field 'length'"),
    ({"vehicle_mix": {"car": {"share": 1, "length": 4, "width": 0, "height": 1}}}, "field 'width'"),
    ({"vehicle_mix": {"car": {"share": 1, "length": 4, "width": 2, "height": "tall"}}}, "field 'height'"),
    ({"vehicle_mix": {"car": "small"}}, "class 'car': expected a dict"),
    ({"sensor_height": -1.0}, "'sensor_height': expected a finite number > 0"),
    ({"sensor_height": "high"}, "'sensor_height'"),
    ({"perception_range": 0}, "'perception_range'"),
    ({"visibility_resolution_deg": float("nan")}, "'visibility_resolution_deg'"),
    ({"perception": "telepathy"}, "'perception': unknown mode 'telepathy'"),
    ({"perception": 3}, "'perception': expected a mode name"),
    ({"perception_config": {"threshold": 1}}, "'perception_config': unknown key.*'threshold'"),
    ({"perception_config": [1]}, "'perception_config': expected a dict"),
    ({"min_visibility": 1.5}, "'min_visibility': expected a number in \\[0, 1\\]"),
    ({"min_visibility": True}, "'min_visibility'"),
    ({"visibility_feature": "yes"}, "'visibility_feature'"),
    ({"visibility_feature": 1}, "'visibility_feature'"),
    ({"visibility_method": "fast"}, "'visibility_method'"),
    ({"occluders": "buildings"}, "'occluders': expected a dict"),
    ({"occluders": {"houses": True}}, "'occluders': unknown field.*houses"),
    ({"occluders": {"buildings": True}}, "'buildings': corner buildings exist only at the intersection"),
    ({"occluders": {"buildings": "yes"}}, "'buildings': expected a bool"),
    ({"occluders": {"parked_truck_spacing": 5.0}}, "'parked_truck_spacing'"),
    ({"occluders": {"parked_truck_spacing": -40.0}}, "'parked_truck_spacing'"),
    ({"occluders": {"boxes": [[0, 0, 1, 1, 1, float("nan"), 0]]}}, "'boxes'.*row 0.*'dz'"),
    ({"occluders": {"boxes": [[0, 0, 1, 1, 1, 1]]}}, "'boxes'.*shape"),
]


@pytest.mark.parametrize("config,match", BAD, ids=[str(i) for i in range(len(BAD))])
def test_bad_config_fails_at_make_time_naming_the_key(config, match):
    with pytest.raises(ValueError, match=match):
        gym.make(FAST, config=config)


def test_parked_trucks_rejected_at_intersection():
    with pytest.raises(ValueError, match="'parked_truck_spacing': parked trucks exist only on highway/merge"):
        gym.make("simvis/intersection-v0", config={"occluders": {"parked_truck_spacing": 40.0}})


def test_bad_config_in_reset_options():
    env = gym.make(FAST, config={"vehicles_count": 3})
    with pytest.raises(ValueError, match="unknown config key 'bogus'"):
        env.reset(seed=0, options={"config": {"bogus": 1}})
    with pytest.raises(ValueError, match="'min_visibility'"):
        env.reset(seed=0, options={"config": {"min_visibility": -0.1}})


def test_nullable_highway_keys():
    env = gym.make("simvis/intersection-v0", config={"destination": None, "initial_vehicle_count": 3})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="'destination': expected a string"):
        gym.make("simvis/intersection-v0", config={"destination": 1})


def test_observation_update_is_merged_not_replaced():
    env = gym.make("simvis/intersection-v0", config={"observation": {"vehicles_count": 4}})
    u = env.unwrapped
    assert u.config["observation"]["vehicles_count"] == 4
    assert u.config["observation"]["absolute"] is True  # kept from the intersection's defaults
    assert env.observation_space.shape == (4, 8)


def test_other_observation_allowed_without_simvis_features():
    env = gym.make(FAST, config={"observation": {"type": "TimeToCollision"}, "visibility_feature": "off",
                                 "perception": "oracle", "vehicles_count": 3})
    obs, info = env.reset(seed=0)
    assert obs.shape == env.observation_space.shape
    assert "vehicles" in info


def test_detector_mode_is_found_without_importing_its_module():
    from envs.perception import get_perception

    fn, defaults = get_perception("detector")  # imports envs.detector_perception on first use
    assert callable(fn) and "checkpoint" in defaults


def test_docs_key_table_is_the_config_table():
    from pathlib import Path

    from envs.config import config_table_markdown

    text = (Path(__file__).resolve().parents[1] / "docs" / "envs.md").read_text()
    start, end = "<!-- config-table:start -->\n", "\n<!-- config-table:end -->"
    assert start in text and end in text, "docs/envs.md lost its config-table markers"
    assert text[text.index(start) + len(start) : text.index(end)] == config_table_markdown()


def test_known_keys_documented():
    from envs.config import SIMVIS_DEFAULTS, SIMVIS_KEYS

    assert [k.name for k in SIMVIS_KEYS] == list(SIMVIS_DEFAULTS)
    assert all(k.doc and callable(k.check) for k in SIMVIS_KEYS)
    for env_id in envs.ENV_IDS:
        cfg = gym.make(env_id).unwrapped.config
        assert set(SIMVIS_DEFAULTS) <= set(cfg)


def test_perception_config_is_validated_once_per_configure():
    from envs.perception import Perception, register_perception, unregister_perception

    calls = []
    register_perception(
        "test-count",
        lambda ctx: Perception(listed=np.ones(len(ctx.scene.boxes), bool)),
        defaults={"k": 1},
        validate=lambda cfg: calls.append(dict(cfg)),
    )
    try:
        env = gym.make("simvis/highway-fast-v0", config={"perception": "test-count", "perception_config": {"k": 2}})
        assert calls == [{"k": 2}]  # one configure at make time, one check
        env.reset(seed=0, options={"config": {"perception_config": {"k": 3}}})
        assert calls[1:] == [{"k": 3}]
        for _ in range(3):
            env.step(1)
        assert len(calls) == 2  # never per step
    finally:
        unregister_perception("test-count")


@pytest.mark.parametrize(
    ("cfg", "message"),
    [
        ({"action": {"type": "Bogus"}}, r"config key 'action': unknown type 'Bogus'"),
        ({"observation": {"type": "Bogus"}}, r"config key 'observation': unknown type 'Bogus'"),
        ({"perception": "ocluded"}, r"unknown mode 'ocluded'; registered: \[.*'detector'.*\]"),
    ],
)
def test_bad_types_and_modes_name_the_value(cfg, message):
    with pytest.raises(ValueError, match=message):
        gym.make("simvis/highway-fast-v0", config=cfg)


def test_perception_answer_with_no_objects_in_the_scene():
    """A mode that returns boxes for an empty scene (the left turn's calibrated perception once every other road user
    had left, seed 10000070 of the study) got a reshape error from the answer's check instead of an empty answer."""
    from envs.perception import Perception, register_perception, unregister_perception

    register_perception(
        "test-empty",
        lambda ctx: Perception(listed=np.ones(len(ctx.scene.boxes), bool), boxes=np.array(ctx.scene.boxes)),
    )
    try:
        env = gym.make("simvis/highway-fast-v0", config={"perception": "test-empty", "vehicles_count": 0})
        env.reset(seed=0)
        assert len(env.unwrapped.simvis_state().scene.boxes) == 0
        env.step(1)
        env.close()
    finally:
        unregister_perception("test-empty")


def _factory_types(factory) -> set[str]:
    """The ``config["type"]`` names a highway-env factory (an if-chain or a match) accepts, read from its source."""
    import ast
    import inspect
    import textwrap

    tree = ast.parse(textwrap.dedent(inspect.getsource(factory)))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.MatchValue) and isinstance(node.value, ast.Constant):
            out.add(node.value.value)
        if isinstance(node, ast.Compare) and isinstance(node.left, ast.Subscript):
            key = node.left.slice
            if isinstance(key, ast.Constant) and key.value == "type":
                for c in node.comparators:
                    elts = c.elts if isinstance(c, (ast.Tuple, ast.List, ast.Set)) else [c]
                    out |= {e.value for e in elts if isinstance(e, ast.Constant) and isinstance(e.value, str)}
    return out


def test_the_copied_highway_env_type_lists_match_its_factories():
    """envs.config keeps copies of the types highway-env's action and observation factories accept (they are
    if-chains / a match, not registries): this fails as soon as a factory accepts a type the copy lacks."""
    from highway_env.envs.common.action import action_factory
    from highway_env.envs.common.observation import observation_factory

    from envs.config import ACTION_TYPES, OBSERVATION_TYPES

    actions, observations = _factory_types(action_factory), _factory_types(observation_factory)
    assert len(actions) >= 4 and len(observations) >= 14  # the parser sees the factories at all
    assert actions == set(ACTION_TYPES), actions ^ set(ACTION_TYPES)
    assert observations == set(OBSERVATION_TYPES), observations ^ set(OBSERVATION_TYPES)
