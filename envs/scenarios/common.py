"""Pieces shared by the occlusion scenarios' envs: the scenario mixin (the config keys of its one table,
:mod:`envs.scenarios.schema`; the drawn parameters in ``info["scenario"]``; only the ego checking collisions),
``[low, high]`` ranges and target speeds drawn from ``simvis_rng``, lane traffic of the vehicle mix, and an ego
whose braking is limited.

Every scenario draws its randomized parameters once per reset from ``env.simvis_rng`` (seeded from the reset
seed, never highway-env's traffic RNG), so ``reset(seed=s)`` reproduces them, and reports them as plain floats in
``info["scenario"]`` (the same dict at every step of an episode, plus the ids of its key road users).
"""

from __future__ import annotations

import copy

import numpy as np
from highway_env.vehicle.controller import MDPVehicle
from highway_env.vehicle.kinematics import Vehicle

from ..config import ConfigKey
from ..vehicles import DEFAULT_HEIGHT, LengthAwareIDMVehicle, sample_sizes, set_size

#: How hard the scenario egos can brake, m/s^2 (highway-env's MDPVehicle has no limit: its speed controller can
#: command 25 m/s^2 and more, which no car does and which would make any hazard avoidable at the last moment).
EGO_MAX_BRAKING = 6.0


def draw(rng: np.random.Generator, rng_range: tuple[float, float]) -> float:
    """One uniform draw from a parsed ``(low, high)`` range (no draw is consumed differently for low == high)."""
    return float(rng.uniform(*rng_range))


def grid_speed(rng: np.random.Generator, rng_range: tuple[float, float], target_speeds) -> float:
    """A speed drawn uniformly among the ego's ``target_speeds`` inside ``rng_range`` (highway-env's MDP defaults
    when None), so that an ego driving IDLE holds it exactly: highway-env's MDP ego tracks only its target speeds.

    >>> grid_speed(np.random.default_rng(0), (20.0, 30.0), [0, 5, 10, 15, 20, 25, 30]) in (20.0, 25.0, 30.0)
    True
    """
    grid = np.asarray(MDPVehicle.DEFAULT_TARGET_SPEEDS if target_speeds is None else target_speeds, float)
    grid = grid[(grid >= rng_range[0]) & (grid <= rng_range[1])]
    if grid.size == 0:  # refused at configure (target_speed_range): never drawn from outside the grid
        raise ValueError(f"speed range {rng_range} holds none of the target speeds {list(target_speeds or [])}")
    return float(grid[int(rng.integers(grid.size))])


class ScenarioMixin:
    """The scenario's config keys from one table, and ``info["scenario"]``.

    ``SCENARIO_KEYS``: the scenario's keys as :class:`envs.config.ConfigKey` rows (the form of
    ``envs.config.SIMVIS_KEYS``): default, doc, check and bounds. Its defaults go into ``default_config``, its
    checks run at make time and on ``reset(options={"config": ...})`` *before* anything is applied (a refused
    reconfigure leaves the env's config as it was), its docs are docs/scenarios.md's tables
    (:func:`envs.scenarios.schema.keys_markdown`). The parsed ranges are ``self.scenario_ranges`` (key ->
    ``(low, high)``).

    Put it in front of a simvis env class. A subclass fills ``self.scenario`` (str -> float) at reset.
    """

    SCENARIO_KEYS: tuple[ConfigKey, ...] = ()

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update({k.name: copy.deepcopy(k.default) for k in cls.SCENARIO_KEYS})
        return cfg

    def configure(self, config: dict | None) -> None:
        merged = {**self.config, **(config or {})} if isinstance(config, dict) else self.config
        for key in ("action",):  # the highway-env keys a scenario check reads must be sound first
            if not isinstance(merged.get(key), dict):
                merged = self.config
        parsed = {k.name: k.check(merged[k.name], merged, self.SIMVIS_KIND) for k in self.SCENARIO_KEYS}
        super().configure(config)  # highway-env's and simvis's keys: checked before they are applied
        self.scenario_ranges = {k: v for k, v in parsed.items() if isinstance(v, tuple)}
        self.scenario: dict[str, float] = {}

    def _info(self, obs, action=None) -> dict:
        info = super()._info(obs, action)
        info["scenario"] = {k: float(v) for k, v in self.scenario.items()}
        return info

    def only_ego_checks_collisions(self, ego) -> None:
        """Only ``ego`` checks collisions (the scenarios' rule, as ``highway-fast-v0``): every other vehicle on the
        road stops checking."""
        for v in self.road.vehicles:
            if v is not ego:
                v.check_collisions = False


def traffic_size(mix, rng: np.random.Generator) -> tuple[str, float, float, float]:
    """(class, length, width, height) of one traffic vehicle: drawn from the parsed ``vehicle_mix`` (one draw of
    ``rng``), highway-env's 5 x 2 m car 1.5 m high without a mix (no draw)."""
    if mix is None:
        return "car", Vehicle.LENGTH, Vehicle.WIDTH, DEFAULT_HEIGHT
    return sample_sizes(mix, rng)


def add_lane_vehicle(road, lane, s: float, speed: float, size: tuple[str, float, float, float]) -> LengthAwareIDMVehicle:
    """An IDM vehicle on ``lane`` at ``s`` m cruising at ``speed`` m/s without lane changes, sized ``(class,
    length, width, height)``, appended to ``road``."""
    cls, length, width, height = size
    v = LengthAwareIDMVehicle(road, lane.position(s, 0.0), lane.heading_at(s), speed)
    set_size(v, length, width, height, cls)
    v.target_speed = speed
    v.enable_lane_change = False
    road.vehicles.append(v)
    return v


class LimitedBrakingMDPVehicle(MDPVehicle):
    """highway-env's MDP ego whose deceleration is capped at ``max_braking`` m/s^2 (crashed: as highway-env)."""

    max_braking = EGO_MAX_BRAKING

    def clip_actions(self) -> None:
        super().clip_actions()
        if not self.crashed:
            self.action["acceleration"] = max(self.action["acceleration"], -float(self.max_braking))


def make_ego(env, lane_index, longitudinal: float, speed: float, max_braking: float) -> LimitedBrakingMDPVehicle:
    """The scenario ego on ``lane_index`` at ``longitudinal`` m, ``speed`` m/s, with the action's target speeds."""
    lane = env.road.network.get_lane(lane_index)
    targets = env.config["action"].get("target_speeds")
    ego = LimitedBrakingMDPVehicle(
        env.road, lane.position(longitudinal, 0.0), lane.heading_at(longitudinal), speed,
        target_speeds=None if targets is None else np.asarray(targets, float),
    )
    ego.max_braking = float(max_braking)
    return ego
