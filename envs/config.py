"""simvis's config keys, their defaults, and the make-time validation of every key (highway-env's too).

Rules (applied in ``configure``, i.e. at ``gym.make`` and at ``reset(options={"config": ...})``):

* a key that is neither highway-env's (for that env) nor simvis's -> ``ValueError`` naming it;
* a highway-env key must have the type of its default (bool, number, integer count, str, list, dict; ``None``
  defaults take anything) -> else ``ValueError`` naming key, value and expected type;
* ``observation`` is merged over the current observation dict when its ``type`` is unchanged (highway-env's
  ``configure`` would replace it whole); for ``Kinematics`` its keys and features are checked too;
* simvis keys are checked in full, once per ``configure``, by the checks of :data:`SIMVIS_KEYS` (the one table
  of simvis's keys: defaults, docs and checks; docs/envs.md's table is generated from it).
"""

from __future__ import annotations

import copy
import inspect
import json
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from highway_env.envs.common.observation import KinematicObservation

from .checks import is_int, is_number
from .occluders import DEFAULT_OCCLUDERS, parse_occluders
from .perception import get_perception, resolve_perception_config
from .vehicles import DEFAULT_VEHICLE_MIX, parse_vehicle_mix


@dataclass(frozen=True)
class ConfigKey:
    """One simvis config key: its default, its documentation and its check.

    ``check(value, config, kind)`` raises ``ValueError`` naming the key (and field) for a bad value, and returns
    the parsed value where there is one (the vehicle mix, the occluder spec, the perception config); ``config``
    is the full merged config (for keys whose meaning depends on another), ``kind`` the env kind
    (``SimvisEnvMixin.SIMVIS_KIND``). ``default_doc`` is the default as docs/envs.md shows it when the default
    itself is too long to print. ``kind_defaults``: env kind -> default where it differs from ``default``.
    ``bounds``: ``(min, max)`` a number or a ``[low, high]`` range must lie in, where the key has them (the
    scenario tables of :mod:`envs.scenarios`, whose docs show them).
    """

    name: str
    default: object
    doc: str
    check: Callable[[object, dict, str], object]
    default_doc: str | None = None
    kind_defaults: dict[str, object] | None = None
    bounds: tuple[float, float] | None = None

    def default_for(self, kind: str) -> object:
        if self.name == "occluders":
            return {**DEFAULT_OCCLUDERS, "buildings": kind == "intersection"}
        if self.kind_defaults and kind in self.kind_defaults:
            return copy.deepcopy(self.kind_defaults[kind])
        return copy.deepcopy(self.default)


def _positive(key: str) -> Callable[[object, dict, str], None]:
    def check(v: object, cfg: dict, kind: str) -> None:
        if not is_number(v) or not np.isfinite(v) or v <= 0:
            raise ValueError(f"config key {key!r}: expected a finite number > 0, got {v!r}")

    return check


def _check_min_visibility(v: object, cfg: dict, kind: str) -> None:
    if not is_number(v) or not 0 <= v <= 1:
        raise ValueError(f"config key 'min_visibility': expected a number in [0, 1], got {v!r}")


def _check_clear_crashed_after(v: object, cfg: dict, kind: str) -> None:
    if v is not None and (not is_number(v) or not np.isfinite(v) or v < 0):
        raise ValueError(f"config key 'clear_crashed_after': expected None or a finite number of seconds >= 0, got {v!r}")


def _check_perception(v: object, cfg: dict, kind: str) -> None:
    if not isinstance(v, str):
        raise ValueError(f"config key 'perception': expected a mode name, got {v!r}")
    get_perception(v)


def _check_perception_config(v: object, cfg: dict, kind: str) -> dict:
    return resolve_perception_config(cfg["perception"], v)


#: The spellings of the per-object visibility column (``visibility_feature``): ``"on"`` the perceived visibility,
#: ``"off"`` no column, ``"constant"`` the column filled with 1. The study's and PPO's arms use the same words.
VISIBILITY_COLUMNS = ("on", "off", "constant")
#: The spelling before ``VISIBILITY_COLUMNS`` (committed PPO runs' ``env_config`` hold it): still read, with a
#: ``DeprecationWarning``.
OLD_VISIBILITY_COLUMNS = {True: "on", False: "off"}


def visibility_column(value: object, where: str = "config key 'visibility_feature'") -> str:
    """The visibility column's spelling in :data:`VISIBILITY_COLUMNS` for ``value``; the old ``True`` / ``False``
    are read as ``"on"`` / ``"off"`` with a ``DeprecationWarning``; anything else is a ``ValueError`` naming
    ``where``.

    >>> visibility_column("constant")
    'constant'
    >>> visibility_column("yes")
    Traceback (most recent call last):
    ...
    ValueError: config key 'visibility_feature': expected 'on', 'off' or 'constant', got 'yes'
    """
    if isinstance(value, str) and value in VISIBILITY_COLUMNS:
        return value
    if isinstance(value, (bool, np.bool_)):
        new = OLD_VISIBILITY_COLUMNS[bool(value)]
        warnings.warn(f"{where}: {bool(value)!r} is the old spelling of {new!r}; use {new!r}", DeprecationWarning,
                      stacklevel=3)
        return new
    raise ValueError(f"{where}: expected 'on', 'off' or 'constant', got {value!r}")


def _check_visibility_feature(v: object, cfg: dict, kind: str) -> str:
    return visibility_column(v)


def _check_visibility_method(v: object, cfg: dict, kind: str) -> None:
    if v not in VISIBILITY_METHODS:
        raise ValueError(f"config key 'visibility_method': expected one of {list(VISIBILITY_METHODS)}, got {v!r}")


def _check_vehicle_mix(v: object, cfg: dict, kind: str):
    return parse_vehicle_mix(v)


def _check_occluders(v: object, cfg: dict, kind: str) -> dict:
    return parse_occluder_spec(cfg, kind)


def _check_bool(key: str) -> Callable[[object, dict, str], None]:
    def check(v: object, cfg: dict, kind: str) -> None:
        if not isinstance(v, (bool, np.bool_)):
            raise ValueError(f"config key {key!r}: expected True or False, got {v!r}")

    return check


def _check_road_visibility_class(v: object, cfg: dict, kind: str) -> None:
    from .road_visibility import probe_reference

    probe_reference(cfg)  # raises naming the key


def _check_road_visibility_threshold(v: object, cfg: dict, kind: str) -> None:
    if v is not None and (not is_number(v) or not 0 <= v <= 1):
        raise ValueError(f"config key 'road_visibility_threshold': expected None or a number in [0, 1], got {v!r}")


def _check_shadow(v: object, cfg: dict, kind: str) -> None:
    if v not in ("3d", "2d", "lidar"):
        raise ValueError(f"config key 'shadow': expected '3d', '2d' or 'lidar', got {v!r}")
    if v == "lidar" and cfg.get("perception") != "detector":
        raise ValueError(f"config key 'shadow': 'lidar' needs perception 'detector', got {cfg.get('perception')!r}")


def _check_road_visibility_observation(v: object, cfg: dict, kind: str) -> None:
    _check_bool("road_visibility_observation")(v, cfg, kind)
    if v and cfg["observation"].get("type") != "Kinematics":
        raise ValueError("config key 'road_visibility_observation': needs the Kinematics observation, got type "
                         f"{cfg['observation'].get('type')!r}")


def _check_road_visibility_lanes(v: object, cfg: dict, kind: str) -> None:
    if not is_int(v) or v < 1:
        raise ValueError(f"config key 'road_visibility_lanes': expected an integer >= 1, got {v!r}")


#: ``simvis.visibility`` methods the envs accept.
VISIBILITY_METHODS = ("exact", "raster")

#: simvis's config keys: the one table that gives the defaults, the checks and docs/envs.md's key table.
SIMVIS_KEYS: tuple[ConfigKey, ...] = (
    ConfigKey(
        "vehicle_mix",
        DEFAULT_VEHICLE_MIX,
        "dict `class -> {\"share\", \"length\", \"width\", \"height\"}`, sizes in metres as a number or "
        "`[low, high]` (uniform draw per vehicle), shares are relative weights; replaces the whole mix. `None` = "
        "highway-env's 5 x 2 m cars, 1.5 m high",
        _check_vehicle_mix,
        default_doc="75 % car 4.2-5 x 1.8-2 x 1.4-1.7 m, 15 % truck 12 x 2.5 x 3.8 m, 10 % motorcycle 2.2 x 0.8 x "
        "1.5 m (`simvis.classes`)",
    ),
    ConfigKey("sensor_height", 1.8, "sensor height above the ground, on the ego's centre, m", _positive("sensor_height")),
    ConfigKey(
        "perception",
        "occluded",
        "`\"oracle\"`, `\"occluded\"`, `\"calibrated\"`, `\"detector\"`, or a mode added with "
        "`register_perception`",
        _check_perception,
    ),
    ConfigKey(
        "min_visibility", 0.1, "`\"occluded\"` lists objects with visibility >= this", _check_min_visibility
    ),
    ConfigKey(
        "perception_range",
        200.0,
        "objects whose nearest point is farther (ground plane, m) get visibility 0, are not listed, and are not "
        "in `info` (200 m = highway-env's `PERCEPTION_DISTANCE`)",
        _positive("perception_range"),
    ),
    ConfigKey(
        "perception_config",
        {},
        "the perception mode's own keys, merged over its registered defaults and checked by its validate hook",
        _check_perception_config,
    ),
    ConfigKey(
        "visibility_feature",
        "on",
        "`\"on\"`: last observation column is the reported visibility; `\"constant\"`: same column filled with 1 "
        "(the study's control arm: same size, no information); `\"off\"`: no column (the old `True` / `False` "
        "still read as `\"on\"` / `\"off\"`, with a `DeprecationWarning`)",
        _check_visibility_feature,
    ),
    ConfigKey(
        "visibility_method",
        "exact",
        "`simvis.visibility` method (`\"exact\"` or `\"raster\"`)",
        _check_visibility_method,
    ),
    ConfigKey(
        "visibility_resolution_deg",
        0.1,
        "pixel size of `\"raster\"`, degrees",
        _positive("visibility_resolution_deg"),
    ),
    ConfigKey(
        "occluders",
        DEFAULT_OCCLUDERS,
        "dict `{\"buildings\": bool, \"parked_truck_spacing\": m, \"boxes\": (M, 7)}` merged over the env's "
        "defaults, or `None`",
        _check_occluders,
        default_doc="highway/merge: none; intersection: `{\"buildings\": True}`",
    ),
    ConfigKey(
        "clear_crashed_after",
        None,
        "seconds after which other vehicles that crashed without the ego (into each other) are removed from the "
        "road, checked at policy steps (a crashed highway-env vehicle never moves again: at the junction the wreck "
        "blocked the ego for good). Never the ego, and nothing once the ego has crashed (its partner stays, the "
        "episode ends as before). `None`: never removed (highway-env)",
        _check_clear_crashed_after,
        default_doc="highway/merge: `None`; intersection: `5.0`",
        kind_defaults={"intersection": 5.0},
    ),
    ConfigKey(
        "road_visibility",
        False,
        "compute road visibility every step and put it in `info[\"road_visibility\"]` (an "
        "`envs.road_visibility.RoadVisibility`: per lane within range, probe positions `s`, visibilities, "
        "occupied and hidden probes, hidden stretches). `env.unwrapped.road_visibility()` gives it on demand "
        "whatever this key",
        _check_bool("road_visibility"),
    ),
    ConfigKey(
        "road_visibility_spacing",
        5.0,
        "metres between road-visibility probes along each lane's centre line",
        _positive("road_visibility_spacing"),
    ),
    ConfigKey(
        "road_visibility_class",
        None,
        "the probes' reference class: a class of `vehicle_mix` or of `simvis.classes`, probes of its smallest "
        "size (the low end of each range). `None`: the smallest class `vehicle_mix` can spawn (motorcycle by "
        "default; highway-env's 5 x 2 x 1.5 m car without a mix)",
        _check_road_visibility_class,
    ),
    ConfigKey(
        "road_visibility_threshold",
        None,
        "a probe with visibility below this (not occupied) is hidden. `None`: `min_visibility` (a road user "
        "there would not be listed by `\"occluded\"`)",
        _check_road_visibility_threshold,
    ),
    ConfigKey(
        "shadow",
        "3d",
        "road visibility's occluders: `\"3d\"` the boxes as they are; `\"2d\"` footprints of infinite height "
        "(the ablation: what 2D simulators do); `\"lidar\"` (`perception=\"detector\"` only) the detector's lidar "
        "rays: a probe is hidden where the rays toward it return earlier or no ray reaches it "
        "(`envs.lidar_road_visibility`)",
        _check_shadow,
    ),
    ConfigKey(
        "road_visibility_constant",
        False,
        "the control arm: road visibility (method, info, observation) is the constant \"all visible\" map "
        "(`RoadVisibility.all_visible`: same probes, nothing hidden)",
        _check_bool("road_visibility_constant"),
    ),
    ConfigKey(
        "road_visibility_observation",
        False,
        "add road visibility to the observation: a Dict `{\"kinematics\": the Kinematics array, "
        "\"road_visibility\": (road_visibility_lanes, 4) float32 in [0, 1]}`, one row per lane of the road "
        "network in its fixed order (padding rows 0): present, distance from the ego to the lane, nearest "
        "hidden distance downstream and upstream of the ego's projection on the lane (all over "
        "`perception_range`, 1 = nothing hidden in range); docs/envs.md says why this form",
        _check_road_visibility_observation,
    ),
    ConfigKey(
        "road_visibility_lanes",
        20,
        "rows of the road-visibility observation (lanes of the network; 20 = the junction's, more is refused)",
        _check_road_visibility_lanes,
    ),
    ConfigKey(
        "fast_traffic",
        True,
        "highway-env's traffic hot paths (neighbours, junction conflicts, collisions, closest lane) vectorized "
        "by `envs.fast_traffic`: same decisions and trajectories (tests/test_fast_traffic.py), fewer ms per "
        "step (results/bench_env.json). `False`: highway-env's own code",
        _check_bool("fast_traffic"),
    ),
)

#: simvis's keys and their defaults (``occluders`` differs per env kind: see :func:`simvis_defaults`).
SIMVIS_DEFAULTS: dict[str, object] = {k.name: k.default for k in SIMVIS_KEYS}


def config_table_markdown() -> str:
    """docs/envs.md's table of simvis's keys, generated from :data:`SIMVIS_KEYS`."""
    lines = ["| key | default | meaning |", "|---|---|---|"]
    for k in SIMVIS_KEYS:
        default = k.default_doc or f"`{json.dumps(k.default)}`".replace("true", "True").replace("false", "False")
        lines.append(f"| `{k.name}` | {default} | {k.doc} |")
    return "\n".join(lines)


#: highway-env's action and observation types (its ``action_factory`` / ``observation_factory``).
ACTION_TYPES = ("ContinuousAction", "DiscreteAction", "DiscreteMetaAction", "MultiAgentAction")
OBSERVATION_TYPES = (
    "TimeToCollision", "Kinematics", "OccupancyGrid", "KinematicsGoal", "GrayscaleObservation",
    "AttributesObservation", "MultiAgentObservation", "TupleObservation", "DictObservation", "LidarObservation",
    "ExitObservation", "LaneLidarObservation", "NavigationObservation", "RelativeGoalObservation",
)

#: highway-env keys that must be integers (their defaults are ints and a fraction makes no sense).
INTEGER_KEYS = {
    "lanes_count",
    "vehicles_count",
    "controlled_vehicles",
    "simulation_frequency",
    "policy_frequency",
    "screen_width",
    "screen_height",
    "initial_vehicle_count",
}
#: highway-env keys whose ``None`` means "pick for me" although their default is not ``None``.
NULLABLE_KEYS = {"destination", "initial_lane_id", "offscreen_rendering"}
POSITIVE_KEYS = {"simulation_frequency", "policy_frequency", "screen_width", "screen_height", "lanes_count"}
#: highway-env number keys that must be > 0 (a ``duration`` <= 0 would end every episode before its first step).
POSITIVE_NUMBER_KEYS = {"duration"}

#: Keys of a Kinematics observation dict (constructor arguments, its ``type``, and highway-env's ``flatten``).
KINEMATICS_KEYS = (
    set(inspect.signature(KinematicObservation.__init__).parameters) - {"self", "env", "kwargs"}
) | {"type", "flatten"}
KINEMATICS_FEATURES = {
    "presence", "x", "y", "vx", "vy", "heading", "cos_h", "sin_h", "cos_d", "sin_d",
    "long_off", "lat_off", "ang_off", "length", "width", "height",
}


def simvis_defaults(kind: str) -> dict[str, object]:
    """simvis's defaults for one env kind ('highway', 'merge', 'intersection'), deep-copied."""
    return {k.name: k.default_for(kind) for k in SIMVIS_KEYS}


def _type_name(default: object) -> str:
    if isinstance(default, bool):
        return "a bool"
    if is_number(default):
        return "a number"
    if isinstance(default, str):
        return "a string"
    if isinstance(default, (list, tuple)):
        return "a list"
    if isinstance(default, dict):
        return "a dict"
    return type(default).__name__


def _check_highway_key(key: str, value: object, default: object) -> None:
    if value is None and key in NULLABLE_KEYS:
        return
    if default is None:
        if key == "initial_lane_id" and value is not None and not is_int(value):
            raise ValueError(f"config key {key!r}: expected an integer lane id or None, got {value!r}")
        return
    if key in INTEGER_KEYS:
        ok = is_int(value) and (value > 0 if key in POSITIVE_KEYS else value >= 0)
        if not ok:
            sign = "> 0" if key in POSITIVE_KEYS else ">= 0"
            raise ValueError(f"config key {key!r}: expected an integer {sign}, got {value!r}")
        return
    if isinstance(default, bool):
        ok = isinstance(value, (bool, np.bool_))
    elif is_number(default):
        ok = is_number(value) and bool(np.isfinite(value))
    elif isinstance(default, str):
        ok = isinstance(value, str)
    elif isinstance(default, (list, tuple)):
        ok = isinstance(value, (list, tuple, np.ndarray))
    elif isinstance(default, dict):
        ok = isinstance(value, dict)
    else:
        ok = isinstance(value, type(default))
    if not ok:
        raise ValueError(f"config key {key!r}: expected {_type_name(default)} (like {default!r}), got {value!r}")
    if key in POSITIVE_NUMBER_KEYS and not value > 0:
        raise ValueError(f"config key {key!r}: expected a number > 0, got {value!r}")


def _check_kinematics(obs: dict) -> None:
    unknown = sorted(set(obs) - KINEMATICS_KEYS)
    if unknown:
        raise ValueError(
            f"config key 'observation': unknown Kinematics key(s) {unknown}; known: {sorted(KINEMATICS_KEYS)}"
        )
    feats = obs.get("features")
    if feats is not None:
        if not isinstance(feats, (list, tuple)) or not feats or not all(isinstance(f, str) for f in feats):
            raise ValueError(f"config key 'observation', field 'features': expected a list of names, got {feats!r}")
        if "visibility" in feats:
            raise ValueError(
                "config key 'observation', field 'features': 'visibility' is added by visibility_feature, "
                "do not list it"
            )
        bad = [f for f in feats if f not in KINEMATICS_FEATURES]
        if bad:
            raise ValueError(
                f"config key 'observation', field 'features': unknown feature(s) {bad}; "
                f"known: {sorted(KINEMATICS_FEATURES)}"
            )
    count = obs.get("vehicles_count", 5)
    if not is_int(count) or count < 1:
        raise ValueError(f"config key 'observation', field 'vehicles_count': expected an integer >= 1, got {count!r}")
    order = obs.get("order", "sorted")
    if order not in ("sorted", "shuffled"):
        raise ValueError(f"config key 'observation', field 'order': expected 'sorted' or 'shuffled', got {order!r}")
    fr = obs.get("features_range")
    if fr is not None:
        if not isinstance(fr, dict):
            raise ValueError(f"config key 'observation', field 'features_range': expected a dict, got {fr!r}")
        for name, rng in fr.items():
            ok = isinstance(rng, (list, tuple)) and len(rng) == 2 and all(is_number(r) for r in rng)
            if not ok or not rng[0] < rng[1]:
                raise ValueError(
                    f"config key 'observation', field 'features_range', feature {name!r}: expected [low, high] "
                    f"with low < high, got {rng!r}"
                )
    for flag in ("absolute", "normalize", "clip", "see_behind", "observe_intentions", "include_obstacles"):
        if flag in obs and not isinstance(obs[flag], (bool, np.bool_)):
            raise ValueError(f"config key 'observation', field {flag!r}: expected a bool, got {obs[flag]!r}")


def validate_update(current: dict, update: dict | None, env_name: str) -> dict:
    """Check an update's highway-env keys against the env's current config; return the update to apply (its
    ``observation`` merged). simvis's keys are checked afterwards, once, on the merged config
    (:func:`check_simvis`).

    Raises ``ValueError`` naming the first bad key.
    """
    if not update:
        return {}
    if not isinstance(update, dict):
        raise ValueError(f"{env_name}: config must be a dict, got {type(update).__name__}")
    out = dict(update)
    for key, value in update.items():
        if not isinstance(key, str):
            raise ValueError(f"{env_name}: config keys must be strings, got {key!r}")
        if key not in current:
            raise ValueError(
                f"{env_name}: unknown config key {key!r}; known keys: {sorted(current)}"
            )
        if key in SIMVIS_DEFAULTS:
            continue  # checked on the merged config by check_simvis
        if key == "observation":
            if not isinstance(value, dict) or not isinstance(value.get("type", current[key].get("type")), str):
                raise ValueError(f"config key 'observation': expected a dict with a 'type' string, got {value!r}")
            cur = current["observation"]
            if value.get("type", cur.get("type")) not in OBSERVATION_TYPES:
                raise ValueError(
                    f"config key 'observation': unknown type {value.get('type')!r}; highway-env's types: "
                    f"{list(OBSERVATION_TYPES)}"
                )
            if value.get("type", cur.get("type")) == cur.get("type"):
                value = {**cur, **value}
            out[key] = value
            continue
        if key == "action":
            if not isinstance(value, dict) or not isinstance(value.get("type"), str):
                raise ValueError(f"config key 'action': expected a dict with a 'type' string, got {value!r}")
            if value["type"] not in ACTION_TYPES:
                raise ValueError(
                    f"config key 'action': unknown type {value['type']!r}; highway-env's types: {list(ACTION_TYPES)}"
                )
            continue
        if key == "other_vehicles_type":
            _check_vehicle_type(value)
            continue
        _check_highway_key(key, value, current[key])
    return out


def _check_vehicle_type(path: object) -> None:
    from highway_env import utils
    from highway_env.vehicle.kinematics import Vehicle

    if not isinstance(path, str) or "." not in path:
        raise ValueError(f"config key 'other_vehicles_type': expected a dotted class path, got {path!r}")
    try:
        cls = utils.class_from_path(path)
    except (ImportError, AttributeError, ValueError) as exc:
        raise ValueError(f"config key 'other_vehicles_type': cannot import {path!r} ({exc})") from None
    if not (isinstance(cls, type) and issubclass(cls, Vehicle)):
        raise ValueError(f"config key 'other_vehicles_type': {path!r} is not a highway-env Vehicle class")


def check_simvis(cfg: dict, kind: str) -> dict[str, object]:
    """Check simvis's keys in a full config, then the one rule across keys (raises ``ValueError`` naming the key).

    Returns ``key -> parsed value`` for the keys whose check parses (``vehicle_mix``, ``occluders``,
    ``perception_config``, ``visibility_feature``'s spelling), so that nothing is parsed twice.
    """
    parsed = {k.name: k.check(cfg[k.name], cfg, kind) for k in SIMVIS_KEYS}
    obs = cfg["observation"]
    if obs.get("type") == "Kinematics":
        _check_kinematics(obs)
    elif parsed["visibility_feature"] != "off" or cfg["perception"] != "oracle":
        raise ValueError(
            f"config key 'observation': type {obs.get('type')!r} is not 'Kinematics'; the visibility feature and "
            "non-oracle perception need Kinematics (set visibility_feature='off' and perception='oracle' to use "
            "another observation)"
        )
    return {k: v for k, v in parsed.items() if v is not None}


def parse_occluder_spec(cfg: dict, kind: str) -> dict:
    """The env's validated occluder spec (``envs.occluders.parse_occluders`` over the env's defaults)."""
    return parse_occluders(cfg["occluders"], {**DEFAULT_OCCLUDERS, "buildings": kind == "intersection"}, kind)
