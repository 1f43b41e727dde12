"""The scenarios' config schema: one table of :class:`envs.config.ConfigKey` rows per scenario (default, bounds,
doc, check; the form of ``envs.config.SIMVIS_KEYS``), built from these row kinds, and docs/scenarios.md's tables
generated from them (:func:`keys_markdown`)."""

from __future__ import annotations

import json

import numpy as np
from highway_env.vehicle.controller import MDPVehicle

from ..checks import is_number, parse_range
from ..config import ConfigKey
from ..episode import HIGHWAY_TARGET_SPEEDS
from .common import EGO_MAX_BRAKING


def scenario_range(name: str, default, bounds: tuple[float, float], doc: str) -> ConfigKey:
    """A ``[low, high]`` range key (or a number: a fixed value) within ``bounds``; parsed to ``(low, high)``."""
    lo, hi = bounds

    def check(v: object, cfg: dict, kind: str) -> tuple[float, float]:
        return parse_range(v, f"config key {name!r}", lo=lo, hi=hi)

    return ConfigKey(name, default, doc, check, bounds=bounds)


def scenario_number(name: str, default, bounds: tuple[float, float], doc: str) -> ConfigKey:
    """A plain number key within ``bounds``."""
    lo, hi = bounds

    def check(v: object, cfg: dict, kind: str) -> None:
        if not is_number(v) or not (np.isfinite(v) and lo <= v <= hi):
            raise ValueError(f"config key {name!r}: expected a number in [{lo}, {hi}], got {v!r}")

    return ConfigKey(name, default, doc, check, bounds=bounds)


def target_speed_range(name: str, default, bounds: tuple[float, float], doc: str) -> ConfigKey:
    """A speed range drawn among the ego's target speeds (:func:`envs.scenarios.common.grid_speed`): it must hold at least one of them
    (a range between them would be drawn from nothing the ego can hold)."""
    parse = scenario_range(name, default, bounds, doc).check

    def check(v: object, cfg: dict, kind: str) -> tuple[float, float]:
        rng_range = parse(v, cfg, kind)
        grid = ego_target_speeds(cfg)
        if not np.any((grid >= rng_range[0]) & (grid <= rng_range[1])):
            raise ValueError(f"config key {name!r}: {v!r} holds none of the ego's target speeds {grid.tolist()} "
                             "(config key 'action', field 'target_speeds')")
        return rng_range

    return ConfigKey(name, default, doc, check, bounds=bounds)


def highway_key(name: str, default, doc: str) -> ConfigKey:
    """A highway-env key the scenario sets (its default here; highway-env's checks of ``envs.config`` apply)."""
    return ConfigKey(name, default, doc, lambda v, cfg, kind: None)


def ego_target_speeds(cfg: dict) -> np.ndarray:
    """The scenario ego's meta-action target speeds [m/s] under ``cfg`` (highway-env's MDP defaults without any)."""
    targets = cfg["action"].get("target_speeds")
    return np.asarray(MDPVehicle.DEFAULT_TARGET_SPEEDS if targets is None else targets, float)


def keys_markdown(keys: tuple[ConfigKey, ...]) -> str:
    """docs/scenarios.md's table of a scenario's keys, generated from its :attr:`ScenarioMixin.SCENARIO_KEYS`."""
    lines = ["| key | default | allowed | meaning |", "|---|---|---|---|"]
    for k in keys:
        default = k.default_doc or f"`{json.dumps(k.default)}`"
        bounds = "" if k.bounds is None else f"{k.bounds[0]:g} .. {k.bounds[1]:g}"
        lines.append(f"| `{k.name}` | {default} | {bounds} | {k.doc} |")
    return "\n".join(lines)


def ego_max_braking_key() -> ConfigKey:
    """The ego's deceleration limit (:class:`envs.scenarios.common.LimitedBrakingMDPVehicle`), every scenario's."""
    return scenario_number("ego_max_braking", EGO_MAX_BRAKING, (0.5, 20.0), "ego deceleration limit, m/s^2")


def highway_scenario_keys(duration: float, duration_doc: str) -> tuple[ConfigKey, ...]:
    """The keys a highway scenario sets as every other: its ``duration`` (s), 5 Hz simulation and policy
    (highway-fast's cheap dynamics), meta-actions over ``envs.HIGHWAY_TARGET_SPEEDS`` (the ego can stop) and the
    ego's braking limit."""
    return (
        highway_key("duration", duration, duration_doc),
        highway_key("simulation_frequency", 5, "Hz (highway-fast's cheap dynamics)"),
        highway_key("policy_frequency", 5, "Hz"),
        highway_key("action", {"type": "DiscreteMetaAction", "target_speeds": list(HIGHWAY_TARGET_SPEEDS)},
                    "highway-env's key: meta-actions over `envs.HIGHWAY_TARGET_SPEEDS` (the ego can stop)"),
        ego_max_braking_key(),
    )
